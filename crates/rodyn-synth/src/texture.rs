//! Procedural solid textures: every surface carries edges and gradients at several scales
//! (plank seams, tiles, book spines, posters, grain, fbm noise), so photometric and edge-based
//! tracking have something to hold on to. Textures are functions of the hit point in the
//! primitive's local frame, so they move rigidly with their object and look the same from every
//! view (Lambertian shading with a fixed light keeps colour view-independent).

use rodyn_geom::Vec3;

/// Surface materials. Numbered variants pick one of several colourways.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[allow(missing_docs)]
pub enum Material {
    FloorPlanks,
    WallPlaster(u8),
    CeilingTiles,
    TableWood,
    ShelfWood,
    Cardboard,
    Metal,
    Door,
    DoorFrame,
    Poster(u8),
    Books,
    Fabric(u8),
    Shirt(u8),
    Trousers(u8),
    Skin(u8),
    Head(u8),
    Shoe,
    Balloon,
    String,
}

#[inline]
fn hash3(x: i64, y: i64, z: i64, salt: u32) -> u32 {
    let mut h = (x as u32).wrapping_mul(0x8DA6_B343)
        ^ (y as u32).wrapping_mul(0xD816_3841)
        ^ (z as u32).wrapping_mul(0xCB1A_B31F)
        ^ salt.wrapping_mul(0x1656_67B1);
    h ^= h >> 15;
    h = h.wrapping_mul(0x2C1B_3C6D);
    h ^= h >> 12;
    h = h.wrapping_mul(0x297A_2D39);
    h ^ (h >> 15)
}

/// A hash of integer cell coordinates in [0, 1).
#[inline]
fn cell_rand(x: i64, y: i64, z: i64, salt: u32) -> f64 {
    hash3(x, y, z, salt) as f64 / 4_294_967_296.0
}

/// `floor` without a libm call (baseline x86-64 has no SSE4.1 rounding instruction).
#[inline]
fn fast_floor(x: f64) -> f64 {
    let t = x as i64 as f64;
    if t > x {
        t - 1.0
    } else {
        t
    }
}

/// Trilinear value noise in [0, 1) with a smooth (C1) fade.
fn value_noise(p: &Vec3, salt: u32) -> f64 {
    let f = p.map(fast_floor);
    let (ix, iy, iz) = (f.x as i64, f.y as i64, f.z as i64);
    let w = (p - f).map(|t| t * t * (3.0 - 2.0 * t));
    let mut acc = 0.0;
    for c in 0..8 {
        let (dx, dy, dz) = (c & 1, (c >> 1) & 1, (c >> 2) & 1);
        let wt = (if dx == 1 { w.x } else { 1.0 - w.x })
            * (if dy == 1 { w.y } else { 1.0 - w.y })
            * (if dz == 1 { w.z } else { 1.0 - w.z });
        acc += wt * cell_rand(ix + dx, iy + dy, iz + dz, salt);
    }
    acc
}

/// Fractal noise: `octaves` layers of value noise, each twice the frequency and half the weight.
fn fbm(p: &Vec3, octaves: usize, salt: u32) -> f64 {
    let (mut sum, mut amp, mut norm, mut q) = (0.0, 1.0, 0.0, *p);
    for o in 0..octaves {
        sum += amp * value_noise(&q, salt.wrapping_add(o as u32));
        norm += amp;
        amp *= 0.5;
        q *= 2.03;
    }
    sum / norm
}

/// 1 inside a line of half-width `w` around multiples of `period`, 0 elsewhere, antialiased a little.
fn grid_line(x: f64, period: f64, w: f64) -> f64 {
    let d = (x / period - (x / period).round()).abs() * period;
    (1.0 - ((d - w) / (0.3 * w)).clamp(0.0, 1.0)).clamp(0.0, 1.0)
}

fn mix(a: [f64; 3], b: [f64; 3], t: f64) -> [f64; 3] {
    [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t, a[2] + (b[2] - a[2]) * t]
}

