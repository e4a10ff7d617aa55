//! Moving things: articulated people (walking, pushing, sitting), a bouncing balloon, a pushed
//! box. Each actor yields its primitives at a time `t_s`; a person is one object (one mask label).
//!
//! Bodies are built in a body frame (x forward, y left, z up, origin on the floor below the
//! pelvis) from joint angles, then placed by position and heading.

use crate::prim::{rot_z, Prim, Shape};
use crate::scene::Object;
use crate::texture::Material as M;
use rodyn_geom::{Mat3, Vec3};
use std::f64::consts::{PI, TAU};

/// Rotation about the body's y axis (pitch; positive tips +z towards +x).
fn rot_y(a: f64) -> Mat3 {
    let (s, c) = a.sin_cos();
    Mat3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
}

/// Rotation about x (roll; positive tips +z towards -y).
fn rot_x(a: f64) -> Mat3 {
    let (s, c) = a.sin_cos();
    Mat3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)
}

/// Unit vector pointing down, swung forward by `a` radians in the sagittal plane.
fn down_swung(a: f64) -> Vec3 {
    Vec3::new(a.sin(), 0.0, -a.cos())
}

/// Joint angles of a body at one instant (radians; swing angles positive forward).
#[derive(Clone, Copy, Debug, Default)]
struct BodyPose {
    /// Hip joint height above the floor, metres.
    hip_z: f64,
    /// Thigh swing (left, right).
    thigh: [f64; 2],
    /// Knee flexion (left, right), >= 0 bends the shin backwards.
    knee: [f64; 2],
    /// Upper-arm swing (left, right).
    arm: [f64; 2],
    /// Arm abduction (sideways lift).
    abduct: [f64; 2],
    /// Elbow flexion (left, right), >= 0 bends the forearm forwards.
    elbow: [f64; 2],
    /// Forward lean of the upper body.
    lean: f64,
    /// Twist of the upper body about the vertical.
    twist: f64,
    /// Head turn.
    head_yaw: f64,
}

/// Look of a person.
#[derive(Clone, Copy, Debug)]
pub struct Outfit {
    /// Height, metres (1.75 nominal).
    pub height_m: f64,
    /// Shirt colourway.
    pub shirt: u8,
    /// Trousers colourway.
    pub trousers: u8,
    /// Skin/hair tone.
    pub skin: u8,
}

/// The primitives of a body in `pose`, at floor position `pos` with heading `yaw`.
fn body(pose: &BodyPose, outfit: &Outfit, pos: Vec3, yaw: f64) -> Vec<Prim> {
    let h = outfit.height_m / 1.75;
    let world = rot_z(yaw);
    let to_world = |p: Vec3| pos + world * p;
    let cap = |a: Vec3, b: Vec3, r: f64, m: M| Prim {
        shape: Shape::Capsule { a: to_world(a), b: to_world(b), radius: r * h },
        material: m,
    };
    let mut prims = Vec::with_capacity(16);
    let pelvis = Vec3::new(0.0, 0.0, pose.hip_z);
    // Legs.
    for (i, side) in [1.0, -1.0].into_iter().enumerate() {
        let hip = pelvis + Vec3::new(0.0, side * 0.095 * h, 0.0);
        let knee = hip + down_swung(pose.thigh[i]) * 0.45 * h;
        let ankle = knee + down_swung(pose.thigh[i] - pose.knee[i]) * 0.43 * h;
        let foot_dir = down_swung(pose.thigh[i] - pose.knee[i] + PI / 2.0);
        prims.push(cap(hip, knee, 0.075, M::Trousers(outfit.trousers)));
        prims.push(cap(knee, ankle, 0.055, M::Trousers(outfit.trousers)));
        prims.push(cap(ankle - foot_dir * 0.03 * h, ankle + foot_dir * 0.15 * h, 0.045, M::Shoe));
    }
    // Upper body: leaned and twisted about the pelvis.
    let upper = rot_z(pose.twist) * rot_y(pose.lean);
    let up = |p: Vec3| pelvis + upper * (p - pelvis);
    prims.push(Prim {
        shape: Shape::Ellipsoid {
            centre: to_world(up(Vec3::new(0.0, 0.0, 1.22 * h))),
            rotation: world * upper,
            radii: Vec3::new(0.12, 0.19, 0.30) * h,
        },
        material: M::Shirt(outfit.shirt),
    });
    prims.push(Prim {
        shape: Shape::Ellipsoid {
            centre: to_world(up(Vec3::new(0.0, 0.0, 0.98 * h))),
            rotation: world * upper,
            radii: Vec3::new(0.11, 0.16, 0.12) * h,
        },
        material: M::Trousers(outfit.trousers),
    });
    for (i, side) in [1.0, -1.0].into_iter().enumerate() {
        let shoulder = up(Vec3::new(0.0, side * 0.21 * h, 1.45 * h));
        let arm_dir = upper * (rot_x(-side * pose.abduct[i]) * down_swung(pose.arm[i]));
        let elbow = shoulder + arm_dir * 0.29 * h;
        let fore_dir = upper * (rot_x(-side * pose.abduct[i]) * down_swung(pose.arm[i] + pose.elbow[i]));
        let wrist = elbow + fore_dir * 0.26 * h;
        prims.push(cap(shoulder, elbow, 0.05, M::Shirt(outfit.shirt)));
        prims.push(cap(elbow, wrist, 0.04, M::Skin(outfit.skin)));
        prims.push(cap(wrist, wrist + fore_dir * 0.06 * h, 0.035, M::Skin(outfit.skin)));
    }
    let neck0 = up(Vec3::new(0.0, 0.0, 1.47 * h));
    let neck1 = up(Vec3::new(0.0, 0.0, 1.57 * h));
    prims.push(cap(neck0, neck1, 0.05, M::Skin(outfit.skin)));
    prims.push(Prim {
        shape: Shape::Ellipsoid {
            centre: to_world(up(Vec3::new(0.01 * h, 0.0, 1.66 * h))),
            rotation: world * upper * rot_z(pose.head_yaw),
            radii: Vec3::new(0.10, 0.085, 0.115) * h,
        },
        material: M::Head(outfit.skin),
    });
    prims
}

