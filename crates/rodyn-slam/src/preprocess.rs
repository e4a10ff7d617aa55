//! Frames as the loop uses them (SPEC 7 and 10): colour undistorted, colour and depth resized
//! (bilinear / nearest) and cropped, the motion mask resized and dilated, and which pixels each
//! step may use.

use crate::config::SlamConfig;
use crate::SlamError;
use rodyn_geom::{Image, PinholeCamera, Rgb8, UndistortMap, Vec3};
use rodyn_vision::{dilate, distance_to_mask, luma, resize_bilinear_rgb, resize_nearest, Mask, Structuring};

/// An RGB-D frame as recorded (the camera's own images).
#[derive(Clone, Debug)]
pub struct Frame {
    /// Time of the colour image, seconds.
    pub timestamp_s: f64,
    /// Colour image.
    pub rgb: Image<Rgb8>,
    /// Depth in metres, 0 = no measurement; registered to the colour image.
    pub depth_m: Image<f32>,
    /// Moving pixels (`true`), if known (precomputed labels, a segmentation, ground truth).
    pub motion_mask: Option<Mask>,
}

/// A frame ready for the loop, in the processed camera's pixels.
#[derive(Clone, Debug)]
pub struct Prepared {
    /// Colour in [0, 1].
    pub rgb: Image<[f32; 3]>,
    /// Grey levels (BT.601 luma) of the processed colour image, for edges.
    pub gray: Image<u8>,
    /// Depth in metres, 0 = none (and 0 beyond the far plane).
    pub depth_m: Image<f32>,
    /// Moving pixels after dilation (what the loop leaves out).
    pub moving: Mask,
    /// Moving pixels as the frame's mask and the motion parts found them, before the dilation
    /// (`preprocess.mask_dilation_px`) that makes `moving`: the frame's motion estimate.
    pub found: Mask,
    /// Distance (pixels) from each pixel to the nearest moving one; None when nothing moves.
    pub moving_distance: Option<Image<f32>>,
    /// Pixels the map may learn from (keyframe database, bundle adjustment): static, with depth.
    pub map_pixels: Vec<u32>,
    /// Pixels tracking may use: also away from the border and from any moving pixel.
    pub track_pixels: Vec<u32>,
}

/// Prepares frames for one camera.
pub struct Preprocessor {
    input: PinholeCamera,
    processed: PinholeCamera,
    undistort: Option<UndistortMap>,
    resized: (usize, usize),
    crop: usize,
    dilation: usize,
    border: usize,
    mask_margin: usize,
    far_m: f64,
    /// Ray direction (z = 1) of every processed pixel.
    dirs: Vec<[f32; 3]>,
}

impl Preprocessor {
    /// A preprocessor for frames of `camera` (their size and intrinsics).
    pub fn new(cfg: &SlamConfig, camera: &PinholeCamera) -> Result<Self, SlamError> {
        let p = &cfg.preprocess;
        let w = ((camera.width as f64 * p.scale).round() as usize).max(1);
        let h = ((camera.height as f64 * p.scale).round() as usize).max(1);
        if 2 * p.crop_px + 16 > w.min(h) {
            return Err(SlamError::Config {
                field: "preprocess.crop_px".into(),
                message: format!(
                    "{} px from {w}x{h} (the {}x{} input scaled) leaves too little image",
                    p.crop_px, camera.width, camera.height
                ),
            });
        }
        let undistort = (p.undistort && !camera.distortion.is_none()).then(|| UndistortMap::new(camera));
        let base = if undistort.is_some() { camera.without_distortion() } else { *camera };
        let processed = base.scaled(w, h)?.cropped(p.crop_px)?;
        let mut dirs = Vec::with_capacity(processed.width * processed.height);
        for v in 0..processed.height {
            for u in 0..processed.width {
                let (x, y) = processed
                    .unproject_normalized(u as f64, v as f64)
                    .unwrap_or(((u as f64 - processed.cx) / processed.fx, (v as f64 - processed.cy) / processed.fy));
                dirs.push([x as f32, y as f32, 1.0]);
            }
        }
        Ok(Self {
            input: *camera,
            processed,
            undistort,
            resized: (w, h),
            crop: p.crop_px,
            dilation: p.mask_dilation_px,
            border: cfg.tracking.border_px,
            mask_margin: cfg.tracking.mask_margin_px,
            far_m: cfg.render.far_m,
            dirs,
        })
    }

