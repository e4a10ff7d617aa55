//! The bench's tables: results.csv (one row per job), summary.md (printed too) and report.html
//! (sequences x variants), from what the jobs left in their folders.

use super::stats::{pooled_std, summary, welch, Summary};
use super::suite::Suite;
use super::{job_state, read_json, Job, JobState, RESULT};
use anyhow::{Context, Result};
use rodyn_run::report::escape;
use serde_json::Value;
use std::collections::BTreeSet;
use std::fmt::Write as _;
use std::path::Path;

/// metrics.json keys first in results.csv, in this order (the rest follow sorted).
const FIRST: [&str; 10] = [
    "ate_rmse_m",
    "rpe_trans_m",
    "rpe_rot_deg",
    "path_length_ratio",
    "seconds_per_frame",
    "first_frame_s",
    "wall_s",
    "peak_rss_mb",
    "mask_iou_mean",
    "recon_accuracy_cm",
];

/// A job with what it left.
struct Row<'a> {
    job: &'a Job,
    state: JobState,
    metrics: Option<Value>,
    result: Option<Value>,
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_owned()
    }
}

fn value_text(v: &Value) -> String {
    match v {
        Value::Null => String::new(),
        Value::String(s) => s.clone(),
        v => v.to_string(),
    }
}

/// One sequence x variant over its seeds.
struct Cell {
    ok: usize,
    total: usize,
    /// Jobs that ran (finished or failed).
    ran: usize,
    ate_cm: Option<Summary>,
    rpe_mm: Option<Summary>,
    rpe_deg: Option<Summary>,
    path: Option<Summary>,
    spf: Option<Summary>,
    first_s: Option<Summary>,
    first_samples: Option<Summary>,
    iou: Option<Summary>,
}

fn cell(rows: &[&Row]) -> Cell {
    let ok: Vec<&Value> =
        rows.iter().filter(|r| r.state == JobState::Done).filter_map(|r| r.metrics.as_ref()).collect();
    let of = |key: &str, scale: f64| {
        let v: Vec<f64> = ok.iter().filter_map(|m| m[key].as_f64()).map(|x| x * scale).collect();
        summary(&v)
    };
    let ate_cm = of("ate_rmse_m", 100.0);
    Cell {
        // The seeds the figures stand on (finished jobs with an ATE).
        ok: ate_cm.map_or(0, |s| s.n),
        total: rows.len(),
        ran: rows.iter().filter(|r| r.state != JobState::Pending).count(),
        ate_cm,
        rpe_mm: of("rpe_trans_m", 1000.0),
        rpe_deg: of("rpe_rot_deg", 1.0),
        path: of("path_length_ratio", 1.0),
        spf: of("seconds_per_frame", 1.0),
        first_s: of("first_frame_s", 1.0),
        first_samples: of("first_frame_samples", 1e-6),
        iou: of("mask_iou_mean", 1.0),
    }
}

fn f(s: &Option<Summary>, pick: fn(&Summary) -> f64, digits: usize) -> String {
    s.as_ref().map_or_else(|| "-".into(), |s| format!("{:.*}", digits, pick(s)))
}

fn mean_std(s: &Option<Summary>, digits: usize) -> String {
    s.as_ref().map_or_else(|| "-".into(), |s| format!("{:.*} ± {:.*}", digits, s.mean, digits, s.std))
}

/// The comparison of a cell with the baseline's: (difference of the ATE means in cm, Welch's
/// p, difference over the pooled std, verdict).
fn versus(c: &Cell, base: &Cell) -> Option<(f64, Option<f64>, f64, &'static str)> {
    let (a, b) = (c.ate_cm.as_ref()?, base.ate_cm.as_ref()?);
    let diff = a.mean - b.mean;
    let p = welch(a, b).map(|w| w.p);
    let verdict = match p {
        _ if a.std == 0.0 && b.std == 0.0 => "no spread",
        Some(p) if p < 0.05 && diff < 0.0 => "better",
        Some(p) if p < 0.05 => "worse",
        Some(_) => "within spread",
        None => "too few seeds",
    };
    let p = p.filter(|_| verdict != "no spread");
    Some((diff, p, diff / pooled_std(a, b), verdict))
}