/// A closed path on the floor, walked at constant speed; headings blend over `TURN_M` at corners.
#[derive(Clone, Debug)]
pub struct FloorPath {
    /// Corner points (x, y), metres; the path returns from the last to the first.
    pub points: Vec<[f64; 2]>,
}

/// Distance over which a walker turns at a corner, metres.
const TURN_M: f64 = 0.35;

fn angle_lerp(a: f64, b: f64, s: f64) -> f64 {
    let mut d = (b - a).rem_euclid(TAU);
    if d > PI {
        d -= TAU;
    }
    a + d * s
}

impl FloorPath {
    fn segments(&self) -> Vec<([f64; 2], [f64; 2], f64, f64)> {
        let n = self.points.len();
        (0..n)
            .map(|i| {
                let (a, b) = (self.points[i], self.points[(i + 1) % n]);
                let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
                (a, b, dx.hypot(dy), dy.atan2(dx))
            })
            .collect()
    }

    /// Position and heading at arc length `s` (wrapping).
    pub fn at(&self, s: f64) -> ([f64; 2], f64) {
        let segs = self.segments();
        let total: f64 = segs.iter().map(|g| g.2).sum();
        if total <= 0.0 {
            return (self.points.first().copied().unwrap_or([0.0, 0.0]), 0.0);
        }
        let mut s = s.rem_euclid(total);
        let n = segs.len();
        for (i, &(a, b, len, yaw)) in segs.iter().enumerate() {
            if s <= len || i + 1 == n {
                let f = (s / len).clamp(0.0, 1.0);
                let p = [a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f];
                let (prev, next) = (segs[(i + n - 1) % n].3, segs[(i + 1) % n].3);
                let r = TURN_M.min(len / 2.0);
                let heading = if len - s < r {
                    angle_lerp(yaw, next, 0.5 * (1.0 - (len - s) / r))
                } else if s < r {
                    angle_lerp(prev, yaw, 0.5 + 0.5 * s / r)
                } else {
                    yaw
                };
                return (p, heading);
            }
            s -= len;
        }
        (self.points[0], 0.0)
    }
}

/// A walking person. With `pushing`, the arms reach forward and a box slides ahead of them.
#[derive(Clone, Debug)]
pub struct Walker {
    /// Floor path.
    pub path: FloorPath,
    /// Walking speed, m/s.
    pub speed_mps: f64,
    /// Arc length at t = 0, metres.
    pub start_m: f64,
    /// Look.
    pub outfit: Outfit,
    /// Pushes a box ahead and pulls it back (the box gets label `label + 1`); the pusher faces
    /// along the path's first leg throughout.
    pub pushing: bool,
}

