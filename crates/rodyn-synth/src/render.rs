//! Exact ray casting of a frame (depth, normal incidence, shaded colour, label per pixel) and
//! the sensor pass that turns it into what the camera records.

use crate::prim::{Aabb, Hit, Prim, Ray};
use crate::scene::{Layer, Object, Scene};
use crate::sensor::{encode_colour, PixelRng, SensorConfig};
use crate::texture::albedo;
use rayon::prelude::*;
use rodyn_geom::{Image, PinholeCamera, Rgb8, Se3, Vec3};

/// Side of the square pixel tiles primitives are binned into, pixels.
const TILE: usize = 16;

/// Camera-frame ray directions `(x, y, 1)` of every pixel centre (with distortion undone), so
/// the ray parameter of a hit is its depth along z; and, per 16x16 tile, the bounds of its rays'
/// normalised coordinates `[x_min, x_max, y_min, y_max]` (for binning primitives).
#[derive(Clone, Debug)]
pub struct RayTable {
    width: usize,
    height: usize,
    dirs: Vec<Option<Vec3>>,
    tiles_x: usize,
    tile_bounds: Vec<Option<[f64; 4]>>,
}

impl RayTable {
    /// The rays of `camera`.
    pub fn new(camera: &PinholeCamera) -> Self {
        let (w, h) = (camera.width, camera.height);
        let dirs: Vec<Option<Vec3>> = (0..w * h)
            .map(|i| camera.unproject_normalized((i % w) as f64, (i / w) as f64).map(|(x, y)| Vec3::new(x, y, 1.0)))
            .collect();
        let (tiles_x, tiles_y) = (w.div_ceil(TILE), h.div_ceil(TILE));
        let tile_bounds = (0..tiles_x * tiles_y)
            .map(|t| {
                let (tx, ty) = (t % tiles_x, t / tiles_x);
                let mut b: Option<[f64; 4]> = None;
                for y in ty * TILE..((ty + 1) * TILE).min(h) {
                    for x in tx * TILE..((tx + 1) * TILE).min(w) {
                        if let Some(d) = dirs[y * w + x] {
                            let c = b.get_or_insert([d.x, d.x, d.y, d.y]);
                            *c = [c[0].min(d.x), c[1].max(d.x), c[2].min(d.y), c[3].max(d.y)];
                        }
                    }
                }
                b
            })
            .collect();
        Self { width: w, height: h, dirs, tiles_x, tile_bounds }
    }

    /// Image width.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Image height.
    pub fn height(&self) -> usize {
        self.height
    }
}

/// The exact (noise-free) image: per pixel depth along z (0 where the ray hits nothing), the
/// incidence cosine, linear shaded colour and the label of the visible object.
#[derive(Clone, Debug)]
pub struct ExactFrame {
    /// Depth along z, metres; 0 = no hit.
    pub depth_m: Image<f32>,
    /// |cos| of the angle between the ray and the surface normal.
    pub cos: Image<f32>,
    /// Shaded linear colour.
    pub colour: Image<[f32; 3]>,
    /// Label of the visible object (0 = static).
    pub label: Image<u8>,
}

/// An image from a buffer this module sized `w * h` (so `from_vec` cannot fail).
fn img<T: Clone>(w: usize, h: usize, v: Vec<T>) -> Image<T> {
    Image::from_vec(w, h, v).unwrap_or_else(|_| unreachable!("buffers are w*h"))
}

/// Fixed lights (world frame, z up): ambient plus two directional lights. Lambertian shading is
/// view-independent, so a surface point keeps its colour across views.
fn shade(n: &Vec3) -> f64 {
    let l1 = Vec3::new(0.4, -0.6, 1.0).normalize();
    let l2 = Vec3::new(-0.7, 0.3, 0.4).normalize();
    0.32 + 0.55 * n.dot(&l1).max(0.0) + 0.25 * n.dot(&l2).max(0.0)
}

/// A primitive's screen footprint: normalised-coordinate bounds (`None`: straddles the camera
/// plane, test everywhere) and the smallest depth any of its points can have.
struct Footprint {
    rect: Option<[f64; 4]>,
    z_min: f64,
}

fn footprint(b: &Aabb, cam_from_world: &Se3) -> Option<Footprint> {
    let (mut rect, mut z_min, mut z_max) =
        ([f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY], f64::INFINITY, f64::NEG_INFINITY);
    let mut corners = [Vec3::zeros(); 8];
    for (c, p) in corners.iter_mut().enumerate() {
        let w = Vec3::new(
            if c & 1 == 0 { b.min.x } else { b.max.x },
            if c & 2 == 0 { b.min.y } else { b.max.y },
            if c & 4 == 0 { b.min.z } else { b.max.z },
        );
        *p = cam_from_world.transform_point(&w);
        z_min = z_min.min(p.z);
        z_max = z_max.max(p.z);
    }
    if z_max <= 1e-9 {
        return None; // entirely behind the camera
    }
    if z_min <= 1e-3 {
        return Some(Footprint { rect: None, z_min: z_min.max(0.0) });
    }
    for p in &corners {
        let (x, y) = (p.x / p.z, p.y / p.z);
        rect = [rect[0].min(x), rect[1].max(x), rect[2].min(y), rect[3].max(y)];
    }
    Some(Footprint { rect: Some(rect), z_min })
}