/// Writes results.csv, summary.md and report.html into `out`; returns the summary's text.
/// `again` is the command that writes the tables again (said in summary.md).
pub fn collect(
    suite: &Suite,
    out: &Path,
    jobs: &[Job],
    seeds: &[u64],
    baseline: Option<&str>,
    again: &str,
) -> Result<String> {
    let rows: Vec<Row> = jobs
        .iter()
        .map(|j| Row {
            job: j,
            state: job_state(j),
            metrics: read_json(&j.dir.join("metrics.json")),
            result: read_json(&j.dir.join(RESULT)),
        })
        .collect();
    // results.csv: every job, finished or not.
    let mut keys: BTreeSet<String> = BTreeSet::new();
    for r in &rows {
        if let (JobState::Done, Some(Value::Object(m))) = (&r.state, &r.metrics) {
            keys.extend(m.keys().filter(|k| !FIRST.contains(&k.as_str())).cloned());
        }
    }
    let columns: Vec<String> = FIRST.iter().map(|s| s.to_string()).chain(keys).collect();
    let mut csv = String::from("sequence,variant,seed,status");
    for c in &columns {
        csv += ",";
        csv += c;
    }
    csv += ",job_wall_s,commit,error\n";
    for r in &rows {
        let status = match &r.state {
            JobState::Done => "ok",
            JobState::Failed(_) => "failed",
            JobState::Pending => "pending",
        };
        let _ = write!(csv, "{},{},{},{status}", csv_field(&r.job.sequence), csv_field(&r.job.variant), r.job.seed);
        let done = r.state == JobState::Done;
        for c in &columns {
            let v = if done {
                r.metrics.as_ref().map(|m| value_text(&m[c.as_str()])).unwrap_or_default()
            } else {
                String::new()
            };
            let _ = write!(csv, ",{}", csv_field(&v));
        }
        let res = |k: &str| r.result.as_ref().map(|v| value_text(&v[k])).unwrap_or_default();
        let error = match &r.state {
            JobState::Failed(e) => e.clone(),
            _ => String::new(),
        };
        let _ = writeln!(csv, ",{},{},{}", csv_field(&res("job_wall_s")), csv_field(&res("commit")), csv_field(&error));
    }
    let path = out.join("results.csv");
    rodyn_io::write_atomic(&path, |w| w.write_all(csv.as_bytes()))
        .with_context(|| format!("writing {}", path.display()))?;

    // Cells: sequence x variant.
    let cells: Vec<Vec<Cell>> = suite
        .sequences
        .iter()
        .map(|s| {
            suite
                .variants
                .iter()
                .map(|v| {
                    let mine: Vec<&Row> =
                        rows.iter().filter(|r| r.job.sequence == s.name && r.job.variant == v.name).collect();
                    cell(&mine)
                })
                .collect()
        })
        .collect();
    let base = baseline.and_then(|b| suite.variants.iter().position(|v| v.name == b));
    let commits: BTreeSet<String> =
        rows.iter().filter_map(|r| r.result.as_ref().and_then(|v| v["commit"].as_str().map(str::to_owned))).collect();

    let mut md = String::new();
    let seeds_text: Vec<String> = seeds.iter().map(u64::to_string).collect();
    let _ = writeln!(md, "# rodyn bench: {}\n", suite.path.display());
    let _ = writeln!(md, "Written by `{again}` (which writes it again).\n");
    let _ = writeln!(
        md,
        "Seeds {}; commit {}. ATE RMSE over the seeds: mean ± sample std, median, worst; RPE at one frame (RMSE); path = estimated over true length; s/frame after frame 0 and frame 0 in seconds (medians over the seeds); frame 0's field samples in millions (its cost whatever the machine's load).\n",
        seeds_text.join(", "),
        if commits.is_empty() { "-".into() } else { commits.into_iter().collect::<Vec<_>>().join(", ") }
    );
    let mut head = String::from(
        "| sequence | variant | n | ATE [cm] | median | worst | RPE [mm] | RPE [deg] | path | s/frame | frame 0 [s] | frame 0 [M samples] | mask IoU |",
    );
    let mut rule = String::from("|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    if let Some(b) = base {
        let _ = write!(head, " vs {} [cm] | Welch p | diff / pooled std | verdict |", suite.variants[b].name);
        rule += "---|---|---|---|";
    }
    let _ = writeln!(md, "{head}\n{rule}");
    for (s, row) in suite.sequences.iter().zip(&cells) {
        for (v, c) in suite.variants.iter().zip(row) {
            // A sequence x variant none of whose jobs has run yet is only counted below.
            if c.ran == 0 {
                continue;
            }
            let _ = write!(
                md,
                "| {} | {} | {}/{} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                s.name,
                v.name,
                c.ok,
                c.total,
                mean_std(&c.ate_cm, 2),
                f(&c.ate_cm, |s| s.median, 2),
                f(&c.ate_cm, |s| s.max, 2),
                f(&c.rpe_mm, |s| s.mean, 2),
                f(&c.rpe_deg, |s| s.mean, 3),
                f(&c.path, |s| s.mean, 2),
                f(&c.spf, |s| s.median, 3),
                f(&c.first_s, |s| s.median, 1),
                f(&c.first_samples, |s| s.median, 1),
                f(&c.iou, |s| s.mean, 3),
            );
            if let Some(b) = base {
                match versus(c, &row[b]) {
                    Some((d, p, z, verdict)) if suite.variants[b].name != v.name => {
                        let p = p.map_or_else(|| "-".into(), |p| format!("{p:.3}"));
                        let z = if z.is_finite() { format!("{z:+.2}") } else { "-".into() };
                        let _ = write!(md, " {d:+.2} | {p} | {z} | {verdict} |");
                    }
                    _ => md += " | | | |",
                }
            }
            md += "\n";
        }
    }
    if base.is_some() {
        md += "\nverdict: Welch's unequal-variance t-test of the ATE over the seeds, two-sided, at p < 0.05 (`within spread`: the difference is not beyond what the seeds explain).\n";
    }
    let failed: Vec<&Row> = rows.iter().filter(|r| matches!(r.state, JobState::Failed(_))).collect();
    let pending = rows.iter().filter(|r| r.state == JobState::Pending).count();
    if !failed.is_empty() || pending > 0 {
        let _ = writeln!(md, "\n{} failed, {pending} not run.", failed.len());
        for r in failed {
            if let JobState::Failed(e) = &r.state {
                let _ = writeln!(md, "- {}: {e}", r.job.id);
            }
        }
    }
    let path = out.join("summary.md");
    rodyn_io::write_atomic(&path, |w| w.write_all(md.as_bytes()))
        .with_context(|| format!("writing {}", path.display()))?;

    // report.html: the ATE of every sequence x variant, then the whole summary.
    let mut html = String::from(
        "<!DOCTYPE html><html><head><meta charset=\"utf-8\"><title>rodyn bench</title><style>\
         body{font-family:sans-serif;margin:24px;color:#222;max-width:1450px}\
         table{border-collapse:collapse;margin:8px 0}td,th{border:1px solid #bbb;padding:3px 8px;text-align:right}\
         th{background:#eef}td:first-child{text-align:left}.better{background:#dfd}.worse{background:#fdd}.info{color:#555}\
         </style></head><body><h1>rodyn bench</h1>",
    );
    let _ = write!(
        html,
        "<p class=\"info\">suite {} &middot; seeds {} &middot; ATE RMSE [cm], mean ± sample std over the seeds (finished / jobs)</p>",
        escape(&suite.path.display().to_string()),
        escape(&seeds_text.join(", "))
    );
    html += "<table class=\"bench\"><tr><th>sequence</th>";
    for v in &suite.variants {
        let _ = write!(html, "<th>{}</th>", escape(&v.name));
    }
    html += "</tr>";
    for (s, row) in suite.sequences.iter().zip(&cells) {
        let _ = write!(html, "<tr><td>{}</td>", escape(&s.name));
        for (i, c) in row.iter().enumerate() {
            let cmp = base.filter(|&b| b != i).and_then(|b| versus(c, &row[b]));
            let class = match cmp {
                Some((_, _, _, "better")) => " class=\"better\"",
                Some((_, _, _, "worse")) => " class=\"worse\"",
                _ => "",
            };
            let extra = cmp.map_or_else(String::new, |(d, p, ..)| {
                format!("<br>{d:+.2}{}", p.map_or_else(String::new, |p| format!(", p {p:.3}")))
            });
            let _ = write!(html, "<td{class}>{} ({}/{}){extra}</td>", mean_std(&c.ate_cm, 2), c.ok, c.total);
        }
        html += "</tr>";
    }
    html += "</table><h2>Summary</h2><pre>";
    html += &escape(&md);
    html += "</pre></body></html>\n";
    let path = out.join("report.html");
    rodyn_io::write_atomic(&path, |w| w.write_all(html.as_bytes()))
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(md)
}
