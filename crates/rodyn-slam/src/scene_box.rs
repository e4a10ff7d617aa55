//! The map box (SPEC 1): explicit, or automatic from the first frame.
//!
//! Automatic: the first frame's depth back-projected at its pose gives a bounding box, grown by
//! `box_margin_m` on every side, and joined with the cube of half side `box_reach_m` around the
//! first camera centre: a hand-held camera turns towards what frame 0 did not see, and nothing
//! beyond the far plane is ever measured (on the TUM fr1/rpy slice a box around frame 0's points
//! alone lost up to 98% of the tracking rays while the camera looked away, and the ATE spiked to
//! 20 cm there). What lies outside stays outside: rays whose measured depth ends beyond the box
//! are dropped from the loss (the released code's filter), counted per frame in
//! `FrameReport::rays_outside_box`.

use crate::config::SlamConfig;
use crate::preprocess::{Prepared, Preprocessor};
use crate::SlamError;
use rodyn_field::SceneBox;
use rodyn_geom::Se3;

/// The box of the run, from the first frame if automatic.
pub fn scene_box(
    cfg: &SlamConfig,
    first: &Prepared,
    pre: &Preprocessor,
    world_from_cam: &Se3,
) -> Result<SceneBox, SlamError> {
    let m = &cfg.map;
    if let Some([min, max]) = m.bounds_m {
        return Ok(SceneBox { min, max });
    }
    if first.map_pixels.is_empty() {
        return Err(SlamError::Frame {
            index: 0,
            message:
                "the first frame has no usable depth: the automatic map box needs it (set map.bounds_m to give the box)"
                    .into(),
        });
    }
    let c = world_from_cam.translation;
    let (mut lo, mut hi) = ([c.x, c.y, c.z], [c.x, c.y, c.z]);
    let w = pre.camera().width;
    for &i in &first.map_pixels {
        let (x, y) = (i as usize % w, i as usize / w);
        let d = first.depth_m[(x, y)] as f64;
        let p = world_from_cam.transform_point(&pre.point(i, d));
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    for k in 0..3 {
        lo[k] = (lo[k] - m.box_margin_m).min(c[k] - m.box_reach_m);
        hi[k] = (hi[k] + m.box_margin_m).max(c[k] + m.box_reach_m);
    }
    Ok(SceneBox { min: lo, max: hi })
}
