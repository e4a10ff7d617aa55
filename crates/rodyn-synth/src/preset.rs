//! Presets mirroring the paper's dynamic sequences (TUM fr3/walking_*, sitting; BONN balloon,
//! moving_box): which actors move and how the camera is carried.

use crate::actors::{Actor, Balloon, FloorPath, Outfit, Sitter, Walker};
use crate::motion::{CameraMotion, CameraPath};
use crate::room::Room;
use crate::sensor::SplitMix64;
use rodyn_geom::Vec3;
use serde::{Deserialize, Serialize};

/// A synthetic sequence preset.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Preset {
    /// The empty room, hand-held xyz sway (a static control sequence).
    Static,
    /// Two people walking, camera swaying along x, y, z (TUM fr3/walking_xyz).
    WalkingXyz,
    /// Two people walking, camera held still (TUM fr3/walking_static).
    WalkingStatic,
    /// Two people walking, camera on a half sphere (TUM fr3/walking_halfsphere).
    WalkingHalfsphere,
    /// Two people walking, camera turning about roll/pitch/yaw (TUM fr3/walking_rpy).
    WalkingRpy,
    /// Two seated people moving their upper bodies (TUM fr3/sitting_xyz).
    Sitting,
    /// A person and a bouncing balloon (BONN balloon).
    Balloon,
    /// A person pushing a box across the room (BONN moving_box).
    MovingBox,
}

/// Actors and camera path of a preset.
#[derive(Clone, Debug)]
pub struct PresetScene {
    /// What moves (labels are assigned in this order, from 1).
    pub actors: Vec<Actor>,
    /// How the camera moves.
    pub camera: CameraPath,
}

impl Preset {
    /// Every preset.
    pub const ALL: [Preset; 8] = [
        Preset::Static,
        Preset::WalkingXyz,
        Preset::WalkingStatic,
        Preset::WalkingHalfsphere,
        Preset::WalkingRpy,
        Preset::Sitting,
        Preset::Balloon,
        Preset::MovingBox,
    ];

    /// The preset's name (as on the command line).
    pub fn name(self) -> &'static str {
        match self {
            Preset::Static => "static",
            Preset::WalkingXyz => "walking_xyz",
            Preset::WalkingStatic => "walking_static",
            Preset::WalkingHalfsphere => "walking_halfsphere",
            Preset::WalkingRpy => "walking_rpy",
            Preset::Sitting => "sitting",
            Preset::Balloon => "balloon",
            Preset::MovingBox => "moving_box",
        }
    }

    /// The preset called `name`.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|p| p.name() == name)
    }

    /// All names, comma-separated (for error messages).
    pub fn names() -> String {
        Self::ALL.map(Preset::name).join(", ")
    }

    /// Actors and camera of the preset; `seed` varies start positions and hand shake.
    pub fn build(self, seed: u64) -> PresetScene {
        let mut rng = SplitMix64::new(seed ^ 0x05EE_D0FA_C700);
        let mut jitter = |scale: f64| (rng.next_f64() - 0.5) * 2.0 * scale;
        let room = Room::new();
        let walker = |points: Vec<[f64; 2]>, speed, start, outfit, pushing| {
            Actor::Walker(Walker { path: FloorPath { points }, speed_mps: speed, start_m: start, outfit, pushing })
        };
        let alice = Outfit { height_m: 1.78, shirt: 0, trousers: 0, skin: 0 };
        let bob = Outfit { height_m: 1.68, shirt: 1, trousers: 1, skin: 1 };
        // Two walkers: one crossing the view 1.6 m in front of the camera, one coming close
        // (0.8 m) and turning away, as the people in TUM fr3/walking_*.
        let two_walkers = |j1: f64, j2: f64| {
            vec![
                walker(vec![[-2.3, -0.2], [2.3, -0.2]], 1.1, 1.0 + j1, alice, false),
                walker(vec![[-0.3, 1.3], [-0.3, -0.9], [-1.6, 0.2]], 0.9, 0.5 + j2, bob, false),
            ]
        };
        let (j1, j2, j3) = (jitter(0.5), jitter(0.5), jitter(1.0));
        let (actors, motion, amplitude) = match self {
            Preset::Static => (vec![], CameraMotion::Xyz, 1.0),
            Preset::WalkingXyz => (two_walkers(j1, j2), CameraMotion::Xyz, 1.0),
            Preset::WalkingStatic => (two_walkers(j1, j2), CameraMotion::Still, 1.0),
            Preset::WalkingHalfsphere => (two_walkers(j1, j2), CameraMotion::HalfSphere, 1.0),
            Preset::WalkingRpy => (two_walkers(j1, j2), CameraMotion::Rpy, 1.0),
            Preset::Sitting => (
                room.seats
                    .iter()
                    .zip([alice, bob])
                    .enumerate()
                    .map(|(k, (seat, outfit))| {
                        Actor::Sitter(Sitter { seat: *seat, outfit, phase: k as f64 * 2.1 + j3 })
                    })
                    .collect(),
                CameraMotion::Xyz,
                0.5,
            ),
            Preset::Balloon => (
                vec![
                    walker(vec![[-1.3, -0.1], [0.1, -0.5], [-0.2, 0.6]], 0.5, j1.abs(), alice, false),
                    Actor::Balloon(Balloon { centre_xy: [-0.5, 0.2], phase: j3 }),
                ],
                CameraMotion::Xyz,
                0.5,
            ),
            Preset::MovingBox => {
                (vec![walker(vec![[-2.0, 0.0], [1.8, 0.0]], 0.6, 0.5 + j1, bob, true)], CameraMotion::Xyz, 0.5)
            }
        };
        let camera = CameraPath::new(motion, amplitude, Vec3::new(0.0, -1.8, 1.35), Vec3::new(0.0, 1.5, 0.9), seed);
        PresetScene { actors, camera }
    }
}

impl PresetScene {
    /// `(label, name)` of every moving object.
    pub fn labels(&self) -> Vec<(u8, &'static str)> {
        let mut next = 1u8;
        let mut out = Vec::new();
        for a in &self.actors {
            let l = a.labels(next);
            next += l.len() as u8;
            out.extend(l);
        }
        out
    }

    /// Every moving object at `t_s`.
    pub fn objects(&self, t_s: f64) -> Vec<crate::scene::Object> {
        let mut next = 1u8;
        let mut out = Vec::new();
        for a in &self.actors {
            out.extend(a.objects(t_s, next));
            next += a.labels(next).len() as u8;
        }
        out
    }
}
