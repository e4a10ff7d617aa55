//! The alignment against a keyframe (point-to-plane, and edges with it) on the synthetic room
//! with exact depth and poses.
#![allow(clippy::unwrap_used)]

mod common;
use common::*;
use rodyn_geom::{Se3, Vec6};
use rodyn_slam::align::{align, track_points, KeyframeSurface};
use rodyn_slam::edge::{keyframe_edges, EdgeTarget};
use rodyn_slam::{Prepared, Preprocessor, SlamConfig};

/// The small config, its preprocessor, and the room seen at frame 0 (the keyframe) and frame 3,
/// with their true poses.
fn keyframe_and_frame() -> (SlamConfig, Preprocessor, (Prepared, Se3), (Prepared, Se3)) {
    let cfg = small_config();
    let pre = Preprocessor::new(&cfg, &camera()).unwrap();
    let (kf_pose, pose) = (gt_pose(0, 0.3), gt_pose(3, 0.3));
    let kf = pre.prepare(&render(&kf_pose, &camera(), 0.0), 0).unwrap();
    let frame = pre.prepare(&render(&pose, &camera(), 0.1), 3).unwrap();
    (cfg, pre, (kf, kf_pose), (frame, pose))
}

/// From 2 cm and 1.5 degrees off, point-to-plane alignment against the keyframe three frames
/// back lands on the true pose (exact depth: what is left is the association's rounding and the
/// normals' 3-pixel stencil on the sphere), and its cost falls (what stays is the points the
/// keyframe does not see).
#[test]
fn point_to_plane_alignment_recovers_the_pose() {
    let (_, pre, (kf, kf_pose), (frame, pose)) = keyframe_and_frame();
    let target = KeyframeSurface::new(&kf, &pre);
    let points = track_points(&frame, &pre, 3000);
    assert!(points.len() > 2000, "{} points", points.len());
    let start = Se3::exp(&Vec6::new(0.012, -0.01, 0.012, 0.015, -0.012, 0.01)) * pose;
    let (t0, r0) = start.distance_to(&pose);
    assert!(t0 > 0.02 && r0.to_degrees() > 1.2, "{t0} m, {} deg", r0.to_degrees());
    let out = align(Some((&target, kf_pose)), &points, None, 10.0, start, 20).unwrap();
    let (t, r) = out.world_from_cam.distance_to(&pose);
    eprintln!(
        "point to plane: {:.2} mm, {:.3} deg from the truth ({} inliers, {} of {} steps)",
        t * 1e3,
        r.to_degrees(),
        out.inliers,
        out.accepted,
        out.steps
    );
    assert!(t < 1e-3 && r.to_degrees() < 0.1, "{t} m, {} deg", r.to_degrees());
    assert!(out.cost < 0.5 * out.start_cost && out.inliers as f64 > 0.9 * points.len() as f64, "{out:?}");
}

/// The keyframe's edges against the frame's and the frame's points against the keyframe's
/// surface, in one least-squares problem, bring a pose 1.5 cm and 1 degree off back to the
/// truth. (The edges alone do not here: the sphere's outline is an edge of the keyframe that the
/// frame sees elsewhere, so their minimum is off.)
#[test]
fn joint_edge_and_depth_tracking_recovers_the_pose() {
    let (cfg, pre, (kf, kf_pose), (frame, pose)) = keyframe_and_frame();
    let edges = keyframe_edges(&kf, &pre, &cfg.edge).unwrap().transformed(&kf_pose);
    let target = EdgeTarget::new(&frame, &cfg.edge).unwrap();
    assert!(edges.points.len() > 100, "{} edge points", edges.points.len());
    let start = Se3::exp(&Vec6::new(0.008, -0.006, 0.01, 0.01, -0.008, 0.006)) * pose;
    let surface = KeyframeSurface::new(&kf, &pre);
    let points = track_points(&frame, &pre, 3000);
    let e = Some((edges.points.as_slice(), &target, pre.camera()));
    let out = align(Some((&surface, kf_pose)), &points, e, cfg.edge.max_residual_px, start, 30).unwrap();
    let (t, r) = out.world_from_cam.distance_to(&pose);
    eprintln!(
        "edges and depth: {:.2} mm, {:.3} deg ({} of {} steps kept)",
        t * 1e3,
        r.to_degrees(),
        out.accepted,
        out.steps
    );
    assert!(t < 1e-3 && r.to_degrees() < 0.1, "{t} m, {} deg", r.to_degrees());
    assert!(out.cost < 0.5 * out.start_cost, "{out:?}");
}
