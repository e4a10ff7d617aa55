//! Semantic mask (SPEC section 6): a person-segmentation network run on the CPU.
//!
//! [`Segmenter`] turns an RGB frame into a per-pixel probability of belonging to a movable class
//! ([`Segmenter::probability`], at the frame's size) or a mask ([`Segmenter::mask`], probability
//! `> threshold`). The network runs in this crate's own small ONNX interpreter (`graph`,
//! `kernels`: convolutions of any stride/group/dilation with a fast 1x1 path, transposed
//! convolution, bilinear resize, the MobileNet activations, broadcasting arithmetic, global
//! pooling, softmax; each fast kernel beside a plain twin). It was chosen over `tract` because
//! it builds in seconds instead of minutes and runs the default model faster; the measurements
//! are in `SEGMENT.md` next to this crate's `Cargo.toml`.
//!
//! # Models ([`SegModel`])
//! * `selfie_general` (default): MediaPipe Selfie Segmentation, general model, 256x256 input,
//!   converted from the `mediapipe==0.10.21` PyPI wheel (Apache-2.0) by
//!   `models/tflite_to_onnx.py` and embedded in the library. Although made for selfies, it
//!   segments every person in view, whole bodies included (the people walking through the
//!   BONN crowd frames and the synthetic walking scenes), better than the landscape variant and
//!   than MediaPipe's pose model (one person); figures in `SEGMENT.md`.
//! * `selfie_landscape`: the 144x256 variant (fewer FLOPs, cuts people near the frame edges).
//! * `onnx`: any ONNX file with one float input `[1, 3, H, W]` and one per-pixel score output
//!   `[1, C, h, w]`, the movable classes named by their channel ids in
//!   [`OnnxModel::dynamic_classes`] (e.g. 15 = person in the 21 Pascal VOC classes of a
//!   DeepLab export), its input normalisation and score kind in [`OnnxModel`].
//!
//! # Pre- and post-processing
//! As MediaPipe's selfie graph does it, so the probabilities match its own runtime (max
//! difference about 1e-4, see `SEGMENT.md`): the frame is resampled to the network's input by
//! bilinear interpolation without antialiasing at `x_in = x_net * W / w_net` (OpenCV
//! `warpAffine` with 1/32-pixel taps, 8-bit rounding, zero border), scaled to `[0, 1]`, then
//! `(v - mean) / std` per channel; the score map is turned into a probability (sigmoid or
//! softmax for logits, summed over the dynamic classes) and resized to the frame by bilinear
//! interpolation with half-pixel centres (OpenCV `resize`).
//!
//! ```
//! use rodyn_geom::Image;
//! use rodyn_vision::{SegmentConfig, Segmenter};
//! let seg = Segmenter::new(&SegmentConfig::default()).unwrap();
//! let frame = Image::filled(64, 48, [200u8, 200, 200]); // an empty grey wall
//! let p = seg.probability(&frame).unwrap();
//! assert_eq!((p.width(), p.height()), (64, 48));
//! assert!(p.data().iter().all(|&v| v < 0.5));
//! ```

mod graph;
mod kernels;
mod onnx;

pub use graph::{Kernels, Network, SUPPORTED_OPS};
pub use kernels::Tensor;

use crate::error::{check_config, Result, VisionError};
use crate::imgproc::image_from;
use crate::Mask;
use kernels::{resize, softmax_channels, CoordinateMode, ResizeMode};
use rodyn_geom::{Image, Rgb8};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The default model's ONNX bytes (MediaPipe selfie segmentation, general; see `models/`).
pub const SELFIE_GENERAL_ONNX: &[u8] = include_bytes!("../../models/selfie_segmentation.onnx");
/// The landscape model's ONNX bytes.
pub const SELFIE_LANDSCAPE_ONNX: &[u8] = include_bytes!("../../models/selfie_segmentation_landscape.onnx");

/// Segmentation settings (nested in the SLAM config as `[mask.segment]` or similar).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SegmentConfig {
    /// Which network. Default `selfie_general` (embedded; see the module docs for why).
    pub model: SegModel,
    /// A pixel is moving when its probability is above this (in `[0, 1]`). Default 0.5, the
    /// midpoint of the sigmoid the selfie models end in (docs/DECISIONS.md: 0.3 lost).
    pub threshold: f32,
}

