//! Test/bench support for the line extractor: renders laser lines with known analytic
//! centrelines (Gaussian cross profile of a given FWHM, distance-based), noise and speckle,
//! and measures extracted points against the truth.
#![allow(dead_code)]

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// A true centreline.
#[derive(Clone)]
pub enum Curve {
    /// Straight line through (x0, y0) at `angle_deg` from the +x axis.
    Line { x0: f64, y0: f64, angle_deg: f64 },
    /// Circle of radius r about (cx, cy).
    Circle { cx: f64, cy: f64, r: f64 },
    /// Graph y = y0 + tooth(x): trapezoidal thread-like ripple of `pp` px peak-to-peak and
    /// `period` px, flanks over `flank` of the period each, corners rounded by a Gaussian of
    /// `round_px` (as optics blur would), phase `phase` px.
    Tooth {
        y0: f64,
        pp: f64,
        period: f64,
        flank: f64,
        round_px: f64,
        phase: f64,
    },
}

impl Curve {
    /// Tooth ripple value at x (unrounded trapezoid).
    fn trapezoid(pp: f64, period: f64, flank: f64, x: f64) -> f64 {
        // One period: crest (flat) then falling flank, root (flat), rising flank.
        let f = flank.clamp(0.01, 0.49);
        let flat = 0.5 - f;
        let t = (x / period).rem_euclid(1.0);
        let h = if t < flat {
            1.0
        } else if t < flat + f {
            1.0 - (t - flat) / f
        } else if t < 2.0 * flat + f {
            0.0
        } else {
            (t - 2.0 * flat - f) / f
        };
        pp * (h - 0.5)
    }

    /// y of a Tooth graph at x (Gaussian-rounded trapezoid, evaluated by quadrature).
    pub fn graph_y(&self, x: f64) -> f64 {
        match *self {
            Curve::Tooth {
                y0,
                pp,
                period,
                flank,
                round_px,
                phase,
            } => {
                if round_px <= 0.0 {
                    return y0 + Self::trapezoid(pp, period, flank, x + phase);
                }
                let n = 8;
                let (mut s, mut wsum) = (0.0, 0.0);
                for k in -n..=n {
                    let dx = k as f64 * 4.0 * round_px / n as f64;
                    let w = (-dx * dx / (2.0 * round_px * round_px)).exp();
                    s += w * Self::trapezoid(pp, period, flank, x + phase + dx);
                    wsum += w;
                }
                y0 + s / wsum
            }
            _ => f64::NAN,
        }
    }

    /// Signed distance from (x, y) to the curve (positive on the +normal side:
    /// left of the direction for a line, outside for a circle, below (+y) for a tooth).
    pub fn signed_distance(&self, x: f64, y: f64) -> f64 {
        match *self {
            Curve::Line { x0, y0, angle_deg } => {
                let a = angle_deg.to_radians();
                let (nx, ny) = (-a.sin(), a.cos());
                (x - x0) * nx + (y - y0) * ny
            }
            Curve::Circle { cx, cy, r } => ((x - cx).powi(2) + (y - cy).powi(2)).sqrt() - r,
            Curve::Tooth { .. } => {
                // Coarse search then golden-section refinement of the foot point.
                let reach = 6.0;
                let mut best = (f64::INFINITY, x);
                let steps = 24;
                for k in 0..=steps {
                    let xs = x - reach + 2.0 * reach * k as f64 / steps as f64;
                    let d2 = (xs - x).powi(2) + (self.graph_y(xs) - y).powi(2);
                    if d2 < best.0 {
                        best = (d2, xs);
                    }
                }
                let h = 2.0 * reach / steps as f64;
                let (mut a, mut b) = (best.1 - h, best.1 + h);
                let gr = 0.618_033_988_75;
                let f = |xs: f64| (xs - x).powi(2) + (self.graph_y(xs) - y).powi(2);
                let mut c = b - gr * (b - a);
                let mut d = a + gr * (b - a);
                let (mut fc, mut fd) = (f(c), f(d));
                for _ in 0..28 {
                    if fc < fd {
                        b = d;
                        d = c;
                        fd = fc;
                        c = b - gr * (b - a);
                        fc = f(c);
                    } else {
                        a = c;
                        c = d;
                        fc = fd;
                        d = a + gr * (b - a);
                        fd = f(d);
                    }
                }
                let xf = 0.5 * (a + b);
                let dist = f(xf).sqrt();
                if y >= self.graph_y(x) {
                    dist
                } else {
                    -dist
                }
            }
        }
    }

    /// Fast lower bound check: may (x, y) be within `reach` of the curve?
    fn near(&self, x: f64, y: f64, reach: f64) -> bool {
        match *self {
            Curve::Tooth { y0, pp, .. } => (y - y0).abs() <= reach + pp,
            _ => self.signed_distance(x, y).abs() <= reach,
        }
    }
}

