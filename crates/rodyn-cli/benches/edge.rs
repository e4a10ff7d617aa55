//! `cargo bench -p rodyn-cli --bench edge [-- SEQ] [--only PART]`: milliseconds per
//! non-keyframe of rodyn-slam's edge tracking (SPEC 4) on two real frames of a TUM-format
//! sequence (default: the TUM fr1/rpy slice in `rodyn_testdata::data_dir()`: $RODYN_DATA, else
//! ../shared/data), processed as `rodyn run` does
//! (TUM preset: 496x368, Canny 70/90, 30 iterations), split into its parts: the frame's Canny
//! edges, their distance transform (truncated at 12 px as tracking uses it, and the exact one),
//! the distance to the motion mask (computed once per frame by the preprocessing, which the
//! target reuses), the 30 loss-and-gradient iterations (the f32 kernel as tracking runs it,
//! AVX2 where the CPU has it; its portable instance; and the plain f64 twin),
//! and the whole step. Each figure is the
//! median and minimum of 15 calls after one warm-up, with and without a motion mask (a block of
//! moving pixels, as the segmentation gives on most frames). It lives here, not in rodyn-slam,
//! because reading a sequence takes rodyn-io, which the core may not depend on.

use rodyn_geom::{Image, Se3};
use rodyn_io::{Sequence, SequenceOptions};
use rodyn_slam::edge::{edge_loss, edge_loss_reference, edge_track, edges, keyframe_edges, EdgeTarget, Isa};
use rodyn_slam::{Frame, Preprocessor, Preset, SlamConfig};
use rodyn_vision::{distance_to_mask, DistanceField};
use std::hint::black_box;
use std::path::PathBuf;
use std::time::Instant;

fn time_ms<T>(runs: usize, mut f: impl FnMut() -> T) -> (f64, f64) {
    black_box(f());
    let mut t: Vec<f64> = (0..runs)
        .map(|_| {
            let start = Instant::now();
            black_box(f());
            start.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(f64::total_cmp);
    (t[t.len() / 2], t[0])
}

fn main() {
    // `-- [SEQ] [--only PART]`: PART is a substring of the rows to run (e.g. `loss`, to profile).
    let args: Vec<String> = std::env::args().skip(1).collect();
    let only = args.iter().position(|a| a == "--only").and_then(|i| args.get(i + 1)).cloned();
    let want = |name: &str| only.as_ref().is_none_or(|o| name.contains(o.as_str()));
    let seq_dir = args
        .iter()
        .enumerate()
        .find(|(i, a)| !a.starts_with('-') && (*i == 0 || args[i - 1] != "--only"))
        .map(|(_, a)| PathBuf::from(a))
        .unwrap_or_else(|| rodyn_testdata::data_dir().join("tum_fr1_rpy_250"));
    let seq = match Sequence::open(&seq_dir, &SequenceOptions::default()) {
        Ok(s) if s.len() > 3 => s,
        Ok(_) => return eprintln!("edge bench: {} has fewer than 4 frames", seq_dir.display()),
        Err(e) => return eprintln!("edge bench: no sequence ({e}); pass a TUM-format folder"),
    };
    let cfg = SlamConfig::preset(Preset::Tum).unwrap_or_else(|e| panic!("TUM preset: {e}"));
    let pre = Preprocessor::new(&cfg, seq.camera()).unwrap_or_else(|e| panic!("preprocessor: {e}"));
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!(
        "rodyn-slam edge bench on {}: {} threads (RAYON_NUM_THREADS), load average {}",
        seq_dir.display(),
        std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "all".into()),
        load.split_whitespace().take(3).collect::<Vec<_>>().join(" ")
    );
    for masked in [false, true] {
        let prepared = |i: usize| {
            let rec = seq.frame(i).unwrap_or_else(|e| panic!("frame {i}: {e}"));
            let (w, h) = (rec.rgb.width(), rec.rgb.height());
            let motion_mask = masked.then(|| Image::from_fn(w, h, |x, y| x > w / 3 && x < w / 2 && y > h / 4));
            let frame = Frame { timestamp_s: rec.timestamp_s, rgb: rec.rgb, depth_m: rec.depth_m, motion_mask };
            pre.prepare(&frame, i).unwrap_or_else(|e| panic!("prepare {i}: {e}"))
        };
        let (kf, cur) = (prepared(0), prepared(3));
        let points = keyframe_edges(&kf, &pre, &cfg.edge).unwrap_or_else(|e| panic!("keyframe edges: {e}"));
        let (w, h) = (cur.gray.width(), cur.gray.height());
        println!(
            "{w}x{h}, {} keyframe edge points, {}",
            points.points.len(),
            if masked { "motion mask on a sixth of the image" } else { "no motion mask" }
        );
        println!("  {:<28} {:>10} {:>10}", "part", "median ms", "min ms");
        let row = |name: &str, f: &mut dyn FnMut() -> (f64, f64)| {
            if want(name) {
                let (m, lo) = f();
                println!("  {name:<28} {m:>10.2} {lo:>10.2}");
            }
        };
        let e = edges(&cur, &cfg.edge).unwrap_or_else(|e| panic!("canny: {e}"));
        row("canny", &mut || time_ms(15, || edges(&cur, &cfg.edge)));
        let bound = cfg.edge.max_residual_px.ceil() as usize + 2;
        row(&format!("distance transform to {bound} px"), &mut || time_ms(15, || DistanceField::truncated(&e, bound)));
        row("exact distance transform", &mut || time_ms(15, || DistanceField::new(&e)));
        if masked {
            row("distance to the mask", &mut || time_ms(15, || distance_to_mask(&cur.moving)));
        }
        let target = EdgeTarget::new(&cur, &cfg.edge).unwrap_or_else(|e| panic!("target: {e}"));
        row("target (edges, field, mask)", &mut || time_ms(15, || EdgeTarget::new(&cur, &cfg.edge)));
        let start = Se3::identity();
        let its = cfg.edge.iterations;
        row(&format!("{its} loss+gradient evals"), &mut || {
            time_ms(15, || {
                (0..its).map(|_| edge_loss(&points, &target, pre.camera(), &start, &cfg.edge, Isa::Best).0).sum::<f64>()
            })
        });
        row(&format!("{its} evals, portable kernel"), &mut || {
            time_ms(15, || {
                (0..its)
                    .map(|_| edge_loss(&points, &target, pre.camera(), &start, &cfg.edge, Isa::Portable).0)
                    .sum::<f64>()
            })
        });
        row(&format!("{its} evals, plain f64 twin"), &mut || {
            time_ms(15, || {
                (0..its).map(|_| edge_loss_reference(&points, &target, pre.camera(), &start, &cfg.edge).0).sum::<f64>()
            })
        });
        row("whole step (target + track)", &mut || {
            time_ms(15, || {
                let t = EdgeTarget::new(&cur, &cfg.edge).unwrap_or_else(|e| panic!("target: {e}"));
                edge_track(&points, &t, pre.camera(), start, &cfg.edge)
            })
        });
    }
}
