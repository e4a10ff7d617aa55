//! Random configurations and corrupted saved fields: always an error naming the field or the
//! file, never a panic (property tests, a bounded number of cases).
#![allow(clippy::unwrap_used)]

use proptest::prelude::*;
use rodyn_field::*;

/// Cases per property: enough to hit every branch of the validators, cheap in CI.
const CASES: u32 = 128;
/// Seed of the cases, so a run is reproducible (`PROPTEST_RNG_SEED` overrides).
const SEED: u64 = 29;

fn config() -> ProptestConfig {
    let mut c = ProptestConfig { failure_persistence: None, ..ProptestConfig::with_cases(CASES) };
    if std::env::var_os("PROPTEST_RNG_SEED").is_none() {
        c.rng_seed = proptest::test_runner::RngSeed::Fixed(SEED);
    }
    c
}

/// The file's checksum (FNV-1a, 64 bit, over everything before it), to forge headers that
/// pass it and reach the checks behind it.
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
}

/// Floats a user could write in a config: ordinary, zero, negative, huge, tiny, non-finite.
fn any_value() -> impl Strategy<Value = f64> {
    prop_oneof![
        -10.0f64..10.0,
        Just(0.0),
        Just(-1.0),
        Just(1e300),
        Just(-1e300),
        Just(1e-300),
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(f64::NEG_INFINITY),
        0.0f64..1e4,
    ]
}

