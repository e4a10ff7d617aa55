#!/usr/bin/env python3
"""Writes astronaut_mediapipe_prob.png: MediaPipe's own selfie-segmentation probability map of
astronaut.png (general model), as a 16-bit grey PNG (value = round(p * 65535)).

A dev tool, not run in CI; tests/segment.rs compares rodyn's map with this one.

    python3 -m venv /tmp/segenv && /tmp/segenv/bin/pip install mediapipe==0.10.21 numpy
    /tmp/segenv/bin/python crates/rodyn-vision/tests/data/make_golden.py
"""
import os

import cv2
import mediapipe as mp
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
img = cv2.cvtColor(cv2.imread(os.path.join(HERE, "astronaut.png")), cv2.COLOR_BGR2RGB)
seg = mp.solutions.selfie_segmentation.SelfieSegmentation(model_selection=0)
p = seg.process(img).segmentation_mask
out = np.round(np.clip(p, 0, 1) * 65535).astype(np.uint16)
cv2.imwrite(os.path.join(HERE, "astronaut_mediapipe_prob.png"), out)
print(f"mediapipe {mp.__version__}: wrote astronaut_mediapipe_prob.png, {100 * (p > 0.5).mean():.1f}% person")
