//! Clean-up (paper Sec. 4, stage 2): working buffer with background removed, binarisation,
//! dilation, connected components with an area filter.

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
    pub fn top_hat(&mut self, r: usize, tmp: &mut Vec<f32>) {
        let (w, h) = (self.w, self.h);
        tmp.clear();
        tmp.extend_from_slice(&self.data);
        let mut buf = vec![0.0f32; w * h];
        filter_rows(tmp, &mut buf, w, h, r, f32::min);
        filter_cols(&buf, tmp, w, h, r, f32::min);
        filter_rows(tmp, &mut buf, w, h, r, f32::max);
        filter_cols(&buf, tmp, w, h, r, f32::max);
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

/// Binarises the region part of `work` at `threshold`, restricted to `user_mask`.
/// Returns the number of set pixels.
pub(crate) fn binarise(
    work: &Work,
    rw: usize,
    rh: usize,
    threshold: f32,
    user_mask: Option<&[u8]>,
    out: &mut Vec<u8>,
) -> usize {
    out.clear();
    out.resize(rw * rh, 0);
    let mut n = 0;
    for j in 0..rh {
        let src = &work.data[(j + work.m) * work.w + work.m..][..rw];
        let dst = &mut out[j * rw..(j + 1) * rw];
        for (d, &v) in dst.iter_mut().zip(src) {
            *d = (v > threshold) as u8;
        }
        if let Some(m) = user_mask {
            for (d, &mv) in dst.iter_mut().zip(&m[j * rw..(j + 1) * rw]) {
                *d &= (mv != 0) as u8;
            }
        }
        n += dst.iter().map(|&v| v as usize).sum::<usize>();
    }
    n
}

/// Dilates a 0/1 mask with a (2r+1)^2 square, separably.
pub(crate) fn dilate(
    src: &[u8],
    w: usize,
    h: usize,
    r: usize,
    tmp: &mut Vec<u16>,
    out: &mut Vec<u8>,
) {
    out.clear();
    out.resize(w * h, 0);
    if r == 0 {
        out.copy_from_slice(src);
        return;
    }
    // Horizontal: distance-limited run extension.
    let mut horiz = vec![0u8; w * h];
    for j in 0..h {
        let s = &src[j * w..(j + 1) * w];
        let d = &mut horiz[j * w..(j + 1) * w];
        let mut last: isize = -(r as isize) - 2;
        for i in 0..w {
            if s[i] != 0 {
                last = i as isize;
            }
            if i as isize - last <= r as isize {
                d[i] = 1;
            }
        }
        let mut next: isize = w as isize + r as isize + 2;
        for i in (0..w).rev() {
            if s[i] != 0 {
                next = i as isize;
            }
            if next - i as isize <= r as isize {
                d[i] = 1;
            }
        }
    }
    // Vertical: running count per column over rows [j - r, j + r].
    tmp.clear();
    tmp.resize(w, 0);
    for k in 0..r.min(h) {
        for (c, &v) in tmp.iter_mut().zip(&horiz[k * w..(k + 1) * w]) {
            *c += v as u16;
        }
    }
    for j in 0..h {
        if j + r < h {
            for (c, &v) in tmp.iter_mut().zip(&horiz[(j + r) * w..(j + r + 1) * w]) {
                *c += v as u16;
            }
        }
        if j > r {
            let k = j - r - 1;
            for (c, &v) in tmp.iter_mut().zip(&horiz[k * w..(k + 1) * w]) {
                *c -= v as u16;
            }
        }
        for (o, &c) in out[j * w..(j + 1) * w].iter_mut().zip(tmp.iter()) {
            *o = (c > 0) as u8;
        }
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

/// Keeps the 8-connected components of `dilated` holding at least `min_area` pixels of `bin`;
/// `dilated` is rewritten in place (0 = dropped). Returns (kept, dropped) component counts.
pub(crate) fn area_filter(
    dilated: &mut [u8],
    bin: &[u8],
    w: usize,
    h: usize,
    min_area: usize,
    labels: &mut Vec<u32>,
) -> (usize, usize) {
    labels.clear();
    labels.resize(w * h, 0);
    let mut parent: Vec<u32> = vec![0];
    for j in 0..h {
        for i in 0..w {
            if dilated[j * w + i] == 0 {
                continue;
            }
            let mut best = 0u32;
            let mut neigh = [0u32; 4];
            if i > 0 {
                neigh[0] = labels[j * w + i - 1];
            }
            if j > 0 {
                let up = (j - 1) * w;
                if i > 0 {
                    neigh[1] = labels[up + i - 1];
                }
                neigh[2] = labels[up + i];
                if i + 1 < w {
                    neigh[3] = labels[up + i + 1];
                }
            }
            for &l in &neigh {
                if l != 0 {
                    let r = find(&mut parent, l);
                    if best == 0 {
                        best = r;
                    } else if r != best {
                        let (a, b) = if r < best { (r, best) } else { (best, r) };
                        parent[b as usize] = a;
                        best = a;
                    }
                }
            }
            if best == 0 {
                best = parent.len() as u32;
                parent.push(best);
            }
            labels[j * w + i] = best;
        }
    }
    let mut area = vec![0usize; parent.len()];
    for k in 0..w * h {
        let l = labels[k];
        if l != 0 {
            let r = find(&mut parent, l);
            labels[k] = r;
            area[r as usize] += bin[k] as usize;
        }
    }
    let mut kept = 0;
    let mut dropped = 0;
    for (l, &a) in area.iter().enumerate().skip(1) {
        if parent[l] as usize == l {
            if a >= min_area {
                kept += 1;
            } else {
                dropped += 1;
            }
        }
    }
    for k in 0..w * h {
        let l = labels[k];
        if l != 0 && area[l as usize] < min_area {
            dilated[k] = 0;
        }
    }
    (kept, dropped)
}
