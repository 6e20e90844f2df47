//! Clean-up (paper Sec. 4, stage 2), sparse: one threshold pass over the region rows giving
//! runs of laser pixels (background removed), connected components on the runs with the area
//! filter (components as the dilated mask would join them), and the set of pixels to filter:
//! the kept runs dilated by a small radius, as runs. Nothing is allocated or scanned per pixel
//! of the region beyond the threshold pass. A dense working buffer (`Work`) is used only for
//! the optional white top-hat.

use super::image::{ImageView, Region, Sample};

/// The region plus a margin, as f32 with the background removed; border pixels replicated.
#[derive(Debug, Default)]
pub(crate) struct Work {
    /// Buffer width (region width + 2 margin).
    pub w: usize,
    /// Buffer height (region height + 2 margin).
    pub h: usize,
    /// Margin around the region, pixels.
    pub m: usize,
    /// Samples, row-major.
    pub data: Vec<f32>,
}

impl Work {
    /// Fills the buffer from `img` (minus `bg` if given) around `region`.
    pub fn fill<T: Sample>(
        &mut self,
        img: &ImageView<T>,
        bg: Option<&ImageView<T>>,
        region: &Region,
        margin: usize,
    ) {
        self.m = margin;
        self.w = region.width + 2 * margin;
        self.h = region.height + 2 * margin;
        self.data.clear();
        self.data.resize(self.w * self.h, 0.0);
        let iw = img.width() as isize;
        let ih = img.height() as isize;
        // Column range inside the image for the direct (non-replicated) copy.
        let x_lo = region.x as isize - margin as isize;
        let cx0 = x_lo.max(0) as usize;
        let cx1 = ((region.x + region.width + margin) as isize).min(iw) as usize;
        for j in 0..self.h {
            let y = (region.y as isize + j as isize - margin as isize).clamp(0, ih - 1) as usize;
            let row = &mut self.data[j * self.w..(j + 1) * self.w];
            let off = (cx0 as isize - x_lo) as usize;
            let n = cx1 - cx0;
            match bg {
                Some(b) => {
                    for ((d, v), bv) in row[off..off + n]
                        .iter_mut()
                        .zip(img.row_iter(y, cx0, n))
                        .zip(b.row_iter(y, cx0, n))
                    {
                        *d = v - bv;
                    }
                }
                None => {
                    for (d, v) in row[off..off + n].iter_mut().zip(img.row_iter(y, cx0, n)) {
                        *d = v;
                    }
                }
            }
            // Replicate the image border into the margin.
            let first = row[off];
            let last = row[off + n - 1];
            for d in &mut row[..off] {
                *d = first;
            }
            for d in &mut row[off + n..] {
                *d = last;
            }
        }
    }

    /// Subtracts the grey opening with a (2r+1)^2 square (white top-hat): keeps structures
    /// narrower than the square (laser lines), removes slowly varying background and steps.
    /// `tmp` and `buf` are scratch (every sample of `buf` is written before it is read).
    pub fn top_hat(&mut self, r: usize, tmp: &mut Vec<f32>, buf: &mut Vec<f32>) {
        let (w, h) = (self.w, self.h);
        tmp.clear();
        tmp.extend_from_slice(&self.data);
        buf.resize(w * h, 0.0);
        let buf = &mut buf[..w * h];
        filter_rows(tmp, buf, w, h, r, f32::min);
        filter_cols(buf, tmp, w, h, r, f32::min);
        filter_rows(tmp, buf, w, h, r, f32::max);
        filter_cols(buf, tmp, w, h, r, f32::max);
        for (d, o) in self.data.iter_mut().zip(tmp.iter()) {
            *d -= *o;
        }
    }
}

fn filter_rows(src: &[f32], dst: &mut [f32], w: usize, h: usize, r: usize, f: fn(f32, f32) -> f32) {
    for j in 0..h {
        let s = &src[j * w..(j + 1) * w];
        let d = &mut dst[j * w..(j + 1) * w];
        for i in 0..w {
            let a = i.saturating_sub(r);
            let b = (i + r + 1).min(w);
            d[i] = s[a..b].iter().copied().fold(s[i], f);
        }
    }
}

