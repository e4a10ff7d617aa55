//! The loader on the real TUM fr1/rpy and Bonn crowd slices in ../shared/data.
#![allow(clippy::unwrap_used)]

mod common;
use rodyn_io::{CameraSource, Sequence, SequenceOptions};

#[test]
fn opens_the_real_slice_and_associates_every_frame() {
    let Some(dir) = rodyn_testdata::tum_slice() else { return };
    let seq = Sequence::open(&dir, &SequenceOptions::default()).unwrap();
    let info = seq.info();
    assert_eq!(info.rgb_listed, 250);
    assert_eq!(info.depth_listed, 251);
    // TUM fr1/rpy: colour and depth are ~0.5 ms apart, every colour frame has its depth.
    assert_eq!(info.frames, 250);
    assert!(info.max_rgb_depth_diff_s < 0.02);
    assert_eq!(info.frames_with_gt, 250);
    assert!(seq.camera_origin().contains("fr1"), "{}", seq.camera_origin());
    assert!((seq.camera().fx - 517.3).abs() < 1e-12);
    assert!(info.duration_s > 8.0 && info.duration_s < 9.0, "{}", info.duration_s);
    let e = &seq.entries()[0];
    assert!(e.rgb_path.ends_with("rgb/1305031229.528748.png"));
    assert!(e.depth_path.ends_with("depth/1305031229.528784.png"));
}

#[test]
fn frames_load_with_plausible_depth_and_stream_equals_random_access() {
    let Some(dir) = rodyn_testdata::tum_slice() else { return };
    let seq = Sequence::open(
        &dir,
        &SequenceOptions { camera: CameraSource::Preset(rodyn_io::CameraPreset::Fr1), ..Default::default() },
    )
    .unwrap();
    let f0 = seq.frame(0).unwrap();
    assert_eq!((f0.rgb.width(), f0.rgb.height()), (640, 480));
    let valid: Vec<f32> = f0.depth_m.data().iter().copied().filter(|&d| d > 0.0).collect();
    let coverage = valid.len() as f64 / f0.depth_m.data().len() as f64;
    assert!(coverage > 0.5, "depth coverage {coverage}");
    // An office desk seen from ~1 m: depths between 0.3 and 8 m.
    assert!(valid.iter().all(|&d| (0.3..8.0).contains(&d)));
    let streamed: Vec<_> = seq.stream_range(0..6, 2).map(|f| f.unwrap()).collect();
    assert_eq!(streamed.len(), 6);
    for f in &streamed {
        let direct = seq.frame(f.index).unwrap();
        assert_eq!(f.timestamp_s, direct.timestamp_s);
        assert_eq!(f.rgb, direct.rgb);
        assert_eq!(f.depth_m, direct.depth_m);
    }
    let gt = f0.world_from_cam_gt.unwrap();
    // First ground-truth pose of fr1/rpy near t = 1305031229.5287.
    assert!((gt.translation.x - 1.3).abs() < 0.05, "{:?}", gt.translation);
    assert!(seq.frame(250).is_err());
}

#[test]
fn opens_the_bonn_slice_with_its_camera_file() {
    let Some(dir) = rodyn_testdata::bonn_slice() else { return };
    let seq = Sequence::open(&dir, &SequenceOptions::default()).unwrap();
    let info = seq.info();
    assert_eq!((info.rgb_listed, info.depth_listed), (120, 122));
    assert_eq!(info.frames, 120);
    assert_eq!(info.frames_with_gt, 120);
    assert!(seq.camera_origin().contains("camera.toml"), "{}", seq.camera_origin());
    assert!((seq.camera().fx - 542.822841).abs() < 1e-12 && (seq.camera().distortion.k1 - 0.039903).abs() < 1e-12);
    let f = seq.frame(60).unwrap();
    assert_eq!((f.depth_m.width(), f.depth_m.height()), (640, 480));
    assert!(f.world_from_cam_gt.is_some());
}
