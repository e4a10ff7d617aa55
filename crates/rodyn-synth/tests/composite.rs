//! Composite mode on the real TUM slice: only covered pixels change, masks mark them.
#![allow(clippy::unwrap_used)]

mod common;

use common::temp_dir;
use rodyn_io::image_io::{read_depth_raw, read_gray8, read_rgb};
use rodyn_io::{Sequence, SequenceOptions};
use rodyn_synth::{composite, CompositeConfig, Preset, SensorConfig};

#[test]
fn composite_changes_only_the_covered_pixels() {
    let Some(real) = rodyn_testdata::tum_slice() else { return };
    let out = temp_dir("composite");
    let cfg =
        CompositeConfig { preset: Preset::WalkingXyz, seed: 1, frames: Some(40), sensor: SensorConfig::default() };
    let s = composite(&real, &cfg, &out, true, &mut |_, _| {}).unwrap();
    assert_eq!(s.frames, 40);
    let src = Sequence::open(&real, &SequenceOptions::default()).unwrap();
    let seq = Sequence::open(&out, &SequenceOptions::default()).unwrap();
    assert_eq!(seq.len(), 40);
    assert_eq!(seq.camera(), src.camera(), "the real camera, distortion included");
    let (mut covered, mut frames_with) = (0usize, 0usize);
    for (a, b) in src.entries().iter().zip(seq.entries()) {
        assert_eq!(a.timestamp_s, b.timestamp_s);
        let mask = read_gray8(&out.join("gt/masks").join(format!("{:.6}.png", b.timestamp_s))).unwrap();
        let (rgb_a, rgb_b) = (read_rgb(&a.rgb_path).unwrap(), read_rgb(&b.rgb_path).unwrap());
        let (d_a, d_b) = (read_depth_raw(&a.depth_path).unwrap(), read_depth_raw(&b.depth_path).unwrap());
        let mut n = 0;
        for i in 0..mask.data().len() {
            if mask.data()[i] == 0 {
                assert_eq!(rgb_a.data()[i], rgb_b.data()[i], "uncovered colour pixel {i} changed");
                assert_eq!(d_a.data()[i], d_b.data()[i], "uncovered depth pixel {i} changed");
            } else {
                n += 1;
                // Inserted surfaces are in front of the real one (up to the depth noise).
                let (real_d, new_d) = (d_a.data()[i] as f64 / 5000.0, d_b.data()[i] as f64 / 5000.0);
                if real_d > 0.0 && new_d > 0.0 {
                    assert!(
                        new_d < real_d + 6.0 * 1.5e-3 * real_d * real_d + 2e-4,
                        "pixel {i}: {new_d} behind {real_d}"
                    );
                }
            }
        }
        covered += n;
        frames_with += usize::from(n > 0);
        if n == 0 {
            assert_eq!(
                std::fs::read(&a.rgb_path).unwrap(),
                std::fs::read(&b.rgb_path).unwrap(),
                "untouched frames are copied"
            );
        }
    }
    assert!(frames_with > 10 && covered > 10_000, "people visible in {frames_with} frames, {covered} pixels");
}

#[test]
fn composite_refuses_bad_sources() {
    let out = temp_dir("composite-bad");
    let cfg = CompositeConfig { preset: Preset::WalkingXyz, seed: 0, frames: None, sensor: SensorConfig::default() };
    let missing = out.join("no-such-seq");
    let e = composite(&missing, &cfg, &out.join("o1"), false, &mut |_, _| {}).unwrap_err().to_string();
    assert!(e.contains("no-such-seq"), "{e}");
    // A sequence without ground truth cannot be composited.
    let Some(real) = rodyn_testdata::tum_slice() else { return };
    let copy = out.join("nogt");
    std::fs::create_dir_all(&copy).unwrap();
    for f in ["rgb.txt", "depth.txt"] {
        std::fs::copy(real.join(f), copy.join(f)).unwrap();
    }
    std::os::unix::fs::symlink(real.join("rgb"), copy.join("rgb")).unwrap();
    std::os::unix::fs::symlink(real.join("depth"), copy.join("depth")).unwrap();
    std::fs::write(
        copy.join("camera.toml"),
        "width = 640\nheight = 480\nfx = 517.3\nfy = 516.5\ncx = 318.6\ncy = 255.3\n",
    )
    .unwrap();
    let e = composite(&copy, &cfg, &out.join("o2"), false, &mut |_, _| {}).unwrap_err().to_string();
    assert!(e.contains("ground-truth") || e.contains("groundtruth"), "{e}");
    assert!(!out.join("o2").exists(), "nothing written");
}
