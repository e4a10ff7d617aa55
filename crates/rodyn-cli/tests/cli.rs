//! The `rodyn` binary end to end: real data, JSON output, help, and bad input (clear error,
//! non-zero exit, no panic).
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn rodyn(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_rodyn")).args(args).output().unwrap()
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Fails with a clear message, non-zero, and without a panic.
fn assert_clean_failure(o: &Output, expect: &[&str]) {
    let err = stderr(o);
    assert!(!o.status.success(), "expected failure, got success: {err}");
    assert!(!err.contains("panicked"), "panic: {err}");
    for e in expect {
        assert!(err.contains(e), "stderr lacks `{e}`: {err}");
    }
}

/// A fresh folder for one test, removed when the test passes (kept when it fails).
fn temp_dir(name: &str) -> rodyn_testdata::TestDir {
    rodyn_testdata::TestDir::new(&format!("cli-{name}"))
}

/// A file of rodyn-eval's evo cross-check (see its golden/README.md).
fn golden(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../rodyn-eval/tests/golden").join(name)
}

fn golden_est() -> PathBuf {
    golden("est_perturbed.txt")
}

/// Agreement with evo's golden figures (as rodyn-eval's cross-check): 1e-6 m or degrees.
const EVO_TOL: f64 = 1e-6;

/// Reads a number after `"key":` in a flat JSON object.
fn json_number(text: &str, key: &str) -> f64 {
    let v: serde_json::Value = serde_json::from_str(text.trim()).unwrap();
    v[key].as_f64().unwrap_or_else(|| panic!("no number `{key}` in {text}"))
}

#[test]
fn info_on_the_real_slice() {
    let Some(d) = rodyn_testdata::tum_slice() else { return };
    let o = rodyn(&["info", d.to_str().unwrap(), "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j = stdout(&o);
    assert_eq!(json_number(&j, "frames"), 250.0);
    assert_eq!(json_number(&j, "width"), 640.0);
    assert_eq!(json_number(&j, "frames_with_gt"), 250.0);
    let cov = json_number(&j, "depth_valid_mean");
    assert!(cov > 0.5 && cov < 1.0, "{cov}");
    let text = rodyn(&["info", d.to_str().unwrap(), "--sample-frames", "3"]);
    assert!(stdout(&text).contains("fx 517.3 fy 516.5 cx 318.6 cy 255.3"), "{}", stdout(&text));
}

/// `rodyn check` (info's alias): the depth histogram and a clean bill on the real slices; a
/// depth scale in the wrong units and dropped frames are warned about (exit 0: the run could go
/// on), in the text and the JSON.
#[test]
fn check_warns_of_a_wrong_depth_scale_and_dropped_frames() {
    let Some(d) = rodyn_testdata::tum_slice() else { return };
    let o = rodyn(&["check", d.to_str().unwrap(), "--sample-frames", "3"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    for want in ["depth histogram", "0.5-1 m", "from the camera: preset fr1", "nothing looks wrong"] {
        assert!(text.contains(want), "{want}: {text}");
    }
    assert!(!stderr(&o).contains("warning"), "{}", stderr(&o));
    // The BONN slice: its own camera.toml, TUM layout.
    let Some(b) = rodyn_testdata::bonn_slice() else { return };
    let o = rodyn(&["check", b.to_str().unwrap(), "--sample-frames", "3"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    for want in ["(TUM layout)", "bonn_crowd_120/camera.toml", "depth histogram"] {
        assert!(text.contains(want), "{want}: {text}");
    }
    // Depth read as if in units of 1/50 m: a room at ~111 m.
    let o = rodyn(&["check", d.to_str().unwrap(), "--sample-frames", "3", "--depth-scale", "50"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("warning: median depth") && stderr(&o).contains("--depth-scale"), "{}", stderr(&o));
    assert!(stdout(&o).contains("from --depth-scale"), "{}", stdout(&o));
    // Frames 100-104 missing from a copy of the slice's lists (the images linked).
    let dir = temp_dir("check");
    let seq = dir.join("tum_fr1_rpy_gap");
    std::fs::create_dir_all(&seq).unwrap();
    for sub in ["rgb", "depth"] {
        std::os::unix::fs::symlink(d.join(sub), seq.join(sub)).unwrap();
    }
    std::fs::copy(d.join("depth.txt"), seq.join("depth.txt")).unwrap();
    std::fs::copy(d.join("groundtruth.txt"), seq.join("groundtruth.txt")).unwrap();
    let rgb = std::fs::read_to_string(d.join("rgb.txt")).unwrap();
    let mut k = 0;
    let kept: Vec<&str> = rgb
        .lines()
        .filter(|l| {
            if l.starts_with('#') {
                return true;
            }
            k += 1;
            !(101..=105).contains(&k)
        })
        .collect();
    std::fs::write(seq.join("rgb.txt"), kept.join("\n") + "\n").unwrap();
    let o = rodyn(&["check", seq.to_str().unwrap(), "--sample-frames", "3", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_str(stdout(&o).trim()).unwrap();
    assert_eq!(
        (j["frames"].as_u64(), j["dropped_gaps"].as_u64(), j["dropped_frames"].as_u64()),
        (Some(245), Some(1), Some(5)),
        "{j}"
    );
    let warnings = j["warnings"].as_array().unwrap();
    assert!(warnings.iter().any(|w| w.as_str().unwrap().contains("5 frame(s) dropped")), "{j}");
    let hist: f64 = j["depth_histogram"].as_array().unwrap().iter().map(|b| b["share"].as_f64().unwrap()).sum();
    assert!((hist - 1.0).abs() < 1e-9, "{hist}");
}

#[test]
fn eval_ate_json_matches_evo_and_plot_is_a_png() {
    let dir = temp_dir("ate");
    let plot = dir.join("ate.png");
    let gt = golden("groundtruth.txt");
    let o = rodyn(&[
        "eval",
        "ate",
        "--gt",
        gt.to_str().unwrap(),
        "--est",
        golden_est().to_str().unwrap(),
        "--json",
        "--plot",
        plot.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j = stdout(&o);
    let v: serde_json::Value = serde_json::from_str(j.trim()).unwrap();
    let keys: Vec<&str> = v.as_object().unwrap().keys().map(|k| k.as_str()).collect();
    for k in ["rmse_m", "mean_m", "median_m", "std_m", "min_m", "max_m", "pairs"] {
        assert!(keys.contains(&k), "missing {k} in {j}");
    }
    // evo_ape's rmse for this pair (golden/evo_stats.json).
    assert!((json_number(&j, "rmse_m") - 0.018987477363239136).abs() < EVO_TOL);
    assert_eq!(json_number(&j, "pairs"), 344.0);
    let bytes = std::fs::read(&plot).unwrap();
    assert!(bytes.starts_with(b"\x89PNG") && bytes.len() > 10_000);
}

#[test]
fn eval_rpe_json_matches_evo_rpe() {
    let (gt, est) = (golden("groundtruth.txt"), golden_est());
    for (delta, suffix) in [("1", "d1"), ("5", "d5_all")] {
        let args = ["eval", "rpe", "--gt", gt.to_str().unwrap(), "--est", est.to_str().unwrap()];
        let o = rodyn(&[&args[..], &["--delta", delta, "--json"]].concat());
        assert!(o.status.success(), "{}", stderr(&o));
        let j = stdout(&o);
        for (ours, evo_file) in [
            ("trans_rmse_m", format!("evo_rpe_trans_part_{suffix}.json")),
            ("rot_rmse_deg", format!("evo_rpe_angle_deg_{suffix}.json")),
        ] {
            let evo = json_number(&std::fs::read_to_string(golden(&evo_file)).unwrap(), "rmse");
            assert!((json_number(&j, ours) - evo).abs() < EVO_TOL, "delta {delta} {ours}: {j} vs evo {evo}");
        }
    }
}

/// The subcommands a help text lists under `Commands:` (without `help`).
fn commands(help: &str) -> Vec<String> {
    help.lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| !l.trim().is_empty())
        .filter_map(|l| l.split_whitespace().next().map(str::to_owned))
        .filter(|c| c != "help")
        .collect()
}

#[test]
fn help_is_complete_for_every_subcommand() {
    let top = stdout(&rodyn(&["--help"]));
    let mut subs: Vec<Vec<String>> = Vec::new();
    for c in commands(&top) {
        let nested = commands(&stdout(&rodyn(&[c.as_str(), "--help"])));
        if nested.is_empty() {
            subs.push(vec![c]);
        } else {
            subs.extend(nested.into_iter().map(|n| vec![c.clone(), n]));
        }
    }
    let names: Vec<String> = subs.iter().map(|s| s.join(" ")).collect();
    for want in [
        "info",
        "eval ate",
        "eval rpe",
        "eval recon",
        "eval masks",
        "demo",
        "run",
        "mesh",
        "render",
        "report",
        "synth",
        "flow",
        "segment",
        "bench",
    ] {
        assert!(names.iter().any(|n| n == want), "`rodyn {want}` is not in the help: {names:?}");
    }
    for sub in &subs {
        let args: Vec<&str> = sub.iter().map(String::as_str).chain(["-h"]).collect();
        let o = rodyn(&args);
        assert!(o.status.success(), "{args:?}");
        let text = stdout(&o);
        assert!(text.contains(&format!("Usage: rodyn {}", sub.join(" "))), "{args:?}: {text}");
        // Every option and argument says what it is: text after the flag's column, or on the
        // next line, indented deeper (clap wraps long ones).
        let lines: Vec<&str> = text.lines().collect();
        let indent = |l: &str| l.len() - l.trim_start().len();
        for (i, line) in lines.iter().enumerate() {
            let t = line.trim_start();
            if !(t.starts_with('-') || t.starts_with('<')) || indent(line) == 0 {
                continue;
            }
            let same = line.trim().split_once("  ").is_some_and(|(_, d)| !d.trim().is_empty());
            let next = lines.get(i + 1).is_some_and(|n| indent(n) > indent(line) && !n.trim().is_empty());
            assert!(same || next, "{args:?}: `{line}` has no description");
        }
    }
    let ate = stdout(&rodyn(&["eval", "ate", "--help"]));
    for flag in ["--gt", "--est", "--json", "--plot", "--align", "--max-time-diff"] {
        assert!(ate.contains(flag), "{flag}");
    }
}

#[test]
fn bad_inputs_fail_cleanly() {
    let dir = temp_dir("bad");
    assert_clean_failure(&rodyn(&["info", "/nonexistent/seq"]), &["/nonexistent/seq"]);
    let nan = dir.join("nan.txt");
    std::fs::write(&nan, "1 0 0 0 0 0 0 1\n2 0 0 NaN 0 0 0 1\n").unwrap();
    let gt = golden("groundtruth.txt");
    assert_clean_failure(
        &rodyn(&["eval", "ate", "--gt", gt.to_str().unwrap(), "--est", nan.to_str().unwrap()]),
        &["nan.txt:2", "tz", "finite"],
    );
    // No overlap in time.
    let far = dir.join("far.txt");
    std::fs::write(&far, "1 0 0 0 0 0 0 1\n2 0 0 1 0 0 0 1\n3 0 1 1 0 0 0 1\n").unwrap();
    assert_clean_failure(
        &rodyn(&["eval", "ate", "--gt", gt.to_str().unwrap(), "--est", far.to_str().unwrap()]),
        &["within 0.02 s"],
    );
    // A plot that cannot be written leaves no partial file and says where.
    let o = rodyn(&[
        "eval",
        "ate",
        "--gt",
        gt.to_str().unwrap(),
        "--est",
        golden_est().to_str().unwrap(),
        "--plot",
        "/nonexistent/dir/ate.png",
    ]);
    assert_clean_failure(&o, &["/nonexistent/dir/ate.png"]);
    assert_clean_failure(&rodyn(&["eval", "ate", "--gt", "missing_gt.txt", "--est", "x"]), &["missing_gt.txt"]);
    // Bad option values name the option.
    let est = golden_est();
    let (g, e) = (gt.to_str().unwrap(), est.to_str().unwrap());
    assert_clean_failure(
        &rodyn(&["eval", "ate", "--gt", g, "--est", e, "--max-time-diff", "NaN"]),
        &["max_time_diff_s"],
    );
    assert_clean_failure(&rodyn(&["eval", "rpe", "--gt", g, "--est", e, "--delta", "0"]), &["delta"]);
    // Bounded: the association lists every candidate pair within the tolerance.
    assert_clean_failure(&rodyn(&["eval", "ate", "--gt", g, "--est", e, "--max-time-diff", "1e9"]), &["0..=1 seconds"]);
    // Options of `info` on the real slice.
    let Some(d) = rodyn_testdata::tum_slice() else { return };
    assert_clean_failure(
        &rodyn(&["info", d.to_str().unwrap(), "--camera", "kinect9"]),
        &["kinect9", "fr1, fr2, fr3, bonn"],
    );
    assert_clean_failure(&rodyn(&["info", d.to_str().unwrap(), "--depth-scale", "0"]), &["depth_scale"]);
    assert_clean_failure(&rodyn(&["info", d.to_str().unwrap(), "--max-time-diff=-1"]), &["max_time_diff_s"]);
    assert_clean_failure(&rodyn(&["info", d.to_str().unwrap(), "--max-time-diff", "1e9"]), &["0..=1 seconds"]);
    // A camera file of absurd size is refused when read, not when memory runs out.
    let cam = dir.join("huge_camera.toml");
    std::fs::write(&cam, "width = 4000000000\nheight = 4000000000\nfx = 500.0\nfy = 500.0\ncx = 320.0\ncy = 240.0\n")
        .unwrap();
    assert_clean_failure(
        &rodyn(&["info", d.to_str().unwrap(), "--camera", cam.to_str().unwrap()]),
        &["width", "1..=32768"],
    );
}

#[test]
fn demo_runs_and_refuses_to_overwrite_foreign_folders() {
    let dir = temp_dir("demo");
    let out = dir.join("out");
    // The demo's pipeline with fewer iterations (on top of its fast profile).
    let quick = dir.join("quick.toml");
    std::fs::write(&quick, "[tracking]\niterations = 4\nrays = 256\n[mapping]\nfirst_frame_iterations = 60\nfirst_frame_fit_iterations = 0\nfirst_frame_rays = 2048\niterations = 4\n[mesh]\nvoxel_m = 0.08\n").unwrap();
    let demo = |frames: &str| {
        rodyn(&["demo", "--out", out.to_str().unwrap(), "--frames", frames, "--config", quick.to_str().unwrap()])
    };
    let o = demo("12");
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    assert!(text.contains("rmse") && text.contains("ATE RMSE"), "{text}");
    // The method's own masks, scored against the ground truth.
    assert!(text.contains("motion masks: IoU"), "{text}");
    assert!(std::fs::read_dir(out.join("run/masks")).unwrap().count() == 12, "a mask per frame");
    assert!(out.join("ate.png").exists() && out.join("walking_xyz/groundtruth.txt").exists());
    assert!(out.join("walking_xyz/preview.png").exists() && out.join("walking_xyz/gt/static_mesh.ply").exists());
    let traj = rodyn_io::Trajectory::read_tum(out.join("run/trajectory.txt")).unwrap();
    assert_eq!(traj.len(), 12);
    assert!(out.join("run/mesh.ply").exists() && out.join("run/report.html").exists());
    // Rerun into its own output is fine.
    assert!(demo("5").status.success());
    let foreign = dir.join("foreign");
    std::fs::create_dir_all(&foreign).unwrap();
    std::fs::write(foreign.join("keep.txt"), "precious").unwrap();
    assert_clean_failure(&rodyn(&["demo", "--out", foreign.to_str().unwrap()]), &["not empty"]);
    assert_eq!(std::fs::read_to_string(foreign.join("keep.txt")).unwrap(), "precious");
}

#[test]
fn synth_writes_a_sequence_info_reads_and_refuses_bad_arguments() {
    let dir = temp_dir("synth");
    let out = dir.join("seq");
    let o = rodyn(&[
        "synth",
        "--preset",
        "moving_box",
        "--out",
        out.to_str().unwrap(),
        "--frames",
        "4",
        "--size",
        "80x60",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j = stdout(&o);
    assert_eq!(json_number(&j, "frames"), 4.0);
    assert!(json_number(&j, "masked_fraction_max") > 0.0, "{j}");
    let info = rodyn(&["info", out.to_str().unwrap(), "--json"]);
    assert!(info.status.success(), "{}", stderr(&info));
    assert_eq!(json_number(&stdout(&info), "frames_with_gt"), 4.0);
    let o = rodyn(&["synth", "--preset", "dancing", "--out", dir.join("x").to_str().unwrap()]);
    assert_clean_failure(&o, &["dancing", "walking_xyz"]);
    let o = rodyn(&["synth", "--preset", "static", "--out", dir.join("x").to_str().unwrap(), "--size", "80"]);
    assert_clean_failure(&o, &["--size", "WIDTHxHEIGHT"]);
    let o = rodyn(&["synth", "--preset", "static", "--out", dir.join("x").to_str().unwrap(), "--size", "4x4"]);
    assert_clean_failure(&o, &["size", "16x16"]);
    let o = rodyn(&["synth", "--preset", "static", "--out", dir.join("x").to_str().unwrap(), "--frames", "0"]);
    assert_clean_failure(&o, &["frames"]);
    let o = rodyn(&[
        "synth",
        "--preset",
        "static",
        "--out",
        dir.join("x").to_str().unwrap(),
        "--composite",
        dir.join("nothing").to_str().unwrap(),
    ]);
    assert_clean_failure(&o, &["nothing"]);
    let o = rodyn(&[
        "synth",
        "--preset",
        "static",
        "--out",
        dir.join("x").to_str().unwrap(),
        "--composite",
        dir.to_str().unwrap(),
        "--motion-blur",
    ]);
    assert_clean_failure(&o, &["--motion-blur", "--composite"]);
    // Someone else's folder is left alone.
    let foreign = dir.join("foreign");
    std::fs::create_dir_all(&foreign).unwrap();
    std::fs::write(foreign.join("keep.txt"), "mine").unwrap();
    let o =
        rodyn(&["synth", "--preset", "static", "--out", foreign.to_str().unwrap(), "--frames", "2", "--size", "64x48"]);
    assert_clean_failure(&o, &["not empty"]);
    assert_eq!(std::fs::read_to_string(foreign.join("keep.txt")).unwrap(), "mine");
}
