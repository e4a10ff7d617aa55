//! Seen-through space (beyond the paper): a voxel record of where the keyframes' rays passed
//! and where they ended, and the motion part it gives on every frame.
//!
//! A keyframe's ray from the camera to its measured depth crosses free space: no static surface
//! lies there. Each voxel counts the keyframes that saw through it and knows whether a static
//! surface was measured within one voxel of it. A point measured now in a voxel that several
//! keyframes saw through, with no static surface near, is something that was not there: it
//! moves. Unlike the map's SDF, which reads free in space it never saw too, "seen through"
//! needs a ray. Unlike the flow and depth checks it needs no keyframe of the moment: it runs on
//! every frame, and catches an object moving along an epipolar line or filling the view.
//!
//! The points found are seeds; the part grows from them over the frame's depth (no depth step,
//! no static surface near, a few grid steps at most), so the parts of a person standing in
//! space never seen join the parts that stand where the keyframes saw through.
//!
//! Pixels a keyframe's mask marked as moving carve space but do not mark a static surface (a
//! person the mask found should not make his place static); a voxel measured under the mask in
//! [`SeenConfig::static_after`] keyframes becomes static anyway, so a static object that a
//! mask wrongly found, again and again, is not masked for ever.

use crate::config::{GridConfig, SeenConfig};
use crate::state::{Dec, Enc};
use crate::SlamError;
use rodyn_field::SceneBox;
use rodyn_geom::{Image, Se3, Vec3};
use rodyn_vision::Mask;
use std::collections::VecDeque;

/// Voxels at most (the voxel grows for larger boxes).
pub const MAX_VOXELS: usize = 1 << 22;

const STATIC_HIT: u8 = 1;
const NEAR_STATIC: u8 = 2;

/// The voxel record over the map's box.
pub struct SeenSpace {
    origin: Vec3,
    voxel_m: f64,
    dims: [usize; 3],
    /// Keyframes that saw through each voxel (saturating).
    through: Vec<u8>,
    /// The last keyframe (stamp) that counted in `through`.
    through_stamp: Vec<u16>,
    /// Keyframes that measured the voxel under their motion mask (saturating).
    masked_hits: Vec<u8>,
    masked_stamp: Vec<u16>,
    /// Keyframes that measured the voxel where their motion mask left it (saturating).
    static_hits: Vec<u8>,
    static_stamp: Vec<u16>,
    /// `STATIC_HIT`: a static surface measured in it; `NEAR_STATIC`: in it or a neighbour.
    flags: Vec<u8>,
    keyframes: u32,
}

/// One frame's view for [`SeenSpace::carve`] and [`SeenSpace::moving`]: depth in metres
/// (0 = none), the ray direction (z = 1) of each pixel, the camera pose.
pub struct View<'a, D: Fn(u32) -> [f32; 3]> {
    /// Depth, metres.
    pub depth_m: &'a Image<f32>,
    /// Ray direction of pixel `i` (row-major), z = 1.
    pub dir: D,
    /// The camera.
    pub world_from_cam: Se3,
}

impl<D: Fn(u32) -> [f32; 3]> View<'_, D> {
    fn point(&self, i: usize) -> Option<Vec3> {
        let d = self.depth_m.data()[i];
        if !(d > 0.0 && d.is_finite()) {
            return None;
        }
        let r = (self.dir)(i as u32);
        Some(self.world_from_cam.transform_point(&Vec3::new((r[0] * d) as f64, (r[1] * d) as f64, (r[2] * d) as f64)))
    }
}

impl SeenSpace {
    /// Writes the record into a run's state.
    pub(crate) fn save_state(&self, e: &mut Enc) {
        e.vec3(&self.origin);
        e.f64(self.voxel_m);
        self.dims.iter().for_each(|&n| e.usize(n));
        e.bytes(&self.through);
        e.u16s(&self.through_stamp);
        e.bytes(&self.masked_hits);
        e.u16s(&self.masked_stamp);
        e.bytes(&self.static_hits);
        e.u16s(&self.static_stamp);
        e.bytes(&self.flags);
        e.u32(self.keyframes);
    }

