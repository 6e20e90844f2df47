//! The dot-target accuracy check (paper Sec. 5.2, Fig. 15): dots found in both virtual
//! cameras, centres corrected for perspective bias, triangulated, and every distance between
//! grid-adjacent dots compared with the nominal pitch.
//!
//! Deviation noted: the paper reports mean 2.5 um and RMS 1.2 um; an RMS below the mean of
//! absolute errors is impossible, so its "RMS" is presumably the standard deviation. We report
//! max |e|, mean |e| and RMS = sqrt(mean e^2).

use super::camera::Pose;
use super::detect::dots::perspective_bias;
use super::target::{DotGrid, Target};
use super::workflow::{detect_target, ImageSet};
use super::CalibError;
use crate::base::{Calibration, Intrinsics};
use nalgebra::{Matrix3, Point2, Point3, Vector3};
use std::path::Path;

/// Result of [`verify_dots`].
#[derive(Debug, Clone)]
pub struct VerifyReport {
    /// Signed distance errors (measured - nominal), micrometres.
    pub errors_um: Vec<f64>,
    /// Largest |error|, micrometres.
    pub max_error_um: f64,
    /// Mean |error|, micrometres.
    pub mean_error_um: f64,
    /// sqrt(mean error^2), micrometres.
    pub rms_error_um: f64,
    /// Images used.
    pub images_used: Vec<String>,
    /// Images rejected, with the reason.
    pub rejected: Vec<(String, String)>,
}

/// Midpoint triangulation in the left camera frame; `None` for parallel rays or a point behind
/// either camera.
pub fn triangulate(cal: &Calibration, pl: &Point2<f64>, pr: &Point2<f64>) -> Option<Point3<f64>> {
    let r = cal.right_from_left.r();
    let t = cal.right_from_left.t();
    let dl = cal.left.intrinsics.pixel_ray(pl.x, pl.y);
    let dr = r.transpose() * cal.right.intrinsics.pixel_ray(pr.x, pr.y);
    let cr = -(r.transpose() * t);
    crate::base::triangulate_midpoint(&Point3::origin(), &dl, &Point3::from(cr), &dr)
        .map(|m| m.point)
}

/// Rigid fit P ~ R X + t (Kabsch).
pub fn kabsch(x: &[Point3<f64>], p: &[Point3<f64>]) -> Option<Pose> {
    let n = x.len() as f64;
    let cx = x.iter().fold(Vector3::zeros(), |a, q| a + q.coords) / n;
    let cp = p.iter().fold(Vector3::zeros(), |a, q| a + q.coords) / n;
    let mut h = Matrix3::zeros();
    for (a, b) in x.iter().zip(p) {
        h += (a.coords - cx) * (b.coords - cp).transpose();
    }
    let svd = h.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let mut d = Matrix3::identity();
    if (vt.transpose() * u.transpose()).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = vt.transpose() * d * u.transpose();
    Some(Pose::from_parts(&r, &(cp - r * cx)))
}

fn epipolar_cost(cal: &Calibration, l: &[Point2<f64>], r: &[Point2<f64>]) -> f64 {
    let e = nalgebra::Matrix3::from_fn(|i, j| {
        let t = cal.right_from_left.t();
        let sk = Matrix3::new(0.0, -t.z, t.y, t.z, 0.0, -t.x, -t.y, t.x, 0.0);
        (sk * cal.right_from_left.r())[(i, j)]
    });
    l.iter()
        .zip(r)
        .map(|(a, b)| {
            let (xl, yl) = cal.left.intrinsics.undistort_pixel(a.x, a.y);
            let (xr, yr) = cal.right.intrinsics.undistort_pixel(b.x, b.y);
            Vector3::new(xr, yr, 1.0)
                .dot(&(e * Vector3::new(xl, yl, 1.0)))
                .abs()
        })
        .sum()
}

fn correct(
    k: &Intrinsics,
    pose: &Pose,
    obj: &[Point3<f64>],
    pts: &[Point2<f64>],
    radius: f64,
) -> Vec<Point2<f64>> {
    obj.iter()
        .zip(pts)
        .map(|(o, p)| match perspective_bias(k, pose, o, radius) {
            Some(b) => p - b,
            None => *p,
        })
        .collect()
}

