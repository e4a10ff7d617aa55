//! The generator end to end: every preset loads, runs are deterministic, static depth lands on
//! the static mesh within the noise model, masks are exactly the visible moving objects.
#![allow(clippy::unwrap_used)]

mod common;

use common::{distance_to_mesh, temp_dir};
use rodyn_geom::Vec3;
use rodyn_io::image_io::{read_depth_raw, read_gray8};
use rodyn_io::{PlyMesh, Sequence, SequenceOptions};
use rodyn_synth::prim::Ray;
use rodyn_synth::scene::Layer;
use rodyn_synth::{generate, Generator, Preset, SensorConfig, SynthConfig};

fn small(preset: Preset, frames: usize, w: usize, h: usize) -> SynthConfig {
    SynthConfig { frames, width: w, height: h, ..SynthConfig::new(preset) }
}

#[test]
fn every_preset_generates_and_the_loader_reads_it() {
    for preset in Preset::ALL {
        let dir = temp_dir(preset.name());
        // Frames spread over 6 s so the moving things have moved.
        let cfg = SynthConfig { fps: 1.0, ..small(preset, 6, 96, 72) };
        let s = generate(&cfg, &dir, true, &mut |_, _| {}).unwrap();
        let seq = Sequence::open(&dir, &SequenceOptions::default()).unwrap();
        assert_eq!(seq.len(), 6, "{}", preset.name());
        assert_eq!((seq.camera().width, seq.camera().height), (96, 72));
        assert!(seq.entries().iter().all(|e| e.world_from_cam_gt.is_some()));
        let frame = seq.frame(2).unwrap();
        let valid = frame.depth_m.data().iter().filter(|&&d| d > 0.0).count() as f64 / (96.0 * 72.0);
        assert!(valid > 0.5, "{}: only {valid} of the depth is valid", preset.name());
        let objects = std::fs::read_to_string(dir.join("gt/objects.txt")).unwrap();
        let n_labels = objects.lines().filter(|l| !l.starts_with('#')).count();
        assert_eq!(n_labels, s.objects.len());
        assert!(dir.join("preview.png").exists() && dir.join("gt/static_mesh.ply").exists());
        let masks = std::fs::read_to_string(dir.join("gt/masks.txt")).unwrap();
        assert_eq!(masks.lines().filter(|l| !l.starts_with('#')).count(), 6);
        if preset == Preset::Static {
            assert_eq!(s.masked_fraction_max, 0.0);
        } else {
            assert!(
                s.masked_fraction_mean > 0.005,
                "{}: moving objects cover {}",
                preset.name(),
                s.masked_fraction_mean
            );
            assert!(s.objects.iter().all(|o| o.2 > 0.0), "{}: an object is never seen: {:?}", preset.name(), s.objects);
        }
    }
}

#[test]
fn same_seed_same_bytes_other_seed_other_noise() {
    let run = |seed: u64, name: &str| {
        let dir = temp_dir(name);
        generate(&SynthConfig { seed, ..small(Preset::WalkingXyz, 3, 96, 72) }, &dir, false, &mut |_, _| {}).unwrap();
        let mut files = Vec::new();
        for sub in ["rgb", "depth", "gt/masks"] {
            let mut names: Vec<_> = std::fs::read_dir(dir.join(sub)).unwrap().map(|e| e.unwrap().path()).collect();
            names.sort();
            files.extend(names.into_iter().map(|p| std::fs::read(p).unwrap()));
        }
        files.push(std::fs::read(dir.join("groundtruth.txt")).unwrap());
        files
    };
    let (a, b, c) = (run(7, "seed7a"), run(7, "seed7b"), run(8, "seed8"));
    assert_eq!(a, b);
    assert_ne!(a[0], c[0], "another seed gives other colour noise");
}

/// Checks back-projected static depth against the written mesh: within `sigmas` standard
/// deviations of the depth noise plus quantisation and f32 rounding.
fn static_depth_on_mesh(sensor: SensorConfig, name: &str) -> (usize, f64) {
    let dir = temp_dir(name);
    let cfg = SynthConfig { sensor: sensor.clone(), fps: 2.0, ..small(Preset::WalkingXyz, 4, 128, 96) };
    generate(&cfg, &dir, false, &mut |_, _| {}).unwrap();
    let mesh = PlyMesh::read(&dir.join("gt/static_mesh.ply")).unwrap();
    let seq = Sequence::open(&dir, &SequenceOptions::default()).unwrap();
    let cam = *seq.camera();
    let (mut n, mut worst) = (0usize, 0.0f64);
    for (i, e) in seq.entries().iter().enumerate() {
        let depth = read_depth_raw(&e.depth_path).unwrap();
        let mask = read_gray8(&dir.join("gt/masks").join(e.rgb_path.file_name().unwrap())).unwrap();
        let pose = e.world_from_cam_gt.unwrap();
        for v in (0..cam.height).step_by(3) {
            for u in ((i % 3)..cam.width).step_by(3) {
                let raw = depth[(u, v)];
                if raw == 0 || mask[(u, v)] != 0 {
                    continue;
                }
                let z = raw as f64 / 5000.0;
                let p = pose.transform_point(&cam.unproject(u as f64, v as f64, z).unwrap());
                let d = distance_to_mesh([p.x, p.y, p.z], &mesh);
                // Along the ray: noise sigma * |ray| plus half a quantisation step; f32 mesh.
                let sigma = sensor.depth_noise_coeff * z * z;
                let tol = 5.0 * sigma * 1.5 + 0.5 / 5000.0 * 1.5 + 2e-5;
                assert!(d <= tol, "frame {i} pixel ({u}, {v}) depth {z}: {d} m off the mesh (tolerance {tol})");
                worst = worst.max(d / tol);
                n += 1;
            }
        }
    }
    (n, worst)
}

