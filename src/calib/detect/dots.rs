//! Dot-grid detection: dark dots on a light target, found as connected components below the
//! local mean (integral-image box filter), filtered by size and fill, centred by the
//! background-weighted intensity centroid (sub-pixel), then assembled into the grid. The
//! perspective bias of circle centres (an ellipse's centre is not the image of the circle's
//! centre) is removed later, once a pose is known ([`perspective_bias`]).

use super::grid;
use super::{DetectError, Detection, GreyImage};
use crate::base::Intrinsics;
use crate::calib::camera::Pose;
use crate::calib::target::DotGrid;
use nalgebra::{Point2, Point3};

/// Dot detector tuning.
#[derive(Debug, Clone, Copy)]
pub struct DotOptions {
    /// Half-size of the local-mean window, pixels.
    pub window: usize,
    /// A pixel is dark when below local mean minus this fraction of the local mean.
    pub contrast: f32,
    /// Minimum dot area, pixels.
    pub min_area: usize,
}

impl Default for DotOptions {
    fn default() -> Self {
        Self {
            window: 25,
            contrast: 0.15,
            min_area: 12,
        }
    }
}

/// Finds the dots of a dot-grid target, in grid order (row-major, right-handed in the image).
pub fn detect_dots(
    img: &GreyImage,
    target: &DotGrid,
    opts: &DotOptions,
) -> Result<Detection, DetectError> {
    let (w, h) = (img.width, img.height);
    // Integral image for the local mean.
    let mut ii = vec![0f64; (w + 1) * (h + 1)];
    for y in 0..h {
        let mut row = 0f64;
        for x in 0..w {
            row += f64::from(img.data[y * w + x]);
            ii[(y + 1) * (w + 1) + x + 1] = ii[y * (w + 1) + x + 1] + row;
        }
    }
    let mean = |x: usize, y: usize| -> f64 {
        let (x0, y0) = (x.saturating_sub(opts.window), y.saturating_sub(opts.window));
        let (x1, y1) = ((x + opts.window + 1).min(w), (y + opts.window + 1).min(h));
        let s = ii[y1 * (w + 1) + x1] - ii[y0 * (w + 1) + x1] - ii[y1 * (w + 1) + x0]
            + ii[y0 * (w + 1) + x0];
        s / ((x1 - x0) * (y1 - y0)) as f64
    };
    let mut dark = vec![false; w * h];
    let mut bg = vec![0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let m = mean(x, y) as f32;
            bg[y * w + x] = m;
            dark[y * w + x] = img.data[y * w + x] < m * (1.0 - opts.contrast);
        }
    }
    // Connected components (4-connected).
    let mut label = vec![0u32; w * h];
    let mut centres = Vec::new();
    let mut next = 0u32;
    let mut stack = Vec::new();
    for start in 0..w * h {
        if !dark[start] || label[start] != 0 {
            continue;
        }
        next += 1;
        label[start] = next;
        stack.push(start);
        let mut pix = Vec::new();
        let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
        while let Some(p) = stack.pop() {
            pix.push(p);
            let (x, y) = (p % w, p / w);
            x0 = x0.min(x);
            y0 = y0.min(y);
            x1 = x1.max(x);
            y1 = y1.max(y);
            let mut push = |q: usize| {
                if dark[q] && label[q] == 0 {
                    label[q] = next;
                    stack.push(q);
                }
            };
            if x > 0 {
                push(p - 1);
            }
            if x + 1 < w {
                push(p + 1);
            }
            if y > 0 {
                push(p - w);
            }
            if y + 1 < h {
                push(p + w);
            }
        }
        let area = pix.len();
        let (bw, bh) = (x1 - x0 + 1, y1 - y0 + 1);
        let fill = area as f64 / (bw * bh) as f64;
        let touches = x0 == 0 || y0 == 0 || x1 + 1 == w || y1 + 1 == h;
        if area < opts.min_area || area > w * h / 50 || touches || !(0.5..0.95).contains(&fill) {
            continue;
        }
        // Background-weighted centroid over the box grown by 2 px (includes the edge blur).
        let (gx0, gy0) = (x0.saturating_sub(2), y0.saturating_sub(2));
        let (gx1, gy1) = ((x1 + 2).min(w - 1), (y1 + 2).min(h - 1));
        let (mut sw, mut sx, mut sy) = (0f64, 0f64, 0f64);
        for y in gy0..=gy1 {
            for x in gx0..=gx1 {
                let l = label[y * w + x];
                if l != 0 && l != next {
                    continue;
                }
                let wt = f64::from((bg[y * w + x] - img.data[y * w + x]).max(0.0));
                sw += wt;
                sx += wt * x as f64;
                sy += wt * y as f64;
            }
        }
        if sw > 0.0 {
            centres.push((area, Point2::new(sx / sw, sy / sw)));
        }
    }
    let (cols, rows) = (target.cols as usize, target.rows as usize);
    if centres.len() < 4 {
        return Err(DetectError::NotFound {
            what: format!("{cols}x{rows} dot grid"),
            candidates: centres.len(),
        });
    }
    let pts: Vec<Point2<f64>> = centres.iter().map(|c| c.1).collect();
    let cx = pts.iter().map(|p| p.x).sum::<f64>() / pts.len() as f64;
    let cy = pts.iter().map(|p| p.y).sum::<f64>() / pts.len() as f64;
    let mut seeds: Vec<usize> = (0..pts.len()).collect();
    seeds.sort_by(|&a, &b| {
        let da = (pts[a].x - cx).powi(2) + (pts[a].y - cy).powi(2);
        let db = (pts[b].x - cx).powi(2) + (pts[b].y - cy).powi(2);
        da.total_cmp(&db)
    });
    seeds.truncate(8);
    let order = grid::assemble(&pts, &seeds, cols, rows, "dot grid", None)?;
    let mut points: Vec<Point2<f64>> = order.iter().map(|&k| pts[k]).collect();
    // The grid is symmetric: put dot 0 nearest the image's top-left.
    let last = points.len() - 1;
    if points[0].x + points[0].y > points[last].x + points[last].y {
        points = grid::rotate180(&points);
    }
    Ok(Detection { points, cols, rows })
}

/// Image offset (ellipse area centroid minus the projected circle centre) of a dot of
/// `radius_mm` centred at `centre` on the target, seen at `pose` through `k`.
pub fn perspective_bias(
    k: &Intrinsics,
    pose: &Pose,
    centre: &Point3<f64>,
    radius_mm: f64,
) -> Option<nalgebra::Vector2<f64>> {
    let c = k.project(&pose.apply(centre))?;
    let n = 96;
    let pts: Vec<Point2<f64>> = (0..n)
        .map(|i| {
            let a = std::f64::consts::TAU * f64::from(i) / f64::from(n);
            let p = Point3::new(
                centre.x + radius_mm * a.cos(),
                centre.y + radius_mm * a.sin(),
                0.0,
            );
            k.project(&pose.apply(&p))
        })
        .collect::<Option<Vec<_>>>()?;
    // Polygon area centroid.
    let (mut a2, mut sx, mut sy) = (0.0, 0.0, 0.0);
    for i in 0..pts.len() {
        let (p, q) = (pts[i], pts[(i + 1) % pts.len()]);
        let cr = p.x * q.y - q.x * p.y;
        a2 += cr;
        sx += (p.x + q.x) * cr;
        sy += (p.y + q.y) * cr;
    }
    if a2.abs() < 1e-12 {
        return None;
    }
    let g = Point2::new(sx / (3.0 * a2), sy / (3.0 * a2));
    Some(g - c)
}