impl Walker {
    fn objects(&self, t_s: f64, label: u8) -> Vec<Object> {
        let h = self.outfit.height_m / 1.75;
        let s = self.start_m + self.speed_mps * t_s;
        let ([x, y], mut yaw) = self.path.at(s);
        // One gait cycle (two steps) per 1.4 m scaled by height.
        let mut phase = TAU * s / (1.4 * h);
        if self.pushing {
            // A box pusher keeps facing along the first leg of the path: pushing out, pulling
            // back (walking backwards, the gait runs in reverse), never turning with the box.
            let (a, b) = (self.path.points[0], self.path.points.get(1).copied().unwrap_or(self.path.points[0]));
            yaw = (b[1] - a[1]).atan2(b[0] - a[0]);
            let along = (x - a[0]) * yaw.cos() + (y - a[1]) * yaw.sin();
            phase = TAU * along / (1.4 * h);
        }
        let amp = if self.pushing { 0.3 } else { 0.42 };
        let mut pose = BodyPose::default();
        for (i, ph) in [phase, phase + PI].into_iter().enumerate() {
            pose.thigh[i] = amp * ph.sin();
            pose.knee[i] = 0.1 + 0.65 * ph.cos().max(0.0).powi(2);
            if self.pushing {
                // Leaning onto the box: hands down on its near top edge.
                pose.arm[i] = -0.1;
                pose.elbow[i] = 0.35;
                pose.abduct[i] = 0.05;
            } else {
                pose.arm[i] = -0.35 * ph.sin();
                pose.elbow[i] = 0.25 + 0.2 * (-ph.sin()).max(0.0);
                pose.abduct[i] = 0.08;
            }
        }
        // First guess of the hip height from the longer leg's vertical extent (refined below).
        let reach = |i: usize| 0.45 * h * pose.thigh[i].cos() + 0.43 * h * (pose.thigh[i] - pose.knee[i]).cos();
        pose.hip_z = reach(0).max(reach(1)) + 0.05 * h;
        pose.lean = if self.pushing { 0.45 } else { 0.04 };
        pose.head_yaw = 0.25 * (0.3 * t_s + self.start_m).sin();
        let pos = Vec3::new(x, y, 0.0);
        // Lift (or lower) the body so the lowest point, the stance foot, is on the floor.
        let person = Object::new(label, body(&pose, &self.outfit, pos, yaw));
        let lift = rodyn_geom::Se3::new(rodyn_geom::So3::identity(), Vec3::new(0.0, 0.0, -person.bounds.min.z));
        let mut out = vec![person.transformed(&lift)];
        if self.pushing {
            let fwd = rot_z(yaw) * Vec3::x();
            let c = pos + fwd * (0.62 * h) + Vec3::new(0.0, 0.0, 0.26);
            out.push(Object::new(
                label + 1,
                vec![Prim::yawed_box([c.x, c.y, c.z], [0.2, 0.27, 0.26], yaw, M::Cardboard)],
            ));
        }
        out
    }
}

/// A seated person moving the upper body: leaning, twisting, gesturing, turning the head.
#[derive(Clone, Debug)]
pub struct Sitter {
    /// Seat position (x, y), seat height and facing yaw.
    pub seat: crate::room::Seat,
    /// Look.
    pub outfit: Outfit,
    /// Phase offset of the movements, radians.
    pub phase: f64,
}

impl Sitter {
    fn objects(&self, t_s: f64, label: u8) -> Vec<Object> {
        let h = self.outfit.height_m / 1.75;
        let w = t_s + self.phase;
        let mut pose = BodyPose { hip_z: self.seat.height + 0.075 * h, ..Default::default() };
        pose.thigh = [PI / 2.0 - 0.05, PI / 2.0 + 0.05];
        pose.knee = [PI / 2.0 - 0.1, PI / 2.0];
        pose.lean = 0.15 + 0.25 * (0.9 * w).sin();
        pose.twist = 0.35 * (0.55 * w + 1.0).sin();
        pose.head_yaw = 0.5 * (0.7 * w + 2.0).sin();
        pose.arm = [0.6 + 0.5 * (1.3 * w).sin(), 0.4 + 0.4 * (1.1 * w + 1.5).sin()];
        pose.elbow = [1.0 + 0.4 * (1.7 * w).sin(), 0.9 + 0.3 * (1.2 * w + 0.4).sin()];
        pose.abduct = [0.15 + 0.1 * (0.8 * w).sin(), 0.12];
        // Body origin: below the pelvis, which sits at the back of the seat.
        let fwd = rot_z(self.seat.yaw) * Vec3::x();
        let pos = Vec3::new(self.seat.xy[0], self.seat.xy[1], 0.0) - fwd * 0.12;
        vec![Object::new(label, body(&pose, &self.outfit, pos, self.seat.yaw))]
    }
}

