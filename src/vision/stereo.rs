//! Stereo matching of one prism face's laser profile between the two virtual cameras: every
//! centreline point of one view is paired with the exact intersection of its epipolar line with
//! the other view's profile (in undistorted normalised coordinates, where the epipolar line is
//! straight), resolving multiple crossings by continuity and rejecting what cannot be matched.
//! The degenerate case (epipolar lines running along the profile) is detected and reported.

use crate::base::{Intrinsics, RigidTransform};
use nalgebra::{Matrix3, Vector3};

/// Errors of the stereo stage for one face.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StereoError {
    /// One of the views has no profile points.
    #[error("no profile in the {view} view")]
    NoProfile {
        /// "left" or "right".
        view: &'static str,
    },
    /// The epipolar lines run along the profile: disparity cannot be measured.
    #[error("degenerate geometry: epipolar lines run along the profile for {percent:.0} % of the points (angle below {min_angle_deg} deg); the laser plane passes near the baseline")]
    Degenerate {
        /// Share of the points affected, percent.
        percent: f64,
        /// Angle threshold, degrees.
        min_angle_deg: f64,
    },
    /// Too few points could be matched.
    #[error("only {matched} of {candidates} points matched on epipolar lines")]
    TooFewMatches {
        /// Points matched.
        matched: usize,
        /// Points tried.
        candidates: usize,
    },
}

/// Epipolar geometry of the calibrated virtual pair in normalised coordinates.
#[derive(Debug, Clone, Copy)]
pub struct EpipolarGeometry {
    /// Essential matrix: x_r^T E x_l = 0.
    pub essential: Matrix3<f64>,
    /// Rotation right-from-left.
    pub r: Matrix3<f64>,
    /// Translation right-from-left, mm.
    pub t: Vector3<f64>,
}

impl EpipolarGeometry {
    /// From the calibration's relative pose (x_r = R x_l + T).
    pub fn new(right_from_left: &RigidTransform) -> EpipolarGeometry {
        let r = right_from_left.r();
        let t = right_from_left.t();
        let tx = Matrix3::new(0.0, -t.z, t.y, t.z, 0.0, -t.x, -t.y, t.x, 0.0);
        EpipolarGeometry {
            essential: tx * r,
            r,
            t,
        }
    }
}

/// Options of the matcher.
#[derive(Debug, Clone, Copy)]
pub struct StereoOptions {
    /// Smallest angle between epipolar line and profile tangent to accept a crossing, degrees.
    pub min_angle_deg: f64,
    /// Share of degenerate points above which the face is reported degenerate.
    pub max_degenerate_fraction: f64,
    /// Minimum number of matches for a face.
    pub min_matches: usize,
    /// Largest jump of the crossing along the other profile between neighbouring points,
    /// in points of the other profile.
    pub max_jump_points: f64,
}

impl Default for StereoOptions {
    fn default() -> Self {
        StereoOptions {
            min_angle_deg: 8.0,
            max_degenerate_fraction: 0.5,
            min_matches: 30,
            max_jump_points: 12.0,
        }
    }
}

/// A matched pair of undistorted normalised points (x/z, y/z) in the left and right cameras.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StereoMatch {
    /// Left camera normalised point.
    pub left: [f64; 2],
    /// Right camera normalised point.
    pub right: [f64; 2],
}

/// Undistorted normalised polylines of one view and face, pieces kept apart.
#[derive(Debug, Clone, Default)]
pub struct NormProfile {
    /// Points of all pieces, in order.
    pub points: Vec<[f64; 2]>,
    /// Start index of each piece in `points`; a piece ends where the next starts.
    pub starts: Vec<usize>,
}

impl NormProfile {
    /// Empties the profile, keeping its storage.
    pub fn clear(&mut self) {
        self.points.clear();
        self.starts.clear();
    }

