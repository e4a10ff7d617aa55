//! `rodyn run SEQ --out OUT`: the SLAM loop over a sequence, with its outputs.

use crate::info::SequenceArgs;
use crate::masks::MaskSource;
use crate::progress::Progress;
use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use rodyn_io::{Sequence, StampedPose};
use rodyn_run::outputs::{self, check_out, mark_incomplete, prepare_out, FrameTiming, RunOutputs, INCOMPLETE, MARKER};
use rodyn_slam::{Frame, FrameReport, Preset, Slam, SlamConfig};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Where frame 0's pose comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum FirstPose {
    /// The identity: frame 0 defines the world.
    Identity,
    /// Frame 0's ground-truth pose (the trajectory is then in the ground truth's frame).
    Gt,
}

/// Arguments of `rodyn run`.
#[derive(Args, Debug)]
pub struct RunArgs {
    #[command(flatten)]
    pub seq: SequenceArgs,
    /// Output folder (created; must be empty, an earlier `rodyn run` output, or --force).
    #[arg(long)]
    pub out: PathBuf,
    /// Configuration TOML applied on top of the preset (OUT/config.toml of a run repeats it).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Dataset preset (default: chosen from the sequence: synthetic, bonn or tum).
    #[arg(long)]
    pub preset: Option<String>,
    /// The fast profile: fewer iterations and rays, for interactive use.
    #[arg(long)]
    pub fast: bool,
    /// Frames A..B (half-open, 0-based; B past the end is clamped; `A..` to the end).
    #[arg(long)]
    pub frames: Option<String>,
    /// Every K-th frame of the range.
    #[arg(long, default_value_t = 1)]
    pub stride: usize,
    /// Per-frame motion masks: label PNGs listed in a masks.txt (as synthetic gt/), or named
    /// as the colour images; non-zero = moving.
    #[arg(long)]
    pub masks: Option<PathBuf>,
    /// Only these label values are moving (comma-separated; default every non-zero value).
    #[arg(long, value_delimiter = ',')]
    pub mask_labels: Vec<u8>,
    /// Frame 0's pose.
    #[arg(long, value_enum, default_value_t = FirstPose::Identity)]
    pub first_pose: FirstPose,
    /// Evaluate against the sequence's ground truth: OUT/metrics.json, also printed.
    #[arg(long)]
    pub eval: bool,
    /// Skip the mesh at the end.
    #[arg(long)]
    pub no_mesh: bool,
    /// Overwrite OUT even if it is not an earlier run's output.
    #[arg(long)]
    pub force: bool,
    /// Map-engine worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Seed of every random choice of the run (overrides the config's `seed`).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Ablation: no semantic masks (neither --masks nor the segmentation network).
    #[arg(long)]
    pub no_seg: bool,
    /// Ablation: no flow-warp masks on keyframes.
    #[arg(long)]
    pub no_flow: bool,
    /// Ablation: no depth-consistency check on keyframes.
    #[arg(long)]
    pub no_depth_check: bool,
    /// Ablation: no edge-warp tracking.
    #[arg(long)]
    pub no_edge: bool,
    /// Ablation: no seen-through part (what stands where keyframes saw through).
    #[arg(long)]
    pub no_seen: bool,
    /// Do not write OUT/masks/*.png.
    #[arg(long)]
    pub no_mask_output: bool,
    /// Also write each motion-mask part per frame, for inspection: OUT/mask_parts/{network,
    /// flow,depth,carried,seen}/NAME.png (255 = joined the mask; the part marked it but 170 = the map
    /// check, 85 = the depth trim or the speck filter removed it; 0 = not marked).
    #[arg(long)]
    pub mask_parts: bool,
    /// Write OUT/report.html at the end (see `rodyn report`).
    #[arg(long)]
    pub report: bool,
    /// Follow a folder a recorder is still writing: process frames as they appear (the newest
    /// listed frame waits for the next, or for the end), until the file `recording.done`
    /// appears in it, Ctrl-C, or --idle-timeout.
    #[arg(long)]
    pub follow: bool,
    /// With --follow: end after this many seconds without a new frame.
    #[arg(long, requires = "follow")]
    pub idle_timeout: Option<f64>,
    /// Continue the run in OUT that stopped (Ctrl-C, kill, crash, or a shorter --frames) from
    /// its saved state (OUT/state: every --checkpoint-every keyframes and at the end), with its settings
    /// (OUT/config.toml) and frames (OUT/run.json; --frames A..B extends them): the trajectory
    /// of the run never stopped, bit for bit.
    #[arg(long, conflicts_with_all = ["config", "preset", "fast", "seed", "threads", "force", "follow", "no_seg", "no_flow", "no_depth_check", "no_edge", "no_seen", "masks", "first_pose"])]
    pub resume: bool,
    /// Do not write OUT/state (the run cannot be resumed; `rodyn bench` runs so).
    #[arg(long, conflicts_with = "resume")]
    pub no_state: bool,
    /// Save OUT/state every this many keyframes (and at the end; 0: only at the end): a crash
    /// loses at most the frames since (a save takes about as long as a keyframe's mapping).
    #[arg(long, default_value_t = 10)]
    pub checkpoint_every: usize,
}

