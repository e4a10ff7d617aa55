//! Mapping (SPEC 5 and 10): the first frame's map initialisation and global bundle adjustment
//! of the map and the keyframe poses; [`Mapper`] is the loop's stage.

use crate::config::SlamConfig;
use crate::keyframes::{sample_distinct, KeyframeDb};
use crate::masks::MapView;
use crate::pose::{PoseAdam, PoseParam};
use crate::preprocess::{Prepared, Preprocessor};
use crate::rng::{Purpose, Rng};
use crate::scene_box::scene_box;
use crate::state::{Dec, Enc};
use crate::SlamError;
use rodyn_field::{Adam, Engine, Field, Lattice, Mode, Ray, RayBatch, SmoothnessConfig};
use rodyn_geom::Se3;
use std::time::Instant;

/// The mapping stage: the map (made at the first frame: the automatic box needs its depth) and
/// the keyframe database.
pub struct Mapper {
    cfg: SlamConfig,
    map: Option<Map>,
    keyframes: KeyframeDb,
}

/// What the mapping stage did on a frame.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MapReport {
    /// Mapping and the keyframe's insertion, ms.
    pub ms: f64,
    /// The first frame's mapping or bundle adjustment, if it ran.
    pub outcome: Option<MapOutcome>,
}

impl Mapper {
    /// The stage of a run with `cfg`.
    pub fn new(cfg: &SlamConfig) -> Self {
        Self { cfg: cfg.clone(), map: None, keyframes: KeyframeDb::default() }
    }

    /// The first frame (at `world_from_cam`) makes the map box, the map and its first
    /// `mapping.first_frame_iterations`; a later `keyframe` runs global bundle adjustment with
    /// the frame among the keyframes.
    pub fn map(
        &mut self,
        engine: &mut Engine,
        (prepared, pre): (&Prepared, &Preprocessor),
        world_from_cam: Se3,
        (index, keyframe): (usize, bool),
    ) -> Result<MapReport, SlamError> {
        let t = Instant::now();
        let outcome = match &mut self.map {
            None => {
                let bound = scene_box(&self.cfg, prepared, pre, &world_from_cam)?;
                let field = Field::new(self.cfg.field_config(), bound)?;
                let adam = Adam::for_map(&field, self.cfg.mapping.lr as f32);
                let map = self.map.insert(Map { field, adam });
                Some(first_frame(engine, map, &self.cfg, prepared, pre, world_from_cam)?)
            }
            Some(map) if keyframe => {
                let current = (prepared, pre, world_from_cam);
                Some(bundle_adjust(engine, map, &self.cfg, &mut self.keyframes, current, index)?)
            }
            Some(_) => None,
        };
        Ok(MapReport { ms: ms(t), outcome })
    }

    /// Adds the frame as a keyframe (`mapping.keyframe_rays` of its rays stored); returns its
    /// slot.
    pub fn add_keyframe(
        &mut self,
        report: &mut MapReport,
        (index, timestamp_s, world_from_cam): (usize, f64, Se3),
        (prepared, pre): (&Prepared, &Preprocessor),
    ) -> usize {
        let t = Instant::now();
        let mut rng = Rng::for_(self.cfg.seed, Purpose::Keyframe, index, 0);
        let n = self.cfg.mapping.keyframe_rays;
        self.keyframes.add((index, timestamp_s, world_from_cam), (prepared, pre), n, &mut rng);
        report.ms += ms(t);
        self.keyframes.len() - 1
    }

    /// Writes the stage's state: the map into `dir/field.bin`, its optimiser and the keyframes
    /// into the state.
    pub(crate) fn save_state(&self, e: &mut Enc, dir: &std::path::Path) -> Result<(), SlamError> {
        e.bool(self.map.is_some());
        if let Some(map) = &self.map {
            std::fs::create_dir_all(dir)
                .map_err(|err| SlamError::Map { path: dir.into(), message: err.to_string() })?;
            map.field.save(&dir.join("field.bin"))?;
            let (m, v, step) = map.adam.state();
            e.f32s(m);
            e.f32s(v);
            e.u32(step as u32);
        }
        self.keyframes.save_state(e);
        Ok(())
    }

    /// Reads the state [`Mapper::save_state`] wrote.
    pub(crate) fn load_state(&mut self, d: &mut Dec, dir: &std::path::Path) -> Result<(), SlamError> {
        self.map = match d.bool()? {
            true => {
                let field = Field::load(&dir.join("field.bin"))?;
                if field.config() != &self.cfg.field_config() {
                    return Err(d.bad("field.bin was made with another map configuration".into()));
                }
                let mut adam = Adam::for_map(&field, self.cfg.mapping.lr as f32);
                let (m, v, step) = (d.f32s()?, d.f32s()?, d.u32()?);
                adam.set_state(m, v, step as i32)?;
                Some(Map { field, adam })
            }
            false => None,
        };
        self.keyframes = KeyframeDb::load_state(d)?;
        Ok(())
    }

