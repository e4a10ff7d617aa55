//! Person segmentation on a real photograph (scikit-image's `astronaut`, public domain, see
//! tests/data/README.md): the default model against a hand-drawn outline of the person, and
//! against MediaPipe's own runtime on the same image (golden made by tests/data/make_golden.py);
//! and on three frames of the BONN crowd slice (people walking through a room) against
//! hand-drawn boxes around each person.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use rodyn_geom::Image;
use rodyn_vision::{SegModel, SegmentConfig, Segmenter};
use std::path::Path;

fn data(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data").join(name)
}

/// Decodes an 8-bit RGB(A) or 16-bit grey PNG into (width, height, channels, samples).
fn read_png(name: &str) -> (usize, usize, usize, Vec<u16>) {
    let file = std::fs::File::open(data(name)).unwrap();
    let mut dec = png::Decoder::new(std::io::BufReader::new(file));
    dec.set_transformations(png::Transformations::EXPAND);
    let mut reader = dec.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    let ch = info.color_type.samples();
    let samples = match info.bit_depth {
        png::BitDepth::Sixteen => {
            buf[..info.buffer_size()].chunks_exact(2).map(|b| u16::from_be_bytes([b[0], b[1]])).collect()
        }
        _ => buf[..info.buffer_size()].iter().map(|&b| b as u16).collect(),
    };
    (info.width as usize, info.height as usize, ch, samples)
}

fn rgb_image(path: &Path) -> Image<[u8; 3]> {
    let file = std::fs::File::open(path).unwrap();
    let mut dec = png::Decoder::new(std::io::BufReader::new(file));
    dec.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = dec.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    let (w, ch) = (info.width as usize, info.color_type.samples());
    Image::from_fn(w, info.height as usize, |x, y| {
        let i = (y * w + x) * ch;
        [buf[i], buf[i + 1], buf[i + 2]]
    })
}

fn astronaut() -> Image<[u8; 3]> {
    let (w, h, ch, s) = read_png("astronaut.png");
    Image::from_fn(w, h, |x, y| {
        let i = (y * w + x) * ch;
        [s[i] as u8, s[i + 1] as u8, s[i + 2] as u8]
    })
}

/// Hand-drawn outline of the astronaut (512x512 pixels; x right, y down), drawn over the image
/// on a 32-pixel grid and checked by eye: hair, face and neck, the suit's collar ring,
/// shoulders and arms down to the bottom edge, and the helmet she holds (a held object moves
/// with the person, so it belongs to the moving mask). The flag, shuttle model and backdrop are
/// outside.
const OUTLINE: &[(f64, f64)] = &[
    (200.0, 18.0),
    (240.0, 14.0),
    (280.0, 30.0),
    (298.0, 60.0),
    (300.0, 95.0),
    (290.0, 125.0),
    (268.0, 140.0),
    (262.0, 165.0),
    (300.0, 205.0),
    (306.0, 240.0),
    (335.0, 268.0),
    (356.0, 300.0),
    (362.0, 345.0),
    (400.0, 342.0),
    (450.0, 355.0),
    (485.0, 390.0),
    (502.0, 430.0),
    (508.0, 470.0),
    (511.0, 511.0),
    (24.0, 511.0),
    (21.0, 420.0),
    (27.0, 330.0),
    (42.0, 295.0),
    (62.0, 262.0),
    (108.0, 218.0),
    (115.0, 190.0),
    (135.0, 165.0),
    (182.0, 150.0),
    (178.0, 130.0),
    (160.0, 105.0),
    (152.0, 70.0),
    (168.0, 35.0),
];

/// Even-odd rule: is the pixel centre inside the polygon?
fn inside(poly: &[(f64, f64)], x: f64, y: f64) -> bool {
    let mut c = false;
    for i in 0..poly.len() {
        let (a, b) = (poly[i], poly[(i + 1) % poly.len()]);
        if (a.1 > y) != (b.1 > y) && x < a.0 + (y - a.1) * (b.0 - a.0) / (b.1 - a.1) {
            c = !c;
        }
    }
    c
}

