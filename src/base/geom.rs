//! Geometry: rays, planes (mirrors, prism faces, laser planes) with their reflections (paper
//! Eq. 1), rigid transforms, and the one two-ray triangulation.

use nalgebra::{Matrix3, Matrix4, Point3, Vector3};
use serde::{Deserialize, Serialize};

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

/// A plane {x : n . x = d} with unit normal n (a mirror, a prism face, a laser plane).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Plane {
    /// Unit normal n.
    pub normal: Vector3<f64>,
    /// Signed distance d from the origin along n, mm.
    pub d: f64,
}

impl Plane {
    /// A plane with normal `normal` (normalised here) at signed distance `d_mm`.
    pub fn new(normal: Vector3<f64>, d_mm: f64) -> Plane {
        let norm = normal.norm();
        Plane {
            normal: normal / norm,
            d: d_mm / norm,
        }
    }

    /// The plane through point `p` with normal `normal`.
    pub fn through(p: &Point3<f64>, normal: Vector3<f64>) -> Plane {
        let n = normal.normalize();
        Plane {
            normal: n,
            d: n.dot(&p.coords),
        }
    }

    /// The 4x4 homogeneous reflection [[I - 2 n n^T, 2 d n], [0^T, 1]] of Eq. 1.
    pub fn matrix(&self) -> Matrix4<f64> {
        let n = self.normal;
        let r = Matrix3::identity() - n * n.transpose() * 2.0;
        let t = n * (2.0 * self.d);
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&t);
        m
    }

    /// Mirror image of a point (Eq. 1): x' = (I - 2 n n^T) x + 2 d n.
    pub fn reflect_point(&self, p: &Point3<f64>) -> Point3<f64> {
        p - self.normal * (2.0 * (self.normal.dot(&p.coords) - self.d))
    }

    /// Mirror image of a direction: v' = (I - 2 n n^T) v.
    pub fn reflect_dir(&self, v: &Vector3<f64>) -> Vector3<f64> {
        v - self.normal * (2.0 * self.normal.dot(v))
    }

    /// Signed distance of a point from the plane, mm (positive on the normal's side).
    pub fn signed_distance(&self, p: &Point3<f64>) -> f64 {
        self.normal.dot(&p.coords) - self.d
    }

    /// Ray parameter t > 0 where the ray meets the plane (Eq. 5), `None` if parallel or behind.
    pub fn intersect(&self, ray: &Ray) -> Option<f64> {
        let denom = self.normal.dot(&ray.dir);
        if denom.abs() < 1e-15 {
            return None;
        }
        let t = (self.d - self.normal.dot(&ray.origin.coords)) / denom;
        (t > 1e-12).then_some(t)
    }

    /// The reflected ray leaving the plane at parameter `t` of `ray`.
    pub fn reflect_ray(&self, ray: &Ray, t: f64) -> Ray {
        Ray {
            origin: ray.at(t),
            dir: self.reflect_dir(&ray.dir),
        }
    }
}

/// Applies a 4x4 homogeneous matrix to a point.
pub fn apply_h(m: &Matrix4<f64>, p: &Point3<f64>) -> Point3<f64> {
    let h = m * p.to_homogeneous();
    Point3::new(h.x, h.y, h.z)
}

/// A rigid transform x' = R x + t.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RigidTransform {
    /// Rotation matrix, row-major.
    pub rotation: [[f64; 3]; 3],
    /// Translation, mm.
    pub translation: [f64; 3],
}

impl RigidTransform {
    /// The identity transform.
    pub fn identity() -> Self {
        Self::from_parts(&Matrix3::identity(), &Vector3::zeros())
    }

    /// Builds the transform from a rotation matrix and translation.
    pub fn from_parts(r: &Matrix3<f64>, t: &Vector3<f64>) -> Self {
        let mut rotation = [[0.0; 3]; 3];
        for (i, row) in rotation.iter_mut().enumerate() {
            for (j, x) in row.iter_mut().enumerate() {
                *x = r[(i, j)];
            }
        }
        Self {
            rotation,
            translation: [t.x, t.y, t.z],
        }
    }

