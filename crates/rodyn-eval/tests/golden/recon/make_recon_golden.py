#!/usr/bin/env python3
"""Golden data of rodyn's reconstruction-metrics cross-check (../../recon_crosscheck.rs).

Makes a small mesh pair, point sets and cameras, and computes with trimesh, SciPy and Open3D
(independently of rodyn) what rodyn's functions must give:

1. point-to-mesh distances of fixed query points (trimesh.proximity.closest_point), against
   rodyn_eval::distances_to_mesh;
2. the metrics of two fixed point sets (exact nearest neighbours with scipy.spatial.cKDTree
   and with Open3D's compute_point_cloud_distance), against rodyn_eval::point_metrics;
3. the whole protocol (200,000 area-weighted samples per surface, trimesh.sample and Open3D's
   sample_points_uniformly), over 10 seeds, against rodyn_eval::reconstruction_metrics (whose
   random numbers differ: agreement within the seeds' spread);
4. culling of the estimate from three cameras, against rodyn_eval::visible_faces: frustum only
   (the same test: in front, projected into the image); with occlusion by rodyn's rule (the
   four pixel centres around a vertex) on depth images ray-cast by Open3D's RaycastingScene;
   and with occlusion decided instead by casting a ray to each vertex (trimesh.ray);
5. one of those depth images (160x120), against rodyn_eval::render_depth.

Run from anywhere; writes next to itself:
    python3 -m venv /tmp/reconenv && /tmp/reconenv/bin/pip install trimesh==5.2.5 scipy==1.17.1 \
        numpy==2.4.6 rtree==1.4.1 open3d==0.20.0   # Open3D also needs Debian's libusb-1.0-0
    (echo '$ python make_recon_golden.py'; /tmp/reconenv/bin/python make_recon_golden.py) | tee output.txt
"""

import os
import struct
import sys

import numpy as np
import open3d as o3d
import scipy
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

HERE = os.path.dirname(os.path.abspath(__file__))
SAMPLES = 200_000
SEEDS = range(10)
FIXED_POINTS = 5_000
QUERY_POINTS = 2_000
THRESHOLDS = [0.05, 0.01]
# Camera of the culling check (as camera.toml): 640x480, f = 500 px, centred.
W, H, F, CX, CY = 640, 480, 500.0, 319.5, 239.5
NEAR_M = 0.01
OCCLUSION_TOL_M = 0.03


def f32(a):
    """Rounds to float32 values (what a float PLY and rodyn's PlyMesh hold), kept as float64."""
    return np.asarray(a, dtype=np.float32).astype(np.float64)


def write_ply(path, vertices, faces):
    v = np.asarray(vertices, dtype="<f4")
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment made by make_recon_golden.py\n"
        f"element vertex {len(v)}\nproperty float x\nproperty float y\nproperty float z\n"
        f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    with open(path, "wb") as out:
        out.write(header.encode())
        out.write(v.tobytes())
        for f in faces:
            out.write(struct.pack("<Biii", 3, *map(int, f)))


def write_points(path, pts):
    # float32 values printed with 9 significant digits: read back exactly (as float64) by rodyn.
    np.savetxt(path, np.asarray(pts, dtype=np.float32), fmt="%.9g")


