//! Steger's detector (Steger 1998, "An unbiased detector of curvilinear structures"):
//! Gaussian derivatives computed separably and only at masked pixels, the Hessian's
//! eigenvector across the line, and the sub-pixel point where the first directional
//! derivative vanishes inside the pixel; then an exact Newton refinement at that point.

use super::cleanup::{floor_i, need_set, RowRuns, Src};
use super::image::Sample;

/// Sampled, moment-normalised Gaussian kernels g, g', g'' on -r..=r (correlation form).
#[derive(Debug, Clone)]
pub(crate) struct Kernels {
    /// Gaussian sigma, pixels.
    pub sigma: f64,
    /// Half-size r.
    pub r: usize,
    /// G(k), sum 1.
    pub g: Vec<f32>,
    /// Correlation kernel of the first derivative: response 1 to I = x.
    pub d1: Vec<f32>,
    /// Correlation kernel of the second derivative: response 1 to I = x^2 / 2, 0 to constants.
    pub d2: Vec<f32>,
}

impl Kernels {
    /// Kernels for `sigma` (pixels), half-size ceil(`reach` sigma).
    pub fn new(sigma: f64, reach: f64) -> Self {
        let r = (reach * sigma).ceil() as usize;
        let n = 2 * r + 1;
        let s2 = sigma * sigma;
        let mut g = vec![0f64; n];
        let mut d1 = vec![0f64; n];
        let mut d2 = vec![0f64; n];
        for (idx, ((gv, d1v), d2v)) in g.iter_mut().zip(&mut d1).zip(&mut d2).enumerate() {
            let k = idx as f64 - r as f64;
            let e = (-k * k / (2.0 * s2)).exp();
            *gv = e;
            *d1v = k / s2 * e;
            *d2v = (k * k / (s2 * s2) - 1.0 / s2) * e;
        }
        let sg: f64 = g.iter().sum();
        g.iter_mut().for_each(|v| *v /= sg);
        let m1: f64 = d1
            .iter()
            .enumerate()
            .map(|(i, v)| (i as f64 - r as f64) * v)
            .sum();
        d1.iter_mut().for_each(|v| *v /= m1);
        let mean2 = d2.iter().sum::<f64>() / n as f64;
        d2.iter_mut().for_each(|v| *v -= mean2);
        let m2: f64 = d2
            .iter()
            .enumerate()
            .map(|(i, v)| (i as f64 - r as f64).powi(2) / 2.0 * v)
            .sum();
        d2.iter_mut().for_each(|v| *v /= m2);
        let f = |v: Vec<f64>| v.into_iter().map(|x| x as f32).collect();
        Self {
            sigma,
            r,
            g: f(g),
            d1: f(d1),
            d2: f(d2),
        }
    }
}

/// A pixel whose Steger point lies inside it.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Candidate {
    /// Pixel column in region coordinates.
    pub i: u32,
    /// Pixel row in region coordinates.
    pub j: u32,
    /// Sub-pixel column, region coordinates.
    pub x: f32,
    /// Sub-pixel row, region coordinates.
    pub y: f32,
    /// Unit normal across the line.
    pub nx: f32,
    /// Unit normal across the line.
    pub ny: f32,
    /// -lambda_min: second derivative magnitude across the line (bright line > 0).
    pub strength: f32,
}

/// Scratch buffers of the masked filter.
#[derive(Debug, Default)]
pub(crate) struct FilterScratch {
    need: RowRuns,
    offsets: Vec<u32>,
    gather: Vec<(u32, u32)>,
    merged: Vec<(u32, u32)>,
    tmp: Vec<(u32, u32)>,
    row: Vec<f32>,
    h0: Vec<f32>,
    h1: Vec<f32>,
    h2: Vec<f32>,
    acc: [Vec<f32>; 5],
    cursor: Vec<usize>,
}

