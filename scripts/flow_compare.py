#!/usr/bin/env python3
"""Compare rodyn's DIS optical flow with OpenCV's on synthetic pairs with exact flow.

A dev script, not run in CI. Needs numpy and opencv-python(-headless), e.g.

    python3 -m venv /tmp/cvenv && /tmp/cvenv/bin/pip install opencv-python-headless numpy
    cargo build --release -p rodyn-cli
    cargo run --release -p rodyn-cli -- synth --preset static --out /tmp/synth_static --frames 30 --exact
    /tmp/cvenv/bin/python scripts/flow_compare.py /tmp/synth_static --gaps 1 3

Ground truth. For a static scene point seen at pixel u of frame a with depth d (camera.toml
intrinsics, depth PNG / depth scale, metres along z), the flow to frame b is
    proj(K, T_b^-1 T_a unproj(K, u, d)) - u
with T = world_from_cam from groundtruth.txt (tx ty tz qx qy qz qw). EPE is averaged over the
pixels of a with depth whose target lies inside b, that are not occluded in b (b's depth at the
target agrees with the predicted depth within 2% + 1 cm), and, where gt/masks/ exists (dynamic
presets), that are static in a (label 0) and land on a static pixel of b.

Timing: OpenCV's `calc` and rodyn's `dis_flow` alone (rodyn reports its own compute time, without
PNG decoding), medians of --repeat runs, on the machine's threads (cv2.getNumThreads()).
"""
import argparse
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
import tomllib

import cv2
import numpy as np

PRESETS = {"ultrafast": 0, "fast": 1, "medium": 2}


def read_list(path):
    """(timestamp, relative path) rows of a TUM list file."""
    rows = []
    with open(path) as f:
        for line in f:
            if line.startswith("#") or not line.strip():
                continue
            parts = line.split()
            rows.append((float(parts[0]), parts[1]))
    return rows


def read_groundtruth(path):
    rows = []
    with open(path) as f:
        for line in f:
            if line.startswith("#") or not line.strip():
                continue
            v = [float(x) for x in line.split()]
            rows.append((v[0], np.array(v[1:4]), np.array(v[4:8])))
    return rows


def nearest(rows, t):
    return min(rows, key=lambda r: abs(r[0] - t))


def pose_matrix(t, q_xyzw):
    x, y, z, w = q_xyzw / np.linalg.norm(q_xyzw)
    r = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = t
    return m


class Sequence:
    def __init__(self, root):
        self.root = root
        with open(os.path.join(root, "camera.toml"), "rb") as f:
            cam = tomllib.load(f)
        self.fx, self.fy, self.cx, self.cy = cam["fx"], cam["fy"], cam["cx"], cam["cy"]
        self.depth_scale = cam.get("depth_scale", 5000.0)
        self.rgb = read_list(os.path.join(root, "rgb.txt"))
        self.depth = read_list(os.path.join(root, "depth.txt"))
        self.gt = read_groundtruth(os.path.join(root, "groundtruth.txt"))
        masks_txt = os.path.join(root, "gt", "masks.txt")
        self.masks = read_list(masks_txt) if os.path.exists(masks_txt) else None

    def frame(self, i):
        t, rgb = self.rgb[i]
        depth_path = nearest(self.depth, t)[1]
        _, tr, q = nearest(self.gt, t)
        d = cv2.imread(os.path.join(self.root, depth_path), cv2.IMREAD_UNCHANGED).astype(np.float64)
        d /= self.depth_scale
        mask = None
        if self.masks is not None:
            mask = cv2.imread(os.path.join(self.root, nearest(self.masks, t)[1]), cv2.IMREAD_UNCHANGED)
        return os.path.join(self.root, rgb), d, pose_matrix(tr, q), mask


