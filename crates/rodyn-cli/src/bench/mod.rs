//! `rodyn bench SUITE --out DIR`: every (sequence, variant, seed) of a suite as one
//! `rodyn run --eval` into DIR/runs/SEQ/VARIANT/seedK, on local workers or a Slurm job array;
//! resumable (a finished job is never run again), then one table of means and spreads over the
//! seeds (results.csv, summary.md, report.html).

mod collect;
mod slurm;
mod stats;
mod suite;

use crate::synth::SynthArgs;
use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use rodyn_run::report::read_json;
use serde_json::{json, Value};
use std::collections::VecDeque;
use std::io::{IsTerminal as _, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};
use suite::{Source, Suite};

/// Where the jobs run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Backend {
    /// Child processes on this machine, --jobs at once.
    Local,
    /// One Slurm job array (sbatch), --jobs tasks at once.
    Slurm,
}

/// Arguments of `rodyn bench`.
#[derive(Args, Debug)]
pub struct BenchArgs {
    /// The suite: sequences, variants, seeds (see suites/*.toml).
    pub suite: PathBuf,
    /// The bench folder (runs, generated data, results); an earlier bench's folder resumes.
    #[arg(long)]
    pub out: PathBuf,
    /// Seeds, `A..B` (half-open) or `A,B,C` (default: the suite's, else 0..5).
    #[arg(long)]
    pub seeds: Option<String>,
    /// Jobs at once; each gets cores / N threads.
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Where the jobs run.
    #[arg(long, value_enum, default_value_t = Backend::Local)]
    pub backend: Backend,
    /// Run only the jobs whose `SEQ/VARIANT/seedK` matches (`*` matches anything; without `*`,
    /// a substring). The tables still show every finished job.
    #[arg(long)]
    pub only: Option<String>,
    /// Compare every variant with this one (difference and Welch's t-test over the seeds).
    #[arg(long)]
    pub baseline: Option<String>,
    /// Folder the suite's sequence paths start from (default: $RODYN_DATA, else the suite's `data`).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Run nothing: write the tables from the jobs already finished.
    #[arg(long)]
    pub collect: bool,
    /// Run nothing: list the jobs (local; nothing generated), or write the Slurm job-array
    /// script and job list (slurm; synthetic sequences generated, for a later `sbatch`).
    #[arg(long)]
    pub dry_run: bool,
    /// Slurm: CPUs per array task (default: the suite's, else cores / --jobs).
    #[arg(long)]
    pub cpus_per_task: Option<usize>,
    /// Slurm: partition (default: the suite's, else the cluster's default).
    #[arg(long)]
    pub partition: Option<String>,
}

/// One job: one `rodyn run` of a sequence with a variant and a seed.
#[derive(Clone, Debug, PartialEq)]
pub struct Job {
    /// `SEQ/VARIANT/seedK`.
    pub id: String,
    pub sequence: String,
    pub variant: String,
    pub seed: u64,
    /// The run folder.
    pub dir: PathBuf,
    /// Arguments of `rodyn` (without --threads, which depends on where it runs).
    pub args: Vec<String>,
    /// The arguments relative to the bench folder (see [`spec`]).
    pub spec: Vec<String>,
}

impl Job {
    fn to_json(&self) -> Value {
        json!({"id": self.id, "sequence": self.sequence, "variant": self.variant, "seed": self.seed,
               "dir": self.dir.display().to_string(), "args": self.args, "spec": self.spec})
    }

    fn from_json(v: &Value) -> Option<Self> {
        Some(Self {
            id: v["id"].as_str()?.into(),
            sequence: v["sequence"].as_str()?.into(),
            variant: v["variant"].as_str()?.into(),
            seed: v["seed"].as_u64()?,
            dir: PathBuf::from(v["dir"].as_str()?),
            args: strings(&v["args"])?,
            spec: strings(&v["spec"])?,
        })
    }
}

