//! Linking of Steger candidates into ordered chains (Steger 1998, Sec. 4), gap bridging,
//! and orientation/ordering of the final polylines.

use super::steger::Candidate;
use super::{LinePoint, Polyline};

/// Neighbour offsets by octant (0 = +x, counter-clockwise in (x, y) with y down: 2 = +y).
const OCT: [(i32, i32); 8] = [
    (1, 0),
    (1, 1),
    (0, 1),
    (-1, 1),
    (-1, 0),
    (-1, -1),
    (0, -1),
    (1, -1),
];

/// Candidate states during linking.
const FREE: u8 = 0;
const SUPPRESSED: u8 = 1;
const IN_CHAIN: u8 = 2;

fn octant(tx: f32, ty: f32) -> usize {
    let a = ty.atan2(tx);
    let o = (a / std::f32::consts::FRAC_PI_4).round() as i32;
    o.rem_euclid(8) as usize
}

/// Chains of candidate indices in one flat arena, with the linker's reusable buffers.
#[derive(Debug, Default)]
pub(crate) struct Chains {
    /// Candidate indices of every chain, chain after chain.
    idx: Vec<u32>,
    /// Each chain's range in `idx`.
    ranges: Vec<std::ops::Range<usize>>,
    /// Candidate states (FREE, SUPPRESSED, IN_CHAIN).
    used: Vec<u8>,
    /// Seed candidates, strongest first.
    seeds: Vec<u32>,
    /// The two halves grown from a seed (forward, backward).
    halves: [Vec<u32>; 2],
}

impl Chains {
    /// Number of chains.
    pub fn len(&self) -> usize {
        self.ranges.len()
    }

    /// Chain `k`'s candidate indices, in order along the line.
    pub fn chain(&self, k: usize) -> &[u32] {
        &self.idx[self.ranges[k].clone()]
    }
}

/// Links candidates into chains of candidate indices (replacing `chains`' content); seeds are
/// candidates with strength at least `high`, every candidate (already above low) may extend a
/// chain; `max_turn_rad` bounds the normal change between neighbours.
pub(crate) fn link(
    cands: &[Candidate],
    index: &[u32],
    rw: usize,
    rh: usize,
    high: f32,
    max_turn_rad: f32,
    chains: &mut Chains,
) {
    let Chains {
        idx,
        ranges,
        used,
        seeds,
        halves,
    } = chains;
    idx.clear();
    ranges.clear();
    used.clear();
    used.resize(cands.len(), FREE);
    seeds.clear();
    seeds.extend((0..cands.len() as u32).filter(|&c| cands[c as usize].strength >= high));
    // Strongest first, ties in index order (what a stable sort gives, without its buffer).
    seeds.sort_unstable_by(|&a, &b| {
        cands[b as usize]
            .strength
            .total_cmp(&cands[a as usize].strength)
            .then(a.cmp(&b))
    });
    let at = |i: i32, j: i32| -> Option<u32> {
        if i < 0 || j < 0 || i as usize >= rw || j as usize >= rh {
            return None;
        }
        let v = index[j as usize * rw + i as usize];
        (v != u32::MAX).then_some(v)
    };
    for &seed in seeds.iter() {
        if used[seed as usize] != FREE {
            continue;
        }
        used[seed as usize] = IN_CHAIN;
        suppress_across(cands, seed, &at, used);
        let s = cands[seed as usize];
        for h in halves.iter_mut() {
            h.clear();
        }
        for (h, sign) in [1.0f32, -1.0].into_iter().enumerate() {
            let mut cur = seed;
            let (mut tx, mut ty) = (-s.ny * sign, s.nx * sign);
            loop {
                let c = cands[cur as usize];
                let o = octant(tx, ty);
                let mut best: Option<(f32, u32)> = None;
                for d in [7usize, 0, 1] {
                    let (dx, dy) = OCT[(o + d) % 8];
                    if let Some(n) = at(c.i as i32 + dx, c.j as i32 + dy) {
                        let nc = cands[n as usize];
                        let (ex, ey) = (nc.x - c.x, nc.y - c.y);
                        // Must advance along the line; duplicates of the current cross
                        // section (beside it, not ahead) are not a way on.
                        if ex * tx + ey * ty < 0.3 || used[n as usize] == SUPPRESSED {
                            continue;
                        }
                        let dist = (ex * ex + ey * ey).sqrt();
                        let dot = (nc.nx * c.nx + nc.ny * c.ny).abs().min(1.0);
                        let beta = dot.acos();
                        if beta > max_turn_rad {
                            continue;
                        }
                        let cost = dist + beta;
                        if best.is_none_or(|(bc, _)| cost < bc) {
                            best = Some((cost, n));
                        }
                    }
                }
                let Some((_, n)) = best else { break };
                if used[n as usize] == IN_CHAIN {
                    break;
                }
                used[n as usize] = IN_CHAIN;
                suppress_across(cands, n, &at, used);
                let nc = cands[n as usize];
                let (mut ntx, mut nty) = (-nc.ny, nc.nx);
                if ntx * tx + nty * ty < 0.0 {
                    ntx = -ntx;
                    nty = -nty;
                }
                tx = ntx;
                ty = nty;
                halves[h].push(n);
                cur = n;
            }
        }
        // Backward half reversed, the seed, the forward half.
        let start = idx.len();
        idx.extend(halves[1].iter().rev());
        idx.push(seed);
        idx.extend_from_slice(&halves[0]);
        ranges.push(start..idx.len());
    }
}