/// Computes the Steger candidates at the pixels of the filter set (region coordinates).
/// `min_strength` is the low hysteresis threshold on -lambda. Returns the number of pixels
/// filtered; fills `cands` and sets `index[j * rw + i]` for each (the caller keeps `index`
/// at u32::MAX elsewhere).
#[allow(clippy::too_many_arguments)]
pub(crate) fn candidates<T: Sample>(
    src: &Src<'_, '_, T>,
    filter: &RowRuns,
    rw: usize,
    k: &Kernels,
    min_strength: f32,
    s: &mut FilterScratch,
    cands: &mut Vec<Candidate>,
    index: &mut [u32],
) -> usize {
    let r = k.r;
    let packed = need_set(
        filter,
        r,
        &mut s.gather,
        &mut s.merged,
        &mut s.tmp,
        &mut s.need,
        &mut s.offsets,
    );
    // Horizontal pass over the needed runs: h0 = g*I, h1 = g'*I, h2 = g''*I along rows.
    for b in [&mut s.h0, &mut s.h1, &mut s.h2] {
        b.resize(packed, 0.0);
    }
    let (g, d1, d2) = (&k.g, &k.d1, &k.d2);
    for (run, &off) in s.need.runs.iter().zip(&s.offsets) {
        let (a, b) = (run.a as usize, run.b as usize);
        let len = b - a;
        let jq = run.j as isize - r as isize;
        s.row.resize(len + 2 * r, 0.0);
        src.fill(jq, a as isize - r as isize, &mut s.row);
        let src_row = &s.row;
        let off = off as usize;
        let o0 = &mut s.h0[off..off + len];
        let o1 = &mut s.h1[off..off + len];
        let o2 = &mut s.h2[off..off + len];
        let centre = &src_row[r..r + len];
        for ((a0, a2), &v) in o0.iter_mut().zip(o2.iter_mut()).zip(centre) {
            *a0 = g[r] * v;
            *a2 = d2[r] * v;
        }
        o1.fill(0.0);
        for t in 1..=r {
            let lo = &src_row[r - t..r - t + len];
            let hi = &src_row[r + t..r + t + len];
            let (gt, d1t, d2t) = (g[r + t], d1[r + t], d2[r + t]);
            for (((o0, o1), o2), (&l, &h)) in o0
                .iter_mut()
                .zip(o1.iter_mut())
                .zip(o2.iter_mut())
                .zip(lo.iter().zip(hi))
            {
                let sum = l + h;
                *o0 += gt * sum;
                *o1 += d1t * (h - l);
                *o2 += d2t * sum;
            }
        }
    }
    // Vertical pass at the filter pixels.
    cands.clear();
    let mut filtered = 0;
    let need = &s.need;
    let offsets = &s.offsets;
    // Packed offset of column a in need row q (the run there contains [a, b) by construction).
    // The rows' runs are sorted and disjoint, and the filter runs of a row come in column
    // order: one cursor per need row of the kernel window (dq = q - j, 0..=2r) walks forward
    // (a linear scan from the row start was quadratic on textured images, with many short
    // runs per row); it restarts at the row start on a new filter row or a step back.
    let cursor = &mut s.cursor;
    cursor.clear();
    cursor.resize(2 * r + 1, usize::MAX);
    let mut cursor_row = usize::MAX;
    let locate = |cursor: &mut [usize], j: usize, dq: usize, a: u32| -> usize {
        let q = j + dq;
        let lo = need.start[q] as usize;
        let hi = need.start[q + 1] as usize;
        let mut k = cursor[dq];
        if k < lo || k > hi || (k < hi && need.runs[k].a > a) {
            k = lo;
        }
        while k < hi && need.runs[k].b <= a {
            k += 1;
        }
        cursor[dq] = k;
        match need.runs.get(k) {
            Some(nr) if k < hi && nr.a <= a => offsets[k] as usize + (a - nr.a) as usize,
            _ => usize::MAX,
        }
    };
    let (h0, h1, h2) = (&s.h0, &s.h1, &s.h2);
    for run in &filter.runs {
        let (j, a, b) = (run.j as usize, run.a as usize, run.b as usize);
        if j != cursor_row {
            cursor_row = j;
            cursor.fill(usize::MAX);
        }
        let len = b - a;
        filtered += len;
        for acc in s.acc.iter_mut() {
            acc.resize(len, 0.0);
        }
        let [rx, ry, rxx, rxy, ryy] = &mut s.acc;
        // Exact-length slices: no bounds checks in the loops below, which then vectorise.
        let (rx, ry, rxx, rxy, ryy) = (
            &mut rx[..len],
            &mut ry[..len],
            &mut rxx[..len],
            &mut rxy[..len],
            &mut ryy[..len],
        );
        let c = locate(cursor, j, r, run.a);
        if c == usize::MAX {
            continue;
        }
        {
            let (x0, x1, x2) = (&h0[c..c + len], &h1[c..c + len], &h2[c..c + len]);
            for i in 0..len {
                rx[i] = g[r] * x1[i];
                ry[i] = 0.0;
                rxx[i] = g[r] * x2[i];
                rxy[i] = 0.0;
                ryy[i] = d2[r] * x0[i];
            }
        }
        let mut ok = true;
        for t in 1..=r {
            let lq = locate(cursor, j, r - t, run.a);
            let hq = locate(cursor, j, r + t, run.a);
            if lq == usize::MAX || hq == usize::MAX {
                ok = false;
                break;
            }
            let (l0, l1, l2) = (&h0[lq..lq + len], &h1[lq..lq + len], &h2[lq..lq + len]);
            let (u0, u1, u2) = (&h0[hq..hq + len], &h1[hq..hq + len], &h2[hq..hq + len]);
            let (gt, d1t, d2t) = (g[r + t], d1[r + t], d2[r + t]);
            for i in 0..len {
                rx[i] += gt * (l1[i] + u1[i]);
                ry[i] += d1t * (u0[i] - l0[i]);
                rxx[i] += gt * (l2[i] + u2[i]);
                rxy[i] += d1t * (u1[i] - l1[i]);
                ryy[i] += d2t * (l0[i] + u0[i]);
            }
        }
        if !ok {
            continue;
        }
        for i in 0..len {
            if let Some(cand) = point_in_pixel(rx[i], ry[i], rxx[i], rxy[i], ryy[i], min_strength) {
                let col = a + i;
                index[j * rw + col] = cands.len() as u32;
                cands.push(Candidate {
                    i: col as u32,
                    j: j as u32,
                    x: col as f32 + cand.0,
                    y: j as f32 + cand.1,
                    nx: cand.2,
                    ny: cand.3,
                    strength: cand.4,
                });
            }
        }
    }
    filtered
}

