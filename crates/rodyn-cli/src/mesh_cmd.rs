//! `rodyn mesh MAP --out M.ply`: a mesh from a saved map (OUT/map of `rodyn run`).

use anyhow::{bail, Result};
use rodyn_field::Engine;
use rodyn_geom::Se3;
use rodyn_run::map_file::{read_map, write_ply};
use rodyn_run::mesh_preview::write_mesh_preview;
use rodyn_slam::config::MeshConfig;
use rodyn_slam::{extract_mesh, Views};
use std::path::PathBuf;

/// Arguments of `rodyn mesh`.
#[derive(clap::Args, Debug)]
pub struct MeshArgs {
    /// A map folder (OUT/map of a run, or the run folder).
    pub map: PathBuf,
    /// Marching-cubes voxel, metres.
    #[arg(long, default_value_t = 0.03)]
    pub voxel: f64,
    /// Samples with |SDF| >= this (units of the truncation) are skipped.
    #[arg(long, default_value_t = 3.0)]
    pub skip_abs_sdf: f64,
    /// Farthest depth the keyframes see, metres (frustum culling).
    #[arg(long, default_value_t = 5.0)]
    pub far: f64,
    /// Output PLY file.
    #[arg(long)]
    pub out: PathBuf,
    /// Also write a preview picture (PNG) of the mesh.
    #[arg(long)]
    pub preview: Option<PathBuf>,
}

/// `rodyn mesh MAP --voxel V --out M.ply`.
pub fn run(args: &MeshArgs) -> Result<()> {
    let cfg = MeshConfig { voxel_m: args.voxel, skip_abs_sdf: args.skip_abs_sdf };
    if !(cfg.voxel_m.is_finite() && cfg.voxel_m > 0.0) {
        bail!("--voxel {}: must be a positive size in metres", args.voxel);
    }
    if !(cfg.skip_abs_sdf.is_finite() && cfg.skip_abs_sdf > 0.0 && args.far.is_finite() && args.far > 0.0) {
        bail!("--skip-abs-sdf and --far must be positive numbers");
    }
    let map = read_map(&args.map)?;
    let poses: Vec<Se3> = map.keyframes.iter().map(|k| k.2).collect();
    let views = Views { camera: &map.camera, poses: &poses, far_m: args.far };
    let t = std::time::Instant::now();
    let mesh = extract_mesh(&mut Engine::new(0), &map.field, &views, &cfg)?;
    let mesh = write_ply(mesh, &args.out)?;
    if let (Some(p), Some(first)) = (&args.preview, poses.first()) {
        write_mesh_preview(&mesh, first, p)?;
    }
    eprintln!(
        "rodyn mesh: {} vertices, {} triangles at {} m in {:.1} s -> {}",
        mesh.vertices.len(),
        mesh.faces.len(),
        cfg.voxel_m,
        t.elapsed().as_secs_f64(),
        args.out.display()
    );
    Ok(())
}