/// Rendering options.
#[derive(Clone)]
pub struct Render {
    pub width: usize,
    pub height: usize,
    /// FWHM of the Gaussian cross profile, px.
    pub fwhm_px: f64,
    /// Peak line contrast above background, DN.
    pub peak_dn: f64,
    /// Background level, DN.
    pub background_dn: f64,
    /// Additive Gaussian noise std, DN.
    pub noise_dn: f64,
    /// Speckle contrast (std/mean of the laser intensity), 0 = none.
    pub speckle: f64,
    /// Speckle grain size (FWHM of its correlation), px.
    pub speckle_grain_px: f64,
    pub seed: u64,
}

/// Renders curves into an 8-bit image (row-major, stride = width).
pub fn render_u8(curves: &[Curve], opt: &Render) -> Vec<u8> {
    render_f32(curves, opt)
        .into_iter()
        .map(|v| v.round().clamp(0.0, 255.0) as u8)
        .collect()
}

/// Renders curves into an f32 image in DN (no quantisation).
pub fn render_f32(curves: &[Curve], opt: &Render) -> Vec<f32> {
    let (w, h) = (opt.width, opt.height);
    let s = opt.fwhm_px / 2.354_820_045;
    let reach = 5.0 * s + 1.0;
    let mut laser = vec![0f64; w * h];
    for c in curves {
        for y in 0..h {
            for x in 0..w {
                let (xf, yf) = (x as f64, y as f64);
                if !c.near(xf, yf, reach) {
                    continue;
                }
                let d = c.signed_distance(xf, yf);
                if d.abs() <= reach {
                    laser[y * w + x] += opt.peak_dn * (-d * d / (2.0 * s * s)).exp();
                }
            }
        }
    }
    let mut rng = ChaCha8Rng::seed_from_u64(opt.seed);
    if opt.speckle > 0.0 {
        let field = correlated_field(w, h, opt.speckle_grain_px / 2.354_820_045, &mut rng);
        for (l, f) in laser.iter_mut().zip(field) {
            *l *= (1.0 + opt.speckle * f).max(0.0);
        }
    }
    let normal = Normal::new(0.0, opt.noise_dn.max(1e-12)).expect("finite std");
    laser
        .into_iter()
        .map(|l| {
            let n = if opt.noise_dn > 0.0 {
                normal.sample(&mut rng)
            } else {
                0.0
            };
            (opt.background_dn + l + n) as f32
        })
        .collect()
}

/// Unit-variance Gaussian random field with a Gaussian correlation of std `s` px.
fn correlated_field(w: usize, h: usize, s: f64, rng: &mut ChaCha8Rng) -> Vec<f64> {
    let white: Vec<f64> = (0..w * h).map(|_| rng.gen::<f64>() * 2.0 - 1.0).collect();
    // Smoothing white noise with a Gaussian of std g gives correlation std g*sqrt(2).
    let g = (s / 2f64.sqrt()).max(0.3);
    let r = (3.0 * g).ceil() as isize;
    let k: Vec<f64> = (-r..=r)
        .map(|i| (-(i * i) as f64 / (2.0 * g * g)).exp())
        .collect();
    let mut tmp = vec![0.0; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut a = 0.0;
            for (i, kv) in k.iter().enumerate() {
                let xx = (x as isize + i as isize - r).clamp(0, w as isize - 1) as usize;
                a += kv * white[y * w + xx];
            }
            tmp[y * w + x] = a;
        }
    }
    let mut out = vec![0.0; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut a = 0.0;
            for (i, kv) in k.iter().enumerate() {
                let yy = (y as isize + i as isize - r).clamp(0, h as isize - 1) as usize;
                a += kv * tmp[yy * w + x];
            }
            out[y * w + x] = a;
        }
    }
    let mean = out.iter().sum::<f64>() / out.len() as f64;
    let var = out.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / out.len() as f64;
    let sd = var.sqrt().max(1e-12);
    out.iter().map(|v| (v - mean) / sd).collect()
}

/// Error statistics of extracted points against a true curve.
#[derive(Debug, Clone, Copy)]
pub struct ErrorStats {
    pub n: usize,
    pub rms_px: f64,
    pub bias_px: f64,
    pub max_px: f64,
}

/// Signed distances of points (u, v) accepted by `keep` to the curve.
pub fn errors(curve: &Curve, pts: impl Iterator<Item = (f64, f64)>) -> ErrorStats {
    let d: Vec<f64> = pts.map(|(u, v)| curve.signed_distance(u, v)).collect();
    let n = d.len();
    let nf = n.max(1) as f64;
    ErrorStats {
        n,
        rms_px: (d.iter().map(|x| x * x).sum::<f64>() / nf).sqrt(),
        bias_px: d.iter().sum::<f64>() / nf,
        max_px: d.iter().fold(0.0f64, |a, b| a.max(b.abs())),
    }
}