    /// The camera of the processed images (undistorted if configured, resized, cropped).
    pub fn camera(&self) -> &PinholeCamera {
        &self.processed
    }

    /// A processed-image mask at the input images' size (nearest neighbour; the cropped border
    /// repeats the nearest processed pixel, so a person crossing the image edge stays masked up
    /// to it). Undistortion is not undone (masks of undistorted frames stay registered with the
    /// undistorted colour).
    pub fn to_input_size(&self, mask: &Mask) -> Mask {
        let (iw, ih) = (self.input.width, self.input.height);
        let (w, h) = self.resized;
        let (sx, sy) = (w as f64 / iw as f64, h as f64 / ih as f64);
        let c = self.crop as f64;
        let (mw, mh) = (mask.width(), mask.height());
        if mw == 0 || mh == 0 {
            return Image::filled(iw, ih, false);
        }
        Image::from_fn(iw, ih, |u, v| {
            let x = ((u as f64 + 0.5) * sx - 0.5 - c).round().clamp(0.0, (mw - 1) as f64);
            let y = ((v as f64 + 0.5) * sy - 0.5 - c).round().clamp(0.0, (mh - 1) as f64);
            mask[(x as usize, y as usize)]
        })
    }

    /// Camera-frame ray direction (z = 1) of processed pixel index `i` (`x + width y`).
    pub fn dir(&self, i: u32) -> [f32; 3] {
        self.dirs[i as usize]
    }

    /// The camera-frame point of processed pixel index `i` at depth `z_m` (along z).
    pub fn point(&self, i: u32, z_m: f64) -> Vec3 {
        let d = self.dirs[i as usize];
        Vec3::new(d[0] as f64 * z_m, d[1] as f64 * z_m, z_m)
    }

    /// Prepares `frame` (frame `index` of the run, for errors).
    pub fn prepare(&self, frame: &Frame, index: usize) -> Result<Prepared, SlamError> {
        let (iw, ih) = (self.input.width, self.input.height);
        let size_err = |what: &str, w: usize, h: usize| SlamError::Frame {
            index,
            message: format!("{what} is {w}x{h}, the camera's images are {iw}x{ih}"),
        };
        if (frame.rgb.width(), frame.rgb.height()) != (iw, ih) {
            return Err(size_err("colour image", frame.rgb.width(), frame.rgb.height()));
        }
        if (frame.depth_m.width(), frame.depth_m.height()) != (iw, ih) {
            return Err(size_err("depth image", frame.depth_m.width(), frame.depth_m.height()));
        }
        if let Some(m) = &frame.motion_mask {
            if (m.width(), m.height()) != (iw, ih) {
                return Err(size_err("motion mask", m.width(), m.height()));
            }
        }
        let rgb = match &self.undistort {
            Some(map) => map.apply_rgb(&frame.rgb).ok_or_else(|| size_err("colour image", iw, ih))?,
            None => frame.rgb.clone(),
        };
        let (w, h) = self.resized;
        let rgb = resize_bilinear_rgb(&rgb, w, h)?;
        // Depth as recorded (the code): only the colour image is undistorted.
        let depth = resize_nearest(&frame.depth_m, w, h)?;
        let moving = match &frame.motion_mask {
            Some(m) => resize_nearest(m, w, h)?,
            None => Image::filled(w, h, false),
        };
        let (cw, ch) = (self.processed.width, self.processed.height);
        let c = self.crop;
        let far = self.far_m as f32;
        let gray = Image::from_fn(cw, ch, |x, y| luma(rgb[(x + c, y + c)]));
        let rgb = Image::from_fn(cw, ch, |x, y| rgb[(x + c, y + c)].map(|v| v as f32 / 255.0));
        let depth_m = Image::from_fn(cw, ch, |x, y| {
            let d = depth[(x + c, y + c)];
            if d.is_finite() && d > 0.0 && d < far {
                d
            } else {
                0.0
            }
        });
        let raw_moving = Image::from_fn(cw, ch, |x, y| moving[(x + c, y + c)]);
        let mut prepared = Prepared {
            rgb,
            gray,
            depth_m,
            moving: Image::filled(cw, ch, false),
            found: Image::filled(cw, ch, false),
            moving_distance: None,
            map_pixels: Vec::new(),
            track_pixels: Vec::new(),
        };
        self.or_dilated(&mut prepared, &raw_moving);
        self.refresh(&mut prepared);
        Ok(prepared)
    }

