//! Every bad input gets an error naming the file (and line) and what was expected.
#![allow(clippy::unwrap_used)]

mod common;
use common::{temp_dir, write_tiny_sequence};
use rodyn_geom::Image;
use rodyn_io::image_io::{write_gray8_png, write_rgb_png};
use rodyn_io::{CameraPreset, IoError, Sequence, SequenceOptions, Trajectory};

fn open(dir: &std::path::Path) -> Result<Sequence, IoError> {
    Sequence::open(dir, &SequenceOptions::default())
}

#[test]
fn a_valid_tiny_sequence_opens() {
    let dir = temp_dir("valid");
    write_tiny_sequence(&dir, 4, 16, 12);
    let seq = open(&dir).unwrap();
    assert_eq!(seq.len(), 4);
    assert_eq!(seq.info().frames_with_gt, 4);
    let f = seq.frame(3).unwrap();
    assert_eq!(f.depth_m[(0, 0)], 0.0);
    assert!((f.depth_m[(2, 0)] - 5002.0 / 5000.0).abs() < 1e-6);
    assert_eq!(seq.stream(2).count(), 4);
}

#[test]
fn missing_rgb_txt() {
    let dir = temp_dir("no-rgb-txt");
    write_tiny_sequence(&dir, 2, 8, 8);
    std::fs::remove_file(dir.join("rgb.txt")).unwrap();
    let e = open(&dir).unwrap_err().to_string();
    assert!(e.contains("rgb.txt") && e.contains("cannot read"), "{e}");
}

#[test]
fn missing_folder() {
    let e = open(std::path::Path::new("/nonexistent/rodyn/seq")).unwrap_err().to_string();
    assert!(e.contains("/nonexistent/rodyn/seq"), "{e}");
}

#[test]
fn listed_file_missing() {
    let dir = temp_dir("missing-file");
    write_tiny_sequence(&dir, 3, 8, 8);
    let seq = open(&dir).unwrap();
    let victim = seq.entries()[1].rgb_path.clone();
    std::fs::remove_file(&victim).unwrap();
    let e = seq.frame(1).unwrap_err().to_string();
    assert!(e.contains(&victim.display().to_string()), "{e}");
    // A stream stops at the error after yielding it.
    let results: Vec<_> = seq.stream(2).collect();
    assert_eq!(results.len(), 2);
    assert!(results[0].is_ok() && results[1].is_err());
}

#[test]
fn truncated_png() {
    let dir = temp_dir("truncated");
    write_tiny_sequence(&dir, 2, 32, 32);
    let seq = open(&dir).unwrap();
    let victim = seq.entries()[0].depth_path.clone();
    let bytes = std::fs::read(&victim).unwrap();
    std::fs::write(&victim, &bytes[..bytes.len() - 30]).unwrap();
    let e = seq.frame(0).unwrap_err().to_string();
    assert!(e.contains(&victim.display().to_string()) && e.contains("decode"), "{e}");
}

#[test]
fn eight_bit_depth() {
    let dir = temp_dir("depth8");
    write_tiny_sequence(&dir, 2, 8, 8);
    let seq = open(&dir).unwrap();
    let victim = seq.entries()[0].depth_path.clone();
    write_gray8_png(&victim, &Image::filled(8, 8, 3u8)).unwrap();
    let e = seq.frame(0).unwrap_err();
    assert!(matches!(e, IoError::DepthFormat { .. }));
    let e = e.to_string();
    assert!(e.contains(&victim.display().to_string()) && e.contains("8-bit") && e.contains("expected a 16-bit"), "{e}");
}

#[test]
fn colour_depth_size_mismatch() {
    let dir = temp_dir("size");
    write_tiny_sequence(&dir, 2, 8, 8);
    let seq = open(&dir).unwrap();
    let depth = seq.entries()[0].depth_path.clone();
    rodyn_io::image_io::write_gray16_png(&depth, &Image::filled(8, 6, 1000u16)).unwrap();
    let e = seq.frame(0).unwrap_err().to_string();
    assert!(e.contains(&depth.display().to_string()) && e.contains("8x6") && e.contains("expected 8x8"), "{e}");
    // Colour not matching the camera.
    let rgb = seq.entries()[1].rgb_path.clone();
    write_rgb_png(&rgb, &Image::filled(9, 8, [0u8; 3])).unwrap();
    let e = seq.frame(1).unwrap_err().to_string();
    assert!(e.contains(&rgb.display().to_string()) && e.contains("camera"), "{e}");
}

