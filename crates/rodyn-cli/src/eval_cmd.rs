//! `rodyn eval ...`.

use anyhow::{Context, Result};
use clap::{Args, Subcommand, ValueEnum};
use rodyn_eval::{ate, rpe, Alignment, AteOptions};
use rodyn_io::Trajectory;
use std::path::PathBuf;

#[derive(Subcommand, Debug)]
pub enum EvalCommand {
    /// Absolute trajectory error: associate by timestamp, align (Horn/Umeyama), report the
    /// translation error statistics in metres. Same figures as `evo_ape tum GT EST --align`.
    Ate(AteArgs),
    /// Relative pose error over a frame delta (translation in metres, rotation in degrees).
    Rpe(RpeArgs),
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum AlignArg {
    /// No alignment.
    None,
    /// Rigid alignment, no scale (the paper's protocol).
    Se3,
    /// Similarity alignment (with scale).
    Sim3,
}

/// Two trajectories and how to associate them.
#[derive(Args, Debug)]
pub struct PairArgs {
    /// Ground-truth trajectory (TUM format: timestamp tx ty tz qx qy qz qw).
    #[arg(long)]
    pub gt: PathBuf,
    /// Estimated trajectory (TUM format).
    #[arg(long)]
    pub est: PathBuf,
    /// Largest timestamp difference of an associated pair, seconds.
    #[arg(long, default_value_t = 0.02)]
    pub max_time_diff: f64,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

impl PairArgs {
    fn read(&self) -> Result<(Trajectory, Trajectory)> {
        let gt = Trajectory::read_tum(&self.gt).context("reading the ground truth")?;
        let est = Trajectory::read_tum(&self.est).context("reading the estimate")?;
        Ok((gt, est))
    }
}

#[derive(Args, Debug)]
pub struct AteArgs {
    #[command(flatten)]
    pub pair: PairArgs,
    /// Alignment of the estimate to the ground truth.
    #[arg(long, value_enum, default_value_t = AlignArg::Se3)]
    pub align: AlignArg,
    /// Write a PNG: aligned trajectories seen from above, and the error over time.
    #[arg(long, value_name = "FILE.png")]
    pub plot: Option<PathBuf>,
}

#[derive(Args, Debug)]
pub struct RpeArgs {
    #[command(flatten)]
    pub pair: PairArgs,
    /// Frame delta between the two poses of each relative motion.
    #[arg(long, default_value_t = 1)]
    pub delta: usize,
}

pub fn run(cmd: &EvalCommand) -> Result<()> {
    match cmd {
        EvalCommand::Ate(a) => run_ate(a),
        EvalCommand::Rpe(a) => run_rpe(a),
    }
}

pub fn run_ate(args: &AteArgs) -> Result<()> {
    let (gt, est) = args.pair.read()?;
    let alignment = match args.align {
        AlignArg::None => Alignment::None,
        AlignArg::Se3 => Alignment::Se3,
        AlignArg::Sim3 => Alignment::Sim3,
    };
    let r = ate(&gt, &est, &AteOptions { max_time_diff_s: args.pair.max_time_diff, alignment })?;
    if let Some(p) = &args.plot {
        crate::plot::ate_plot(p, &r).with_context(|| format!("writing the plot {}", p.display()))?;
    }
    let s = &r.stats;
    if args.pair.json {
        let j = serde_json::json!({
            "rmse_m": s.rmse, "mean_m": s.mean, "median_m": s.median, "std_m": s.std,
            "min_m": s.min, "max_m": s.max, "pairs": s.count,
        });
        println!("{j}");
    } else {
        println!(
            "ATE, translation part (m), {:?} alignment, {} pairs of {} estimated / {} ground-truth poses (max dt {} s)",
            alignment,
            s.count,
            est.len(),
            gt.len(),
            args.pair.max_time_diff
        );
        if alignment == Alignment::Sim3 {
            println!("  scale   {:.6}", r.scale);
        }
        for (k, v) in
            [("rmse", s.rmse), ("mean", s.mean), ("median", s.median), ("std", s.std), ("min", s.min), ("max", s.max)]
        {
            println!("  {k:<7} {v:.6}");
        }
        if let Some(p) = &args.plot {
            println!("plot written to {}", p.display());
        }
    }
    Ok(())
}

fn run_rpe(args: &RpeArgs) -> Result<()> {
    let (gt, est) = args.pair.read()?;
    let r = rpe(&gt, &est, args.delta, args.pair.max_time_diff)?;
    let (t, rot) = (&r.translation, &r.rotation_deg);
    if args.pair.json {
        let j = serde_json::json!({
            "delta": r.delta, "pairs": t.count,
            "trans_rmse_m": t.rmse, "trans_mean_m": t.mean, "trans_median_m": t.median, "trans_std_m": t.std, "trans_max_m": t.max,
            "rot_rmse_deg": rot.rmse, "rot_mean_deg": rot.mean, "rot_median_deg": rot.median, "rot_std_deg": rot.std, "rot_max_deg": rot.max,
        });
        println!("{j}");
    } else {
        println!("RPE over {} frame(s), {} relative motions", r.delta, t.count);
        println!("  {:<7} {:>12} {:>12}", "", "trans (m)", "rot (deg)");
        for (k, a, b) in [
            ("rmse", t.rmse, rot.rmse),
            ("mean", t.mean, rot.mean),
            ("median", t.median, rot.median),
            ("std", t.std, rot.std),
            ("max", t.max, rot.max),
        ] {
            println!("  {k:<7} {a:>12.6} {b:>12.6}");
        }
    }
    Ok(())
}