fn filter_cols(src: &[f32], dst: &mut [f32], w: usize, h: usize, r: usize, f: fn(f32, f32) -> f32) {
    for j in 0..h {
        let a = j.saturating_sub(r);
        let b = (j + r + 1).min(h);
        let d = &mut dst[j * w..(j + 1) * w];
        d.copy_from_slice(&src[j * w..(j + 1) * w]);
        for k in a..b {
            let s = &src[k * w..(k + 1) * w];
            for (dv, sv) in d.iter_mut().zip(s) {
                *dv = f(*dv, *sv);
            }
        }
    }
}

/// Where the extractor reads pixels: the image itself (minus the laser-off frame) or the
/// dense top-hat buffer. Coordinates are region pixels; outside the image the border is
/// replicated.
pub(crate) enum Src<'b, 'a, T: Sample> {
    /// The image, with the region's origin.
    Image {
        /// The image.
        img: &'b ImageView<'a, T>,
        /// Laser-off frame subtracted, if any.
        bg: Option<&'b ImageView<'a, T>>,
        /// Region left column.
        x0: usize,
        /// Region top row.
        y0: usize,
    },
    /// The dense working buffer (after the top-hat).
    Dense(&'b Work),
}

/// floor(x) as an integer without a libm call (x > -2^20).
#[inline(always)]
pub(crate) fn floor_i(x: f64) -> isize {
    (x + 1048576.0) as isize - 1048576
}

impl<T: Sample> Src<'_, '_, T> {
    /// Region row `j`, columns `i0 .. i0 + n` straight from the image, if that span lies
    /// inside it and no background is subtracted.
    #[inline]
    pub fn direct(&self, j: isize, i0: isize, n: usize) -> Option<&[T]> {
        match self {
            Src::Image {
                img,
                bg: None,
                x0,
                y0,
            } => {
                let (x, y) = (*x0 as isize + i0, *y0 as isize + j);
                if x < 0 || y < 0 || y >= img.height() as isize || x as usize + n > img.width() {
                    return None;
                }
                img.row_slice(y as usize, x as usize, n)
            }
            _ => None,
        }
    }

    /// Fills `out` with region row `j`, columns `i0 .. i0 + out.len()`.
    pub fn fill(&self, j: isize, i0: isize, out: &mut [f32]) {
        let n = out.len() as isize;
        if n == 0 {
            return;
        }
        match self {
            Src::Image { img, bg, x0, y0 } => {
                let (iw, ih) = (img.width() as isize, img.height() as isize);
                let y = (*y0 as isize + j).clamp(0, ih - 1) as usize;
                let xs = *x0 as isize + i0;
                let (c0, c1) = (xs.max(0), (xs + n).min(iw));
                if c0 >= c1 {
                    let x = xs.clamp(0, iw - 1) as usize;
                    let v = img.get(x, y) - bg.map_or(0.0, |b| b.get(x, y));
                    out.fill(v);
                    return;
                }
                let off = (c0 - xs) as usize;
                let cnt = (c1 - c0) as usize;
                let dst = &mut out[off..off + cnt];
                match (bg, img.row_slice(y, c0 as usize, cnt)) {
                    (None, Some(row)) => {
                        for (d, v) in dst.iter_mut().zip(row) {
                            *d = v.to_f32();
                        }
                    }
                    (None, None) => {
                        for (d, v) in dst.iter_mut().zip(img.row_iter(y, c0 as usize, cnt)) {
                            *d = v;
                        }
                    }
                    (Some(b), _) => {
                        for ((d, v), bv) in dst
                            .iter_mut()
                            .zip(img.row_iter(y, c0 as usize, cnt))
                            .zip(b.row_iter(y, c0 as usize, cnt))
                        {
                            *d = v - bv;
                        }
                    }
                }
                let (first, last) = (out[off], out[off + cnt - 1]);
                out[..off].fill(first);
                out[off + cnt..].fill(last);
            }
            Src::Dense(w) => {
                let jj = (j + w.m as isize).clamp(0, w.h as isize - 1) as usize;
                let row = &w.data[jj * w.w..(jj + 1) * w.w];
                let base = i0 + w.m as isize;
                if base >= 0 && base + n <= w.w as isize {
                    out.copy_from_slice(&row[base as usize..(base + n) as usize]);
                } else {
                    for (k, d) in out.iter_mut().enumerate() {
                        *d = row[(base + k as isize).clamp(0, w.w as isize - 1) as usize];
                    }
                }
            }
        }
    }
}

/// A run of pixels [a, b) in region row j.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Run {
    /// Region row.
    pub j: u32,
    /// First column.
    pub a: u32,
    /// One past the last column.
    pub b: u32,
}

