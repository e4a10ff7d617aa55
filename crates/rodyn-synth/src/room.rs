//! The furnished room: the static scene of every preset.
//!
//! World frame: z up, floor at z = 0, metres. The room spans x in [-3, 3], y in [-2.5, 3],
//! z in [0, 2.7]; the cameras of the presets stand near y = -1.8 looking towards +y (the back wall
//! with the door), so its far corners lie beyond the ~5 m depth range, as in real rooms.
//! Everything static is made of boxes, so `gt/static_mesh.ply` is exact.

use crate::prim::Prim;
use crate::scene::{Object, STATIC_LABEL};
use crate::texture::Material as M;

/// Interior of the room: `[min, max]` corners.
pub const ROOM_MIN: [f64; 3] = [-3.0, -2.5, 0.0];
/// See [`ROOM_MIN`].
pub const ROOM_MAX: [f64; 3] = [3.0, 3.0, 2.7];

/// A chair's seat centre on the floor plan and the direction its sitter faces (yaw, radians
/// from +x).
#[derive(Clone, Copy, Debug)]
pub struct Seat {
    /// Seat centre x, y, metres.
    pub xy: [f64; 2],
    /// Seat height, metres.
    pub height: f64,
    /// Facing direction of a person sitting on it, radians from +x.
    pub yaw: f64,
}

/// The room's static objects and its seats.
#[derive(Clone, Debug)]
pub struct Room {
    /// Static objects.
    pub objects: Vec<Object>,
    /// Chairs people may sit on.
    pub seats: Vec<Seat>,
}

fn table(x0: f64, y0: f64, x1: f64, y1: f64, h: f64) -> Vec<Prim> {
    let mut p = vec![Prim::aabb_box([x0, y0, h - 0.04], [x1, y1, h], M::TableWood)];
    let l = 0.05;
    for (x, y) in
        [(x0 + 0.04, y0 + 0.04), (x1 - 0.04 - l, y0 + 0.04), (x0 + 0.04, y1 - 0.04 - l), (x1 - 0.04 - l, y1 - 0.04 - l)]
    {
        p.push(Prim::aabb_box([x, y, 0.0], [x + l, y + l, h - 0.04], M::Metal));
    }
    p
}

/// A chair whose back is behind a sitter facing -y (towards the cameras).
fn chair(x: f64, y: f64, fabric: u8) -> Vec<Prim> {
    let mut p = vec![
        Prim::aabb_box([x - 0.22, y - 0.22, 0.42], [x + 0.22, y + 0.22, 0.46], M::Fabric(fabric)),
        Prim::aabb_box([x - 0.22, y + 0.18, 0.46], [x + 0.22, y + 0.22, 0.98], M::Fabric(fabric)),
    ];
    for (dx, dy) in [(-0.2, -0.2), (0.17, -0.2), (-0.2, 0.17), (0.17, 0.17)] {
        p.push(Prim::aabb_box([x + dx, y + dy, 0.0], [x + dx + 0.03, y + dy + 0.03, 0.42], M::Metal));
    }
    p
}