    /// The map, after the first frame.
    pub fn field(&self) -> Option<&Field> {
        self.map.as_ref().map(|m| &m.field)
    }

    /// The keyframes.
    pub fn keyframes(&self) -> &KeyframeDb {
        &self.keyframes
    }

    /// What the mask parts are checked against.
    pub fn view<'a>(&'a self, pre: &'a Preprocessor, engine: &'a mut Engine) -> MapView<'a> {
        MapView { pre, engine, field: self.field(), keyframes: &self.keyframes }
    }
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// The map and its optimiser (one Adam kept from frame 0, as the code).
pub struct Map {
    /// The field.
    pub field: Field,
    /// Its optimiser.
    pub adam: Adam,
}

/// What a mapping call did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MapOutcome {
    /// Iterations run.
    pub iterations: usize,
    /// Loss of the first iteration (rendering terms).
    pub first_loss: f64,
    /// Loss of the last iteration (rendering terms).
    pub last_loss: f64,
    /// Smoothness term of the last iteration that had one.
    pub smoothness: f64,
    /// Iterations with a non-finite loss (no step taken).
    pub rejected: usize,
    /// Rays of the last iteration dropped because their depth lies beyond the map box.
    pub outside_box: usize,
    /// Largest keyframe translation change, metres.
    pub max_keyframe_move_m: f64,
    /// Field evaluations of the geometry decoder over every iteration (the outlier test's
    /// probe included): the call's cost in samples.
    pub samples: usize,
    /// Of those, samples whose colour decoder ran.
    pub colour_samples: usize,
}

/// `n` rays of `prepared`'s map pixels (pose index `pose`).
pub fn frame_rays(
    prepared: &Prepared,
    pre: &Preprocessor,
    pixels: &[u32],
    n: usize,
    pose: u32,
    rng: &mut Rng,
) -> Vec<Ray> {
    let w = pre.camera().width;
    sample_distinct(pixels.len(), n, rng)
        .into_iter()
        .map(|k| {
            let i = pixels[k];
            let (x, y) = (i as usize % w, i as usize / w);
            Ray { dir_cam: pre.dir(i), pose, rgb: prepared.rgb[(x, y)], depth_m: prepared.depth_m[(x, y)], weight: 1.0 }
        })
        .collect()
}

/// The smoothness lattice (SPEC 3): points per axis and their spacing, metres (2.5 m across).
const SMOOTHNESS_POINTS: usize = 63;
const SMOOTHNESS_SPACING_M: f64 = 0.04;

/// What one mapping step runs: the pass's mode, its jitter seed and the smoothness term
/// (lattice and weight) if any.
struct Step {
    mode: Mode,
    seed: u64,
    smoothness: Option<(Lattice, f64)>,
}

/// One pass and an optimiser step; returns the pass's loss (None if not finite: no step).
fn map_step(
    engine: &mut Engine,
    map: &mut Map,
    cfg: &SlamConfig,
    batch: &RayBatch,
    step: Step,
    out: &mut MapOutcome,
) -> Result<Option<f64>, SlamError> {
    let Map { field, adam } = map;
    let Step { mode, seed, smoothness } = step;
    let stats = engine.run(field, batch, &cfg.render_config(seed), &cfg.loss_config(), mode)?;
    out.iterations += 1;
    out.outside_box = stats.dropped_rays;
    out.samples += stats.samples + stats.probe_samples;
    out.colour_samples += stats.colour_samples;
    let mut loss = stats.loss.total;
    if let Some((lattice, weight)) = smoothness {
        let s = engine.smoothness(field, &lattice, weight)?;
        out.smoothness = s;
        loss += s;
    }
    if out.iterations == 1 {
        out.first_loss = stats.loss.total;
    }
    out.last_loss = stats.loss.total;
    let enough = stats.valid_rays as f64 >= crate::tracker::MIN_VALID_SHARE * batch.rays.len() as f64;
    if !loss.is_finite() || !enough || !engine.grad.iter().all(|g| g.is_finite()) {
        out.rejected += 1;
        return Ok(None);
    }
    adam.step(field.params_mut(), &engine.grad)?;
    Ok(Some(loss))
}