/// Runs per row: `runs[start[j]..start[j + 1]]` are row j's, sorted and disjoint.
#[derive(Debug, Default)]
pub(crate) struct RowRuns {
    /// The runs, row by row.
    pub runs: Vec<Run>,
    /// Index of each row's first run; one more entry than rows.
    pub start: Vec<u32>,
}

impl RowRuns {
    fn clear(&mut self) {
        self.runs.clear();
        self.start.clear();
    }

    /// Opens the next row (call once per row, in order).
    #[inline]
    fn next_row(&mut self) {
        self.start.push(self.runs.len() as u32);
    }

    /// Closes the last row.
    fn finish(&mut self) {
        self.start.push(self.runs.len() as u32);
    }

    /// Row j's runs (empty outside 0..rows).
    #[inline]
    pub fn row(&self, j: isize) -> &[Run] {
        if j < 0 || j as usize + 1 >= self.start.len() {
            return &[];
        }
        let j = j as usize;
        &self.runs[self.start[j] as usize..self.start[j + 1] as usize]
    }

    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.start.len().saturating_sub(1)
    }
}

/// Sparse clean-up state of one region: laser runs, their components, the filter set.
#[derive(Debug, Default)]
pub(crate) struct Sparse {
    /// Runs of laser pixels (above the threshold, inside the user mask).
    pub laser: RowRuns,
    /// Pixels where the Steger filter is evaluated.
    pub filter: RowRuns,
    row: Vec<f32>,
    parent: Vec<u32>,
    area: Vec<u32>,
    keep: Vec<bool>,
    gather: Vec<(u32, u32)>,
    merged: Vec<(u32, u32)>,
    tmp: Vec<(u32, u32)>,
    up: Vec<f32>,
    down: Vec<f32>,
    wide: Vec<f32>,
    comp: Vec<(u32, u32)>,
    /// Groups of runs (row, a, b, first run) joined within a row, row by row.
    groups: Vec<(u32, u32, u32, u32)>,
    /// Index of each row's first group; one more entry than rows.
    gstart: Vec<u32>,
}

/// Appends the runs of `row[i] > thr` (and mask non-zero) of region row j, skipping chunks
/// whose maximum is at or below the threshold.
#[inline]
fn scan_row<T: Sample>(row: &[T], thr: f32, mask: Option<&[u8]>, j: u32, out: &mut Vec<Run>) {
    const CHUNK: usize = 32;
    let mut open: Option<u32> = None;
    let mut i = 0;
    let n = row.len();
    while i < n {
        let end = (i + CHUNK).min(n);
        if open.is_none() && T::max_of(&row[i..end]) <= thr {
            i = end;
            continue;
        }
        for k in i..end {
            let on = row[k].to_f32() > thr && mask.is_none_or(|m| m[k] != 0);
            match (on, open) {
                (true, None) => open = Some(k as u32),
                (false, Some(a)) => {
                    out.push(Run { j, a, b: k as u32 });
                    open = None;
                }
                _ => {}
            }
        }
        i = end;
    }
    if let Some(a) = open {
        out.push(Run { j, a, b: n as u32 });
    }
}

fn find(parent: &mut [u32], mut x: u32) -> u32 {
    while parent[x as usize] != x {
        let p = parent[parent[x as usize] as usize];
        parent[x as usize] = p;
        x = p;
    }
    x
}