/// A balloon floating and bouncing on its string.
#[derive(Clone, Debug)]
pub struct Balloon {
    /// Centre of its wandering, floor plan (x, y), metres.
    pub centre_xy: [f64; 2],
    /// Phase offset, radians.
    pub phase: f64,
}

impl Balloon {
    fn objects(&self, t_s: f64, label: u8) -> Vec<Object> {
        let w = t_s + self.phase;
        let c = Vec3::new(
            self.centre_xy[0] + 0.7 * (0.45 * w).sin(),
            self.centre_xy[1] + 0.4 * (0.7 * w + 0.5).sin(),
            0.9 + 0.8 * (1.1 * w).sin().abs(),
        );
        let r = Vec3::new(0.19, 0.19, 0.22);
        let tilt = rot_z(0.3 * w) * rot_y(0.2 * (1.3 * w).sin());
        let bottom = c - tilt * Vec3::new(0.0, 0.0, r.z);
        vec![Object::new(
            label,
            vec![
                Prim { shape: Shape::Ellipsoid { centre: c, rotation: tilt, radii: r }, material: M::Balloon },
                Prim {
                    shape: Shape::Capsule { a: bottom, b: bottom - Vec3::new(0.0, 0.0, 0.6), radius: 0.005 },
                    material: M::String,
                },
            ],
        )]
    }
}

/// Anything that moves.
#[derive(Clone, Debug)]
pub enum Actor {
    /// A walking (or pushing) person.
    Walker(Walker),
    /// A seated person.
    Sitter(Sitter),
    /// A balloon.
    Balloon(Balloon),
}

impl Actor {
    /// Mask labels this actor uses, from `first`, with a name for each.
    pub fn labels(&self, first: u8) -> Vec<(u8, &'static str)> {
        match self {
            Actor::Walker(w) if w.pushing => vec![(first, "person (pushing)"), (first + 1, "pushed box")],
            Actor::Walker(_) => vec![(first, "person (walking)")],
            Actor::Sitter(_) => vec![(first, "person (sitting)")],
            Actor::Balloon(_) => vec![(first, "balloon")],
        }
    }

    /// The actor's objects at time `t_s`, labelled from `first`.
    pub fn objects(&self, t_s: f64, first: u8) -> Vec<Object> {
        match self {
            Actor::Walker(w) => w.objects(t_s, first),
            Actor::Sitter(s) => s.objects(t_s, first),
            Actor::Balloon(b) => b.objects(t_s, first),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn path_wraps_and_turns_smoothly() {
        let p = FloorPath { points: vec![[0.0, 0.0], [2.0, 0.0], [2.0, 1.0]] };
        let (a, h) = p.at(1.0);
        assert!((a[0] - 1.0).abs() < 1e-12 && a[1].abs() < 1e-12 && h.abs() < 1e-12);
        let total = 3.0 + 5f64.sqrt();
        let (b, _) = p.at(1.0 + total);
        assert!((b[0] - 1.0).abs() < 1e-9);
        // Heading changes continuously through the corner at (2, 0): no step (the shortest
        // signed angle between consecutive headings) of either sign above MAX_STEP_RAD, and the
        // steps add up to the corner's quarter turn.
        const MAX_STEP_RAD: f64 = 0.1; // a quarter turn over 2 TURN_M = 0.7 m is 0.022 rad per cm
        let mut last = p.at(1.5).1;
        let mut turned = 0.0;
        for k in 1..=100 {
            let h = p.at(1.5 + k as f64 * 0.01).1;
            let step = angle_lerp(last, h, 1.0) - last;
            assert!(step.abs() < MAX_STEP_RAD, "heading jumps by {step} rad at step {k}");
            turned += step;
            last = h;
        }
        assert!((turned - std::f64::consts::FRAC_PI_2).abs() < 1e-9, "turned {turned} rad");
    }

    #[test]
    fn walker_feet_touch_the_floor() {
        let w = Walker {
            path: FloorPath { points: vec![[0.0, 0.0], [3.0, 0.0]] },
            speed_mps: 1.0,
            start_m: 0.0,
            outfit: Outfit { height_m: 1.75, shirt: 0, trousers: 0, skin: 0 },
            pushing: false,
        };
        for k in 0..30 {
            let o = &w.objects(k as f64 * 0.1, 1)[0];
            assert!(o.bounds.min.z.abs() < 0.02, "lowest point {} m", o.bounds.min.z);
            assert!((o.bounds.max.z - 1.78).abs() < 0.06, "top {} m", o.bounds.max.z);
        }
    }
}