#[test]
fn no_depth_within_tolerance() {
    let dir = temp_dir("no-assoc");
    write_tiny_sequence(&dir, 3, 8, 8);
    let text = std::fs::read_to_string(dir.join("depth.txt")).unwrap();
    // Shift every depth stamp by 10 s.
    let shifted: String = text
        .lines()
        .map(|l| {
            if l.starts_with('#') {
                format!("{l}\n")
            } else {
                let (t, p) = l.split_once(' ').unwrap();
                format!("{} {p}\n", t.parse::<f64>().unwrap() + 10.0)
            }
        })
        .collect();
    std::fs::write(dir.join("depth.txt"), shifted).unwrap();
    let e = open(&dir).unwrap_err().to_string();
    assert!(e.contains("no colour frame has a depth frame within 0.02 s"), "{e}");
}

#[test]
fn empty_sequence() {
    let dir = temp_dir("empty");
    write_tiny_sequence(&dir, 1, 8, 8);
    std::fs::write(dir.join("rgb.txt"), "# color images\n\n").unwrap();
    let e = open(&dir).unwrap_err();
    assert!(matches!(e, IoError::EmptySequence { .. }));
    assert!(e.to_string().contains("rgb.txt lists no frames"), "{e}");
}

#[test]
fn malformed_list_line() {
    let dir = temp_dir("bad-list");
    write_tiny_sequence(&dir, 2, 8, 8);
    std::fs::write(dir.join("depth.txt"), "# depth\n100.0 depth/a.png\nabc depth/b.png\n").unwrap();
    let e = open(&dir).unwrap_err().to_string();
    assert!(e.contains("depth.txt:3") && e.contains("timestamp `abc`"), "{e}");
}

#[test]
fn malformed_groundtruth_line() {
    let dir = temp_dir("bad-gt");
    write_tiny_sequence(&dir, 2, 8, 8);
    std::fs::write(dir.join("groundtruth.txt"), "# gt\n100.0 0 0 0 0 0 0 1\n100.1 0 0 0 0 0 1\n").unwrap();
    let e = open(&dir).unwrap_err().to_string();
    assert!(e.contains("groundtruth.txt:3") && e.contains("expected 8 values"), "{e}");
}

#[test]
fn nan_in_trajectory() {
    let dir = temp_dir("nan");
    let p = dir.join("est.txt");
    std::fs::write(&p, "1.0 0 0 0 0 0 0 1\r\n2.0 0 nan 0 0 0 0 1\r\n").unwrap();
    let e = Trajectory::read_tum(&p).unwrap_err().to_string();
    assert!(e.contains("est.txt:2") && e.contains("ty") && e.contains("finite"), "{e}");
    std::fs::write(&p, "1.0 0 0 0 0 0 0 0\n").unwrap();
    assert!(Trajectory::read_tum(&p).unwrap_err().to_string().contains("quaternion norm is zero"));
    std::fs::write(&p, "# nothing\n").unwrap();
    assert!(Trajectory::read_tum(&p).unwrap_err().to_string().contains("no poses"));
}

#[test]
fn unknown_camera_preset() {
    let e = CameraPreset::from_name("kinect9").unwrap_err().to_string();
    assert!(e.contains("kinect9") && e.contains("fr1"), "{e}");
}

#[test]
fn no_camera_anywhere() {
    let dir = temp_dir("no-camera");
    write_tiny_sequence(&dir, 2, 8, 8);
    std::fs::remove_file(dir.join("camera.toml")).unwrap();
    let e = open(&dir).unwrap_err().to_string();
    assert!(e.contains("no camera.toml") && e.contains("preset"), "{e}");
}

#[test]
fn bad_tolerance() {
    let dir = temp_dir("bad-tol");
    write_tiny_sequence(&dir, 2, 8, 8);
    let e = Sequence::open(&dir, &SequenceOptions { max_time_diff_s: f64::NAN, ..Default::default() })
        .unwrap_err()
        .to_string();
    assert!(e.contains("max_time_diff_s"), "{e}");
}

#[test]
fn a_jpeg_header_claiming_a_huge_image_is_refused_before_decoding() {
    let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
    let dir = temp_dir("huge-jpeg");
    for name in ["tiny.jpg", "tiny_progressive.jpg"] {
        let mut bytes = std::fs::read(data.join(name)).unwrap();
        // The frame header (SOF0 baseline / SOF2 progressive): FF Cn, length, precision,
        // height, width.
        let sof = bytes.windows(2).position(|w| w[0] == 0xFF && (w[1] == 0xC0 || w[1] == 0xC2)).unwrap();
        bytes[sof + 5..sof + 9].copy_from_slice(&[0x40, 0x00, 0x40, 0x00]);
        let path = dir.join(name);
        std::fs::write(&path, &bytes).unwrap();
        let err = rodyn_io::image_io::read_rgb(&path).unwrap_err().to_string();
        assert!(err.contains(name) && err.contains("16384x16384"), "{err}");
    }
}