    /// Rotation as a matrix.
    pub fn r(&self) -> Matrix3<f64> {
        Matrix3::from_fn(|i, j| self.rotation[i][j])
    }

    /// Translation as a vector.
    pub fn t(&self) -> Vector3<f64> {
        Vector3::from(self.translation)
    }

    /// Applies the transform to a point.
    pub fn apply(&self, p: &Point3<f64>) -> Point3<f64> {
        Point3::from(self.r() * p.coords + self.t())
    }

    /// The inverse transform.
    pub fn inverse(&self) -> Self {
        let rt = self.r().transpose();
        Self::from_parts(&rt, &(-(rt * self.t())))
    }
}

/// The two closest points of two rays and where they lie on each.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RayMidpoint {
    /// Midpoint of the common perpendicular, mm.
    pub point: Point3<f64>,
    /// Parameter along the first ray (in units of its direction's length).
    pub s1: f64,
    /// Parameter along the second ray.
    pub s2: f64,
    /// Length of the common perpendicular (the rays' miss distance), mm.
    pub gap: f64,
}

/// Midpoint of the common perpendicular of the rays o1 + s d1 and o2 + s d2; `None` for
/// (nearly) parallel rays or a point behind either origin.
pub fn triangulate_midpoint(
    o1: &Point3<f64>,
    d1: &Vector3<f64>,
    o2: &Point3<f64>,
    d2: &Vector3<f64>,
) -> Option<RayMidpoint> {
    let w0 = o1 - o2;
    let a = d1.dot(d1);
    let b = d1.dot(d2);
    let c = d2.dot(d2);
    let d = d1.dot(&w0);
    let e = d2.dot(&w0);
    let den = a * c - b * b;
    if den.is_nan() || den.abs() < 1e-15 * a * c {
        return None;
    }
    let s1 = (b * e - c * d) / den;
    let s2 = (a * e - b * d) / den;
    if s1 <= 0.0 || s2 <= 0.0 {
        return None;
    }
    let p1 = o1 + d1 * s1;
    let p2 = o2 + d2 * s2;
    Some(RayMidpoint {
        point: Point3::from((p1.coords + p2.coords) * 0.5),
        s1,
        s2,
        gap: (p1 - p2).norm(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reflection_is_an_involution_and_matches_the_matrix() {
        let m = Plane::new(Vector3::new(0.3, -0.5, 0.8), 12.0);
        let p = Point3::new(1.0, -2.0, 40.0);
        let q = m.reflect_point(&p);
        assert!((m.reflect_point(&q) - p).norm() < 1e-12);
        assert!((apply_h(&m.matrix(), &p) - q).norm() < 1e-12);
        assert!((m.signed_distance(&p) + m.signed_distance(&q)).abs() < 1e-12);
    }

    #[test]
    fn plane_serialises_as_the_calibration_file_writes_it() {
        let p = Plane::new(Vector3::new(0.0, 0.0, 2.0), 4.0);
        let json = serde_json::to_string(&p).unwrap();
        assert_eq!(json, r#"{"normal":[0.0,0.0,1.0],"d":2.0}"#);
    }

    #[test]
    fn midpoint_meets_crossing_rays_and_refuses_parallel_or_behind() {
        let target = Point3::new(3.0, -1.0, 50.0);
        let o1 = Point3::origin();
        let o2 = Point3::new(60.0, 0.0, 0.0);
        let m = triangulate_midpoint(&o1, &(target - o1), &o2, &(target - o2)).unwrap();
        assert!((m.point - target).norm() < 1e-9);
        assert!(m.gap < 1e-9);
        let d = Vector3::new(0.0, 0.0, 1.0);
        assert!(triangulate_midpoint(&o1, &d, &o2, &d).is_none());
        assert!(triangulate_midpoint(&o1, &(o1 - target), &o2, &(o2 - target)).is_none());
        let nan = Vector3::new(f64::NAN, 0.0, 1.0);
        assert!(triangulate_midpoint(&o1, &nan, &o2, &d).is_none());
    }
}
