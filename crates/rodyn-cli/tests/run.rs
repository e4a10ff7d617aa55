//! `rodyn run` and `rodyn mesh` end to end on a small synthetic sequence: every output, a rerun
//! from OUT/config.toml giving the same trajectory, masks, and bad input (clear error, non-zero
//! exit, no panic, nothing half-written).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn rodyn(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_rodyn")).args(args).output().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A fresh folder for one test, removed when the test passes (kept when it fails).
fn temp_dir(name: &str) -> rodyn_testdata::TestDir {
    rodyn_testdata::TestDir::new(&format!("run-{name}"))
}

fn assert_clean_failure(o: &Output, expect: &[&str]) {
    let err = stderr(o);
    assert!(!o.status.success(), "expected failure, got success: {err}");
    assert!(!err.contains("panicked"), "panic: {err}");
    for e in expect {
        assert!(err.contains(e), "stderr lacks `{e}`: {err}");
    }
}

/// A synthetic `preset` sequence of `frames` frames at 160x120 with exact ground truth in `dir`.
fn synth(dir: &Path, preset: &str, frames: usize) {
    let frames = frames.to_string();
    let args = ["synth", "--preset", preset, "--frames", &frames, "--size", "160x120", "--exact", "--out"];
    let o = rodyn(&[&args[..], &[dir.to_str().unwrap()]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
}

/// A 12-frame 160x120 walking_xyz sequence (people walking; exact sensor) in `dir/walking`,
/// made for each test that needs it (0.4 s), so it goes with the test's folder.
fn sequence(dir: &Path) -> PathBuf {
    let seq = dir.join("walking");
    synth(&seq, "walking_xyz", 12);
    seq
}

/// A quick configuration (the full loop, few iterations and rays).
fn small_config(dir: &Path) -> PathBuf {
    let p = dir.join("small.toml");
    std::fs::write(
        &p,
        "threads = 2\n[preprocess]\nscale = 1.0\n[map]\nlog2_table_size = 14\n[tracking]\niterations = 6\nrays = 256\nborder_px = 8\n\
         [mapping]\niterations = 5\nrays = 512\nkeyframe_rays = 1500\nfirst_frame_iterations = 60\nfirst_frame_fit_iterations = 0\nfirst_frame_rays = 512\nsmoothness_every = 5\n\
         [mesh]\nvoxel_m = 0.06\n",
    )
    .unwrap();
    p
}

fn run_args<'a>(seq: &'a str, out: &'a str, cfg: &'a str) -> Vec<&'a str> {
    vec!["run", seq, "--out", out, "--config", cfg]
}

