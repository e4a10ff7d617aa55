//! Diagnostic: edge-warp tracking on its own, against ground-truth keyframe poses.
//!
//! `cargo run --release -p rodyn-cli --example edge_oracle -- SEQ A B [MASKS [CONFIG]]`
//!
//! For every frame in A..B of a TUM-layout sequence with ground truth, the keyframe is the
//! frame the loop would have used (the last multiple of the TUM preset's `keyframe_every`
//! before it), placed at its ground-truth pose; edge tracking (the TUM preset's settings) runs
//! from the frame's own ground-truth pose and from the previous frame's, and the error of the
//! pose it keeps is printed, then medians and maxima. With MASKS (a `rodyn run` OUT/masks
//! folder; `-`: none) the frames carry that run's final motion masks (the loop's keyframe has
//! its final mask too; a tracked frame's edges in the loop see only the parts made before edge
//! tracking: the network's, and on keyframes the flow part); CONFIG is a
//! TOML applied on top of the TUM preset (as `rodyn run --config`). What it separates: the edge
//! loss's own error and basin (this) from what the loop adds (keyframe poses moved by bundle
//! adjustment, render tracking, the previous frame's error in the start pose).
//!
//! On the TUM fr1/rpy slice (frames 1..250) from the previous frame's ground truth: median
//! 0.27 cm / 0.35 deg, max 1.95 cm / 1.40 deg; with the default run's masks (seed 0) the max is
//! 7.04 deg (frames 54-55, where false masks leave 1.4-2.3k of ~14k edge points); measured
//! when OUT/masks held the dilated mask, so that the oracle dilated it twice (since
//! 2026-12-17 OUT/masks is the undilated estimate and the oracle dilates it once, as the loop).
use anyhow::{bail, Context, Result};
use rodyn_geom::{Image, Se3};
use rodyn_io::{image_io::read_gray8, Sequence, SequenceOptions};
use rodyn_slam::edge::{edge_track, keyframe_edges, EdgeTarget};
use rodyn_slam::{Frame, Prepared, Preprocessor, Preset, SlamConfig};
use std::path::PathBuf;

