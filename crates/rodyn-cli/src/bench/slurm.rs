//! The Slurm backend of `rodyn bench`: the pending jobs as one job array (`sbatch`, one task
//! per job, `rodyn bench-task` in each), waited for with `squeue`, cancelled on Ctrl-C.

use super::{job_state, minutes, progress_every, progress_line, write_json, Job, JobState, RESULT};
use anyhow::{bail, Context, Result};
use serde_json::json;
use std::fmt::Write as _;
use std::path::Path;
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Resources of the array.
#[derive(Clone, Debug)]
pub struct Options {
    /// Tasks running at once (`%M` of `--array`).
    pub tasks_at_once: usize,
    pub cpus_per_task: usize,
    pub partition: Option<String>,
    pub mem: Option<String>,
    pub time: Option<String>,
    pub extra: Vec<String>,
}

/// How the wait ended.
#[derive(Debug, PartialEq, Eq)]
pub enum Ended {
    Finished,
    Interrupted,
    DryRun,
}

/// Single-quoted for bash.
fn quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', r"'\''"))
}

/// The sbatch script of an array of `n` jobs listed in `jobs_json`.
pub fn script(exe: &Path, jobs_json: &Path, logs: &Path, n: usize, o: &Options) -> String {
    let mut s = String::from("#!/bin/bash\n# Written by rodyn bench: one array task per job of the list.\n");
    let _ = writeln!(s, "#SBATCH --job-name=rodyn-bench");
    let _ = writeln!(s, "#SBATCH --array=0-{}%{}", n.saturating_sub(1), o.tasks_at_once.max(1));
    let _ = writeln!(s, "#SBATCH --ntasks=1");
    let _ = writeln!(s, "#SBATCH --cpus-per-task={}", o.cpus_per_task);
    let _ = writeln!(s, "#SBATCH --output={}/%A_%a.out", logs.display());
    for (flag, v) in [("partition", &o.partition), ("mem", &o.mem), ("time", &o.time)] {
        if let Some(v) = v {
            let _ = writeln!(s, "#SBATCH --{flag}={v}");
        }
    }
    for e in &o.extra {
        let _ = writeln!(s, "#SBATCH {e}");
    }
    let _ = writeln!(
        s,
        "exec {} bench-task {} \"$SLURM_ARRAY_TASK_ID\"",
        quote(&exe.display().to_string()),
        quote(&jobs_json.display().to_string())
    );
    s
}

fn tool(name: &str) -> Command {
    Command::new(name)
}

/// Is array `id` still queued or running?
fn active(id: &str) -> Result<bool> {
    let o = tool("squeue").args(["-h", "-j", id, "-o", "%i"]).output().context("running squeue")?;
    if !o.status.success() {
        // A finished job may already be gone from slurmctld: "Invalid job id specified".
        let err = String::from_utf8_lossy(&o.stderr);
        if err.contains("Invalid job id") {
            return Ok(false);
        }
        bail!("squeue -j {id}: {}", err.trim());
    }
    Ok(!String::from_utf8_lossy(&o.stdout).trim().is_empty())
}

/// Waits for array `id` running `jobs` (cancelled on `stop`), then records the tasks that
/// left no result as failed (node failure, time limit, out of memory).
fn wait(id: &str, jobs: &[Job], dir: &Path, stop: &AtomicBool) -> Result<Ended> {
    let started = Instant::now();
    let mut last: Option<Instant> = None;
    while active(id)? {
        if stop.load(Ordering::Relaxed) {
            let _ = tool("scancel").arg(id).status();
            eprintln!("rodyn bench: cancelled Slurm array {id}");
            return Ok(Ended::Interrupted);
        }
        if last.is_none_or(|t| t.elapsed() >= progress_every()) {
            last = Some(Instant::now());
            let states: Vec<JobState> = jobs.iter().map(job_state).collect();
            let done = states.iter().filter(|s| **s == JobState::Done).count();
            let failed = states.iter().filter(|s| matches!(s, JobState::Failed(_))).count();
            progress_line(&format!(
                "rodyn bench: Slurm array {id}: {}/{} finished ({failed} failed), {}",
                done + failed,
                jobs.len(),
                minutes(started.elapsed().as_secs_f64())
            ));
        }
        std::thread::sleep(Duration::from_millis(500));
    }
    if std::io::IsTerminal::is_terminal(&std::io::stderr()) {
        eprintln!();
    }
    for (i, j) in jobs.iter().enumerate() {
        if job_state(j) == JobState::Pending {
            let log = dir.join(format!("{id}_{i}.out"));
            let error = format!("the Slurm task left no result; see {}", log.display());
            write_json(
                &j.dir.join(RESULT),
                &json!({"status": "failed", "error": error, "args": j.args, "spec": j.spec}),
            )?;
        }
    }
    Ok(Ended::Finished)
}

