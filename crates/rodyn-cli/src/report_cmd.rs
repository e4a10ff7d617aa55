//! `rodyn report RUN [RUN ...]`: one self-contained HTML page of one or more runs
//! (`rodyn_run::report`).

use anyhow::Result;
use clap::Args;
use rodyn_run::report::{write_report, ReportOptions};
use std::path::PathBuf;

/// Arguments of `rodyn report`.
#[derive(Args, Debug)]
pub struct ReportArgs {
    /// Run folders of `rodyn run`.
    #[arg(required = true)]
    pub runs: Vec<PathBuf>,
    /// The page (default: RUN/report.html for one run, report.html here for several).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Rendered views of the map per run (0: none; each takes a few seconds).
    #[arg(long, default_value_t = 3)]
    pub views: usize,
    /// Sampled frames with their motion-mask overlay per run.
    #[arg(long, default_value_t = 4)]
    pub mask_frames: usize,
    /// The sequence, for runs whose run.json does not name it.
    #[arg(long)]
    pub seq: Option<PathBuf>,
}

pub fn run(args: &ReportArgs) -> Result<()> {
    let options = ReportOptions { views: args.views, mask_frames: args.mask_frames, seq: args.seq.clone() };
    write_report(&args.runs, args.out.as_deref(), &options)?;
    Ok(())
}