    /// Appends one polyline given as pixels, undistorting each point.
    pub fn push_piece(&mut self, intr: &Intrinsics, pixels: impl Iterator<Item = [f64; 2]>) {
        let start = self.points.len();
        self.points.extend(pixels.map(|[u, v]| {
            let (x, y) = intr.undistort_pixel(u, v);
            [x, y]
        }));
        if self.points.len() > start {
            self.starts.push(start);
        }
    }

    fn piece_end(&self, piece: usize) -> usize {
        self.starts
            .get(piece + 1)
            .copied()
            .unwrap_or(self.points.len())
    }
}

/// Counters of one face's matching.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MatchStats {
    /// Points tried.
    pub candidates: usize,
    /// Points matched.
    pub matched: usize,
    /// Points rejected because the epipolar line ran along the profile.
    pub degenerate: usize,
    /// Points whose epipolar line missed the other profile.
    pub unmatched: usize,
    /// Points with more than one crossing.
    pub ambiguous: usize,
}

/// A crossing of an epipolar line with the other profile.
#[derive(Debug, Clone, Copy)]
struct Crossing {
    /// Continuous position along the other profile (global point index + fraction).
    param: f64,
    point: [f64; 2],
    /// |sin| of the angle between epipolar line and profile tangent.
    sin_angle: f64,
}

/// Reusable buffers of the matcher.
#[derive(Debug, Default)]
pub struct StereoScratch {
    crossings: Vec<[Option<Crossing>; 4]>,
    counts: Vec<u8>,
    theta: Vec<f64>,
    buckets: Vec<Vec<u32>>,
    piece_of: Vec<u32>,
    pairs: Vec<([f64; 2], [f64; 2])>,
}

