//! The SLAM loop end to end on a synthetic static scene with exact poses.
#![allow(clippy::unwrap_used)]

mod common;
use common::*;
use rodyn_field::{Adam, Engine, Field};
use rodyn_geom::{Image, Se3, Vec6};
use rodyn_slam::config::{GridConfig, KeyframeAlign, MapCheckConfig, NonKeyframePose};
use rodyn_slam::keyframes::KeyframeDb;
use rodyn_slam::mapper::{bundle_adjust, first_frame, Map};
use rodyn_slam::motion::{map_veto, MotionMasker, VetoOutcome};
use rodyn_slam::rng::{Purpose, Rng};
use rodyn_slam::tracker::{TrackFailure, MAX_LOSS_RATIO};
use rodyn_slam::{Preprocessor, Slam};

/// ATE bound of the 23-frame run: measured 0.57 cm without the segmentation network (the run is
/// deterministic: seeded, 2 workers); identity poses give 9.0 cm.
const ATE_BOUND_M: f64 = 0.015;

fn run(cfg: rodyn_slam::SlamConfig, frames: &[rodyn_slam::Frame], first: Se3) -> (Slam, Vec<rodyn_slam::FrameReport>) {
    let mut slam = Slam::new(cfg, camera()).unwrap().with_first_pose(first);
    let reports = frames.iter().map(|f| slam.process(f).unwrap()).collect();
    (slam, reports)
}

#[test]
fn tracks_a_static_scene_and_keyframes_carry_their_frames() {
    let (mut frames, gt) = sequence(23, 0.3);
    // Uneven frame times (still increasing): the blend between keyframes goes by time.
    for (k, f) in frames.iter_mut().enumerate() {
        f.timestamp_s += 0.004 * (k % 3) as f64;
    }
    // Without the segmentation network: it marks ~26% of this toy room as a person on frame 0,
    // where no map exists yet to veto it, and the ATE then spreads over 1.0-3.0 cm across seeds
    // (measured 3.03, 1.87, 1.23 cm for seeds 0-2; 1.03, 1.83, 2.71 cm without the depth trim).
    // The loop's accuracy is what this test is about: 0.57 cm without the network.
    let mut cfg = small_config();
    cfg.motion.semantic = false;
    let (slam, reports) = run(cfg, &frames, gt[0]);
    let est: Vec<Se3> = slam.trajectory().iter().map(|p| p.1).collect();
    let ate = ate_rmse(&est, &gt);
    let identity = ate_rmse(&vec![gt[0]; gt.len()], &gt);
    eprintln!("static scene, 23 frames: ATE {:.2} cm (identity poses: {:.2} cm)", 100.0 * ate, 100.0 * identity);
    assert!(ate < ATE_BOUND_M, "ATE {ate} m");
    assert!(identity > 4.0 * ATE_BOUND_M, "the motion is too small to tell: {identity} m");
    assert_eq!(slam.keyframes().len(), 5);
    assert!(reports.iter().skip(1).all(|r| r.tracking.render.is_some() && !r.no_depth));
    assert!(reports.iter().all(|r| r.tracking.rays_outside_box() < 0.05), "the automatic box holds the room");
    // Keyframes are where bundle adjustment left them. A frame between keyframes a and b is its
    // pose relative to a (a's pose times the relative pose at tracking time) moved the time share
    // s of the way to its pose relative to b, so the two keyframes' corrections meet without a
    // jump: the step from frame b - 1 into b is nearer the tracked step than a's anchoring gives.
    let kfs = slam.keyframes().keyframes();
    let tracked = |i: usize| reports[i].world_from_cam;
    let relative_to =
        |k: &rodyn_slam::keyframes::Keyframe, i: usize| k.world_from_cam * tracked(k.frame).inverse() * tracked(i);
    for k in kfs {
        let (dt, dr) = est[k.frame].distance_to(&k.world_from_cam);
        assert!(dt < 1e-12 && dr < 1e-12, "keyframe {}: {dt} m, {dr} rad", k.frame);
    }
    let mut nearer = 0;
    for w in kfs.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        for i in a.frame + 1..b.frame {
            let (from_a, from_b) = (relative_to(a, i), relative_to(b, i));
            let share = (frames[i].timestamp_s - a.timestamp_s) / (b.timestamp_s - a.timestamp_s);
            let expect = from_a * Se3::exp(&((from_a.inverse() * from_b).log() * share));
            let (dt, dr) = est[i].distance_to(&expect);
            assert!(dt < 1e-9 && dr < 1e-9, "frame {i}: {dt} m, {dr} rad from the blend");
        }
        let step =
            |p: Se3| (p.inverse() * est[b.frame]).distance_to(&(tracked(b.frame - 1).inverse() * tracked(b.frame))).0;
        let (bridged, anchored) = (step(est[b.frame - 1]), step(relative_to(a, b.frame - 1)));
        assert!(bridged <= anchored + 1e-12, "into keyframe {}: {bridged} m against {anchored} m", b.frame);
        nearer += usize::from(bridged < anchored);
    }
    assert!(nearer > 0, "bundle adjustment moved no keyframe relative to the next");
    // Frames after the last keyframe stay relative to it.
    let last = kfs.last().unwrap();
    for (i, pose) in est.iter().enumerate().skip(last.frame + 1) {
        let (dt, dr) = pose.distance_to(&relative_to(last, i));
        assert!(dt < 1e-9 && dr < 1e-9, "frame {i}: {dt} m, {dr} rad from the last keyframe's");
    }
    assert!(last.frame + 1 < frames.len(), "no frame after the last keyframe");
    // Bundle adjustment did move keyframes after they were added.
    let moved = kfs.iter().skip(1).any(|k| k.world_from_cam.distance_to(&reports[k.frame].world_from_cam).0 > 1e-6);
    assert!(moved);
}

