//! TUM trajectory files: `timestamp tx ty tz qx qy qz qw` per line, camera-to-world.

use crate::lists::{data_lines, parse_f64, read_text};
use crate::{fsutil::write_atomic, IoError, Result};
use rodyn_geom::Se3;
use std::path::Path;

/// One pose with its time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StampedPose {
    /// Time in seconds (the dataset's clock).
    pub timestamp_s: f64,
    /// Camera-to-world motion.
    pub world_from_cam: Se3,
}

/// A trajectory: poses sorted by time.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Trajectory {
    /// The poses, sorted by `timestamp_s`.
    pub poses: Vec<StampedPose>,
}

impl Trajectory {
    /// From poses (sorted here by time, stably).
    pub fn new(mut poses: Vec<StampedPose>) -> Self {
        poses.sort_by(|a, b| a.timestamp_s.total_cmp(&b.timestamp_s));
        Self { poses }
    }

    /// Number of poses.
    pub fn len(&self) -> usize {
        self.poses.len()
    }

    /// True if there are no poses.
    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// The timestamps.
    pub fn timestamps(&self) -> Vec<f64> {
        self.poses.iter().map(|p| p.timestamp_s).collect()
    }

    /// Reads a TUM trajectory file. Comments (`#`), blank lines and CRLF are accepted; every
    /// other line must hold 8 finite numbers with a non-zero quaternion. An empty file is an
    /// error.
    pub fn read_tum(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = read_text(path)?;
        let mut poses = Vec::new();
        for (line, fields) in data_lines(&text) {
            if fields.len() != 8 {
                return Err(IoError::parse(
                    path,
                    line,
                    format!("expected 8 values `timestamp tx ty tz qx qy qz qw`, found {}", fields.len()),
                ));
            }
            const NAMES: [&str; 8] = ["timestamp", "tx", "ty", "tz", "qx", "qy", "qz", "qw"];
            let mut v = [0.0; 8];
            for (k, f) in fields.iter().enumerate() {
                v[k] = parse_f64(path, line, f, NAMES[k])?;
            }
            let world_from_cam = Se3::from_tum([v[1], v[2], v[3]], [v[4], v[5], v[6], v[7]]).ok_or_else(|| {
                IoError::parse(
                    path,
                    line,
                    "quaternion norm is zero or overflows; expected a unit quaternion qx qy qz qw",
                )
            })?;
            poses.push(StampedPose { timestamp_s: v[0], world_from_cam });
        }
        if poses.is_empty() {
            return Err(IoError::EmptySequence { path: path.to_path_buf(), why: "no poses in trajectory file".into() });
        }
        Ok(Self::new(poses))
    }

    /// Writes a TUM trajectory file atomically, at full precision (every f64 is printed with
    /// the shortest representation that reads back exactly).
    pub fn write_tum(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        write_atomic(path, |w| {
            writeln!(w, "# timestamp tx ty tz qx qy qz qw (camera-to-world, written by rodyn)")?;
            for p in &self.poses {
                let v = p.world_from_cam.to_tum();
                writeln!(w, "{} {} {} {} {} {} {} {}", p.timestamp_s, v[0], v[1], v[2], v[3], v[4], v[5], v[6])?;
            }
            Ok(())
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rodyn_geom::Vec6;

    #[test]
    fn write_read_round_trip_is_exact() {
        let dir = rodyn_testdata::TestDir::new("traj");
        let path = dir.join("t.txt");
        let traj = Trajectory::new(
            (0..20)
                .map(|i| StampedPose {
                    timestamp_s: 1305031229.528748 + i as f64 / 30.0,
                    world_from_cam: Se3::exp(&Vec6::new(0.1 * i as f64, 0.3, -1.0 / 3.0, 0.01 * i as f64, 0.2, -0.3)),
                })
                .collect(),
        );
        traj.write_tum(&path).unwrap();
        let back = Trajectory::read_tum(&path).unwrap();
        assert_eq!(back.len(), 20);
        for (a, b) in traj.poses.iter().zip(&back.poses) {
            assert_eq!(a.timestamp_s, b.timestamp_s);
            assert_eq!(a.world_from_cam.to_tum(), b.world_from_cam.to_tum());
        }
    }
}