/// The first frame (SPEC 10): `first_frame_fit_iterations` Fit passes (the SDF terms alone:
/// no rendering, so a blank map costs samples up to the depth only), then
/// `first_frame_iterations` Map passes, each of `first_frame_rays` rays from the frame at
/// `world_from_cam`, no smoothness. (The code draws from the whole image; its rays without
/// depth add only to the colour term's denominator. Here they come from the static pixels with
/// depth, as every other mapping ray.)
pub fn first_frame(
    engine: &mut Engine,
    map: &mut Map,
    cfg: &SlamConfig,
    prepared: &Prepared,
    pre: &Preprocessor,
    world_from_cam: Se3,
) -> Result<MapOutcome, SlamError> {
    let mp = &cfg.mapping;
    let mut out = MapOutcome::default();
    let mut batch = RayBatch { rays: Vec::new(), world_from_cam: vec![world_from_cam] };
    let fit = mp.first_frame_fit_iterations;
    for it in 0..fit + mp.first_frame_iterations {
        let mut rng = Rng::for_(cfg.seed, Purpose::MapRays, 0, it);
        batch.rays = frame_rays(prepared, pre, &prepared.map_pixels, mp.first_frame_rays, 0, &mut rng);
        if batch.rays.is_empty() {
            break;
        }
        let seed = Rng::for_(cfg.seed, Purpose::MapJitter, 0, it).next_u64();
        let mode = if it < fit { Mode::Fit } else { Mode::Map };
        map_step(engine, map, cfg, &batch, Step { mode, seed, smoothness: None }, &mut out)?;
    }
    Ok(out)
}

/// Global bundle adjustment at frame `frame` (SPEC 10): `iterations` Map passes, each on rays
/// drawn uniformly from the keyframe database plus `max(rays / keyframes, min_frame_rays)` of
/// the current frame (its pose fixed), with the smoothness term; the map's optimiser steps
/// every iteration, the keyframe poses (all but the first, a fresh optimiser per call) every
/// `pose_step_every` iterations on their summed gradients.
pub fn bundle_adjust(
    engine: &mut Engine,
    map: &mut Map,
    cfg: &SlamConfig,
    db: &mut KeyframeDb,
    current: (&Prepared, &Preprocessor, Se3),
    frame: usize,
) -> Result<MapOutcome, SlamError> {
    let mp = &cfg.mapping;
    let (prepared, pre, current_pose) = current;
    let n_kf = db.len();
    let mut out = MapOutcome::default();
    if n_kf == 0 {
        return Ok(out);
    }
    let starts: Vec<Se3> = db.keyframes().iter().map(|k| k.world_from_cam).collect();
    let mut params: Vec<PoseParam> = starts.iter().map(|&p| PoseParam::new(p)).collect();
    let optimise_poses = mp.pose_lr > 0.0 && n_kf > 1;
    let mut adams: Vec<PoseAdam> = (0..n_kf).map(|_| PoseAdam::new(mp.pose_lr, mp.pose_lr, 0.9, 0.999)).collect();
    let mut summed = vec![[0.0f64; 6]; n_kf];
    let smooth_cfg = SmoothnessConfig {
        weight: mp.smoothness_weight * mp.smoothness_every as f64,
        points_per_axis: SMOOTHNESS_POINTS,
        spacing_m: SMOOTHNESS_SPACING_M,
        margin_m: 0.0,
    };
    let frame_n = (mp.rays / n_kf).max(mp.min_frame_rays);
    let mut batch = RayBatch { rays: Vec::new(), world_from_cam: Vec::with_capacity(n_kf + 1) };
    for it in 0..mp.iterations {
        let mut rng = Rng::for_(cfg.seed, Purpose::MapRays, frame, it);
        batch.rays = db.sample(mp.rays, &mut rng);
        batch.rays.extend(frame_rays(prepared, pre, &prepared.map_pixels, frame_n, n_kf as u32, &mut rng));
        if batch.rays.is_empty() {
            // Keyframes whose rays were all masked, and a frame masked whole.
            break;
        }
        batch.world_from_cam.clear();
        batch.world_from_cam.extend(params.iter().map(PoseParam::pose));
        batch.world_from_cam.push(current_pose);
        let smoothness = (mp.smoothness_weight > 0.0 && it % mp.smoothness_every == 0)
            .then(|| {
                Lattice::random(&map.field, &smooth_cfg, Rng::for_(cfg.seed, Purpose::Lattice, frame, it).next_u64())
            })
            .transpose()?
            .map(|l| (l, smooth_cfg.weight));
        let seed = Rng::for_(cfg.seed, Purpose::MapJitter, frame, it).next_u64();
        let stepped = map_step(engine, map, cfg, &batch, Step { mode: Mode::Map, seed, smoothness }, &mut out)?;
        if !optimise_poses {
            continue;
        }
        if stepped.is_some() {
            for k in 1..n_kf {
                let g = params[k].gradient(&engine.pose_grad[k]);
                for (s, v) in summed[k].iter_mut().zip(g) {
                    *s += v;
                }
            }
        }
        // On schedule whether or not this iteration was rejected (its gradient is left out).
        if (it + 1) % mp.pose_step_every == 0 {
            for k in 1..n_kf {
                adams[k].step(&mut params[k], &summed[k]);
                summed[k] = [0.0; 6];
            }
        }
    }
    for (k, p) in params.iter().enumerate() {
        let pose = p.pose();
        out.max_keyframe_move_m = out.max_keyframe_move_m.max((pose.translation - starts[k].translation).norm());
        db.set_pose(k, pose);
    }
    Ok(out)
}