    /// Reads a record [`SeenSpace::save_state`] wrote.
    pub(crate) fn load_state(d: &mut Dec) -> Result<Self, SlamError> {
        let (origin, voxel_m) = (d.vec3()?, d.f64()?);
        let dims = [d.usize()?, d.usize()?, d.usize()?];
        let s = Self {
            origin,
            voxel_m,
            dims,
            through: d.bytes()?,
            through_stamp: d.u16s()?,
            masked_hits: d.bytes()?,
            masked_stamp: d.u16s()?,
            static_hits: d.bytes()?,
            static_stamp: d.u16s()?,
            flags: d.bytes()?,
            keyframes: d.u32()?,
        };
        let n = dims.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
        let Some(n) = n else { return Err(d.bad(format!("a seen-through record of {dims:?} voxels"))) };
        let lens = [s.through.len(), s.through_stamp.len(), s.masked_hits.len(), s.masked_stamp.len()];
        let lens2 = [s.static_hits.len(), s.static_stamp.len(), s.flags.len()];
        if lens.iter().chain(&lens2).any(|&l| l != n) {
            return Err(d.bad(format!("the seen-through record's arrays do not hold {dims:?} voxels")));
        }
        Ok(s)
    }

    /// An empty record over `bound` with voxels of `voxel_m` (larger if the box would need more
    /// than [`MAX_VOXELS`]).
    pub fn new(bound: &SceneBox, voxel_m: f64) -> Self {
        let size: Vec<f64> = (0..3).map(|k| (bound.max[k] - bound.min[k]).max(1e-6)).collect();
        let volume: f64 = size.iter().product();
        let mut voxel_m = voxel_m.max((volume / MAX_VOXELS as f64).cbrt());
        let dims_at = |v: f64| [0, 1, 2].map(|k| ((size[k] / v).ceil() as usize).max(1));
        while dims_at(voxel_m).iter().map(|&d| d as f64).product::<f64>() > MAX_VOXELS as f64 {
            voxel_m *= 1.01;
        }
        let dims = dims_at(voxel_m);
        let n = dims.iter().product();
        Self {
            origin: Vec3::new(bound.min[0], bound.min[1], bound.min[2]),
            voxel_m,
            dims,
            through: vec![0; n],
            through_stamp: vec![0; n],
            masked_hits: vec![0; n],
            masked_stamp: vec![0; n],
            static_hits: vec![0; n],
            static_stamp: vec![0; n],
            flags: vec![0; n],
            keyframes: 0,
        }
    }

    /// The voxel edge, metres.
    pub fn voxel_m(&self) -> f64 {
        self.voxel_m
    }

    fn index(&self, c: [usize; 3]) -> usize {
        c[0] + self.dims[0] * (c[1] + self.dims[1] * c[2])
    }

    fn cell(&self, p: &Vec3) -> Option<[usize; 3]> {
        let mut c = [0usize; 3];
        for k in 0..3 {
            let g = (p[k] - self.origin[k]) / self.voxel_m;
            if !(g >= 0.0 && g < self.dims[k] as f64) {
                return None;
            }
            c[k] = g as usize;
        }
        Some(c)
    }