/// Marks the candidates of the same cross section as `c` (within 0.5 px along the line and
/// 1.2 px across it, in the 5x5 neighbourhood) as used: parallel duplicates of one line.
fn suppress_across(
    cands: &[Candidate],
    c: u32,
    at: &impl Fn(i32, i32) -> Option<u32>,
    used: &mut [u8],
) {
    let cc = cands[c as usize];
    let (tx, ty) = (-cc.ny, cc.nx);
    for dj in -2..=2 {
        for di in -2..=2 {
            if di == 0 && dj == 0 {
                continue;
            }
            if let Some(n) = at(cc.i as i32 + di, cc.j as i32 + dj) {
                let nc = cands[n as usize];
                let (ex, ey) = (nc.x - cc.x, nc.y - cc.y);
                let along = (ex * tx + ey * ty).abs();
                let across = (ex * cc.nx + ey * cc.ny).abs();
                let dot = (nc.nx * cc.nx + nc.ny * cc.ny).abs();
                if along < 0.5 && across < 1.2 && dot > 0.7 && used[n as usize] == FREE {
                    used[n as usize] = SUPPRESSED;
                }
            }
        }
    }
}

fn tangent_at_end(p: &[LinePoint], start: bool) -> (f64, f64) {
    let n = p.len();
    let k = n.saturating_sub(1).min(5);
    let (a, b) = if start {
        (p[k], p[0])
    } else {
        (p[n - 1 - k], p[n - 1])
    };
    let (dx, dy) = (b.u - a.u, b.v - a.v);
    let l = (dx * dx + dy * dy).sqrt().max(1e-9);
    (dx / l, dy / l)
}

/// Joins polylines whose ends face each other across a gap of at most `max_gap_px`
/// (outward end tangents and the gap direction within ~30 deg); the emptied polylines go to
/// `spare` (their buffers are reused).
pub(crate) fn bridge_gaps(lines: &mut Vec<Polyline>, max_gap_px: f64, spare: &mut Vec<Polyline>) {
    if max_gap_px <= 0.0 {
        return;
    }
    let cos_max = 30f64.to_radians().cos();
    loop {
        let mut best: Option<(f64, usize, bool, usize, bool)> = None;
        for a in 0..lines.len() {
            for b in 0..lines.len() {
                if a == b || lines[a].points.len() < 2 || lines[b].points.len() < 2 {
                    continue;
                }
                for ea in [false, true] {
                    for eb in [false, true] {
                        if a > b {
                            continue;
                        }
                        let pa = &lines[a].points;
                        let pb = &lines[b].points;
                        let qa = if ea { pa[0] } else { pa[pa.len() - 1] };
                        let qb = if eb { pb[0] } else { pb[pb.len() - 1] };
                        let (gx, gy) = (qb.u - qa.u, qb.v - qa.v);
                        let gap = (gx * gx + gy * gy).sqrt();
                        if gap > max_gap_px || gap < 1e-9 {
                            continue;
                        }
                        let (ta, tb) = (tangent_at_end(pa, ea), tangent_at_end(pb, eb));
                        let (ux, uy) = (gx / gap, gy / gap);
                        if ta.0 * ux + ta.1 * uy < cos_max || -(tb.0 * ux + tb.1 * uy) < cos_max {
                            continue;
                        }
                        if best.is_none_or(|bb| gap < bb.0) {
                            best = Some((gap, a, ea, b, eb));
                        }
                    }
                }
            }
        }
        let Some((_, a, ea, b, eb)) = best else {
            return;
        };
        let mut lb = lines.swap_remove(b);
        let la = &mut lines[a];
        // Make a end at its joined end and b start at its joined end.
        if ea {
            la.points.reverse();
        }
        if !eb {
            lb.points.reverse();
        }
        la.points.extend_from_slice(&lb.points);
        spare.push(lb);
    }
}

/// Orients each polyline along its dominant direction (increasing u if it runs more
/// horizontally, else increasing v) and sorts by first point (v, then u), stably.
pub(crate) fn orient_and_sort(lines: &mut [Polyline]) {
    for l in lines.iter_mut() {
        let (Some(a), Some(b)) = (l.points.first(), l.points.last()) else {
            continue;
        };
        let (du, dv) = (b.u - a.u, b.v - a.v);
        if (du.abs() >= dv.abs() && du < 0.0) || (du.abs() < dv.abs() && dv < 0.0) {
            l.points.reverse();
        }
    }
    // Insertion sort: stable like `sort_by` without its buffer (a region holds few lines).
    let after = |a: &Polyline, b: &Polyline| {
        let (pa, pb) = (a.points[0], b.points[0]);
        pa.v.total_cmp(&pb.v).then(pa.u.total_cmp(&pb.u)) == std::cmp::Ordering::Greater
    };
    for i in 1..lines.len() {
        let mut j = i;
        while j > 0 && after(&lines[j - 1], &lines[j]) {
            lines.swap(j - 1, j);
            j -= 1;
        }
    }
}