fn small_box() -> SceneBox {
    SceneBox { min: [-1.0; 3], max: [1.0; 3] }
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn field_configs_are_validated(
        log2 in 0u32..40, base in any_value(), voxel in any_value(), tr in any_value(), seed in any::<u64>(),
        lo in proptest::array::uniform3(any_value()), hi in proptest::array::uniform3(any_value()),
    ) {
        // Sizes that would allocate more than ~1 GB are rejected before allocation (log2 <= 24
        // and the finest voxel bounds the levels); keep the accepted ones small to stay fast.
        let cfg = FieldConfig { log2_table_size: log2.min(30), base_resolution: base, finest_voxel_m: voxel, truncation_m: tr, seed };
        let bound = SceneBox { min: lo, max: hi };
        let small = log2 <= 12 && bound.validate().is_ok() && bound.max_extent() < 100.0;
        if small || cfg.validate().is_err() || bound.validate().is_err() {
            match Field::new(cfg.clone(), bound) {
                Ok(f) => {
                    prop_assert!(cfg.validate().is_ok() && bound.validate().is_ok());
                    prop_assert!(f.params().iter().all(|p| p.is_finite()));
                }
                Err(e) => {
                    let m = e.to_string();
                    prop_assert!(
                        ["log2_table_size", "base_resolution", "finest_voxel_m", "truncation_m", "bound", "grid layout"]
                            .iter()
                            .any(|f| m.contains(f)),
                        "{m}"
                    );
                }
            }
        }
    }

    #[test]
    fn render_and_loss_configs_are_validated(
        nu in 0usize..700, ns in 0usize..700, near in any_value(), far in any_value(), range in any_value(),
        k in any_value(), w in proptest::array::uniform5(any_value()), eps in any_value(), mid in any_value(),
    ) {
        let render = RenderConfig { n_uniform: nu, n_surface: ns, near_m: near, far_m: far, surface_range_m: range, bell_sharpness: k, ..Default::default() };
        if let Err(e) = render.validate() {
            let m = e.to_string();
            prop_assert!(["n_uniform", "near_m", "bell_sharpness", "surface_range_m"].iter().any(|f| m.contains(f)), "{m}");
        } else {
            prop_assert!(nu + ns <= MAX_SAMPLES && nu >= 2 && near.is_finite() && far > near);
        }
        let loss = LossConfig { rgb: w[0], depth: w[1], free_space: w[2], sdf_middle: w[3], sdf_tail: w[4], variance_eps: eps, middle_band: mid, ..Default::default() };
        if let Err(e) = loss.validate() {
            prop_assert!(e.to_string().contains("loss."), "{e}");
        }
        // A pass with these settings is an error or runs; never a panic.
        let field = Field::new(FieldConfig { log2_table_size: 8, finest_voxel_m: 0.2, ..Default::default() }, small_box()).unwrap();
        let batch = RayBatch {
            rays: vec![Ray { dir_cam: [0.1, 0.0, 1.0], pose: 0, rgb: [0.5; 3], depth_m: 0.8, weight: 1.0 }],
            world_from_cam: vec![rodyn_geom::Se3::identity()],
        };
        let r = Engine::new(1).run(&field, &batch, &render, &loss, Mode::Map);
        prop_assert_eq!(r.is_ok(), render.validate().is_ok() && loss.validate().is_ok());
    }

    #[test]
    fn smoothness_configs_are_validated(w in any_value(), n in 0usize..3000, spacing in any_value(), margin in any_value()) {
        let cfg = SmoothnessConfig { weight: w, points_per_axis: n, spacing_m: spacing, margin_m: margin };
        let field = Field::new(FieldConfig { log2_table_size: 8, finest_voxel_m: 0.2, ..Default::default() }, small_box()).unwrap();
        match Lattice::random(&field, &cfg, 1) {
            Ok(l) => prop_assert!(cfg.validate().is_ok() && l.validate().is_ok()),
            Err(e) => prop_assert!(e.to_string().contains("smoothness."), "{e}"),
        }
    }

    #[test]
    fn corrupted_field_files_are_errors_naming_the_file(
        flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..6),
        cut in proptest::option::of(any::<usize>()),
        insert in proptest::option::of((any::<usize>(), proptest::collection::vec(any::<u8>(), 1..16))),
    ) {
        let field = Field::new(FieldConfig { log2_table_size: 6, finest_voxel_m: 0.5, seed: 2, ..Default::default() }, small_box()).unwrap();
        let dir = rodyn_testdata::TestDir::new("field-fuzz");
        let path = dir.join("map.field");
        field.save(&path).unwrap();
        let mut bytes = std::fs::read(&path).unwrap();
        for (at, x) in &flips {
            let n = bytes.len();
            bytes[at % n] ^= x;
        }
        if let Some((at, extra)) = &insert {
            let at = at % (bytes.len() + 1);
            bytes.splice(at..at, extra.iter().copied());
        }
        if let Some(c) = cut {
            bytes.truncate(c % (bytes.len() + 1));
        }
        std::fs::write(&path, &bytes).unwrap();
        match Field::load(&path) {
            Ok(f) => prop_assert_eq!(f, field, "a changed file loaded as a different field"),
            Err(e) => prop_assert!(e.to_string().contains("map.field"), "{e}"),
        }
    }

    /// Header fields rewritten with a valid checksum: the checks behind the checksum (config,
    /// box, parameter count) refuse them; nothing panics or allocates what the header claims.
    #[test]
    fn forged_headers_are_refused_behind_the_checksum(
        field_at in 0usize..13, value in any::<u64>(), special in any_value(), as_float in any::<bool>(),
    ) {
        let field = Field::new(FieldConfig { log2_table_size: 6, finest_voxel_m: 0.5, seed: 2, ..Default::default() }, small_box()).unwrap();
        let dir = rodyn_testdata::TestDir::new("field-forge");
        let path = dir.join("map.field");
        field.save(&path).unwrap();
        let mut bytes = std::fs::read(&path).unwrap();
        // Layout after the 8-byte magic: version u32, log2 u32, three f64, seed u64, six f64
        // corners, parameter count u64.
        let (at, width) = match field_at {
            0 => (8, 4),
            1 => (12, 4),
            k @ 2..=4 => (16 + 8 * (k - 2), 8),
            5 => (40, 8),
            k @ 6..=11 => (48 + 8 * (k - 6), 8),
            _ => (96, 8),
        };
        let new = if as_float && width == 8 { special.to_bits() } else { value };
        let old = bytes[at..at + width].to_vec();
        bytes[at..at + width].copy_from_slice(&new.to_le_bytes()[..width]);
        let body = bytes.len() - 8;
        let sum = fnv1a(&bytes[..body]);
        bytes[body..].copy_from_slice(&sum.to_le_bytes());
        std::fs::write(&path, &bytes).unwrap();
        let seed_only = field_at == 5;
        match Field::load(&path) {
            Ok(f) if bytes[at..at + width] == old[..] => prop_assert_eq!(f, field),
            // A new seed is a valid header: the parameters are the file's, only the seed differs.
            Ok(f) => prop_assert!(seed_only || f.params() == field.params(), "forged field {field_at} loaded"),
            Err(e) => {
                prop_assert!(!seed_only, "a seed alone was refused: {e}");
                prop_assert!(e.to_string().contains("map.field"), "{e}");
            }
        }
    }
}

/// A header announcing n = 2^62 - 27 parameters puts the body's end 3 bytes short of
/// `usize::MAX`, where adding the 8-byte checksum overflowed (a panic in debug builds).
#[test]
fn a_parameter_count_at_the_edge_of_usize_is_an_error() {
    let field =
        Field::new(FieldConfig { log2_table_size: 6, finest_voxel_m: 0.5, seed: 2, ..Default::default() }, small_box())
            .unwrap();
    let dir = rodyn_testdata::TestDir::new("field-edge");
    let path = dir.join("map.field");
    field.save(&path).unwrap();
    let mut bytes = std::fs::read(&path).unwrap();
    let n: u64 = (1 << 62) - 27;
    bytes[96..104].copy_from_slice(&n.to_le_bytes());
    let body = bytes.len() - 8;
    let sum = fnv1a(&bytes[..body]);
    bytes[body..].copy_from_slice(&sum.to_le_bytes());
    std::fs::write(&path, &bytes).unwrap();
    let e = Field::load(&path).unwrap_err().to_string();
    assert!(e.contains("map.field") && e.contains("announces"), "{e}");
}
