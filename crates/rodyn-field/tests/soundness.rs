//! Inputs that safe code can build never reach undefined behaviour: a diverged (NaN/inf) pose
//! or ray is an error naming it, absurd but finite poses and NaN parameters run in bounds, and
//! every size limit is an error rather than a panic. (Before these checks, one NaN pose in a
//! Map pass made the AVX2 scatter write outside the table: a segfault in release builds.)
#![allow(clippy::unwrap_used)]

mod common;
use common::*;
use rodyn_field::reference::reference_pass;
use rodyn_field::*;
use rodyn_geom::{Se3, So3, Vec3};

const MODES: [Mode; 3] = [Mode::Render, Mode::Track, Mode::Map];
const KERNELS: [Kernel; 2] = [Kernel::Auto, Kernel::Portable];

fn engine(kernel: Kernel) -> Engine {
    let mut e = Engine::new(2);
    e.set_kernel(kernel);
    e
}

#[test]
fn non_finite_poses_are_errors_naming_the_pose() {
    let field = test_field(1);
    let render = RenderConfig { near_m: 0.1, far_m: 1.9, ..Default::default() };
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let mut batch = test_batch(16, 2, 3);
        batch.world_from_cam[1] = Se3::new(So3::identity(), Vec3::new(0.0, bad, 0.0));
        for kernel in KERNELS {
            for mode in MODES {
                let e = engine(kernel).run(&field, &batch, &render, &LossConfig::default(), mode).unwrap_err();
                assert!(e.to_string().contains("pose 1"), "{kernel:?} {mode:?}: {e}");
            }
        }
        let params: Vec<f64> = field.params().iter().map(|&p| p as f64).collect();
        let e = reference_pass(&field, &params, &batch, &render, &LossConfig::default(), Mode::Map).unwrap_err();
        assert!(e.to_string().contains("pose 1"), "reference: {e}");
    }
}

#[test]
fn nan_pose_on_a_default_field_is_an_error() {
    // The case that segfaulted before: the default 2^16-entry table, a Map pass, one NaN pose.
    let field = Field::new(FieldConfig::default(), SceneBox { min: [-6.0; 3], max: [6.0; 3] }).unwrap();
    let mut batch = test_batch(2048, 2, 3);
    batch.world_from_cam[1] = Se3::new(So3::identity(), Vec3::new(0.0, f64::NAN, 0.0));
    for kernel in KERNELS {
        let e = engine(kernel).run(&field, &batch, &RenderConfig::default(), &LossConfig::default(), Mode::Map);
        assert!(e.unwrap_err().to_string().contains("pose 1"));
    }
}

#[test]
fn non_finite_rays_are_errors_naming_the_ray() {
    let field = test_field(2);
    for k in 0..3 {
        let mut batch = test_batch(8, 1, 4);
        batch.rays[5].dir_cam[k] = f32::NAN;
        let e = engine(Kernel::Auto).run(&field, &batch, &RenderConfig::default(), &LossConfig::default(), Mode::Map);
        assert!(e.unwrap_err().to_string().contains("ray 5"));
    }
    let mut batch = test_batch(8, 1, 4);
    batch.rays[2].rgb[1] = f32::INFINITY;
    let e = engine(Kernel::Auto).run(&field, &batch, &RenderConfig::default(), &LossConfig::default(), Mode::Track);
    assert!(e.unwrap_err().to_string().contains("ray 2"));
}

#[test]
fn absurd_finite_poses_run_in_bounds() {
    // Sample points at +-1e30 m (f32 overflow to inf) or far outside the box clamp to its
    // faces: the pass runs, in bounds, with a finite loss.
    let field = test_field(3);
    let render = RenderConfig { near_m: 0.1, far_m: 1.9, jitter: true, ..Default::default() };
    for t in [1e30, -1e30, 1e6, 3.0e38] {
        let mut batch = test_batch(32, 2, 5);
        batch.world_from_cam[0] = Se3::new(So3::identity(), Vec3::new(t, -t, t));
        for kernel in KERNELS {
            for mode in MODES {
                let s = engine(kernel).run(&field, &batch, &render, &LossConfig::default(), mode).unwrap();
                assert!(s.loss.total.is_finite(), "{t} {kernel:?} {mode:?}: {:?}", s.loss);
            }
        }
    }
}

