//! `cargo bench -p rodyn-geom [-- --iters N]`: ms per marching-cubes extraction of a
//! 200 x 300 x 167 grid (the SPEC's 0.03 m mesh of a 6 x 9 x 5 m box, 10.0 M samples), single
//! thread, for two SDFs in units of a 0.05 m truncation (as the map's decoder gives) with the
//! SPEC's skip bound |s| >= 3:
//! - `sphere`: one sphere of radius 2 m (a sparse surface, like a room's walls);
//! - `sphere field`: a lattice of spheres of radius 0.18 m every 0.5 m (a dense surface: about
//!   10x the crossing cells of the sphere);
//!
//! and, for each, the slab path (`marching_cubes_slab` over 8 z-slabs one after the other, then
//! `merge_slabs`), whose total is what a caller pays without threads; with threads the slabs run
//! in parallel and only the merge remains serial.

use rodyn_geom::{marching_cubes, marching_cubes_slab, merge_slabs, MeshSlab};
use std::time::Instant;

const DIMS: [usize; 3] = [200, 300, 167];
const VOXEL_M: f64 = 0.03;
const TRUNCATION_M: f64 = 0.05;
const SKIP_ABS_GE: f32 = 3.0;
const SLABS: usize = 8;

fn grid(sdf_m: Sdf) -> Vec<f32> {
    let mut values = Vec::with_capacity(DIMS.iter().product());
    for z in 0..DIMS[2] {
        for y in 0..DIMS[1] {
            for x in 0..DIMS[0] {
                let p = [x as f64 * VOXEL_M, y as f64 * VOXEL_M, z as f64 * VOXEL_M];
                values.push((sdf_m(p) / TRUNCATION_M) as f32);
            }
        }
    }
    values
}

/// An SDF in metres of a point in metres.
type Sdf = fn([f64; 3]) -> f64;

/// A sphere of radius 2 m in the middle of the box.
fn sphere(p: [f64; 3]) -> f64 {
    let d = [p[0] - 3.0, p[1] - 4.5, p[2] - 2.5];
    (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() - 2.0
}

/// Spheres of radius 0.18 m centred at (0.25, 0.25, 0.25) + 0.5 m * integers.
fn sphere_field(p: [f64; 3]) -> f64 {
    let d = p.map(|c| c - ((c - 0.25) / 0.5).round() * 0.5 - 0.25);
    (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() - 0.18
}

fn median(mut ms: Vec<f64>) -> f64 {
    ms.sort_by(f64::total_cmp);
    ms[ms.len() / 2]
}

fn main() {
    let mut iters = 7;
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--iters") {
        match args.get(i + 1).and_then(|s| s.parse().ok()) {
            Some(n) if n > 0 => iters = n,
            _ => {
                eprintln!("--iters needs a positive integer");
                std::process::exit(2);
            }
        }
    }
    let fields: [(&str, Sdf); 2] = [("sphere", sphere), ("sphere field", sphere_field)];
    println!(
        "marching cubes, {} x {} x {} = {:.1} M samples, {iters} iterations (median ms), 1 thread",
        DIMS[0],
        DIMS[1],
        DIMS[2],
        DIMS.iter().product::<usize>() as f64 / 1e6
    );
    let layers = DIMS[2] - 1;
    for (name, sdf) in &fields {
        let values = grid(*sdf);
        let (mut whole, mut slabs_ms, mut merge_ms) = (Vec::new(), Vec::new(), Vec::new());
        let mut mesh = None;
        for _ in 0..iters + 1 {
            let t = Instant::now();
            let Ok(m) = marching_cubes(&values, DIMS, 0.0, Some(SKIP_ABS_GE)) else {
                eprintln!("extraction failed");
                std::process::exit(1);
            };
            whole.push(t.elapsed().as_secs_f64() * 1e3);
            let t = Instant::now();
            let slabs: Result<Vec<MeshSlab>, _> = (0..SLABS)
                .map(|i| {
                    let z = layers * i / SLABS..layers * (i + 1) / SLABS;
                    marching_cubes_slab(&values, DIMS, 0.0, Some(SKIP_ABS_GE), z)
                })
                .collect();
            let Ok(slabs) = slabs else {
                eprintln!("slab extraction failed");
                std::process::exit(1);
            };
            slabs_ms.push(t.elapsed().as_secs_f64() * 1e3);
            let t = Instant::now();
            let Ok(merged) = merge_slabs(&slabs) else {
                eprintln!("merge failed");
                std::process::exit(1);
            };
            merge_ms.push(t.elapsed().as_secs_f64() * 1e3);
            if merged != m {
                eprintln!("merged slabs differ from the whole-grid mesh");
                std::process::exit(1);
            }
            mesh = Some(m);
        }
        // The first run builds the tables and warms the caches: not timed.
        let (whole, slabs_ms, merge_ms) =
            (median(whole[1..].to_vec()), median(slabs_ms[1..].to_vec()), median(merge_ms[1..].to_vec()));
        let (nv, nt) = mesh.map_or((0, 0), |m| (m.vertices.len(), m.triangles.len()));
        println!(
            "{name:>13}: {whole:7.1} ms  ({:.1} ns/sample; {nv} vertices, {nt} triangles)   {SLABS} slabs {slabs_ms:7.1} ms + merge {merge_ms:5.1} ms",
            whole * 1e6 / DIMS.iter().product::<usize>() as f64
        );
    }
}
