//! Geometry-only vision for rodyn (issue 10): the building blocks of RoDyn-SLAM's motion masks
//! and edge tracking that need no SLAM loop. Images are `rodyn_geom::Image` (8-bit grey levels
//! or `f32` intensities in `[0, 255]`); masks and edge maps are [`Mask`] (`Image<bool>`).
//! Pixel centres sit at integer coordinates, x right, y down.
//!
//! # Edges and distances (edge-warp tracking, SPEC section 4)
//! [`canny`]: Sobel 3x3, L1 (or L2) magnitude, 4-direction non-maximum suppression, hysteresis
//! with OpenCV's threshold semantics (`> low`, `> high`; TUM 70/90, BONN 100/150).
//! [`DistanceField`]: the exact Euclidean distance transform of an edge map (Felzenszwalb &
//! Huttenlocher), `D(p) = min_{q edge} |p - q|`, with bilinear look-ups returning the value and
//! `dD/du`, `dD/dv` for the tracker's Jacobian:
//! `d residual / d xi = [dD/du, dD/dv] * d pixel / d xi`.
//!
//! # Optical flow and epipolar geometry (flow-warp mask, SPEC section 6)
//! [`dis_flow`]: Dense Inverse Search (Kroeger et al. 2016) with OpenCV-equivalent presets
//! ([`DisPreset`]); [`FlowField`] reads and writes Middlebury `.flo` files.
//! [`estimate_fundamental`]: normalised 8-point + RANSAC/LMedS, giving `F` with
//! `x_b^T F x_a = 0`; [`sampson_distance`]
//! `d = |x_b^T F x_a| / sqrt((F x_a)_1^2 + (F x_a)_2^2 + (F^T x_b)_1^2 + (F^T x_b)_2^2)` (pixels).
//!
//! # Motion-mask pieces
//! [`epipolar_motion_mask`] (one window composed: flow -> F -> Sampson -> threshold),
//! [`sampson_image`] (per-pixel distance of a flow under `F`), [`threshold`] (fixed `e_th` or a
//! percentile, the released code's 85th), [`fuse_windows`] (moving in at least `o_th` of N
//! windows), [`or_masks`], [`dilate`] (square or disk), [`distance_to_mask`], and the
//! depth-consistency check [`depth_consistency`]: with depth `d(x)` and the relative pose, a
//! static pixel's flow is `proj(K, b_from_a * unproj(K, x, d(x))) - x` ([`rigid_flow`]); pixels
//! whose measured flow (or depth in b) disagrees are moving, which catches motion along
//! epipolar lines that the Sampson test cannot see.
//!
//! ```
//! use rodyn_geom::Image;
//! use rodyn_vision::{canny, CannyConfig, DistanceField};
//! // A bright square: its Canny contour, then the distance to it.
//! let img = Image::from_fn(32, 32, |x, y| if (8..24).contains(&x) && (8..24).contains(&y) { 200u8 } else { 20 });
//! let edges = canny(&img, &CannyConfig::tum()).unwrap();
//! let field = DistanceField::new(&edges);
//! // Edges sit on the left/upper pixel of each step: columns 7 and 23, rows 7 and 23.
//! assert!(edges[(7, 16)] && edges[(23, 16)] && !edges[(8, 16)]);
//! let s = field.sample(16.0, 16.0).unwrap();
//! assert_eq!(s.value, 7.0);
//! ```
//!
//! # Semantic mask (SPEC section 6)
//! [`Segmenter`]: a person-segmentation network (default MediaPipe Selfie Segmentation,
//! embedded; or any ONNX file with per-pixel class scores, the movable classes in
//! [`SegmentConfig`]) run by the crate's own small ONNX interpreter, giving a per-pixel
//! probability or mask at the frame's size. See [`segment`].
//!
//! Every fast kernel has a plain twin that the tests compare it with: [`canny_reference`],
//! [`distance_transform_reference`], [`dilate_reference`], inside the DIS module the patch
//! sampler, inverse search, densification and SOR sweeps, and inside [`segment`] every network
//! kernel (convolutions, transposed convolution, resize). All randomness is seeded; the
//! results do not depend on the thread count.
mod canny;
mod carry;
mod dis;
mod edt;
mod error;
mod flow;
mod fundamental;
mod imgproc;
mod mask;
pub mod pattern;
mod rng;
pub mod segment;

pub use canny::{canny, canny_reference, set_pixels, CannyConfig, GradientNorm};
pub use carry::{carry_mask, CarryConfig};
pub use edt::{
    distance_transform, distance_transform_reference, squared_distance_transform, truncated_distance_transform,
    DistanceField, DistanceSample, MAX_TRUNCATED_PX,
};
pub use error::{Result, VisionError};
pub use imgproc::{
    downsample2, gaussian_blur, gray_to_f32, luma, resize_bilinear, resize_bilinear_rgb, resize_nearest, rgb_to_gray,
};

/// A binary image (edge map, motion mask): `true` = set (edge, moving).
pub type Mask = rodyn_geom::Image<bool>;
pub use dis::{dis_flow, dis_flow_gray, DisConfig, DisPreset, RefinementConfig};
pub use flow::{FlowField, FLO_MAGIC};
pub use fundamental::{
    eight_point, estimate_fundamental, fundamental_from_pose, sampson_distance, Correspondence, FundamentalConfig,
    FundamentalEstimate, RobustMethod, MIN_CORRESPONDENCES,
};
pub use mask::{
    depth_consistency, dilate, dilate_reference, distance_to_mask, epipolar_motion_mask, flow_correspondences,
    fuse_windows, or_masks, percentile, rigid_flow, sampson_image, threshold, trim_mask_by_depth,
    trim_mask_by_depth_reference, DepthCheck, DepthCheckConfig, EpipolarMask, EpipolarMaskConfig, RigidFlow,
    Structuring, ThresholdRule,
};
pub use segment::{ChannelOrder, OnnxModel, ScoreKind, SegModel, SegmentConfig, Segmenter};