/// A first frame that starts with Fit iterations (the SDF terms alone, no rendering) tracks the
/// static scene within the same bound, for fewer field samples on frame 0 than the rendered
/// iterations it replaces.
#[test]
fn a_first_frame_fitted_on_the_sdf_terms_first_tracks_the_scene() {
    let (frames, gt) = sequence(21, 0.3);
    let mut cfg = small_config();
    cfg.motion.semantic = false;
    let rendered = run(cfg.clone(), &frames[..1], gt[0]).1[0].mapping.outcome.unwrap();
    cfg.mapping.first_frame_fit_iterations = 100;
    cfg.mapping.first_frame_iterations = 50;
    let (slam, reports) = run(cfg, &frames, gt[0]);
    let fitted = reports[0].mapping.outcome.unwrap();
    assert_eq!((rendered.iterations, fitted.iterations), (150, 150));
    assert!(fitted.samples < rendered.samples * 3 / 4, "{} against {} samples", fitted.samples, rendered.samples);
    assert!(fitted.colour_samples < rendered.colour_samples / 2, "{fitted:?} against {rendered:?}");
    let est: Vec<Se3> = slam.trajectory().iter().map(|p| p.1).collect();
    let ate = ate_rmse(&est, &gt);
    eprintln!(
        "first frame 100 Fit + 50 rendered: ATE {:.2} cm; frame 0 {} samples against {} rendered",
        100.0 * ate,
        fitted.samples,
        rendered.samples
    );
    assert!(ate < ATE_BOUND_M, "ATE {ate} m");
}

/// The paper's rule: non-keyframes keep the edge pose, without render tracking.
#[test]
fn non_keyframes_can_keep_the_edge_pose_alone() {
    let (frames, gt) = sequence(11, 0.3);
    let mut cfg = small_config();
    cfg.motion.semantic = false; // as the static run above: the loop, not the network
    cfg.tracking.non_keyframe_pose = NonKeyframePose::Edge;
    let (slam, reports) = run(cfg, &frames, gt[0]);
    for r in reports.iter().skip(1) {
        let edge = r.tracking.edge.unwrap_or_else(|| panic!("frame {}: no edge pose", r.index));
        if r.keyframe {
            assert!(r.tracking.render.is_some(), "keyframe {} is render-tracked", r.index);
        } else {
            assert!(r.tracking.render.is_none(), "frame {}", r.index);
            assert_eq!(r.world_from_cam, edge.world_from_cam, "frame {}", r.index);
        }
    }
    let est: Vec<Se3> = slam.trajectory().iter().map(|p| p.1).collect();
    let ate = ate_rmse(&est, &gt);
    let identity = ate_rmse(&vec![gt[0]; gt.len()], &gt);
    // Measured 1.94 cm (identity poses 4.95 cm) against 0.56 cm with render refinement over 21
    // frames: this scene's smooth textures give few edges. The bound asks for tracking clearly
    // better than standing still, not for the refined accuracy.
    eprintln!("edge-only non-keyframes, 11 frames: ATE {:.2} cm (identity {:.2} cm)", 100.0 * ate, 100.0 * identity);
    assert!(ate < 0.6 * identity, "ATE {ate} m, identity poses {identity} m");
}