/// What `--resume` reads from OUT: the run's settings, frames and state.
struct Resume {
    /// OUT/state, or OUT/state.old where a kill came between a save's two renames.
    state: PathBuf,
    cfg: SlamConfig,
    preset: Preset,
    fast: bool,
    start: usize,
    end: usize,
    stride: usize,
    run_info: serde_json::Value,
}

impl Resume {
    fn read(out: &Path) -> Result<Self> {
        if !out.join(MARKER).exists() {
            bail!("--resume: {} holds no rodyn run", out.display());
        }
        let state = ["state", "state.old"].map(|d| out.join(d)).into_iter().find(|d| d.join("slam.bin").is_file());
        let Some(state) = state else {
            bail!(
                "--resume: {} has no saved state (OUT/state; the run stopped before its first save, or ran with --no-state)",
                out.display()
            );
        };
        let path = out.join("config.toml");
        let text = std::fs::read_to_string(&path).with_context(|| format!("--resume: reading {}", path.display()))?;
        let cfg = SlamConfig::from_toml(&text, &path.display().to_string())?;
        let path = out.join("run.json");
        let text = std::fs::read_to_string(&path).with_context(|| format!("--resume: reading {}", path.display()))?;
        let run_info: serde_json::Value =
            serde_json::from_str(&text).with_context(|| format!("--resume: parsing {}", path.display()))?;
        let field = |k: &str| run_info[k].clone();
        let frames = field("frames");
        let (Some(start), Some(end), Some(stride)) = (frames[0].as_u64(), frames[1].as_u64(), field("stride").as_u64())
        else {
            bail!("--resume: {} lacks its frames and stride", path.display());
        };
        let preset = Preset::from_name(field("preset").as_str().unwrap_or("tum"))?;
        let fast = field("fast").as_bool().unwrap_or(false);
        let (start, end, stride) = (start as usize, end as usize, stride as usize);
        Ok(Self { state, cfg, preset, fast, start, end, stride, run_info })
    }
}

/// With `--follow`, the recorder writes this file into the folder when the recording ends.
pub const END_MARKER: &str = "recording.done";

/// How often `--follow` looks for new frames.
const FOLLOW_POLL: Duration = Duration::from_millis(100);

/// A listed frame that cannot be read yet under `--follow` (still being written) is tried
/// again this many times, `FOLLOW_POLL` apart.
const FOLLOW_READ_RETRIES: usize = 50;

/// `--follow`: a sequence folder a recorder is still writing.
struct Follow {
    dir: PathBuf,
    idle: Option<Duration>,
    listed: usize,
    last_new: Instant,
    told: bool,
}