/// Matches `from` points (view A) to crossings on `to` (view B). `line_of` maps a point of A to
/// its epipolar line (a, b, c) in B's normalised plane. Output pairs are (A point, B point).
#[allow(clippy::too_many_arguments)]
fn match_directed(
    from: &NormProfile,
    to: &NormProfile,
    epipole_from: [f64; 3],
    epipole: [f64; 3],
    line_of: impl Fn([f64; 2]) -> [f64; 3],
    opts: &StereoOptions,
    scratch: &mut StereoScratch,
    out: &mut Vec<([f64; 2], [f64; 2])>,
    stats: &mut MatchStats,
) {
    let n = from.points.len();
    scratch.crossings.clear();
    scratch.crossings.resize(n, [None; 4]);
    scratch.counts.clear();
    scratch.counts.resize(n, 0);
    let min_sin = opts.min_angle_deg.to_radians().sin();
    // Index of `to`'s segments by epipolar-pencil angle: every epipolar line passes through the
    // epipole, so a line is one angle, and only segments whose angle span holds it can cross it.
    let e = epipole;
    let pencil = |a: f64, b: f64| b.atan2(a);
    let theta0 = to
        .points
        .first()
        .map(|q| pencil(e[1] - e[2] * q[1], e[2] * q[0] - e[0]))
        .unwrap_or(0.0);
    let wrap = |t: f64| {
        let d = t - theta0;
        d - std::f64::consts::PI * (d / std::f64::consts::PI).round()
    };
    scratch.theta.clear();
    scratch.theta.extend(
        to.points
            .iter()
            .map(|q| wrap(pencil(e[1] - e[2] * q[1], e[2] * q[0] - e[0]))),
    );
    let (tmin, tmax) = scratch
        .theta
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &t| {
            (a.min(t), b.max(t))
        });
    let nb = to.points.len().clamp(16, 4096);
    let width = ((tmax - tmin) / nb as f64).max(1e-15);
    let bucket = |t: f64| ((t - tmin) / width).floor();
    // Buckets are only ever added (never dropped), so their capacity is reused frame to frame.
    if scratch.buckets.len() < nb {
        scratch.buckets.resize_with(nb, Vec::new);
    }
    for b in scratch.buckets[..nb].iter_mut() {
        b.clear();
    }
    scratch.piece_of.clear();
    scratch.piece_of.resize(to.points.len(), 0);
    for piece in 0..to.starts.len() {
        let (s, e) = (to.starts[piece], to.piece_end(piece));
        for j in s..e {
            scratch.piece_of[j] = piece as u32;
        }
        for j in s..e.saturating_sub(1) {
            let (a, b) = (scratch.theta[j], scratch.theta[j + 1]);
            let (lo, hi) = (
                bucket(a.min(b)).max(0.0) as usize,
                (bucket(a.max(b)) as usize).min(nb - 1),
            );
            for bk in lo..=hi {
                scratch.buckets[bk].push(j as u32);
            }
        }
    }
    let ef = epipole_from;
    for (i, &pa) in from.points.iter().enumerate() {
        // Degenerate point: its own epipolar line (through the epipole) runs along the profile's
        // tangent, smoothed over +-3 points so centreline noise does not hide it.
        let piece = from.starts.partition_point(|&st| st <= i) - 1;
        let (ps, pe) = (from.starts[piece], from.piece_end(piece));
        let (a, b) = (i.saturating_sub(3).max(ps), (i + 3).min(pe - 1));
        if b > a {
            let tg = [
                from.points[b][0] - from.points[a][0],
                from.points[b][1] - from.points[a][1],
            ];
            let le = [ef[1] - ef[2] * pa[1], ef[2] * pa[0] - ef[0]];
            let (nt, nl) = (tg[0].hypot(tg[1]), le[0].hypot(le[1]));
            // The line's normal is le; sin(angle line-tangent) = |le . tg| / (|le| |tg|).
            if nt > 0.0 && nl > 0.0 && (le[0] * tg[0] + le[1] * tg[1]).abs() < min_sin * nt * nl {
                stats.candidates += 1;
                stats.degenerate += 1;
                continue;
            }
        }
        let l = line_of(pa);
        let norm = (l[0] * l[0] + l[1] * l[1]).sqrt();
        if norm == 0.0 {
            continue;
        }
        let l = [l[0] / norm, l[1] / norm, l[2] / norm];
        let f = |q: &[f64; 2]| l[0] * q[0] + l[1] * q[1] + l[2];
        let mut cnt = 0u8;
        let mut degenerate = false;
        let bq = bucket(wrap(pencil(l[0], l[1])));
        let cands: &[u32] = if bq >= 0.0 && (bq as usize) < nb {
            &scratch.buckets[bq as usize]
        } else {
            &[]
        };
        for &j in cands {
            let j = j as usize;
            let piece = scratch.piece_of[j] as usize;
            let (s, e) = (to.starts[piece], to.piece_end(piece));
            {
                let (f0, f1) = (f(&to.points[j]), f(&to.points[j + 1]));
                if (f0 > 0.0) == (f1 > 0.0) || f0 == f1 {
                    continue;
                }
                let Some(c) = exact_crossing(&to.points[s..e], j - s, &l) else {
                    continue;
                };
                let c = Crossing {
                    param: (j as f64) + c.0,
                    point: c.1,
                    sin_angle: c.2,
                };
                if c.sin_angle < min_sin {
                    degenerate = true;
                    continue;
                }
                if (cnt as usize) < 4 {
                    scratch.crossings[i][cnt as usize] = Some(c);
                }
                cnt = cnt.saturating_add(1);
            }
        }
        scratch.counts[i] = cnt;
        stats.candidates += 1;
        if cnt == 0 {
            if degenerate {
                stats.degenerate += 1;
            } else {
                stats.unmatched += 1;
            }
        } else if cnt > 1 {
            stats.ambiguous += 1;
        }
    }
    // Continuity: walk along A; unique crossings anchor, ambiguous ones take the crossing
    // nearest the last accepted position; jumps beyond the limit are rejected.
    let mut last: Option<(usize, f64)> = None;
    for piece in 0..from.starts.len() {
        let (s, e) = (from.starts[piece], from.piece_end(piece));
        for i in s..e {
            let cnt = scratch.counts[i] as usize;
            if cnt == 0 || cnt > 4 {
                continue;
            }
            let cands = &scratch.crossings[i][..cnt];
            let pick = match (cnt, last) {
                (1, _) => cands[0],
                (_, Some((_, lp))) => {
                    let mut best = cands[0].unwrap_or_else(unreachable_crossing);
                    for c in cands.iter().flatten() {
                        if (c.param - lp).abs() < (best.param - lp).abs() {
                            best = *c;
                        }
                    }
                    Some(best)
                }
                _ => None,
            };
            let Some(c) = pick else { continue };
            if let Some((li, lp)) = last {
                let steps = (i - li).max(1) as f64;
                if cnt > 1 && (c.param - lp).abs() > opts.max_jump_points * steps {
                    continue;
                }
            }
            last = Some((i, c.param));
            out.push((from.points[i], c.point));
        }
    }
}

