//! Property tests of the settings: random values (NaN, infinities, zero, negative, huge) given to
//! `SensorConfig::validate` and `SynthConfig::validate` are accepted only when every range holds,
//! and otherwise give an error naming the offending setting, never a panic. A valid random
//! configuration renders a frame without panicking.
#![allow(clippy::unwrap_used)]

use proptest::prelude::*;
use rodyn_synth::{Generator, Preset, SensorConfig, SynthConfig, SynthError};

/// Cases per property; validation is cheap, so many, and the renders are 16x16 to 48x36 pixels.
const CASES: u32 = 256;
/// Fewer cases for the property that renders frames (each builds a scene).
const RENDER_CASES: u32 = 24;
/// Seed of the cases, so a run is reproducible.
const SEED: u64 = 8;

fn config(cases: u32) -> ProptestConfig {
    // `PROPTEST_CASES` and `PROPTEST_RNG_SEED` still override, for longer explorations.
    let mut c = ProptestConfig { failure_persistence: None, ..ProptestConfig::default() };
    if std::env::var_os("PROPTEST_CASES").is_none() {
        c.cases = cases;
    }
    if std::env::var_os("PROPTEST_RNG_SEED").is_none() {
        c.rng_seed = proptest::test_runner::RngSeed::Fixed(SEED);
    }
    c
}

/// Any f64, weighted towards the values validation must catch, and plausible ranges.
fn nasty_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        2 => any::<f64>(),
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(0.0),
        1 => Just(-1.0),
        1 => Just(1e308),
        6 => 0.0f64..1.0,
        3 => 1.0f64..10_000.0,
    ]
}

fn sensor() -> impl Strategy<Value = SensorConfig> {
    prop::array::uniform9(nasty_f64()).prop_map(|v| SensorConfig {
        depth_noise_coeff: v[0],
        depth_scale: v[1],
        max_depth_m: v[2],
        min_depth_m: v[3],
        grazing_cos_min: v[4],
        grazing_cos_soft: v[5],
        edge_jump_m: v[6],
        edge_jump_rel: v[7],
        colour_noise: v[8],
    })
}

/// The sensor settings that break a rule, by the name the error must carry.
fn bad_sensor_fields(s: &SensorConfig) -> Vec<&'static str> {
    let f = |v: f64| v.is_finite();
    [
        ("sensor.depth_noise_coeff", f(s.depth_noise_coeff) && s.depth_noise_coeff >= 0.0),
        ("sensor.depth_scale", f(s.depth_scale) && s.depth_scale > 0.0),
        ("sensor.min_depth_m", f(s.min_depth_m) && s.min_depth_m >= 0.0),
        (
            "sensor.max_depth_m",
            f(s.max_depth_m) && s.max_depth_m > s.min_depth_m && 65535.0 / s.depth_scale >= s.max_depth_m,
        ),
        ("sensor.grazing_cos_min", f(s.grazing_cos_min) && (0.0..=1.0).contains(&s.grazing_cos_min)),
        ("sensor.grazing_cos_soft", f(s.grazing_cos_soft) && s.grazing_cos_soft <= 1.0),
        ("sensor.edge_jump_m", f(s.edge_jump_m) && s.edge_jump_m >= 0.0),
        ("sensor.edge_jump_rel", f(s.edge_jump_rel) && s.edge_jump_rel >= 0.0),
        ("sensor.colour_noise", f(s.colour_noise) && s.colour_noise >= 0.0),
    ]
    .into_iter()
    .filter(|(_, ok)| !ok)
    .map(|(n, _)| n)
    .collect()
}

