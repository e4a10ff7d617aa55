//! A contact sheet: a few frames of a sequence, each as colour | depth | mask overlay, in one
//! PNG a person can look at.

use rodyn_geom::{Image, Rgb8};

/// One row of the sheet.
pub struct SheetRow<'a> {
    /// Colour frame.
    pub rgb: &'a Image<Rgb8>,
    /// Raw depth (sensor units).
    pub depth: &'a Image<u16>,
    /// Labels (0 = static).
    pub label: &'a Image<u8>,
}

/// Colour of mask label `l` (0 = none).
pub fn label_colour(l: u8) -> Rgb8 {
    const C: [Rgb8; 6] = [[255, 40, 40], [40, 200, 255], [255, 220, 0], [80, 255, 80], [255, 80, 255], [255, 140, 0]];
    C[(l as usize + 5) % 6]
}

/// Depth colour map: near = warm, far = cool, no depth = black.
fn depth_colour(raw: u16, scale: f64) -> Rgb8 {
    if raw == 0 {
        return [0, 0, 0];
    }
    let t = (raw as f64 / scale / 5.0).clamp(0.0, 1.0);
    let r = (255.0 * (1.0 - t).powf(0.8)) as u8;
    let g = (255.0 * (1.0 - (2.0 * t - 1.0).abs())) as u8;
    let b = (255.0 * t.powf(0.8)) as u8;
    [r, g, b]
}

/// Lays out `rows` (each shrunk to `tile_w` wide) as colour | depth | overlay, 4 px gaps.
pub fn contact_sheet(rows: &[SheetRow], tile_w: usize, depth_scale: f64) -> Image<Rgb8> {
    let Some(first) = rows.first() else { return Image::filled(1, 1, [0, 0, 0]) };
    let (w, h) = (first.rgb.width(), first.rgb.height());
    let tile_w = tile_w.clamp(8, w.max(8));
    let tile_h = (h * tile_w / w).max(1);
    let gap = 4;
    let sheet_w = 3 * tile_w + 4 * gap;
    let sheet_h = rows.len() * tile_h + (rows.len() + 1) * gap;
    let mut sheet = Image::filled(sheet_w, sheet_h, [24u8, 24, 24]);
    for (r, row) in rows.iter().enumerate() {
        let y0 = gap + r * (tile_h + gap);
        for ty in 0..tile_h {
            for tx in 0..tile_w {
                let (sx, sy) = ((tx * w / tile_w).min(w - 1), (ty * h / tile_h).min(h - 1));
                let c = row.rgb[(sx, sy)];
                let d = depth_colour(row.depth[(sx, sy)], depth_scale);
                let l = row.label[(sx, sy)];
                let o = if l == 0 {
                    c.map(|v| (v as f32 * 0.6) as u8)
                } else {
                    let m = label_colour(l);
                    [0, 1, 2].map(|k| ((c[k] as u16 + 2 * m[k] as u16) / 3) as u8)
                };
                for (col, px) in [c, d, o].into_iter().enumerate() {
                    sheet[(gap + col * (tile_w + gap) + tx, y0 + ty)] = px;
                }
            }
        }
    }
    sheet
}