#[test]
fn a_run_writes_every_output_and_repeats_from_its_config() {
    let dir = temp_dir("full");
    let cfg = small_config(&dir);
    let walking = sequence(&dir);
    let (seq, out) = (walking.to_str().unwrap(), dir.join("out"));
    let masks = walking.join("gt/masks");
    let mut args = run_args(seq, out.to_str().unwrap(), cfg.to_str().unwrap());
    args.extend(["--eval", "--masks", masks.to_str().unwrap()]);
    let o = rodyn(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("ATE RMSE") && text.contains("s per frame"), "{text}");
    // The printed figures are metrics.json's, and the run tracked: people walk through these
    // 12 frames, masked by their ground truth (about 1.5 cm; a lost track is tens of cm).
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    let ate = m["ate_rmse_m"].as_f64().unwrap();
    assert!(text.contains(&format!("ATE RMSE {:.2} cm", 100.0 * ate)), "{text}\n{m}");
    assert!(ate < 0.05, "ATE {ate} m");
    for k in ["rpe_trans_m", "rpe_rot_deg", "path_length_ratio"] {
        let v = m[k].as_f64().unwrap_or_else(|| panic!("{k}: {m}"));
        assert!(v.is_finite() && v > 0.0, "{k} = {v}");
    }
    assert!(text.contains(&format!("RPE {:.2} mm", 1000.0 * m["rpe_trans_m"].as_f64().unwrap())), "{text}");
    // Trajectory (TUM, every frame), timing, metrics, map, mesh, resolved config.
    let traj = rodyn_io::Trajectory::read_tum(out.join("trajectory.txt")).unwrap();
    assert_eq!(traj.len(), 12);
    let timing: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("timing.json")).unwrap()).unwrap();
    let frames = timing["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 12);
    assert!(frames.iter().skip(1).all(|f| f["tracking_ms"].as_f64().unwrap() > 0.0));
    assert!(frames.iter().any(|f| f["moving_fraction"].as_f64().unwrap() > 0.01), "the gt masks were used");
    // The pose at processing time: frame 0 at the identity, the last frame (no bundle adjustment
    // after it) where the trajectory has it; edge tracking's pose on the frames after the first.
    let pose = |f: &serde_json::Value, k: &str| -> Vec<f64> {
        f[k].as_array().unwrap_or_else(|| panic!("{k} missing: {f}")).iter().map(|v| v.as_f64().unwrap()).collect()
    };
    assert_eq!(pose(&frames[0], "pose"), [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
    assert!(frames[0]["edge_pose"].is_null() && frames.iter().skip(1).all(|f| pose(f, "edge_pose").len() == 7));
    let (last, written) = (pose(&frames[11], "pose"), traj.poses[11].world_from_cam.to_tum());
    assert_eq!(last.len(), 7, "{last:?}");
    assert!(last.iter().zip(written).all(|(a, b)| (a - b).abs() < 1e-9), "{last:?} against {written:?}");
    // Render tracking's diagnostics: the start loss's terms add up to it; the step it took
    // from its start (the edge pose) and its ray counts.
    let tracked: Vec<_> = frames.iter().skip(1).filter(|f| !f["tracking_start_loss"].is_null()).collect();
    assert!(tracked.len() >= 2, "render tracking ran on the keyframes at least");
    for f in tracked {
        let terms = &f["tracking_start_terms"];
        let sum: f64 = ["rgb", "depth", "free_space", "sdf_middle", "sdf_tail"]
            .iter()
            .map(|k| terms[*k].as_f64().unwrap_or_else(|| panic!("{k} missing: {f}")))
            .sum();
        let start = f["tracking_start_loss"].as_f64().unwrap();
        assert!((sum - start).abs() <= 1e-6 * start.max(1e-9), "{f}");
        // A refinement of the edge pose: millimetres, not a jump (and never NaN).
        let (cm, deg) = (f["tracking_moved_cm"].as_f64().unwrap(), f["tracking_moved_deg"].as_f64().unwrap());
        assert!((0.0..5.0).contains(&cm) && (0.0..5.0).contains(&deg), "{f}");
        // (Valid rays at the kept pose, outliers and rays without a surface at the start.)
        let count = |k: &str| f[k].as_u64().unwrap_or_else(|| panic!("{k} missing: {f}"));
        let valid = count("tracking_valid_rays");
        assert!(valid > 0 && valid <= 256 && count("tracking_start_outliers") < 256, "{f}");
        assert!(count("tracking_start_no_surface") <= 256, "{f}");
        // The kept pose is one the iterations evaluated.
        assert!(count("tracking_best_iteration") < count("tracking_iterations"), "{f}");
    }
    let metrics: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    for k in [
        "ate_rmse_m",
        "ate_mean_m",
        "ate_median_m",
        "ate_std_m",
        "ate_max_m",
        "pairs",
        "seconds_per_frame",
        "tracking_ms_mean",
        "mapping_ms_mean",
        "first_frame_s",
        "first_frame_samples",
        "peak_rss_mb",
    ] {
        assert!(metrics[k].as_f64().is_some(), "metrics.json lacks {k}: {metrics}");
    }
    // Frame 0's cost in field samples: at least one per first-frame ray and iteration.
    assert!(metrics["first_frame_samples"].as_f64().unwrap() >= 60.0 * 512.0, "{metrics}");
    assert_eq!(metrics["pairs"].as_f64(), Some(12.0));
    // The speed figures: a keyframe's flow-warp and depth-check time is part of its mask time
    // and 0 elsewhere; with given masks the network never ran, so its median is null.
    for f in frames.iter().skip(1) {
        let (k, all) = (f["keyframe_mask_ms"].as_f64().unwrap(), f["mask_ms"].as_f64().unwrap());
        let keyframe = f["keyframe"].as_bool().unwrap();
        assert!(if keyframe { k > 0.0 && k <= all } else { k == 0.0 }, "{f}");
    }
    for k in ["edge_ms_median_non_keyframes", "keyframe_mask_ms_median"] {
        assert!(metrics[k].as_f64().is_some_and(|v| v > 0.0), "metrics.json lacks {k}: {metrics}");
    }
    assert!(metrics["segment_ms_median"].is_null(), "{metrics}");
    // The synthetic sequence has its static mesh: reconstruction metrics are in too.
    let accuracy = metrics["recon_accuracy_cm"].as_f64().unwrap();
    let ratio = metrics["recon_completion_ratio_pct"].as_f64().unwrap();
    assert!(accuracy > 0.0 && accuracy < 20.0 && ratio > 10.0 && ratio <= 100.0, "{metrics}");
    let mesh = rodyn_io::PlyMesh::read(&out.join("mesh.ply")).unwrap();
    assert!(
        mesh.faces.len() > 100 && mesh.normals.len() == mesh.vertices.len() && mesh.colors.len() == mesh.vertices.len()
    );
    assert!(out.join("map/field.rfld").is_file() && out.join("map/map.toml").is_file());
    // Motion masks at the input size, named as the colour images; the gt masks' people are in.
    let masks_out: Vec<_> = std::fs::read_dir(out.join("masks")).unwrap().map(|e| e.unwrap().path()).collect();
    assert_eq!(masks_out.len(), 12);
    let mut moving = 0;
    for p in &masks_out {
        let m = rodyn_io::image_io::read_gray8(p).unwrap();
        assert_eq!((m.width(), m.height()), (160, 120));
        moving += m.data().iter().filter(|&&v| v != 0).count();
    }
    assert!(moving > 12 * 100, "{moving} moving pixels");
    // Scored against the ground truth they came from (the motion estimate, before the loop's
    // 4 px dilation: the given masks themselves, but for the 8 px crop border, which takes the
    // nearest processed pixel's value, and the parts' additions). Measured: IoU 0.89, recall
    // 0.93, precision 0.96.
    let o = rodyn(&[
        "eval",
        "masks",
        "--est",
        out.join("masks").to_str().unwrap(),
        "--gt",
        masks.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_str(String::from_utf8_lossy(&o.stdout).trim()).unwrap();
    let iou = j["iou_mean"].as_f64().unwrap();
    let (recall, precision) = (j["recall_mean"].as_f64().unwrap(), j["precision_mean"].as_f64().unwrap());
    assert!(iou > 0.8 && recall > 0.85 && precision > 0.85 && j["frames"].as_u64().unwrap() >= 6, "{j}");
    let o = rodyn(&["eval", "masks", "--est", dir.to_str().unwrap(), "--gt", masks.to_str().unwrap()]);
    assert_clean_failure(&o, &["no PNG masks"]);
    assert!(out.join("mesh_preview.png").is_file());
    // A run's masks are named as the colour images: they serve as --masks of another run.
    let reuse = dir.join("reuse");
    let mut args = run_args(seq, reuse.to_str().unwrap(), cfg.to_str().unwrap());
    let own = out.join("masks");
    args.extend(["--masks", own.to_str().unwrap(), "--frames", "0..3", "--no-mesh"]);
    let o = rodyn(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let first = std::fs::read_dir(reuse.join("masks")).unwrap().count();
    assert_eq!(first, 3);
    // Frame 0 has nothing but its given mask: the reused run finds exactly what the first
    // one wrote (no second dilation).
    let name = |d: &Path| {
        let mut v: Vec<_> = std::fs::read_dir(d).unwrap().map(|e| e.unwrap().path()).collect();
        v.sort();
        v[0].clone()
    };
    let (a, b) = (name(&own), name(&reuse.join("masks")));
    assert_eq!(a.file_name(), b.file_name());
    let (a, b) = (rodyn_io::image_io::read_gray8(&a).unwrap(), rodyn_io::image_io::read_gray8(&b).unwrap());
    assert!(a.data().iter().any(|&v| v != 0) && a.data() == b.data(), "frame 0's mask changed when reused");
    // --mask-parts, with the network, the flow window and the depth check: a PNG per part and
    // frame; what a part kept (255) is in the run's mask.
    let parts = dir.join("parts");
    let mut args = run_args(seq, parts.to_str().unwrap(), cfg.to_str().unwrap());
    args.extend(["--frames", "0..8", "--no-mesh", "--mask-parts"]);
    let o = rodyn(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let count = |part: &str| std::fs::read_dir(parts.join("mask_parts").join(part)).map_or(0, |d| d.count());
    assert_eq!(count("network"), 8, "the network runs on every frame");
    assert_eq!(
        (count("flow"), count("depth")),
        (1, 1),
        "flow and depth check on keyframe 5 (keyframe 0 has no window)"
    );
    assert_eq!(count("carried"), 2, "keyframe 5's parts carried to frames 6 and 7 (keyframe 0 has none)");
    assert!(count("seen") <= 2, "seen-through space needs two keyframes: frames 6 and 7 at most");
    // A part that never fired has no folder. The parts other than the network's have no speck
    // after their trim: regions under MotionConfig::min_region_share (0.002) of the processed 144x104
    // image are dropped before the map check (kept or vetoed: 255 or 170; the input-size PNGs
    // repeat each processed pixel at least once).
    let min_px = (0.002f64 * 144.0 * 104.0).ceil() as usize;
    let mut kept_regions = 0;
    for part in rodyn_slam::MaskParts::NAMES.into_iter().filter(|&p| count(p) > 0) {
        for e in std::fs::read_dir(parts.join("mask_parts").join(part)).unwrap() {
            let p = e.unwrap().path();
            let img = rodyn_io::image_io::read_gray8(&p).unwrap();
            let run_mask = rodyn_io::image_io::read_gray8(&parts.join("masks").join(p.file_name().unwrap())).unwrap();
            assert_eq!((img.width(), img.height()), (run_mask.width(), run_mask.height()), "{}", p.display());
            for (&v, &m) in img.data().iter().zip(run_mask.data()) {
                assert!([0, 85, 170, 255].contains(&v), "{}: value {v}", p.display());
                assert!(v != 255 || m == 255, "{}: kept but not in the run's mask", p.display());
            }
            kept_regions += usize::from(img.data().contains(&255));
            if part == "network" {
                continue;
            }
            let trimmed = rodyn_geom::Image::from_fn(img.width(), img.height(), |x, y| img[(x, y)] >= 170);
            let (_, specks) = rodyn_slam::motion::drop_small_regions(&trimmed, min_px);
            assert_eq!(specks, 0, "{}: regions under {min_px} px after the trim", p.display());
        }
    }
    assert!(kept_regions > 0, "some part kept something");
    // The resolved config repeats the run: the same trajectory, byte for byte.
    let again = dir.join("again");
    let resolved = out.join("config.toml");
    let mut args = run_args(seq, again.to_str().unwrap(), resolved.to_str().unwrap());
    args.extend(["--masks", masks.to_str().unwrap(), "--no-mesh"]);
    let o = rodyn(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        std::fs::read(out.join("trajectory.txt")).unwrap(),
        std::fs::read(again.join("trajectory.txt")).unwrap()
    );
    // rodyn render: colour, depth and a sheet beside the input frame, from the saved map.
    let o = rodyn(&["render", out.to_str().unwrap(), "--seq", seq, "--frames", "3..5", "--size", "80x60"]);
    assert!(o.status.success(), "{}", stderr(&o));
    for name in ["000003_rgb.png", "000004_depth.png", "000004_sheet.png"] {
        assert!(out.join("render").join(name).is_file(), "{name}");
    }
    let depth = rodyn_io::image_io::read_depth_raw(&out.join("render/000003_depth.png")).unwrap();
    assert_eq!((depth.width(), depth.height()), (80, 60));
    assert!(depth.data().iter().filter(|&&d| d > 0).count() > 80 * 60 / 2, "the map renders depth over the view");
    assert_clean_failure(&rodyn(&["render", out.to_str().unwrap(), "--size", "3x3"]), &["--size 3x3"]);
    // rodyn mesh re-extracts from the saved map.
    let m2 = dir.join("m2.ply");
    let o = rodyn(&["mesh", out.join("map").to_str().unwrap(), "--voxel", "0.08", "--out", m2.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(rodyn_io::PlyMesh::read(&m2).unwrap().faces.len() > 50);
    // An earlier run's folder may be overwritten; another folder may not (without --force).
    let o = rodyn(
        &[&run_args(seq, out.to_str().unwrap(), cfg.to_str().unwrap())[..], &["--frames", "0..2", "--no-mesh"]]
            .concat(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let other = dir.join("other");
    std::fs::create_dir_all(&other).unwrap();
    std::fs::write(other.join("keep.txt"), "mine").unwrap();
    let o = rodyn(&run_args(seq, other.to_str().unwrap(), cfg.to_str().unwrap()));
    assert_clean_failure(&o, &["not empty", "--force"]);
    assert_eq!(std::fs::read_to_string(other.join("keep.txt")).unwrap(), "mine");
}

#[test]
fn bad_input_is_a_clear_error() {
    let dir = temp_dir("bad");
    let cfg = small_config(&dir);
    let walking = sequence(&dir);
    let seq = walking.to_str().unwrap();
    let out = dir.join("out");
    let base = run_args(seq, out.to_str().unwrap(), cfg.to_str().unwrap());
    // --frames out of range, empty.
    let o = rodyn(&[&base[..], &["--frames", "40..50"]].concat());
    assert_clean_failure(&o, &["--frames 40..50", "12 frames"]);
    let o = rodyn(&[&base[..], &["--frames", "5..5"]].concat());
    assert_clean_failure(&o, &["empty"]);
    // A bad config key and a bad value.
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, "[tracking]\niteratons = 3\n").unwrap();
    let o = rodyn(&run_args(seq, out.to_str().unwrap(), bad.to_str().unwrap()));
    assert_clean_failure(&o, &["bad.toml", "iteratons"]);
    std::fs::write(&bad, "[mapping]\nlr = -0.1\n").unwrap();
    let o = rodyn(&run_args(seq, out.to_str().unwrap(), bad.to_str().unwrap()));
    assert_clean_failure(&o, &["mapping.lr"]);
    // --masks missing a frame: names the frame and the folder.
    let masks = dir.join("masks");
    std::fs::create_dir_all(&masks).unwrap();
    for e in std::fs::read_dir(walking.join("gt/masks")).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), masks.join(e.file_name())).unwrap();
    }
    let listed = std::fs::read_to_string(walking.join("gt/masks.txt")).unwrap();
    std::fs::write(masks.join("masks.txt"), &listed).unwrap();
    let victim = listed.lines().filter(|l| !l.starts_with('#')).nth(3).unwrap().split_whitespace().nth(1).unwrap();
    std::fs::remove_file(masks.join(Path::new(victim).file_name().unwrap())).unwrap();
    let o = rodyn(&[&base[..], &["--masks", masks.to_str().unwrap(), "--no-mesh"]].concat());
    assert_clean_failure(&o, &["mask of frame 3"]);
    // The frames before the failing one are kept.
    assert_eq!(rodyn_io::Trajectory::read_tum(out.join("trajectory.txt")).unwrap().len(), 3);
    assert!(out.join("timing.json").is_file() && out.join("map/field.rfld").is_file());
    // Unknown preset.
    let o = rodyn(&[&base[..], &["--preset", "kitti"]].concat());
    assert_clean_failure(&o, &["kitti", "tum, bonn, synthetic"]);
    // --first-pose gt on a sequence without ground truth.
    let no_gt = dir.join("no_gt");
    copy_dir(&walking, &no_gt);
    std::fs::remove_file(no_gt.join("groundtruth.txt")).unwrap();
    let fresh = dir.join("fresh");
    let o = rodyn(
        &[
            &run_args(no_gt.to_str().unwrap(), fresh.to_str().unwrap(), cfg.to_str().unwrap())[..],
            &["--first-pose", "gt"],
        ]
        .concat(),
    );
    assert_clean_failure(&o, &["--first-pose gt", "no ground-truth pose"]);
    assert!(!fresh.exists(), "nothing written before the run could start");
    // rodyn mesh: a missing map, a corrupt map.toml, a corrupt field, a bad voxel.
    let ply = dir.join("m.ply");
    let mesh = |map: &Path, voxel: &str| {
        rodyn(&["mesh", map.to_str().unwrap(), "--voxel", voxel, "--out", ply.to_str().unwrap()])
    };
    assert_clean_failure(&mesh(&dir.join("nowhere"), "0.05"), &["map.toml"]);
    let map = dir.join("map");
    std::fs::create_dir_all(&map).unwrap();
    std::fs::write(map.join("map.toml"), "version = 1\n[camera]\nwidth = 10\n").unwrap();
    assert_clean_failure(&mesh(&map, "0.05"), &["map.toml", "height"]);
    std::fs::write(
        map.join("map.toml"),
        "version = 1\n[camera]\nwidth = 16\nheight = 12\nfx = 10.0\nfy = 10.0\ncx = 8.0\ncy = 6.0\n",
    )
    .unwrap();
    std::fs::write(map.join("field.rfld"), b"RODYNFLD garbage").unwrap();
    assert_clean_failure(&mesh(&map, "0.05"), &["field.rfld"]);
    // A map.toml camera of absurd size is refused when read (it overflowed w * h in render).
    let huge = "version = 1\n[camera]\nwidth = 1e10\nheight = 12\nfx = 10.0\nfy = 10.0\ncx = 8.0\ncy = 6.0\n";
    std::fs::write(map.join("map.toml"), huge).unwrap();
    assert_clean_failure(&mesh(&map, "0.05"), &["map.toml", "width", "1..=32768"]);
    // rodyn report --views beyond any use (it overflowed 2 * views).
    let o = rodyn(&["report", out.to_str().unwrap(), "--views", "9223372036854775808"]);
    assert_clean_failure(&o, &["--views"]);
    assert_clean_failure(&mesh(&map, "0"), &["--voxel"]);
    assert!(!ply.exists());
}

#[test]
fn a_frame_without_depth_is_flagged_and_the_run_goes_on() {
    let dir = temp_dir("nodepth");
    let cfg = small_config(&dir);
    // A copy of the sequence with frame 4's depth all zero.
    let seq = dir.join("seq");
    copy_dir(&sequence(&dir), &seq);
    let depth_list = std::fs::read_to_string(seq.join("depth.txt")).unwrap();
    let name = depth_list.lines().filter(|l| !l.starts_with('#')).nth(4).unwrap().split_whitespace().nth(1).unwrap();
    let img = rodyn_io::image_io::read_depth_raw(&seq.join(name)).unwrap();
    let zero = rodyn_geom::Image::filled(img.width(), img.height(), 0u16);
    rodyn_io::image_io::write_gray16_png(&seq.join(name), &zero).unwrap();
    let out = dir.join("out");
    let o = rodyn(
        &[&run_args(seq.to_str().unwrap(), out.to_str().unwrap(), cfg.to_str().unwrap())[..], &["--no-mesh"]].concat(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let timing: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("timing.json")).unwrap()).unwrap();
    let frames = timing["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 12);
    assert_eq!(frames[4]["no_depth"], true);
    assert!(frames.iter().enumerate().all(|(i, f)| (f["no_depth"] == true) == (i == 4)));
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let target = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &target);
        } else {
            std::fs::copy(e.path(), target).unwrap();
        }
    }
}

#[test]
fn ctrl_c_keeps_the_trajectory_so_far() {
    let dir = temp_dir("sigint");
    let cfg = small_config(&dir);
    let out = dir.join("out");
    // The handler is registered before frame 0 is processed and OUT written, so the signal,
    // sent once the first trajectory is in OUT, cannot beat it; 40 frames keep the run's end
    // far (39 more frames to go) from the signal on any machine.
    let walking = dir.join("long");
    synth(&walking, "walking_xyz", 40);
    let child = Command::new(env!("CARGO_BIN_EXE_rodyn"))
        .args(run_args(walking.to_str().unwrap(), out.to_str().unwrap(), cfg.to_str().unwrap()))
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Wait for the first trajectory write (frame 0 is a keyframe), then interrupt.
    let t = std::time::Instant::now();
    while !out.join("trajectory.txt").exists() && t.elapsed().as_secs() < 120 {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let kill = Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap();
    assert!(kill.success());
    let o = child.wait_with_output().unwrap();
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(130), "{err}");
    assert!(err.contains("interrupted") && !err.contains("panicked"), "{err}");
    let traj = rodyn_io::Trajectory::read_tum(out.join("trajectory.txt")).unwrap();
    assert!(!traj.is_empty() && traj.len() < 40, "{} poses", traj.len());
    let timing: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("timing.json")).unwrap()).unwrap();
    assert_eq!(timing["frames"].as_array().unwrap().len(), traj.len());
    assert!(out.join("map/field.rfld").is_file());
}

/// Loads `page` in headless Chromium (Debian's `chromium`) with a check appended: how many
/// images there are and how many failed to decode, how many tables. Also writes a screenshot
/// beside the page. `None` when Chromium is missing (an error under RODYN_REQUIRE_CHROMIUM=1).
fn chromium_check(page: &Path) -> Option<String> {
    let found = ["chromium", "chromium-browser"]
        .into_iter()
        .find(|c| Command::new(c).arg("--version").output().is_ok_and(|o| o.status.success()));
    let Some(chromium) = found else {
        assert!(
            std::env::var("RODYN_REQUIRE_CHROMIUM").as_deref() != Ok("1"),
            "RODYN_REQUIRE_CHROMIUM=1 but no chromium on PATH (scripts/test.sh installs Debian's)"
        );
        // Straight to stderr: libtest captures `eprintln!` of a passing test.
        let _ = std::io::Write::write_all(
            &mut std::io::stderr(),
            b"SKIPPED: no chromium on PATH; the report page is not loaded in a browser\n",
        );
        return None;
    };
    let check = page.with_file_name("check.html");
    let mut html = std::fs::read_to_string(page).unwrap();
    html.push_str(
        "<script>window.addEventListener('load',()=>{const i=[...document.images];\
         const bad=i.filter(x=>!(x.complete&&x.naturalWidth>0)).length;const p=document.createElement('pre');\
         p.id='rodyn-check';p.textContent='images '+i.length+' broken '+bad+' tables '+document.querySelectorAll('table').length;\
         document.body.appendChild(p);});</script>",
    );
    std::fs::write(&check, html).unwrap();
    let url = format!("file://{}", check.canonicalize().unwrap().display());
    let flags = [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-dev-shm-usage",
        "--hide-scrollbars",
        "--virtual-time-budget=10000",
    ];
    let o = Command::new(chromium).args(flags).arg("--dump-dom").arg(&url).output().unwrap();
    assert!(o.status.success(), "chromium failed: {}", stderr(&o));
    let dom = String::from_utf8_lossy(&o.stdout).into_owned();
    let shot = page.with_file_name("report_screenshot.png");
    let o = Command::new(chromium)
        .args(flags)
        .arg("--window-size=1450,3000")
        .arg(format!("--screenshot={}", shot.display()))
        .arg(format!("file://{}", page.canonicalize().unwrap().display()))
        .output()
        .unwrap();
    assert!(o.status.success() && shot.is_file(), "chromium screenshot failed: {}", stderr(&o));
    eprintln!("report screenshot: {} (removed with the test's folder when the test passes)", shot.display());
    let start = dom.find("<pre id=\"rodyn-check\">").expect("the check ran in the page") + 22;
    Some(dom[start..].split('<').next().unwrap().to_string())
}

#[test]
fn the_report_shows_the_run_in_a_browser() {
    let dir = temp_dir("report");
    let cfg = small_config(&dir);
    let walking = sequence(&dir);
    let seq = walking.to_str().unwrap();
    // Its own masks (no --masks): the report overlays them, --eval scores them.
    let (a, b) = (dir.join("a"), dir.join("b"));
    let mut args = run_args(seq, a.to_str().unwrap(), cfg.to_str().unwrap());
    args.extend(["--frames", "0..8", "--eval", "--report"]);
    let o = rodyn(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let metrics: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(a.join("metrics.json")).unwrap()).unwrap();
    let iou = metrics["mask_iou_mean"].as_f64().unwrap();
    // Its own masks find the people (about 0.8 here; no mask scores 0, all moving ~0.1).
    assert!(iou > 0.5 && iou <= 1.0 && metrics["mask_iou_frames"].as_u64().unwrap() >= 1, "{metrics}");
    // And it tracks through the people with them, the whole method in the loop (the network,
    // flow and the other parts on): centimetres, where a track the people drag is tens.
    let ate = metrics["ate_rmse_m"].as_f64().unwrap();
    assert!(ate < 0.05, "ATE {ate} m with the run's own masks");
    let page = std::fs::read_to_string(a.join("report.html")).unwrap();
    for heading in ["Trajectory and error", "Time per frame", "Motion masks", "The map rendered", "Mesh"] {
        assert!(page.contains(heading), "the page lacks `{heading}`");
    }
    assert!(!page.contains("src=\"http") && !page.contains("src=\"file"), "everything is embedded");
    let images = page.matches("src=\"data:image/png;base64,").count();
    // ate, axes, timing, 4 mask overlays, 3 views, the mesh preview.
    assert_eq!(images, 11, "images in the page");
    if let Some(check) = chromium_check(&a.join("report.html")) {
        assert_eq!(check, "images 11 broken 0 tables 1", "{check}");
    }
    // Two runs side by side: the table of runs first.
    let mut args = run_args(seq, b.to_str().unwrap(), cfg.to_str().unwrap());
    args.extend(["--frames", "0..8", "--eval", "--no-edge", "--no-mesh"]);
    assert!(rodyn(&args).status.success());
    let both = dir.join("both.html");
    let o =
        rodyn(&["report", a.to_str().unwrap(), b.to_str().unwrap(), "--views", "1", "--out", both.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let page = std::fs::read_to_string(&both).unwrap();
    assert!(page.contains("Runs side by side"), "side-by-side table");
    assert_eq!(page.matches("<section>").count(), 2, "a section per run");
    if let Some(check) = chromium_check(&both) {
        assert!(check.ends_with("broken 0 tables 3"), "{check}");
    }
    // Not a run folder: a clear error, no page.
    let o = rodyn(&["report", dir.to_str().unwrap(), "--out", dir.join("x.html").to_str().unwrap()]);
    assert_clean_failure(&o, &["not a rodyn run folder"]);
    assert!(!dir.join("x.html").exists());
    // A run whose sequence has moved: the page still comes, without the sequence's figures.
    std::fs::write(b.join("run.json"), "{\"sequence\": \"/nowhere/seq\"}").unwrap();
    let o = rodyn(&["report", b.to_str().unwrap(), "--views", "0"]);
    assert!(o.status.success() && stderr(&o).contains("/nowhere/seq"), "{}", stderr(&o));
    let page = std::fs::read_to_string(b.join("report.html")).unwrap();
    assert!(page.contains("Time per frame") && !page.contains("Trajectory and error"));
}

/// Share of the ground truth's moving pixels that `est` marks, and share of `est`'s marked
/// pixels that move, over frames `frames` of the masks folders (named as the colour images).
fn recall_precision(est: &Path, gt: &Path, frames: impl Iterator<Item = usize>) -> (f64, f64) {
    let mut names: Vec<_> = std::fs::read_dir(gt).unwrap().map(|e| e.unwrap().file_name()).collect();
    names.sort();
    let (mut hit, mut all, mut marked) = (0usize, 0usize, 0usize);
    for k in frames {
        let g = rodyn_io::image_io::read_gray8(&gt.join(&names[k])).unwrap();
        let m = rodyn_io::image_io::read_gray8(&est.join(&names[k])).unwrap();
        for (a, b) in g.data().iter().zip(m.data()) {
            all += usize::from(*a != 0);
            marked += usize::from(*b != 0);
            hit += usize::from(*a != 0 && *b != 0);
        }
    }
    (hit as f64 / all.max(1) as f64, hit as f64 / marked.max(1) as f64)
}

/// The flow-warp and depth-check masks are made on keyframes (every 5th frame); the frames
/// between them get the keyframe's mask carried. A box the network does not know: with the
/// network off, the frames after keyframe 5 see it only through the carried mask.
#[test]
fn keyframe_masks_are_carried_to_the_frames_between_keyframes() {
    let dir = temp_dir("carry");
    let seq = dir.join("box");
    synth(&seq, "moving_box", 10);
    let base = std::fs::read_to_string(small_config(&dir)).unwrap() + "[motion.seen]\nenabled = false\n";
    let (cfg, off) = (dir.join("on.toml"), dir.join("off.toml"));
    std::fs::write(&cfg, &base).unwrap();
    std::fs::write(&off, base + "[motion]\ncarry = false\n").unwrap();
    let gt = seq.join("gt/masks");
    let mut recalls = Vec::new();
    for (name, c) in [("on", &cfg), ("off", &off)] {
        let out = dir.join(name);
        let mut args = run_args(seq.to_str().unwrap(), out.to_str().unwrap(), c.to_str().unwrap());
        args.extend(["--no-seg", "--no-mesh", "--force"]);
        let o = rodyn(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        // Keyframe 5 and the four frames after it.
        let masks = out.join("masks");
        recalls.push((recall_precision(&masks, &gt, 5..6), recall_precision(&masks, &gt, 6..10)));
    }
    let (((kf_on, _), carried), ((kf_off, _), (uncarried, _))) = (recalls[0], recalls[1]);
    // (Measured: recall 0.75 on keyframe 5 in both runs.)
    assert!(kf_on > 0.5 && kf_off > 0.5, "the keyframe's own mask: {kf_on} {kf_off}");
    // Carried, the box is found on the frames after the keyframe, and little else is
    // (measured: recall 0.73, precision 0.99).
    assert!(carried.0 > 0.5 && carried.1 > 0.8, "frames 6-9, carried: recall and precision {carried:?}");
    assert!(uncarried < 0.1, "frames 6-9 without the carried mask: {uncarried}");
}

/// The seen-through part alone (network, flow, depth check and carry off): from frame 6 on,
/// people walk where keyframes 0 and 5 saw the room through; with the part off nothing is
/// masked.
#[test]
fn people_where_the_keyframes_saw_through_are_masked_without_any_other_part() {
    let dir = temp_dir("seen");
    let seq = sequence(&dir);
    let base = std::fs::read_to_string(small_config(&dir)).unwrap()
        + "[motion]\ncarry = false\nflow = false\ndepth_check = false\n";
    let on = dir.join("on.toml");
    std::fs::write(&on, &base).unwrap();
    let gt = seq.join("gt/masks");
    let mut found = Vec::new();
    for (name, flag) in [("on", None), ("off", Some("--no-seen"))] {
        let out = dir.join(name);
        let mut args = run_args(seq.to_str().unwrap(), out.to_str().unwrap(), on.to_str().unwrap());
        args.extend(["--no-seg", "--no-mesh", "--force"]);
        args.extend(flag);
        let o = rodyn(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        found.push((recall_precision(&out.join("masks"), &gt, 1..6), recall_precision(&out.join("masks"), &gt, 6..12)));
    }
    let ((before, after), (_, (off_recall, _))) = (found[0], found[1]);
    assert!(before.0 < 0.05, "frames 1-5 have one keyframe behind them: {before:?}");
    // Measured over frames 6-11: recall 0.74, precision 0.99 (people of ~15x40 px).
    assert!(after.0 > 0.5 && after.1 > 0.8, "frames 6-11: recall and precision {after:?}");
    assert!(off_recall < 0.05, "frames 6-11 with the part off: {off_recall}");
    let resolved = std::fs::read_to_string(dir.join("off").join("config.toml")).unwrap();
    let resolved = rodyn_slam::SlamConfig::from_toml(&resolved, "off/config.toml").unwrap();
    assert!(!resolved.motion.seen.enabled, "--no-seen is in the resolved config");
}

/// The first data line's file of a TUM list (`rgb.txt`, `depth.txt`).
fn first_listed(seq: &Path, list: &str) -> PathBuf {
    let text = std::fs::read_to_string(seq.join(list)).unwrap();
    let line = text.lines().find(|l| !l.starts_with('#') && !l.trim().is_empty()).unwrap();
    seq.join(line.split_whitespace().nth(1).unwrap())
}

/// Everything in OUT with its bytes, for comparing before and after.
fn snapshot(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut all = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                all.push((p.clone(), std::fs::read(&p).unwrap()));
            }
        }
    }
    all.sort();
    all
}

#[test]
fn an_earlier_run_survives_a_bad_first_frame() {
    let dir = temp_dir("survives");
    let cfg = small_config(&dir);
    let walking = dir.join("walking");
    synth(&walking, "walking_xyz", 6);
    let out = dir.join("out");
    let (o, c) = (out.to_str().unwrap(), cfg.to_str().unwrap());
    let first = rodyn(&[&run_args(walking.to_str().unwrap(), o, c)[..], &["--no-mesh"]].concat());
    assert!(first.status.success(), "{}", stderr(&first));
    assert!(!out.join(".rodyn-incomplete").exists(), "a finished run is not marked incomplete");
    let before = snapshot(&out);
    let small = dir.join("small");
    let args = ["synth", "--preset", "static", "--frames", "1", "--size", "80x60", "--exact", "--out"];
    assert!(rodyn(&[&args[..], &[small.to_str().unwrap()]].concat()).status.success());
    // A corrupt colour image at frame 0, a depth image of another size, a camera that does not
    // fit the images: each fails before OUT is touched.
    type Spoil<'a> = &'a dyn Fn(&Path);
    let cases: [(&str, Spoil, &str); 3] = [
        ("corrupt", &|s| std::fs::write(first_listed(s, "rgb.txt"), b"\x89PNG garbage").unwrap(), "frame 0"),
        (
            "depth_size",
            &|s| {
                std::fs::copy(first_listed(&small, "depth.txt"), first_listed(s, "depth.txt")).unwrap();
            },
            "80x60",
        ),
        (
            "camera",
            &|s| {
                let cam = std::fs::read_to_string(s.join("camera.toml")).unwrap();
                let cam = cam.replace("width = 160", "width = 320").replace("height = 120", "height = 240");
                std::fs::write(s.join("camera.toml"), cam).unwrap();
            },
            "320x240",
        ),
    ];
    for (name, spoil, want) in cases {
        let seq = dir.join(name);
        copy_dir(&walking, &seq);
        spoil(&seq);
        let r = rodyn(&[&run_args(seq.to_str().unwrap(), o, c)[..], &["--no-mesh"]].concat());
        assert_clean_failure(&r, &[want]);
        assert!(snapshot(&out) == before, "{name}: the earlier run in OUT changed");
    }
    // A bad frame later: the run says which, keeps the frames before and is marked incomplete,
    // which `rodyn report` says.
    let late = dir.join("late");
    copy_dir(&walking, &late);
    let listed = std::fs::read_to_string(late.join("rgb.txt")).unwrap();
    let victim = listed.lines().filter(|l| !l.starts_with('#')).nth(4).unwrap().split_whitespace().nth(1).unwrap();
    std::fs::write(late.join(victim), b"\x89PNG garbage").unwrap();
    let r = rodyn(&[&run_args(late.to_str().unwrap(), o, c)[..], &["--no-mesh"]].concat());
    assert_clean_failure(&r, &["frame 4", victim, "incomplete"]);
    let why = std::fs::read_to_string(out.join(".rodyn-incomplete")).unwrap();
    assert!(why.contains("stopped at frame 4"), "{why}");
    assert_eq!(rodyn_io::Trajectory::read_tum(out.join("trajectory.txt")).unwrap().len(), 4);
    let report = rodyn(&["report", o, "--views", "0", "--mask-frames", "0"]);
    assert!(report.status.success(), "{}", stderr(&report));
    assert!(stderr(&report).contains("incomplete run"), "{}", stderr(&report));
    assert!(std::fs::read_to_string(out.join("report.html"))
        .unwrap()
        .contains("An incomplete run: stopped at frame 4"));
}