impl Follow {
    fn new(dir: &Path, idle_s: Option<f64>) -> Result<Self> {
        let idle = match idle_s {
            Some(s) if s.is_finite() && s > 0.0 => Some(Duration::from_secs_f64(s)),
            Some(s) => bail!("--idle-timeout {s}: must be a positive number of seconds"),
            None => None,
        };
        Ok(Self { dir: dir.to_path_buf(), idle, listed: 0, last_new: Instant::now(), told: false })
    }

    /// The recorder wrote its end marker.
    fn ended(&self) -> bool {
        self.dir.join(END_MARKER).exists()
    }

    /// The sequence once frame `i` is there to process (listed and not the newest, unless the
    /// recording ended; the newest one's depth partner may still come), or None when the
    /// recording ended without it, after --idle-timeout, or on Ctrl-C.
    fn wait_for(&mut self, args: &SequenceArgs, i: usize, stop: &AtomicBool) -> Result<Option<Sequence>> {
        loop {
            // The end first (the marker, or no new frame for --idle-timeout): every frame
            // written before it is then listed, the newest complete.
            let idle = self.idle.filter(|&d| self.last_new.elapsed() >= d);
            let ended = idle.is_some() || self.ended();
            match args.open() {
                Ok(seq) => {
                    if seq.len() > self.listed {
                        (self.listed, self.last_new) = (seq.len(), Instant::now());
                    }
                    if i < if ended { seq.len() } else { seq.len() - 1 } {
                        return Ok(Some(seq));
                    }
                    if ended {
                        if let Some(d) = idle {
                            eprintln!("\nrodyn run: --follow: no new frame for {:.0} s; ending", d.as_secs_f64());
                        }
                        return Ok(None);
                    }
                }
                // Nothing readable yet (the recorder has not started, or is mid-way through a
                // list): wait, but say why once.
                Err(e) if !ended => {
                    if !self.told {
                        eprintln!("rodyn run: --follow: waiting for {} ({e:#})", self.dir.display());
                        self.told = true;
                    }
                }
                Err(e) => return Err(e),
            }
            if stop.load(Ordering::Relaxed) {
                return Ok(None);
            }
            std::thread::sleep(FOLLOW_POLL);
        }
    }
}

/// Parses `A..B` / `A..` into a clamped half-open range of `0..len`.
pub fn parse_frames(spec: Option<&str>, len: usize) -> Result<std::ops::Range<usize>> {
    let Some(spec) = spec else { return Ok(0..len) };
    let Some((a, b)) = spec.split_once("..") else {
        bail!("--frames {spec}: expected A..B (half-open) or A..");
    };
    let a: usize = a.trim().parse().with_context(|| format!("--frames {spec}: `{a}` is not a frame index"))?;
    let b: usize = if b.trim().is_empty() {
        len
    } else {
        b.trim().parse().with_context(|| format!("--frames {spec}: `{b}` is not a frame index"))?
    };
    if a >= len {
        bail!("--frames {spec}: the sequence has {len} frames (0..{len})");
    }
    if b <= a {
        bail!("--frames {spec}: the range is empty");
    }
    Ok(a..b.min(len))
}

/// The dataset preset a sequence suggests: synthetic (written by `rodyn synth`), Bonn (its
/// camera), else TUM. A composite (`rodyn synth --composite`: real frames, synthetic actors)
/// takes the preset of the real sequence it was made from.
fn guess_preset(seq: &Sequence) -> Preset {
    preset_for(seq.dir(), seq.camera_origin())
}

fn preset_for(dir: &Path, camera_origin: &str) -> Preset {
    let bonn = |s: &str| s.to_lowercase().contains("bonn");
    let source = std::fs::read_to_string(dir.join("gt/composite.toml"))
        .ok()
        .and_then(|t| t.parse::<toml::Table>().ok())
        .and_then(|t| t.get("source").and_then(|v| v.as_str()).map(str::to_owned));
    match source {
        Some(src) if bonn(&src) || bonn(camera_origin) => Preset::Bonn,
        Some(_) => Preset::Tum,
        None if dir.join(rodyn_synth::MARKER).exists() || dir.join("gt/synth.toml").exists() => Preset::Synthetic,
        None if bonn(camera_origin) || bonn(&dir.to_string_lossy()) => Preset::Bonn,
        None => Preset::Tum,
    }
}

