#!/usr/bin/env python3
"""Makes the small JPEG inputs of the reader tests (run from this folder; needs Pillow).

tiny.jpg: 24x16 baseline JPEG, 4:2:0 chroma subsampling, quality 90, of a smooth pattern:
red = 10 x, green = 15 y, blue = 128 (so decoded pixels are checkable to a few levels).
tiny_progressive.jpg: the same image as a progressive JPEG.
tiny_gray.jpg: a 24x16 single-channel JPEG, value 10 x.
"""
from PIL import Image

w, h = 24, 16
rgb = Image.new("RGB", (w, h))
rgb.putdata([(10 * x, 15 * y, 128) for y in range(h) for x in range(w)])
rgb.save("tiny.jpg", quality=90, subsampling=2)
rgb.save("tiny_progressive.jpg", quality=90, progressive=True)
gray = Image.new("L", (w, h))
gray.putdata([10 * x for y in range(h) for x in range(w)])
gray.save("tiny_gray.jpg", quality=90)