fn strings(v: &Value) -> Option<Vec<String>> {
    v.as_array()?.iter().map(|a| a.as_str().map(str::to_owned)).collect()
}

/// What a job left in its folder.
#[derive(Clone, Debug, PartialEq)]
pub enum JobState {
    /// Never run, interrupted, or run with other arguments (the suite changed).
    Pending,
    Done,
    Failed(String),
}

/// The result file of a job (written after `rodyn run` exits).
const RESULT: &str = "bench.json";
/// The job's log (the run's stdout and stderr).
const LOG: &str = "bench.log";
/// The pid of a job's running `rodyn run`.
const PID: &str = "bench.pid";

/// The state of `job` from its folder.
pub fn job_state(job: &Job) -> JobState {
    let Some(r) = read_json(&job.dir.join(RESULT)) else { return JobState::Pending };
    // (Results written before the spec was recorded are matched by their arguments.)
    let same = if r["spec"].is_null() { r["args"] == json!(job.args) } else { r["spec"] == json!(job.spec) };
    if !same {
        return JobState::Pending;
    }
    match r["status"].as_str() {
        Some("ok") if job.dir.join("metrics.json").is_file() => JobState::Done,
        Some("failed") => JobState::Failed(r["error"].as_str().unwrap_or("?").into()),
        _ => JobState::Pending,
    }
}

fn write_json(path: &Path, v: &Value) -> Result<()> {
    let text = serde_json::to_string_pretty(v)? + "\n";
    rodyn_io::write_atomic(path, |w| w.write_all(text.as_bytes()))
        .with_context(|| format!("writing {}", path.display()))
}

/// `pattern` against `text`: `*` matches any run of characters; without `*`, a substring.
fn matches(pattern: &str, text: &str) -> bool {
    if !pattern.contains('*') {
        return text.contains(pattern);
    }
    let parts: Vec<&str> = pattern.split('*').collect();
    let (first, last) = (parts[0], parts[parts.len() - 1]);
    if !text.starts_with(first) || text.len() < first.len() + last.len() || !text.ends_with(last) {
        return false;
    }
    let mut rest = &text[first.len()..text.len() - last.len()];
    for p in &parts[1..parts.len() - 1] {
        match rest.find(p) {
            Some(i) => rest = &rest[i + p.len()..],
            None => return false,
        }
    }
    true
}

/// A job's name: `SEQ/VARIANT/seedK` (what `--only` matches).
fn job_id(sequence: &str, variant: &str, seed: u64) -> String {
    format!("{sequence}/{variant}/seed{seed}")
}

/// FNV-1a (64 bit): a stable name for a text.
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
}

/// A job's arguments with the bench folder written as `$BENCH`: what identifies the job, so
/// a bench folder moved elsewhere keeps its finished jobs. `--no-state` is left out: it changes
/// no result (jobs finished before it was passed stay finished).
fn spec(args: &[String], out: &Path) -> Vec<String> {
    let out = out.display().to_string();
    args.iter()
        .filter(|a| *a != "--no-state")
        .map(|a| a.strip_prefix(&out).map_or_else(|| a.clone(), |rest| format!("$BENCH{rest}")))
        .collect()
}

/// The commit this binary was built from (`+dirty` with uncommitted changes; build.rs).
fn commit() -> String {
    env!("RODYN_COMMIT").to_owned()
}