pub fn run(args: &RunArgs) -> Result<()> {
    if args.stride == 0 {
        bail!("--stride 0: must be at least 1");
    }
    let stop = Arc::new(AtomicBool::new(false));
    // Ctrl-C: finish the frame, keep everything so far (a second Ctrl-C kills at once).
    let _ = signal_hook::flag::register_conditional_shutdown(signal_hook::consts::SIGINT, 1, Arc::clone(&stop));
    let _ = signal_hook::flag::register(signal_hook::consts::SIGINT, Arc::clone(&stop));
    let mut follow = match args.follow {
        true if args.frames.is_some() => bail!("--frames does not go with --follow (frames are taken as they come)"),
        true => Some(Follow::new(&args.seq.seq, args.idle_timeout)?),
        false => None,
    };
    let mut seq = match &mut follow {
        Some(f) => match f.wait_for(&args.seq, 0, &stop)? {
            Some(seq) => seq,
            None => bail!("--follow: {} ended before its first frame", args.seq.seq.display()),
        },
        None => args.seq.open()?,
    };
    if seq.is_empty() {
        bail!("{}: no frames (no colour frame has depth within {} s)", seq.dir().display(), args.seq.max_time_diff);
    }
    let resume = if args.resume { Some(Resume::read(&args.out)?) } else { None };
    let range = match (&resume, parse_frames(args.frames.as_deref(), seq.len())?) {
        (None, r) => r,
        (Some(r), given) if args.frames.is_some() && given.start != r.start => {
            bail!("--resume --frames {}: the run started at frame {}", args.frames.as_deref().unwrap_or(""), r.start)
        }
        (Some(r), given) => r.start..if args.frames.is_some() { given.end } else { r.end.min(seq.len()) },
    };
    let preset = match (&args.preset, &resume) {
        (_, Some(r)) => r.preset,
        (Some(name), None) => Preset::from_name(name)?,
        (None, None) => guess_preset(&seq),
    };
    let user = match &args.config {
        Some(p) => Some(std::fs::read_to_string(p).with_context(|| format!("reading --config {}", p.display()))?),
        None => None,
    };
    let origin = args.config.as_ref().map(|p| p.display().to_string()).unwrap_or_default();
    let fast = resume.as_ref().map_or(args.fast, |r| r.fast);
    let mut cfg = match &resume {
        Some(r) => r.cfg.clone(),
        None => SlamConfig::resolve(preset, args.fast, user.as_deref().map(|t| (t, origin.as_str())))?,
    };
    if let Some(t) = args.threads {
        cfg.threads = t;
    }
    if let Some(seed) = args.seed {
        cfg.seed = seed;
        cfg.validate().context("--seed")?;
    }
    cfg.motion.semantic &= !args.no_seg;
    cfg.motion.flow &= !args.no_flow;
    cfg.motion.depth_check &= !args.no_depth_check;
    cfg.edge.enabled &= !args.no_edge;
    cfg.motion.seen.enabled &= !args.no_seen;
    // A resumed run's masks, stride and first pose are its own (OUT/run.json).
    let info = resume.as_ref().map(|r| &r.run_info);
    let masks_dir = match info {
        Some(i) => i["masks"].as_str().map(PathBuf::from),
        None => args.masks.clone(),
    };
    let mask_labels: Vec<u8> = match info {
        Some(i) => i["mask_labels"]
            .as_array()
            .map_or(Vec::new(), |a| a.iter().filter_map(|v| v.as_u64()).map(|v| v as u8).collect()),
        None => args.mask_labels.clone(),
    };
    let masks = match &masks_dir {
        Some(dir) => Some(MaskSource::open(dir, &mask_labels)?),
        None => None,
    };
    // The sequence and how it is read must be the run's.
    let seq_dir = std::fs::canonicalize(seq.dir()).unwrap_or_else(|_| seq.dir().to_path_buf());
    let reading = serde_json::json!({
        "camera": args.seq.camera,
        "depth_scale": args.seq.depth_scale,
        "max_time_diff": args.seq.max_time_diff,
        "rgb_topic": args.seq.rgb_topic,
        "depth_topic": args.seq.depth_topic,
    });
    if let Some(i) = info {
        if i["sequence"].as_str() != Some(&seq_dir.display().to_string()) {
            bail!("--resume: the run in {} is of {}, not {}", args.out.display(), i["sequence"], seq_dir.display());
        }
        if !i["reading"].is_null() && i["reading"] != reading {
            bail!("--resume: the run read its sequence with {}, not {reading}", i["reading"]);
        }
    }
    let stride = match &resume {
        Some(r) if args.stride != 1 && args.stride != r.stride => {
            bail!("--resume --stride {}: the run's stride is {}", args.stride, r.stride)
        }
        Some(r) => r.stride,
        None => args.stride,
    };
    let first_pose_arg = match info.and_then(|i| i["first_pose"].as_str()) {
        Some("gt") => FirstPose::Gt,
        Some(_) => FirstPose::Identity,
        None => args.first_pose,
    };
    let indices: Vec<usize> = range.clone().step_by(stride).collect();
    let first = seq.entries()[indices[0]].clone();
    let first_pose = match first_pose_arg {
        FirstPose::Identity => rodyn_geom::Se3::identity(),
        FirstPose::Gt => first.world_from_cam_gt.with_context(|| {
            format!("--first-pose gt: frame {} ({:.6}) has no ground-truth pose", indices[0], first.timestamp_s)
        })?,
    };
    let gt = seq.ground_truth();
    let out = &args.out;
    // OUT is checked (a folder rodyn may write) before the long work, but changed only once
    // frame 0 has been read and processed.
    check_out(out, args.force)?;
    // The run is set up (config, camera, segmentation network) before OUT is touched.
    let mut slam = match &resume {
        Some(r) => Slam::resume(cfg.clone(), *seq.camera(), &r.state)
            .with_context(|| format!("--resume: the state in {}", r.state.display()))?,
        None => Slam::new(cfg.clone(), *seq.camera())?.with_first_pose(first_pose),
    };
    let resumed_at = slam.frames();
    if resumed_at > indices.len() {
        bail!("--resume: the run's state has {resumed_at} frames, the frames asked for are {}", indices.len());
    }
    // The resolved worker count, so OUT/config.toml repeats the run on another machine too.
    cfg.threads = slam.workers();
    eprintln!(
        "rodyn run: {} frames of {} ({} preset{}), {}x{} -> {}x{}, into {}",
        indices.len(),
        seq.dir().display(),
        preset.name(),
        if fast { ", fast profile" } else { "" },
        seq.camera().width,
        seq.camera().height,
        slam.camera().width,
        slam.camera().height,
        out.display()
    );
    let mut progress = Progress::new(if follow.is_some() { 0 } else { indices.len() }, !gt.is_empty());
    let started = Instant::now();
    let mut interrupted = false;
    let following = follow.is_some();
    let process = |seq: &Sequence, i: usize, slam: &mut Slam| -> Result<FrameReport> {
        let entry = &seq.entries()[i];
        let mut rec = seq.frame(i);
        // A frame still being written: again, a little later.
        for _ in 0..if following { FOLLOW_READ_RETRIES } else { 0 } {
            if rec.is_ok() {
                break;
            }
            std::thread::sleep(FOLLOW_POLL);
            rec = seq.frame(i);
        }
        let rec = rec.with_context(|| format!("frame {i}"))?;
        let motion_mask = match &masks {
            Some(m) => Some(m.mask(i, entry, rec.rgb.width(), rec.rgb.height())?),
            None => None,
        };
        let frame = Frame { timestamp_s: rec.timestamp_s, rgb: rec.rgb, depth_m: rec.depth_m, motion_mask };
        slam.process(&frame).with_context(|| format!("frame {i} ({:.6})", frame.timestamp_s))
    };
    // Frame 0 before OUT is touched: an unreadable first frame, a depth image of another size or
    // a camera that does not fit the images leaves an earlier run in OUT as it was.
    let (mut outputs, mut first_report) = if resume.is_some() {
        eprintln!(
            "rodyn run: --resume: {resumed_at} frames done; on from frame {}",
            indices.get(resumed_at).map_or(0, |i| *i)
        );
        mark_incomplete(out, "did not finish (still running, killed, or stopped by an error after its frames)")?;
        (RunOutputs::resume(out, resumed_at)?, None)
    } else {
        let arrived = Instant::now();
        let first_report = process(&seq, indices[0], &mut slam)?;
        let first_latency_ms = arrived.elapsed().as_secs_f64() * 1e3;
        if stop.load(Ordering::Relaxed) {
            eprintln!("\nrodyn run: interrupted during frame 0; {} untouched", out.display());
            std::process::exit(130);
        }
        prepare_out(out, args.force)?;
        (RunOutputs::new(out, &cfg, preset, fast)?, Some((first_report, first_latency_ms)))
    };
    let run_info = |end: usize| {
        serde_json::json!({
            "sequence": seq_dir.display().to_string(),
            "preset": preset.name(),
            "fast": fast,
            "frames": [range.start, end],
            "stride": stride,
            "masks": masks_dir.as_ref().map(|m| m.display().to_string()),
            "mask_labels": mask_labels,
            "first_pose": format!("{:?}", first_pose_arg).to_lowercase(),
            "reading": reading,
            "rodyn": env!("CARGO_PKG_VERSION"),
        })
    };
    outputs.write_run_info(&run_info(range.end))?;
    let last = if following { usize::MAX } else { indices.len() - 1 };
    let mut record = |seq: &Sequence,
                      (k, i): (usize, usize),
                      report: &FrameReport,
                      latency_ms: f64,
                      slam: &Slam,
                      outputs: &mut RunOutputs|
     -> Result<()> {
        let entry = &seq.entries()[i];
        outputs.record(FrameTiming::of(i, report, latency_ms));
        if let Some(f) = report.tracking.failure {
            // Named as timing.json names it: the frame's index in the sequence.
            progress.say(&format!(
                "rodyn run: frame {i}: tracking failed: {f}; its pose is the constant-velocity prediction, \
                 and it neither maps nor becomes a keyframe"
            ));
        }
        if !args.no_mask_output {
            outputs.write_mask(&entry.rgb_path, &slam.mask_at_input_size(&report.mask.found))?;
        }
        if args.mask_parts {
            outputs.write_mask_parts(&entry.rgb_path, &report.mask.parts, |m| slam.mask_at_input_size(m))?;
        }
        let every = args.checkpoint_every;
        if report.keyframe && !args.no_state && every > 0 && slam.keyframes().len().is_multiple_of(every) {
            // The timing of the same frames with it: a resumed run keeps those entries.
            outputs.write_state(slam)?;
            outputs.write_timing()?;
        }
        let trajectory = stamped(slam);
        if report.keyframe || k == last {
            outputs.write_trajectory(&trajectory)?;
        }
        progress.update(k + 1, report, &gt, &trajectory);
        Ok(())
    };
    let mut processed = indices[..resumed_at].to_vec();
    for k in resumed_at.. {
        if k > 0 && stop.load(Ordering::Relaxed) {
            interrupted = true;
            break;
        }
        let i = match &mut follow {
            None => match indices.get(k) {
                Some(&i) => i,
                None => break,
            },
            Some(f) => {
                let i = k * stride;
                match f.wait_for(&args.seq, i, &stop)? {
                    Some(s) => seq = s,
                    None if stop.load(Ordering::Relaxed) => {
                        interrupted = true;
                        break;
                    }
                    None => break,
                }
                i
            }
        };
        let arrived = Instant::now();
        let done = match first_report.take() {
            Some(r) => Ok(r),
            None => process(&seq, i, &mut slam).map(|r| (r, arrived.elapsed().as_secs_f64() * 1e3)),
        }
        .and_then(|(r, latency_ms)| record(&seq, (k, i), &r, latency_ms, &slam, &mut outputs));
        processed.push(i);
        if let Err(e) = done {
            // Keep what was done: the trajectory, timing and map so far, then the error.
            let _ = outputs.write_trajectory(&stamped(&slam));
            let _ = outputs.write_timing();
            let _ = outputs.write_map(&slam);
            let _ = mark_incomplete(out, &format!("stopped at frame {i}: {e:#}"));
            eprintln!();
            return Err(e.context(format!(
                "the run is incomplete; trajectory, timing and map of the {k} frames before are in {}",
                out.display()
            )));
        }
    }
    progress.finish();
    let wall_s = started.elapsed().as_secs_f64();
    // With --follow, the sequence as it ended (its ground truth too, and the frames taken).
    let gt = if following { seq.ground_truth() } else { gt };
    if following {
        outputs.write_run_info(&run_info(processed.last().map_or(range.start, |&i| i + 1)))?;
    }
    let trajectory = stamped(&slam);
    outputs.write_trajectory(&trajectory)?;
    outputs.write_timing()?;
    outputs.write_map(&slam)?;
    if !args.no_state {
        outputs.write_state(&slam)?;
    }
    let mut mesh = None;
    if !args.no_mesh && !interrupted {
        let t = Instant::now();
        let m = outputs.write_mesh(&mut slam)?;
        eprintln!(
            "rodyn run: mesh {} vertices, {} triangles in {:.1} s -> {}",
            m.vertices.len(),
            m.faces.len(),
            t.elapsed().as_secs_f64(),
            out.join("mesh.ply").display()
        );
        mesh = Some(m);
    }
    if args.eval {
        if gt.is_empty() {
            eprintln!("rodyn run: --eval: {} has no ground truth; no metrics", seq.dir().display());
        } else {
            // Reconstruction metrics where the sequence has a ground-truth mesh (rodyn synth):
            // the estimate moved into the ground truth's frame by frame 0's ground-truth pose
            // (the estimate's world is frame 0 unless --first-pose gt).
            let gt_mesh = seq.dir().join("gt/static_mesh.ply");
            let recon = match (&mesh, gt_mesh.is_file()) {
                (Some(m), true) => {
                    let gt_from_world = match first_pose_arg {
                        FirstPose::Identity => first.world_from_cam_gt.unwrap_or_else(rodyn_geom::Se3::identity),
                        FirstPose::Gt => rodyn_geom::Se3::identity(),
                    };
                    let views: Vec<StampedPose> = processed
                        .iter()
                        .step_by(cfg.mapping.keyframe_every.max(1))
                        .filter_map(|&i| {
                            let e = &seq.entries()[i];
                            e.world_from_cam_gt.map(|p| StampedPose { timestamp_s: e.timestamp_s, world_from_cam: p })
                        })
                        .collect();
                    let t = Instant::now();
                    let r = outputs::recon_metrics(m, &gt_from_world, &gt_mesh, seq.camera(), &views)?;
                    eprintln!("rodyn run: reconstruction metrics in {:.1} s", t.elapsed().as_secs_f64());
                    Some(r)
                }
                _ => None,
            };
            // Mask quality where the sequence has ground-truth masks and the run wrote its own.
            let gt_masks = seq.dir().join("gt/masks");
            let masks = if gt_masks.is_dir() && out.join("masks").is_dir() && masks_dir.is_none() {
                match rodyn_run::mask_score::score(&out.join("masks"), &gt_masks, 0.01) {
                    Ok(s) => Some(s),
                    Err(e) => {
                        eprintln!("rodyn run: --eval: no mask IoU ({e:#})");
                        None
                    }
                }
            } else {
                None
            };
            let m = outputs.write_metrics(&gt, &trajectory, wall_s, recon.as_ref(), masks.as_ref())?;
            println!("{}", outputs::metrics_text(&m));
        }
    }
    if args.report && !interrupted {
        let report = rodyn_run::report::write_report(std::slice::from_ref(out), None, &Default::default());
        if let Err(e) = report {
            // The run itself is complete and written: the report is extra.
            eprintln!("rodyn run: warning: no report ({e:#}); `rodyn report {}` to retry", out.display());
        }
    }
    if interrupted {
        let of = if following { String::new() } else { format!(" of {}", indices.len()) };
        mark_incomplete(out, &format!("interrupted after {} frames{of}", trajectory.len()))?;
        eprintln!(
            "rodyn run: interrupted after {} frames; trajectory, timing and map so far are in {}",
            trajectory.len(),
            out.display()
        );
        std::process::exit(130);
    }
    std::fs::remove_file(out.join(INCOMPLETE))
        .with_context(|| format!("removing {}", out.join(INCOMPLETE).display()))?;
    eprintln!("rodyn run: {} frames in {:.1} s; outputs in {}", trajectory.len(), wall_s, out.display());
    Ok(())
}

