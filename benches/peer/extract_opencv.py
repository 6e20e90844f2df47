#!/usr/bin/env python3
"""OpenCV peer of threadgauge's laser-line extraction, the usual way people script it:
Gaussian smoothing and derivatives (cv2.GaussianBlur + cv2.Sobel) over each ROI, the
Hessian's eigenvector per pixel with numpy, Steger's sub-pixel offset where the first
directional derivative vanishes inside the pixel, a threshold on the second derivative.
No linking (a scripted peer usually stops at the point cloud), so it does less than ours.

Reads the frame and ROIs written by `cargo bench --bench extract` (target/extract-bench/).
Run: python3 benches/peer/extract_opencv.py [target/extract-bench]
Needs: pip install opencv-python-headless numpy
"""
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np


def steger_roi(img, sigma, min_strength):
    f = img.astype(np.float32)
    g = cv2.GaussianBlur(f, (0, 0), sigma)
    rx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3, scale=1 / 8)
    ry = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3, scale=1 / 8)
    rxx = cv2.Sobel(g, cv2.CV_32F, 2, 0, ksize=3, scale=1 / 4)
    ryy = cv2.Sobel(g, cv2.CV_32F, 0, 2, ksize=3, scale=1 / 4)
    rxy = cv2.Sobel(g, cv2.CV_32F, 1, 1, ksize=3, scale=1 / 4)
    mean = 0.5 * (rxx + ryy)
    root = np.sqrt((0.5 * (rxx - ryy)) ** 2 + rxy**2)
    lam = mean - root
    nx = rxy
    ny = lam - rxx
    norm = np.sqrt(nx * nx + ny * ny) + 1e-12
    nx /= norm
    ny /= norm
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -(rx * nx + ry * ny) / lam
    dx = t * nx
    dy = t * ny
    ok = (-lam > min_strength) & (np.abs(dx) <= 0.5) & (np.abs(dy) <= 0.5)
    ys, xs = np.nonzero(ok)
    return xs + dx[ok], ys + dy[ok], -lam[ok]


def main():
    d = Path(sys.argv[1] if len(sys.argv) > 1 else "target/extract-bench")
    frame = cv2.imread(str(d / "frame.png"), cv2.IMREAD_GRAYSCALE)
    if frame is None:
        sys.exit(f"cannot read {d / 'frame.png'}: run `cargo bench --bench extract` first")
    rois = json.loads((d / "rois.json").read_text())
    fwhm = 4.0
    sigma = max(1.2, fwhm / (2 * np.sqrt(3)))
    s = fwhm / 2.3548
    min_strength = 8.0 * s / (s * s + sigma * sigma) ** 1.5
    times = []
    npts = 0
    for it in range(120):
        t0 = time.perf_counter()
        n = 0
        for x, y, w, h in rois:
            u, v, _ = steger_roi(frame[y : y + h, x : x + w], sigma, min_strength)
            n += len(u)
        t = (time.perf_counter() - t0) * 1e6
        if it >= 20:
            times.append(t)
            npts = n
    times.sort()
    med = times[len(times) // 2]
    p90 = times[int(0.9 * (len(times) - 1))]
    print(f"opencv peer ({cv2.__version__}): 8 ROIs, {npts} points, median {med:.1f} us  p90 {p90:.1f} us  min {times[0]:.1f} us")
    # Whole frame, as a scripted peer without ROIs would do it.
    full = []
    for it in range(15):
        t0 = time.perf_counter()
        steger_roi(frame, sigma, min_strength)
        if it >= 3:
            full.append((time.perf_counter() - t0) * 1e6)
    full.sort()
    print(f"opencv peer full frame: median {full[len(full) // 2]:.1f} us  min {full[0]:.1f} us")


if __name__ == "__main__":
    main()
