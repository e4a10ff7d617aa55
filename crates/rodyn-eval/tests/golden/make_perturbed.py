#!/usr/bin/env python3
"""Makes the evo cross-check golden data (run from this folder; needs only the stdlib).

Reads the real ground truth ../shared/data/tum_fr1_rpy_250/groundtruth.txt and writes
est_perturbed.txt: every 3rd pose, its timestamp shifted by +3 ms, moved by a fixed rigid
motion (so alignment matters) and perturbed by smooth deterministic noise (a few cm, a few
tenths of a degree), so that the ATE is non-trivial. Then, with evo installed (pip install evo):

  evo_ape tum GT est_perturbed.txt --align --save_results evo_results.zip
  (the command's output is kept in evo_ape_output.txt, stats.json from the zip in evo_stats.json)
"""
import math
import sys

GT = sys.argv[1] if len(sys.argv) > 1 else "../../../../../shared/data/tum_fr1_rpy_250/groundtruth.txt"


def qmul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def qrot(q, v):
    x, y, z, w = qmul(qmul(q, (v[0], v[1], v[2], 0.0)), (-q[0], -q[1], -q[2], q[3]))
    return (x, y, z)


def axis_angle(ax, ang):
    n = math.sqrt(sum(a * a for a in ax))
    s = math.sin(ang / 2) / n
    return (ax[0] * s, ax[1] * s, ax[2] * s, math.cos(ang / 2))


rows = []
for line in open(GT):
    line = line.strip()
    if not line or line.startswith("#"):
        continue
    rows.append([float(v) for v in line.split()])

q_fix = axis_angle((0.3, -0.5, 0.8), 0.7)
t_fix = (0.4, -1.2, 0.25)
out = ["# perturbed copy of tum_fr1_rpy_250 ground truth, made by make_perturbed.py"]
for k, r in enumerate(rows[::3]):
    t, p, q = r[0], r[1:4], r[4:8]
    noise = (0.02 * math.sin(0.37 * k), 0.015 * math.cos(0.23 * k + 1.0), 0.01 * math.sin(0.11 * k + 2.0))
    p = [p[i] + noise[i] for i in range(3)]
    q = qmul(q, axis_angle((math.sin(k), math.cos(k), 0.5), 0.005 * math.sin(0.3 * k)))
    p = qrot(q_fix, p)
    p = [p[i] + t_fix[i] for i in range(3)]
    q = qmul(q_fix, q)
    out.append("%.6f %r %r %r %r %r %r %r" % ((t + 0.003,) + tuple(p) + tuple(q)))
open("est_perturbed.txt", "w").write("\n".join(out) + "\n")
print(f"wrote est_perturbed.txt with {len(out) - 1} poses")
