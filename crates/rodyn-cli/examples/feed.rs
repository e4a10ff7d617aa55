//! Feeding `Slam::process` from your own source: the library without the `rodyn` CLI.
//!
//! `cargo run --release -p rodyn-cli --example feed -- SEQ [FRAMES]`
//!
//! A SLAM run is a [`Slam`] made from a config and the camera, and one [`Slam::process`] call
//! per frame, in order: each call returns that frame's pose (and what each stage did) before
//! the next frame is needed, so any source that yields colour + depth (metres, registered to
//! the colour image) with a timestamp can drive it: a camera SDK's callback, a ROS subscriber,
//! a network stream. Here the source is a sequence folder read with `rodyn_io`; replace
//! `next_frame` with yours. Per frame it prints the pose and the latency (frame in to pose out).
use anyhow::{Context, Result};
use rodyn_io::{Sequence, SequenceOptions};
use rodyn_slam::{Frame, Preset, Slam, SlamConfig};
use std::time::Instant;

fn main() -> Result<()> {
    let mut args = std::env::args().skip(1);
    let dir = args.next().context("usage: feed SEQ [FRAMES]")?;
    let seq = Sequence::open(&dir, &SequenceOptions::default())?;
    let frames: usize = args.next().map_or(Ok(seq.len()), |n| n.parse()).context("FRAMES: a number")?;
    // The fast profile of the TUM preset; `SlamConfig::resolve` takes a TOML overlay too.
    let cfg = SlamConfig::resolve(Preset::Tum, true, None)?;
    let mut slam = Slam::new(cfg, *seq.camera())?;
    let mut next_frame = {
        let mut i = 0;
        move || -> Result<Option<Frame>> {
            if i >= frames.min(seq.len()) {
                return Ok(None);
            }
            let f = seq.frame(i)?;
            i += 1;
            Ok(Some(Frame { timestamp_s: f.timestamp_s, rgb: f.rgb, depth_m: f.depth_m, motion_mask: None }))
        }
    };
    while let Some(frame) = next_frame()? {
        let arrived = Instant::now();
        let report = slam.process(&frame)?;
        let [tx, ty, tz, ..] = report.world_from_cam.to_tum();
        println!(
            "{:.6} pose t = ({tx:.3}, {ty:.3}, {tz:.3}) m{}, latency {:.0} ms, moving {:.1}%",
            report.timestamp_s,
            if report.keyframe { ", keyframe" } else { "" },
            arrived.elapsed().as_secs_f64() * 1e3,
            100.0 * report.mask.moving_fraction
        );
    }
    // Bundle adjustment moved the keyframes after their frames were processed: the final
    // estimate of every pose.
    println!("{} poses; the map: {:?}", slam.trajectory().len(), slam.field().map(|f| f.bound()));
    Ok(())
}
