//! The SLAM core of rodyn: dense neural RGB-D SLAM (Co-SLAM's loop as RoDyn-SLAM runs it).
//!
//! The core sees frames, masks and a camera, never folders: feed [`Frame`]s in order to
//! [`Slam::process`]; read [`Slam::trajectory`], the map ([`Slam::field`]) and the keyframes.
//!
//! # The loop (one call of [`Slam::process`])
//! 1. [`preprocess`]: undistort the colour image, resize, crop (SPEC 10); the motion mask
//!    ([`motion`]: the frame's semantic mask, on keyframes also the flow-warp mask) removes
//!    moving pixels (dilated) from everything below.
//! 2. Frame 0 ([`mapper::first_frame`]): the map box ([`scene_box`]), the map, 2000 mapping
//!    iterations; it becomes keyframe 0 and defines the world.
//! 3. [`edge::edge_track`]: the last keyframe's Canny edges warped into the frame against its
//!    edge distance transform (SPEC 4), 30 Adam iterations from the previous pose; then
//!    [`tracker::render_track`] from the edge pose: 20 Adam iterations on the rendering loss
//!    (SPEC 3) of 1024 rays drawn once per frame; the lowest-loss pose evaluated is kept (for
//!    non-keyframes this keeps the edge pose where its render loss is lower, as the code).
//! 4. Every 5th frame, [`mapper::bundle_adjust`]: 30 iterations on rays from the keyframe
//!    database and the current frame, the map and the keyframe poses (but the first) optimised
//!    jointly, with the smoothness term; then the frame becomes a keyframe.
//! 5. Every frame's pose is stored relative to its keyframe, so bundle adjustment carries it.
//!
//! [`extract_mesh`] turns the map into a coloured triangle mesh where the keyframes saw it.
//!
//! Poses are `world_from_cam` (camera to world); see [`pose`] for how they are optimised.
//! Every random choice comes from the config's seed ([`rng`]): the same config, seed and thread
//! count give the same trajectory, bit for bit.

pub mod config;
pub mod edge;
mod error;
pub mod keyframes;
pub mod mapper;
pub mod mesh;
pub mod motion;
pub mod pose;
pub mod preprocess;
pub mod rng;
pub mod scene_box;
pub mod seen;
mod slam;
pub mod tracker;

pub use config::{Preset, SlamConfig};
pub use error::SlamError;
pub use keyframes::{Keyframe, KeyframeDb};
pub use mesh::{extract_mesh, Mesh, Views};
pub use preprocess::{Frame, Prepared, Preprocessor};
pub use slam::{FrameReport, MaskPart, MaskParts, Slam, MIN_USABLE_PIXELS};