/// The run's trajectory so far as timestamped poses.
fn stamped(slam: &Slam) -> Vec<StampedPose> {
    slam.trajectory().into_iter().map(|(t, p)| StampedPose { timestamp_s: t, world_from_cam: p }).collect()
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn frame_ranges() {
        assert_eq!(parse_frames(None, 10).unwrap(), 0..10);
        assert_eq!(parse_frames(Some("2..5"), 10).unwrap(), 2..5);
        assert_eq!(parse_frames(Some("2..50"), 10).unwrap(), 2..10);
        assert_eq!(parse_frames(Some("3.."), 10).unwrap(), 3..10);
        for bad in ["10..12", "5..5", "6..2", "x..3", "3", "-1..4"] {
            assert!(parse_frames(Some(bad), 10).is_err(), "{bad}");
        }
        assert!(parse_frames(Some("12..20"), 10).unwrap_err().to_string().contains("10 frames"));
    }

    #[test]
    fn presets_from_the_folder() {
        let root = rodyn_testdata::TestDir::new("preset");
        let make = |name: &str, files: &[(&str, &str)]| {
            let d = root.join(name);
            std::fs::create_dir_all(d.join("gt")).unwrap();
            for (f, text) in files {
                std::fs::write(d.join(f), text).unwrap();
            }
            d
        };
        let synth = make("s", &[(rodyn_synth::MARKER, "written by rodyn synth\n")]);
        assert_eq!(preset_for(&synth, "camera.toml"), Preset::Synthetic);
        // A composite carries the marker too, but its frames are the real sequence's.
        let comp = [(rodyn_synth::MARKER, "x\n"), ("gt/composite.toml", "source = \"/data/tum_fr1_rpy\"\n")];
        assert_eq!(preset_for(&make("c", &comp), "camera.toml"), Preset::Tum);
        let comp = [(rodyn_synth::MARKER, "x\n"), ("gt/composite.toml", "source = \"/data/Bonn_crowd\"\n")];
        assert_eq!(preset_for(&make("cb", &comp), "camera.toml"), Preset::Bonn);
        assert_eq!(preset_for(&make("bonn_crowd", &[]), "preset tum"), Preset::Bonn);
        assert_eq!(preset_for(&make("fr1", &[]), "preset tum"), Preset::Tum);
    }
}
