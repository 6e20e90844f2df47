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

/// The octant (0..8, see `OCT`) nearest to the direction (tx, ty): round(atan2 / 45 deg)
/// by comparisons with tan(22.5 deg) instead of atan2.
fn octant(tx: f32, ty: f32) -> usize {
    const T: f32 = 0.414_213_57; // tan(pi / 8)
    let (ax, ay) = (tx.abs(), ty.abs());
    // Octant of the first quadrant's mirror image: 0 (along x), 1 (diagonal), 2 (along y).
    let q = if ay <= T * ax {
        0
    } else if ax <= T * ay {
        2
    } else {
        1
    };
    match (tx >= 0.0, ty >= 0.0) {
        (true, true) => q,
        (false, true) => 4 - q,
        (false, false) => (4 + q) % 8,
        (true, false) => (8 - q) % 8,
    }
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
    seeds: Vec<u64>,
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
    // Strongest first, ties in index order (what a stable sort gives, without its buffer), as
    // one u64 key per seed: a seed's strength is positive (>= high > 0), so its bit pattern
    // orders as the value; the key is (u32::MAX - bits, index), sorted ascending.
    seeds.extend((0..cands.len() as u32).filter_map(|c| {
        let st = cands[c as usize].strength;
        (st >= high).then(|| (((u32::MAX - st.to_bits()) as u64) << 32) | c as u64)
    }));
    seeds.sort_unstable();
    let cos_turn_lo = max_turn_rad.cos() - 1e-4;
    let at = |i: i32, j: i32| -> Option<u32> {
        if i < 0 || j < 0 || i as usize >= rw || j as usize >= rh {
            return None;
        }
        let v = index[j as usize * rw + i as usize];
        (v != u32::MAX).then_some(v)
    };
    for &key in seeds.iter() {
        let seed = key as u32;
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
                        let dot = (nc.nx * c.nx + nc.ny * c.ny).abs().min(1.0);
                        // acos only where the turn can pass (a margin below cos max_turn).
                        if dot < cos_turn_lo {
                            continue;
                        }
                        let dist = (ex * ex + ey * ey).sqrt();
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
            // Only free candidates can be suppressed: tested first, before the geometry.
            if let Some(n) =
                at(cc.i as i32 + di, cc.j as i32 + dj).filter(|&n| used[n as usize] == FREE)
            {
                let nc = cands[n as usize];
                let (ex, ey) = (nc.x - cc.x, nc.y - cc.y);
                let along = (ex * tx + ey * ty).abs();
                let across = (ex * cc.nx + ey * cc.ny).abs();
                let dot = (nc.nx * cc.nx + nc.ny * cc.ny).abs();
                if along < 0.5 && across < 1.2 && dot > 0.7 {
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

/// Profile sums of one line: points tested, points with two falling sides, contrast sum (DN).
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct ProfileAcc {
    /// Points whose profile was sampled.
    pub n: usize,
    /// Of those, points with two falling sides.
    pub ridge_n: usize,
    /// Sum of the points' contrast above the image beside the line, DN.
    pub contrast_sum: f64,
}

impl ProfileAcc {
    fn add(&mut self, o: &ProfileAcc) {
        self.n += o.n;
        self.ridge_n += o.ridge_n;
        self.contrast_sum += o.contrast_sum;
    }
}

/// Largest number of join candidates kept per line end (the nearest ones): bounds the work.
const MAX_CANDIDATES_PER_END: usize = 8;

/// One line end: position, outward unit tangent, grid cell.
#[derive(Debug, Clone, Copy)]
struct End {
    cell: (i32, i32),
    u: f64,
    v: f64,
    t: (f64, f64),
}

/// Reusable buffers of the gap bridging: a grid of line ends (sorted by cell), join
/// candidates, the chosen joins.
#[derive(Debug, Default)]
pub(crate) struct Bridger {
    ends: Vec<End>,
    order: Vec<u32>,
    pairs: Vec<(f64, u32, u32)>,
    near: Vec<(f64, u32)>,
    parent: Vec<u32>,
    link: Vec<u32>,
    seen: Vec<bool>,
    out: Vec<Polyline>,
    out_acc: Vec<ProfileAcc>,
}

fn find(parent: &mut [u32], mut x: u32) -> u32 {
    while parent[x as usize] != x {
        let p = parent[parent[x as usize] as usize];
        parent[x as usize] = p;
        x = p;
    }
    x
}

impl Bridger {
    /// Joins polylines whose ends face each other across a gap of at most `max_gap_px`, in
    /// O(n log n): the ends sit in a grid of `max_gap_px` cells (sorted by cell, found by binary
    /// search), each end keeps its nearest few partners that pass the facing test, and the
    /// joins are taken shortest first, each end at most once, never closing a loop. Facing:
    /// both outward end tangents within 30 deg of the gap direction; for gaps longer than
    /// 8 px also each end within 1.5 px + 4 % of the gap of the other's tangent line (the
    /// pieces of one line, broken by dark stretches). `acc` runs parallel to `lines` and is
    /// merged with them; emptied polylines go to `spare`. Returns the number of joins.
    pub fn bridge(
        &mut self,
        lines: &mut Vec<Polyline>,
        acc: &mut Vec<ProfileAcc>,
        max_gap_px: f64,
        spare: &mut Vec<Polyline>,
    ) -> usize {
        let n = lines.len();
        if max_gap_px <= 0.0 || n < 2 {
            return 0;
        }
        let cos_max = 30f64.to_radians().cos();
        let cell = max_gap_px;
        self.ends.clear();
        for l in lines.iter() {
            for start in [true, false] {
                let p = &l.points;
                let q = if start { p[0] } else { p[p.len() - 1] };
                self.ends.push(End {
                    cell: ((q.u / cell).floor() as i32, (q.v / cell).floor() as i32),
                    u: q.u,
                    v: q.v,
                    t: tangent_at_end(p, start),
                });
            }
        }
        let ends = &self.ends;
        self.order.clear();
        self.order.extend(0..ends.len() as u32);
        self.order.sort_unstable_by_key(|&e| ends[e as usize].cell);
        self.pairs.clear();
        for (ea, a) in ends.iter().enumerate() {
            self.near.clear();
            for dy in -1..=1 {
                for dx in -1..=1 {
                    let c = (a.cell.0 + dx, a.cell.1 + dy);
                    let lo = self.order.partition_point(|&e| ends[e as usize].cell < c);
                    for &eb in self.order[lo..].iter() {
                        let b = &ends[eb as usize];
                        if b.cell != c {
                            break;
                        }
                        // Each pair once (a < b), never a line with itself.
                        if eb as usize <= ea || eb as usize / 2 == ea / 2 {
                            continue;
                        }
                        let (gx, gy) = (b.u - a.u, b.v - a.v);
                        let gap = (gx * gx + gy * gy).sqrt();
                        if gap > max_gap_px || gap < 1e-9 {
                            continue;
                        }
                        let (ux, uy) = (gx / gap, gy / gap);
                        if a.t.0 * ux + a.t.1 * uy < cos_max || -(b.t.0 * ux + b.t.1 * uy) < cos_max
                        {
                            continue;
                        }
                        if gap > 8.0 {
                            let tol = 1.5 + 0.04 * gap;
                            let off_a = (a.t.0 * gy - a.t.1 * gx).abs();
                            let off_b = (b.t.0 * gy - b.t.1 * gx).abs();
                            if off_a > tol || off_b > tol {
                                continue;
                            }
                        }
                        self.near.push((gap, eb));
                    }
                }
            }
            if self.near.len() > MAX_CANDIDATES_PER_END {
                self.near
                    .select_nth_unstable_by(MAX_CANDIDATES_PER_END, |x, y| x.0.total_cmp(&y.0));
                self.near.truncate(MAX_CANDIDATES_PER_END);
            }
            self.pairs
                .extend(self.near.iter().map(|&(g, eb)| (g, ea as u32, eb)));
        }
        self.pairs
            .sort_unstable_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)).then(x.2.cmp(&y.2)));
        // Greedy joins, shortest first: each end once, no loops (union-find over lines).
        self.parent.clear();
        self.parent.extend(0..n as u32);
        self.link.clear();
        self.link.resize(2 * n, u32::MAX);
        let mut joins = 0;
        for &(_, ea, eb) in &self.pairs {
            if self.link[ea as usize] != u32::MAX || self.link[eb as usize] != u32::MAX {
                continue;
            }
            let (ra, rb) = (
                find(&mut self.parent, ea / 2),
                find(&mut self.parent, eb / 2),
            );
            if ra == rb {
                continue;
            }
            self.parent[ra.max(rb) as usize] = ra.min(rb);
            self.link[ea as usize] = eb;
            self.link[eb as usize] = ea;
            joins += 1;
        }
        if joins == 0 {
            return 0;
        }
        // Walk each chain of joined lines from a free end, in the order of the lines.
        self.seen.clear();
        self.seen.resize(n, false);
        self.out.clear();
        self.out_acc.clear();
        for k in 0..n {
            if self.seen[k] {
                continue;
            }
            // A free end of this line: start (end id 2k) or end (2k + 1); every chain has two.
            let (s, e) = (2 * k, 2 * k + 1);
            let first = if self.link[s] == u32::MAX {
                s
            } else if self.link[e] == u32::MAX {
                e
            } else {
                continue; // inside a chain: reached from the chain's free end
            };
            let mut joined = super::take_spare(spare);
            joined.points.clear();
            let mut a = ProfileAcc::default();
            let mut entry = first;
            loop {
                let line = entry / 2;
                self.seen[line] = true;
                let pts = &lines[line].points;
                if entry % 2 == 0 {
                    joined.points.extend_from_slice(pts);
                } else {
                    joined.points.extend(pts.iter().rev());
                }
                a.add(&acc[line]);
                let exit = entry ^ 1;
                let next = self.link[exit];
                if next == u32::MAX {
                    break;
                }
                entry = next as usize;
            }
            self.out.push(joined);
            self.out_acc.push(a);
        }
        // Lines inside chains are all reached from a chain end (no loops), so every line is
        // seen; hand the old ones to `spare`, the joined ones in their place.
        spare.append(lines);
        std::mem::swap(lines, &mut self.out);
        std::mem::swap(acc, &mut self.out_acc);
        joins
    }
}

/// Orients each polyline along its dominant direction (increasing u if it runs more
/// horizontally, else increasing v) and sorts by first point (v, then u), stably; `info`
/// (parallel to `lines`) is sorted with them.
pub(crate) fn orient_and_sort(lines: &mut [Polyline], info: &mut [super::LineInfo]) {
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
            if j < info.len() {
                info.swap(j - 1, j);
            }
            j -= 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The comparison octant is atan2's rounded to 45 deg, away from the octant borders.
    #[test]
    fn octant_matches_atan2() {
        for k in 0..3600 {
            let a = (k as f32 * 0.1 + 0.05).to_radians();
            let (tx, ty) = (a.cos(), a.sin());
            let o = ((ty.atan2(tx) / std::f32::consts::FRAC_PI_4).round() as i32).rem_euclid(8);
            let deg = k as f32 * 0.1 + 0.05;
            if ((deg - 22.5).rem_euclid(45.0)).min(45.0 - (deg - 22.5).rem_euclid(45.0)) > 0.01 {
                assert_eq!(octant(tx, ty), o as usize, "at {deg} deg");
            }
        }
    }
}