fn unreachable_crossing() -> Crossing {
    Crossing {
        param: f64::INFINITY,
        point: [f64::NAN; 2],
        sin_angle: 0.0,
    }
}

/// Sub-pixel crossing of the line `l` (unit normal form) with the profile between points j and
/// j+1, on the cubic (Catmull-Rom) curve through points j-1..j+2, solved by Newton's method:
/// the exact intersection with the smooth curve, not the chord. Returns (fraction, point,
/// |sin angle| between line and tangent).
fn exact_crossing(pts: &[[f64; 2]], j: usize, l: &[f64; 3]) -> Option<(f64, [f64; 2], f64)> {
    let p1 = pts[j];
    let p2 = pts[j + 1];
    let p0 = if j > 0 {
        pts[j - 1]
    } else {
        [2.0 * p1[0] - p2[0], 2.0 * p1[1] - p2[1]]
    };
    let p3 = if j + 2 < pts.len() {
        pts[j + 2]
    } else {
        [2.0 * p2[0] - p1[0], 2.0 * p2[1] - p1[1]]
    };
    let curve = |t: f64| -> ([f64; 2], [f64; 2]) {
        let t2 = t * t;
        let t3 = t2 * t;
        let mut p = [0.0; 2];
        let mut d = [0.0; 2];
        for k in 0..2 {
            let (a, b, c, e) = (p0[k], p1[k], p2[k], p3[k]);
            p[k] = 0.5
                * (2.0 * b
                    + (-a + c) * t
                    + (2.0 * a - 5.0 * b + 4.0 * c - e) * t2
                    + (-a + 3.0 * b - 3.0 * c + e) * t3);
            d[k] = 0.5
                * ((-a + c)
                    + 2.0 * (2.0 * a - 5.0 * b + 4.0 * c - e) * t
                    + 3.0 * (-a + 3.0 * b - 3.0 * c + e) * t2);
        }
        (p, d)
    };
    let g = |p: &[f64; 2]| l[0] * p[0] + l[1] * p[1] + l[2];
    let (g0, g1) = (g(&p1), g(&p2));
    let mut t = g0 / (g0 - g1);
    let (mut lo, mut hi) = (0.0, 1.0);
    for _ in 0..8 {
        let (p, d) = curve(t);
        let gv = g(&p);
        if (gv > 0.0) == (g0 > 0.0) {
            lo = t;
        } else {
            hi = t;
        }
        let gd = l[0] * d[0] + l[1] * d[1];
        let mut tn = if gd != 0.0 {
            t - gv / gd
        } else {
            0.5 * (lo + hi)
        };
        if !(tn > lo && tn < hi) {
            tn = 0.5 * (lo + hi);
        }
        if (tn - t).abs() < 1e-12 {
            t = tn;
            break;
        }
        t = tn;
    }
    let (p, d) = curve(t);
    let dn = (d[0] * d[0] + d[1] * d[1]).sqrt();
    if dn == 0.0 || !p[0].is_finite() {
        return None;
    }
    // The line's direction is (-l1, l0); sin of the angle to the tangent = |l . d| / |d|.
    let sin_angle = (l[0] * d[0] + l[1] * d[1]).abs() / dn;
    Some((t, p, sin_angle))
}