    /// Marks `extra` (processed size) as moving too: ORed into `prepared.found` and, dilated,
    /// into `prepared.moving`; if that grew `moving`, the distance to it and the usable pixel
    /// sets recomputed.
    pub fn add_moving(&self, prepared: &mut Prepared, extra: &Mask) -> Result<(), SlamError> {
        let (cw, ch) = (self.processed.width, self.processed.height);
        if (extra.width(), extra.height()) != (cw, ch) {
            return Err(SlamError::Config {
                field: "motion mask".into(),
                message: format!("{}x{}, the processed images are {cw}x{ch}", extra.width(), extra.height()),
            });
        }
        if self.or_dilated(prepared, extra) {
            self.refresh(prepared);
        }
        Ok(())
    }

    /// ORs `extra` into `prepared.found` and, dilated, into `prepared.moving`; true if that
    /// marked a pixel of `moving` anew.
    fn or_dilated(&self, prepared: &mut Prepared, extra: &Mask) -> bool {
        if !extra.data().iter().any(|&m| m) {
            return false;
        }
        for (f, &e) in prepared.found.data_mut().iter_mut().zip(extra.data()) {
            *f |= e;
        }
        let grown = if self.dilation > 0 {
            dilate(extra, Structuring::Disk { radius_px: self.dilation })
        } else {
            extra.clone()
        };
        let mut grew = false;
        for (m, g) in prepared.moving.data_mut().iter_mut().zip(grown.data()) {
            grew |= *g && !*m;
            *m |= *g;
        }
        grew
    }