fn synth_config() -> impl Strategy<Value = SynthConfig> {
    (
        prop::sample::select(Preset::ALL.to_vec()),
        prop_oneof![Just(0usize), 1usize..400, any::<usize>()],
        prop_oneof![Just(0usize), 1usize..5000, any::<usize>()],
        prop_oneof![Just(0usize), 1usize..5000, any::<usize>()],
        (nasty_f64(), nasty_f64(), nasty_f64()),
        prop_oneof![Just(0usize), 1usize..40, any::<usize>()],
        any::<(u64, bool)>(),
        sensor(),
    )
        .prop_map(|(preset, frames, width, height, (fps, start, shutter), blur, (seed, exposure), sensor)| {
            SynthConfig {
                preset,
                frames,
                width,
                height,
                seed,
                fps,
                start_time_s: start,
                motion_blur_samples: blur,
                shutter_fraction: shutter,
                exposure_changes: exposure,
                sensor,
            }
        })
}

fn bad_synth_fields(c: &SynthConfig) -> Vec<&'static str> {
    let mut bad: Vec<&'static str> = [
        ("frames", c.frames >= 1),
        ("size", (16..=4096).contains(&c.width) && (16..=4096).contains(&c.height)),
        ("fps", c.fps.is_finite() && c.fps > 0.0 && c.fps <= 1000.0),
        ("start_time_s", c.start_time_s.is_finite() && c.start_time_s >= 0.0),
        ("motion_blur_samples", (1..=32).contains(&c.motion_blur_samples)),
        ("shutter_fraction", (0.0..=1.0).contains(&c.shutter_fraction)),
    ]
    .into_iter()
    .filter(|(_, ok)| !ok)
    .map(|(n, _)| n)
    .collect();
    bad.extend(bad_sensor_fields(&c.sensor));
    bad
}

proptest! {
    #![proptest_config(config(CASES))]

    #[test]
    fn sensor_validate_names_a_bad_field(s in sensor()) {
        let bad = bad_sensor_fields(&s);
        match s.validate() {
            Ok(()) => prop_assert!(bad.is_empty(), "accepted with bad {bad:?}: {s:?}"),
            Err(SynthError::Config { field, message }) => {
                prop_assert!(bad.contains(&field), "error names `{field}` ({message}); bad ones are {bad:?}");
            }
            Err(e) => prop_assert!(false, "unexpected error kind: {e}"),
        }
    }

    #[test]
    fn synth_validate_names_a_bad_field(c in synth_config()) {
        let bad = bad_synth_fields(&c);
        match c.validate() {
            Ok(()) => {
                prop_assert!(bad.is_empty(), "accepted with bad {bad:?}");
                prop_assert!(c.camera().is_ok());
            }
            Err(SynthError::Config { field, message }) => {
                prop_assert!(bad.contains(&field), "error names `{field}` ({message}); bad ones are {bad:?}");
                let shown = SynthError::Config { field, message }.to_string();
                prop_assert!(shown.contains(field), "{shown}");
            }
            Err(e) => prop_assert!(false, "unexpected error kind: {e}"),
        }
    }
}

proptest! {
    #![proptest_config(config(RENDER_CASES))]

    #[test]
    fn a_valid_random_configuration_renders(c in synth_config(), w in 16usize..48, h in 16usize..36, frame in 0usize..1000) {
        // Keep the random timing, sensor and preset; make the size small and the values valid
        // where they are not, so the renderer (not validation) is what is exercised.
        let mut c = SynthConfig { width: w, height: h, frames: c.frames.clamp(1, 1000), ..c };
        if !bad_synth_fields(&c).is_empty() {
            c = SynthConfig { sensor: SensorConfig::default(), fps: 30.0, start_time_s: 1.0, motion_blur_samples: c.motion_blur_samples.clamp(1, 4), shutter_fraction: 0.5, ..c };
        }
        prop_assume!(c.validate().is_ok());
        let g = Generator::new(&c).unwrap();
        let f = g.render_frame(frame % c.frames);
        prop_assert_eq!((f.rgb.width(), f.rgb.height()), (w, h));
        prop_assert_eq!((f.depth.width(), f.depth.height()), (w, h));
    }
}