/// Replaces `acc` by the union of `acc` and `add`, both sorted by start (overlapping or
/// touching intervals [a, b) join), in one linear merge through `tmp`. Merging the rows one by
/// one like this gives what sorting all their intervals and merging gives, without the sort
/// (which was ~6 % of the photo bench's samples in the need set alone).
fn union_sorted(acc: &mut Vec<(u32, u32)>, add: &[(u32, u32)], tmp: &mut Vec<(u32, u32)>) {
    if add.is_empty() {
        return;
    }
    tmp.clear();
    let (mut i, mut k) = (0, 0);
    while i < acc.len() || k < add.len() {
        let next = if k == add.len() || (i < acc.len() && acc[i].0 <= add[k].0) {
            i += 1;
            acc[i - 1]
        } else {
            k += 1;
            add[k - 1]
        };
        match tmp.last_mut() {
            Some(last) if next.0 <= last.1 => last.1 = last.1.max(next.1),
            _ => tmp.push(next),
        }
    }
    std::mem::swap(acc, tmp);
}

impl Sparse {
    /// Threshold pass: runs of region pixels above `threshold` (after background removal),
    /// inside the user mask.
    pub fn threshold<T: Sample>(&mut self, src: &Src<'_, '_, T>, region: &Region, threshold: f32) {
        let (rw, rh) = (region.width, region.height);
        self.laser.clear();
        for j in 0..rh {
            self.laser.next_row();
            let mask = region.mask.map(|m| &m[j * rw..(j + 1) * rw]);
            let fast = match src {
                Src::Image {
                    img,
                    bg: None,
                    x0,
                    y0,
                } => img.row_slice(y0 + j, *x0, rw),
                _ => None,
            };
            match fast {
                Some(row) => scan_row(row, threshold, mask, j as u32, &mut self.laser.runs),
                None => {
                    self.row.resize(rw, 0.0);
                    src.fill(j as isize, 0, &mut self.row);
                    scan_row(&self.row, threshold, mask, j as u32, &mut self.laser.runs);
                }
            }
        }
        self.laser.finish();
    }

    /// Threshold pass by ridge contrast: runs of region pixels that exceed both neighbours
    /// `d` pixels away, left and right or above and below, by more than `threshold` (after
    /// background removal), inside the user mask. A step has one falling side and never passes;
    /// a slowly varying background cancels.
    pub fn threshold_ridge<T: Sample>(
        &mut self,
        src: &Src<'_, '_, T>,
        region: &Region,
        threshold: f32,
        d: usize,
    ) {
        let (rw, rh) = (region.width, region.height);
        self.laser.clear();
        self.wide.resize(rw + 2 * d, 0.0);
        self.up.resize(rw, 0.0);
        self.down.resize(rw, 0.0);
        self.row.resize(rw, 0.0);
        for j in 0..rh {
            self.laser.next_row();
            let mask = region.mask.map(|m| &m[j * rw..(j + 1) * rw]);
            let jj = j as isize;
            src.fill(jj, -(d as isize), &mut self.wide);
            src.fill(jj - d as isize, 0, &mut self.up);
            src.fill(jj + d as isize, 0, &mut self.down);
            let c = &self.wide[d..d + rw];
            let (l, r) = (&self.wide[..rw], &self.wide[2 * d..2 * d + rw]);
            for ((((o, &cv), (&lv, &rv)), &uv), &dv) in self
                .row
                .iter_mut()
                .zip(c)
                .zip(l.iter().zip(r))
                .zip(&self.up)
                .zip(&self.down)
            {
                let h = (cv - lv).min(cv - rv);
                let v = (cv - uv).min(cv - dv);
                *o = h.max(v);
            }
            scan_row(&self.row, threshold, mask, j as u32, &mut self.laser.runs);
        }
        self.laser.finish();
    }