#[test]
fn same_seed_same_trajectory_bit_for_bit() {
    let (frames, gt) = sequence(7, 0.3);
    let mut cfg = small_config();
    cfg.mapping.first_frame_iterations = 40;
    cfg.tracking.iterations = 4;
    cfg.mapping.iterations = 4;
    let tum = |s: &Slam| s.trajectory().iter().map(|p| p.1.to_tum().map(f64::to_bits)).collect::<Vec<_>>();
    let (a, _) = run(cfg.clone(), &frames, gt[0]);
    let (b, _) = run(cfg.clone(), &frames, gt[0]);
    assert_eq!(tum(&a), tum(&b));
    cfg.seed = 1;
    let (c, _) = run(cfg, &frames, gt[0]);
    assert_ne!(tum(&a), tum(&c), "another seed, other draws");
}

#[test]
fn a_frame_without_depth_is_carried_by_constant_velocity() {
    let (mut frames, gt) = sequence(9, 0.3);
    let (w, h) = (frames[7].depth_m.width(), frames[7].depth_m.height());
    frames[7].depth_m = Image::filled(w, h, 0.0);
    let mut cfg = small_config();
    cfg.mapping.first_frame_iterations = 60;
    cfg.tracking.iterations = 4;
    cfg.mapping.iterations = 4;
    let (slam, reports) = run(cfg, &frames, gt[0]);
    assert!(reports[7].no_depth && reports[7].tracking.render.is_none());
    let traj = slam.trajectory();
    let predicted = traj[6].1 * (traj[5].1.inverse() * traj[6].1);
    assert!(traj[7].1.distance_to(&predicted).0 < 1e-9, "{:?} vs {:?}", traj[7].1, predicted);
    assert!(!reports[8].no_depth && reports[8].tracking.render.is_some(), "the run goes on");
}

/// A frame whose static pixels all stand where the keyframes saw through is masked whole by
/// the seen-through part after it was found usable: render tracking has no ray left. The frame
/// keeps its edge pose (here edge tracking finds too few edges: the constant-velocity guess),
/// neither maps nor becomes a keyframe (the next frame does), and the run goes on. It stopped with "invalid ray
/// batch: no rays", as the TUM composite did at frame 185 with `--no-edge --fast` after the
/// pose went 25 cm off. Keyframe-due frame 10 sees the room at half its depth; a first run tells
/// which of its pixels the part masks, and in the second its given mask covers all the others.
#[test]
fn a_frame_masked_whole_after_the_usable_check_keeps_its_pose_guess() {
    let (mut frames, gt) = sequence(12, 0.3);
    frames[10].depth_m.data_mut().iter_mut().for_each(|d| *d *= 0.5);
    // Given masks (empty) keep the network off, as in the static runs above.
    for f in &mut frames {
        f.motion_mask = Some(Image::filled(160, 120, false));
    }
    let mut cfg = small_config();
    cfg.mapping.first_frame_iterations = 60;
    cfg.tracking.iterations = 4;
    cfg.mapping.iterations = 4;
    let run = |frames: &[rodyn_slam::Frame]| {
        let mut slam = Slam::new(cfg.clone(), camera()).unwrap().with_first_pose(gt[0]);
        let reports = frames.iter().map(|f| slam.process(f)).collect::<Result<Vec<_>, _>>();
        (slam, reports)
    };
    let (slam, first) = run(&frames);
    let seen = first.unwrap()[10].mask.parts.seen.clone().expect("the seen-through part fired on frame 10").kept;
    let masked = seen.data().iter().filter(|&&m| m).count();
    frames[10].motion_mask =
        Some(slam.mask_at_input_size(&Image::from_fn(seen.width(), seen.height(), |x, y| !seen[(x, y)])));
    let (slam, reports) = run(&frames);
    let reports = reports.expect("the run goes on");
    let r = &reports[10];
    eprintln!("frame 10: the part masks {masked} pixels; moving share {:.3}", r.mask.moving_fraction);
    assert!(masked >= 100, "usable before the part: {masked} pixels");
    assert_eq!(r.mask.moving_fraction, 1.0);
    assert!(r.mask.parts.seen.is_some() && r.tracking.render.is_none(), "no ray left to render-track");
    assert!(r.no_depth && r.mapping.outcome.is_none() && !r.keyframe);
    // Frame 10 passes the keyframe on to frame 11.
    assert_eq!(slam.keyframes().keyframes().iter().map(|k| k.frame).collect::<Vec<_>>(), [0, 5, 11]);
    let traj = slam.trajectory();
    let guess = match r.tracking.edge {
        Some(e) => e.world_from_cam,
        None => traj[9].1 * (traj[8].1.inverse() * traj[9].1),
    };
    assert!(traj[10].1.distance_to(&guess).0 < 1e-9, "{:?} vs {guess:?}", traj[10].1);
    assert!(reports[11].tracking.render.is_some());
}