/// Matches one face's profile between the views, both ways (left points onto the right profile
/// and right points onto the left profile), so the matched set samples both views' centreline
/// errors symmetrically. Appends to `out`.
pub fn match_face(
    geom: &EpipolarGeometry,
    left: &NormProfile,
    right: &NormProfile,
    opts: &StereoOptions,
    scratch: &mut StereoScratch,
    out: &mut Vec<StereoMatch>,
) -> Result<MatchStats, StereoError> {
    if left.points.is_empty() {
        return Err(StereoError::NoProfile { view: "left" });
    }
    if right.points.is_empty() {
        return Err(StereoError::NoProfile { view: "right" });
    }
    let start = out.len();
    let mut stats = MatchStats::default();
    // Epipoles: in the right image the left centre (x_r = R 0 + T), in the left image the
    // right centre (-R^T T). Left point -> line in the right image: l_r = E x_l; right point
    // -> line in the left image: l_l = E^T x_r.
    let t = geom.t;
    let el = -(geom.r.transpose() * t);
    let (el, er) = ([el.x, el.y, el.z], [t.x, t.y, t.z]);
    let mut pairs = std::mem::take(&mut scratch.pairs);
    for left_to_right in [true, false] {
        let (from, to, e_from, e_to, m) = if left_to_right {
            (left, right, el, er, geom.essential)
        } else {
            (right, left, er, el, geom.essential.transpose())
        };
        pairs.clear();
        match_directed(
            from,
            to,
            e_from,
            e_to,
            |p| {
                let v = m * Vector3::new(p[0], p[1], 1.0);
                [v.x, v.y, v.z]
            },
            opts,
            scratch,
            &mut pairs,
            &mut stats,
        );
        out.extend(pairs.drain(..).map(|(a, b)| match left_to_right {
            true => StereoMatch { left: a, right: b },
            false => StereoMatch { left: b, right: a },
        }));
    }
    scratch.pairs = pairs;
    stats.matched = out.len() - start;
    let deg_frac = stats.degenerate as f64 / stats.candidates.max(1) as f64;
    if deg_frac > opts.max_degenerate_fraction {
        out.truncate(start);
        return Err(StereoError::Degenerate {
            percent: 100.0 * deg_frac,
            min_angle_deg: opts.min_angle_deg,
        });
    }
    if stats.matched < opts.min_matches {
        out.truncate(start);
        return Err(StereoError::TooFewMatches {
            matched: stats.matched,
            candidates: stats.candidates,
        });
    }
    Ok(stats)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crossing_on_straight_segment_is_exact() {
        let pts: Vec<[f64; 2]> = (0..5).map(|i| [i as f64, 2.0 * i as f64]).collect();
        // Vertical line x = 1.3.
        let (t, p, s) = exact_crossing(&pts, 1, &[1.0, 0.0, -1.3]).unwrap();
        assert!((t - 0.3).abs() < 1e-12 && (p[1] - 2.6).abs() < 1e-12);
        assert!((s - 1.0 / 5f64.sqrt()).abs() < 1e-12);
    }

    #[test]
    fn crossing_on_curve_beats_the_chord() {
        // Points on a parabola y = x^2 / 10 at unit spacing; cross with x = 2.5.
        let pts: Vec<[f64; 2]> = (0..6).map(|i| [i as f64, (i * i) as f64 / 10.0]).collect();
        let (_, p, _) = exact_crossing(&pts, 2, &[1.0, 0.0, -2.5]).unwrap();
        let chord = (0.4 + 0.9) / 2.0;
        let truth = 0.625;
        assert!((p[1] - truth).abs() < 0.2 * (chord - truth).abs());
    }
}