def make_meshes():
    rng = np.random.default_rng(2024)
    # Ground truth: a sphere (r 0.5 m) resting on a floor slab (2 m x 2 m x 10 cm); the slab is
    # axis-aligned, so many samples share coordinates (ties in the nearest-neighbour search), and
    # thick enough that its underside is hidden well beyond the 3 cm occlusion tolerance.
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    sphere.apply_translation([0.0, 0.0, 0.5])
    floor = trimesh.creation.box(extents=[2.0, 2.0, 0.1])
    floor.apply_translation([0.0, 0.0, -0.05])
    # Split into 12 * 4^3 triangles, so that a camera's frustum cuts through it.
    for _ in range(3):
        floor = floor.subdivide()
    gt = trimesh.util.concatenate([sphere, floor])
    # Estimate: the sphere with 4 mm vertex noise, 1 cm off along x and its top cap missing; the
    # floor 5 mm high; a spurious blob (r 8 cm) 40 cm off the sphere.
    s = sphere.copy()
    s.vertices = s.vertices + rng.normal(0.0, 0.004, s.vertices.shape) + [0.01, 0.0, 0.0]
    keep = s.triangles_center[:, 2] < 0.85
    s.update_faces(keep)
    s.remove_unreferenced_vertices()
    fl = floor.copy()
    fl.apply_translation([0.0, 0.0, 0.005])
    blob = trimesh.creation.icosphere(subdivisions=2, radius=0.08)
    blob.apply_translation([0.9, 0.0, 0.3])
    est = trimesh.util.concatenate([s, fl, blob])
    for m in (gt, est):
        m.vertices = f32(m.vertices)
    return gt, est


def metrics(est_pts, gt_pts, t):
    d_est = cKDTree(gt_pts).query(est_pts)[0]
    d_gt = cKDTree(est_pts).query(gt_pts)[0]
    return summarise(d_est, d_gt, t)


def summarise(d_est, d_gt, t):
    p, r = float(np.mean(d_est < t)), float(np.mean(d_gt < t))
    return {
        "accuracy_m": float(np.mean(d_est)),
        "completion_m": float(np.mean(d_gt)),
        "precision": p,
        "recall": r,
        "f_score": 2 * p * r / (p + r) if p + r > 0 else 0.0,
    }


def o3d_mesh(m):
    return o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(m.vertices), o3d.utility.Vector3iVector(m.faces))


def o3d_cloud(pts):
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(pts, dtype=np.float64)))


def o3d_metrics(est_pcd, gt_pcd, t):
    d_est = np.asarray(est_pcd.compute_point_cloud_distance(gt_pcd))
    d_gt = np.asarray(gt_pcd.compute_point_cloud_distance(est_pcd))
    return summarise(d_est, d_gt, t)


def look_at(position, target):
    """world_from_cam rotation: z forward, x right, y down, world z up."""
    z = np.asarray(target, float) - position
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def cameras():
    poses = []
    # Near enough that each sees only part of the floor (and the third of the sphere).
    for k, (angle, dist, height) in enumerate([(-20.0, 1.4, 0.9), (60.0, 1.4, 1.1), (150.0, 1.0, 0.6)]):
        angle = np.radians(angle)
        position = np.array([dist * np.cos(angle), dist * np.sin(angle), height])
        q = Rotation.from_matrix(look_at(position, [0.0, 0.0, 0.4])).as_quat()  # x y z w
        poses.append((float(k), position, q / np.linalg.norm(q)))
    return poses


def raycast_depth(mesh, position, r, w, h, f, cx, cy):
    """Depth image (0 where nothing is hit) by Open3D's ray casting through every pixel centre."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(mesh.vertices.astype(np.float32)), o3d.core.Tensor(mesh.faces.astype(np.uint32))
    )
    ys, xs = np.mgrid[0:h, 0:w]
    dirs_cam = np.stack([(xs - cx) / f, (ys - cy) / f, np.ones_like(xs, float)], axis=-1)
    # Directions with camera z = 1: the hit distance is the depth.
    dirs = dirs_cam.reshape(-1, 3) @ r.T
    rays = np.concatenate([np.repeat(position[None, :], len(dirs), axis=0), dirs], axis=1).astype(np.float32)
    t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().reshape(h, w)
    t[~np.isfinite(t) | (t < NEAR_M)] = 0.0
    return t


def depth_visible_vertices(mesh, position, r, depth):
    """rodyn's rule, on a depth image made by someone else: in front, inside the image, and at
    one of the four pixel centres around the projection nothing or a surface no nearer than the
    vertex's depth less the tolerance."""
    p_cam = (mesh.vertices - position) @ r
    z = p_cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = F * (p_cam[:, 0] / z) + CX
        v = F * (p_cam[:, 1] / z) + CY
    out = np.zeros(len(mesh.vertices), bool)
    for i in np.nonzero((z >= NEAR_M) & (u >= -0.5) & (v >= -0.5) & (u < W - 0.5) & (v < H - 0.5))[0]:
        x0, y0 = int(min(max(np.floor(u[i]), 0), W - 1)), int(min(max(np.floor(v[i]), 0), H - 1))
        x1, y1 = min(x0 + 1, W - 1), min(y0 + 1, H - 1)
        d = depth[[y0, y0, y1, y1], [x0, x1, x0, x1]].astype(np.float64)
        out[i] = bool(np.any((d == 0.0) | (d >= z[i] - OCCLUSION_TOL_M)))
    return out