/// Most negative eigenvalue of the Hessian and its unit eigenvector.
#[inline(always)]
pub(crate) fn eig_min(rxx: f64, rxy: f64, ryy: f64) -> (f64, f64, f64) {
    let mean = 0.5 * (rxx + ryy);
    let diff = 0.5 * (rxx - ryy);
    let root = (diff * diff + rxy * rxy).sqrt();
    let lambda = mean - root;
    // (rxy, lambda - rxx) and (lambda - ryy, rxy) are both eigenvectors; take the longer.
    let (ax, ay) = (rxy, lambda - rxx);
    let (bx, by) = (lambda - ryy, rxy);
    let (vx, vy) = if ax * ax + ay * ay >= bx * bx + by * by {
        (ax, ay)
    } else {
        (bx, by)
    };
    let n = (vx * vx + vy * vy).sqrt();
    if n == 0.0 {
        (lambda, 1.0, 0.0)
    } else {
        (lambda, vx / n, vy / n)
    }
}

/// Steger's test at one pixel: offset (dx, dy) of the point, normal, strength.
#[inline(always)]
fn point_in_pixel(
    rx: f32,
    ry: f32,
    rxx: f32,
    rxy: f32,
    ryy: f32,
    min_strength: f32,
) -> Option<(f32, f32, f32, f32, f32)> {
    // Cheap f32 rejection of the clearly weak (most pixels of a textured filter set), before
    // the f64 eigen decomposition: -lambda = root - mean < min_strength with root^2 =
    // diff^2 + rxy^2, tested without the square root, with a 1e-3 relative margin and a
    // slack for f32 rounding, so that only pixels the f64 test rejects too are left out (the
    // results are unchanged).
    let mean = 0.5 * (rxx + ryy);
    let diff = 0.5 * (rxx - ryy);
    let need = min_strength + mean;
    let slack = 1e-6 * (rxx * rxx + ryy * ryy + rxy * rxy);
    if need > 0.0 && (diff * diff + rxy * rxy) + slack < 0.998 * need * need {
        return None;
    }
    let (lambda, nx, ny) = eig_min(rxx as f64, rxy as f64, ryy as f64);
    if -lambda < min_strength as f64 || lambda >= 0.0 {
        return None;
    }
    let t = -(rx as f64 * nx + ry as f64 * ny) / lambda;
    let (dx, dy) = (t * nx, t * ny);
    // 0.6, not 0.5: the one-step Taylor estimate overshoots by up to ~x^3/S^2 near the
    // pixel border, so with 0.5 both pixels beside a line crossing a row could reject it.
    if dx.abs() <= 0.6 && dy.abs() <= 0.6 {
        Some((dx as f32, dy as f32, nx as f32, ny as f32, -lambda as f32))
    } else {
        None
    }
}

