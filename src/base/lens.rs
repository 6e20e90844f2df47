//! The one lens model: pinhole intrinsics with Brown-Conrady distortion (OpenCV's order and
//! convention), in full-sensor pixels (u right, v down, pixel centres at integers).

use nalgebra::{Point2, Point3, Vector3};
use serde::{Deserialize, Serialize};

/// Pinhole intrinsics with Brown-Conrady distortion, in full-sensor pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Focal length along u, pixels.
    pub fx: f64,
    /// Focal length along v, pixels.
    pub fy: f64,
    /// Principal point u, pixels.
    pub cx: f64,
    /// Principal point v, pixels.
    pub cy: f64,
    /// Skew (u per unit normalised y), pixels; 0 for square modern sensors.
    #[serde(default)]
    pub skew: f64,
    /// Distortion [k1, k2, p1, p2, k3] (OpenCV order) on normalised coordinates.
    pub dist: [f64; 5],
}

impl Intrinsics {
    /// Applies distortion to a normalised image point (x/z, y/z).
    pub fn distort_normalized(&self, x: f64, y: f64) -> (f64, f64) {
        let [k1, k2, p1, p2, k3] = self.dist;
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
        (xd, yd)
    }

    /// Maps a distorted normalised point to pixels.
    pub fn normalized_to_pixel(&self, xd: f64, yd: f64) -> Point2<f64> {
        Point2::new(
            self.fx * xd + self.skew * yd + self.cx,
            self.fy * yd + self.cy,
        )
    }

    /// Projects a point in this camera's frame to pixels; `None` behind the camera.
    pub fn project(&self, p: &Point3<f64>) -> Option<Point2<f64>> {
        if p.z <= 0.0 {
            return None;
        }
        let (xd, yd) = self.distort_normalized(p.x / p.z, p.y / p.z);
        Some(self.normalized_to_pixel(xd, yd))
    }

    /// Undistorts a pixel to the normalised ideal image point (x/z, y/z).
    ///
    /// Newton's method with the analytic Jacobian of the Brown-Conrady model (1e-12 in a few
    /// steps); where the Jacobian is singular it falls back to the fixed-point iteration.
    pub fn undistort_pixel(&self, u: f64, v: f64) -> (f64, f64) {
        let yd = (v - self.cy) / self.fy;
        let xd = (u - self.cx - self.skew * yd) / self.fx;
        let [k1, k2, p1, p2, k3] = self.dist;
        let (mut x, mut y) = (xd, yd);
        for _ in 0..8 {
            let r2 = x * x + y * y;
            let rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
            let dr = 2.0 * k1 + r2 * (4.0 * k2 + 6.0 * k3 * r2);
            let fx = x * rad + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - xd;
            let fy = y * rad + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - yd;
            let a = rad + dr * x * x + 2.0 * p1 * y + 6.0 * p2 * x;
            let b = dr * x * y + 2.0 * p1 * x + 2.0 * p2 * y;
            let d = rad + dr * y * y + 6.0 * p1 * y + 2.0 * p2 * x;
            let det = a * d - b * b;
            if det.is_nan() || det.abs() < 1e-12 {
                return self.undistort_fixed_point(xd, yd);
            }
            let dx = (d * fx - b * fy) / det;
            let dy = (-b * fx + a * fy) / det;
            x -= dx;
            y -= dy;
            if dx.abs() + dy.abs() < 1e-13 {
                break;
            }
        }
        (x, y)
    }

    /// The slow, robust inverse: fixed-point iteration from the distorted point.
    fn undistort_fixed_point(&self, xd: f64, yd: f64) -> (f64, f64) {
        let (mut x, mut y) = (xd, yd);
        for _ in 0..40 {
            let (ex, ey) = self.distort_normalized(x, y);
            x -= ex - xd;
            y -= ey - yd;
        }
        (x, y)
    }

    /// Unit ray direction in this camera's frame for a pixel.
    pub fn pixel_ray(&self, u: f64, v: f64) -> Vector3<f64> {
        let (x, y) = self.undistort_pixel(u, v);
        Vector3::new(x, y, 1.0).normalize()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lens() -> Intrinsics {
        Intrinsics {
            fx: 3478.0,
            fy: 3478.0,
            cx: 719.5,
            cy: 539.5,
            skew: 0.0,
            dist: [-0.05, 0.02, 0.0004, -0.0003, 0.001],
        }
    }

    #[test]
    fn undistortion_inverts_the_distortion() {
        let intr = lens();
        for (x, y) in [(0.0, 0.0), (0.1, -0.15), (-0.2, 0.16), (0.21, 0.155)] {
            let (xd, yd) = intr.distort_normalized(x, y);
            let px = intr.normalized_to_pixel(xd, yd);
            let (xu, yu) = intr.undistort_pixel(px.x, px.y);
            assert!(
                (xu - x).abs() < 1e-12 && (yu - y).abs() < 1e-12,
                "{x} {y}: {xu} {yu}"
            );
            let back = intr.project(&Point3::new(xu * 7.0, yu * 7.0, 7.0)).unwrap();
            assert!((back - px).norm() < 1e-8);
        }
    }

    #[test]
    fn project_refuses_points_behind_the_camera() {
        assert!(lens().project(&Point3::new(0.0, 0.0, -1.0)).is_none());
    }
}
