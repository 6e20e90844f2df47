//! Checkerboard detection: ChESS corner response (Bennett & Lasenby 2014) with non-maximum
//! suppression, lattice assembly ([`super::grid`]), the 180-degree ambiguity resolved by the
//! colour of the square outside the first corner (dark), then Förstner / OpenCV cornerSubPix
//! gradient-orthogonality refinement to sub-pixel positions.

use super::grid;
use super::{DetectError, Detection, GreyImage};
use nalgebra::{Matrix2, Point2, Vector2};

/// Detector tuning.
#[derive(Debug, Clone, Copy)]
pub struct CheckerboardOptions {
    /// Ring radii of the ChESS response tried in turn, pixels.
    pub radii: [f64; 3],
    /// Pre-smoothing sigma, pixels.
    pub blur_sigma: f64,
    /// Maximum number of candidate corners kept (strongest first).
    pub max_candidates: usize,
}

impl Default for CheckerboardOptions {
    fn default() -> Self {
        Self {
            radii: [5.0, 3.5, 8.0],
            blur_sigma: 1.0,
            max_candidates: 600,
        }
    }
}

/// ChESS response at every pixel for ring radius `r`.
fn chess_response(img: &GreyImage, r: f64) -> Vec<f32> {
    let (w, h) = (img.width, img.height);
    let offs: Vec<(f64, f64)> = (0..16)
        .map(|n| {
            let a = std::f64::consts::TAU * f64::from(n) / 16.0;
            (r * a.cos(), r * a.sin())
        })
        .collect();
    let m = r.ceil() as usize + 1;
    let mut out = vec![0f32; w * h];
    if w <= 2 * m || h <= 2 * m {
        return out;
    }
    let mut s = [0f64; 16];
    for y in m..h - m {
        for x in m..w - m {
            for (k, (dx, dy)) in offs.iter().enumerate() {
                s[k] = img.bilinear(x as f64 + dx, y as f64 + dy);
            }
            let mut sr = 0.0;
            for n in 0..4 {
                sr += ((s[n] + s[n + 8]) - (s[n + 4] + s[n + 12])).abs();
            }
            let mut dr = 0.0;
            for n in 0..8 {
                dr += (s[n] - s[n + 8]).abs();
            }
            let ring_mean: f64 = s.iter().sum::<f64>() / 16.0;
            let (xi, yi) = (x as isize, y as isize);
            let local = (f64::from(img.at(xi, yi))
                + f64::from(img.at(xi - 1, yi))
                + f64::from(img.at(xi + 1, yi))
                + f64::from(img.at(xi, yi - 1))
                + f64::from(img.at(xi, yi + 1)))
                / 5.0;
            let mr = (ring_mean - local).abs();
            out[y * w + x] = (sr - dr - 16.0 * mr) as f32;
        }
    }
    out
}

/// Local maxima of the response above a threshold, strongest first.
fn candidates(
    resp: &[f32],
    w: usize,
    h: usize,
    nms: usize,
    max: usize,
) -> Vec<(f32, usize, usize)> {
    let peak = resp.iter().copied().fold(0f32, f32::max);
    if peak <= 0.0 {
        return Vec::new();
    }
    let thr = 0.04 * peak;
    let mut c = Vec::new();
    for y in nms..h.saturating_sub(nms) {
        for x in nms..w.saturating_sub(nms) {
            let v = resp[y * w + x];
            if v <= thr {
                continue;
            }
            let mut is_max = true;
            'n: for yy in y - nms..=y + nms {
                for xx in x - nms..=x + nms {
                    let o = resp[yy * w + xx];
                    if o > v || (o == v && (yy, xx) < (y, x)) {
                        is_max = false;
                        break 'n;
                    }
                }
            }
            if is_max {
                c.push((v, x, y));
            }
        }
    }
    c.sort_by(|a, b| b.0.total_cmp(&a.0));
    c.truncate(max);
    c
}