/// Generates the suite's synthetic sequences into OUT/data (once; reused while their table is
/// unchanged) and returns each sequence's folder.
fn sequence_dirs(suite: &Suite, out: &Path) -> Result<Vec<PathBuf>> {
    let mut dirs = Vec::new();
    for s in &suite.sequences {
        let syn = match &s.source {
            Source::Folder(d) => {
                dirs.push(std::fs::canonicalize(d).with_context(|| format!("sequence {}", d.display()))?);
                continue;
            }
            Source::Synth(syn) => syn,
        };
        let dir = out.join("data").join(&s.name);
        let marker = dir.join(".bench-synth");
        let spec = format!("{syn:?}\n");
        match std::fs::read_to_string(&marker) {
            Ok(t) if t == spec => {}
            Ok(_) => bail!(
                "sequence {}: {} was generated from another synth table; bench into a new --out (or delete that folder and its runs)",
                s.name,
                dir.display()
            ),
            Err(_) => {
                // Generated beside, then renamed: a killed generation leaves no half sequence.
                let tmp = out.join("data").join(format!(".{}.partial", s.name));
                for d in [&tmp, &dir] {
                    if d.exists() {
                        std::fs::remove_dir_all(d).with_context(|| format!("removing {}", d.display()))?;
                    }
                }
                eprintln!("rodyn bench: generating sequence {} ({} synth)", s.name, syn.preset);
                let args = SynthArgs {
                    preset: syn.preset.clone(),
                    out: tmp.clone(),
                    seed: syn.seed,
                    frames: syn.frames,
                    size: syn.size.clone().unwrap_or_else(|| "640x480".into()),
                    composite: syn.composite.clone(),
                    preview: false,
                    motion_blur: false,
                    exposure: false,
                    exact: syn.exact,
                    json: false,
                };
                crate::synth::make(&args).with_context(|| format!("generating sequence {}", s.name))?;
                std::fs::write(tmp.join(".bench-synth"), &spec)
                    .with_context(|| format!("writing in {}", tmp.display()))?;
                std::fs::rename(&tmp, &dir).with_context(|| format!("moving {} to {}", tmp.display(), dir.display()))?;
            }
        }
        dirs.push(dir);
    }
    Ok(dirs)
}

/// Every job of the suite at `seeds`, seed by seed (so early results cover every sequence).
fn jobs(suite: &Suite, out: &Path, seq_dirs: &[PathBuf], seeds: &[u64]) -> Result<Vec<Job>> {
    let variants = out.join("variants");
    std::fs::create_dir_all(&variants).with_context(|| format!("creating {}", variants.display()))?;
    let mut overlay = Vec::new();
    for v in &suite.variants {
        if v.settings.trim().is_empty() {
            overlay.push(None);
            continue;
        }
        // Named by its content: changed settings are other jobs, not the finished ones.
        let text = format!("# rodyn bench: the settings of variant {}\n{}", v.name, v.settings);
        let p = variants.join(format!("{}-{:016x}.toml", v.name, fnv1a(text.as_bytes())));
        if std::fs::read_to_string(&p).ok().as_deref() != Some(text.as_str()) {
            rodyn_io::write_atomic(&p, |w| w.write_all(text.as_bytes()))
                .with_context(|| format!("writing {}", p.display()))?;
        }
        overlay.push(Some(p));
    }
    let mut all = Vec::new();
    for &seed in seeds {
        for (s, dir) in suite.sequences.iter().zip(seq_dirs) {
            for (v, cfg) in suite.variants.iter().zip(&overlay) {
                let run_dir = out.join("runs").join(&s.name).join(&v.name).join(format!("seed{seed}"));
                let mut args: Vec<String> = vec!["run".into(), dir.display().to_string()];
                args.extend(["--out".into(), run_dir.display().to_string(), "--force".into(), "--eval".into()]);
                // A bench job is rerun whole, never resumed: no state to keep.
                args.push("--no-state".into());
                args.extend(["--seed".into(), seed.to_string()]);
                if let Some(c) = cfg {
                    args.extend(["--config".into(), c.display().to_string()]);
                }
                for (flag, value) in [("--preset", &s.preset), ("--frames", &s.frames)] {
                    if let Some(v) = value {
                        args.extend([flag.into(), v.clone()]);
                    }
                }
                if let Some(k) = s.stride {
                    args.extend(["--stride".into(), k.to_string()]);
                }
                if let Some(m) = &s.masks {
                    args.extend(["--masks".into(), dir.join(m).display().to_string()]);
                }
                args.extend(v.switches.iter().map(|s| format!("--{s}")));
                if !suite.mesh {
                    args.push("--no-mesh".into());
                }
                let spec = spec(&args, out);
                all.push(Job {
                    spec,
                    id: job_id(&s.name, &v.name, seed),
                    sequence: s.name.clone(),
                    variant: v.name.clone(),
                    seed,
                    dir: run_dir,
                    args,
                });
            }
        }
    }
    Ok(all)
}

