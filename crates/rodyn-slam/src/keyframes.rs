//! The keyframe database (SPEC 5): for every keyframe its pose and a random subset of its static
//! pixels with depth, stored as rays, from which bundle adjustment draws uniformly.

use crate::preprocess::{Prepared, Preprocessor};
use crate::rng::Rng;
use crate::state::{Dec, Enc};
use crate::SlamError;
use rodyn_field::Ray;
use rodyn_geom::Se3;

/// A stored ray: camera-frame direction (z = 1), colour, depth.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StoredRay {
    /// Direction in the camera frame, z = 1.
    pub dir_cam: [f32; 3],
    /// Observed colour in [0, 1].
    pub rgb: [f32; 3],
    /// Observed depth, metres (> 0).
    pub depth_m: f32,
}

impl StoredRay {
    /// As a ray of the map engine using pose `pose`.
    pub fn ray(&self, pose: u32) -> Ray {
        Ray { dir_cam: self.dir_cam, pose, rgb: self.rgb, depth_m: self.depth_m, weight: 1.0 }
    }
}

/// One keyframe.
#[derive(Clone, Debug, PartialEq)]
pub struct Keyframe {
    /// Index of its frame in the run.
    pub frame: usize,
    /// Time of its colour image, seconds.
    pub timestamp_s: f64,
    /// Its pose (moved by bundle adjustment).
    pub world_from_cam: Se3,
    /// Its stored rays.
    pub rays: Vec<StoredRay>,
}

/// Every keyframe of the run.
#[derive(Clone, Debug, Default)]
pub struct KeyframeDb {
    keyframes: Vec<Keyframe>,
    total_rays: usize,
}

/// Draws `n` distinct indices of `0..len` (all of them, shuffled, if `n >= len`), uniformly.
pub fn sample_distinct(len: usize, n: usize, rng: &mut Rng) -> Vec<usize> {
    if n >= len {
        let mut all: Vec<usize> = (0..len).collect();
        rng.shuffle(&mut all);
        return all;
    }
    if n * 4 > len {
        // Dense: a partial Fisher-Yates shuffle.
        let mut all: Vec<usize> = (0..len).collect();
        for i in 0..n {
            let j = i + rng.below(len - i);
            all.swap(i, j);
        }
        all.truncate(n);
        return all;
    }
    // Sparse: rejection against what was drawn (the set is only asked for membership; the
    // order is the draw order, so the result is deterministic).
    let mut seen = std::collections::HashSet::with_capacity(2 * n);
    let mut out = Vec::with_capacity(n);
    while out.len() < n {
        let i = rng.below(len);
        if seen.insert(i) {
            out.push(i);
        }
    }
    out
}

impl KeyframeDb {
    /// Adds a keyframe: `frame` (index, time, pose) with up to `n_rays` of `source`'s map pixels
    /// (the prepared frame and its preprocessor) drawn at random.
    pub fn add(&mut self, frame: (usize, f64, Se3), source: (&Prepared, &Preprocessor), n_rays: usize, rng: &mut Rng) {
        let (frame, timestamp_s, world_from_cam) = frame;
        let (prepared, pre) = source;
        let w = pre.camera().width;
        let rays: Vec<StoredRay> = sample_distinct(prepared.map_pixels.len(), n_rays, rng)
            .into_iter()
            .map(|k| {
                let i = prepared.map_pixels[k];
                let (x, y) = (i as usize % w, i as usize / w);
                StoredRay { dir_cam: pre.dir(i), rgb: prepared.rgb[(x, y)], depth_m: prepared.depth_m[(x, y)] }
            })
            .collect();
        self.total_rays += rays.len();
        self.keyframes.push(Keyframe { frame, timestamp_s, world_from_cam, rays });
    }

    /// Writes the database into a run's state.
    pub(crate) fn save_state(&self, e: &mut Enc) {
        e.usize(self.keyframes.len());
        for k in &self.keyframes {
            e.usize(k.frame);
            e.f64(k.timestamp_s);
            e.se3(&k.world_from_cam);
            let flat: Vec<f32> =
                k.rays.iter().flat_map(|r| [r.dir_cam, r.rgb].concat().into_iter().chain([r.depth_m])).collect();
            e.f32s(&flat);
        }
    }

    /// Reads a database [`KeyframeDb::save_state`] wrote.
    pub(crate) fn load_state(d: &mut Dec) -> Result<Self, SlamError> {
        let mut db = Self::default();
        for _ in 0..d.len(8)? {
            let (frame, timestamp_s, world_from_cam) = (d.usize()?, d.f64()?, d.se3()?);
            let flat = d.f32s()?;
            if flat.len() % 7 != 0 {
                return Err(d.bad(format!("keyframe {frame}: {} ray values, not a multiple of 7", flat.len())));
            }
            let rays: Vec<StoredRay> = flat
                .chunks_exact(7)
                .map(|c| StoredRay { dir_cam: [c[0], c[1], c[2]], rgb: [c[3], c[4], c[5]], depth_m: c[6] })
                .collect();
            db.total_rays += rays.len();
            db.keyframes.push(Keyframe { frame, timestamp_s, world_from_cam, rays });
        }
        Ok(db)
    }

    /// The keyframes, oldest first.
    pub fn keyframes(&self) -> &[Keyframe] {
        &self.keyframes
    }

    /// Number of keyframes.
    pub fn len(&self) -> usize {
        self.keyframes.len()
    }

    /// True before the first keyframe.
    pub fn is_empty(&self) -> bool {
        self.keyframes.is_empty()
    }

    /// The last keyframe.
    pub fn last(&self) -> Option<&Keyframe> {
        self.keyframes.last()
    }

    /// Sets keyframe `k`'s pose.
    pub fn set_pose(&mut self, k: usize, world_from_cam: Se3) {
        if let Some(kf) = self.keyframes.get_mut(k) {
            kf.world_from_cam = world_from_cam;
        }
    }

    /// `n` rays drawn uniformly without replacement from every stored ray, each with its
    /// keyframe's index as the pose index.
    pub fn sample(&self, n: usize, rng: &mut Rng) -> Vec<Ray> {
        let mut starts = Vec::with_capacity(self.keyframes.len());
        let mut at = 0;
        for kf in &self.keyframes {
            starts.push(at);
            at += kf.rays.len();
        }
        sample_distinct(self.total_rays, n, rng)
            .into_iter()
            .map(|g| {
                let k = starts.partition_point(|&s| s <= g) - 1;
                self.keyframes[k].rays[g - starts[k]].ray(k as u32)
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn distinct_samples_are_distinct_and_deterministic() {
        for (len, n) in [(10, 3), (10, 10), (10, 30), (100_000, 2048), (1000, 600)] {
            let a = sample_distinct(len, n, &mut Rng::new(5, 1));
            let b = sample_distinct(len, n, &mut Rng::new(5, 1));
            assert_eq!(a, b);
            assert_eq!(a.len(), n.min(len));
            let mut s = a.clone();
            s.sort_unstable();
            s.dedup();
            assert_eq!(s.len(), a.len());
            assert!(a.iter().all(|&i| i < len));
        }
        // Roughly uniform: each of 10 cells of 0..1000 gets about a tenth of 500 draws.
        let a = sample_distinct(1000, 500, &mut Rng::new(1, 2));
        for cell in 0..10 {
            let c = a.iter().filter(|&&i| i / 100 == cell).count();
            assert!((30..=70).contains(&c), "cell {cell}: {c}");
        }
    }
}