/// Förstner / OpenCV cornerSubPix: the point where every image gradient in a window is
/// orthogonal to the vector from the point (Gaussian-weighted window of half-size `win`).
pub fn refine_corner(img: &GreyImage, p: Point2<f64>, win: f64) -> Point2<f64> {
    let mut q = p;
    let n = win.ceil() as i32;
    let sig = win / 2.0;
    for _ in 0..40 {
        let mut a = Matrix2::zeros();
        let mut b = Vector2::zeros();
        for dy in -n..=n {
            for dx in -n..=n {
                let (x, y) = (q.x + f64::from(dx), q.y + f64::from(dy));
                let gx = 0.5 * (img.bilinear(x + 1.0, y) - img.bilinear(x - 1.0, y));
                let gy = 0.5 * (img.bilinear(x, y + 1.0) - img.bilinear(x, y - 1.0));
                let wgt = (-(f64::from(dx * dx + dy * dy)) / (2.0 * sig * sig)).exp();
                let g = Vector2::new(gx, gy);
                let gg = g * g.transpose() * wgt;
                a += gg;
                b += gg * Vector2::new(x, y);
            }
        }
        let Some(inv) = a.try_inverse() else {
            break;
        };
        let nq = inv * b;
        let nq = Point2::new(nq.x, nq.y);
        if (nq - p).norm() > win {
            return q;
        }
        let step = (nq - q).norm();
        q = nq;
        if step < 1e-4 {
            break;
        }
    }
    q
}

/// Point-symmetry refinement: a checkerboard corner (two straight edges through it, any angle,
/// any symmetric blur) is symmetric under a half turn about itself, so the corner is the point
/// `c` minimising sum_d w(d) (I(c + d) - I(c - d) - 2 g.d)^2 over a Gaussian window of half-size
/// `win`, with `g` a linear illumination gradient; Gauss-Newton from `p`. Unlike the gradient
/// orthogonality of [`refine_corner`], it has no bias from the sampling phase of a sharp corner.
/// `None` if it does not converge within `win` of `p`.
pub fn refine_corner_symmetric(img: &GreyImage, p: Point2<f64>, win: f64) -> Option<Point2<f64>> {
    let n = win.ceil() as i32;
    let sig = win / 2.0;
    let mut c = p;
    let mut g = Vector2::zeros();
    let grad = |x: f64, y: f64| {
        Vector2::new(
            0.5 * (img.bilinear(x + 0.5, y) - img.bilinear(x - 0.5, y)) * 2.0,
            0.5 * (img.bilinear(x, y + 0.5) - img.bilinear(x, y - 0.5)) * 2.0,
        )
    };
    for _ in 0..30 {
        let mut a = nalgebra::Matrix4::<f64>::zeros();
        let mut b = nalgebra::Vector4::<f64>::zeros();
        for dy in 0..=n {
            for dx in -n..=n {
                if dy == 0 && dx <= 0 {
                    continue;
                }
                let d = Vector2::new(f64::from(dx), f64::from(dy));
                let w = (-d.norm_squared() / (2.0 * sig * sig)).exp();
                let (pp, pm) = (c + d, c - d);
                let r = img.bilinear(pp.x, pp.y) - img.bilinear(pm.x, pm.y) - 2.0 * g.dot(&d);
                let jc = grad(pp.x, pp.y) - grad(pm.x, pm.y);
                let j = nalgebra::Vector4::new(jc.x, jc.y, -2.0 * d.x, -2.0 * d.y);
                a += j * j.transpose() * w;
                b += j * (r * w);
            }
        }
        let step = a.try_inverse()? * b;
        c -= Vector2::new(step[0], step[1]);
        g -= Vector2::new(step[2], step[3]);
        if (c - p).norm() > win || !c.x.is_finite() || !c.y.is_finite() {
            return None;
        }
        if step[0].hypot(step[1]) < 1e-5 {
            break;
        }
    }
    Some(c)
}

