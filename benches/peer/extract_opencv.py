#!/usr/bin/env python3
"""OpenCV peer of threadgauge's laser-line extraction, the usual way people script it:
Gaussian smoothing and derivatives (cv2.GaussianBlur + cv2.Sobel) over each region, the
Hessian's eigenvector per pixel with numpy, Steger's sub-pixel offset where the first
directional derivative vanishes inside the pixel, a threshold on the second derivative.
No clean-up, linking or refinement (a scripted peer usually stops at the point cloud), so it
does less than ours.

Input (both written by threadgauge's benches into target/extract-bench/):
  pipeline-frame.png + pipeline-regions.json  from `cargo bench --bench pipeline`: the twin's
      1440x1080 reference frame and the bounding rectangles of the pipeline's own regions
      (FaceRegions), the same pixels our extractor processes (default);
  frame.png + rois.json                       from `cargo bench --bench extract` (synthetic
      frame, 8 ROIs of 330x60): pass `--synthetic`.
Run: python3 benches/peer/extract_opencv.py [--synthetic] [target/extract-bench]
Needs: pip install opencv-python-headless numpy
"""
import json
import os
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


def timed(fn, iters, warm):
    """Wall-clock min and median, process CPU-time median (all threads), microseconds."""
    times, cpu = [], []
    out = None
    for it in range(iters + warm):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        t, c = (time.perf_counter() - t0) * 1e6, (time.process_time() - c0) * 1e6
        if it >= warm:
            times.append(t)
            cpu.append(c)
    times.sort()
    cpu.sort()
    return times[0], times[len(times) // 2], cpu[len(cpu) // 2], out


def main():
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    synthetic = "--synthetic" in sys.argv
    d = Path(args[0] if args else "target/extract-bench")
    if synthetic:
        frame_path, rois_path = d / "frame.png", d / "rois.json"
        rois = json.loads(rois_path.read_text()) if rois_path.exists() else None
        fwhm, sigma, low = 4.0, max(1.2, 4.0 / (2 * np.sqrt(3))), 8.0
        what = "synthetic frame, 8 ROIs of 330x60"
    else:
        frame_path, rois_path = d / "pipeline-frame.png", d / "pipeline-regions.json"
        meta = json.loads(rois_path.read_text()) if rois_path.exists() else None
        rois = [r["rect"] for r in meta["regions"]] if meta else None
        if meta:
            fwhm, sigma, low = meta["fwhm_px"], meta["sigma_px"], meta["low_contrast_dn"]
        what = "twin reference frame, the pipeline's 8 regions"
    frame = cv2.imread(str(frame_path), cv2.IMREAD_GRAYSCALE)
    if frame is None or rois is None:
        bench = "extract" if synthetic else "pipeline"
        sys.exit(f"cannot read {frame_path} / {rois_path}: run `cargo bench --bench {bench}` first")
    s = fwhm / 2.3548
    min_strength = low * s / (s * s + sigma * sigma) ** 1.5
    cv2.setNumThreads(int(os.environ.get("PEER_THREADS", "0")) or cv2.getNumThreads())

    def regions():
        n = 0
        for x, y, w, h in rois:
            u, _, _ = steger_roi(frame[y : y + h, x : x + w], sigma, min_strength)
            n += len(u)
        return n

    mn, med, cpu, npts = timed(regions, 40, 5)
    print(f"opencv peer ({cv2.__version__}, {cv2.getNumThreads()} threads), {what}: {npts} points, min {mn:.0f} us, median {med:.0f} us, CPU median {cpu:.0f} us")
    mn, med, cpu, _ = timed(lambda: steger_roi(frame, sigma, min_strength), 15, 3)
    print(f"opencv peer, whole frame: min {mn:.0f} us, median {med:.0f} us, CPU median {cpu:.0f} us")


if __name__ == "__main__":
    main()