def ray_visible_vertices(mesh, position, r):
    """Vertices a camera at `position` with rotation `r` (world_from_cam) sees: in front, inside
    the image, and the first hit of the ray from the camera centre through the vertex is at
    least its depth less the tolerance."""
    p_cam = (mesh.vertices - position) @ r
    z = p_cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = F * (p_cam[:, 0] / z) + CX
        v = F * (p_cam[:, 1] / z) + CY
    seen = (z >= NEAR_M) & (u >= -0.5) & (v >= -0.5) & (u < W - 0.5) & (v < H - 0.5)
    idx = np.nonzero(seen)[0]
    dirs = mesh.vertices[idx] - position
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    locations, ray_index, _ = mesh.ray.intersects_location(
        np.repeat(position[None, :], len(idx), axis=0), dirs, multiple_hits=True
    )
    first = np.full(len(idx), np.inf)
    hit_depth = (locations - position) @ r[:, 2]
    np.minimum.at(first, ray_index, hit_depth)
    visible = first >= z[idx] - OCCLUSION_TOL_M
    out = np.zeros(len(mesh.vertices), bool)
    out[idx[visible]] = True
    return seen, out


def main():
    print(f"trimesh {trimesh.__version__}, scipy {scipy.__version__}, numpy {np.__version__}, open3d {o3d.__version__}")
    gt, est = make_meshes()
    write_ply(os.path.join(HERE, "gt.ply"), gt.vertices, gt.faces)
    write_ply(os.path.join(HERE, "est.ply"), est.vertices, est.faces)
    print(f"gt.ply: {len(gt.vertices)} vertices, {len(gt.faces)} faces, area {gt.area:.6f} m^2")
    print(f"est.ply: {len(est.vertices)} vertices, {len(est.faces)} faces, area {est.area:.6f} m^2")
    golden = {"gt_area_m2": gt.area, "est_area_m2": est.area}

    # 1. Point-to-mesh distances of fixed points: near the surfaces and anywhere in the box.
    rng = np.random.default_rng(7)
    near, _ = trimesh.sample.sample_surface(gt, QUERY_POINTS // 2, seed=8)
    near = near + rng.normal(0.0, 0.05, near.shape)
    box = rng.uniform([-1.2, -1.2, -0.3], [1.2, 1.2, 1.3], (QUERY_POINTS - len(near), 3))
    queries = f32(np.concatenate([near, box]))
    write_points(os.path.join(HERE, "query_points.txt"), queries)
    _, dist, _ = trimesh.proximity.closest_point(gt, queries)
    np.savetxt(os.path.join(HERE, "query_distances_trimesh.txt"), dist, fmt="%.17g")
    print(f"query points: {len(queries)}, distance to gt: mean {dist.mean():.9f} m, max {dist.max():.9f} m")

    # 2. Fixed point sets (float32 values, as written).
    est_pts = f32(trimesh.sample.sample_surface(est, FIXED_POINTS, seed=11)[0])
    gt_pts = f32(trimesh.sample.sample_surface(gt, FIXED_POINTS, seed=12)[0])
    write_points(os.path.join(HERE, "est_points.txt"), est_pts)
    write_points(os.path.join(HERE, "gt_points.txt"), gt_pts)
    for t in THRESHOLDS:
        for name, m in [("scipy", metrics(est_pts, gt_pts, t)), ("open3d", o3d_metrics(o3d_cloud(est_pts), o3d_cloud(gt_pts), t))]:
            print(f"fixed points, t = {t}, {name}: {m}")
            for k, val in m.items():
                golden[f"fixed.{name}.t{t}.{k}"] = val

    # 3. The protocol, 200,000 samples per surface, several seeds.
    for name in ["trimesh", "open3d"]:
        runs = []
        for seed in SEEDS:
            if name == "trimesh":
                e = trimesh.sample.sample_surface(est, SAMPLES, seed=2 * seed)[0]
                g = trimesh.sample.sample_surface(gt, SAMPLES, seed=2 * seed + 1)[0]
                runs.append(metrics(e, g, 0.05))
            else:
                o3d.utility.random.seed(seed)
                e = o3d_mesh(est).sample_points_uniformly(number_of_points=SAMPLES)
                g = o3d_mesh(gt).sample_points_uniformly(number_of_points=SAMPLES)
                runs.append(o3d_metrics(e, g, 0.05))
        for k in runs[0]:
            vals = np.array([r[k] for r in runs])
            golden[f"protocol.{name}.mean.{k}"] = float(vals.mean())
            golden[f"protocol.{name}.std.{k}"] = float(vals.std(ddof=1))
            print(f"protocol {name} {k}: mean {vals.mean():.9f}, std {vals.std(ddof=1):.3e} over {len(runs)} seeds")

    # 4. Culling of the estimate from three cameras, by ray casting.
    poses = cameras()
    with open(os.path.join(HERE, "cameras.txt"), "w") as out:
        out.write("# timestamp tx ty tz qx qy qz qw (world_from_cam), made by make_recon_golden.py\n")
        for stamp, position, q in poses:
            out.write(" ".join(f"{x:.17g}" for x in [stamp, *position, *q]) + "\n")
    with open(os.path.join(HERE, "camera.toml"), "w") as out:
        out.write(f"# camera of cameras.txt, made by make_recon_golden.py\nwidth = {W}\nheight = {H}\n")
        out.write(f"fx = {F}\nfy = {F}\ncx = {CX}\ncy = {CY}\n")
    in_view = np.zeros(len(est.vertices), bool)
    seen = np.zeros(len(est.vertices), bool)
    seen_o3d = np.zeros(len(est.vertices), bool)
    for k, (_, position, q) in enumerate(poses):
        r = Rotation.from_quat(q).as_matrix()
        a, b = ray_visible_vertices(est, position, r)
        in_view |= a
        seen |= b
        seen_o3d |= depth_visible_vertices(est, position, r, raycast_depth(est, position, r, W, H, F, CX, CY))
        if k == 0:
            # A small depth image for the rasteriser check: 160x120, f = 125 px.
            small = raycast_depth(est, position, r, 160, 120, 125.0, 79.5, 59.5).astype("<f4")
            small.tofile(os.path.join(HERE, "depth_cam0_160x120.f32"))
            print(f"depth_cam0_160x120.f32: {int((small > 0).sum())} of {small.size} pixels hit")
    for name, vis in [("frustum", in_view), ("rays", seen), ("o3d_depth", seen_o3d)]:
        kept = vis[est.faces].all(axis=1)
        np.savetxt(os.path.join(HERE, f"cull_kept_{name}.txt"), kept.astype(int), fmt="%d")
        golden[f"cull.{name}.kept_faces"] = int(kept.sum())
        print(f"culling ({name}): {int(vis.sum())} of {len(vis)} vertices seen, {int(kept.sum())} of {len(kept)} faces kept")

    with open(os.path.join(HERE, "golden.txt"), "w") as out:
        out.write("# name value (metres, fractions, square metres), made by make_recon_golden.py\n")
        for k, val in golden.items():
            out.write(f"{k} {float(val)!r}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