/// IoU bound against the hand outline: measured 0.954 (the mask's edge follows the suit and hair
/// within a few pixels; the outline is coarser than that). A drop below 0.90 means the model or
/// its pre/post-processing broke.
const MIN_OUTLINE_IOU: f64 = 0.90;
/// Share of the outline's pixels masked: measured 0.987.
const MIN_PERSON_RECALL: f64 = 0.93;
/// Share of the background (outside the outline) masked: measured 0.039 (mostly the band
/// along the outline, which is drawn a little tight at the hair).
const MAX_BACKGROUND_MASKED: f64 = 0.08;

#[test]
fn the_astronaut_is_masked_and_the_background_is_not() {
    let img = astronaut();
    assert_eq!((img.width(), img.height()), (512, 512));
    let seg = Segmenter::new(&SegmentConfig::default()).unwrap();
    let mask = seg.mask(&img).unwrap();
    let (mut both, mut either, mut person, mut person_hit, mut bg, mut bg_hit) = (0usize, 0usize, 0, 0, 0, 0);
    for y in 0..512 {
        for x in 0..512 {
            let truth = inside(OUTLINE, x as f64, y as f64);
            let m = mask[(x, y)];
            both += (truth && m) as usize;
            either += (truth || m) as usize;
            if truth {
                person += 1;
                person_hit += m as usize;
            } else {
                bg += 1;
                bg_hit += m as usize;
            }
        }
    }
    let iou = both as f64 / either as f64;
    let recall = person_hit as f64 / person as f64;
    let bg_rate = bg_hit as f64 / bg as f64;
    eprintln!(
        "astronaut: IoU {iou:.3} with the hand outline, person recall {recall:.3}, background masked {bg_rate:.3}"
    );
    assert!(iou >= MIN_OUTLINE_IOU, "IoU {iou:.3} < {MIN_OUTLINE_IOU}");
    assert!(recall >= MIN_PERSON_RECALL, "recall {recall:.3}");
    assert!(bg_rate <= MAX_BACKGROUND_MASKED, "background {bg_rate:.3}");
}

/// rodyn against MediaPipe 0.10.21 (TFLite + XNNPACK) on the astronaut: the golden is quantised
/// to 1/65535, the networks differ by float summation order. Measured: max 1.6e-5, mean 3.2e-7.
const MAX_PROB_DIFF: f32 = 1e-3;
const MAX_MEAN_PROB_DIFF: f64 = 1e-5;

#[test]
fn probabilities_match_mediapipe_on_the_astronaut() {
    let img = astronaut();
    let (w, h, ch, golden) = read_png("astronaut_mediapipe_prob.png");
    assert_eq!((w, h, ch), (512, 512, 1));
    let p = Segmenter::new(&SegmentConfig::default()).unwrap().probability(&img).unwrap();
    let diffs: Vec<f32> = p.data().iter().zip(&golden).map(|(&a, &g)| (a - g as f32 / 65535.0).abs()).collect();
    let max = diffs.iter().copied().fold(0.0, f32::max);
    let mean = diffs.iter().map(|&d| d as f64).sum::<f64>() / diffs.len() as f64;
    eprintln!("astronaut vs MediaPipe: max |dp| {max:.2e}, mean {mean:.2e}");
    assert!(max <= MAX_PROB_DIFF && mean <= MAX_MEAN_PROB_DIFF, "max {max}, mean {mean}");
}

