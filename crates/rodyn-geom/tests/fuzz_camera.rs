//! Property tests of the camera constructors and maps: random values (NaN, infinities, zero,
//! negative, huge) give a camera or an error naming the offending field, never a panic; the
//! projection functions never panic on any point or pixel.
#![allow(clippy::unwrap_used)]

use proptest::prelude::*;
use rodyn_geom::{CameraError, Distortion, PinholeCamera, Vec3, MAX_IMAGE_SIDE};

/// Cases per property: a few hundred random parameter sets, in well under a second.
const CASES: u32 = 256;
/// Seed of the cases, so a run is reproducible.
const SEED: u64 = 8;

fn config() -> ProptestConfig {
    // `PROPTEST_CASES` and `PROPTEST_RNG_SEED` still override, for longer explorations.
    let mut c = ProptestConfig { failure_persistence: None, ..ProptestConfig::default() };
    if std::env::var_os("PROPTEST_CASES").is_none() {
        c.cases = CASES;
    }
    if std::env::var_os("PROPTEST_RNG_SEED").is_none() {
        c.rng_seed = proptest::test_runner::RngSeed::Fixed(SEED);
    }
    c
}

/// Any f64, weighted towards the values validation must catch.
fn nasty_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        3 => any::<f64>(),
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(0.0),
        1 => Just(-1.0),
        1 => Just(1e308),
        3 => -2.0f64..2.0,
        3 => 1.0f64..1000.0,
    ]
}

fn size() -> impl Strategy<Value = usize> {
    prop_oneof![Just(0usize), Just(1), 1usize..5000, any::<usize>()]
}

fn distortion() -> impl Strategy<Value = Distortion> {
    prop::array::uniform5(prop_oneof![4 => -0.5f64..0.5, 1 => nasty_f64()])
        .prop_map(|[k1, k2, p1, p2, k3]| Distortion { k1, k2, p1, p2, k3 })
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn pinhole_new_accepts_exactly_the_valid_parameters(
        width in size(), height in size(), fx in nasty_f64(), fy in nasty_f64(),
        cx in nasty_f64(), cy in nasty_f64(), d in distortion(),
    ) {
        let coeffs = [("k1", d.k1), ("k2", d.k2), ("p1", d.p1), ("p2", d.p2), ("k3", d.k3)];
        let bad: Vec<&str> = [("cx", cx.is_finite()), ("cy", cy.is_finite())]
            .into_iter()
            .chain(coeffs.iter().map(|&(n, v)| (n, v.is_finite())))
            .chain([("fx", fx.is_finite() && fx > 0.0), ("fy", fy.is_finite() && fy > 0.0)])
            .chain([("width", (1..=MAX_IMAGE_SIDE).contains(&width)), ("height", (1..=MAX_IMAGE_SIDE).contains(&height))])
            .filter(|(_, ok)| !ok)
            .map(|(n, _)| n)
            .collect();
        match PinholeCamera::new(width, height, fx, fy, cx, cy, d) {
            Ok(cam) => prop_assert!(bad.is_empty(), "accepted with bad {bad:?}: {cam:?}"),
            Err(e) => {
                let CameraError::InvalidParameter { field, .. } = &e;
                prop_assert!(bad.contains(field), "error names `{field}`, bad ones are {bad:?}");
                prop_assert!(e.to_string().contains(field));
            }
        }
    }

    #[test]
    fn scaled_and_cropped_never_panic(new_w in size(), new_h in size(), border in size()) {
        let cam = PinholeCamera::new(640, 480, 517.3, 516.5, 318.6, 255.3, Distortion::none()).unwrap();
        match cam.scaled(new_w, new_h) {
            Ok(s) => prop_assert!(s.fx > 0.0 && s.fy > 0.0 && s.cx.is_finite() && (s.width, s.height) == (new_w, new_h)),
            Err(e) => prop_assert!(
                !(1..=MAX_IMAGE_SIDE).contains(&new_w) || !(1..=MAX_IMAGE_SIDE).contains(&new_h),
                "{e}"
            ),
        }
        match cam.cropped(border) {
            Ok(c) => prop_assert!(c.width == 640 - 2 * border && c.height == 480 - 2 * border),
            Err(e) => prop_assert!(border >= 240 && e.to_string().contains("crop border"), "{e}"),
        }
    }

    #[test]
    fn projection_and_undistortion_never_panic(d in distortion(), p in prop::array::uniform3(nasty_f64()),
                                                 u in nasty_f64(), v in nasty_f64(), depth in nasty_f64()) {
        let d = Distortion {
            k1: if d.k1.is_finite() { d.k1 } else { 0.1 },
            k2: if d.k2.is_finite() { d.k2 } else { 0.0 },
            p1: if d.p1.is_finite() { d.p1 } else { 0.0 },
            p2: if d.p2.is_finite() { d.p2 } else { 0.0 },
            k3: if d.k3.is_finite() { d.k3 } else { 0.0 },
        };
        let cam = PinholeCamera::new(64, 48, 50.0, 50.0, 31.5, 23.5, d).unwrap();
        let point = Vec3::new(p[0], p[1], p[2]);
        if let Some((pu, pv)) = cam.project(&point) {
            prop_assert!(point.z > 0.0, "projected a point behind the camera: {point:?} -> ({pu}, {pv})");
        }
        // (A NaN pixel gives a NaN ray without distortion, as the identity map does.)
        if let (true, Some((x, y))) = (u.is_finite() && v.is_finite(), cam.unproject_normalized(u, v)) {
            // Undistortion succeeds only where it converged: distorting back gives the pixel.
            let (xd, yd) = d.distort(x, y);
            let (u2, v2) = (cam.fx * xd + cam.cx, cam.fy * yd + cam.cy);
            let tol = 1e-6 * (1.0 + u.abs().max(v.abs()));
            prop_assert!((u2 - u).abs() < tol && (v2 - v).abs() < tol, "({u}, {v}) -> ({u2}, {v2})");
        }
        let _ = cam.unproject(u, v, depth);
        let _ = cam.contains(u, v);
    }
}