/// Continuous Gaussian correlation weights G(k), k/s2 G(k), (k^2/s2^2 - 1/s2) G(k) at the
/// offsets k = a - r - f (a = 0 .. n), by the ratio recurrence
/// G(k + 1) / G(k) = exp(-(2k + 1) / (2 s2)): two exp() per axis instead of n.
#[inline]
fn jet_weights(sigma: f64, r: usize, f: f64, out: &mut [[f64; 3]]) {
    let s2 = sigma * sigma;
    let norm = 1.0 / ((2.0 * std::f64::consts::PI).sqrt() * sigma);
    let k0 = -(r as f64) - f;
    let mut e = norm * (-k0 * k0 / (2.0 * s2)).exp();
    let mut ratio = (-(2.0 * k0 + 1.0) / (2.0 * s2)).exp();
    let q = (-1.0 / s2).exp();
    for (a, w) in out.iter_mut().enumerate() {
        let k = k0 + a as f64;
        *w = [e, k / s2 * e, (k * k / (s2 * s2) - 1.0 / s2) * e];
        e *= ratio;
        ratio *= q;
    }
}

/// Largest window side of [`jet_at`] (sigma <= 12 px gives r <= 42, side 2r + 2 <= 86).
const JET_MAX: usize = 96;

/// Smoothed value and derivatives (r, rx, ry, rxx, rxy, ryy) at a sub-pixel point (region
/// coordinates), by the continuous Gaussian evaluated at the pixel offsets; None if the
/// window leaves the region by more than `margin` px.
#[allow(clippy::too_many_arguments)]
pub(crate) fn jet_at<T: Sample>(
    src: &Src<'_, '_, T>,
    rw: usize,
    rh: usize,
    margin: usize,
    sigma: f64,
    r: usize,
    px: f64,
    py: f64,
    patch: &mut Vec<f32>,
) -> Option<[f64; 6]> {
    let (ix, iy) = (floor_i(px), floor_i(py));
    let (fx, fy) = (ix as f64, iy as f64);
    let x0 = ix - r as isize;
    let y0 = iy - r as isize;
    let n = 2 * r + 2;
    let m = margin as isize;
    if n > JET_MAX
        || x0 < -m
        || y0 < -m
        || x0 + n as isize > rw as isize + m
        || y0 + n as isize > rh as isize + m
    {
        return None;
    }
    // Stack buffers sized to the window (zeroing 96-long ones cost more than the sums).
    let w = JetWindow {
        src,
        sigma,
        r,
        n,
        x0,
        y0,
        fx: px - fx,
        fy: py - fy,
    };
    Some(if n <= 16 {
        jet_sums::<T, 16>(&w, patch)
    } else if n <= 32 {
        jet_sums::<T, 32>(&w, patch)
    } else {
        jet_sums::<T, JET_MAX>(&w, patch)
    })
}

/// The window of one [`jet_at`] evaluation.
struct JetWindow<'s, 'a, 'b, T: Sample> {
    src: &'s Src<'a, 'b, T>,
    sigma: f64,
    r: usize,
    /// Side, pixels.
    n: usize,
    /// Top-left corner, region coordinates.
    x0: isize,
    y0: isize,
    /// Sub-pixel offsets of the point in its pixel.
    fx: f64,
    fy: f64,
}

/// The six jet sums of [`jet_at`] over a window of side `w.n <= M`.
#[inline(always)]
fn jet_sums<T: Sample, const M: usize>(
    w: &JetWindow<'_, '_, '_, T>,
    patch: &mut Vec<f32>,
) -> [f64; 6] {
    let (src, n, x0, y0) = (w.src, w.n, w.x0, w.y0);
    let mut gx = [[0f64; 3]; M];
    let mut gy = [[0f64; 3]; M];
    jet_weights(w.sigma, w.r, w.fx, &mut gx[..n]);
    jet_weights(w.sigma, w.r, w.fy, &mut gy[..n]);
    patch.resize(n, 0.0);
    // Column sums first (element-wise over the row, so it vectorises), then 6 short dots.
    let mut c0 = [0f64; M];
    let mut c1 = [0f64; M];
    let mut c2 = [0f64; M];
    for (b, wy) in gy.iter().enumerate().take(n) {
        let [w0, w1, w2] = *wy;
        let mut add = |v: f64, a: usize| {
            c0[a] += v * w0;
            c1[a] += v * w1;
            c2[a] += v * w2;
        };
        match src.direct(y0 + b as isize, x0, n) {
            Some(row) => {
                for (a, v) in row.iter().enumerate() {
                    add(v.to_f32() as f64, a);
                }
            }
            None => {
                src.fill(y0 + b as isize, x0, patch);
                for (a, v) in patch.iter().enumerate() {
                    add(*v as f64, a);
                }
            }
        }
    }
    let mut out = [0f64; 6];
    for a in 0..n {
        let [g0, g1, g2] = gx[a];
        out[0] += c0[a] * g0;
        out[1] += c0[a] * g1;
        out[2] += c1[a] * g0;
        out[3] += c0[a] * g2;
        out[4] += c1[a] * g1;
        out[5] += c2[a] * g0;
    }
    out
}