    /// Adds a keyframe: every `cfg.carve_stride_px`-th pixel's ray is free up to a margin along
    /// it before the surface it ends on (the voxel holding that end point included, so free
    /// space may reach up to a voxel diagonal beyond it; a static surface's own voxel is
    /// protected by its static mark); every pixel with depth marks its voxel, as a static surface where `moving`
    /// leaves it in `cfg.static_keyframes` keyframes (or `cfg.static_after` keyframes measured it
    /// under their masks).
    pub fn carve<D: Fn(u32) -> [f32; 3]>(
        &mut self,
        view: &View<'_, D>,
        moving: &Mask,
        cfg: &SeenConfig,
    ) -> Result<(), SlamError> {
        let (w, h) = (view.depth_m.width(), view.depth_m.height());
        if (moving.width(), moving.height()) != (w, h) {
            return Err(SlamError::Config {
                field: "motion mask".into(),
                message: format!("seen-through record: mask {}x{}, depth {w}x{h}", moving.width(), moving.height()),
            });
        }
        self.keyframes += 1;
        let stamp = (self.keyframes % u16::MAX as u32) as u16 + 1;
        let centre = view.world_from_cam.translation;
        let stride = cfg.carve_stride_px.max(1);
        for y in (0..h).step_by(stride) {
            for x in (0..w).step_by(stride) {
                let i = x + w * y;
                let Some(p) = view.point(i) else { continue };
                let d = view.depth_m.data()[i] as f64;
                let keep = d * (1.0 - cfg.margin_rel) - cfg.margin_m;
                if keep <= 0.0 {
                    continue;
                }
                let end = centre + (p - centre) * (keep / d);
                self.walk(&centre, &end, |s, v| {
                    if s.through_stamp[v] != stamp {
                        s.through_stamp[v] = stamp;
                        s.through[v] = s.through[v].saturating_add(1);
                    }
                });
            }
        }
        for i in 0..w * h {
            let Some(c) = view.point(i).and_then(|p| self.cell(&p)) else { continue };
            let v = self.index(c);
            if !moving.data()[i] {
                if self.static_stamp[v] != stamp {
                    self.static_stamp[v] = stamp;
                    self.static_hits[v] = self.static_hits[v].saturating_add(1);
                    if self.static_hits[v] as usize >= cfg.static_keyframes {
                        self.mark_static(c);
                    }
                }
            } else if self.masked_stamp[v] != stamp {
                self.masked_stamp[v] = stamp;
                self.masked_hits[v] = self.masked_hits[v].saturating_add(1);
                if self.masked_hits[v] as usize >= cfg.static_after {
                    self.mark_static(c);
                }
            }
        }
        Ok(())
    }

    fn mark_static(&mut self, c: [usize; 3]) {
        let v = self.index(c);
        if self.flags[v] & STATIC_HIT != 0 {
            return;
        }
        self.flags[v] |= STATIC_HIT;
        let near = |k: usize| c[k].saturating_sub(1)..=(c[k] + 1).min(self.dims[k] - 1);
        for z in near(2) {
            for y in near(1) {
                for x in near(0) {
                    let n = self.index([x, y, z]);
                    self.flags[n] |= NEAR_STATIC;
                }
            }
        }
    }

    /// Calls `visit` on every voxel the segment `a`-`b` (world) crosses inside the box, in
    /// order (Amanatides and Woo's traversal).
    fn walk(&mut self, a: &Vec3, b: &Vec3, mut visit: impl FnMut(&mut Self, usize)) {
        let ga = (a - self.origin) / self.voxel_m;
        let d = (b - self.origin) / self.voxel_m - ga;
        if !(ga.iter().chain(d.iter()).all(|v| v.is_finite())) {
            return;
        }
        let (mut t0, mut t1) = (0.0f64, 1.0f64);
        for k in 0..3 {
            let hi = self.dims[k] as f64;
            if d[k].abs() < 1e-12 {
                if !(ga[k] >= 0.0 && ga[k] < hi) {
                    return;
                }
                continue;
            }
            let (ta, tb) = ((0.0 - ga[k]) / d[k], (hi - ga[k]) / d[k]);
            t0 = t0.max(ta.min(tb));
            t1 = t1.min(ta.max(tb));
        }
        if t0 >= t1 {
            return;
        }
        let start = ga + d * t0;
        let mut cell = [0usize; 3];
        let mut step = [0isize; 3];
        let (mut t_max, mut t_delta) = ([f64::INFINITY; 3], [f64::INFINITY; 3]);
        for k in 0..3 {
            cell[k] = (start[k].floor().max(0.0) as usize).min(self.dims[k] - 1);
            if d[k] > 0.0 {
                step[k] = 1;
                t_max[k] = ((cell[k] + 1) as f64 - ga[k]) / d[k];
                t_delta[k] = 1.0 / d[k];
            } else if d[k] < 0.0 {
                step[k] = -1;
                t_max[k] = (cell[k] as f64 - ga[k]) / d[k];
                t_delta[k] = -1.0 / d[k];
            }
        }
        let limit = self.dims.iter().sum::<usize>() + 3;
        for _ in 0..limit {
            let v = self.index(cell);
            visit(self, v);
            let k = if t_max[0] <= t_max[1] && t_max[0] <= t_max[2] {
                0
            } else if t_max[1] <= t_max[2] {
                1
            } else {
                2
            };
            if t_max[k] > t1 {
                return;
            }
            let next = cell[k] as isize + step[k];
            if next < 0 || next >= self.dims[k] as isize {
                return;
            }
            cell[k] = next as usize;
            t_max[k] += t_delta[k];
        }
    }

