//! `rodyn`: dense RGB-D SLAM for dynamic scenes. See `rodyn --help`.

mod bench;
mod demo;
mod eval_cmd;
mod eval_masks;
mod flow_cmd;
mod info;
mod masks;
mod mesh_cmd;
mod progress;
mod render_cmd;
mod report_cmd;
mod run_cmd;
mod segment_cmd;
mod synth;

use anyhow::Result;
use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// rodyn: robust dense RGB-D SLAM for dynamic scenes (RoDyn-SLAM, on the CPU).
#[derive(Parser, Debug)]
#[command(name = "rodyn", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Describe and check an RGB-D sequence (TUM layout) before a run: frames, timing, dropped
    /// frames, camera and depth scale with where they came from, a depth histogram, ground-truth
    /// coverage, and a warning for what looks wrong (e.g. depth in the wrong units)
    #[command(visible_alias = "check")]
    Info(info::InfoArgs),
    /// Evaluate a trajectory (ATE, RPE) or a reconstruction (mesh metrics) against ground truth.
    #[command(subcommand)]
    Eval(eval_cmd::EvalCommand),
    /// Run the demo on data rodyn makes itself: renders a small synthetic dynamic RGB-D sequence
    /// (walking_xyz), runs SLAM on it with its own motion masks, and prints the ATE and the
    /// masks' IoU against the ground truth.
    Demo(demo::DemoArgs),
    /// Run SLAM on an RGB-D sequence: trajectory, map, mesh, timing (and metrics with --eval).
    Run(run_cmd::RunArgs),
    /// Extract a mesh from a saved map (OUT/map of `rodyn run`).
    Mesh(mesh_cmd::MeshArgs),
    /// Render colour and depth from a run's map at its poses (or others), with sheets beside
    /// the input frames.
    Render(render_cmd::RenderArgs),
    /// One self-contained HTML page of one or more runs (figures embedded; several runs side by
    /// side).
    Report(report_cmd::ReportArgs),
    /// Make a synthetic dynamic RGB-D sequence with complete ground truth (TUM layout, label
    /// masks, static mesh), or insert moving people into a real sequence (--composite).
    Synth(synth::SynthArgs),
    /// Dense optical flow (DIS) between two images, written as a Middlebury .flo file.
    Flow(flow_cmd::FlowArgs),
    /// Person segmentation of an image (or a folder of images) into mask PNGs (255 = person).
    Segment(segment_cmd::SegmentArgs),
    /// Run a suite (sequences x variants x seeds) and tabulate ATE mean ± std over the seeds;
    /// resumable, on local workers or a Slurm job array.
    Bench(bench::BenchArgs),
    /// One job of a `rodyn bench` Slurm array (run by the array's script).
    #[command(hide = true)]
    BenchTask(bench::TaskArgs),
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Info(a) => info::run(&a),
        Command::Eval(c) => eval_cmd::run(&c),
        Command::Demo(a) => demo::run(&a),
        Command::Synth(a) => synth::run(&a),
        Command::Run(a) => run_cmd::run(&a),
        Command::Mesh(a) => mesh_cmd::run(&a),
        Command::Render(a) => render_cmd::run(&a),
        Command::Report(a) => report_cmd::run(&a),
        Command::Flow(a) => flow_cmd::run(&a),
        Command::Segment(a) => segment_cmd::run(&a),
        Command::Bench(a) => bench::run(&a),
        Command::BenchTask(a) => bench::run_task(&a),
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