/// A keyframe-due frame seen from elsewhere (the camera turned 30 degrees for one frame, as a
/// glitch or a wrong timestamp association would give) fails tracking: its pose is the
/// constant-velocity prediction, it neither maps nor becomes a keyframe, the next frame becomes
/// the keyframe instead, and the other frames track as in the run without the glitch. (Turned
/// 70 degrees, the motion mask covers the whole frame: the path of a frame without depth.)
#[test]
fn a_frame_whose_tracking_fails_neither_maps_nor_becomes_a_keyframe() {
    let (mut frames, gt) = sequence(14, 0.3);
    let clean = frames.clone();
    let turned = gt[10] * Se3::exp(&Vec6::new(0.0, 0.0, 0.0, 0.0, 30f64.to_radians(), 0.0));
    frames[10] = render(&turned, &camera(), frames[10].timestamp_s);
    let mut cfg = small_config();
    cfg.motion.semantic = false;
    for align in [KeyframeAlign::Off, KeyframeAlign::Depth] {
        cfg.tracking.keyframe_align = align;
        let (slam, reports) = run(cfg.clone(), &frames, gt[0]);
        let r = &reports[10];
        eprintln!("{align:?}: frame 10: {:?}", r.tracking.failure);
        // The turned view shares a third of its static pixels with the map: render tracking
        // finds no pose that fits them (the alignment still keeps more than its floor).
        let Some(TrackFailure::RenderLoss(ratio)) = r.tracking.failure else {
            panic!("{align:?}: frame 10's tracking failure: {:?}", r.tracking.failure)
        };
        assert!(ratio > MAX_LOSS_RATIO);
        assert!(reports.iter().enumerate().all(|(i, r)| r.tracking.failure.is_none() == (i != 10)));
        assert!(!r.keyframe && r.mapping.outcome.is_none() && !r.no_depth);
        assert_eq!(slam.keyframes().keyframes().iter().map(|k| k.frame).collect::<Vec<_>>(), [0, 5, 11]);
        // Its pose is the constant-velocity prediction from the two frames before, as tracked.
        let pose = |i: usize| reports[i].world_from_cam;
        let predicted = pose(9) * (pose(8).inverse() * pose(9));
        assert!(pose(10).distance_to(&predicted).0 < 1e-9, "{:?} vs {predicted:?}", pose(10));
        let (reference, _) = run(cfg.clone(), &clean, gt[0]);
        let others = |s: &Slam| -> Vec<Se3> {
            s.trajectory().iter().enumerate().filter(|(i, _)| *i != 10).map(|(_, p)| p.1).collect()
        };
        let gt_others: Vec<Se3> = gt.iter().enumerate().filter(|(i, _)| *i != 10).map(|(_, p)| *p).collect();
        let (glitch, without) = (ate_rmse(&others(&slam), &gt_others), ate_rmse(&others(&reference), &gt_others));
        eprintln!(
            "{align:?}: ATE without frame 10: {:.2} cm; the run without the glitch {:.2} cm",
            glitch * 100.0,
            without * 100.0
        );
        assert!(glitch < ATE_BOUND_M && glitch < without + 0.005, "{glitch} m against {without} m");
    }
}

/// A keyframe masked whole (a person at the lens) leaves the fundamental matrix no
/// correspondence: its windows flag nothing, and the run goes on without it.
#[test]
fn a_keyframe_masked_whole_does_not_stop_the_run() {
    let (mut frames, gt) = sequence(7, 0.3);
    frames[5].motion_mask = Some(Image::filled(160, 120, true));
    let mut cfg = small_config();
    cfg.mapping.first_frame_iterations = 60;
    cfg.tracking.iterations = 4;
    cfg.mapping.iterations = 4;
    let mut slam = Slam::new(cfg, camera()).unwrap().with_first_pose(gt[0]);
    for (i, f) in frames.iter().enumerate() {
        let r = slam.process(f).unwrap_or_else(|e| panic!("frame {i}: {e}"));
        assert_eq!(r.no_depth, i == 5, "frame {i}");
    }
}