impl Default for SegmentConfig {
    fn default() -> Self {
        Self { model: SegModel::SelfieGeneral, threshold: 0.5 }
    }
}

/// The network to run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum SegModel {
    /// MediaPipe Selfie Segmentation, general model (256x256), embedded. In TOML:
    /// `model = "selfie_general"`.
    #[default]
    SelfieGeneral,
    /// MediaPipe Selfie Segmentation, landscape model (144x256), embedded.
    SelfieLandscape,
    /// An ONNX file. In TOML: a `[...model.onnx]` table with the fields of [`OnnxModel`].
    Onnx(OnnxModel),
}

/// Order of the colour channels in the network's input tensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ChannelOrder {
    /// Red, green, blue (MediaPipe, torchvision).
    #[default]
    Rgb,
    /// Blue, green, red (models trained on OpenCV-loaded images).
    Bgr,
}

/// What the network's output channels hold.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ScoreKind {
    /// Unnormalised scores: one channel goes through a sigmoid, several through a softmax
    /// across channels (DeepLab-style exports).
    #[default]
    Logits,
    /// Probabilities already (a network that ends in a sigmoid or softmax).
    Probability,
}

/// A user-supplied ONNX segmentation network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OnnxModel {
    /// The `.onnx` file (relative paths resolve from the working directory).
    pub path: PathBuf,
    /// Subtracted from each channel after scaling pixels to `[0, 1]`, in input-tensor channel
    /// order. Default `[0, 0, 0]`; ImageNet-trained models use `[0.485, 0.456, 0.406]`.
    #[serde(default = "zero3")]
    pub mean: [f32; 3],
    /// Divides each channel after the mean. Default `[1, 1, 1]`; ImageNet: `[0.229, 0.224, 0.225]`.
    #[serde(default = "one3")]
    pub std: [f32; 3],
    /// Channel order of the input tensor. Default `rgb`.
    #[serde(default)]
    pub channel_order: ChannelOrder,
    /// What the output channels hold. Default `logits`.
    #[serde(default)]
    pub scores: ScoreKind,
    /// Output channels of the movable classes; their probabilities are summed. A one-channel
    /// model uses `[0]`.
    pub dynamic_classes: Vec<usize>,
}

fn zero3() -> [f32; 3] {
    [0.0; 3]
}

fn one3() -> [f32; 3] {
    [1.0; 3]
}

/// A loaded segmentation network with its pre- and post-processing.
#[derive(Debug, Clone)]
pub struct Segmenter {
    net: Network,
    mean: [f32; 3],
    std: [f32; 3],
    order: ChannelOrder,
    scores: ScoreKind,
    dynamic: Vec<usize>,
    threshold: f32,
}

impl Segmenter {
    /// Loads (and for `onnx`, reads) the configured network. Fails on a bad config value, a
    /// missing or corrupt model file (naming it), an operator outside [`SUPPORTED_OPS`], or a
    /// model whose input is not a fixed `[1, 3, H, W]`.
    pub fn new(cfg: &SegmentConfig) -> Result<Self> {
        check_config(
            "threshold",
            cfg.threshold as f64,
            "a probability in [0, 1]",
            (0.0..=1.0).contains(&cfg.threshold),
        )?;
        let builtin = |bytes: &[u8], name: &str| -> Result<Self> {
            Ok(Self {
                net: Network::from_bytes(bytes, Path::new(name))?,
                mean: [0.0; 3],
                std: [1.0; 3],
                order: ChannelOrder::Rgb,
                scores: ScoreKind::Probability,
                dynamic: vec![0],
                threshold: cfg.threshold,
            })
        };
        let seg = match &cfg.model {
            SegModel::SelfieGeneral => builtin(SELFIE_GENERAL_ONNX, "<built-in selfie_segmentation.onnx>")?,
            SegModel::SelfieLandscape => {
                builtin(SELFIE_LANDSCAPE_ONNX, "<built-in selfie_segmentation_landscape.onnx>")?
            }
            SegModel::Onnx(m) => {
                for (&mu, &sd) in m.mean.iter().zip(&m.std) {
                    check_config("mean", mu as f64, "finite channel means", true)?;
                    check_config("std", sd as f64, "finite, non-zero channel deviations", sd != 0.0)?;
                }
                let net = Network::from_file(&m.path)?;
                Self {
                    net,
                    mean: m.mean,
                    std: m.std,
                    order: m.channel_order,
                    scores: m.scores,
                    dynamic: m.dynamic_classes.clone(),
                    threshold: cfg.threshold,
                }
            }
        };
        seg.check_model()?;
        Ok(seg)
    }

