//! The map box (SPEC 1): explicit, or automatic from the first frame.
//!
//! Automatic: the first frame's depth back-projected at its pose, with the camera centre, gives
//! a bounding box; it grows by `box_margin_m` on every side and, where a side is shorter than
//! `box_min_extent_m`, symmetrically to that length (the camera may turn towards what frame 0
//! did not see). What lies outside stays outside: rays whose measured depth ends beyond the
//! box are dropped from the loss (the released code's filter), counted per frame in
//! `FrameReport::rays_outside_box`.

use crate::config::{SceneBoxMode, SlamConfig};
use crate::preprocess::{Prepared, Preprocessor};
use crate::SlamError;
use rodyn_field::SceneBox;
use rodyn_geom::{Se3, Vec3};

/// The box of the run, from the first frame if automatic.
pub fn scene_box(
    cfg: &SlamConfig,
    first: &Prepared,
    pre: &Preprocessor,
    world_from_cam: &Se3,
) -> Result<SceneBox, SlamError> {
    let m = &cfg.map;
    if m.scene_box == SceneBoxMode::Explicit {
        return Ok(SceneBox { min: m.box_min, max: m.box_max });
    }
    if first.map_pixels.is_empty() {
        return Err(SlamError::Frame {
            index: 0,
            message: "the first frame has no usable depth: the automatic map box needs it (set map.scene_box = \"explicit\" with box_min/box_max)".into(),
        });
    }
    let c = world_from_cam.translation;
    let (mut lo, mut hi) = ([c.x, c.y, c.z], [c.x, c.y, c.z]);
    let w = pre.camera().width;
    for &i in &first.map_pixels {
        let (x, y) = (i as usize % w, i as usize / w);
        let d = first.depth_m[(x, y)] as f64;
        let dir = pre.dir(i);
        let p = world_from_cam.transform_point(&Vec3::new(dir[0] as f64 * d, dir[1] as f64 * d, d));
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    for k in 0..3 {
        lo[k] -= m.box_margin_m;
        hi[k] += m.box_margin_m;
        let short = m.box_min_extent_m - (hi[k] - lo[k]);
        if short > 0.0 {
            lo[k] -= short / 2.0;
            hi[k] += short / 2.0;
        }
    }
    Ok(SceneBox { min: lo, max: hi })
}