fn scale(a: [f64; 3], s: f64) -> [f64; 3] {
    a.map(|c| c * s)
}

const PALETTE: [[f64; 3]; 8] = [
    [0.80, 0.22, 0.18],
    [0.15, 0.45, 0.75],
    [0.95, 0.75, 0.20],
    [0.20, 0.60, 0.35],
    [0.55, 0.30, 0.65],
    [0.95, 0.50, 0.15],
    [0.10, 0.65, 0.70],
    [0.85, 0.85, 0.80],
];

/// Linear albedo in [0, 1] of `material` at local point `p` (metres).
pub fn albedo(material: Material, p: &Vec3) -> [f64; 3] {
    match material {
        Material::FloorPlanks => {
            // Planks 0.16 m wide along x, staggered joints every 1.2 m, grain along the plank.
            let row = (p.y / 0.16).floor();
            let shifted = p.x + 0.47 * row;
            let col = (shifted / 1.2).floor();
            let tint = cell_rand(row as i64, col as i64, 0, 11);
            let grain = fbm(&Vec3::new(shifted * 2.0, p.y * 40.0, tint * 10.0), 4, 12);
            let base = mix([0.45, 0.28, 0.15], [0.70, 0.50, 0.30], 0.3 + 0.5 * tint);
            let seam = grid_line(p.y, 0.16, 0.004).max(grid_line(shifted, 1.2, 0.004));
            scale(mix(base, [0.12, 0.08, 0.05], seam), 0.75 + 0.45 * grain)
        }
        Material::WallPlaster(k) => {
            let base = [[0.82, 0.80, 0.72], [0.70, 0.78, 0.82], [0.85, 0.75, 0.68], [0.76, 0.82, 0.72]][k as usize % 4];
            let low = fbm(&(p * 1.5), 3, 21 + k as u32);
            let fine = value_noise(&(p * 60.0), 22);
            // Darker wainscot below 0.9 m with a dado rail line, and faint stencilled squares.
            let z = p.z + 1.35; // room-local z of the wall slabs is centred at mid-height
            let wainscot = if z < 0.9 { 0.72 } else { 1.0 };
            let rail = grid_line(z - 0.9, 100.0, 0.015);
            let stencil = if z > 1.2 {
                let u = p.x + p.y;
                0.08 * grid_line(u, 0.5, 0.01).max(grid_line(z, 0.5, 0.01))
            } else {
                0.0
            };
            let c = scale(base, wainscot * (0.8 + 0.3 * low + 0.06 * fine) - stencil);
            mix(c, [0.35, 0.25, 0.20], rail)
        }
        Material::CeilingTiles => {
            let seam = grid_line(p.x, 0.6, 0.008).max(grid_line(p.y, 0.6, 0.008));
            let speck = value_noise(&(p * 90.0), 31);
            let tile = cell_rand((p.x / 0.6).floor() as i64, (p.y / 0.6).floor() as i64, 0, 32);
            scale(mix([0.88, 0.88, 0.86], [0.45, 0.45, 0.48], seam), 0.8 + 0.08 * tile + 0.12 * speck)
        }
        Material::TableWood | Material::ShelfWood | Material::Door => {
            let (dark, light, salt) = match material {
                Material::TableWood => ([0.35, 0.20, 0.10], [0.65, 0.42, 0.22], 41),
                Material::ShelfWood => ([0.55, 0.45, 0.30], [0.85, 0.75, 0.55], 42),
                _ => ([0.30, 0.18, 0.12], [0.55, 0.35, 0.22], 43),
            };
            let warp = fbm(&(p * 3.0), 3, salt);
            let rings = (0.5 + 0.5 * ((p.y * 3.0 + p.z * 2.0 + 4.0 * warp) * std::f64::consts::TAU).sin()).powf(3.0);
            let fine = value_noise(&Vec3::new(p.x * 4.0, p.y * 80.0, p.z * 80.0), salt + 7);
            let mut c = scale(mix(light, dark, rings), 0.8 + 0.3 * fine);
            if material == Material::Door {
                // Two inset panels: dark grooves.
                let groove = |v: f64, a: f64, b: f64| ((v - a).abs() < 0.012 || (v - b).abs() < 0.012) as u8 as f64;
                let g = groove(p.x, -0.3, 0.3).max(groove(p.z, 0.05, 0.85)).max(groove(p.z, -0.85, -0.05));
                c = mix(c, [0.1, 0.06, 0.04], g * (p.x.abs() < 0.3 && p.z.abs() < 0.85) as u8 as f64);
            }
            c
        }
        Material::Cardboard => {
            let n = fbm(&(p * 8.0), 4, 51);
            let base = scale([0.62, 0.45, 0.28], 0.8 + 0.35 * n);
            let tape = (p.x.abs() < 0.03) as u8 as f64;
            // A printed label: a pale rectangle with dark "text" dashes.
            let in_label = (p.y - 0.05).abs() < 0.08 && (p.z - 0.02).abs() < 0.06;
            let dash = grid_line(p.z, 0.025, 0.004) * (value_noise(&(p * 40.0), 52) > 0.45) as u8 as f64;
            let mut c = mix(base, [0.72, 0.60, 0.42], tape * 0.8);
            if in_label {
                c = mix([0.92, 0.90, 0.85], [0.1, 0.1, 0.1], dash);
            }
            c
        }
        Material::Metal => {
            let brushed = value_noise(&Vec3::new(p.x * 5.0, p.y * 5.0, p.z * 300.0), 61);
            scale([0.55, 0.56, 0.60], 0.75 + 0.3 * brushed)
        }
        Material::DoorFrame => {
            let n = value_noise(&(p * 50.0), 71);
            scale([0.92, 0.92, 0.90], 0.85 + 0.15 * n)
        }
        Material::Poster(k) => {
            // Blocks of colour with circles: strong edges at two scales.
            let s = 0.12;
            let (cx, cz) = ((p.x + p.y) / s, p.z / s);
            let (ix, iz) = (cx.floor(), cz.floor());
            let pick = hash3(ix as i64, iz as i64, k as i64, 81) as usize;
            let mut c = PALETTE[pick % 8];
            let (fx, fz) = (cx - ix - 0.5, cz - iz - 0.5);
            if (fx * fx + fz * fz).sqrt() < 0.3 {
                c = PALETTE[(pick / 8 + 3) % 8];
            }
            let frame = ((p.x + p.y).abs() > 0.95 * 0.4 || p.z.abs() > 0.95 * 0.3) as u8 as f64;
            mix(scale(c, 0.85 + 0.15 * value_noise(&(p * 30.0), 82)), [0.08, 0.08, 0.08], frame)
        }
        Material::Books => {
            let spine = (p.x / 0.035).floor();
            let c = PALETTE[hash3(spine as i64, (p.z * 2.0).floor() as i64, 0, 91) as usize % 8];
            let band = grid_line(p.z, 0.08, 0.006);
            scale(mix(c, [0.9, 0.85, 0.3], band), 0.6 + 0.3 * cell_rand(spine as i64, 0, 0, 92))
        }
        Material::Fabric(k) => {
            let (a, b) =
                [([0.20, 0.25, 0.45], [0.65, 0.15, 0.15]), ([0.30, 0.40, 0.25], [0.85, 0.80, 0.60])][k as usize % 2];
            let tartan = 0.5 * (grid_line(p.x, 0.08, 0.012) + grid_line(p.y + p.z, 0.08, 0.012));
            scale(mix(a, b, tartan), 0.8 + 0.2 * value_noise(&(p * 120.0), 101))
        }
        Material::Shirt(k) => {
            let (a, b) = [
                ([0.75, 0.15, 0.12], [0.95, 0.92, 0.88]),
                ([0.12, 0.35, 0.70], [0.95, 0.80, 0.20]),
                ([0.20, 0.55, 0.30], [0.10, 0.10, 0.12]),
                ([0.85, 0.55, 0.15], [0.25, 0.20, 0.50]),
            ][k as usize % 4];
            // Horizontal stripes (local x runs along limbs and the torso's up axis) and a fold shading.
            let stripe = (0.5 + 0.5 * ((p.x + p.z) * 50.0).sin()).powi(4);
            scale(mix(a, b, stripe), 0.75 + 0.3 * fbm(&(p * 12.0), 2, 111 + k as u32))
        }
        Material::Trousers(k) => {
            let base = [[0.15, 0.20, 0.40], [0.25, 0.22, 0.20], [0.35, 0.35, 0.38]][k as usize % 3];
            let weave = value_noise(&(p * 200.0), 121);
            let seam = (p.y.abs() < 0.006) as u8 as f64;
            scale(mix(base, [0.7, 0.6, 0.3], seam * 0.6), 0.75 + 0.3 * weave + 0.2 * fbm(&(p * 6.0), 2, 122))
        }
        Material::Skin(k) | Material::Head(k) => {
            let skin = [[0.85, 0.65, 0.52], [0.60, 0.42, 0.30], [0.95, 0.78, 0.66]][k as usize % 3];
            let hair = [[0.10, 0.07, 0.05], [0.35, 0.22, 0.10], [0.15, 0.12, 0.10]][k as usize % 3];
            let mut c = scale(skin, 0.9 + 0.15 * value_noise(&(p * 40.0), 131));
            if let Material::Head(_) = material {
                // Hair on top and at the back (local x forward, z up); eyes and mouth in front.
                if p.z > 0.03 || (p.x < -0.02 && p.z > -0.06) {
                    c = scale(hair, 0.8 + 0.4 * value_noise(&Vec3::new(p.x * 300.0, p.y * 300.0, p.z * 20.0), 132));
                } else if p.x > 0.05 && ((p.y.abs() - 0.035).abs() < 0.012 && (p.z - 0.005).abs() < 0.01) {
                    c = [0.05, 0.05, 0.08];
                } else if p.x > 0.05 && p.y.abs() < 0.03 && (p.z + 0.055).abs() < 0.007 {
                    c = [0.55, 0.20, 0.20];
                }
            }
            c
        }
        Material::Shoe => scale([0.08, 0.08, 0.09], 0.8 + 0.4 * value_noise(&(p * 80.0), 141)),
        Material::Balloon => {
            let band = grid_line(p.z, 0.07, 0.01);
            scale(mix([0.85, 0.10, 0.12], [0.98, 0.90, 0.20], band), 0.85 + 0.15 * value_noise(&(p * 20.0), 151))
        }
        Material::String => [0.9, 0.9, 0.9],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn albedo_in_range_and_textured() {
        let mats = [
            Material::FloorPlanks,
            Material::WallPlaster(1),
            Material::CeilingTiles,
            Material::TableWood,
            Material::Cardboard,
            Material::Poster(2),
            Material::Books,
            Material::Shirt(1),
            Material::Trousers(0),
            Material::Head(0),
        ];
        for m in mats {
            let mut lo = [1.0f64; 3];
            let mut hi = [0.0f64; 3];
            for i in 0..2000 {
                let p = Vec3::new((i % 50) as f64 * 0.013, (i / 50) as f64 * 0.011, (i % 7) as f64 * 0.017 - 0.05);
                let c = albedo(m, &p);
                for k in 0..3 {
                    assert!((0.0..=1.2).contains(&c[k]), "{m:?} {c:?}");
                    lo[k] = lo[k].min(c[k]);
                    hi[k] = hi[k].max(c[k]);
                }
            }
            assert!(hi[0] - lo[0] > 0.1 || hi[1] - lo[1] > 0.1, "{m:?} is nearly flat: {lo:?}..{hi:?}");
        }
    }
}
