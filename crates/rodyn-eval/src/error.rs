//! The crate's one error type.

/// Which input of a reconstruction evaluation an error is about.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MeshRole {
    /// The estimated (reconstructed) mesh.
    Estimate,
    /// The ground-truth mesh.
    GroundTruth,
    /// A mesh rendered or culled on its own (not one side of a comparison).
    Mesh,
}

impl std::fmt::Display for MeshRole {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Estimate => "the estimated mesh",
            Self::GroundTruth => "the ground-truth mesh",
            Self::Mesh => "the mesh",
        })
    }
}

/// Errors of the evaluation.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum EvalError {
    /// No timestamps matched.
    #[error("no pose of the estimate ({est} poses) is within {max_diff_s} s of a ground-truth pose ({gt} poses); are the timestamps in the same clock?")]
    NoPairs {
        /// Ground-truth poses.
        gt: usize,
        /// Estimated poses.
        est: usize,
        /// Tolerance used.
        max_diff_s: f64,
    },
    /// Too few pairs for the requested computation.
    #[error("only {pairs} associated poses; {what} needs at least {needed}")]
    TooFewPairs {
        /// Pairs found.
        pairs: usize,
        /// Pairs needed.
        needed: usize,
        /// What needed them.
        what: &'static str,
    },
    /// An option is out of range.
    #[error("invalid evaluation option `{field}`: {message}")]
    InvalidOption {
        /// The option.
        field: &'static str,
        /// What was wrong.
        message: String,
    },
    /// A mesh has no triangles (an empty file or a point cloud).
    #[error("{role} has no faces ({vertices} vertices): reconstruction metrics need a triangle mesh")]
    NoFaces {
        /// Which mesh.
        role: MeshRole,
        /// Its vertex count.
        vertices: usize,
    },
    /// A vertex coordinate is NaN or infinite.
    #[error("{role}: vertex {index} is {position:?}, expected finite coordinates")]
    NonFiniteVertex {
        /// Which mesh.
        role: MeshRole,
        /// Vertex index.
        index: usize,
        /// Its position.
        position: [f32; 3],
    },
    /// A face names a vertex past the end of the vertex list.
    #[error("{role}: face {face} is {indices:?}, but there are only {vertices} vertices")]
    FaceIndex {
        /// Which mesh.
        role: MeshRole,
        /// Face index.
        face: usize,
        /// Its vertex indices.
        indices: [u32; 3],
        /// The vertex count.
        vertices: usize,
    },
    /// Every face has zero area, so there is no surface to sample.
    #[error("{role}: all {faces} faces have zero area, there is no surface to sample")]
    ZeroArea {
        /// Which mesh.
        role: MeshRole,
        /// Face count.
        faces: usize,
    },
    /// A point given to the nearest-neighbour search is NaN or infinite.
    #[error("{what}: point {index} is {position:?}, expected finite coordinates")]
    NonFinitePoint {
        /// Which point set.
        what: &'static str,
        /// Point index.
        index: usize,
        /// Its position.
        position: [f64; 3],
    },
    /// A point set is empty.
    #[error("{what} is empty")]
    NoPoints {
        /// Which point set.
        what: &'static str,
    },
    /// Culling needs at least one camera pose.
    #[error("culling needs camera poses, but the trajectory is empty")]
    NoPoses,
    /// The camera model is invalid.
    #[error("invalid culling camera: {0}")]
    Camera(#[from] rodyn_geom::CameraError),
    /// Culling removed every face.
    #[error(
        "no face of {role} ({faces} faces) is seen by any of the {poses} cameras; are the trajectory \
         (camera-to-world) and the mesh in the same world frame, and is the camera right?"
    )]
    NothingSeen {
        /// Which mesh.
        role: MeshRole,
        /// Faces before culling.
        faces: usize,
        /// Camera poses tried.
        poses: usize,
    },
}