def gt_flow(seq, fa, fb):
    """Exact flow a -> b of static points and the mask of pixels to evaluate."""
    _, da, ta, ma = fa
    _, db, tb, mb = fb
    h, w = da.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    pa = np.stack([(u - seq.cx) / seq.fx * da, (v - seq.cy) / seq.fy * da, da, np.ones_like(da)], axis=-1)
    b_from_a = np.linalg.inv(tb) @ ta
    pb = pa @ b_from_a.T
    z = pb[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        ub = seq.fx * pb[..., 0] / z + seq.cx
        vb = seq.fy * pb[..., 1] / z + seq.cy
    valid = (da > 0) & (z > 1e-6) & (ub >= 0) & (vb >= 0) & (ub <= w - 1) & (vb <= h - 1)
    ui = np.clip(np.round(np.nan_to_num(ub)).astype(int), 0, w - 1)
    vi = np.clip(np.round(np.nan_to_num(vb)).astype(int), 0, h - 1)
    dbt = db[vi, ui]
    valid &= (dbt > 0) & (np.abs(dbt - z) <= 0.02 * z + 0.01)
    if ma is not None:
        valid &= (ma == 0) & (mb[vi, ui] == 0)
    flow = np.stack([ub - u, vb - v], axis=-1)
    return flow, valid


def epe(flow, gt, valid):
    e = np.linalg.norm(flow - gt, axis=-1)
    return float(e[valid].mean())


def read_flo(path):
    with open(path, "rb") as f:
        magic = np.frombuffer(f.read(4), "<f4")[0]
        if magic != np.float32(202021.25):
            raise ValueError(f"{path}: bad .flo magic {magic}")
        w, h = np.frombuffer(f.read(8), "<i4")
        data = np.frombuffer(f.read(), "<f4")
    return data.reshape(h, w, 2)


def opencv_flow(a, b, preset, repeat):
    dis = cv2.DISOpticalFlow_create(PRESETS[preset])
    times, flow = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        flow = dis.calc(a, b, None)
        times.append((time.perf_counter() - t0) * 1e3)
    return flow, statistics.median(times)


def rodyn_flow(binary, pa, pb, preset, repeat):
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "f.flo")
        res = subprocess.run(
            [binary, "flow", pa, pb, "--out", out, "--preset", preset, "--repeat", str(repeat)],
            check=True,
            capture_output=True,
            text=True,
        )
        # "flow WxH Medium: 12.34 ms (median of N)"
        ms = float(res.stdout.split(":")[1].split("ms")[0])
        return read_flo(out), ms