    /// Wraps an already compiled network (tests, benches, tools).
    pub fn from_network(net: Network, scores: ScoreKind, dynamic_classes: Vec<usize>, threshold: f32) -> Result<Self> {
        check_config("threshold", threshold as f64, "a probability in [0, 1]", (0.0..=1.0).contains(&threshold))?;
        let seg = Self {
            net,
            mean: [0.0; 3],
            std: [1.0; 3],
            order: ChannelOrder::Rgb,
            scores,
            dynamic: dynamic_classes,
            threshold,
        };
        seg.check_model()?;
        Ok(seg)
    }

    fn check_model(&self) -> Result<()> {
        let bad = |reason: String| VisionError::BadModel { path: PathBuf::from(&self.net.name), reason };
        let (c, _, _) = self.net.input_shape();
        if c != 3 {
            return Err(bad(format!("input has {c} channels; an RGB input [1, 3, H, W] was expected")));
        }
        let (oc, _, _) = self.net.output_shape();
        if self.dynamic.is_empty() {
            return Err(bad("dynamic_classes is empty: name the output channels of the movable classes".into()));
        }
        if let Some(&id) = self.dynamic.iter().find(|&&id| id >= oc) {
            return Err(bad(format!("dynamic class {id}, but the output has {oc} channels (ids 0..{oc})")));
        }
        Ok(())
    }

    /// The compiled network.
    pub fn network(&self) -> &Network {
        &self.net
    }

    /// The network's input size `(width, height)`.
    pub fn input_size(&self) -> (usize, usize) {
        let (_, h, w) = self.net.input_shape();
        (w, h)
    }

    /// The model's name (file path or built-in name) for logs.
    pub fn model_name(&self) -> &str {
        &self.net.name
    }

    /// The probability threshold of [`Self::mask`].
    pub fn threshold(&self) -> f32 {
        self.threshold
    }

    /// Per-pixel probability of a movable class, at the image's size.
    pub fn probability(&self, img: &Image<Rgb8>) -> Result<Image<f32>> {
        self.probability_with(img, Kernels::Fast)
    }

    /// [`Self::probability`] with a choice of kernels (the plain twins for tests).
    pub fn probability_with(&self, img: &Image<Rgb8>, kernels: Kernels) -> Result<Image<f32>> {
        let (w, h) = (img.width(), img.height());
        if w == 0 || h == 0 {
            return Err(VisionError::ImageTooSmall {
                what: "segmentation input",
                width: w,
                height: h,
                min_width: 1,
                min_height: 1,
            });
        }
        let input = self.input_tensor(img);
        let scores = self.net.run(input, kernels)?;
        let prob = self.scores_to_probability(&scores);
        let full = resize(&prob, h, w, ResizeMode::Linear, CoordinateMode::HalfPixel);
        Ok(image_from(w, h, full.data))
    }

    /// The mask `probability > threshold`, at the image's size.
    pub fn mask(&self, img: &Image<Rgb8>) -> Result<Mask> {
        let p = self.probability(img)?;
        let t = self.threshold;
        Ok(image_from(p.width(), p.height(), p.data().iter().map(|&v| v > t).collect()))
    }

    /// The network input for `img`: see the module docs (MediaPipe's resampling).
    pub fn input_tensor(&self, img: &Image<Rgb8>) -> Tensor {
        let (_, nh, nw) = self.net.input_shape();
        let rgb = resample_like_mediapipe(img, nw, nh);
        let plane = nw * nh;
        let mut t = Tensor::zeros(3, nh, nw);
        for (ci, (&mu, &sd)) in self.mean.iter().zip(&self.std).enumerate() {
            let src = match self.order {
                ChannelOrder::Rgb => ci,
                ChannelOrder::Bgr => 2 - ci,
            };
            let (scale, offset) = (1.0 / (255.0 * sd), -mu / sd);
            for (d, p) in t.data[ci * plane..(ci + 1) * plane].iter_mut().zip(&rgb) {
                *d = p[src] as f32 * scale + offset;
            }
        }
        t
    }