/// Finds the inner corners of a `cols` x `rows` checkerboard, in target order.
pub fn detect_checkerboard(
    img: &GreyImage,
    cols: usize,
    rows: usize,
    opts: &CheckerboardOptions,
) -> Result<Detection, DetectError> {
    let smooth = img.gaussian(opts.blur_sigma);
    let mut last_err = DetectError::NotFound {
        what: "checkerboard".into(),
        candidates: 0,
    };
    for &r in &opts.radii {
        let resp = chess_response(&smooth, r);
        let cand = candidates(
            &resp,
            img.width,
            img.height,
            (r.round() as usize).max(2),
            opts.max_candidates,
        );
        if cand.len() < cols * rows {
            last_err = match last_err {
                DetectError::WrongSize { .. } => last_err,
                _ => DetectError::NotFound {
                    what: format!("{cols}x{rows} checkerboard"),
                    candidates: cand.len(),
                },
            };
            continue;
        }
        let pts: Vec<Point2<f64>> = cand
            .iter()
            .map(|c| Point2::new(c.1 as f64, c.2 as f64))
            .collect();
        // Seeds: the strongest candidates nearest the centroid of the strongest ones.
        let top = &pts[..pts.len().min(cols * rows)];
        let cx = top.iter().map(|p| p.x).sum::<f64>() / top.len() as f64;
        let cy = top.iter().map(|p| p.y).sum::<f64>() / top.len() as f64;
        let mut seeds: Vec<usize> = (0..pts.len().min(2 * cols * rows)).collect();
        seeds.sort_by(|&a, &b| {
            let da = (pts[a].x - cx).powi(2) + (pts[a].y - cy).powi(2);
            let db = (pts[b].x - cx).powi(2) + (pts[b].y - cy).powi(2);
            da.total_cmp(&db)
        });
        seeds.truncate(12);
        let phase: Vec<f64> = pts.iter().map(|p| saddle_phase(&smooth, p, r)).collect();
        match grid::assemble(&pts, &seeds, cols, rows, "checkerboard", Some(&phase)) {
            Ok(order) => {
                let mut corners: Vec<Point2<f64>> = order.iter().map(|&k| pts[k]).collect();
                // Refinement window: a third of the smallest corner spacing.
                let mut spacing = f64::INFINITY;
                for rr in 0..rows {
                    for cc in 0..cols {
                        let p = corners[rr * cols + cc];
                        if cc + 1 < cols {
                            spacing = spacing.min((corners[rr * cols + cc + 1] - p).norm());
                        }
                        if rr + 1 < rows {
                            spacing = spacing.min((corners[(rr + 1) * cols + cc] - p).norm());
                        }
                    }
                }
                let win = (spacing / 3.0).clamp(2.0, 11.0);
                // Gradient orthogonality first (robust from the integer candidate), then the
                // point-symmetry refinement on the smoothed image (smoothing with a symmetric
                // kernel keeps the symmetry centre and removes the interpolation bias of a
                // sharp corner); see docs/calibration.md for the measured biases.
                for c in corners.iter_mut() {
                    *c = refine_corner(img, *c, win);
                    if let Some(q) = refine_corner_symmetric(&smooth, *c, win) {
                        *c = q;
                    }
                }
                if (cols + rows) % 2 == 1 && outer_square_is_light(img, &corners, cols, rows) {
                    corners = grid::rotate180(&corners);
                }
                return Ok(Detection {
                    points: corners,
                    cols,
                    rows,
                });
            }
            Err(e) => last_err = e,
        }
    }
    Err(last_err)
}

/// Phase of the ring's second harmonic at a candidate (direction of the bright diagonal).
fn saddle_phase(img: &GreyImage, p: &Point2<f64>, r: f64) -> f64 {
    let (mut c2, mut s2) = (0.0, 0.0);
    for n in 0..16 {
        let a = std::f64::consts::TAU * f64::from(n) / 16.0;
        let v = img.bilinear(p.x + r * a.cos(), p.y + r * a.sin());
        c2 += v * (2.0 * a).cos();
        s2 += v * (2.0 * a).sin();
    }
    0.5 * s2.atan2(c2)
}

/// True if the square diagonally outside corner 0 is lighter than the one inside it.
fn outer_square_is_light(img: &GreyImage, c: &[Point2<f64>], cols: usize, _rows: usize) -> bool {
    let p0 = c[0];
    let di = c[1] - p0;
    let dj = c[cols] - p0;
    let outside = p0 - (di + dj) * 0.5;
    let inside = p0 + (di + dj) * 0.5;
    img.bilinear(outside.x, outside.y) > img.bilinear(inside.x, inside.y)
}
