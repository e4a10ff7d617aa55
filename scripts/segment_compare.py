#!/usr/bin/env python3
"""Check rodyn's person segmentation against MediaPipe's own runtime, and compare models.

A dev script, not run in CI. Needs the mediapipe wheel that still ships the legacy solutions:

    python3 -m venv /tmp/segenv
    /tmp/segenv/bin/pip install mediapipe==0.10.21 numpy
    cargo build --release -p rodyn-cli
    cargo run --release -p rodyn-cli -- synth --preset walking_xyz --out /tmp/wxyz --frames 60
    /tmp/segenv/bin/python scripts/segment_compare.py agree /tmp/wxyz/rgb ../shared/data/bonn_crowd_120/rgb
    /tmp/segenv/bin/python scripts/segment_compare.py iou /tmp/wxyz --step 3
    /tmp/segenv/bin/python scripts/segment_compare.py sheet ../shared/data/bonn_crowd_120 /tmp/bonn.png --step 5

agree: runs `rodyn segment --probability` (16-bit PNG, resolution 1.5e-5) and MediaPipe's
SelfieSegmentation (the reference runtime: TFLite with XNNPACK, MediaPipe's own pre- and
post-processing) on every image of the folders, prints max and mean |p_rodyn - p_mediapipe| and
the share of pixels where the 0.5-masks disagree, for the general and landscape models.

iou: on a `rodyn synth` sequence (gt/masks/, non-zero = moving), the IoU of the 0.5-masks with
the ground truth on frames where moving objects cover >= 1% of the image, for rodyn's two
built-in models and for MediaPipe Pose's segmentation output (BlazePose GHUM, one person, the
pose detector's region of interest), the other whole-body model in the same wheel.

sheet: a contact sheet of every --step-th frame with rodyn's mask over the image (red), for
judging real frames without ground truth.
"""
import argparse
import glob
import os
import subprocess
import sys
import tempfile

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RODYN = os.path.join(ROOT, "target", "release", "rodyn")
MODELS = {"selfie_general": 0, "selfie_landscape": 1}


def read_png(path):
    import cv2
    img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    if img is None:
        sys.exit(f"cannot read {path}")
    if img.ndim == 3:
        img = cv2.cvtColor(img[..., :3], cv2.COLOR_BGR2RGB)
    return img


def images(folder):
    files = sorted(glob.glob(os.path.join(folder, "*.png")) + glob.glob(os.path.join(folder, "*.jpg")))
    if not files:
        sys.exit(f"{folder}: no images")
    return files


def rodyn_probabilities(folder, model, tmp):
    """rodyn's probability maps for every image of `folder`, by file name."""
    out, prob = os.path.join(tmp, model, "mask"), os.path.join(tmp, model, "prob")
    subprocess.run([RODYN, "segment", folder, "--out", out, "--probability", prob, "--model", model],
                   check=True, stdout=subprocess.DEVNULL)
    return lambda name: read_png(os.path.join(prob, os.path.splitext(name)[0] + ".png")).astype(np.float64) / 65535.0


def agree(args):
    import mediapipe as mp
    with tempfile.TemporaryDirectory() as tmp:
        for model, selection in MODELS.items():
            ref = mp.solutions.selfie_segmentation.SelfieSegmentation(model_selection=selection)
            maxes, means, flips, n = [], [], [], 0
            for folder in args.folders:
                ours = rodyn_probabilities(folder, model, tmp)
                for f in images(folder):
                    img = read_png(f)
                    p_ref = ref.process(img).segmentation_mask.astype(np.float64)
                    p = ours(os.path.basename(f))
                    d = np.abs(p - p_ref)
                    maxes.append(d.max())
                    means.append(d.mean())
                    flips.append(((p > 0.5) != (p_ref > 0.5)).mean())
                    n += 1
            print(f"{model}: {n} images, |rodyn - mediapipe| max {max(maxes):.2e}, mean {np.mean(means):.2e}; "
                  f"0.5-masks differ on {100 * np.mean(flips):.4f}% of pixels (worst image {100 * max(flips):.4f}%)")


def iou(args):
    import mediapipe as mp
    seq = args.sequence
    frames = images(os.path.join(seq, "rgb"))[:: args.step]
    pose = mp.solutions.pose.Pose(static_image_mode=True, model_complexity=1, enable_segmentation=True)
    with tempfile.TemporaryDirectory() as tmp:
        ours = {m: rodyn_probabilities(os.path.join(seq, "rgb"), m, tmp) for m in MODELS}
        scores = {m: [] for m in list(MODELS) + ["mediapipe_pose"]}
        for f in frames:
            name = os.path.basename(f)
            gt = read_png(os.path.join(seq, "gt", "masks", name)) > 0
            if gt.mean() < 0.01:
                continue
            probs = {m: ours[m](name) for m in MODELS}
            r = pose.process(read_png(f))
            probs["mediapipe_pose"] = r.segmentation_mask if r.segmentation_mask is not None else np.zeros(gt.shape)
            for m, p in probs.items():
                mask = p > 0.5
                scores[m].append((mask & gt).sum() / max((mask | gt).sum(), 1))
    for m, v in scores.items():
        print(f"{m}: IoU mean {np.mean(v):.3f} median {np.median(v):.3f} min {np.min(v):.3f} over {len(v)} frames")


def sheet(args):
    import cv2
    seq = args.sequence
    rgb = os.path.join(seq, "rgb") if os.path.isdir(os.path.join(seq, "rgb")) else seq
    frames = images(rgb)[:: args.step]
    with tempfile.TemporaryDirectory() as tmp:
        ours = rodyn_probabilities(rgb, args.model, tmp)
        thumbs = []
        for f in frames:
            img = read_png(f).astype(np.float64)
            m = ours(os.path.basename(f)) > 0.5
            img[m] = 0.5 * img[m] + 0.5 * np.array([255, 0, 0])
            thumbs.append(cv2.resize(img.astype(np.uint8), (160, 120), interpolation=cv2.INTER_AREA))
    cols = 6
    rows = (len(thumbs) + cols - 1) // cols
    out = np.zeros((rows * 120, cols * 160, 3), np.uint8)
    for i, t in enumerate(thumbs):
        r, c = divmod(i, cols)
        out[r * 120:(r + 1) * 120, c * 160:(c + 1) * 160] = t
    cv2.imwrite(args.out, cv2.cvtColor(out, cv2.COLOR_RGB2BGR))
    print(f"wrote {args.out}: {len(thumbs)} frames, model {args.model}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    a = sub.add_parser("agree")
    a.add_argument("folders", nargs="+")
    b = sub.add_parser("iou")
    b.add_argument("sequence")
    b.add_argument("--step", type=int, default=1)
    c = sub.add_parser("sheet")
    c.add_argument("sequence")
    c.add_argument("out")
    c.add_argument("--step", type=int, default=5)
    c.add_argument("--model", default="selfie_general", choices=list(MODELS))
    args = ap.parse_args()
    if not os.path.exists(RODYN):
        sys.exit(f"{RODYN} missing: cargo build --release -p rodyn-cli")
    {"agree": agree, "iou": iou, "sheet": sheet}[args.cmd](args)


if __name__ == "__main__":
    main()