    /// Work bound: if the kept components would give more than `max_px` filter pixels
    /// (laser pixels dilated by `search_px`, estimated per component from its runs), keeps
    /// the largest components that fit and returns true.
    pub fn cap_work(&mut self, search_px: usize, max_px: usize) -> bool {
        let runs = &self.laser.runs;
        let s = search_px as u32;
        // Filter pixels per component: each run widened by 2s, times (2s + 1) rows, bounds it.
        let est = |r: &Run| (r.b - r.a + 2 * s) as usize * (2 * search_px + 1);
        let total: usize = runs
            .iter()
            .zip(&self.keep)
            .filter(|(_, k)| **k)
            .map(|(r, _)| est(r))
            .sum();
        if total <= max_px {
            return false;
        }
        // Components (root, estimated pixels), largest first.
        self.comp.clear();
        self.area.iter_mut().for_each(|a| *a = 0);
        for (k, r) in runs.iter().enumerate() {
            if self.keep[k] {
                let root = self.parent[k] as usize;
                self.area[root] += est(r) as u32;
            }
        }
        for (k, &a) in self.area.iter().enumerate() {
            if a > 0 {
                self.comp.push((a, k as u32));
            }
        }
        self.comp
            .sort_unstable_by(|x, y| y.0.cmp(&x.0).then(x.1.cmp(&y.1)));
        let mut used = 0usize;
        for &(a, root) in &self.comp {
            if used + a as usize <= max_px {
                used += a as usize;
            } else {
                // Marked by zero area: dropped.
                self.area[root as usize] = 0;
            }
        }
        for k in 0..runs.len() {
            if self.keep[k] && self.area[self.parent[k] as usize] == 0 {
                self.keep[k] = false;
            }
        }
        true
    }

    /// Area filter: components of the laser runs as a dilation by `dilate_px` would join them
    /// (Chebyshev gap <= 2 dilate_px + 1), dropped if they hold fewer than `min_area` laser
    /// pixels. Returns (kept, dropped) component counts; marks the kept runs.
    pub fn area_filter(&mut self, dilate_px: usize, min_area: usize) -> (usize, usize) {
        let runs = &self.laser.runs;
        let n = runs.len();
        let gap = 2 * dilate_px as u32 + 1;
        self.parent.clear();
        self.parent.extend(0..n as u32);
        // Groups: within a row, runs closer than the gap are one component; a group's span
        // is [first run's a, last run's b). Two groups in rows within the gap join exactly
        // when their spans do (every pixel of a span is within gap / 2 of one of its runs), so
        // rows are compared group by group, not run by run: on texture, far fewer.
        let groups = &mut self.groups;
        groups.clear();
        self.gstart.clear();
        for jr in 0..self.laser.rows() {
            self.gstart.push(groups.len() as u32);
            let (s0, s1) = (
                self.laser.start[jr] as usize,
                self.laser.start[jr + 1] as usize,
            );
            for (k, &rk) in runs.iter().enumerate().take(s1).skip(s0) {
                match groups.last_mut() {
                    Some(g) if k > s0 && rk.a < g.2 - 1 + gap + 1 => {
                        g.2 = rk.b;
                        // Runs of a row are joined in order: the group's root is its first run.
                        self.parent[k] = g.3;
                    }
                    _ => groups.push((rk.j, rk.a, rk.b, k as u32)),
                }
            }
        }
        self.gstart.push(groups.len() as u32);
        for k in 0..groups.len() {
            let gk = groups[k];
            let jlo = gk.0.saturating_sub(gap);
            // Rows jlo..j: in each, the groups are sorted and disjoint, so the ones within
            // the gap of gk are one contiguous span (found by binary search).
            for jq in jlo..gk.0 {
                let (s0, s1) = (
                    self.gstart[jq as usize] as usize,
                    self.gstart[jq as usize + 1] as usize,
                );
                let row = &groups[s0..s1];
                let from = row.partition_point(|gq| gq.2 - 1 + gap < gk.1);
                for gq in &row[from..] {
                    if gq.1 > gk.2 - 1 + gap {
                        break;
                    }
                    let (x, y) = (find(&mut self.parent, gk.3), find(&mut self.parent, gq.3));
                    if x != y {
                        let (lo, hi) = if x < y { (x, y) } else { (y, x) };
                        self.parent[hi as usize] = lo;
                    }
                }
            }
        }
        self.area.clear();
        self.area.resize(n, 0);
        for (k, run) in runs.iter().enumerate() {
            let root = find(&mut self.parent, k as u32);
            self.area[root as usize] += run.b - run.a;
        }
        let (mut kept, mut dropped) = (0, 0);
        for k in 0..n {
            if self.parent[k] as usize == k {
                if self.area[k] as usize >= min_area {
                    kept += 1;
                } else {
                    dropped += 1;
                }
            }
        }
        self.keep.clear();
        for k in 0..n {
            let root = self.parent[k] as usize;
            self.keep.push(self.area[root] as usize >= min_area);
        }
        (kept, dropped)
    }

