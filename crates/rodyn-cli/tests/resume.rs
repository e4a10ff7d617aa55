//! `rodyn run --resume`: a run stopped by Ctrl-C, or one asked for fewer frames, continues
//! from OUT/state to the trajectory of the run never stopped, byte for byte.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

fn rodyn(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_rodyn")).args(args).output().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

// No `threads`: the default (every core), which the saved state records resolved.
const CONFIG: &str = "[preprocess]\nscale = 1.0\n[map]\nlog2_table_size = 14\n[tracking]\niterations = 6\n\
    rays = 256\nborder_px = 8\n[mapping]\nkeyframe_every = 2\niterations = 5\nrays = 512\nkeyframe_rays = 1500\n\
    first_frame_iterations = 60\nfirst_frame_fit_iterations = 0\nfirst_frame_rays = 512\n";

fn frames_in(out: &Path) -> usize {
    std::fs::read_dir(out.join("masks")).map_or(0, |d| d.count())
}

/// `rodyn ARGS` started, returned once `out` holds `frames` frames (or after 5 minutes).
fn started_until(args: &[String], out: &Path, frames: usize) -> Child {
    let child = Command::new(env!("CARGO_BIN_EXE_rodyn"))
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t = Instant::now();
    while frames_in(out) < frames && t.elapsed() < Duration::from_secs(300) {
        std::thread::sleep(Duration::from_millis(20));
    }
    child
}

#[test]
fn a_stopped_run_resumes_to_the_trajectory_of_the_run_never_stopped() {
    let dir = rodyn_testdata::TestDir::new("resume");
    let (seq, cfg) = (dir.join("seq"), dir.join("small.toml"));
    std::fs::write(&cfg, CONFIG).unwrap();
    let args = ["synth", "--preset", "walking_xyz", "--frames", "20", "--size", "160x120", "--exact", "--out"];
    let o = rodyn(&[&args[..], &[seq.to_str().unwrap()]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let run_args = |out: &Path| -> Vec<String> {
        ["run", seq.to_str().unwrap(), "--out", out.to_str().unwrap(), "--config", cfg.to_str().unwrap(), "--no-mesh"]
            .map(str::to_string)
            .to_vec()
    };
    let call = |v: Vec<String>| rodyn(&v.iter().map(String::as_str).collect::<Vec<_>>());
    let whole = dir.join("whole");
    let o = call(run_args(&whole));
    assert!(o.status.success(), "{}", stderr(&o));
    let expected = std::fs::read(whole.join("trajectory.txt")).unwrap();
    assert!(whole.join("state/slam.bin").is_file() && whole.join("state/field.bin").is_file());

    // Fewer frames asked for, then extended with --resume --frames.
    let short = dir.join("short");
    let o = call([run_args(&short), vec!["--frames".into(), "0..9".into()]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let o = rodyn(&["run", seq.to_str().unwrap(), "--out", short.to_str().unwrap(), "--resume", "--frames", "0..20"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("9 frames done"), "{}", stderr(&o));
    assert!(std::fs::read(short.join("trajectory.txt")).unwrap() == expected, "extended run differs");
    let timing: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(short.join("timing.json")).unwrap()).unwrap();
    assert_eq!(timing["frames"].as_array().unwrap().len(), 20, "timing.json holds every frame once");

    // Ctrl-C part way, then --resume alone (the run's own frames and settings).
    let stopped = dir.join("stopped");
    let mut child = started_until(&run_args(&stopped), &stopped, 4);
    let kill = Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap();
    assert!(kill.success());
    let status = child.wait().unwrap();
    let done = frames_in(&stopped);
    assert!(!status.success() && done < 20, "stopped part way ({done} frames, {status})");
    assert!(rodyn_io::Trajectory::read_tum(stopped.join("trajectory.txt")).unwrap().len() == done);
    let o = rodyn(&["run", seq.to_str().unwrap(), "--out", stopped.to_str().unwrap(), "--resume"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(std::fs::read(stopped.join("trajectory.txt")).unwrap() == expected, "resumed after {done} frames differs");
    assert!(!stopped.join(".rodyn-incomplete").exists(), "the resumed run finished");

    // SIGKILL (nothing written at the end): resumed from the last checkpoint (every keyframe
    // here), the frames since processed again.
    let killed = dir.join("killed");
    let mut child =
        started_until(&[run_args(&killed), vec!["--checkpoint-every".into(), "1".into()]].concat(), &killed, 7);
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(killed.join(".rodyn-incomplete").exists(), "killed part way");
    // A damaged state is refused, naming it, and OUT is left as it was.
    let state = killed.join("state/slam.bin");
    let good = std::fs::read(&state).unwrap();
    let mut bad = good.clone();
    bad[good.len() / 2] ^= 0xff;
    std::fs::write(&state, &bad).unwrap();
    let files = ["trajectory.txt", "timing.json", "run.json", "config.toml"];
    let before: Vec<Vec<u8>> = files.iter().map(|f| std::fs::read(killed.join(f)).unwrap()).collect();
    let o = rodyn(&["run", seq.to_str().unwrap(), "--out", killed.to_str().unwrap(), "--resume"]);
    assert!(
        !o.status.success() && stderr(&o).contains("slam.bin") && stderr(&o).contains("checksum"),
        "{}",
        stderr(&o)
    );
    let after: Vec<Vec<u8>> = files.iter().map(|f| std::fs::read(killed.join(f)).unwrap()).collect();
    assert!(after == before, "OUT untouched");
    std::fs::write(&state, &good).unwrap();
    let o = rodyn(&["run", seq.to_str().unwrap(), "--out", killed.to_str().unwrap(), "--resume"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(std::fs::read(killed.join("trajectory.txt")).unwrap() == expected, "resumed after a kill differs");

    // What cannot be resumed says why.
    let o = rodyn(&["run", seq.to_str().unwrap(), "--out", dir.join("none").to_str().unwrap(), "--resume"]);
    assert!(!o.status.success() && stderr(&o).contains("holds no rodyn run"), "{}", stderr(&o));
    let o = call([run_args(&whole), vec!["--resume".into()]].concat());
    assert!(!o.status.success() && stderr(&o).contains("--config"), "settings come from OUT: {}", stderr(&o));
    let bench_like = dir.join("no-state");
    let o = call([run_args(&bench_like), vec!["--frames".into(), "0..3".into(), "--no-state".into()]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let o = rodyn(&["run", seq.to_str().unwrap(), "--out", bench_like.to_str().unwrap(), "--resume"]);
    assert!(!o.status.success() && stderr(&o).contains("no saved state"), "{}", stderr(&o));
}