    /// Recomputes what follows from `prepared.moving`: the distance to it and the usable pixels.
    fn refresh(&self, prepared: &mut Prepared) {
        let (cw, ch) = (self.processed.width, self.processed.height);
        let moving = &prepared.moving;
        let any_moving = moving.data().iter().any(|&m| m);
        prepared.moving_distance = any_moving.then(|| distance_to_mask(moving));
        let near_mask = &prepared.moving_distance;
        let (mut map_pixels, mut track_pixels) = (Vec::new(), Vec::new());
        let b = self.border;
        for y in 0..ch {
            for x in 0..cw {
                if prepared.depth_m[(x, y)] <= 0.0 || moving[(x, y)] {
                    continue;
                }
                let i = (x + cw * y) as u32;
                map_pixels.push(i);
                let inner = x >= b && y >= b && x + b < cw && y + b < ch;
                let clear = near_mask.as_ref().is_none_or(|d| d[(x, y)] > self.mask_margin as f32);
                if inner && clear {
                    track_pixels.push(i);
                }
            }
        }
        prepared.map_pixels = map_pixels;
        prepared.track_pixels = track_pixels;
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use rodyn_geom::Distortion;

    #[test]
    fn sizes_intrinsics_and_pixel_sets() {
        let cfg = SlamConfig::default();
        let cam = PinholeCamera::new(640, 480, 535.4, 539.2, 320.1, 247.6, Distortion::none()).unwrap();
        let pre = Preprocessor::new(&cfg, &cam).unwrap();
        let c = pre.camera();
        assert_eq!((c.width, c.height), (496, 368));
        assert!((c.fx - 535.4 * 0.8).abs() < 1e-9);
        assert!((c.cx - ((320.1 + 0.5) * 0.8 - 0.5 - 8.0)).abs() < 1e-9);
        let mut depth = Image::filled(640, 480, 1.5f32);
        depth[(0, 0)] = 0.0;
        let mut mask = Image::filled(640, 480, false);
        for y in 200..260 {
            for x in 300..340 {
                mask[(x, y)] = true;
            }
        }
        let frame = Frame {
            timestamp_s: 0.0,
            rgb: Image::filled(640, 480, [10, 20, 30]),
            depth_m: depth,
            motion_mask: Some(mask),
        };
        let p = pre.prepare(&frame, 0).unwrap();
        assert_eq!((p.rgb.width(), p.rgb.height()), (496, 368));
        assert!((p.rgb[(100, 100)][1] - 20.0 / 255.0).abs() < 1e-6);
        let n = 496 * 368;
        assert!(p.map_pixels.len() < n && p.track_pixels.len() < p.map_pixels.len());
        for &i in &p.track_pixels {
            let (x, y) = (i as usize % 496, i as usize / 496);
            assert!(x >= 20 && y >= 20 && x < 476 && y < 348 && !p.moving[(x, y)]);
        }
        // No tracking pixel within 6 px of the (dilated) mask.
        let moving: Vec<(usize, usize)> = (0..n).filter(|&i| p.moving.data()[i]).map(|i| (i % 496, i / 496)).collect();
        assert!(!moving.is_empty());
        for &i in p.track_pixels.iter().step_by(97) {
            let (x, y) = ((i as usize % 496) as f64, (i as usize / 496) as f64);
            let d = moving
                .iter()
                .map(|&(a, b)| ((a as f64 - x).powi(2) + (b as f64 - y).powi(2)).sqrt())
                .fold(f64::MAX, f64::min);
            assert!(d > 6.0, "{x},{y}: {d}");
        }
        // The estimate is the mask as given (40x60 px -> 32x48 at scale 0.8: x 232..264, y
        // 152..200 after the crop), `moving` its 4 px disk dilation; a part added later joins
        // both the same way.
        let found: Vec<(usize, usize)> = (0..n).filter(|&i| p.found.data()[i]).map(|i| (i % 496, i / 496)).collect();
        assert_eq!(found.len(), 32 * 48);
        assert!(found.iter().all(|&(x, y)| (232..264).contains(&x) && (152..200).contains(&y)));
        assert_eq!(dilate(&p.found, Structuring::Disk { radius_px: 4 }), p.moving);
        let mut p2 = p.clone();
        let mut extra = Image::filled(496, 368, false);
        extra[(50, 60)] = true;
        pre.add_moving(&mut p2, &extra).unwrap();
        assert!(p2.found[(50, 60)] && !p2.found[(46, 60)] && p2.moving[(46, 60)] && !p2.moving[(45, 60)]);
        assert_eq!(dilate(&p2.found, Structuring::Disk { radius_px: 4 }), p2.moving);
        // Written at the input size and given again (as `rodyn run --masks OUT/masks` does), the
        // estimate comes back pixel for pixel at the default scale 0.8: a mask with every kind
        // of edge, the border included.
        let mut est = Image::from_fn(496, 368, |x, y| (x * 7 + y * 13) % 11 < 4 || x < 3 || y + 2 >= 368);
        est[(495, 0)] = true;
        let again = Frame { motion_mask: Some(pre.to_input_size(&est)), ..frame.clone() };
        assert_eq!(pre.prepare(&again, 1).unwrap().found, est);
        let small = Frame { rgb: Image::filled(320, 240, [0; 3]), ..frame };
        assert!(pre.prepare(&small, 3).unwrap_err().to_string().contains("frame 3: colour image is 320x240"));
    }
}
