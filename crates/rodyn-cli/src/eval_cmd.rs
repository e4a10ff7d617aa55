//! `rodyn eval ...`.

use anyhow::{Context, Result};
use clap::{Args, Subcommand, ValueEnum};
use rodyn_eval::{
    ate, cull_mesh, reconstruction_metrics, rpe, Alignment, AteOptions, CullOptions, MeshRole, ReconOptions, Views,
    DEFAULT_SAMPLES,
};
use rodyn_geom::PinholeCamera;
use rodyn_io::{CameraConfig, CameraPreset, PlyMesh, Trajectory};
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Subcommand, Debug)]
pub enum EvalCommand {
    /// Absolute trajectory error: associate by timestamp, align (Horn/Umeyama), report the
    /// translation error statistics in metres. Same figures as `evo_ape tum GT EST --align`.
    Ate(AteArgs),
    /// Relative pose error over a frame delta (translation in metres, rotation in degrees).
    Rpe(RpeArgs),
    /// Reconstruction metrics of a mesh against a ground-truth mesh (BONN protocol): optionally
    /// cull the mesh to the faces the cameras of a trajectory saw, sample points on both
    /// surfaces, report accuracy and completion (cm), completion ratio, precision, recall and
    /// F-score (%, within a threshold).
    Recon(ReconArgs),
    /// Motion-mask quality: IoU of estimated against ground-truth masks, per frame.
    Masks(crate::eval_masks::MaskArgs),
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

#[derive(Args, Debug)]
pub struct ReconArgs {
    /// Estimated mesh (PLY).
    #[arg(long, value_name = "MESH.ply")]
    pub mesh: PathBuf,
    /// Ground-truth mesh (PLY).
    #[arg(long, value_name = "GT.ply")]
    pub gt: PathBuf,
    /// Camera trajectory (TUM format, camera-to-world, in the meshes' world frame): cull the
    /// mesh to the faces these cameras saw. Needs --camera.
    #[arg(long, requires = "camera", value_name = "TRAJ")]
    pub traj: Option<PathBuf>,
    /// Camera of the trajectory: a preset (fr1, fr2, fr3, bonn) or a camera TOML file (its
    /// pinhole part; lens distortion is ignored, as on undistorted images). Needs --traj.
    #[arg(long, requires = "traj", value_name = "CAM")]
    pub camera: Option<String>,
    /// Points sampled on each surface.
    #[arg(long, default_value_t = DEFAULT_SAMPLES)]
    pub samples: usize,
    /// Seed of the sampling.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Distance threshold of the completion ratio, precision and recall, metres.
    #[arg(long, default_value_t = 0.05)]
    pub threshold: f64,
    /// Cull by the frustum only (no occlusion test).
    #[arg(long, requires = "traj")]
    pub no_occlusion: bool,
    /// Occlusion test: a vertex is hidden only behind a surface this much nearer, metres.
    #[arg(long, default_value_t = 0.03)]
    pub occlusion_tolerance: f64,
    /// Farthest depth a camera sees, metres (default: no limit).
    #[arg(long, requires = "traj")]
    pub max_depth: Option<f64>,
    /// Also cull the ground-truth mesh (when it has surfaces no camera faced).
    #[arg(long, requires = "traj")]
    pub cull_gt: bool,
    /// Culling decides per vertex: faces with a longer edge are first subdivided, metres.
    #[arg(long, default_value_t = 0.1)]
    pub max_edge: f64,
    /// Write the culled estimate to this PLY (culls a second time).
    #[arg(long, requires = "traj", value_name = "FILE.ply")]
    pub culled_out: Option<PathBuf>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

pub fn run(cmd: &EvalCommand) -> Result<()> {
    match cmd {
        EvalCommand::Ate(a) => run_ate(a),
        EvalCommand::Rpe(a) => run_rpe(a),
        EvalCommand::Recon(a) => run_recon(a),
        EvalCommand::Masks(a) => crate::eval_masks::run(a),
    }
}

/// A camera preset name or a camera TOML file, as `rodyn info --camera`.
fn read_camera(arg: &str) -> Result<PinholeCamera> {
    let config = if Path::new(arg).is_file() || arg.ends_with(".toml") {
        CameraConfig::read_toml(Path::new(arg))?
    } else {
        CameraPreset::from_name(arg)?.config()
    };
    config.camera().with_context(|| format!("camera {arg}"))
}

fn run_recon(args: &ReconArgs) -> Result<()> {
    let start = Instant::now();
    let est = PlyMesh::read(&args.mesh).context("reading the estimated mesh")?;
    let gt = PlyMesh::read(&args.gt).context("reading the ground-truth mesh")?;
    let cameras = match (&args.traj, &args.camera) {
        (Some(t), Some(c)) => Some((Trajectory::read_tum(t).context("reading the trajectory")?, read_camera(c)?)),
        _ => None,
    };
    let cull = cameras.as_ref().map(|_| CullOptions {
        occlusion: !args.no_occlusion,
        occlusion_tolerance_m: args.occlusion_tolerance,
        max_depth_m: args.max_depth.unwrap_or(f64::INFINITY),
        cull_ground_truth: args.cull_gt,
        max_edge_m: args.max_edge,
    });
    let views = cameras.as_ref().map(|(trajectory, camera)| Views { camera, trajectory });
    let options = ReconOptions { seed: args.seed, samples: args.samples, threshold_m: args.threshold, cull };
    let r = reconstruction_metrics(&est, &gt, views.as_ref(), &options)?;
    if let (Some(out), Some(v), Some(c)) = (&args.culled_out, &views, &cull) {
        cull_mesh(&est, v, c, MeshRole::Estimate)?
            .write(out)
            .with_context(|| format!("writing the culled mesh {}", out.display()))?;
    }
    if args.json {
        let culling = r.cull.map(|c| {
            serde_json::json!({
                "occlusion": c.occlusion, "occlusion_tolerance_m": c.occlusion_tolerance_m,
                "max_depth_m": c.max_depth_m.is_finite().then_some(c.max_depth_m), "cull_gt": c.cull_ground_truth,
                "max_edge_m": c.max_edge_m.is_finite().then_some(c.max_edge_m),
            })
        });
        let j = serde_json::json!({
            "accuracy_cm": r.accuracy_cm, "completion_cm": r.completion_cm,
            "completion_ratio_pct": r.completion_ratio_pct, "precision_pct": r.precision_pct,
            "recall_pct": r.recall_pct, "f_score_pct": r.f_score_pct, "threshold_m": r.threshold_m,
            "samples": r.samples, "seed": r.seed, "est_faces": r.est_faces, "est_faces_evaluated": r.est_faces_evaluated,
            "gt_faces": r.gt_faces, "gt_faces_evaluated": r.gt_faces_evaluated, "est_area_m2": r.est_area_m2,
            "gt_area_m2": r.gt_area_m2, "cameras": r.cameras, "culling": culling,
        });
        println!("{j}");
        return Ok(());
    }
    println!(
        "Reconstruction, {} points per surface (seed {}), threshold {} cm",
        r.samples,
        r.seed,
        100.0 * r.threshold_m
    );
    let culled = |evaluated: usize, culled: bool| match (culled, &r.cull) {
        (true, Some(c)) => format!(
            ", {evaluated} (subdivided to {} m edges) seen by {} cameras ({})",
            c.max_edge_m,
            r.cameras,
            if c.occlusion {
                format!("frustum + occlusion {} cm", 100.0 * c.occlusion_tolerance_m)
            } else {
                "frustum".into()
            }
        ),
        _ => String::new(),
    };
    let gt_culled = r.cull.is_some_and(|c| c.cull_ground_truth);
    println!(
        "  estimate      {}: {} faces{}, {:.4} m^2",
        args.mesh.display(),
        r.est_faces,
        culled(r.est_faces_evaluated, true),
        r.est_area_m2
    );
    println!(
        "  ground truth  {}: {} faces{}, {:.4} m^2",
        args.gt.display(),
        r.gt_faces,
        culled(r.gt_faces_evaluated, gt_culled),
        r.gt_area_m2
    );
    for (k, v, unit) in [
        ("accuracy", r.accuracy_cm, "cm"),
        ("completion", r.completion_cm, "cm"),
        ("completion ratio", r.completion_ratio_pct, "%"),
        ("precision", r.precision_pct, "%"),
        ("recall", r.recall_pct, "%"),
        ("F-score", r.f_score_pct, "%"),
    ] {
        println!("  {k:<17} {v:>9.4} {unit}");
    }
    if let Some(out) = &args.culled_out {
        println!("culled mesh written to {}", out.display());
    }
    println!("({:.2} s)", start.elapsed().as_secs_f64());
    Ok(())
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
        rodyn_run::plot::ate_plot(p, &r).with_context(|| format!("writing the plot {}", p.display()))?;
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
