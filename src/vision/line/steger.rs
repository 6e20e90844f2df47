//! Steger's detector (Steger 1998, "An unbiased detector of curvilinear structures"):
//! Gaussian derivatives computed separably and only at masked pixels, the Hessian's
//! eigenvector across the line, and the sub-pixel point where the first directional
//! derivative vanishes inside the pixel; then an exact Newton refinement at that point.

use super::cleanup::Work;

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
    /// Kernels for `sigma` (pixels), half-size ceil(3.5 sigma).
    pub fn new(sigma: f64) -> Self {
        let r = (3.5 * sigma).ceil() as usize;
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
    need: Vec<u8>,
    count: Vec<u16>,
    h0: Vec<f32>,
    h1: Vec<f32>,
    h2: Vec<f32>,
    acc: [Vec<f32>; 5],
}

/// Calls `f(a, b)` for each run [a, b) of non-zero bytes in `row`.
#[inline]
fn for_runs(row: &[u8], mut f: impl FnMut(usize, usize)) {
    let mut i = 0;
    let n = row.len();
    while i < n {
        if row[i] == 0 {
            i += 1;
            continue;
        }
        let a = i;
        while i < n && row[i] != 0 {
            i += 1;
        }
        f(a, i);
    }
}

/// Computes the Steger candidates at the pixels of `mask` (rw x rh, region coordinates).
/// `min_strength` is the low hysteresis threshold on -lambda. Returns the number of pixels
/// filtered; fills `cands` and `index` (u32::MAX = no candidate).
#[allow(clippy::too_many_arguments)]
pub(crate) fn candidates(
    work: &Work,
    mask: &[u8],
    rw: usize,
    rh: usize,
    k: &Kernels,
    min_strength: f32,
    s: &mut FilterScratch,
    cands: &mut Vec<Candidate>,
    index: &mut Vec<u32>,
) -> usize {
    let r = k.r;
    let hh = rh + 2 * r;
    // need[q][i]: a mask pixel within rows q - 2r ..= q (mask row j <-> q = j + r).
    s.need.clear();
    s.need.resize(rw * hh, 0);
    s.count.clear();
    s.count.resize(rw, 0);
    for q in 0..hh {
        if q < rh {
            for (c, &v) in s.count.iter_mut().zip(&mask[q * rw..(q + 1) * rw]) {
                *c += (v != 0) as u16;
            }
        }
        if q > 2 * r && q - 2 * r - 1 < rh {
            let j = q - 2 * r - 1;
            for (c, &v) in s.count.iter_mut().zip(&mask[j * rw..(j + 1) * rw]) {
                *c -= (v != 0) as u16;
            }
        }
        for (n, &c) in s.need[q * rw..(q + 1) * rw].iter_mut().zip(&s.count) {
            *n = (c > 0) as u8;
        }
    }
    // Horizontal pass at needed pixels: h0 = g*I, h1 = g'*I, h2 = g''*I along rows.
    for b in [&mut s.h0, &mut s.h1, &mut s.h2] {
        b.clear();
        b.resize(rw * hh, 0.0);
    }
    let (g, d1, d2) = (&k.g, &k.d1, &k.d2);
    for q in 0..hh {
        let wrow = q + work.m - r;
        let src = &work.data[wrow * work.w..(wrow + 1) * work.w];
        let need = &s.need[q * rw..(q + 1) * rw];
        let base = q * rw;
        let (h0, h1, h2) = (&mut s.h0, &mut s.h1, &mut s.h2);
        for_runs(need, |a, b| {
            let o0 = &mut h0[base + a..base + b];
            let o1 = &mut h1[base + a..base + b];
            let o2 = &mut h2[base + a..base + b];
            // Region column i is work column i + m; tap t reads work column i + m - r + t.
            let c0 = a + work.m - r;
            let len = b - a;
            let centre = &src[c0 + r..c0 + r + len];
            for (o, &v) in o0.iter_mut().zip(centre) {
                *o = g[r] * v;
            }
            for (o, &v) in o2.iter_mut().zip(centre) {
                *o = d2[r] * v;
            }
            for t in 1..=r {
                let lo = &src[c0 + r - t..c0 + r - t + len];
                let hi = &src[c0 + r + t..c0 + r + t + len];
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
        });
    }
    // Vertical pass at mask pixels.
    cands.clear();
    index.clear();
    index.resize(rw * rh, u32::MAX);
    for a in s.acc.iter_mut() {
        a.clear();
        a.resize(rw, 0.0);
    }
    let mut filtered = 0;
    for j in 0..rh {
        let mrow = &mask[j * rw..(j + 1) * rw];
        let (h0, h1, h2) = (&s.h0, &s.h1, &s.h2);
        let [rx, ry, rxx, rxy, ryy] = &mut s.acc;
        let mut runs: Vec<(usize, usize)> = Vec::new();
        for_runs(mrow, |a, b| runs.push((a, b)));
        for &(a, b) in &runs {
            filtered += b - a;
            // Mask row j <-> h row q = j + r; tap t reads h row j + t.
            let c = |_: &[f32], q: usize| q * rw + a..q * rw + b;
            let len = b - a;
            {
                let cq = c(h0, j + r);
                let (x0, x1, x2) = (&h0[cq.clone()], &h1[cq.clone()], &h2[cq]);
                for i in 0..len {
                    rx[a + i] = g[r] * x1[i];
                    ry[a + i] = 0.0;
                    rxx[a + i] = g[r] * x2[i];
                    rxy[a + i] = 0.0;
                    ryy[a + i] = d2[r] * x0[i];
                }
            }
            for t in 1..=r {
                let lq = c(h0, j + r - t);
                let hq = c(h0, j + r + t);
                let (l0, l1, l2) = (&h0[lq.clone()], &h1[lq.clone()], &h2[lq]);
                let (u0, u1, u2) = (&h0[hq.clone()], &h1[hq.clone()], &h2[hq]);
                let (gt, d1t, d2t) = (g[r + t], d1[r + t], d2[r + t]);
                let rx = &mut rx[a..b];
                let ry = &mut ry[a..b];
                let rxx = &mut rxx[a..b];
                let rxy = &mut rxy[a..b];
                let ryy = &mut ryy[a..b];
                for i in 0..len {
                    rx[i] += gt * (l1[i] + u1[i]);
                    ry[i] += d1t * (u0[i] - l0[i]);
                    rxx[i] += gt * (l2[i] + u2[i]);
                    rxy[i] += d1t * (u1[i] - l1[i]);
                    ryy[i] += d2t * (l0[i] + u0[i]);
                }
            }
            for i in a..b {
                if let Some(cand) =
                    point_in_pixel(rx[i], ry[i], rxx[i], rxy[i], ryy[i], min_strength)
                {
                    index[j * rw + i] = cands.len() as u32;
                    cands.push(Candidate {
                        i: i as u32,
                        j: j as u32,
                        x: i as f32 + cand.0,
                        y: j as f32 + cand.1,
                        nx: cand.2,
                        ny: cand.3,
                        strength: cand.4,
                    });
                }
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

/// Smoothed value and derivatives (r, rx, ry, rxx, rxy, ryy) at a sub-pixel point
/// (work coordinates), by the continuous Gaussian evaluated at the pixel offsets.
pub(crate) fn jet_at(work: &Work, sigma: f64, r: usize, px: f64, py: f64) -> Option<[f64; 6]> {
    let x0 = px.floor() as isize - r as isize;
    let y0 = py.floor() as isize - r as isize;
    let n = 2 * r + 2;
    if x0 < 0 || y0 < 0 || x0 as usize + n > work.w || y0 as usize + n > work.h {
        return None;
    }
    let s2 = sigma * sigma;
    let norm = 1.0 / ((2.0 * std::f64::consts::PI).sqrt() * sigma);
    let mut gx = [[0f64; 3]; 64];
    let mut gy = [[0f64; 3]; 64];
    if n > 64 {
        return None;
    }
    for a in 0..n {
        // Correlation weights: G(k), k/s2 G(k), (k^2/s2^2 - 1/s2) G(k), k = pixel - point.
        let kx = (x0 + a as isize) as f64 - px;
        let ex = norm * (-kx * kx / (2.0 * s2)).exp();
        gx[a] = [ex, kx / s2 * ex, (kx * kx / (s2 * s2) - 1.0 / s2) * ex];
        let ky = (y0 + a as isize) as f64 - py;
        let ey = norm * (-ky * ky / (2.0 * s2)).exp();
        gy[a] = [ey, ky / s2 * ey, (ky * ky / (s2 * s2) - 1.0 / s2) * ey];
    }
    let mut out = [0f64; 6];
    for (b, wy) in gy.iter().enumerate().take(n) {
        let row = &work.data[(y0 as usize + b) * work.w + x0 as usize..][..n];
        let (mut h0, mut h1, mut h2) = (0f64, 0f64, 0f64);
        for (v, wx) in row.iter().zip(gx.iter()) {
            let v = *v as f64;
            h0 += v * wx[0];
            h1 += v * wx[1];
            h2 += v * wx[2];
        }
        out[0] += wy[0] * h0;
        out[1] += wy[0] * h1;
        out[2] += wy[1] * h0;
        out[3] += wy[0] * h2;
        out[4] += wy[1] * h1;
        out[5] += wy[2] * h0;
    }
    Some(out)
}

/// Smoothed value only at a sub-pixel point (work coordinates).
pub(crate) fn value_at(work: &Work, sigma: f64, r: usize, px: f64, py: f64) -> Option<f64> {
    jet_at(work, sigma, r, px, py).map(|j| j[0])
}