    /// Keyframes that saw through the voxel of `p`, and whether a static surface is near it
    /// (None outside the box).
    pub fn at(&self, p: &Vec3) -> Option<(u8, bool)> {
        let v = self.index(self.cell(p)?);
        Some((self.through[v], self.flags[v] & NEAR_STATIC != 0))
    }

    /// Keyframes added.
    pub fn keyframes(&self) -> u32 {
        self.keyframes
    }

    /// The part of a frame that stands where keyframes saw through ([`SeenConfig`]): seeds on
    /// every `grid.stride_px`-th pixel (seen through by `cfg.min_keyframes` keyframes, no
    /// static surface near, no depth edge at the pixel), grown over the check grid by at most
    /// `cfg.grow_steps` steps through points without a depth step or a static surface near;
    /// regions with at least `cfg.min_points` seeds. A pixel moves where one of the four grid
    /// points around it does and its depth has no step to that point's (or it has no depth).
    /// Also the number of seeds.
    pub fn moving<D: Fn(u32) -> [f32; 3]>(
        &self,
        view: &View<'_, D>,
        (cfg, grid): (&SeenConfig, &GridConfig),
    ) -> (Mask, usize) {
        let depth = view.depth_m;
        let (w, h) = (depth.width(), depth.height());
        let s = grid.stride_px.max(1);
        let (gw, gh) = (w.div_ceil(s), h.div_ceil(s));
        let at = |gx: usize, gy: usize| (gx * s).min(w - 1) + w * (gy * s).min(h - 1);
        let near = |a: f32, b: f32| (a - b).abs() as f64 <= grid.depth_step_rel * a.min(b) as f64;
        let dd = depth.data();
        // 0: no point or static near; 1: may grow into; 2: seed.
        let mut state = vec![0u8; gw * gh];
        let min_kf = cfg.min_keyframes.clamp(1, 255) as u8;
        for gy in 0..gh {
            for gx in 0..gw {
                let i = at(gx, gy);
                let Some(p) = view.point(i) else { continue };
                state[gx + gw * gy] = match self.at(&p) {
                    None => 1,
                    Some((_, true)) => 0,
                    Some((n, false)) => {
                        let (x, y) = (i % w, i / w);
                        let smooth = [(x.wrapping_sub(1), y), (x + 1, y), (x, y.wrapping_sub(1)), (x, y + 1)]
                            .iter()
                            .all(|&(u, v)| depth.get(u, v).is_none_or(|&e| e <= 0.0 || near(dd[i], e)));
                        if n >= min_kf && smooth {
                            2
                        } else {
                            1
                        }
                    }
                };
            }
        }
        let seeds = state.iter().filter(|&&v| v == 2).count();
        let mut out = Image::filled(w, h, false);
        if seeds < cfg.min_points.max(1) {
            return (out, seeds);
        }
        let linked =
            |a: usize, b: usize| state[a] > 0 && state[b] > 0 && near(dd[at(a % gw, a / gw)], dd[at(b % gw, b / gw)]);
        let neighbours = |g: usize| {
            let (gx, gy) = (g % gw, g / gw);
            let mut n = [usize::MAX; 4];
            if gx > 0 {
                n[0] = g - 1;
            }
            if gx + 1 < gw {
                n[1] = g + 1;
            }
            if gy > 0 {
                n[2] = g - gw;
            }
            if gy + 1 < gh {
                n[3] = g + gw;
            }
            n
        };
        // Multi-source growth from the seeds, at most `grow_steps` steps.
        let mut hops = vec![u32::MAX; gw * gh];
        let mut queue = VecDeque::new();
        for (g, &st) in state.iter().enumerate() {
            if st == 2 {
                hops[g] = 0;
                queue.push_back(g);
            }
        }
        while let Some(g) = queue.pop_front() {
            if hops[g] as usize >= cfg.grow_steps {
                continue;
            }
            for n in neighbours(g) {
                if n != usize::MAX && hops[n] == u32::MAX && linked(g, n) {
                    hops[n] = hops[g] + 1;
                    queue.push_back(n);
                }
            }
        }
        // Regions of what was reached, kept with enough seeds.
        let mut region = vec![0u32; gw * gh];
        let mut keep = vec![false];
        for g0 in 0..gw * gh {
            if hops[g0] == u32::MAX || region[g0] != 0 {
                continue;
            }
            let id = keep.len() as u32;
            region[g0] = id;
            let (mut members, mut n_seeds) = (vec![g0], 0usize);
            let mut k = 0;
            while k < members.len() {
                let g = members[k];
                k += 1;
                n_seeds += usize::from(state[g] == 2);
                for n in neighbours(g) {
                    if n != usize::MAX && hops[n] != u32::MAX && region[n] == 0 && linked(g, n) {
                        region[n] = id;
                        members.push(n);
                    }
                }
            }
            keep.push(n_seeds >= cfg.min_points.max(1));
        }
        // Cell by cell (the pixels between four grid points): most cells have no kept corner.
        for gy in 0..gh {
            for gx in 0..gw {
                let corners = [(gx, gy), ((gx + 1).min(gw - 1), gy), (gx, (gy + 1).min(gh - 1))]
                    .into_iter()
                    .chain([((gx + 1).min(gw - 1), (gy + 1).min(gh - 1))])
                    .filter(|&(u, v)| keep[region[u + gw * v] as usize]);
                let mut kept = [(0usize, 0usize); 4];
                let mut n = 0;
                for c in corners {
                    kept[n] = c;
                    n += 1;
                }
                if n == 0 {
                    continue;
                }
                for y in gy * s..((gy + 1) * s).min(h) {
                    for x in gx * s..((gx + 1) * s).min(w) {
                        let d = dd[x + w * y];
                        out.data_mut()[x + w * y] =
                            kept[..n].iter().any(|&(u, v)| d <= 0.0 || !d.is_finite() || near(d, dd[at(u, v)]));
                    }
                }
            }
        }
        (out, seeds)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use rodyn_geom::So3;

    /// Ray directions of a 64x48 camera, focal length 50 px.
    fn dirs(i: u32) -> [f32; 3] {
        let (x, y) = ((i % 64) as f32, (i / 64) as f32);
        [(x - 31.5) / 50.0, (y - 23.5) / 50.0, 1.0]
    }

    fn at(t: Vec3) -> Se3 {
        Se3::new(So3::identity(), t)
    }

    fn bound() -> SceneBox {
        SceneBox { min: [-2.0, -2.0, -1.0], max: [2.0, 2.0, 4.0] }
    }

    #[test]
    fn the_walk_visits_the_voxels_a_segment_crosses_in_order_and_clips_to_the_box() {
        let mut s = SeenSpace::new(&bound(), 0.5);
        assert_eq!(s.dims, [8, 8, 10]);
        let mut seen = Vec::new();
        // Along x through y = 0.25, z = 0.25: from outside the box to x = 0.9.
        s.walk(&Vec3::new(-5.0, 0.25, 0.25), &Vec3::new(0.9, 0.25, 0.25), |_, v| seen.push(v));
        let expect: Vec<usize> = (0..6).map(|x| s.index([x, 4, 2])).collect();
        assert_eq!(seen, expect);
        // A diagonal visits face-adjacent voxels only, and ends at the end point's voxel.
        seen.clear();
        let (a, b) = (Vec3::new(0.1, 0.2, 0.3), Vec3::new(1.7, -1.3, 2.9));
        s.walk(&a, &b, |_, v| seen.push(v));
        let cells: Vec<[usize; 3]> = seen.iter().map(|&v| [v % 8, (v / 8) % 8, v / 64]).collect();
        assert_eq!(cells[0], s.cell(&a).unwrap());
        assert_eq!(*cells.last().unwrap(), s.cell(&b).unwrap());
        for p in cells.windows(2) {
            let steps: usize = (0..3).map(|k| p[0][k].abs_diff(p[1][k])).sum();
            assert_eq!(steps, 1, "{p:?}");
        }
        // Every voxel a dense sampling of the segment meets is visited.
        for t in 0..=1000 {
            let c = s.cell(&(a + (b - a) * (t as f64 / 1000.0))).unwrap();
            assert!(cells.contains(&c), "{c:?}");
        }
        // Entirely outside: nothing.
        seen.clear();
        s.walk(&Vec3::new(5.0, 0.0, 0.0), &Vec3::new(6.0, 0.0, 0.0), |_, v| seen.push(v));
        assert!(seen.is_empty());
    }

    #[test]
    fn a_walk_from_inside_the_box_stops_at_its_face_and_one_entering_from_above_starts_there() {
        let mut s = SeenSpace::new(&bound(), 0.5);
        let mut seen = Vec::new();
        s.walk(&Vec3::new(1.2, 0.25, 0.25), &Vec3::new(9.0, 0.25, 0.25), |_, v| seen.push(v));
        assert_eq!(seen, vec![s.index([6, 4, 2]), s.index([7, 4, 2])]);
        seen.clear();
        s.walk(&Vec3::new(0.25, 0.25, 9.0), &Vec3::new(0.25, 0.25, 2.9), |_, v| seen.push(v));
        assert_eq!(seen, vec![s.index([4, 4, 9]), s.index([4, 4, 8]), s.index([4, 4, 7])]);
        // Not finite (a diverged pose): nothing.
        seen.clear();
        s.walk(&Vec3::new(f64::NAN, 0.0, 0.0), &Vec3::new(0.5, 0.5, 0.5), |_, v| seen.push(v));
        assert!(seen.is_empty());
    }

    #[test]
    fn the_voxel_grows_for_a_large_box() {
        let huge = SceneBox { min: [0.0; 3], max: [100.0; 3] };
        let s = SeenSpace::new(&huge, 0.05);
        assert!(s.dims.iter().product::<usize>() <= MAX_VOXELS);
        assert!(s.voxel_m() > 0.6 && s.voxel_m() < 0.7, "{}", s.voxel_m());
    }

    /// A wall at z = 3 seen by keyframes; a block at z = 1.5-ish appears in front of it in a
    /// later frame, and a smaller one touching the wall.
    #[test]
    fn a_block_where_the_keyframes_saw_the_wall_through_is_found_and_the_wall_is_not() {
        let cfg = SeenConfig { min_points: 4, ..SeenConfig::default() };
        let grid = GridConfig { stride_px: 2, ..GridConfig::default() };
        let mut seen = SeenSpace::new(&bound(), 0.1);
        let wall = Image::filled(64, 48, 3.0f32);
        let none = Image::filled(64, 48, false);
        for k in 0..2 {
            let pose = at(Vec3::new(0.02 * k as f64, 0.0, 0.0));
            seen.carve(&View { depth_m: &wall, dir: dirs, world_from_cam: pose }, &none, &cfg).unwrap();
        }
        let mut frame = wall.clone();
        let block = |x: usize, y: usize| (20..36).contains(&x) && (10..30).contains(&y);
        for y in 0..48 {
            for x in 0..64 {
                if block(x, y) {
                    frame[(x, y)] = 1.5;
                }
            }
        }
        let view = View { depth_m: &frame, dir: dirs, world_from_cam: Se3::identity() };
        let (mask, seeds) = seen.moving(&view, (&cfg, &grid));
        assert!(seeds >= 40, "{seeds}");
        let (mut hit, mut false_px) = (0, 0);
        for y in 0..48 {
            for x in 0..64 {
                match (block(x, y), mask[(x, y)]) {
                    (true, true) => hit += 1,
                    (false, true) => false_px += 1,
                    _ => {}
                }
            }
        }
        assert!(hit as f64 >= 0.95 * 16.0 * 20.0, "{hit}");
        assert_eq!(false_px, 0);
        // A mask of another size is an error, and the record is unchanged.
        let small = Image::filled(32, 24, false);
        let view0 = View { depth_m: &wall, dir: dirs, world_from_cam: Se3::identity() };
        let e = seen.carve(&view0, &small, &cfg).unwrap_err().to_string();
        assert!(e.contains("32x24") && e.contains("64x48"), "{e}");
        assert_eq!(seen.keyframes(), 2);
        // The same block with only one keyframe behind it is not enough (min_keyframes 2).
        let mut one = SeenSpace::new(&bound(), 0.1);
        one.carve(&View { depth_m: &wall, dir: dirs, world_from_cam: Se3::identity() }, &none, &cfg).unwrap();
        assert_eq!(one.moving(&view, (&cfg, &grid)).1, 0);
        // The wall alone: nothing.
        let still = View { depth_m: &wall, dir: dirs, world_from_cam: Se3::identity() };
        let (m, s) = seen.moving(&still, (&cfg, &grid));
        assert_eq!((m.data().iter().filter(|&&v| v).count(), s), (0, 0));
    }

    /// The keyframes saw only the left half of the room; a block standing across the middle is
    /// found in both halves (grown from its seen-through half), but growth stops at its edge.
    #[test]
    fn the_part_grows_from_the_seeds_into_space_never_seen() {
        let cfg = SeenConfig { min_points: 4, grow_steps: 8, ..SeenConfig::default() };
        let grid = GridConfig { stride_px: 2, ..GridConfig::default() };
        let mut seen = SeenSpace::new(&bound(), 0.1);
        let left = Image::from_fn(64, 48, |x, _| if x < 32 { 3.0f32 } else { 0.0 });
        let none = Image::filled(64, 48, false);
        for k in 0..2 {
            let view = View { depth_m: &left, dir: dirs, world_from_cam: at(Vec3::new(0.02 * k as f64, 0.0, 0.0)) };
            seen.carve(&view, &none, &cfg).unwrap();
        }
        let block = |x: usize, y: usize| (20..44).contains(&x) && (10..30).contains(&y);
        let frame = Image::from_fn(64, 48, |x, y| if block(x, y) { 1.5f32 } else { 3.0 });
        let view = View { depth_m: &frame, dir: dirs, world_from_cam: Se3::identity() };
        let (mask, _) = seen.moving(&view, (&cfg, &grid));
        let count = |f: &dyn Fn(usize, usize) -> bool| {
            (0..48).flat_map(|y| (0..64).map(move |x| (x, y))).filter(|&(x, y)| f(x, y) && mask[(x, y)]).count()
        };
        assert!(count(&|x, y| block(x, y) && x >= 32) >= 12 * 20 - 4, "the unseen half");
        assert!(count(&|x, y| block(x, y) && x < 32) >= 12 * 20 - 4, "the seen half");
        assert_eq!(count(&|x, y| !block(x, y)), 0, "the wall, seen or not");
        // Growth stops after `grow_steps` grid steps (2 px each): 3 steps reach x = 38 at most.
        let short = SeenConfig { grow_steps: 3, ..cfg.clone() };
        let (mask, _) = seen.moving(&view, (&short, &grid));
        let beyond = (0..48).flat_map(|y| (40..64).map(move |x| (x, y))).filter(|&p| mask[p]).count();
        assert_eq!(beyond, 0);
        assert!(mask[(36, 20)]);
        // A region needs `min_points` seeds: the block has ~50 on its seen half.
        let strict = SeenConfig { min_points: 80, ..cfg.clone() };
        assert_eq!(seen.moving(&view, (&strict, &grid)).0.data().iter().filter(|&&m| m).count(), 0);
        // Per region: a small box beside the block (a handful of seeds) goes, the block stays.
        let small = |x: usize, y: usize| (4..12).contains(&x) && (34..42).contains(&y);
        let two = Image::from_fn(64, 48, |x, y| if block(x, y) || small(x, y) { 1.5f32 } else { 3.0 });
        let two_view = View { depth_m: &two, dir: dirs, world_from_cam: Se3::identity() };
        let (mask, seeds) = seen.moving(&two_view, (&SeenConfig { min_points: 20, ..cfg.clone() }, &grid));
        assert!(seeds >= 50, "{seeds}");
        assert!(mask[(24, 20)] && !mask[(8, 38)]);
        assert!(seen.moving(&two_view, (&SeenConfig { min_points: 4, ..cfg.clone() }, &grid)).0[(8, 38)]);
        // With no growth, only the seen half (and the grid points beside it).
        let still = SeenConfig { grow_steps: 0, ..cfg.clone() };
        let (mask, _) = seen.moving(&view, (&still, &grid));
        let right = (0..48).flat_map(|y| (36..64).map(move |x| (x, y))).filter(|&p| mask[p]).count();
        assert_eq!(right, 0);
    }

    #[test]
    fn surfaces_become_static_after_enough_keyframes() {
        let cfg = SeenConfig { static_after: 3, ..SeenConfig::default() };
        let mut seen = SeenSpace::new(&bound(), 0.1);
        let depth = Image::filled(64, 48, 2.0f32);
        let all = Image::filled(64, 48, true);
        let p = Vec3::new(0.0, 0.0, 2.0);
        let view = View { depth_m: &depth, dir: dirs, world_from_cam: Se3::identity() };
        for k in 1..=3 {
            seen.carve(&view, &all, &cfg).unwrap();
            assert_eq!(seen.at(&p).unwrap().1, k == 3, "keyframe {k}");
        }
        // Space in front of the surface was seen through by all three.
        assert_eq!(seen.at(&Vec3::new(0.0, 0.0, 1.0)).unwrap(), (3, false));
        assert_eq!(seen.keyframes(), 3);
        assert!(seen.at(&Vec3::new(9.0, 0.0, 0.0)).is_none());
        // Outside the masks a surface is static from its `static_keyframes`-th keyframe on (2):
        // one keyframe that missed a person does not make his place static.
        let (none, mid) = (Image::filled(64, 48, false), Image::filled(64, 48, 2.05f32));
        let mid_view = View { depth_m: &mid, dir: dirs, world_from_cam: Se3::identity() };
        let mut plain = SeenSpace::new(&bound(), 0.1);
        for k in 1..=2 {
            plain.carve(&mid_view, &none, &cfg).unwrap();
            assert_eq!(plain.at(&Vec3::new(0.0, 0.0, 2.05)).unwrap().1, k == 2, "keyframe {k}");
        }
        // Its neighbours are near it too, voxels two away are not.
        assert!(plain.at(&Vec3::new(0.0, 0.0, 2.15)).unwrap().1);
        assert!(plain.at(&Vec3::new(0.0, 0.0, 1.95)).unwrap().1);
        assert!(!plain.at(&Vec3::new(0.0, 0.0, 2.35)).unwrap().1);
        assert!(!plain.at(&Vec3::new(0.0, 0.0, 1.75)).unwrap().1);
    }
}