/// Values that go into `#SBATCH` lines as they are: no spaces or line breaks.
fn check_value(what: &str, v: &str) -> Result<()> {
    if v.is_empty() || v.chars().any(|c| c.is_whitespace() || c == '\'' || c == '"') {
        bail!("{what} {v:?}: an #SBATCH value takes no spaces or quotes");
    }
    Ok(())
}

/// Submits `pending` as one array (first waiting for the array an earlier bench submitted, if it
/// still runs, then submitting what it left), waits for it and records tasks that left no
/// result as failed.
pub fn run(out: &Path, pending: &[Job], o: &Options, dry_run: bool, stop: &AtomicBool) -> Result<Ended> {
    let dir = out.join("slurm");
    for (what, v) in [("slurm.partition", &o.partition), ("slurm.mem", &o.mem), ("slurm.time", &o.time)] {
        if let Some(v) = v {
            check_value(what, v)?;
        }
    }
    check_value("the bench folder", &out.display().to_string())?;
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let submitted = dir.join("submitted.json");
    if !dry_run {
        if let Some(earlier) = super::read_json(&submitted) {
            if let (Some(id), Some(list)) = (earlier["job_id"].as_str(), earlier["list"].as_str()) {
                if active(id)? {
                    eprintln!("rodyn bench: Slurm array {id} of an earlier bench still runs; waiting for it");
                    let list = super::read_json(Path::new(list)).context("reading the earlier job list")?;
                    let jobs: Vec<Job> =
                        list["jobs"].as_array().into_iter().flatten().filter_map(Job::from_json).collect();
                    if wait(id, &jobs, &dir, stop)? == Ended::Interrupted {
                        return Ok(Ended::Interrupted);
                    }
                }
            }
        }
    }
    let pending: Vec<Job> = pending.iter().filter(|j| job_state(j) != JobState::Done).cloned().collect();
    if pending.is_empty() {
        return Ok(Ended::Finished);
    }
    let exe = std::env::current_exe().context("finding the rodyn binary")?;
    // Each submission its own list: a queued task of an earlier array never reads a newer one.
    let stamp = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_millis());
    let jobs_json = dir.join(format!("jobs-{stamp}.json"));
    let list: Vec<_> = pending.iter().map(Job::to_json).collect();
    write_json(&jobs_json, &json!({"commit": super::commit(), "jobs": list}))?;
    let path = dir.join("bench.sbatch");
    let text = script(&exe, &jobs_json, &dir, pending.len(), o);
    rodyn_io::write_atomic(&path, |w| w.write_all(text.as_bytes()))
        .with_context(|| format!("writing {}", path.display()))?;
    if dry_run {
        eprintln!(
            "rodyn bench: --dry-run: {} ({} array tasks); submit with `sbatch {}`",
            path.display(),
            pending.len(),
            path.display()
        );
        return Ok(Ended::DryRun);
    }
    let sub = tool("sbatch").arg("--parsable").arg(&path).output().with_context(|| {
        "running sbatch (is Slurm installed? scripts/slurm-local.sh starts a one-node Slurm)".to_string()
    })?;
    if !sub.status.success() {
        bail!("sbatch {}: {}", path.display(), String::from_utf8_lossy(&sub.stderr).trim());
    }
    let text = String::from_utf8_lossy(&sub.stdout);
    let id = text.trim().split(';').next().unwrap_or("").to_owned();
    if id.is_empty() || !id.chars().all(|c| c.is_ascii_digit()) {
        bail!("sbatch {}: unexpected answer {:?}", path.display(), text.trim());
    }
    write_json(&submitted, &json!({"job_id": id, "tasks": pending.len(), "list": jobs_json.display().to_string()}))?;
    eprintln!(
        "rodyn bench: submitted Slurm array {id}: {} tasks, {} at once, {} CPU(s) each",
        pending.len(),
        o.tasks_at_once,
        o.cpus_per_task
    );
    wait(&id, &pending, &dir, stop)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_script_names_the_array_and_its_resources() {
        let o = Options {
            tasks_at_once: 2,
            cpus_per_task: 3,
            partition: Some("gpu".into()),
            mem: Some("4G".into()),
            time: None,
            extra: vec!["--account=lab".into()],
        };
        let s = script(Path::new("/opt/ro dyn"), Path::new("/b/slurm/jobs.json"), Path::new("/b/slurm"), 7, &o);
        for want in [
            "#SBATCH --array=0-6%2\n",
            "#SBATCH --cpus-per-task=3\n",
            "#SBATCH --partition=gpu\n",
            "#SBATCH --mem=4G\n",
            "#SBATCH --account=lab\n",
            "#SBATCH --output=/b/slurm/%A_%a.out\n",
            "exec '/opt/ro dyn' bench-task '/b/slurm/jobs.json' \"$SLURM_ARRAY_TASK_ID\"\n",
        ] {
            assert!(s.contains(want), "{want}: {s}");
        }
        assert!(!s.contains("--time"));
        assert_eq!(quote("it's"), r"'it'\''s'");
    }
}
