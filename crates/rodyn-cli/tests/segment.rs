//! `rodyn segment` end to end: person masks of a synthetic walking_xyz sequence made by
//! `rodyn synth` (exact ground-truth masks) with the default model, and bad input (clear
//! error, non-zero exit, no panic).
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::process::{Command, Output};

fn rodyn(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_rodyn")).args(args).output().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A fresh folder for one test, removed when the test passes (kept when it fails).
fn temp_dir(name: &str) -> rodyn_testdata::TestDir {
    rodyn_testdata::TestDir::new(&format!("cli-seg-{name}"))
}

fn assert_clean_failure(o: &Output, expect: &[&str]) {
    let err = stderr(o);
    assert!(!o.status.success(), "expected failure, got success: {err}");
    assert!(!err.contains("panicked"), "panic: {err}");
    for e in expect {
        assert!(err.contains(e), "stderr lacks `{e}`: {err}");
    }
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Frames of walking_xyz segmented: the first 24 frames of seed 0 (two people walking
/// through the furnished room, 11-12% of the image each). Measured with the default model:
/// mean IoU 0.80 over 60 frames (`scripts/segment_compare.py iou`), 0.79 over these 24,
/// worst frame 0.64. The bound leaves room for a different renderer version, not for a broken
/// network or resampling (an empty or full mask scores < 0.3).
const MIN_MEAN_IOU: f64 = 0.72;
const MIN_FRAME_IOU: f64 = 0.45;

#[test]
fn segment_masks_the_synthetic_people() {
    let dir = temp_dir("wxyz");
    let seq = dir.join("seq");
    let o = rodyn(&["synth", "--preset", "walking_xyz", "--out", s(&seq), "--frames", "24"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let masks = dir.join("masks");
    let o = rodyn(&["segment", s(&seq.join("rgb")), "--out", s(&masks)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let mut ious = Vec::new();
    for entry in std::fs::read_dir(seq.join("rgb")).unwrap() {
        let name = entry.unwrap().file_name();
        let ours = rodyn_io::image_io::read_gray8(&masks.join(&name)).unwrap();
        let gt = rodyn_io::image_io::read_gray8(&seq.join("gt/masks").join(&name)).unwrap();
        assert_eq!((ours.width(), ours.height()), (gt.width(), gt.height()));
        let (mut inter, mut union, mut moving) = (0usize, 0usize, 0usize);
        for (&a, &b) in ours.data().iter().zip(gt.data()) {
            let (a, b) = (a != 0, b != 0);
            inter += (a && b) as usize;
            union += (a || b) as usize;
            moving += b as usize;
        }
        if moving * 100 >= gt.data().len() {
            ious.push(inter as f64 / union.max(1) as f64);
        }
    }
    assert!(ious.len() >= 20, "{} frames with people", ious.len());
    let mean = ious.iter().sum::<f64>() / ious.len() as f64;
    let worst = ious.iter().copied().fold(1.0, f64::min);
    eprintln!("walking_xyz: mean IoU {mean:.3}, worst {worst:.3} over {} frames", ious.len());
    assert!(mean >= MIN_MEAN_IOU && worst >= MIN_FRAME_IOU, "mean {mean:.3}, worst {worst:.3}");

    // One image in, one mask out, with the probability map.
    let one = std::fs::read_dir(seq.join("rgb")).unwrap().next().unwrap().unwrap().path();
    let o = rodyn(&[
        "segment",
        s(&one),
        "--out",
        s(&dir.join("one.png")),
        "--probability",
        s(&dir.join("p.png")),
        "--model",
        "selfie_landscape",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("% person"));
    assert!(dir.join("one.png").is_file() && dir.join("p.png").is_file());
}

#[test]
fn segment_refuses_bad_input_clearly() {
    let dir = temp_dir("bad");
    let out = dir.join("m.png");
    let o = rodyn(&["segment", s(&dir.join("nope.png")), "--out", s(&out)]);
    assert_clean_failure(&o, &["nope.png"]);
    let img = dir.join("img.png");
    std::fs::write(&img, b"not a png").unwrap();
    let o = rodyn(&["segment", s(&img), "--out", s(&out)]);
    assert_clean_failure(&o, &["img.png"]);
    let o = rodyn(&["segment", s(&img), "--out", s(&out), "--model", "deeplab"]);
    assert_clean_failure(&o, &["--model deeplab"]);
    let junk = dir.join("junk.onnx");
    std::fs::write(&junk, [0xffu8; 64]).unwrap();
    let o = rodyn(&["segment", s(&img), "--out", s(&out), "--model", s(&junk)]);
    assert_clean_failure(&o, &["junk.onnx", "not ONNX"]);
    let o = rodyn(&["segment", s(&img), "--out", s(&out), "--model", s(&dir.join("missing.onnx"))]);
    assert_clean_failure(&o, &["missing.onnx"]);
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let o = rodyn(&["segment", s(&empty), "--out", s(&dir.join("o"))]);
    assert_clean_failure(&o, &["no PNG or JPEG"]);
    let o = rodyn(&["segment", s(&img), "--out", s(&out), "--threshold", "1.5"]);
    assert_clean_failure(&o, &["threshold"]);
}

#[test]
fn segment_never_writes_over_its_input() {
    let dir = temp_dir("own");
    let imgs = dir.join("imgs");
    std::fs::create_dir_all(&imgs).unwrap();
    let png = imgs.join("a.png");
    rodyn_io::image_io::write_rgb_png(&png, &rodyn_geom::Image::from_fn(8, 6, |x, y| [x as u8 * 30, y as u8 * 40, 90]))
        .unwrap();
    let before = std::fs::read(&png).unwrap();
    // The input folder itself, a folder inside it, the input image.
    for out in [imgs.clone(), imgs.join("masks"), imgs.join(".").join("sub"), imgs.join("new/../sub")] {
        let o = rodyn(&["segment", s(&imgs), "--out", s(&out)]);
        assert_clean_failure(&o, &["inside the input folder"]);
    }
    let o = rodyn(&["segment", s(&png), "--out", s(&png)]);
    assert_clean_failure(&o, &["is the input image"]);
    let o = rodyn(&["segment", s(&imgs), "--out", s(&dir.join("m")), "--probability", s(&imgs)]);
    assert_clean_failure(&o, &["--probability", "inside the input folder"]);
    assert_eq!(std::fs::read(&png).unwrap(), before, "the input image is unchanged");
    assert!(!imgs.join("masks").exists() && !imgs.join("sub").exists());
    // a.png and a.jpg would share the mask a.png.
    std::fs::write(imgs.join("a.jpg"), b"x").unwrap();
    let o = rodyn(&["segment", s(&imgs), "--out", s(&dir.join("m"))]);
    assert_clean_failure(&o, &["a.png", "a.jpg", "rename one"]);
    assert!(!dir.join("m").exists(), "nothing written");
}
