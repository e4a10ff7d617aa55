#!/usr/bin/env python3
"""Makes est_shifted.txt, the estimate of the time-tolerance goldens (run from this folder; stdlib).

est_shifted.txt is est_perturbed.txt (every 3rd ground-truth pose at +3 ms, moved and perturbed:
see make_perturbed.py) with every timestamp moved by -15 ms: each pose is now 12 ms *before*
the ground-truth pose it was made from.

Why that offset: the ground truth is sampled at 100 Hz with no gaps (steps 8.4-11.6 ms), so any
stamp inside its time span has a ground-truth stamp within ~6 ms, and the tolerance never
matters there. It matters only beyond the ends: here the first estimated pose is 12 ms before
the first ground-truth pose, so it is associated within 0.02 s (rodyn's default, the TUM tools')
but not within 0.01 s (evo's default): 344 pairs against 343. Inside the span each pose pairs
with the ground-truth pose before its source (~10 ms earlier), ~2 ms away from it.
"""

SHIFT_S = -0.015

rows = []
for line in open("est_perturbed.txt"):
    if line.startswith("#") or not line.strip():
        continue
    t, rest = line.split(" ", 1)
    rows.append("%.6f %s" % (float(t) + SHIFT_S, rest.rstrip("\n")))
header = "# est_perturbed.txt with timestamps -15 ms (12 ms before their ground-truth poses), made by make_shifted.py"
open("est_shifted.txt", "w").write(header + "\n" + "\n".join(rows) + "\n")
print(f"wrote est_shifted.txt with {len(rows)} poses")
