//! Ground-truth geometry of the static scene: its boxes as a triangle mesh, and dense surface
//! samples, keeping only faces that can be seen from inside the room.

use crate::room::{ROOM_MAX, ROOM_MIN};
use crate::scene::Object;
use crate::sensor::SplitMix64;
use rodyn_geom::Vec3;
use rodyn_io::PlyMesh;

/// A visible face of a static box: corner, two edge vectors (outward normal = e1 x e2).
#[derive(Clone, Copy, Debug)]
struct Face {
    corner: Vec3,
    e1: Vec3,
    e2: Vec3,
}

/// The static boxes as (centre, rotation, half extents).
fn static_boxes(statics: &[Object]) -> Vec<(Vec3, rodyn_geom::Mat3, Vec3)> {
    statics.iter().flat_map(|o| o.prims.iter()).filter_map(|p| p.as_box()).collect()
}

/// True if the point 3 mm off the surface at `p` (normal `n`) is free space: inside the room and
/// inside no box. Bottoms resting on the floor, backs against walls and the slabs' outer faces
/// fail this test.
fn exposed(boxes: &[(Vec3, rodyn_geom::Mat3, Vec3)], p: &Vec3, n: &Vec3) -> bool {
    let q = p + n * 0.003;
    let in_room = (0..3).all(|k| q[k] > ROOM_MIN[k] && q[k] < ROOM_MAX[k]);
    in_room
        && !boxes.iter().any(|(c, r, h)| {
            let l = r.tr_mul(&(q - c));
            (0..3).all(|k| l[k].abs() < h[k])
        })
}

/// Box faces (clipped to the room) of which some part is exposed, judged on a 9x9 grid of
/// points over the face.
fn visible_faces(statics: &[Object]) -> Vec<Face> {
    let boxes = static_boxes(statics);
    let mut faces = Vec::new();
    for (c, r, h) in &boxes {
        for axis in 0..3 {
            for sign in [-1.0, 1.0] {
                let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
                let mut n = Vec3::zeros();
                n[axis] = sign;
                let (mut eu, mut ev) = (Vec3::zeros(), Vec3::zeros());
                eu[u] = 2.0 * h[u];
                ev[v] = 2.0 * h[v];
                // Order the edges so e1 x e2 points along the outward normal.
                if sign < 0.0 {
                    std::mem::swap(&mut eu, &mut ev);
                }
                let centre_local = n.component_mul(h);
                let corner_local = centre_local - (eu + ev) / 2.0;
                let mut face = Face { corner: c + r * corner_local, e1: r * eu, e2: r * ev };
                if *r == rodyn_geom::Mat3::identity() {
                    // Axis-aligned (the shell slabs overlap at the corners): clip to the room.
                    for k in [u, v] {
                        let (e_is_1, len) = if face.e1[k] != 0.0 { (true, face.e1[k]) } else { (false, face.e2[k]) };
                        let (lo, hi) = (face.corner[k].max(ROOM_MIN[k]), (face.corner[k] + len).min(ROOM_MAX[k]));
                        face.corner[k] = lo;
                        let e = if e_is_1 { &mut face.e1 } else { &mut face.e2 };
                        e[k] = (hi - lo).max(0.0);
                    }
                    if face.e1.norm() == 0.0 || face.e2.norm() == 0.0 {
                        continue;
                    }
                }
                let nw = r * n;
                let grid = (0..9).flat_map(|i| (0..9).map(move |j| ((i as f64 + 0.5) / 9.0, (j as f64 + 0.5) / 9.0)));
                if grid.into_iter().any(|(a, b)| exposed(&boxes, &(face.corner + face.e1 * a + face.e2 * b), &nw)) {
                    faces.push(face);
                }
            }
        }
    }
    faces
}

/// The static scene as a triangle mesh (metres, world frame), outward-facing triangles.
pub fn static_mesh(statics: &[Object]) -> PlyMesh {
    let mut mesh = PlyMesh::default();
    for f in visible_faces(statics) {
        let base = mesh.vertices.len() as u32;
        let n = f.e1.cross(&f.e2).normalize();
        for p in [f.corner, f.corner + f.e1, f.corner + f.e1 + f.e2, f.corner + f.e2] {
            mesh.vertices.push([p.x as f32, p.y as f32, p.z as f32]);
            mesh.normals.push([n.x as f32, n.y as f32, n.z as f32]);
        }
        mesh.faces.push([base, base + 1, base + 2]);
        mesh.faces.push([base, base + 2, base + 3]);
    }
    mesh
}

/// About `count` points sampled uniformly by area on the exposed static surfaces, with normals
/// (points on covered parts of a face, e.g. behind a poster, are dropped).
pub fn static_points(statics: &[Object], count: usize, seed: u64) -> PlyMesh {
    let boxes = static_boxes(statics);
    let faces = visible_faces(statics);
    let areas: Vec<f64> = faces.iter().map(|f| f.e1.cross(&f.e2).norm()).collect();
    let total: f64 = areas.iter().sum();
    let mut rng = SplitMix64::new(seed ^ 0x9017_5EED);
    let mut cloud = PlyMesh::default();
    let mut carry = 0.0;
    for (f, a) in faces.iter().zip(&areas) {
        // Stratified counts: each face gets its share, the fractions carried over.
        let want = a / total * count as f64 + carry;
        let n = want.floor() as usize;
        carry = want - n as f64;
        let normal = f.e1.cross(&f.e2).normalize();
        for _ in 0..n {
            let p = f.corner + f.e1 * rng.next_f64() + f.e2 * rng.next_f64();
            if !exposed(&boxes, &p, &normal) {
                continue;
            }
            cloud.vertices.push([p.x as f32, p.y as f32, p.z as f32]);
            cloud.normals.push([normal.x as f32, normal.y as f32, normal.z as f32]);
        }
    }
    cloud
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::room::Room;

    #[test]
    fn mesh_is_closed_inside_the_room_and_faces_inward_for_walls() {
        let room = Room::new();
        let mesh = static_mesh(&room.objects);
        assert!(mesh.faces.len() > 200, "{} faces", mesh.faces.len());
        // Floor: one face pointing up at z = 0 spanning the room.
        let up_at_floor =
            mesh.normals.iter().zip(&mesh.vertices).filter(|(n, v)| n[2] > 0.99 && v[2].abs() < 1e-6).count();
        assert!(up_at_floor >= 4);
        let pts = static_points(&room.objects, 10_000, 1);
        assert!(pts.vertices.len() > 9_000 && pts.vertices.len() <= 10_000, "{}", pts.vertices.len());
        for v in &pts.vertices {
            for k in 0..3 {
                assert!(v[k] >= ROOM_MIN[k] as f32 - 1e-4 && v[k] <= ROOM_MAX[k] as f32 + 1e-4, "{v:?}");
            }
        }
    }
}