/// How a job ended.
#[derive(Clone, Debug, PartialEq)]
pub enum Outcome {
    Ok,
    Failed(String),
    /// Stopped by the bench (Ctrl-C): no result written, so it runs again on resume.
    Interrupted,
}

/// The last lines of a job's log that say what went wrong.
fn error_of(log: &Path) -> String {
    let text = std::fs::read_to_string(log).unwrap_or_default();
    if let Some(e) = text.lines().rev().find(|l| l.starts_with("error:")) {
        return e.trim_start_matches("error:").trim().to_owned();
    }
    let tail: Vec<&str> = text.lines().rev().filter(|l| !l.trim().is_empty()).take(3).collect();
    tail.into_iter().rev().collect::<Vec<_>>().join(" / ")
}

/// Runs `job` with `threads` threads (its output into its log), then writes its result;
/// `stop` kills it.
pub fn run_job(exe: &Path, job: &Job, threads: usize, commit: &str, stop: &AtomicBool) -> Result<Outcome> {
    std::fs::create_dir_all(&job.dir).with_context(|| format!("creating {}", job.dir.display()))?;
    let result = job.dir.join(RESULT);
    if result.exists() {
        std::fs::remove_file(&result).with_context(|| format!("removing {}", result.display()))?;
    }
    let log_path = job.dir.join(LOG);
    let log = std::fs::File::create(&log_path).with_context(|| format!("creating {}", log_path.display()))?;
    let mut args = job.args.clone();
    args.extend(["--threads".into(), threads.to_string()]);
    let started = Instant::now();
    let mut child = Command::new(exe)
        .args(&args)
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        .spawn()
        .with_context(|| format!("starting {}", exe.display()))?;
    let pid_path = job.dir.join(PID);
    // From here on the child is stopped on every way out but its own end.
    let waited = (|| -> Result<Option<std::process::ExitStatus>> {
        std::fs::write(&pid_path, format!("{}\n", child.id()))
            .with_context(|| format!("writing {}", pid_path.display()))?;
        loop {
            if stop.load(Ordering::Relaxed) {
                return Ok(None);
            }
            if let Some(s) = child.try_wait().context("waiting for the run")? {
                return Ok(Some(s));
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    })();
    let status = match waited {
        Ok(Some(s)) => s,
        other => {
            let _ = child.kill();
            let _ = child.wait();
            let _ = std::fs::remove_file(&pid_path);
            return other.map(|_| Outcome::Interrupted);
        }
    };
    let _ = std::fs::remove_file(&pid_path);
    if stop.load(Ordering::Relaxed) {
        // A Ctrl-C at the terminal reaches the run too, which stops early: not a result.
        return Ok(Outcome::Interrupted);
    }
    let outcome = if !status.success() {
        Outcome::Failed(format!(
            "exit {}: {}",
            status.code().map_or("by signal".into(), |c| c.to_string()),
            error_of(&log_path)
        ))
    } else if !job.dir.join("metrics.json").is_file() {
        Outcome::Failed("the run wrote no metrics.json (does the sequence have ground truth?)".into())
    } else {
        Outcome::Ok
    };
    let (status_text, error) = match &outcome {
        Outcome::Ok => ("ok", Value::Null),
        Outcome::Failed(e) => ("failed", json!(e)),
        Outcome::Interrupted => unreachable!("returned above"),
    };
    let finished = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    write_json(
        &result,
        &json!({"status": status_text, "error": error, "exit_code": status.code(), "job_wall_s": started.elapsed().as_secs_f64(),
                "threads": threads, "commit": commit, "finished_unix_s": finished, "args": job.args, "spec": job.spec}),
    )?;
    Ok(outcome)
}

/// Is process `pid` alive and running a command line that contains `needle`? (`false` where
/// /proc is missing.)
fn alive_with(pid: u32, needle: &str) -> bool {
    std::fs::read(format!("/proc/{pid}/cmdline"))
        .map(|c| String::from_utf8_lossy(&c).replace('\0', " ").contains(needle))
        .unwrap_or(false)
}

/// Holds OUT for one bench at a time; released when dropped.
struct Lock(PathBuf);

impl Lock {
    fn take(out: &Path) -> Result<Self> {
        let p = out.join("bench.lock");
        for _ in 0..2 {
            // Created only if absent (O_EXCL): of two benches started at once, one gets it.
            match std::fs::OpenOptions::new().write(true).create_new(true).open(&p) {
                Ok(mut f) => {
                    writeln!(f, "{}", std::process::id()).with_context(|| format!("writing {}", p.display()))?;
                    return Ok(Self(p));
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    let pid = std::fs::read_to_string(&p).ok().and_then(|t| t.trim().parse::<u32>().ok());
                    if let Some(pid) = pid.filter(|&pid| alive_with(pid, "bench")) {
                        bail!("{}: another rodyn bench (pid {pid}) works in this folder", out.display());
                    }
                    // Left by a bench that was killed: taken over.
                    let _ = std::fs::remove_file(&p);
                }
                Err(e) => return Err(e).with_context(|| format!("creating {}", p.display())),
            }
        }
        bail!("{}: could not take the bench lock", p.display())
    }
}

impl Drop for Lock {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// Kills the runs a killed bench left behind (their pid file names a live `rodyn run` of the
/// job's folder), so no job runs twice at once.
fn reap_orphans(jobs: &[Job]) {
    for j in jobs {
        let p = j.dir.join(PID);
        let Some(pid) = std::fs::read_to_string(&p).ok().and_then(|t| t.trim().parse::<u32>().ok()) else { continue };
        if alive_with(pid, &j.dir.display().to_string()) {
            eprintln!("rodyn bench: stopping {} (pid {pid}), left running by an earlier bench", j.id);
            let _ = Command::new("kill").args(["-9", &pid.to_string()]).status();
            for _ in 0..50 {
                if !alive_with(pid, &j.dir.display().to_string()) {
                    break;
                }
                std::thread::sleep(Duration::from_millis(100));
            }
        }
        let _ = std::fs::remove_file(&p);
    }
}

/// The machine's cores.
fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// A stop flag raised by Ctrl-C and SIGTERM.
fn stop_flag() -> Arc<AtomicBool> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        let _ = signal_hook::flag::register(sig, Arc::clone(&stop));
    }
    stop
}

fn minutes(s: f64) -> String {
    if s < 90.0 {
        format!("{s:.0} s")
    } else if s < 5400.0 {
        format!("{:.0} min", s / 60.0)
    } else {
        format!("{:.1} h", s / 3600.0)
    }
}

/// How often the progress line is written: every 2 s on a terminal (rewritten in place),
/// every 30 s into a log.
fn progress_every() -> Duration {
    Duration::from_secs(if std::io::stderr().is_terminal() { 2 } else { 30 })
}

/// The progress line: in place on a terminal, one line each into a log.
fn progress_line(text: &str) {
    if std::io::stderr().is_terminal() {
        eprint!("\r{text}   ");
    } else {
        eprintln!("{text}");
    }
}

/// Runs `pending` on `workers` local workers; returns whether it was interrupted.
fn run_local(pending: Vec<Job>, workers: usize, commit: &str, stop: &Arc<AtomicBool>) -> Result<bool> {
    let exe = std::env::current_exe().context("finding the rodyn binary")?;
    let total = pending.len();
    let threads = (cores() / workers).max(1);
    eprintln!("rodyn bench: {total} jobs to run, {workers} at once, {threads} thread(s) each");
    let queue = Arc::new(Mutex::new(VecDeque::from(pending)));
    let (tx, rx) = mpsc::channel::<(Job, Result<Outcome>, f64)>();
    let running = Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let mut handles = Vec::new();
    for _ in 0..workers {
        let (queue, tx, stop, running, exe, commit) =
            (Arc::clone(&queue), tx.clone(), Arc::clone(stop), Arc::clone(&running), exe.clone(), commit.to_owned());
        handles.push(std::thread::spawn(move || loop {
            if stop.load(Ordering::Relaxed) {
                break;
            }
            let Some(job) = queue.lock().map(|mut q| q.pop_front()).unwrap_or(None) else { break };
            running.fetch_add(1, Ordering::Relaxed);
            let t = Instant::now();
            let r = run_job(&exe, &job, threads, &commit, &stop);
            running.fetch_sub(1, Ordering::Relaxed);
            if tx.send((job, r, t.elapsed().as_secs_f64())).is_err() {
                break;
            }
        }));
    }
    drop(tx);
    let started = Instant::now();
    let (mut done, mut failed, mut interrupted, mut busy_s) = (0usize, 0usize, false, 0.0f64);
    let mut last_line = Instant::now();
    loop {
        match rx.recv_timeout(Duration::from_millis(500)) {
            Ok((job, r, secs)) => match r {
                Ok(Outcome::Ok) => {
                    done += 1;
                    busy_s += secs;
                }
                Ok(Outcome::Failed(e)) => {
                    failed += 1;
                    busy_s += secs;
                    eprintln!("rodyn bench: {} failed: {e} (log: {})", job.id, job.dir.join(LOG).display());
                }
                Ok(Outcome::Interrupted) => interrupted = true,
                Err(e) => {
                    failed += 1;
                    eprintln!("rodyn bench: {} could not run: {e:#}", job.id);
                }
            },
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        }
        if last_line.elapsed() >= progress_every() {
            last_line = Instant::now();
            let finished = done + failed;
            let eta = if finished > 0 {
                format!(", ETA {}", minutes(busy_s / finished as f64 * (total - finished) as f64 / workers as f64))
            } else {
                String::new()
            };
            progress_line(&format!(
                "rodyn bench: {finished}/{total} finished ({failed} failed), {} running, {}{eta}",
                running.load(Ordering::Relaxed),
                minutes(started.elapsed().as_secs_f64())
            ));
        }
    }
    for h in handles {
        let _ = h.join();
    }
    progress_line(&format!(
        "rodyn bench: {}/{total} finished ({failed} failed) in {}",
        done + failed,
        minutes(started.elapsed().as_secs_f64())
    ));
    if std::io::stderr().is_terminal() {
        eprintln!();
    }
    Ok(interrupted || stop.load(Ordering::Relaxed))
}

pub fn run(args: &BenchArgs) -> Result<()> {
    if args.jobs == 0 || args.jobs > 1024 {
        bail!("--jobs {}: between 1 and 1024", args.jobs);
    }
    let suite = Suite::load(&args.suite, args.data.as_deref())?;
    let seeds = match (&args.seeds, &suite.seeds) {
        (Some(s), _) => suite::parse_seeds(s).context("--seeds")?,
        (None, Some(s)) => s.clone(),
        (None, None) => (0..5).collect(),
    };
    if let Some(b) = &args.baseline {
        if !suite.variants.iter().any(|v| &v.name == b) {
            let names: Vec<&str> = suite.variants.iter().map(|v| v.name.as_str()).collect();
            bail!("--baseline {b}: the suite has no such variant ({})", names.join(", "));
        }
    }
    if args.out.exists() && !args.out.is_dir() {
        bail!("--out {}: exists and is not a folder", args.out.display());
    }
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let out = std::fs::canonicalize(&args.out).with_context(|| format!("--out {}", args.out.display()))?;
    // --collect only reads the jobs (and writes the tables atomically): allowed beside a bench.
    let lock = if args.collect { None } else { Some(Lock::take(&out)?) };
    if let Some(p) = &args.only {
        // Checked on the jobs' names before anything is generated.
        let any = seeds.iter().any(|k| {
            suite.sequences.iter().any(|s| suite.variants.iter().any(|v| matches(p, &job_id(&s.name, &v.name, *k))))
        });
        if !any {
            bail!("--only {p}: no job matches (jobs are named SEQ/VARIANT/seedK)");
        }
    }
    let listing = args.dry_run && args.backend == Backend::Local;
    let seq_dirs = if args.collect || listing {
        // Nothing is generated: the folders the jobs were run on.
        suite
            .sequences
            .iter()
            .map(|s| match &s.source {
                Source::Folder(d) => std::fs::canonicalize(d).unwrap_or_else(|_| {
                    eprintln!(
                        "rodyn bench: warning: sequence {} is not at {}; its jobs count as not run",
                        s.name,
                        d.display()
                    );
                    d.clone()
                }),
                Source::Synth(_) => out.join("data").join(&s.name),
            })
            .collect()
    } else {
        sequence_dirs(&suite, &out)?
    };
    let all = jobs(&suite, &out, &seq_dirs, &seeds)?;
    if listing {
        let mut stdout = std::io::stdout().lock();
        for j in all.iter().filter(|j| args.only.as_deref().is_none_or(|p| matches(p, &j.id))) {
            // A closed pipe (`| head`) ends the listing.
            if writeln!(stdout, "{}\t{:?}\trodyn {}", j.id, job_state(j), j.args.join(" ")).is_err() {
                break;
            }
        }
        return Ok(());
    }
    let commit = commit();
    let mut interrupted = false;
    if !args.collect {
        let chosen: Vec<&Job> = all.iter().filter(|j| args.only.as_deref().is_none_or(|p| matches(p, &j.id))).collect();
        if chosen.is_empty() {
            bail!("--only {}: no job matches (jobs are named SEQ/VARIANT/seedK)", args.only.as_deref().unwrap_or(""));
        }
        let states: Vec<JobState> = chosen.iter().map(|j| job_state(j)).collect();
        let finished = states.iter().filter(|s| **s == JobState::Done).count();
        let retried = states.iter().filter(|s| matches!(s, JobState::Failed(_))).count();
        let pending: Vec<Job> =
            chosen.iter().zip(&states).filter(|(_, s)| **s != JobState::Done).map(|(j, _)| (*j).clone()).collect();
        eprintln!(
            "rodyn bench: {} jobs ({} sequences x {} variants x {} seeds{}); {finished} finished earlier, {retried} failed earlier (run again)",
            chosen.len(),
            suite.sequences.len(),
            suite.variants.len(),
            seeds.len(),
            if args.only.is_some() { ", --only" } else { "" }
        );
        let stop = stop_flag();
        if !pending.is_empty() {
            match args.backend {
                Backend::Local => {
                    reap_orphans(&pending);
                    let workers = args.jobs.min(pending.len());
                    interrupted = run_local(pending, workers, &commit, &stop)?;
                }
                Backend::Slurm => {
                    let opts = slurm::Options {
                        tasks_at_once: args.jobs,
                        cpus_per_task: args
                            .cpus_per_task
                            .or(suite.slurm.cpus_per_task)
                            .unwrap_or((cores() / args.jobs).max(1)),
                        partition: args.partition.clone().or(suite.slurm.partition.clone()),
                        mem: suite.slurm.mem.clone(),
                        time: suite.slurm.time.clone(),
                        extra: suite.slurm.extra.clone(),
                    };
                    match slurm::run(&out, &pending, &opts, args.dry_run, &stop)? {
                        slurm::Ended::DryRun => return Ok(()),
                        slurm::Ended::Interrupted => interrupted = true,
                        slurm::Ended::Finished => {}
                    }
                }
            }
        }
    }
    let mut again = format!("rodyn bench {} --out {} --collect", args.suite.display(), args.out.display());
    if let Some(s) = &args.seeds {
        again += &format!(" --seeds {s}");
    }
    if let Some(b) = &args.baseline {
        again += &format!(" --baseline {b}");
    }
    let table = collect::collect(&suite, &out, &all, &seeds, args.baseline.as_deref(), &again)?;
    println!("{table}");
    eprintln!(
        "rodyn bench: results in {}, {} and {}",
        out.join("results.csv").display(),
        out.join("summary.md").display(),
        out.join("report.html").display()
    );
    if interrupted {
        eprintln!("rodyn bench: interrupted; the same command continues where it stopped");
        drop(lock);
        std::process::exit(130);
    }
    Ok(())
}

/// Arguments of the hidden `rodyn bench-task`: one job of a Slurm array.
#[derive(Args, Debug)]
pub struct TaskArgs {
    /// The job list (OUT/slurm/jobs-N.json).
    pub jobs: PathBuf,
    /// The job's index in it (`$SLURM_ARRAY_TASK_ID`).
    pub index: usize,
}

/// Runs one job of a Slurm array with the task's CPUs.
pub fn run_task(args: &TaskArgs) -> Result<()> {
    let list = read_json(&args.jobs).with_context(|| format!("reading the job list {}", args.jobs.display()))?;
    let entry = list["jobs"].as_array().and_then(|a| a.get(args.index));
    let job =
        entry.and_then(Job::from_json).with_context(|| format!("{}: no job {}", args.jobs.display(), args.index))?;
    let threads = std::env::var("SLURM_CPUS_PER_TASK").ok().and_then(|c| c.parse().ok()).unwrap_or_else(cores);
    let exe = std::env::current_exe().context("finding the rodyn binary")?;
    let commit = list["commit"].as_str().unwrap_or("unknown").to_owned();
    if job_state(&job) == JobState::Done {
        // A task rerun by Slurm (requeue) after its job finished.
        eprintln!("rodyn bench-task: {} finished earlier", job.id);
        return Ok(());
    }
    eprintln!("rodyn bench-task: {} with {threads} thread(s)", job.id);
    match run_job(&exe, &job, threads, &commit, &stop_flag())? {
        Outcome::Ok => Ok(()),
        Outcome::Failed(e) => bail!("{}: {e}", job.id),
        Outcome::Interrupted => bail!("{}: stopped", job.id),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn patterns() {
        assert!(matches("tum", "tum_rpy/default/seed0"));
        assert!(matches("*/default/*", "tum_rpy/default/seed0"));
        assert!(matches("tum*seed0", "tum_rpy/default/seed0"));
        assert!(!matches("tum*seed1", "tum_rpy/default/seed0"));
        assert!(!matches("bonn*", "tum_rpy/default/seed0"));
        assert!(matches("*", "x"));
        assert!(!matches("ab*ba", "aba"));
    }

    /// A job's identity is its arguments with the bench folder as `$BENCH`, without
    /// `--no-state`: a job finished by a build that did not pass it is still finished.
    #[test]
    fn the_spec_leaves_out_the_folder_and_no_state() {
        let out = Path::new("/b");
        let args: Vec<String> = ["run", "/d/tum", "--out", "/b/runs/t/v/seed0", "--force", "--no-state", "--seed", "0"]
            .map(String::from)
            .into();
        let old: Vec<String> = args.iter().filter(|a| *a != "--no-state").cloned().collect();
        assert_eq!(spec(&args, out), ["run", "/d/tum", "--out", "$BENCH/runs/t/v/seed0", "--force", "--seed", "0"]);
        assert_eq!(spec(&args, out), spec(&old, out));
    }
}