#[test]
fn bundle_adjustment_pulls_perturbed_keyframes_towards_the_truth() {
    let (frames, gt) = sequence(16, 0.3);
    let mut cfg = small_config();
    cfg.mapping.pose_lr = 0.0;
    let pre = Preprocessor::new(&cfg, &camera()).unwrap();
    let prepared: Vec<_> = frames.iter().enumerate().map(|(i, f)| pre.prepare(f, i).unwrap()).collect();
    let bound = rodyn_slam::scene_box::scene_box(&cfg, &prepared[0], &pre, &gt[0]).unwrap();
    let field = Field::new(cfg.field_config(), bound).unwrap();
    let adam = Adam::for_map(&field, cfg.mapping.lr as f32);
    let mut map = Map { field, adam };
    let mut engine = Engine::new(2);
    first_frame(&mut engine, &mut map, &cfg, &prepared[0], &pre, gt[0]).unwrap();
    // Map with exact keyframe poses first (poses frozen).
    let mut db = KeyframeDb::default();
    for k in [0usize, 5, 10, 15] {
        let mut rng = Rng::for_(cfg.seed, Purpose::Keyframe, k, 0);
        if k > 0 {
            bundle_adjust(&mut engine, &mut map, &cfg, &mut db, (&prepared[k], &pre, gt[k]), k).unwrap();
        }
        db.add((k, frames[k].timestamp_s, gt[k]), (&prepared[k], &pre), cfg.mapping.keyframe_rays, &mut rng);
    }
    // Perturb keyframes 1..3 by ~2 cm and ~1 degree, then adjust them with the map.
    let wrong: Vec<Se3> = (0..4)
        .map(
            |k| if k == 0 { gt[0] } else { Se3::exp(&Vec6::new(0.012, -0.01, 0.012, 0.01, -0.012, 0.008)) * gt[5 * k] },
        )
        .collect();
    for (k, p) in wrong.iter().enumerate() {
        db.set_pose(k, *p);
    }
    let err = |db: &KeyframeDb| -> f64 {
        (1..4).map(|k| db.keyframes()[k].world_from_cam.distance_to(&gt[5 * k]).0).sum::<f64>() / 3.0
    };
    let before = err(&db);
    cfg.mapping.pose_lr = 0.003;
    cfg.mapping.iterations = 40;
    for round in 0..2 {
        bundle_adjust(&mut engine, &mut map, &cfg, &mut db, (&prepared[15], &pre, gt[15]), 100 + round).unwrap();
    }
    let after = err(&db);
    eprintln!(
        "keyframe translation error: {:.2} cm before, {:.2} cm after bundle adjustment",
        100.0 * before,
        100.0 * after
    );
    assert!(after < 0.5 * before, "{before} -> {after}");
    assert_eq!(db.keyframes()[0].world_from_cam, gt[0], "the first keyframe is fixed");
}

#[test]
fn no_masked_pixel_reaches_the_map() {
    // The left 40% of every frame is marked moving: no keyframe ray, no map pixel and no
    // tracking pixel of a prepared frame may come from it (or its dilation).
    let (mut frames, gt) = sequence(11, 0.3);
    for f in &mut frames {
        let (w, h) = (f.rgb.width(), f.rgb.height());
        f.motion_mask = Some(Image::from_fn(w, h, |x, _| x < w * 2 / 5));
    }
    let mut cfg = small_config();
    cfg.mapping.first_frame_iterations = 40;
    cfg.tracking.iterations = 4;
    cfg.mapping.iterations = 4;
    let (slam, reports) = run(cfg.clone(), &frames, gt[0]);
    let cam = *slam.camera();
    // Processed pixels left of this are masked (scale 1, crop 8, dilation `mask_dilation_px`).
    let edge = (camera().width * 2 / 5) as f64 - cam_crop(&cfg) + cfg.preprocess.mask_dilation_px as f64;
    let mut rays = 0;
    for kf in slam.keyframes().keyframes() {
        for r in &kf.rays {
            let u = cam.fx * r.dir_cam[0] as f64 + cam.cx;
            assert!(u > edge - 0.5, "keyframe {} ray at u = {u} (mask ends at {edge})", kf.frame);
            rays += 1;
        }
    }
    assert!(rays > 1000);
    assert!(reports.iter().all(|r| r.mask.moving_fraction > 0.35));
    let pre = rodyn_slam::Preprocessor::new(&cfg, &camera()).unwrap();
    let p = pre.prepare(&frames[3], 3).unwrap();
    let w = cam.width;
    for &i in p.map_pixels.iter().chain(&p.track_pixels) {
        let (x, y) = (i as usize % w, i as usize / w);
        assert!(!p.moving[(x, y)] && (x as f64) > edge - 0.5, "pixel {x},{y}");
    }
}

