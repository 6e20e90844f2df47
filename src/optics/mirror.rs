//! Plane mirrors {x : n . x = dd} and their 4x4 reflection matrices (paper Eq. 1).

use crate::calib::model::Plane;
use nalgebra::{Matrix3, Matrix4, Point3, Vector3};

/// A ray: origin and unit direction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ray {
    /// Start point, mm.
    pub origin: Point3<f64>,
    /// Unit direction.
    pub dir: Vector3<f64>,
}

impl Ray {
    /// The point at parameter `t` (mm along the ray).
    pub fn at(&self, t: f64) -> Point3<f64> {
        self.origin + self.dir * t
    }
}

/// A plane mirror {x : n . x = dd} with unit normal n and signed distance dd from the origin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mirror {
    /// Unit normal n.
    pub normal: Vector3<f64>,
    /// Signed distance dd from the origin along n, mm.
    pub dd: f64,
}

impl Mirror {
    /// A mirror with normal `normal` (normalised here) at signed distance `dd_mm`.
    pub fn new(normal: Vector3<f64>, dd_mm: f64) -> Mirror {
        let norm = normal.norm();
        Mirror {
            normal: normal / norm,
            dd: dd_mm / norm,
        }
    }

    /// The mirror through point `p` with normal `normal`.
    pub fn through(p: &Point3<f64>, normal: Vector3<f64>) -> Mirror {
        let n = normal.normalize();
        Mirror {
            normal: n,
            dd: n.dot(&p.coords),
        }
    }

    /// The 4x4 homogeneous reflection [[I - 2 n n^T, 2 dd n], [0^T, 1]] of Eq. 1.
    pub fn matrix(&self) -> Matrix4<f64> {
        let n = self.normal;
        let r = Matrix3::identity() - n * n.transpose() * 2.0;
        let t = n * (2.0 * self.dd);
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&t);
        m
    }

    /// Mirror image of a point (Eq. 1): x' = (I - 2 n n^T) x + 2 dd n.
    pub fn reflect_point(&self, p: &Point3<f64>) -> Point3<f64> {
        p - self.normal * (2.0 * (self.normal.dot(&p.coords) - self.dd))
    }

    /// Mirror image of a direction: v' = (I - 2 n n^T) v.
    pub fn reflect_dir(&self, v: &Vector3<f64>) -> Vector3<f64> {
        v - self.normal * (2.0 * self.normal.dot(v))
    }

    /// Signed distance of a point from the mirror plane, mm (positive on the normal's side).
    pub fn signed_distance(&self, p: &Point3<f64>) -> f64 {
        self.normal.dot(&p.coords) - self.dd
    }

    /// Ray parameter t > 0 where the ray meets the plane (Eq. 5), `None` if parallel or behind.
    pub fn intersect(&self, ray: &Ray) -> Option<f64> {
        let denom = self.normal.dot(&ray.dir);
        if denom.abs() < 1e-15 {
            return None;
        }
        let t = (self.dd - self.normal.dot(&ray.origin.coords)) / denom;
        (t > 1e-12).then_some(t)
    }

    /// The reflected ray leaving the mirror at parameter `t` of `ray`.
    pub fn reflect_ray(&self, ray: &Ray, t: f64) -> Ray {
        Ray {
            origin: ray.at(t),
            dir: self.reflect_dir(&ray.dir),
        }
    }

    /// This mirror as a calibration-model plane.
    pub fn to_plane(&self) -> Plane {
        Plane {
            normal: [self.normal.x, self.normal.y, self.normal.z],
            d: self.dd,
        }
    }

    /// The mirror described by a calibration-model plane.
    pub fn from_plane(p: &Plane) -> Mirror {
        Mirror::new(Vector3::from(p.normal), p.d)
    }
}

/// Applies a 4x4 homogeneous matrix to a point.
pub fn apply_h(m: &Matrix4<f64>, p: &Point3<f64>) -> Point3<f64> {
    let h = m * p.to_homogeneous();
    Point3::new(h.x, h.y, h.z)
}
