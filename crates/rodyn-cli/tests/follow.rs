//! `rodyn run --follow`: a folder a recorder is still writing is processed as its frames come,
//! and (the loop being causal) gives the trajectory of the run over the finished folder, byte
//! for byte; it ends on the recorder's marker or on --idle-timeout.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::Duration;

fn rodyn(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_rodyn")).args(args).output().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

const CONFIG: &str = "threads = 2\n[preprocess]\nscale = 1.0\n[map]\nlog2_table_size = 14\n[tracking]\niterations = 6\n\
    rays = 256\nborder_px = 8\n[mapping]\niterations = 5\nrays = 512\nkeyframe_rays = 1500\nfirst_frame_iterations = 60\nfirst_frame_fit_iterations = 0\n\
    first_frame_rays = 512\n";

/// The data lines of a TUM list.
fn data_lines(path: &Path) -> Vec<String> {
    std::fs::read_to_string(path).unwrap().lines().filter(|l| !l.starts_with('#')).map(str::to_string).collect()
}

/// Writes `lines` as `path` whole (through a temporary file and a rename, as a recorder should).
fn write_list(path: &Path, lines: &[String]) {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, lines.iter().map(|l| format!("{l}\n")).collect::<String>()).unwrap();
    std::fs::rename(tmp, path).unwrap();
}

/// A recorder: copies `frames` frames of `from` into `to` one by one (images, then the lists),
/// `gap` apart, and the end marker after them if `finish`.
fn record(from: &Path, to: &Path, frames: usize, gap: Duration, finish: bool) {
    for d in ["rgb", "depth"] {
        std::fs::create_dir_all(to.join(d)).unwrap();
    }
    std::fs::copy(from.join("camera.toml"), to.join("camera.toml")).unwrap();
    std::fs::copy(from.join("groundtruth.txt"), to.join("groundtruth.txt")).unwrap();
    let (rgb, depth) = (data_lines(&from.join("rgb.txt")), data_lines(&from.join("depth.txt")));
    for k in 0..frames {
        for line in [&rgb[k], &depth[k]] {
            let file = line.split_whitespace().nth(1).unwrap();
            std::fs::copy(from.join(file), to.join(file)).unwrap();
        }
        write_list(&to.join("rgb.txt"), &rgb[..=k]);
        write_list(&to.join("depth.txt"), &depth[..=k]);
        std::thread::sleep(gap);
    }
    if finish {
        std::fs::write(to.join("recording.done"), "").unwrap();
    }
}

#[test]
fn a_followed_recording_gives_the_trajectory_of_the_finished_folder() {
    let dir = rodyn_testdata::TestDir::new("follow");
    let (full, cfg) = (dir.join("full"), dir.join("small.toml"));
    std::fs::write(&cfg, CONFIG).unwrap();
    let args = ["synth", "--preset", "walking_xyz", "--frames", "12", "--size", "160x120", "--exact", "--out"];
    let o = rodyn(&[&args[..], &[full.to_str().unwrap()]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let run = |seq: &Path, out: &Path, extra: &[&str]| {
        let (seq, out) = (seq.to_str().unwrap(), out.to_str().unwrap());
        let args = ["run", seq, "--out", out, "--config", cfg.to_str().unwrap(), "--no-mesh", "--preset", "synthetic"];
        [&args[..], extra].concat().into_iter().map(str::to_string).collect::<Vec<_>>()
    };
    let whole = rodyn(&run(&full, &dir.join("whole"), &[]).iter().map(String::as_str).collect::<Vec<_>>());
    assert!(whole.status.success(), "{}", stderr(&whole));
    let expected = std::fs::read(dir.join("whole/trajectory.txt")).unwrap();

    // The run starts before the recorder (it waits for the folder), then takes each frame as
    // it comes, and ends on the marker.
    let live = dir.join("live");
    let child = Command::new(env!("CARGO_BIN_EXE_rodyn"))
        .args(run(&live, &dir.join("followed"), &["--follow"]))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(300));
    record(&full, &live, 12, Duration::from_millis(150), true);
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("--follow: waiting for"), "it said what it waits for: {}", stderr(&o));
    let followed = std::fs::read(dir.join("followed/trajectory.txt")).unwrap();
    assert!(followed == expected, "the followed run's trajectory differs from the whole folder's");
    let timing: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("followed/timing.json")).unwrap()).unwrap();
    let frames = timing["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 12);
    // Arrival to pose includes the frame's mapping (read and the other stages on top).
    let latency = |f: &serde_json::Value| f["latency_ms"].as_f64().unwrap();
    assert!(frames.iter().all(|f| latency(f) >= f["mapping_ms"].as_f64().unwrap()), "latency covers the frame's work");

    // No marker: --idle-timeout ends it, with the newest frame processed too.
    let stalled = dir.join("stalled");
    record(&full, &stalled, 4, Duration::ZERO, false);
    let args = run(&stalled, &dir.join("stalled-out"), &["--follow", "--idle-timeout", "1"]);
    let o = rodyn(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("no new frame for 1 s"), "{}", stderr(&o));
    let four =
        rodyn(&run(&full, &dir.join("four"), &["--frames", "0..4"]).iter().map(String::as_str).collect::<Vec<_>>());
    assert!(four.status.success(), "{}", stderr(&four));
    let (a, b) = (dir.join("stalled-out/trajectory.txt"), dir.join("four/trajectory.txt"));
    assert!(std::fs::read(a).unwrap() == std::fs::read(b).unwrap(), "the stalled recording's 4 frames");
    // --frames does not go with --follow.
    let o = rodyn(
        &run(&full, &dir.join("bad"), &["--follow", "--frames", "0..3"]).iter().map(String::as_str).collect::<Vec<_>>(),
    );
    assert!(!o.status.success() && stderr(&o).contains("--frames does not go with --follow"), "{}", stderr(&o));
}