    fn scores_to_probability(&self, s: &Tensor) -> Tensor {
        let n = s.h * s.w;
        let probs = match (self.scores, s.c) {
            (ScoreKind::Logits, 1) => {
                let mut p = s.clone();
                kernels::Activation::Sigmoid.apply_slice(&mut p.data);
                p
            }
            (ScoreKind::Logits, _) => softmax_channels(s),
            (ScoreKind::Probability, _) => s.clone(),
        };
        let mut out = Tensor::zeros(1, s.h, s.w);
        for &c in &self.dynamic {
            for (o, &v) in out.data.iter_mut().zip(&probs.data[c * n..(c + 1) * n]) {
                *o += v;
            }
        }
        out.data.iter_mut().for_each(|v| *v = v.clamp(0.0, 1.0));
        out
    }
}

/// Bilinear resampling to `nw x nh` as MediaPipe's `ImageToTensorCalculator` does on the CPU
/// (OpenCV `warpAffine`, `INTER_LINEAR`, `BORDER_CONSTANT` 0): source `x_in = x_out * W / nw`
/// rounded to 1/32 pixel, tap weights in 1/32, the weighted sum rounded to 8 bits; taps outside
/// the image read 0.
pub fn resample_like_mediapipe(img: &Image<Rgb8>, nw: usize, nh: usize) -> Vec<Rgb8> {
    let (w, h) = (img.width(), img.height());
    // (index, weight in 1/32) of the two taps per output coordinate; weight 0 for outside.
    let taps = |n_in: usize, n_out: usize| -> Vec<[(usize, u32); 2]> {
        (0..n_out)
            .map(|d| {
                let q = (d as f64 * n_in as f64 / n_out as f64 * 32.0).round() as i64;
                let (i0, f) = (q >> 5, (q & 31) as u32);
                let tap = |i: i64, wgt: u32| {
                    if i >= 0 && (i as usize) < n_in {
                        (i as usize, wgt)
                    } else {
                        (0, 0)
                    }
                };
                [tap(i0, 32 - f), tap(i0 + 1, f)]
            })
            .collect()
    };
    let xs = taps(w, nw);
    let ys = taps(h, nh);
    let src = img.data();
    let mut out = Vec::with_capacity(nw * nh);
    for ty in &ys {
        for tx in &xs {
            let mut acc = [0u32; 3];
            for &(yi, wy) in ty {
                for &(xi, wx) in tx {
                    let wgt = wy * wx;
                    let p = src[yi * w + xi];
                    for c in 0..3 {
                        acc[c] += wgt * p[c] as u32;
                    }
                }
            }
            out.push(acc.map(|a| ((a + 512) >> 10).min(255) as u8));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::onnx::tests::{model, node, tensor_f32, tensor_i64, value_info};
    use super::*;

    /// `bytes` as `name` in a fresh folder of its own, removed when the returned guard drops.
    fn write_temp(name: &str, bytes: &[u8]) -> (rodyn_testdata::TestDir, PathBuf) {
        let dir = rodyn_testdata::TestDir::new(&format!("segment-{name}"));
        let p = dir.join(name);
        std::fs::write(&p, bytes).unwrap();
        (dir, p)
    }

    /// A 3-class "network": a 1x1 conv whose class 2 score is the red channel minus blue,
    /// upsampled 2x by Resize, softmax. Checks the generic path end to end.
    fn three_class_model() -> Vec<u8> {
        // Scores: class 0 = 0, class 1 = 0, class 2 = 10 * (r - b).
        let w = tensor_f32("w", &[3, 3, 1, 1], &[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 10.0, 0.0, -10.0]);
        let b = tensor_f32("b", &[3], &[0.0, 0.0, 0.0]);
        let sizes = tensor_i64("sizes", &[1, 3, 16, 16]);
        let conv = node("Conv", &["image", "w", "b"], &["s"], &[("kernel_shape", &[1, 1])], &[]);
        let mut up = node("Resize", &["s", "", "", "sizes"], &["scores"], &[], &[]);
        // mode = "linear"
        let mut a = super::onnx::tests::Writer::default();
        a.str(1, "mode").bytes(4, b"linear").int(20, 3);
        up.msg(5, &a);
        model(&[conv, up], &[w, b, sizes], value_info("image", &[1, 3, 8, 8]), value_info("scores", &[1, 3, 16, 16]))
    }

    #[test]
    fn a_generic_onnx_model_runs_with_its_dynamic_classes() {
        let (_dir, path) = write_temp("three_class.onnx", &three_class_model());
        let cfg = SegmentConfig {
            model: SegModel::Onnx(OnnxModel {
                path: path.clone(),
                mean: [0.0; 3],
                std: [1.0; 3],
                channel_order: ChannelOrder::Rgb,
                scores: ScoreKind::Logits,
                dynamic_classes: vec![2],
            }),
            threshold: 0.5,
        };
        let seg = Segmenter::new(&cfg).unwrap();
        assert_eq!(seg.input_size(), (8, 8));
        // Left half red (class 2 wins), right half blue (class 2 loses).
        let img = Image::from_fn(40, 30, |x, _| if x < 20 { [250u8, 0, 0] } else { [0, 0, 250] });
        let m = seg.mask(&img).unwrap();
        assert_eq!((m.width(), m.height()), (40, 30));
        assert!(m[(2, 15)] && m[(15, 3)] && !m[(25, 15)] && !m[(38, 29)]);
        // BGR order swaps the classes' roles.
        let mut bgr = cfg.clone();
        if let SegModel::Onnx(o) = &mut bgr.model {
            o.channel_order = ChannelOrder::Bgr;
        }
        let m = Segmenter::new(&bgr).unwrap().mask(&img).unwrap();
        assert!(!m[(2, 15)] && m[(38, 29)]);
        // A class id past the output's channels is an error naming the file.
        let mut wrong = cfg.clone();
        if let SegModel::Onnx(o) = &mut wrong.model {
            o.dynamic_classes = vec![3];
        }
        let e = Segmenter::new(&wrong).unwrap_err().to_string();
        assert!(e.contains("three_class.onnx") && e.contains("dynamic class 3") && e.contains("3 channels"), "{e}");
    }

    #[test]
    fn missing_corrupt_and_unsupported_models_are_clear_errors() {
        let onnx = |path: PathBuf| SegmentConfig {
            model: SegModel::Onnx(OnnxModel {
                path,
                mean: [0.0; 3],
                std: [1.0; 3],
                channel_order: ChannelOrder::Rgb,
                scores: ScoreKind::Logits,
                dynamic_classes: vec![0],
            }),
            threshold: 0.5,
        };
        let missing = std::env::temp_dir().join("rodyn_no_such_model.onnx");
        let e = Segmenter::new(&onnx(missing)).unwrap_err().to_string();
        assert!(e.contains("rodyn_no_such_model.onnx"), "{e}");

        let (_junk_dir, junk) = write_temp("junk.onnx", b"this is not a protobuf \xff\xff\xff\xff");
        let e = Segmenter::new(&onnx(junk)).unwrap_err().to_string();
        assert!(e.contains("junk.onnx") && e.contains("not ONNX"), "{e}");

        let (_truncated_dir, truncated) =
            write_temp("truncated.onnx", &SELFIE_GENERAL_ONNX[..SELFIE_GENERAL_ONNX.len() / 2]);
        let e = Segmenter::new(&onnx(truncated)).unwrap_err().to_string();
        assert!(e.contains("truncated.onnx"), "{e}");

        let lstm = model(
            &[node("LSTM", &["image"], &["y"], &[], &[])],
            &[],
            value_info("image", &[1, 3, 8, 8]),
            value_info("y", &[1, 1, 8, 8]),
        );
        let e = Segmenter::new(&onnx(write_temp("lstm.onnx", &lstm).1)).unwrap_err().to_string();
        assert!(e.contains("lstm.onnx") && e.contains("operator LSTM is not supported"), "{e}");

        let dynamic = model(
            &[node("Relu", &["image"], &["y"], &[], &[])],
            &[],
            value_info("image", &[1, 3, 0, 0]),
            value_info("y", &[1, 3, 8, 8]),
        );
        let e = Segmenter::new(&onnx(write_temp("dyn.onnx", &dynamic).1)).unwrap_err().to_string();
        assert!(e.contains("dyn.onnx") && e.contains("fixed [1, C, H, W]"), "{e}");

        // Sizes a crafted model claims are refused before anything is allocated: a Resize to
        // 1e9 x 1e9, an input of 100000 x 100000, a stride of 2^40, a group the input cannot hold.
        let huge = tensor_i64("sizes", &[1, 3, 1_000_000_000, 1_000_000_000]);
        let up = node("Resize", &["image", "", "", "sizes"], &["y"], &[], &[]);
        let resize = model(&[up], &[huge], value_info("image", &[1, 3, 8, 8]), value_info("y", &[1, 3, 8, 8]));
        let e = Segmenter::new(&onnx(write_temp("huge_resize.onnx", &resize).1)).unwrap_err().to_string();
        assert!(e.contains("huge_resize.onnx") && e.contains("larger than rodyn runs"), "{e}");
        let relu = node("Relu", &["image"], &["y"], &[], &[]);
        let big = model(&[relu], &[], value_info("image", &[1, 3, 100_000, 100_000]), value_info("y", &[1, 3, 8, 8]));
        let e = Segmenter::new(&onnx(write_temp("big_input.onnx", &big).1)).unwrap_err().to_string();
        assert!(e.contains("big_input.onnx") && e.contains("at most 16384 per side"), "{e}");
        let kernel: (&str, &[i64]) = ("kernel_shape", &[1, 1]);
        let stride: (&str, &[i64]) = ("strides", &[1 << 40, 1]);
        for (name, ints, int) in
            [("strides", vec![kernel, stride], vec![]), ("group", vec![kernel], vec![("group", 1i64 << 40)])]
        {
            let w = tensor_f32("w", &[3, 3, 1, 1], &[0.0; 9]);
            let conv = node("Conv", &["image", "w"], &["y"], &ints, &int);
            let m = model(&[conv], &[w], value_info("image", &[1, 3, 8, 8]), value_info("y", &[1, 3, 8, 8]));
            let file = format!("bad_{name}.onnx");
            let e = Segmenter::new(&onnx(write_temp(&file, &m).1)).unwrap_err().to_string();
            assert!(e.contains(&file) && e.contains(name), "{e}");
        }

        let bad_threshold = SegmentConfig { threshold: f32::NAN, ..SegmentConfig::default() };
        assert!(Segmenter::new(&bad_threshold).unwrap_err().to_string().contains("threshold"));
    }

    #[test]
    fn resampling_is_exact_on_the_vga_grid() {
        // 640 -> 256 is a step of 2.5 px, 480 -> 256 of 1.875 px: both exact in 1/32 pixel,
        // so a linear ramp resamples to the ramp's value at the source coordinate (rounded).
        let img = Image::from_fn(640, 480, |x, y| [(x / 3) as u8, (y / 2) as u8, 7]);
        let out = resample_like_mediapipe(&img, 256, 256);
        // x_out = 10 -> x_in = 25.0 exactly: (25 / 3) = 8.
        assert_eq!(out[10][0], 8);
        // y_out = 3 -> y_in = 5.625, between rows 5 (2) and 6 (3): 2 + 0.625 = 2.625 -> 3.
        assert_eq!(out[3 * 256][1], 3);
        // The last column reads x_in = 637.5, inside the image: no zero border.
        assert_eq!(out[255][2], 7);
        // Upsampling past the last pixel blends with the zero border, as OpenCV does.
        let tiny = Image::filled(2, 2, [100u8, 100, 100]);
        let up = resample_like_mediapipe(&tiny, 4, 4);
        assert_eq!(up[0], [100; 3]);
        assert_eq!(up[3], [50; 3]); // x_in = 1.5: half pixel 1, half the border
    }

    #[test]
    fn the_builtin_models_run_with_fast_and_reference_kernels_alike() {
        for model in [SegModel::SelfieGeneral, SegModel::SelfieLandscape] {
            let seg = Segmenter::new(&SegmentConfig { model, threshold: 0.5 }).unwrap();
            // A bright "figure" on a textured background: any content exercises every op.
            let img = Image::from_fn(96, 72, |x, y| {
                let inside = (30..60).contains(&x) && (10..70).contains(&y);
                let t = ((x * 7 + y * 13) % 40) as u8;
                if inside {
                    [200, 150 + t, 120]
                } else {
                    [60 + t, 70, 80 + t]
                }
            });
            let twin = seg.probability_with(&img, Kernels::Reference).unwrap();
            for kernels in [Kernels::Fast, Kernels::Portable] {
                let fast = seg.probability_with(&img, kernels).unwrap();
                let d = fast.data().iter().zip(twin.data()).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
                // Whole network in f32 (fast) vs per-output f64 sums (twin): ~1e-5 observed.
                assert!(d < 1e-3, "{} {kernels:?}: max difference {d}", seg.model_name());
            }
        }
    }
}