impl Room {
    /// The room of every preset.
    pub fn new() -> Self {
        let b = Prim::aabb_box;
        let [x0, y0, z0] = ROOM_MIN;
        let [x1, y1, z1] = ROOM_MAX;
        let t = 0.1;
        let mut objects = Vec::new();
        let mut add = |prims: Vec<Prim>| objects.push(Object::new(STATIC_LABEL, prims));
        // Shell: six slabs whose inner faces bound the room.
        add(vec![b([x0 - t, y0 - t, z0 - t], [x1 + t, y1 + t, z0], M::FloorPlanks)]);
        add(vec![b([x0 - t, y0 - t, z1], [x1 + t, y1 + t, z1 + t], M::CeilingTiles)]);
        add(vec![b([x0 - t, y0 - t, z0], [x0, y1 + t, z1], M::WallPlaster(0))]);
        add(vec![b([x1, y0 - t, z0], [x1 + t, y1 + t, z1], M::WallPlaster(1))]);
        add(vec![b([x0, y1, z0], [x1, y1 + t, z1], M::WallPlaster(2))]);
        add(vec![b([x0, y0 - t, z0], [x1, y0, z1], M::WallPlaster(3))]);
        // Door in the back wall, with its frame.
        add(vec![
            b([1.6, 2.97, 0.0], [2.5, 3.0, 2.05], M::Door),
            b([1.52, 2.94, 0.0], [1.6, 3.0, 2.13], M::DoorFrame),
            b([2.5, 2.94, 0.0], [2.58, 3.0, 2.13], M::DoorFrame),
            b([1.52, 2.94, 2.05], [2.58, 3.0, 2.13], M::DoorFrame),
        ]);
        // Desk with a monitor and a box on it.
        let mut desk = table(-1.7, 1.5, -0.1, 2.3, 0.76);
        desk.push(b([-1.25, 2.05, 0.76], [-0.65, 2.12, 1.14], M::Poster(3)));
        desk.push(b([-1.0, 2.12, 0.76], [-0.9, 2.2, 0.86], M::Metal));
        desk.push(Prim::yawed_box([-0.4, 1.75, 0.86], [0.12, 0.09, 0.1], 0.4, M::Cardboard));
        add(desk);
        // Small table.
        add(table(0.4, 0.25, 1.4, 0.85, 0.72));
        // Chairs behind the desk and the small table.
        add(chair(-0.9, 2.65, 0));
        add(chair(0.9, 1.2, 1));
        // Shelf against the left wall, with books.
        let mut shelf = vec![
            b([-3.0, 0.2, 0.0], [-2.65, 0.24, 1.9], M::ShelfWood),
            b([-3.0, 1.56, 0.0], [-2.65, 1.6, 1.9], M::ShelfWood),
        ];
        for z in [0.02, 0.5, 1.0, 1.45, 1.87] {
            shelf.push(b([-3.0, 0.24, z], [-2.65, 1.56, z + 0.03], M::ShelfWood));
        }
        shelf.push(b([-2.98, 0.26, 0.53], [-2.72, 1.2, 0.8], M::Books));
        shelf.push(b([-2.98, 0.5, 1.03], [-2.74, 1.54, 1.33], M::Books));
        shelf.push(b([-2.95, 0.3, 1.48], [-2.7, 0.9, 1.7], M::Cardboard));
        add(shelf);
        // Cabinet on the right wall with a box on top; boxes on the floor.
        add(vec![
            b([2.5, 0.0, 0.0], [3.0, 1.2, 1.0], M::ShelfWood),
            Prim::yawed_box([2.75, 0.5, 1.15], [0.2, 0.25, 0.15], 0.2, M::Cardboard),
        ]);
        add(vec![
            Prim::yawed_box([2.0, 2.2, 0.25], [0.3, 0.25, 0.25], 0.3, M::Cardboard),
            Prim::yawed_box([2.0, 2.2, 0.65], [0.2, 0.18, 0.15], -0.2, M::Cardboard),
        ]);
        add(vec![Prim::yawed_box([0.3, 2.6, 0.2], [0.2, 0.2, 0.2], -0.25, M::Cardboard)]);
        add(vec![Prim::yawed_box([-2.3, -1.0, 0.3], [0.3, 0.3, 0.3], 0.5, M::Cardboard)]);
        // Posters.
        add(vec![b([-0.4, 2.98, 1.2], [0.4, 3.0, 1.8], M::Poster(0))]);
        add(vec![b([2.98, -0.5, 1.1], [3.0, 0.3, 1.7], M::Poster(1))]);
        add(vec![b([-3.0, -1.5, 1.2], [-2.98, -0.7, 1.8], M::Poster(2))]);
        let seats = vec![
            Seat { xy: [-0.9, 2.65], height: 0.46, yaw: -std::f64::consts::FRAC_PI_2 },
            Seat { xy: [0.9, 1.2], height: 0.46, yaw: -std::f64::consts::FRAC_PI_2 },
        ];
        Self { objects, seats }
    }
}

impl Default for Room {
    fn default() -> Self {
        Self::new()
    }
}
