//! `rodyn bench` end to end on tiny synthetic suites: every job run once and tabulated, the
//! table's figures equal to a hand computation from results.csv, seeds that change the run,
//! a failed job that does not stop the others, resume after the bench is killed, and the same
//! suite through a real Slurm job array.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

fn rodyn(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_rodyn")).args(args).output().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A suite of one 12-frame synthetic sequence (and, with `broken`, one whose masks are missing,
/// so its jobs fail), two variants, with a small configuration.
fn suite(dir: &Path, broken: bool) -> PathBuf {
    let mut text = String::from(
        "seeds = \"0..2\"\nmesh = false\n\
         [settings]\nthreads = 1\n[settings.preprocess]\nscale = 1.0\n[settings.map]\nlog2_table_size = 14\n\
         [settings.tracking]\niterations = 6\nrays = 256\nborder_px = 8\n\
         [settings.mapping]\niterations = 5\nrays = 512\nkeyframe_rays = 1500\nfirst_frame_iterations = 60\nfirst_frame_fit_iterations = 0\nfirst_frame_rays = 512\nsmoothness_every = 5\n\
         [[sequence]]\nname = \"walking\"\nsynth = { preset = \"walking_xyz\", frames = 12, size = \"160x120\", exact = true }\n",
    );
    if broken {
        text += "[[sequence]]\nname = \"broken\"\nmasks = \"no/such/masks\"\n\
                 synth = { preset = \"walking_xyz\", frames = 12, size = \"160x120\", exact = true }\n";
    }
    text += "[[variant]]\nname = \"base\"\n[[variant]]\nname = \"few_rays\"\n[variant.settings.tracking]\nrays = 128\n";
    let p = dir.join("suite.toml");
    std::fs::write(&p, text).unwrap();
    p
}

/// results.csv as rows of named fields.
fn results(out: &Path) -> Vec<std::collections::HashMap<String, String>> {
    let text = std::fs::read_to_string(out.join("results.csv")).unwrap();
    let mut lines = text.lines();
    let head: Vec<String> = lines.next().unwrap().split(',').map(str::to_owned).collect();
    lines
        .map(|l| {
            // The error column is last and may be quoted with commas inside.
            let fields: Vec<&str> = l.splitn(head.len(), ',').collect();
            head.iter().cloned().zip(fields.into_iter().map(str::to_owned)).collect()
        })
        .collect()
}

fn metrics_mtime(run: &Path) -> std::time::SystemTime {
    std::fs::metadata(run.join("metrics.json")).unwrap().modified().unwrap()
}

#[test]
fn a_suite_runs_each_job_once_and_tabulates_mean_and_spread() {
    let dir = rodyn_testdata::TestDir::new("bench-local");
    let suite = suite(&dir, true);
    let out = dir.join("out");
    let (s, o) = (suite.to_str().unwrap(), out.to_str().unwrap());
    let first = rodyn(&["bench", s, "--out", o, "--jobs", "2", "--baseline", "base"]);
    let err = stderr(&first);
    assert!(first.status.success(), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    // The broken sequence's jobs failed with the run's own error; the others finished.
    let rows = results(&out);
    assert_eq!(rows.len(), 8, "2 sequences x 2 variants x 2 seeds");
    for r in &rows {
        let want = if r["sequence"] == "broken" { "failed" } else { "ok" };
        assert_eq!(r["status"], want, "{r:?}");
        if want == "failed" {
            assert!(r["error"].contains("masks"), "{r:?}");
        } else {
            for k in
                ["ate_rmse_m", "rpe_trans_m", "rpe_rot_deg", "path_length_ratio", "seconds_per_frame", "mask_iou_mean"]
            {
                let v: f64 = r[k].parse().unwrap_or_else(|_| panic!("{k}: {r:?}"));
                assert!(v.is_finite() && v > 0.0, "{k} = {v}");
            }
            assert!(!r["commit"].is_empty());
        }
    }
    // The seed changes the run: seeds 0 and 1 of one variant give different trajectories.
    let run = |v: &str, k: u64| out.join(format!("runs/walking/{v}/seed{k}"));
    let traj = |p: PathBuf| std::fs::read_to_string(p.join("trajectory.txt")).unwrap();
    assert_ne!(traj(run("base", 0)), traj(run("base", 1)));
    // summary.md's mean and std are those of results.csv's ATE by hand.
    let md = std::fs::read_to_string(out.join("summary.md")).unwrap();
    for v in ["base", "few_rays"] {
        let ate: Vec<f64> = rows
            .iter()
            .filter(|r| r["sequence"] == "walking" && r["variant"] == v)
            .map(|r| 100.0 * r["ate_rmse_m"].parse::<f64>().unwrap())
            .collect();
        let mean = (ate[0] + ate[1]) / 2.0;
        let std = ((ate[0] - mean).powi(2) + (ate[1] - mean).powi(2)).sqrt(); // n - 1 = 1
        let line = md.lines().find(|l| l.starts_with(&format!("| walking | {v} |"))).unwrap();
        assert!(line.contains(&format!("| 2/2 | {mean:.2} ± {std:.2} |")), "{line}");
        let worst = ate[0].max(ate[1]);
        assert!(line.contains(&format!("| {worst:.2} |")), "{line}");
        if v == "few_rays" {
            // Compared with the baseline: a difference, a p-value and a verdict.
            let base: Vec<f64> = rows
                .iter()
                .filter(|r| r["sequence"] == "walking" && r["variant"] == "base")
                .map(|r| 100.0 * r["ate_rmse_m"].parse::<f64>().unwrap())
                .collect();
            let diff = mean - (base[0] + base[1]) / 2.0;
            assert!(line.contains(&format!("| {diff:+.2} |")), "{line}");
            let verdicts = ["| better |", "| worse |", "| within spread |", "| no spread |"];
            assert!(verdicts.iter().any(|v| line.ends_with(v)), "{line}");
        }
    }
    assert!(md.contains("| broken | base | 0/2 |"), "{md}");
    assert!(md.contains("Welch"), "{md}");
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("<th>few_rays</th>") && html.contains("<td>walking</td>"), "{html}");
    // Printed too.
    assert!(String::from_utf8_lossy(&first.stdout).contains("| walking | base | 2/2 |"));

    // Again: the finished jobs are not run again, the failed ones are.
    let before: Vec<_> = ["base", "few_rays"].iter().flat_map(|v| [0, 1].map(|k| metrics_mtime(&run(v, k)))).collect();
    let broken = out.join("runs/broken/base/seed0/bench.json");
    let failed_at = std::fs::read_to_string(&broken).unwrap();
    std::thread::sleep(Duration::from_millis(1100));
    let again = rodyn(&["bench", s, "--out", o, "--jobs", "2"]);
    let err = stderr(&again);
    assert!(again.status.success(), "{err}");
    assert!(err.contains("; 4 finished earlier, 4 failed earlier"), "{err}");
    assert_ne!(std::fs::read_to_string(&broken).unwrap(), failed_at, "the failed job ran again");
    let after: Vec<_> = ["base", "few_rays"].iter().flat_map(|v| [0, 1].map(|k| metrics_mtime(&run(v, k)))).collect();
    assert_eq!(before, after);
    // --collect runs nothing and gives the same table.
    let collect = rodyn(&["bench", s, "--out", o, "--collect", "--baseline", "base"]);
    assert!(collect.status.success(), "{}", stderr(&collect));
    assert_eq!(std::fs::read_to_string(out.join("summary.md")).unwrap(), md);
}

#[test]
fn a_killed_bench_resumes_without_running_a_job_twice() {
    let dir = rodyn_testdata::TestDir::new("bench-resume");
    let suite = suite(&dir, false);
    let out = dir.join("out");
    let (s, o) = (suite.to_str().unwrap(), out.to_str().unwrap());
    let mut bench = Command::new(env!("CARGO_BIN_EXE_rodyn"))
        .args(["bench", s, "--out", o, "--jobs", "1"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Killed (no chance to clean up) once the first job has finished and the second started.
    let first = out.join("runs/walking/base/seed0");
    let second = out.join("runs/walking/few_rays/seed0");
    let t = Instant::now();
    while !(first.join("bench.json").is_file() && second.join("bench.pid").is_file()) {
        assert!(t.elapsed() < Duration::from_secs(600), "the first job did not finish");
        assert!(bench.try_wait().unwrap().is_none(), "the bench ended early");
        std::thread::sleep(Duration::from_millis(50));
    }
    bench.kill().unwrap();
    bench.wait().unwrap();
    let done_at = metrics_mtime(&first);
    // The killed bench's run of the second job goes on, an orphan.
    let orphan: u32 = std::fs::read_to_string(second.join("bench.pid")).unwrap().trim().parse().unwrap();
    let proc_dir = PathBuf::from(format!("/proc/{orphan}"));
    let alive_before = proc_dir.exists();
    // The run the killed bench left behind is stopped, the finished job kept, the rest run.
    let resumed = rodyn(&["bench", s, "--out", o, "--jobs", "1"]);
    let err = stderr(&resumed);
    assert!(resumed.status.success(), "{err}");
    assert!(err.contains("; 1 finished earlier"), "{err}");
    assert_eq!(metrics_mtime(&first), done_at, "the finished job ran again");
    if alive_before {
        assert!(err.contains(&format!("(pid {orphan}), left running by an earlier bench")), "{err}");
    }
    assert!(
        !proc_dir.exists()
            || !std::fs::read_to_string(proc_dir.join("cmdline")).unwrap_or_default().contains("few_rays")
    );
    let rows = results(&out);
    assert_eq!(rows.len(), 4);
    assert!(rows.iter().all(|r| r["status"] == "ok"), "{rows:?}");
}

#[test]
fn bad_suites_and_flags_are_refused() {
    let dir = rodyn_testdata::TestDir::new("bench-bad");
    let suite = suite(&dir, false);
    let out = dir.join("out");
    let (s, o) = (suite.to_str().unwrap(), out.to_str().unwrap());
    for (args, want) in [
        (vec!["--baseline", "nope"], "no such variant"),
        (vec!["--seeds", "4..2"], "--seeds"),
        (vec!["--jobs", "0"], "--jobs 0"),
        (vec!["--only", "zzz"], "no job matches"),
    ] {
        let o = rodyn(&[&["bench", s, "--out", o][..], &args[..]].concat());
        let err = stderr(&o);
        assert!(!o.status.success() && err.contains(want) && !err.contains("panicked"), "{args:?}: {err}");
    }
    let missing = rodyn(&["bench", dir.join("none.toml").to_str().unwrap(), "--out", o]);
    assert!(stderr(&missing).contains("none.toml"), "{}", stderr(&missing));
}

/// suites/smoke.toml through Debian's slurm-wlm on this machine (scripts/slurm-local.sh starts
/// it; the README test command does, and a missing Slurm fails this test there).
#[test]
fn a_suite_runs_as_a_slurm_job_array() {
    let have = Command::new("sinfo").arg("-h").output().is_ok_and(|o| o.status.success());
    if !have {
        assert!(
            std::env::var_os("RODYN_REQUIRE_SLURM").is_none(),
            "Slurm is required (RODYN_REQUIRE_SLURM) but does not answer; run scripts/slurm-local.sh"
        );
        // Straight to stderr: libtest captures `eprintln!` of a passing test.
        let _ = writeln!(std::io::stderr(), "SKIPPED: no Slurm answers (scripts/slurm-local.sh starts one)");
        return;
    }
    let dir = rodyn_testdata::TestDir::new("bench-slurm");
    let suite = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../suites/smoke.toml");
    let out = dir.join("out");
    let (s, o) = (suite.to_str().unwrap(), out.to_str().unwrap());
    let dry =
        rodyn(&["bench", s, "--out", o, "--backend", "slurm", "--jobs", "2", "--cpus-per-task", "1", "--dry-run"]);
    assert!(dry.status.success(), "{}", stderr(&dry));
    let script = std::fs::read_to_string(out.join("slurm/bench.sbatch")).unwrap();
    assert!(script.contains("#SBATCH --array=0-7%2") && script.contains("bench-task"), "{script}");
    assert!(!out.join("slurm/submitted.json").exists());
    let run = rodyn(&["bench", s, "--out", o, "--backend", "slurm", "--jobs", "2", "--cpus-per-task", "1"]);
    let err = stderr(&run);
    assert!(run.status.success(), "{err}");
    assert!(err.contains("submitted Slurm array"), "{err}");
    let rows = results(&out);
    assert_eq!(rows.len(), 8);
    assert!(rows.iter().all(|r| r["status"] == "ok"), "{rows:?}\n{err}");
    // Each task ran with the array's CPUs and wrote its log where the script says.
    let logs = std::fs::read_dir(out.join("slurm"))
        .unwrap()
        .filter(|e| e.as_ref().unwrap().file_name().to_string_lossy().ends_with(".out"));
    assert_eq!(logs.count(), 8);
    let job = out.join("runs/walking/default/seed1");
    let result: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(job.join("bench.json")).unwrap()).unwrap();
    assert_eq!(result["threads"], 1, "{result}");
    // The same job run by hand (same seed) gives the same trajectory.
    let again = dir.join("again");
    let mut args: Vec<String> =
        result["args"].as_array().unwrap().iter().map(|a| a.as_str().unwrap().to_owned()).collect();
    let at = args.iter().position(|a| a == "--out").unwrap();
    args[at + 1] = again.display().to_string();
    args.extend(["--threads".into(), "1".into()]);
    let o = Command::new(env!("CARGO_BIN_EXE_rodyn")).args(&args).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let traj = |p: &Path| std::fs::read_to_string(p.join("trajectory.txt")).unwrap();
    assert_eq!(traj(&job), traj(&again));
}

/// Every suite the project ships is valid against the real data (`--dry-run` lists its jobs).
#[test]
fn the_shipped_suites_are_valid() {
    let Some(tum) = rodyn_testdata::tum_slice() else { return };
    let data = tum.parent().unwrap().to_path_buf();
    let dir = rodyn_testdata::TestDir::new("bench-suites");
    let suites = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../suites");
    let mut n = 0;
    for e in std::fs::read_dir(&suites).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_none_or(|x| x != "toml") {
            continue;
        }
        let out = dir.join(p.file_stem().unwrap());
        let o = Command::new(env!("CARGO_BIN_EXE_rodyn"))
            .args(["bench", p.to_str().unwrap(), "--out", out.to_str().unwrap(), "--dry-run"])
            .env("RODYN_DATA", &data)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}: {}", p.display(), stderr(&o));
        assert!(String::from_utf8_lossy(&o.stdout).contains("/seed0\tPending\trodyn run "), "{}", p.display());
        n += 1;
    }
    assert!(n >= 4, "{n} suites");
}
