//! `rodyn eval recon` end to end: the golden mesh pair of rodyn-eval's cross-check, a synthetic
//! room against its own ground truth with culling, help, and bad input (clear error, non-zero
//! exit, no panic).
#![allow(clippy::unwrap_used)]

use rodyn_eval::{reconstruction_metrics, ReconOptions};
use rodyn_io::PlyMesh;
use std::path::Path;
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
    rodyn_testdata::TestDir::new(&format!("recon-{name}"))
}

/// A file of rodyn-eval's reconstruction cross-check (see its golden/README.md).
fn golden(name: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../rodyn-eval/tests/golden/recon").join(name).display().to_string()
}

fn json(o: &Output) -> serde_json::Value {
    assert!(o.status.success(), "{}", stderr(o));
    serde_json::from_str(stdout(o).trim()).unwrap()
}

#[test]
fn recon_json_equals_the_library_and_culls_as_the_cross_check() {
    let (est, gt) = (golden("est.ply"), golden("gt.ply"));
    let j = json(&rodyn(&["eval", "recon", "--mesh", &est, "--gt", &gt, "--samples", "50000", "--json"]));
    let lib = reconstruction_metrics(
        &PlyMesh::read(Path::new(&est)).unwrap(),
        &PlyMesh::read(Path::new(&gt)).unwrap(),
        None,
        &ReconOptions { samples: 50_000, ..Default::default() },
    )
    .unwrap();
    // The same seed and samples: the same figures (to 1e-12: serde_json's default float parser
    // may round the last bit).
    for (k, v) in [
        ("accuracy_cm", lib.accuracy_cm),
        ("completion_cm", lib.completion_cm),
        ("completion_ratio_pct", lib.completion_ratio_pct),
        ("precision_pct", lib.precision_pct),
        ("f_score_pct", lib.f_score_pct),
    ] {
        let cli = j[k].as_f64().unwrap();
        assert!((cli - v).abs() <= 1e-12 * v.abs(), "{k}: {cli} vs {v}");
    }
    assert!(j["culling"].is_null() && j["cameras"] == 0 && j["samples"] == 50_000);
    // Culled from the cross-check's cameras without subdividing: its face counts.
    let (traj, cam) = (golden("cameras.txt"), golden("camera.toml"));
    let base = ["eval", "recon", "--mesh", &est, "--gt", &gt, "--samples", "20000", "--json", "--traj", &traj];
    let mut args = base.to_vec();
    args.extend(["--camera", &cam, "--max-edge", "inf"]);
    let j = json(&rodyn(&args));
    assert_eq!((j["est_faces"].as_u64(), j["est_faces_evaluated"].as_u64()), (Some(2177), Some(967)));
    assert_eq!(j["cameras"], 3);
    assert_eq!(j["culling"]["occlusion_tolerance_m"], 0.03);
    args.push("--no-occlusion");
    assert_eq!(json(&rodyn(&args))["est_faces_evaluated"], 2079);
    // Text output names the figures and units.
    let out = rodyn(&["eval", "recon", "--mesh", &est, "--gt", &gt, "--samples", "20000"]);
    let text = stdout(&out);
    for k in ["accuracy", "completion ratio", "precision", "recall", "F-score", " cm", " %"] {
        assert!(text.contains(k), "{k}: {text}");
    }
}