#[test]
fn nan_parameters_give_nan_not_out_of_bounds() {
    // A diverged map (NaN table values and weights) is the caller's to detect; the pass must
    // still stay in bounds.
    let mut field = test_field(4);
    let n = field.params().len();
    for (i, p) in field.params_mut().iter_mut().enumerate() {
        if i % 7 == 0 || i > n - 100 {
            *p = f32::NAN;
        }
    }
    let batch = test_batch(32, 2, 6);
    let render = RenderConfig { near_m: 0.1, far_m: 1.9, ..Default::default() };
    // With the outlier test every ray's ratio is NaN (an outlier): no valid ray, zero loss.
    // Without it the loss is NaN.
    let no_outliers = LossConfig { outlier_factor: None, ..Default::default() };
    for kernel in KERNELS {
        for mode in MODES {
            let s = engine(kernel).run(&field, &batch, &render, &LossConfig::default(), mode).unwrap();
            let with_depth = batch.rays.iter().filter(|r| r.depth_m > 0.0).count();
            assert!(s.valid_rays == 0 && s.outlier_rays == with_depth, "{kernel:?} {mode:?}: {s:?}");
            let s = engine(kernel).run(&field, &batch, &render, &no_outliers, mode).unwrap();
            assert!(s.loss.total.is_nan(), "{kernel:?} {mode:?}: {:?}", s.loss);
        }
        let lattice = Lattice { origin_m: [-0.5; 3], spacing_m: 0.1, n: 9 };
        assert!(engine(kernel).smoothness(&field, &lattice, 1.0).unwrap().is_nan());
    }
}

#[test]
fn size_limits_are_errors_not_panics() {
    let field = test_field(5);
    let batch = test_batch(8, 1, 7);
    let params: Vec<f64> = field.params().iter().map(|&p| p as f64).collect();
    let many = RenderConfig { n_uniform: MAX_SAMPLES, n_surface: 21, ..Default::default() };
    let e = engine(Kernel::Auto).run(&field, &batch, &many, &LossConfig::default(), Mode::Map).unwrap_err();
    assert!(e.to_string().contains("n_uniform + n_surface"), "{e}");
    let e = reference_pass(&field, &params, &batch, &many, &LossConfig::default(), Mode::Map).unwrap_err();
    assert!(e.to_string().contains("n_uniform + n_surface"), "{e}");
    // The largest allowed count runs.
    let most = RenderConfig { n_uniform: MAX_SAMPLES - 21, n_surface: 21, ..Default::default() };
    reference_pass(&field, &params, &batch, &most, &LossConfig::default(), Mode::Render).unwrap();
    engine(Kernel::Auto).run(&field, &batch, &most, &LossConfig::default(), Mode::Map).unwrap();
    // Adam with a gradient of another length.
    let mut adam = Adam::for_map(&field, 0.01);
    let mut f = field.clone();
    assert!(adam.step(f.params_mut(), &[0.0; 3]).is_err());
    assert_eq!(f, field);
    // Degenerate lattices.
    for lattice in [
        Lattice { origin_m: [0.0; 3], spacing_m: 0.1, n: 1 },
        Lattice { origin_m: [f64::NAN, 0.0, 0.0], spacing_m: 0.1, n: 4 },
        Lattice { origin_m: [0.0; 3], spacing_m: f64::INFINITY, n: 4 },
    ] {
        assert!(engine(Kernel::Auto).smoothness(&field, &lattice, 1.0).is_err(), "{lattice:?}");
    }
    assert!(Field::new(FieldConfig { base_resolution: 1.0, ..Default::default() }, *field.bound()).is_err());
}