#[test]
fn static_depth_lands_on_the_static_mesh() {
    let (n, worst) = static_depth_on_mesh(SensorConfig::exact(), "mesh-exact");
    assert!(n > 2000, "only {n} pixels checked");
    let (n, worst_noisy) = static_depth_on_mesh(SensorConfig::default(), "mesh-noisy");
    assert!(n > 2000, "only {n} pixels checked");
    eprintln!("worst error / tolerance: exact {worst:.3}, noisy {worst_noisy:.3}");
}

#[test]
fn masks_are_exactly_the_visible_moving_objects() {
    let cfg = SynthConfig { fps: 3.0, ..small(Preset::WalkingXyz, 6, 120, 90) };
    let g = Generator::new(&cfg).unwrap();
    let cam = cfg.camera().unwrap();
    let mut moving = 0;
    for i in 0..cfg.frames {
        let t = i as f64 / cfg.fps;
        let frame = g.render_frame(i);
        let scene = g.scene_at(t);
        let pose = g.world_from_cam(t);
        for v in 0..cam.height {
            for u in 0..cam.width {
                let (x, y) = cam.unproject_normalized(u as f64, v as f64).unwrap();
                let ray = Ray { origin: pose.translation, dir: pose.transform_vector(&Vec3::new(x, y, 1.0)) };
                // The plain caster (every object, no binning) is the twin of the tiled one.
                let all = scene.cast(&ray, Layer::All).unwrap();
                let label = frame.exact.label[(u, v)];
                assert_eq!(label, all.label, "frame {i} pixel ({u}, {v})");
                assert!((frame.exact.depth_m[(u, v)] as f64 - all.hit.t).abs() < 1e-5);
                let stat = scene.cast(&ray, Layer::Static).map_or(f64::INFINITY, |h| h.hit.t);
                let dynamic = scene.cast(&ray, Layer::Dynamic);
                // Labelled exactly where a moving object is in front of the static scene.
                let in_front = dynamic.is_some_and(|d| d.hit.t < stat);
                assert_eq!(label != 0, in_front, "frame {i} pixel ({u}, {v})");
                if in_front {
                    assert_eq!(label, dynamic.unwrap().label);
                    moving += 1;
                }
            }
        }
    }
    assert!(moving > 500, "only {moving} moving pixels");
}

#[test]
fn bad_settings_and_foreign_folders_are_refused() {
    let dir = temp_dir("bad");
    for (cfg, field) in [
        (small(Preset::WalkingXyz, 0, 64, 48), "frames"),
        (small(Preset::WalkingXyz, 2, 8, 48), "size"),
        (SynthConfig { fps: f64::NAN, ..small(Preset::WalkingXyz, 2, 64, 48) }, "fps"),
        (
            SynthConfig {
                sensor: SensorConfig { depth_noise_coeff: -1.0, ..SensorConfig::default() },
                ..small(Preset::WalkingXyz, 2, 64, 48)
            },
            "depth_noise_coeff",
        ),
    ] {
        let e = generate(&cfg, &dir.join(field), false, &mut |_, _| {}).unwrap_err().to_string();
        assert!(e.contains(field), "{e}");
        assert!(!dir.join(field).exists(), "nothing is written for bad settings");
    }
    // A folder with someone else's file is left alone.
    let foreign = dir.join("foreign");
    std::fs::create_dir_all(&foreign).unwrap();
    std::fs::write(foreign.join("notes.txt"), "mine").unwrap();
    let e = generate(&small(Preset::Static, 2, 64, 48), &foreign, false, &mut |_, _| {}).unwrap_err().to_string();
    assert!(e.contains("foreign") && e.contains("not empty"), "{e}");
    assert_eq!(std::fs::read_to_string(foreign.join("notes.txt")).unwrap(), "mine");
    // A previous output is replaced, and stale frames go.
    let prev = dir.join("prev");
    generate(&small(Preset::Static, 3, 64, 48), &prev, false, &mut |_, _| {}).unwrap();
    generate(&small(Preset::Static, 2, 64, 48), &prev, false, &mut |_, _| {}).unwrap();
    assert_eq!(std::fs::read_dir(prev.join("rgb")).unwrap().count(), 2);
}

#[test]
fn motion_blur_and_exposure_change_colour_not_geometry() {
    let base = SynthConfig { fps: 2.0, ..small(Preset::WalkingXyz, 3, 96, 72) };
    let plain = Generator::new(&base).unwrap().render_frame(2);
    let blurred_cfg =
        SynthConfig { motion_blur_samples: 5, shutter_fraction: 1.0, exposure_changes: true, ..base.clone() };
    let g = Generator::new(&blurred_cfg).unwrap();
    let blurred = g.render_frame(2);
    assert_eq!(plain.depth, blurred.depth, "depth is the frame-time depth");
    assert_eq!(plain.exact.label, blurred.exact.label, "masks are the frame-time masks");
    let changed = plain.rgb.data().iter().zip(blurred.rgb.data()).filter(|(a, b)| a != b).count();
    assert!(changed > plain.rgb.data().len() / 2, "only {changed} colour pixels changed");
    assert_eq!(blurred.rgb, g.render_frame(2).rgb, "deterministic");
    assert!(SynthConfig { motion_blur_samples: 0, ..base }
        .validate()
        .unwrap_err()
        .to_string()
        .contains("motion_blur_samples"));
}
