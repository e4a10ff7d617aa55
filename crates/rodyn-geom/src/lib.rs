//! Geometry for rodyn: rigid motions, cameras and image buffers.
//!
//! # Lie groups
//! [`So3`] and [`Se3`] are the rotation and rigid-motion groups. Tangent vectors of SE(3) are
//! ordered translation first, `xi = [rho; phi]` (as in Sophus and Barfoot's book), and
//! `Se3::exp(xi) = [exp(phi), J_l(phi) rho; 0, 1]`.
//!
//! Jacobians follow Barfoot's conventions:
//! `exp(xi + d) ~= exp(J_l(xi) d) * exp(xi) ~= exp(xi) * exp(J_r(xi) d)`.
//!
//! Name frames in variables: a pose `world_from_cam` maps a point in the camera frame to the
//! world frame, `point_in_world = world_from_cam * point_in_cam`, and
//! `a_from_c = a_from_b * b_from_c`.
//!
//! ```
//! use rodyn_geom::{Se3, Vec3};
//! let world_from_cam = Se3::exp(&rodyn_geom::Vec6::new(0.1, 0.0, 0.2, 0.0, 0.3, 0.0));
//! let point_in_cam = Vec3::new(0.0, 0.0, 1.0);
//! let point_in_world = world_from_cam.transform_point(&point_in_cam);
//! let back = world_from_cam.inverse().transform_point(&point_in_world);
//! assert!((back - point_in_cam).norm() < 1e-12);
//! ```
//!
//! # Camera
//! [`PinholeCamera`] is the pinhole model with Brown-Conrady (OpenCV `k1 k2 p1 p2 k3`) lens
//! distortion, with projection, unprojection, intrinsics scaling/cropping and an
//! [`UndistortMap`] that resamples whole images.
//!
//! # Images
//! [`Image`] is a plain row-major buffer. It lives here (not in `rodyn-vision`) because both the
//! dataset readers and the vision code need it, and readers may depend only on geometry.

mod camera;
pub mod cpu;
mod image;
mod marching_cubes;
mod se3;
mod so3;

pub use camera::{CameraError, Distortion, PinholeCamera, UndistortMap, MAX_IMAGE_SIDE};
pub use image::{Image, ImageError, Rgb8};
pub use marching_cubes::{marching_cubes, marching_cubes_slab, merge_slabs, MeshError, MeshSlab, TriMesh};
pub use se3::Se3;
pub use so3::{hat, vee, So3};

/// 3-vector of f64.
pub type Vec3 = nalgebra::Vector3<f64>;
/// 6-vector of f64 (SE(3) tangent: translation first).
pub type Vec6 = nalgebra::Vector6<f64>;
/// 3x3 matrix of f64.
pub type Mat3 = nalgebra::Matrix3<f64>;
/// 4x4 matrix of f64.
pub type Mat4 = nalgebra::Matrix4<f64>;
/// 6x6 matrix of f64.
pub type Mat6 = nalgebra::Matrix6<f64>;
/// Unit quaternion of f64.
pub type Quat = nalgebra::UnitQuaternion<f64>;