#[test]
fn a_synthetic_room_against_its_own_culled_ground_truth_is_complete() {
    let dir = temp_dir("synth");
    let seq = dir.join("static");
    let seq_s = seq.display().to_string();
    let o = rodyn(&["synth", "--preset", "static", "--out", &seq_s, "--frames", "5"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let mesh = seq.join("gt/static_mesh.ply").display().to_string();
    let (traj, cam) =
        (seq.join("groundtruth.txt").display().to_string(), seq.join("camera.toml").display().to_string());
    let culled = dir.join("culled.ply");
    let culled_s = culled.display().to_string();
    let args = [
        "eval",
        "recon",
        "--mesh",
        &mesh,
        "--gt",
        &mesh,
        "--traj",
        &traj,
        "--camera",
        &cam,
        "--cull-gt",
        "--samples",
        "50000",
        "--culled-out",
        &culled_s,
        "--json",
    ];
    let j = json(&rodyn(&args));
    println!("{j}");
    // The room's walls are a few large triangles: culling subdivides them, then keeps what the
    // 5 frames saw, the same on both sides.
    let (faces, kept) = (j["est_faces"].as_u64().unwrap(), j["est_faces_evaluated"].as_u64().unwrap());
    assert!(kept > faces && j["gt_faces_evaluated"].as_u64() == Some(kept), "{j}");
    // The room has 159 m^2; 5 frames see a fraction.
    assert!(j["est_area_m2"].as_f64().unwrap() < 80.0, "{j}");
    // Two samplings of one surface: every point has a neighbour within 5 cm, but for the odd
    // point on a sliver of a face at the view's border that got no point on the other side.
    for k in ["completion_ratio_pct", "precision_pct", "f_score_pct"] {
        assert!(j[k].as_f64().unwrap() > 99.9, "{k}: {j}");
    }
    // Accuracy: the sampling resolution 0.5 sqrt(A / N) (1.08 cm here; rodyn-eval's tests).
    let resolution_cm = 100.0 * 0.5 * (j["est_area_m2"].as_f64().unwrap() / 50_000.0).sqrt();
    assert!((j["accuracy_cm"].as_f64().unwrap() / resolution_cm - 1.0).abs() < 0.05, "{j}");
    assert_eq!(PlyMesh::read(&culled).unwrap().faces.len() as u64, kept);
}

#[test]
fn help_and_bad_input() {
    let help = stdout(&rodyn(&["eval", "recon", "--help"]));
    for k in
        ["--mesh", "--gt", "--traj", "--camera", "--samples", "--json", "--cull-gt", "--max-edge", "--no-occlusion"]
    {
        assert!(help.contains(k), "{k}: {help}");
    }
    let (est, gt) = (golden("est.ply"), golden("gt.ply"));
    let recon = |extra: &[&str]| {
        let mut a = vec!["eval", "recon", "--mesh", est.as_str(), "--gt", gt.as_str(), "--samples", "1000"];
        a.extend_from_slice(extra);
        rodyn(&a)
    };
    assert_clean_failure(&rodyn(&["eval", "recon", "--mesh", "missing.ply", "--gt", &gt]), &["missing.ply"]);
    assert_clean_failure(&recon(&["--samples", "0"]), &["samples"]);
    assert_clean_failure(&recon(&["--threshold", "NaN"]), &["threshold_m"]);
    // --traj and --camera go together.
    assert_clean_failure(&recon(&["--traj", &golden("cameras.txt")]), &["--camera"]);
    assert_clean_failure(&recon(&["--camera", "fr3"]), &["--traj"]);
    assert_clean_failure(
        &recon(&["--traj", &golden("cameras.txt"), "--camera", "fr9"]),
        &["fr9", "fr1, fr2, fr3, bonn"],
    );
    assert_clean_failure(
        &recon(&["--traj", &golden("cameras.txt"), "--camera", &golden("camera.toml"), "--max-edge", "0"]),
        &["max_edge_m"],
    );
    // A point cloud is not a mesh; a trajectory in another frame sees nothing.
    let dir = temp_dir("bad");
    let cloud = dir.join("cloud.ply");
    PlyMesh { vertices: vec![[0.0; 3], [1.0, 0.0, 0.0]], ..Default::default() }.write(&cloud).unwrap();
    assert_clean_failure(
        &rodyn(&["eval", "recon", "--mesh", &cloud.display().to_string(), "--gt", &gt]),
        &["the estimated mesh has no faces (2 vertices)"],
    );
    let far = dir.join("far.txt");
    std::fs::write(&far, "0 100 100 100 0 0 0 1\n").unwrap();
    assert_clean_failure(
        &recon(&["--traj", &far.display().to_string(), "--camera", &golden("camera.toml")]),
        &["no face of the estimated mesh (2177 faces) is seen by any of the 1 cameras"],
    );
}
