//! Reading and writing rodyn's data: RGB-D sequences, trajectories, images.
//!
//! - [`Sequence`]: an RGB-D sequence in the TUM RGB-D layout (`rgb.txt`, `depth.txt`,
//!   `groundtruth.txt`, `rgb/`, `depth/`), with colour/depth/pose association by timestamp, or
//!   in Replica's or ScanNet's export layout ([`layouts`], recognised by their files); lazy frame loading ([`Sequence::frame`], [`Sequence::stream`] with read-ahead on a
//!   background thread), so a long sequence is never held in memory.
//! - [`CameraConfig`]: intrinsics, distortion and depth scale, from a preset
//!   ([`CameraPreset`]: fr1, fr2, fr3, bonn) or a TOML file.
//! - [`Trajectory`]: TUM trajectory files (`timestamp tx ty tz qx qy qz qw`, camera-to-world),
//!   read and written at full precision (what evo and the TUM tools read).
//! - [`image_io`]: PNG/JPEG colour, 16-bit PNG depth, 8-bit label masks, PNG writers.
//! - [`PlyMesh`]: PLY meshes and point clouds (binary writer; ASCII/binary reader).
//!
//! Every error names the file (and line) and what was expected: see [`IoError`].
//!
//! ```no_run
//! use rodyn_io::{Sequence, SequenceOptions};
//! let seq = Sequence::open("../shared/data/tum_fr1_rpy_250", &SequenceOptions::default())?;
//! for frame in seq.stream(4) {
//!     let frame = frame?;
//!     println!("{} {}x{}", frame.timestamp_s, frame.rgb.width(), frame.rgb.height());
//! }
//! # Ok::<(), rodyn_io::IoError>(())
//! ```

pub mod bag;
mod camera_config;
mod error;
mod fsutil;
pub mod image_io;
pub mod layouts;
mod lists;
pub mod ply;
pub mod register;
mod sequence;
mod trajectory;

pub use bag::BagTopics;
pub use camera_config::{CameraConfig, CameraPreset, CameraSource};
pub use error::IoError;
pub use fsutil::write_atomic;
pub use layouts::Layout;
pub use lists::associate;
pub use ply::PlyMesh;
pub use sequence::{FrameEntry, FrameStream, RgbdFrame, Sequence, SequenceInfo, SequenceOptions};
pub use trajectory::{StampedPose, Trajectory};

/// Result type of this crate.
pub type Result<T, E = IoError> = std::result::Result<T, E>;
