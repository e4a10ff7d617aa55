//! The SLAM core of rodyn: dense neural RGB-D SLAM (Co-SLAM's loop as RoDyn-SLAM runs it).
//!
//! The core sees frames, masks and a camera, never folders: feed [`Frame`]s in order to
//! [`Slam::process`]; read [`Slam::trajectory`], the map ([`Slam::field`]) and the keyframes.
//!
//! # The loop (one call of [`Slam::process`]: the stages in the paper's order)
//! 1. [`preprocess`]: undistort the colour image, resize, crop (SPEC 10); the frame's own
//!    motion mask, if it has one.
//! 2. [`masks::MaskStage`], before tracking (SPEC 6): the segmentation network's part; on
//!    keyframes the flow-warp part against the keyframe window ([`motion`]). Every part's
//!    pixels (dilated) leave everything below.
//! 3. [`tracker::Tracker`]: the last keyframe's Canny edges warped into the frame against its
//!    edge distance transform (SPEC 4), 30 Adam iterations from the previous pose; the mask
//!    stage adds its parts at the edge pose (what stands where keyframes saw through, the last
//!    keyframe's parts carried); then render tracking from the edge pose: 20 Adam iterations on
//!    the rendering loss (SPEC 3) of 1024 rays drawn once per frame, the lowest-loss pose kept.
//!    On keyframes the mask stage's depth check runs at the tracked pose.
//! 4. [`mapper::Mapper`]: frame 0 makes the map box ([`scene_box`]), the map and its first
//!    mapping iterations, and defines the world; every 5th frame after it global bundle
//!    adjustment (30 iterations on rays from the keyframe database and the current frame, the
//!    map and the keyframe poses but the first optimised jointly); then the frame becomes a
//!    keyframe.
//! 5. Every frame's pose is stored relative to its keyframe, so bundle adjustment carries it.
//!
//! The loop is causal: a frame's pose and mask use only the frames up to it.
//!
//! [`extract_mesh`] turns the map into a coloured triangle mesh where the keyframes saw it.
//!
//! Poses are `world_from_cam` (camera to world); see [`pose`] for how they are optimised.
//! Every random choice comes from the config's seed ([`rng`]): the same config, seed and thread
//! count give the same trajectory, bit for bit.

pub mod align;
pub mod config;
pub mod edge;
mod error;
pub mod keyframes;
pub mod mapper;
pub mod masks;
pub mod mesh;
pub mod motion;
pub mod pose;
pub mod preprocess;
pub mod rng;
pub mod scene_box;
pub mod seen;
mod slam;
mod state;
pub mod tracker;

pub use config::{Preset, SlamConfig};
pub use error::SlamError;
pub use keyframes::{Keyframe, KeyframeDb};
pub use mapper::MapReport;
pub use masks::{MaskPart, MaskParts, MaskReport};
pub use mesh::{extract_mesh, Mesh, Views};
pub use preprocess::{Frame, Prepared, Preprocessor};
pub use slam::{FrameReport, Slam, MIN_USABLE_PIXELS};
pub use tracker::{TrackFailure, TrackReport};