fn cam_crop(cfg: &rodyn_slam::SlamConfig) -> f64 {
    cfg.preprocess.crop_px as f64
}

#[test]
fn the_map_check_drops_regions_on_the_map_and_keeps_those_in_front_of_it() {
    let (frames, gt) = sequence(6, 0.3);
    let mut cfg = small_config();
    cfg.mapping.first_frame_iterations = 100;
    cfg.tracking.iterations = 4;
    cfg.mapping.iterations = 4;
    let (slam, _) = run(cfg.clone(), &frames, gt[0]);
    let pre = Preprocessor::new(&cfg, &camera()).unwrap();
    let p = pre.prepare(&frames[5], 5).unwrap();
    let pose = slam.trajectory()[5].1;
    let (w, h) = (p.depth_m.width(), p.depth_m.height());
    // Two blocks marked moving: the left one at the measured depth (the static room, which the
    // map holds), the right one pulled 30% towards the camera (free space in front of the map,
    // as a person walking in front of a wall).
    let left = |x: usize| x > w / 8 && x < 3 * w / 8;
    let right = |x: usize| x > 5 * w / 8 && x < 7 * w / 8;
    let rows = |y: usize| y > h / 3 && y < 2 * h / 3;
    let mask = Image::from_fn(w, h, |x, y| rows(y) && (left(x) || right(x)));
    let depth =
        Image::from_fn(w, h, |x, y| if rows(y) && right(x) { 0.7 * p.depth_m[(x, y)] } else { p.depth_m[(x, y)] });
    let field = slam.field().unwrap().clone();
    let mut engine = Engine::new(2);
    let check = &cfg.motion.map_check;
    let grid = cfg.motion.grid.clone();
    let tr = cfg.map.truncation_m;
    let VetoOutcome { kept, in_free_space, stats } =
        map_veto(&mut engine, &field, &mask, &depth, |i| pre.dir(i), &pose, tr, (check, &grid), None).unwrap();
    // The room's depth steps split the blocks into pieces (the left one: the wall and a strip of
    // a box in front of it, judged with the whole block); all of the left is on the map.
    assert!(stats.regions > 2 && stats.dropped >= 1 && stats.dropped < stats.regions, "{stats:?}");
    for y in 0..h {
        for x in 0..w {
            assert_eq!(kept[(x, y)], rows(y) && right(x), "pixel {x},{y}");
        }
    }
    // The block in front stands where the map holds free space: it moves for certain.
    assert_eq!(in_free_space, kept);
    // The two blocks joined by a bridge at the measured depth: one region by plain
    // connectivity, split at the depth step into the part on the map (the left block and the
    // bridge, dropped) and the block in front of it (kept).
    let bridge = |x: usize, y: usize| y == h / 2 && x >= 3 * w / 8 && x <= 5 * w / 8;
    let joined = Image::from_fn(w, h, |x, y| mask[(x, y)] || bridge(x, y));
    let VetoOutcome { kept, stats, .. } =
        map_veto(&mut engine, &field, &joined, &depth, |i| pre.dir(i), &pose, tr, (check, &grid), None).unwrap();
    assert!(stats.dropped >= 1 && stats.dropped < stats.regions, "{stats:?}");
    // The block in front is kept whole and the wall behind the left block (beyond 1.5 m, the
    // boxes are nearer) is dropped.
    for i in 0..w * h {
        let (x, y) = (i % w, i / w);
        if rows(y) && right(x) {
            assert!(kept.data()[i], "pixel {x},{y} in front of the map");
        }
        if rows(y) && left(x) && depth.data()[i] > 1.5 {
            assert!(!kept.data()[i], "pixel {x},{y} on the wall");
        }
    }
    // Without the split and without free-space clusters the joined blob is one region, judged
    // as a whole: the wall and the block in front share one fate.
    let plain = MapCheckConfig { free_cluster_points: 0, ..check.clone() };
    let plain_grid = GridConfig { depth_step_rel: 0.0, ..grid.clone() };
    let VetoOutcome { kept, stats, .. } =
        map_veto(&mut engine, &field, &joined, &depth, |i| pre.dir(i), &pose, tr, (&plain, &plain_grid), None).unwrap();
    assert_eq!(stats.regions, 1);
    assert!(kept == joined || !kept.data().iter().any(|&m| m));
    // The wall behind the left block joined to a smaller block in front: static as a whole (the
    // test's small map holds only part of the wall's points on its surface, so static from 30%
    // here); with free-space clusters the block in front stays (a keyframe saw the room through
    // it, and the map reads free there) and the wall goes.
    let wall = |x: usize, y: usize| rows(y) && left(x) && depth[(x, y)] > 1.5;
    let near = |x: usize| x > 5 * w / 8 && x < 6 * w / 8;
    // A bridge from the wall's right end (a box stands beside it) to the block in front.
    let xw = (0..3 * w / 8).rev().find(|&x| wall(x, h / 2)).expect("the wall shows in the block");
    let link = |x: usize, y: usize| y == h / 2 && x >= xw && x <= 5 * w / 8 + 1;
    let joined = Image::from_fn(w, h, |x, y| wall(x, y) || (rows(y) && near(x)) || link(x, y));
    let plain = MapCheckConfig { static_share: 0.3, ..plain };
    let VetoOutcome { kept, .. } =
        map_veto(&mut engine, &field, &joined, &depth, |i| pre.dir(i), &pose, tr, (&plain, &plain_grid), None).unwrap();
    assert!((0..w * h).all(|i| !(rows(i / w) && near(i % w) && kept.data()[i])), "judged static with the wall");
    let clusters = MapCheckConfig { free_cluster_points: check.free_cluster_points, keyframe_witness: false, ..plain };
    assert!(clusters.free_cluster_points > 0);
    // Without a keyframe that saw through it, the map's word is not enough (it reads free in
    // space it never saw too).
    let VetoOutcome { kept, .. } =
        map_veto(&mut engine, &field, &joined, &depth, |i| pre.dir(i), &pose, tr, (&clusters, &plain_grid), None)
            .unwrap();
    assert!(!kept.data().iter().any(|&m| m), "no rescue without a keyframe");
    let mut room = MotionMasker::new(&cfg.motion);
    room.push_keyframe(&p.gray, &p.depth_m, &Image::filled(w, h, false), pose).unwrap();
    let through = room.witness(pre.camera(), &clusters).unwrap();
    assert!(!through.confirms());
    let VetoOutcome { kept, in_free_space, stats } = map_veto(
        &mut engine,
        &field,
        &joined,
        &depth,
        |i| pre.dir(i),
        &pose,
        tr,
        (&clusters, &plain_grid),
        Some(&through),
    )
    .unwrap();
    assert!(stats.rescued_pixels > 0 && stats.dropped_pixels > 0, "{stats:?}");
    let s = grid.stride_px;
    for y in 0..h {
        for x in 0..w {
            // Pixels whose nearest check point lies inside the block in front.
            let inner = rows(y) && near(x) && rows(y - s) && rows(y + s) && near(x - s) && near(x + s);
            if inner {
                assert!(kept[(x, y)] && in_free_space[(x, y)], "pixel {x},{y} in front of the map");
            }
        }
    }
    // Most of the wall goes. (The small map is poor beside the box, where a few wall points lie
    // in free space and join the bridge's cluster.)
    let on_wall = |i: usize| wall(i % w, i / w);
    let wall_kept = (0..w * h).filter(|&i| on_wall(i) && kept.data()[i]).count();
    let wall_px = (0..w * h).filter(|&i| on_wall(i)).count();
    eprintln!("free-space clusters: {wall_kept} of {wall_px} wall pixels kept");
    assert!(wall_kept * 10 < wall_px, "{wall_kept} of {wall_px} wall pixels kept");
    // A region with too few points to check keeps its label.
    let dot = Image::from_fn(w, h, |x, y| x == w / 4 && y == h / 2);
    let VetoOutcome { kept, stats, .. } =
        map_veto(&mut engine, &field, &dot, &depth, |i| pre.dir(i), &pose, tr, (check, &grid), None).unwrap();
    assert_eq!((stats.regions, stats.dropped), (1, 0));
    assert_eq!(kept, dot);
    // The keyframe witness: a keyframe at this pose that measured the block in front (it stood
    // there then too) makes it static; a second one that saw the room through it leaves it
    // moving.
    let still = Image::filled(w, h, false);
    let mut masker = MotionMasker::new(&cfg.motion);
    masker.push_keyframe(&p.gray, &depth, &still, pose).unwrap();
    let witness = masker.witness(pre.camera(), check).unwrap();
    let VetoOutcome { kept, stats, .. } =
        map_veto(&mut engine, &field, &mask, &depth, |i| pre.dir(i), &pose, tr, (check, &grid), Some(&witness))
            .unwrap();
    assert!(!kept.data().iter().any(|&m| m) && stats.witnessed_points > 0, "{stats:?}");
    masker.push_keyframe(&p.gray, &p.depth_m, &still, pose).unwrap();
    let witness = masker.witness(pre.camera(), check).unwrap();
    let VetoOutcome { kept, stats, .. } =
        map_veto(&mut engine, &field, &mask, &depth, |i| pre.dir(i), &pose, tr, (check, &grid), Some(&witness))
            .unwrap();
    assert_eq!(kept, Image::from_fn(w, h, |x, y| rows(y) && right(x)), "{stats:?}");
    // A mask that does not match the depth image is an error naming both sizes.
    let small = Image::filled(w / 2, h, false);
    let err =
        map_veto(&mut engine, &field, &small, &depth, |i| pre.dir(i), &pose, tr, (check, &grid), None).unwrap_err();
    let msg = err.to_string();
    assert!(msg.contains(&format!("mask {}x{h}", w / 2)) && msg.contains(&format!("depth {w}x{h}")), "{msg}");
}

