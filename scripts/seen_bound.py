#!/usr/bin/env python3
"""How much of the moving objects' pixels the keyframes' depth can show to be moving at all.

A dev script, not run in CI (numpy and pillow):

    python3 -m venv /tmp/cvenv && /tmp/cvenv/bin/pip install numpy pillow
    rodyn synth --composite ../shared/data/tum_fr1_rpy_250 --preset walking_xyz --out /tmp/comp
    /tmp/cvenv/bin/python scripts/seen_bound.py /tmp/comp --window 4

On a `rodyn synth` sequence (its gt/masks, groundtruth.txt and exact or sensor depth), for
every frame where moving objects cover at least --min-cover of the image: back-project every
--stride-th moving pixel with its depth under the ground-truth pose, and look at it from the
keyframes before the frame (every --keyframe-every-th frame; the last --window of them, 0 =
all). A keyframe *saw through* the point where its depth at the point's projection lies beyond
the point (by 2% + 5 cm, the seen-through record's margins). Only such pixels have geometric
evidence that something moved there: the seen-through part and the depth check need it, the
flow-warp mask aside. The rest must come from the segmentation network (or the flow warp).

Prints, per band of cover, the share of moving pixels (of those with depth, every --stride-th)
an earlier keyframe had in view and the share one saw through, each a mean over frames. It is
an upper bound on what the seen-through record can find: one keyframe is enough here (the record
needs two, `motion.seen.min_keyframes`), poses and depth are exact, and no voxel rounding.
Pixels are undistorted with camera.toml's k1 k2 p1 p2 k3 before back-projection and points
distorted again when projected (fr1's distortion moves a corner pixel by ~30 px).
"""
import argparse
import os
import sys
import tomllib

import numpy as np
from PIL import Image


def listing(path):
    """(timestamp, file) rows of a TUM list file."""
    rows = []
    with open(path) as f:
        for line in f:
            if line.startswith("#") or not line.strip():
                continue
            t, name = line.split()[:2]
            rows.append((float(t), name))
    return rows


def fail(message):
    sys.exit(f"seen_bound.py: {message}")


def distort(x, y, k):
    k1, k2, p1, p2, k3 = k
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    return (
        x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
        y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y,
    )


def undistort(xd, yd, k):
    """Inverts `distort` by fixed-point steps (enough for the TUM cameras' field of view)."""
    x, y = xd.copy(), yd.copy()
    for _ in range(40):
        ex, ey = distort(x, y, k)
        x, y = x - (ex - xd), y - (ey - yd)
    return x, y


