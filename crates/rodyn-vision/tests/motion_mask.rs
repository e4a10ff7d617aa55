//! The flow-warp motion mask end to end (SPEC section 6), as the SLAM loop will compose it:
//! DIS flow between two synthetic views -> correspondences -> RANSAC F -> Sampson image ->
//! threshold -> fusion -> dilation, and the depth-consistency check on the same flow.
//!
//! The pair: a textured, bumpy wall seen by a moving camera, and a textured block that moves
//! on its own. Image b is the texture; image a is `a(x) = b(x + flow(x))` with the exact flow
//! (rigid flow of the wall from depth and pose; the block's rigid flow plus its own motion), so
//! the ground-truth mask is the block.

// Test helpers outside #[test] functions unwrap too.
#![allow(clippy::unwrap_used)]

use rodyn_geom::{Distortion, Image, PinholeCamera, Se3, Vec6};
use rodyn_vision::pattern::ValueNoise;
use rodyn_vision::*;

const W: usize = 320;
const H: usize = 240;

fn in_block(x: usize, y: usize) -> bool {
    (100..220).contains(&x) && (70..170).contains(&y)
}

struct Pair {
    a: Image<f32>,
    b: Image<f32>,
    depth_a: Image<f32>,
    camera: PinholeCamera,
    b_from_a: Se3,
    truth: Mask,
}

/// `block_motion_px`: the block's image motion on top of its rigid flow.
fn pair(block_motion_px: [f32; 2]) -> Pair {
    let camera = PinholeCamera::new(W, H, 260.0, 260.0, 159.5, 119.5, Distortion::none()).unwrap();
    let b_from_a = Se3::exp(&Vec6::new(-0.25, 0.04, 0.08, 0.01, -0.02, 0.004));
    let depth_a = Image::from_fn(W, H, |x, y| {
        let (xf, yf) = (x as f32, y as f32);
        if in_block(x, y) {
            2.0 + 0.1 * (xf / 11.0).sin()
        } else {
            4.0 + 1.2 * (xf / 40.0).sin() * (yf / 35.0).cos()
        }
    });
    let rigid = rigid_flow(&depth_a, &camera, &b_from_a).unwrap().flow;
    let tex = ValueNoise { seed: 17, cell_px: 10.0 };
    let a = Image::from_fn(W, H, |x, y| {
        let [mut u, mut v] = rigid.at(x, y);
        if in_block(x, y) {
            u += block_motion_px[0];
            v += block_motion_px[1];
        }
        tex.eval(x as f64 + u as f64, y as f64 + v as f64)
    });
    let b = tex.render(W, H);
    Pair { a, b, depth_a, camera, b_from_a, truth: Image::from_fn(W, H, in_block) }
}

fn iou(a: &Mask, b: &Mask) -> f64 {
    let inter = a.data().iter().zip(b.data()).filter(|(x, y)| **x && **y).count();
    let union = a.data().iter().zip(b.data()).filter(|(x, y)| **x || **y).count();
    inter as f64 / union.max(1) as f64
}

/// Issue 10's mask target (IoU >= 0.7). Measured with the default (Fast) preset: 0.90 for the
/// Sampson mask, 0.76 for the depth check, whose 3 px flow threshold sees more of the flow's
/// smearing across the block's border (the Fast preset computes flow at quarter resolution).
const MIN_IOU: f64 = 0.7;

#[test]
fn dis_flow_and_sampson_find_a_block_moving_across_epipolar_lines() {
    let p = pair([0.0, 6.0]);
    let flow = dis_flow(&p.a, &p.b, &DisConfig::default()).unwrap();
    let cfg = EpipolarMaskConfig { threshold: ThresholdRule::Fixed { e_th: 1.5 }, ..EpipolarMaskConfig::default() };
    let moving = epipolar_motion_mask(&flow, None, &cfg).unwrap().moving;
    // Fusion over two windows (here the same pair twice: the mask is unchanged at o_th = 2).
    let fused = fuse_windows(&[&moving, &moving], 2).unwrap();
    assert_eq!(fused, moving);
    // A 2 px dilation closes pinholes inside the block (SPEC 6: the final mask is dilated).
    let mask = dilate(&fused, Structuring::Disk { radius_px: 2 });
    let score = iou(&mask, &p.truth);
    eprintln!("sampson mask IoU {score:.3}");
    // The released code's rule, the 85th percentile of the window: it flags 15% of the pixels
    // whatever moves (the block is 15.6% of this image, so here it fits).
    let by_percentile = epipolar_motion_mask(&flow, None, &EpipolarMaskConfig::default()).unwrap();
    let pscore = iou(&by_percentile.moving, &p.truth);
    eprintln!("85th-percentile mask IoU {pscore:.3} (threshold {:.3} px)", by_percentile.threshold_px);
    assert!(pscore >= MIN_IOU, "85th-percentile IoU {pscore:.3}");
    assert!(score >= MIN_IOU, "IoU {score:.3}");
}

#[test]
fn depth_check_finds_a_block_moving_along_epipolar_lines_that_sampson_misses() {
    // The block's extra motion is along its epipolar direction: its rigid flow, scaled.
    let probe = pair([0.0, 0.0]);
    let rigid = rigid_flow(&probe.depth_a, &probe.camera, &probe.b_from_a).unwrap().flow;
    let [u, v] = rigid.at(160, 120);
    let n = (u * u + v * v).sqrt();
    let along = [5.0 * u / n, 5.0 * v / n];
    let p = pair(along);
    let flow = dis_flow(&p.a, &p.b, &DisConfig::default()).unwrap();
    // Sampson with the true F: the block is (nearly) invisible.
    let corrs = flow_correspondences(&flow, 4, None).unwrap();
    let est = estimate_fundamental(&corrs, &FundamentalConfig::default()).unwrap();
    let (sampson_mask, _) = threshold(&sampson_image(&flow, &est.f), ThresholdRule::Fixed { e_th: 1.5 }).unwrap();
    let sampson_iou = iou(&sampson_mask, &p.truth);
    // The depth check with the true relative pose sees it.
    let check =
        depth_consistency(&flow, &p.depth_a, None, &p.camera, &p.b_from_a, &DepthCheckConfig::default()).unwrap();
    let mask = dilate(&check.moving, Structuring::Disk { radius_px: 2 });
    let depth_iou = iou(&mask, &p.truth);
    eprintln!("depth-check mask IoU {depth_iou:.3}, Sampson mask IoU {sampson_iou:.3}");
    assert!(depth_iou >= MIN_IOU, "depth-check IoU {depth_iou:.3}");
    assert!(sampson_iou < 0.3, "Sampson IoU {sampson_iou:.3}: the motion was meant to be along the epipolar lines");
    // OR of both masks keeps the depth check's result.
    let both = or_masks(&mask, &sampson_mask).unwrap();
    assert!(iou(&both, &p.truth) >= MIN_IOU - 0.1);
}