/// Bit patterns of a trajectory (times and poses), for exact comparison.
fn bits(t: &[(f64, Se3)]) -> Vec<(u64, [u64; 7])> {
    t.iter().map(|(s, p)| (s.to_bits(), p.to_tum().map(f64::to_bits))).collect()
}

/// A run saved after a non-keyframe and after a keyframe, resumed, gives the trajectory of the
/// run never stopped, bit for bit; a state of another configuration or a damaged one is refused.
#[test]
fn a_resumed_run_continues_bit_for_bit() {
    let (frames, gt) = sequence(16, 0.3);
    let mut cfg = small_config();
    cfg.motion.semantic = false;
    let dir = rodyn_testdata::TestDir::new("slam-resume");
    // With the keyframe alignment, the tracker's state also holds the keyframe's surface.
    let mut trajectories = Vec::new();
    for align in [KeyframeAlign::EdgesAndDepth, KeyframeAlign::Off] {
        cfg.tracking.keyframe_align = align;
        let (whole, reports) = run(cfg.clone(), &frames, gt[0]);
        let aligned = reports.iter().filter(|r| r.tracking.align.is_some()).count();
        assert_eq!(aligned > 10, align != KeyframeAlign::Off, "{align:?}: {aligned} frames aligned");
        trajectories.push(bits(&whole.trajectory()));
        for stop in [7, 11] {
            let state = dir.join(format!("state-{stop}"));
            let (part, _) = run(cfg.clone(), &frames[..stop], gt[0]);
            part.save_state(&state).unwrap();
            let mut resumed = Slam::resume(cfg.clone(), camera(), &state).unwrap();
            assert_eq!(resumed.frames(), stop);
            for f in &frames[stop..] {
                resumed.process(f).unwrap();
            }
            assert!(bits(&resumed.trajectory()) == bits(&whole.trajectory()), "{align:?}: resumed after frame {stop}");
        }
    }
    assert!(trajectories[0] != trajectories[1], "the alignment changed nothing");
    let state = dir.join("state-7");
    let mut other = cfg.clone();
    other.tracking.iterations += 1;
    let e = Slam::resume(other, camera(), &state).err().unwrap().to_string();
    assert!(e.contains("slam.bin") && e.contains("another configuration"), "{e}");
    let bytes = std::fs::read(state.join("slam.bin")).unwrap();
    std::fs::write(state.join("slam.bin"), &bytes[..bytes.len() - 100]).unwrap();
    let e = Slam::resume(cfg, camera(), &state).err().unwrap().to_string();
    assert!(e.contains("slam.bin") && e.contains("checksum"), "{e}");
}