/// Translation (cm) and rotation (deg) between `a` and `b` ([`Se3::distance_to`]).
fn error(a: &Se3, b: &Se3) -> (f64, f64) {
    let (t, r) = a.distance_to(b);
    (t * 100.0, r.to_degrees())
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

fn main() -> std::process::ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match run(&args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("edge_oracle: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// The diagnostic on the command line's arguments `args` (without the program name).
fn run(args: &[String]) -> Result<()> {
    if !(3..=5).contains(&args.len()) {
        bail!(
            "usage: edge_oracle SEQ A B [MASKS [CONFIG]]  (frames A..B, A >= 1; MASKS: a rodyn run's OUT/masks or -)"
        );
    }
    let seq = Sequence::open(&args[0], &SequenceOptions::default())?;
    let a: usize = args[1].parse().with_context(|| format!("A: {:?} is not a frame index", args[1]))?;
    let b: usize = args[2].parse().with_context(|| format!("B: {:?} is not a frame index", args[2]))?;
    let b = b.min(seq.len());
    if a == 0 || a >= b {
        bail!("frames {a}..{b}: need 1 <= A < B <= {} (frame 0 has no keyframe before it)", seq.len());
    }
    let masks = args.get(3).filter(|m| m.as_str() != "-").map(PathBuf::from);
    let user = match args.get(4) {
        Some(p) => Some((std::fs::read_to_string(p).with_context(|| format!("reading CONFIG {p}"))?, p.as_str())),
        None => None,
    };
    let cfg = SlamConfig::resolve(Preset::Tum, false, user.as_ref().map(|(t, p)| (t.as_str(), *p)))?;
    let every = cfg.mapping.keyframe_every;
    let pre = Preprocessor::new(&cfg, seq.camera())?;
    let gt = |i: usize| -> Result<Se3> {
        seq.entries()[i].world_from_cam_gt.with_context(|| format!("frame {i} has no ground-truth pose"))
    };
    let prepare = |i: usize| -> Result<Prepared> {
        let rec = seq.frame(i)?;
        let motion_mask = match &masks {
            Some(dir) => {
                // Named as `rodyn run` writes them: the colour image's stem, `.png`.
                let stem = seq.entries()[i].rgb_path.file_stem().context("colour image without a file name")?;
                let m = read_gray8(&dir.join(format!("{}.png", stem.to_string_lossy())))?;
                Some(Image::from_fn(m.width(), m.height(), |x, y| m[(x, y)] != 0))
            }
            None => None,
        };
        let frame = Frame { timestamp_s: rec.timestamp_s, rgb: rec.rgb, depth_m: rec.depth_m, motion_mask };
        Ok(pre.prepare(&frame, i)?)
    };
    let (mut from_gt, mut from_prev) = (Vec::new(), Vec::new());
    // The keyframe before frame a; later ones are made from frames already prepared, as the
    // loop adds a keyframe after tracking it.
    let edges_of = |prepared: &Prepared, k: usize| -> Result<_> {
        Ok(keyframe_edges(prepared, &pre, &cfg.edge)?.transformed(&gt(k)?))
    };
    let mut k = (a - 1) / every * every;
    let mut points = edges_of(&prepare(k)?, k)?;
    println!("frame keyframe points | from GT: cm deg used | previous GT (its offset cm deg): cm deg used");
    for i in a..b {
        let prepared = prepare(i)?;
        let target = EdgeTarget::new(&prepared, &cfg.edge)?;
        let (truth, prev) = (gt(i)?, gt(i - 1)?);
        let g = edge_track(&points, &target, pre.camera(), truth, &cfg.edge);
        let p = edge_track(&points, &target, pre.camera(), prev, &cfg.edge);
        // As the loop: a result without a finite loss (no point with a residual) is no pose;
        // it is counted, not scored.
        let score =
            |o: &rodyn_slam::edge::EdgeOutcome| o.best_loss.is_finite().then(|| error(&truth, &o.world_from_cam));
        let (sg, sp) = (score(&g), score(&p));
        let show = |s: Option<(f64, f64)>| s.map_or("none".to_string(), |(t, r)| format!("{t:.2} {r:.2}"));
        let (to, ro) = error(&truth, &prev);
        println!(
            "{i} {k} {} | {} {} | ({to:.2} {ro:.2}): {} {}",
            points.points.len(),
            show(sg),
            g.points_used,
            show(sp),
            p.points_used
        );
        from_gt.push(sg);
        from_prev.push(sp);
        if i % every == 0 {
            (k, points) = (i, edges_of(&prepared, i)?);
        }
    }
    for (name, all) in [("from GT", &from_gt), ("from the previous GT", &from_prev)] {
        let e: Vec<(f64, f64)> = all.iter().flatten().copied().collect();
        println!(
            "{name}: median {:.2} cm {:.2} deg, max {:.2} cm {:.2} deg; {} of {} frames without a pose",
            median(e.iter().map(|v| v.0).collect()),
            median(e.iter().map(|v| v.1).collect()),
            e.iter().map(|v| v.0).fold(0.0, f64::max),
            e.iter().map(|v| v.1).fold(0.0, f64::max),
            all.len() - e.len(),
            all.len()
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::run;

    /// The error `run` gives for `args`, as the program prints it.
    fn error_of(args: &[&str]) -> String {
        let args: Vec<String> = args.iter().map(|a| a.to_string()).collect();
        format!("{:#}", run(&args).unwrap_err())
    }

    #[test]
    fn bad_arguments_give_errors_naming_them() {
        assert!(error_of(&["seq", "1"]).contains("usage: edge_oracle"));
        assert!(error_of(&["/nonexistent/seq", "1", "5"]).contains("/nonexistent/seq"));
        let Some(tum) = rodyn_testdata::tum_slice() else { return };
        let tum = tum.to_str().unwrap();
        assert!(error_of(&[tum, "x", "5"]).contains("A: \"x\" is not a frame index"));
        assert!(error_of(&[tum, "0", "5"]).contains("frames 0..5: need 1 <= A < B"));
        assert!(error_of(&[tum, "5", "5"]).contains("frames 5..5"));
        let masks = error_of(&[tum, "1", "3", "/nonexistent/masks"]);
        assert!(masks.contains("/nonexistent/masks/") && masks.contains(".png"), "{masks}");
        let config = error_of(&[tum, "1", "3", "-", "/nonexistent/config.toml"]);
        assert!(config.contains("reading CONFIG /nonexistent/config.toml"), "{config}");
    }
}
