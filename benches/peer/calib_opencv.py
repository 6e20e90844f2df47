#!/usr/bin/env python3
"""Peer check: OpenCV's calibrateCamera on the same real photographs threadgauge calibrates.

Usage: python3 benches/peer/calib_opencv.py [--win N] [--save-corners FILE] [DIR]
       (default DIR ../shared/reference-data/opencv-samples)
Needs: pip install opencv-python-headless numpy
Prints one JSON line per camera (left, right): fx, fy, cx, cy, dist, rms_px, images_used,
with findChessboardCorners + cornerSubPix (half-window N, default 8 = a 17x17 px window) and
the default 5-parameter model. --save-corners writes OpenCV's refined corners of every image
and its results as JSON (the fixture tests/data/calib_opencv_corners.json, on which
tests/calib_opencv_samples.rs runs threadgauge's solver: the solvers compared on identical corners).
"""
import glob
import json
import os
import sys

import cv2
import numpy as np

here = os.path.dirname(os.path.abspath(__file__))
args = sys.argv[1:]
win = 8
save = None
while args[:1] in (["--win"], ["--save-corners"]):
    if args[0] == "--win":
        win = int(args[1])
    else:
        save = args[1]
    args = args[2:]
d = args[0] if args else os.path.join(here, "..", "..", "..", "shared", "reference-data", "opencv-samples")
cols, rows, square = 9, 6, 30.0
obj = np.zeros((cols * rows, 3), np.float32)
obj[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square
fixture = {"opencv": cv2.__version__, "subpix_half_window": win, "pattern": [cols, rows], "square_mm": square, "cameras": {}}
crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.001)
for side in ("left", "right"):
    op, ip, used = [], [], []
    for f in sorted(glob.glob(os.path.join(d, side + "*.jpg"))):
        g = cv2.imread(f, cv2.IMREAD_GRAYSCALE)
        ok, c = cv2.findChessboardCorners(g, (cols, rows))
        if not ok:
            continue
        c = cv2.cornerSubPix(g, c, (win, win), (-1, -1), crit)
        op.append(obj)
        ip.append(c)
        used.append(os.path.basename(f))
    rms, k, dist, _, _ = cv2.calibrateCamera(op, ip, g.shape[::-1], None, None)
    res = {
        "camera": side, "subpix_half_window": win, "opencv": cv2.__version__, "fx": k[0, 0], "fy": k[1, 1], "cx": k[0, 2], "cy": k[1, 2],
        "dist": dist.ravel().tolist(), "rms_px": rms, "images_used": used,
    }
    print(json.dumps(res))
    res["image_size"] = list(g.shape[::-1])
    res["corners"] = [[[round(float(x), 5), round(float(y), 5)] for x, y in c.reshape(-1, 2)] for c in ip]
    fixture["cameras"][side] = res
if save:
    with open(save, "w") as f:
        json.dump(fixture, f, separators=(",", ":"))
        f.write("\n")