def photometric_error(ga, gb, flow):
    """Mean |b(x + flow(x)) - a(x)| in grey levels (b sampled bilinearly, border replicated)."""
    h, w = ga.shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    wb = cv2.remap(
        gb.astype(np.float32), xx + flow[..., 0], yy + flow[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )
    return float(np.abs(wb - ga.astype(np.float32)).mean())


def agreement(args):
    """Real frames without ground truth: rodyn vs OpenCV per preset, and each one's photometric
    error after warping."""
    seq_rgb = read_list(os.path.join(args.agreement, "rgb.txt"))
    n = len(seq_rgb)
    gap = args.gaps[0]
    starts = np.linspace(0, n - 1 - gap, args.pairs).round().astype(int)
    rows = {}
    for i in starts:
        pa = os.path.join(args.agreement, seq_rgb[i][1])
        pb = os.path.join(args.agreement, seq_rgb[i + gap][1])
        ga = cv2.cvtColor(cv2.imread(pa), cv2.COLOR_BGR2GRAY)
        gb = cv2.cvtColor(cv2.imread(pb), cv2.COLOR_BGR2GRAY)
        for preset in args.presets:
            f_cv, _ = opencv_flow(ga, gb, preset, 1)
            f_rd, _ = rodyn_flow(args.rodyn, pa, pb, preset, 1)
            d = np.linalg.norm(f_rd - f_cv, axis=-1)
            rows.setdefault(preset, []).append(
                (float(d.mean()), float(np.median(d)), photometric_error(ga, gb, f_rd), photometric_error(ga, gb, f_cv),
                 float(np.linalg.norm(f_cv, axis=-1).mean()))
            )
    print(f"| preset | mean (median) |rodyn - OpenCV| px | photometric error rodyn / OpenCV (grey levels) | mean |flow| px |")
    print("|---|---|---|---|")
    for preset, v in rows.items():
        m = lambda k: statistics.mean(x[k] for x in v)
        print(f"| {preset} | {m(0):.2f} ({m(1):.2f}) | {m(2):.2f} / {m(3):.2f} | {m(4):.2f} |")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("sequences", nargs="*", help="TUM-layout folders written by `rodyn synth`")
    ap.add_argument(
        "--agreement",
        metavar="SEQ",
        help="instead: a real sequence without flow ground truth; compare rodyn with OpenCV (first --gaps value)",
    )
    ap.add_argument("--rodyn", default="target/release/rodyn", help="the rodyn binary")
    ap.add_argument("--gaps", type=int, nargs="+", default=[1, 3], help="frame gaps b - a")
    ap.add_argument("--pairs", type=int, default=5, help="pairs per sequence and gap (evenly spaced)")
    ap.add_argument("--repeat", type=int, default=5, help="timing runs per pair (median)")
    ap.add_argument("--presets", nargs="+", default=list(PRESETS), choices=list(PRESETS))
    args = ap.parse_args()
    if args.agreement:
        return agreement(args)
    if not args.sequences:
        ap.error("give synthetic sequences, or --agreement SEQ")

    rows = {}  # (method, preset) -> list of (epe, ms)
    for root in args.sequences:
        seq = Sequence(root)
        n = len(seq.rgb)
        for gap in args.gaps:
            starts = np.linspace(0, n - 1 - gap, args.pairs).round().astype(int)
            for i in starts:
                fa, fb = seq.frame(i), seq.frame(i + gap)
                gt, valid = gt_flow(seq, fa, fb)
                ga = cv2.cvtColor(cv2.imread(fa[0]), cv2.COLOR_BGR2GRAY)
                gb = cv2.cvtColor(cv2.imread(fb[0]), cv2.COLOR_BGR2GRAY)
                mag = float(np.linalg.norm(gt, axis=-1)[valid].mean())
                line = [f"{os.path.basename(root.rstrip('/'))} {i}->{i + gap} |gt| {mag:.2f} px valid {valid.mean():.2f}"]
                for preset in args.presets:
                    f_cv, ms_cv = opencv_flow(ga, gb, preset, args.repeat)
                    f_rd, ms_rd = rodyn_flow(args.rodyn, fa[0], fb[0], preset, args.repeat)
                    for method, f, ms in [("opencv", f_cv, ms_cv), ("rodyn", f_rd, ms_rd)]:
                        e = epe(f, gt, valid)
                        rows.setdefault((method, preset), []).append((e, ms, os.path.basename(root.rstrip("/"))))
                        line.append(f"{method}/{preset} {e:.3f}px {ms:.1f}ms")
                print("  ".join(line), flush=True)

    print(f"\nload average {os.getloadavg()[0]:.2f}, OpenCV {cv2.__version__} with {cv2.getNumThreads()} threads\n")
    seqs = sorted({r[2] for v in rows.values() for r in v})
    print("| method | preset | " + " | ".join(f"EPE {s} (px)" for s in seqs) + " | mean EPE (px) | median ms/pair |")
    print("|---|---|" + "---|" * len(seqs) + "---|---|")
    for preset in args.presets:
        for method in ["opencv", "rodyn"]:
            v = rows.get((method, preset), [])
            per = [statistics.mean([e for e, _, s in v if s == q]) for q in seqs]
            print(
                f"| {method} | {preset} | "
                + " | ".join(f"{x:.3f}" for x in per)
                + f" | {statistics.mean([e for e, _, _ in v]):.3f} | {statistics.median([m for _, m, _ in v]):.1f} |"
            )
    ref = rows.get(("opencv", "medium"))
    if ref:
        ref_epe = statistics.mean([e for e, _, _ in ref])
        for preset in args.presets:
            v = rows.get(("rodyn", preset), [])
            if v:
                ratio = statistics.mean([e for e, _, _ in v]) / ref_epe
                print(f"rodyn {preset}: EPE {ratio:.2f}x OpenCV medium ({'within' if ratio <= 1.2 else 'outside'} 20%)")


if __name__ == "__main__":
    sys.exit(main())