    /// The filter set: kept runs dilated by a (2 r + 1)^2 square, within the region and the
    /// user mask. Returns its pixel count.
    pub fn filter_set(&mut self, r: usize, region: &Region) -> usize {
        let (rw, rh) = (region.width as u32, region.height);
        let r32 = r as u32;
        self.filter.clear();
        let mut merged = std::mem::take(&mut self.merged);
        let mut count = 0;
        for j in 0..rh as isize {
            self.filter.next_row();
            merged.clear();
            for jj in j - r as isize..=j + r as isize {
                if jj < 0 || jj as usize >= rh {
                    continue;
                }
                let s = self.laser.start[jj as usize] as usize;
                let e = self.laser.start[jj as usize + 1] as usize;
                // A row's runs are sorted, and so are they widened.
                self.gather.clear();
                for k in s..e {
                    if self.keep[k] {
                        let run = self.laser.runs[k];
                        self.gather
                            .push((run.a.saturating_sub(r32), (run.b + r32).min(rw)));
                    }
                }
                union_sorted(&mut merged, &self.gather, &mut self.tmp);
            }
            if merged.is_empty() {
                continue;
            }
            let mask = region
                .mask
                .map(|m| &m[j as usize * rw as usize..(j as usize + 1) * rw as usize]);
            for &(a, b) in &merged {
                match mask {
                    None => {
                        self.filter.runs.push(Run { j: j as u32, a, b });
                        count += (b - a) as usize;
                    }
                    Some(m) => {
                        let mut open: Option<u32> = None;
                        for i in a..b {
                            match (m[i as usize] != 0, open) {
                                (true, None) => open = Some(i),
                                (false, Some(s)) => {
                                    self.filter.runs.push(Run {
                                        j: j as u32,
                                        a: s,
                                        b: i,
                                    });
                                    count += (i - s) as usize;
                                    open = None;
                                }
                                _ => {}
                            }
                        }
                        if let Some(s) = open {
                            self.filter.runs.push(Run {
                                j: j as u32,
                                a: s,
                                b,
                            });
                            count += (b - s) as usize;
                        }
                    }
                }
            }
        }
        self.filter.finish();
        self.merged = merged;
        count
    }
}

/// Rows -r .. rows + r of the union of `filter` rows within r: where the horizontal filter
/// pass is needed. `runs` get a packed offset each; returns the packed length.
pub(crate) fn need_set(
    filter: &RowRuns,
    r: usize,
    gather: &mut Vec<(u32, u32)>,
    merged: &mut Vec<(u32, u32)>,
    tmp: &mut Vec<(u32, u32)>,
    out: &mut RowRuns,
    offsets: &mut Vec<u32>,
) -> usize {
    let rows = filter.rows() as isize;
    let r = r as isize;
    out.clear();
    offsets.clear();
    let mut len = 0usize;
    for q in -r..rows + r {
        out.next_row();
        merged.clear();
        for j in q - r..=q + r {
            gather.clear();
            gather.extend(filter.row(j).iter().map(|run| (run.a, run.b)));
            union_sorted(merged, gather, tmp);
        }
        if merged.is_empty() {
            continue;
        }
        for &(a, b) in merged.iter() {
            out.runs.push(Run {
                j: (q + r) as u32,
                a,
                b,
            });
            offsets.push(len as u32);
            len += (b - a) as usize;
        }
    }
    out.finish();
    len
}
