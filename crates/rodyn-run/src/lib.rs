//! A rodyn run's files, for the `rodyn` program and for programs that embed rodyn: what a run
//! writes into its folder ([`outputs`]), the map folder and reading it back ([`map_file`]),
//! motion-mask scores against ground truth ([`mask_score`]), views rendered from a saved map
//! ([`render`]), plots and the mesh preview, and the self-contained HTML report ([`report`]).
//!
//! Errors are `anyhow` reports: they are shown to a person (naming the file and what is wrong),
//! never matched on.

pub mod map_file;
pub mod mask_score;
pub mod mesh_preview;
pub mod outputs;
pub mod plot;
pub mod render;
pub mod report;