#[test]
fn the_config_reads_from_toml_and_refuses_unknown_fields() {
    let cfg: SegmentConfig = toml::from_str("threshold = 0.4\nmodel = \"selfie_landscape\"\n").unwrap();
    assert_eq!(cfg, SegmentConfig { model: SegModel::SelfieLandscape, threshold: 0.4 });
    let cfg: SegmentConfig = toml::from_str(
        "[model.onnx]\npath = \"deeplab.onnx\"\ndynamic_classes = [15]\nmean = [0.485, 0.456, 0.406]\nstd = [0.229, 0.224, 0.225]\n",
    )
    .unwrap();
    match &cfg.model {
        SegModel::Onnx(m) => {
            assert_eq!(m.dynamic_classes, vec![15]);
            assert_eq!(m.scores, rodyn_vision::ScoreKind::Logits);
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(toml::from_str::<SegmentConfig>("").unwrap(), SegmentConfig::default());
    let e = toml::from_str::<SegmentConfig>("treshold = 0.4").unwrap_err().to_string();
    assert!(e.contains("treshold"), "{e}");
    let e = toml::from_str::<SegmentConfig>("[model.onnx]\npath = \"a.onnx\"\ndynamic_classes = [1]\nclasses = 2\n")
        .unwrap_err()
        .to_string();
    assert!(e.contains("classes"), "{e}");
    assert!(toml::from_str::<SegmentConfig>("model = \"deeplab\"").is_err());
    // The embedded model round-trips through the config writer.
    let text = toml::to_string(&SegmentConfig::default()).unwrap();
    assert_eq!(toml::from_str::<SegmentConfig>(&text).unwrap(), SegmentConfig::default());
}

/// A box `(x0, y0, x1, y1)` in pixels, exclusive ends.
type PixelBox = (usize, usize, usize, usize);

/// Hand-drawn person boxes `(x0, y0, x1, y1)` (pixels, exclusive ends) on three BONN crowd
/// frames, read off a 40-pixel grid drawn over each frame: one walker; one person close to the
/// camera; three people.
const BONN_BOXES: &[(&str, &[PixelBox])] = &[
    ("1548339827.91871.png", &[(105, 25, 300, 480)]),
    ("1548339829.25984.png", &[(320, 0, 535, 480)]),
    ("1548339830.26523.png", &[(140, 30, 280, 480), (320, 0, 600, 480), (520, 25, 640, 480)]),
];
/// Share of the masked pixels inside the boxes: measured 0.970, 1.000, 0.997 (the misses: a
/// patch on the cart beside the walker, a wall marker beside a head).
const MIN_MASK_IN_BOXES: f64 = 0.93;
/// Share of the pixels outside the boxes that are masked: measured 0.0056, 0, 0.0049.
const MAX_MASKED_OUTSIDE: f64 = 0.02;
/// Share of each box masked (a person fills its box only partly): measured 0.44 to 0.81.
const MIN_BOX_FILL: f64 = 0.3;

#[test]
fn bonn_crowd_people_are_masked_inside_their_boxes() {
    let Some(slice) = rodyn_testdata::bonn_slice() else { return };
    let seg = Segmenter::new(&SegmentConfig::default()).unwrap();
    for (name, boxes) in BONN_BOXES {
        let img = rgb_image(&slice.join("rgb").join(name));
        let mask = seg.mask(&img).unwrap();
        let in_box = |x: usize, y: usize| boxes.iter().any(|&(x0, y0, x1, y1)| x >= x0 && x < x1 && y >= y0 && y < y1);
        let (mut masked, mut masked_in, mut outside, mut masked_out) = (0usize, 0usize, 0usize, 0usize);
        for y in 0..img.height() {
            for x in 0..img.width() {
                let (m, b) = (mask[(x, y)], in_box(x, y));
                masked += m as usize;
                masked_in += (m && b) as usize;
                outside += !b as usize;
                masked_out += (m && !b) as usize;
            }
        }
        let inside = masked_in as f64 / masked.max(1) as f64;
        let stray = masked_out as f64 / outside.max(1) as f64;
        let fills: Vec<f64> = boxes
            .iter()
            .map(|&(x0, y0, x1, y1)| {
                let n = (y0..y1).flat_map(|y| (x0..x1).map(move |x| (x, y))).filter(|&(x, y)| mask[(x, y)]).count();
                n as f64 / ((x1 - x0) * (y1 - y0)) as f64
            })
            .collect();
        eprintln!(
            "{name}: {inside:.3} of the mask inside the boxes, {stray:.4} of the rest masked, box fill {fills:.2?}"
        );
        assert!(inside >= MIN_MASK_IN_BOXES, "{name}: {inside:.3} inside");
        assert!(stray <= MAX_MASKED_OUTSIDE, "{name}: {stray:.4} outside");
        assert!(fills.iter().all(|&f| f >= MIN_BOX_FILL), "{name}: box fill {fills:?}");
    }
}
