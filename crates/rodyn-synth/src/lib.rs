//! Synthetic dynamic RGB-D scenes with complete ground truth.
//!
//! No real dynamic sequence with ground truth for the moving parts is at hand offline, so rodyn
//! makes its own: a furnished, procedurally textured room ([`room`]) in which articulated people
//! walk, sit and push boxes and a balloon bounces ([`actors`]), seen by a hand-held 30 Hz camera
//! ([`motion`]) with TUM freiburg3 intrinsics and a Kinect-like sensor model ([`sensor`]).
//! Rendering is exact ray casting of analytic primitives ([`prim`]), parallel over rows.
//!
//! [`generate`] writes a TUM-layout sequence that `rodyn_io::Sequence` reads unchanged, plus
//! `gt/`: per-frame label masks (one label per moving object), the static scene as a mesh and as
//! dense points (PLY), the object names and the resolved settings. [`composite`] inserts the
//! moving objects into a real static sequence instead, z-tested against its depth.
//!
//! ```no_run
//! use rodyn_synth::{generate, Preset, SynthConfig};
//! let cfg = SynthConfig { frames: 60, ..SynthConfig::new(Preset::WalkingXyz) };
//! let summary = generate(&cfg, std::path::Path::new("walking_xyz"), true, &mut |_, _| {})?;
//! println!("{:.1}% of pixels masked on average", 100.0 * summary.masked_fraction_mean);
//! # Ok::<(), rodyn_synth::SynthError>(())
//! ```

pub mod actors;
mod composite;
mod error;
mod generate;
pub mod mesh;
pub mod motion;
mod preset;
pub mod preview;
pub mod prim;
pub mod render;
pub mod room;
pub mod scene;
pub mod sensor;
pub mod texture;

pub use composite::{composite, CompositeConfig};
pub use error::SynthError;
pub use generate::{generate, Generator, SynthConfig, SynthFrame, SynthSummary, MARKER};
pub use preset::{Preset, PresetScene};
pub use sensor::SensorConfig;
