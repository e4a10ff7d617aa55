//! Helpers shared by the integration tests.
#![allow(dead_code, clippy::unwrap_used)]

use rodyn_geom::Image;
use rodyn_io::image_io::{write_gray16_png, write_rgb_png};
use std::path::Path;

/// A fresh folder for one test, removed when the test passes (kept when it fails).
pub fn temp_dir(name: &str) -> rodyn_testdata::TestDir {
    rodyn_testdata::TestDir::new(&format!("io-{name}"))
}

/// Writes a small valid TUM-layout sequence of `n` frames (`w x h`, fr3 camera file).
pub fn write_tiny_sequence(dir: &Path, n: usize, w: usize, h: usize) {
    std::fs::create_dir_all(dir.join("rgb")).unwrap();
    std::fs::create_dir_all(dir.join("depth")).unwrap();
    let mut rgb_txt = String::from("# color images\n# timestamp filename\n");
    let mut depth_txt = String::from("# depth maps\n");
    let mut gt_txt = String::from("# ground truth\n");
    for i in 0..n {
        let t = 100.0 + i as f64 / 30.0;
        let rgb = Image::from_fn(w, h, |x, y| [(x + i) as u8, y as u8, 128]);
        let depth = Image::from_fn(w, h, |x, _| if x == 0 { 0 } else { 5000 + x as u16 });
        write_rgb_png(&dir.join(format!("rgb/{t:.6}.png")), &rgb).unwrap();
        write_gray16_png(&dir.join(format!("depth/{:.6}.png", t + 0.004)), &depth).unwrap();
        rgb_txt += &format!("{t:.6} rgb/{t:.6}.png\n");
        depth_txt += &format!("{:.6} depth/{:.6}.png\n", t + 0.004, t + 0.004);
        gt_txt += &format!("{:.4} {} 0 0 0 0 0 1\n", t + 0.001, 0.01 * i as f64);
    }
    std::fs::write(dir.join("rgb.txt"), rgb_txt).unwrap();
    std::fs::write(dir.join("depth.txt"), depth_txt).unwrap();
    std::fs::write(dir.join("groundtruth.txt"), gt_txt).unwrap();
    std::fs::write(
        dir.join("camera.toml"),
        format!("width = {w}\nheight = {h}\nfx = 50.0\nfy = 50.0\ncx = {}\ncy = {}\n", w as f64 / 2.0, h as f64 / 2.0),
    )
    .unwrap();
}