/// Runs the dot-target check on rig images of a dot grid.
pub fn verify_dots(
    set: &ImageSet,
    dots: &DotGrid,
    cal: &Calibration,
) -> Result<VerifyReport, CalibError> {
    let target = Target::Dots(dots.clone());
    let obj = target.object_points();
    let (cols, rows) = (dots.cols as usize, dots.rows as usize);
    let radius = dots.dot_diameter_mm / 2.0;
    let mut errors = Vec::new();
    let mut used = Vec::new();
    let mut rejected = Vec::new();
    for (name, img) in set.names.iter().zip(&set.images) {
        if let Some(why) = set.unreadable_reason(name) {
            rejected.push((name.clone(), why.to_string()));
            continue;
        }
        let l = detect_target(img, &target, Some(cal.left.columns));
        let r = detect_target(img, &target, Some(cal.right.columns));
        let (mut pl, mut pr) = match (l, r) {
            (Ok(a), Ok(b)) => (a, b),
            (Err(e), _) => {
                rejected.push((name.clone(), format!("left view: {e}")));
                continue;
            }
            (_, Err(e)) => {
                rejected.push((name.clone(), format!("right view: {e}")));
                continue;
            }
        };
        let rev: Vec<Point2<f64>> = pr.iter().rev().copied().collect();
        if epipolar_cost(cal, &pl, &rev) < epipolar_cost(cal, &pl, &pr) {
            pr = rev;
        }
        // Two passes: triangulate, fit the target pose, remove each centre's perspective bias.
        let (raw_l, raw_r) = (pl.clone(), pr.clone());
        let tri = |pl: &[Point2<f64>], pr: &[Point2<f64>]| -> Option<Vec<Point3<f64>>> {
            pl.iter()
                .zip(pr)
                .map(|(a, b)| triangulate(cal, a, b))
                .collect()
        };
        let degenerate = "a dot's rays are parallel or meet behind a camera: the calibration \
            does not fit this view";
        let Some(mut pts3) = tri(&pl, &pr) else {
            rejected.push((name.clone(), degenerate.into()));
            continue;
        };
        let mut ok = true;
        for _ in 0..2 {
            let Some(pose_l) = kabsch(&obj, &pts3) else {
                break;
            };
            let rr = cal.right_from_left.r() * pose_l.rotation();
            let pose_r = Pose::from_parts(
                &rr,
                &(cal.right_from_left.r() * pose_l.t + cal.right_from_left.t()),
            );
            pl = correct(&cal.left.intrinsics, &pose_l, &obj, &raw_l, radius);
            pr = correct(&cal.right.intrinsics, &pose_r, &obj, &raw_r, radius);
            match tri(&pl, &pr) {
                Some(p) => pts3 = p,
                None => {
                    ok = false;
                    break;
                }
            }
        }
        if !ok {
            rejected.push((name.clone(), degenerate.into()));
            continue;
        }
        for rr in 0..rows {
            for cc in 0..cols {
                let i = rr * cols + cc;
                if cc + 1 < cols {
                    errors.push(((pts3[i + 1] - pts3[i]).norm() - dots.pitch_mm) * 1000.0);
                }
                if rr + 1 < rows {
                    errors.push(((pts3[i + cols] - pts3[i]).norm() - dots.pitch_mm) * 1000.0);
                }
            }
        }
        used.push(name.clone());
    }
    if errors.is_empty() {
        return Err(CalibError::NoUsableImages {
            dir: set.dir.clone(),
            detail: format!(
                "dot grid {}x{} found in both views of none of {} images{}",
                cols,
                rows,
                set.images.len(),
                rejected
                    .first()
                    .map(|(n, r)| format!(" ({n}: {r})"))
                    .unwrap_or_default()
            ),
        });
    }
    let n = errors.len() as f64;
    Ok(VerifyReport {
        max_error_um: errors.iter().fold(0.0, |a: f64, e| a.max(e.abs())),
        mean_error_um: errors.iter().map(|e| e.abs()).sum::<f64>() / n,
        rms_error_um: (errors.iter().map(|e| e * e).sum::<f64>() / n).sqrt(),
        errors_um: errors,
        images_used: used,
        rejected,
    })
}

/// Writes a histogram of the errors (20 bins over +-max) as a PNG bar chart (zero marked).
pub fn histogram_png(errors_um: &[f64], path: &Path) -> Result<(), CalibError> {
    let (w, h) = (420u32, 240u32);
    let mut img = image::GrayImage::from_pixel(w, h, image::Luma([255]));
    let m = errors_um.iter().fold(1e-9, |a: f64, e| a.max(e.abs()));
    let bins = 20usize;
    let mut count = vec![0usize; bins];
    for e in errors_um {
        let b = (((e + m) / (2.0 * m)) * bins as f64).floor() as usize;
        count[b.min(bins - 1)] += 1;
    }
    let top = count.iter().copied().max().unwrap_or(1).max(1);
    let bw = (w - 20) / bins as u32;
    for (i, c) in count.iter().enumerate() {
        let bh = ((*c as f64 / top as f64) * f64::from(h - 30)) as u32;
        for x in 10 + i as u32 * bw + 1..10 + (i as u32 + 1) * bw - 1 {
            for y in h - 10 - bh..h - 10 {
                img.put_pixel(x, y, image::Luma([60]));
            }
        }
    }
    for y in 5..h - 5 {
        img.put_pixel(10 + (w - 20) / 2, y, image::Luma([160]));
    }
    for x in 10..w - 10 {
        img.put_pixel(x, h - 10, image::Luma([0]));
    }
    img.save(path).map_err(|e| CalibError::Image {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}