def rotation(qx, qy, qz, qw):
    n = np.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    x, y, z, w = qx / n, qy / n, qz / n, qw / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("seq", help="a `rodyn synth` sequence (or composite) folder")
    ap.add_argument("--window", type=int, default=4, help="keyframes looked back (0 = all; 4, the flow window)")
    ap.add_argument("--keyframe-every", type=int, default=5)
    ap.add_argument("--min-cover", type=float, default=0.01)
    ap.add_argument("--stride", type=int, default=2, help="every n-th pixel in x and y")
    a = ap.parse_args()
    if a.stride < 1 or a.keyframe_every < 1:
        fail("--stride and --keyframe-every must be at least 1")
    seq = a.seq
    for need in ["camera.toml", "rgb.txt", "depth.txt", "groundtruth.txt", "gt/masks"]:
        if not os.path.exists(os.path.join(seq, need)):
            fail(f"{os.path.join(seq, need)} not found (not a `rodyn synth` sequence?)")
    cam_path = os.path.join(seq, "camera.toml")
    try:
        with open(cam_path, "rb") as f:
            cam = tomllib.load(f)
        fx, fy, cx, cy = (float(cam[key]) for key in ("fx", "fy", "cx", "cy"))
        dist = tuple(float(cam.get(key, 0.0)) for key in ("k1", "k2", "p1", "p2", "k3"))
        scale = float(cam.get("depth_scale", 5000.0))
    except (tomllib.TOMLDecodeError, KeyError, TypeError, ValueError) as e:
        fail(f"{cam_path}: {e!r} (needs fx, fy, cx, cy)")
    try:
        rgb = listing(os.path.join(seq, "rgb.txt"))
        depth_rows = listing(os.path.join(seq, "depth.txt"))
        gt = np.loadtxt(os.path.join(seq, "groundtruth.txt"), comments="#", ndmin=2)
    except ValueError as e:
        fail(f"{seq}: a list file is malformed: {e}")
    if not rgb or not depth_rows or gt.shape[0] == 0 or gt.shape[1] != 8:
        fail(f"{seq}: rgb.txt, depth.txt and groundtruth.txt (8 columns) must each have rows")
    depth_t = np.array([t for t, _ in depth_rows])

    def pose(t):
        g = gt[np.argmin(np.abs(gt[:, 0] - t))]
        m = np.eye(4)
        m[:3, :3] = rotation(*g[4:8])
        m[:3, 3] = g[1:4]
        return m

    cache = {}

    def depth(k):
        if k not in cache:
            path = os.path.join(seq, depth_rows[int(np.argmin(np.abs(depth_t - rgb[k][0])))][1])
            try:
                cache[k] = np.asarray(Image.open(path), dtype=np.float64) / scale
            except OSError as e:
                fail(f"{path}: {e}")
        return cache[k]

    poses = [pose(t) for t, _ in rgb]
    h, w = depth(0).shape
    s = a.stride
    vv, uu = np.mgrid[0:h:s, 0:w:s]
    # Undistorted normalised coordinates of the sampled pixels.
    ray_x, ray_y = undistort((uu - cx) / fx, (vv - cy) / fy, dist)
    rows = []
    for k, (_, name) in enumerate(rgb):
        mask_path = os.path.join(seq, "gt/masks", os.path.basename(name))
        if not os.path.exists(mask_path):
            continue
        try:
            g = np.asarray(Image.open(mask_path)) > 0
        except OSError as e:
            fail(f"{mask_path}: {e}")
        if g.shape != (h, w):
            fail(f"{mask_path}: {g.shape[1]}x{g.shape[0]}, the depth images are {w}x{h}")
        if g.mean() < a.min_cover:
            continue
        d = depth(k)[::s, ::s]
        m = g[::s, ::s] & (d > 0)
        if not m.any():
            continue
        z = d[m]
        pts = poses[k] @ np.stack([ray_x[m] * z, ray_y[m] * z, z, np.ones_like(z)])
        keyframes = list(range(0, k, a.keyframe_every))
        if a.window > 0:
            keyframes = keyframes[-a.window :]
        in_view = np.zeros(z.size, bool)
        seen = np.zeros(z.size, bool)
        for j in keyframes:
            pc = np.linalg.inv(poses[j]) @ pts
            zc = pc[2]
            ok = zc > 0.1
            zs = np.where(ok, zc, 1.0)
            # Distort only inside a sane field of view (the polynomial folds back far outside).
            xn, yn = pc[0] / zs, pc[1] / zs
            ok &= xn * xn + yn * yn < 1.0
            xd, yd = distort(np.where(ok, xn, 0.0), np.where(ok, yn, 0.0), dist)
            u = np.round(xd * fx + cx).astype(int)
            v = np.round(yd * fy + cy).astype(int)
            ok &= (u >= 0) & (u < w) & (v >= 0) & (v < h)
            dj = np.zeros(z.size)
            dj[ok] = depth(j)[v[ok], u[ok]]
            in_view |= ok
            seen |= ok & (dj > 0) & (dj > zc * 1.02 + 0.05)
        rows.append((g.mean(), in_view.mean(), seen.mean()))
    if not rows:
        fail(f"no frame of {seq} has moving objects over {a.min_cover:.0%} of the image")
    r = np.array(rows)
    window = "all keyframes" if a.window <= 0 else f"the last {a.window} keyframes"
    print(f"{seq}: {len(r)} frames with >= {a.min_cover:.0%} moving; looking back at {window}")
    for lo, hi in [(0.01, 0.02), (0.02, 0.05), (0.05, 0.1), (0.1, 1.01)]:
        b = (r[:, 0] >= lo) & (r[:, 0] < hi)
        if b.any():
            print(
                f"  cover {lo:.0%}-{min(hi, 1):.0%}: {b.sum():3d} frames, moving pixels in an earlier keyframe's view"
                f" {r[b, 1].mean():.3f}, seen through by one {r[b, 2].mean():.3f}"
            )
    print(f"  all: in view {r[:, 1].mean():.3f}, seen through {r[:, 2].mean():.3f}")


if __name__ == "__main__":
    main()