/// Casts every pixel's ray against the objects of `layer`.
///
/// Primitives are binned into 16x16 pixel tiles by their projected bounds and sorted by their
/// nearest possible depth, so a pixel tests only the primitives that can cover it and stops
/// once its hit is nearer than the next primitive could be. [`Scene::cast`] is the plain twin
/// (every object, every ray) the tests compare against.
pub fn cast_frame(scene: &Scene, rays: &RayTable, world_from_cam: &Se3, layer: Layer) -> ExactFrame {
    let (w, h) = (rays.width, rays.height);
    let r = world_from_cam.rotation.matrix();
    let origin = world_from_cam.translation;
    let cam_from_world = world_from_cam.inverse();
    let groups: [&[Object]; 2] = match layer {
        Layer::All => [scene.statics, &scene.dynamics],
        Layer::Static => [scene.statics, &[]],
        Layer::Dynamic => [&[], &scene.dynamics],
    };
    let mut prims: Vec<(&Prim, u8, Footprint)> = Vec::new();
    for obj in groups.into_iter().flatten() {
        for p in &obj.prims {
            if let Some(f) = footprint(&p.bounds(), &cam_from_world) {
                prims.push((p, obj.label, f));
            }
        }
    }
    prims.sort_by(|a, b| a.2.z_min.total_cmp(&b.2.z_min));
    let margin = 1e-9;
    let bins: Vec<Vec<u32>> = rays
        .tile_bounds
        .par_iter()
        .map(|tb| {
            let Some(t) = tb else { return Vec::new() };
            (0..prims.len() as u32)
                .filter(|&i| match prims[i as usize].2.rect {
                    None => true,
                    Some(r) => {
                        r[0] <= t[1] + margin && r[1] >= t[0] - margin && r[2] <= t[3] + margin && r[3] >= t[2] - margin
                    }
                })
                .collect()
        })
        .collect();
    let mut depth = vec![0f32; w * h];
    let mut cos = vec![0f32; w * h];
    let mut colour = vec![[0f32; 3]; w * h];
    let mut label = vec![0u8; w * h];
    depth
        .par_chunks_mut(w)
        .zip(cos.par_chunks_mut(w))
        .zip(colour.par_chunks_mut(w))
        .zip(label.par_chunks_mut(w))
        .enumerate()
        .for_each(|(y, (((d_row, c_row), col_row), l_row))| {
            for x in 0..w {
                let Some(dir_cam) = rays.dirs[y * w + x] else { continue };
                let dir = r * dir_cam;
                let ray = Ray { origin, dir };
                let inv = dir.map(|d| 1.0 / d);
                let mut best: Option<(Hit, u8)> = None;
                let mut t_max = f64::INFINITY;
                for &i in &bins[(y / TILE) * rays.tiles_x + x / TILE] {
                    let (p, label, f) = &prims[i as usize];
                    if f.z_min >= t_max {
                        break;
                    }
                    if let Some(hit) = p.intersect(&ray, &inv, t_max) {
                        t_max = hit.t;
                        best = Some((hit, *label));
                    }
                }
                let Some((hit, label)) = best else { continue };
                d_row[x] = hit.t as f32;
                c_row[x] = (hit.normal.dot(&dir).abs() / dir.norm()) as f32;
                let a = albedo(hit.material, &hit.local);
                let s = shade(&hit.normal);
                col_row[x] = [(a[0] * s) as f32, (a[1] * s) as f32, (a[2] * s) as f32];
                l_row[x] = label;
            }
        });
    ExactFrame { depth_m: img(w, h, depth), cos: img(w, h, cos), colour: img(w, h, colour), label: img(w, h, label) }
}

/// What the sensor records of an exact frame: 8-bit colour and 16-bit depth.
///
/// `colour` is the (possibly motion-blurred) linear colour to encode; `gain` scales it
/// (exposure).
pub fn sense(
    exact: &ExactFrame,
    colour: &Image<[f32; 3]>,
    gain: f64,
    sensor: &SensorConfig,
    rng: &PixelRng,
) -> (Image<Rgb8>, Image<u16>) {
    let (w, h) = (exact.depth_m.width(), exact.depth_m.height());
    let depth = exact.depth_m.data();
    let mut rgb = vec![[0u8; 3]; w * h];
    let mut raw = vec![0u16; w * h];
    rgb.par_chunks_mut(w).zip(raw.par_chunks_mut(w)).enumerate().for_each(|(y, (rgb_row, raw_row))| {
        for x in 0..w {
            let i = y * w + x;
            let c = colour.data()[i];
            for k in 0..3 {
                let noise = if sensor.colour_noise > 0.0 {
                    sensor.colour_noise * rng.normal_approx(i, 10 + k as u64)
                } else {
                    0.0
                };
                rgb_row[x][k] = encode_colour(c[k] as f64 * gain, noise);
            }
            let z = depth[i] as f64;
            if z <= 0.0 || !sensor.depth_kept(z, exact.cos.data()[i] as f64, rng.uniform(i, 1)) {
                continue;
            }
            // Nearest exact depth in the 3x3 window (no hit = far away).
            let mut nearest = f64::INFINITY;
            for yy in y.saturating_sub(1)..(y + 2).min(h) {
                for xx in x.saturating_sub(1)..(x + 2).min(w) {
                    let d = depth[yy * w + xx] as f64;
                    if d > 0.0 {
                        nearest = nearest.min(d);
                    }
                }
            }
            if sensor.in_edge_shadow(z, nearest) {
                continue;
            }
            let n = if sensor.depth_noise_coeff > 0.0 { rng.normal(i, 2) } else { 0.0 };
            raw_row[x] = sensor.depth_units(z, n);
        }
    });
    (img(w, h, rgb), img(w, h, raw))
}
