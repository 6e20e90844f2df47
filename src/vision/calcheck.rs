//! The per-frame self-check of the calibration: the triangulated points of each face must lie
//! on the laser plane the calibration implies for that face (the rig's fan plane through the
//! probe axis reflected by the calibrated prism face), and the four faces' planes must agree on
//! the probe axis they all contain. A wrong calibration (lens distortion, faces, stereo pose)
//! bends and tilts the triangulated sections; the check reports the figures and flags the frame
//! `calibration_suspect` beyond the limits. Allocation-free (it runs in the frame's hot path).

use crate::base::{Calibration, Plane};
use nalgebra::{Matrix3, SymmetricEigen, Vector3};

/// Limits of the per-frame calibration check.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CalibCheckLimits {
    /// Largest systematic plane residual of a face (its points' best plane against the
    /// implied laser plane, RMS over the points), micrometres.
    pub plane_residual_um: f64,
    /// Largest distance between the axis the measured planes agree on and the calibration's
    /// probe axis, at the middle of the lit wall, mm.
    pub axis_offset_mm: f64,
    /// Largest angle between those two axes, degrees.
    pub axis_angle_deg: f64,
    /// Fewest points a face needs to take part in the check.
    pub min_points: usize,
}

impl Default for CalibCheckLimits {
    /// The limits of docs/measurement.md ("Calibration self-check").
    fn default() -> Self {
        CalibCheckLimits {
            plane_residual_um: 7.0,
            axis_offset_mm: 0.1,
            axis_angle_deg: 0.05,
            min_points: 50,
        }
    }
}

/// What the calibration self-check found on one frame.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CalibCheck {
    /// Faces checked (with at least `min_points` points).
    pub faces: usize,
    /// Worst face's systematic plane residual: RMS distance, over its points, between the
    /// points' best plane and the implied laser plane, micrometres (what a wrong calibration
    /// moves; the noise of the points is not in it).
    pub plane_residual_um: f64,
    /// Worst face's RMS distance of its points from its implied laser plane, micrometres.
    pub plane_rms_um: f64,
    /// Worst face's RMS distance of its points from their own best plane, micrometres (the
    /// bend of the section; part of `plane_rms_um`).
    pub flatness_rms_um: f64,
    /// Distance of the measured common axis from the calibration's, mid-wall, mm (0 with
    /// fewer than three faces).
    pub axis_offset_mm: f64,
    /// Angle between the measured common axis and the calibration's, degrees.
    pub axis_angle_deg: f64,
    /// A figure beyond its limit.
    pub suspect: bool,
}

/// The laser planes a calibration implies, in the probe frame, face 0..3.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImpliedPlanes {
    /// Face k's laser plane (None if no fan hits it).
    pub planes: [Option<Plane>; 4],
}

impl ImpliedPlanes {
    /// Each fan (azimuths about the probe axis, radians; the laser's fans are planes through
    /// the axis) reflected by the calibrated face it meets (the face whose normal azimuth is
    /// nearest the fan's). With no fans given, each face's own normal azimuth.
    pub fn new(calib: &Calibration, fan_azimuths_rad: &[f64]) -> ImpliedPlanes {
        let r = calib.probe_from_left.r();
        let t = calib.probe_from_left.t();
        let faces: [Plane; 4] = std::array::from_fn(|k| {
            let f = &calib.prism_faces[k];
            let n = r * f.normal;
            // A point of the face moved into the probe frame gives its offset.
            let p = r * (f.normal * f.d) + t;
            Plane {
                normal: n,
                d: n.dot(&p),
            }
        });
        let az = |n: &Vector3<f64>| n.y.atan2(n.x);
        let mut planes = [None; 4];
        let fans: [f64; 4] = std::array::from_fn(|k| {
            fan_azimuths_rad
                .get(k)
                .copied()
                .unwrap_or_else(|| az(&faces[k].normal))
        });
        for fan in fans.iter().take(fan_azimuths_rad.len().max(4)) {
            let Some((k, _)) = faces
                .iter()
                .enumerate()
                .map(|(k, f)| (k, wrap(az(&f.normal) - fan).abs()))
                .min_by(|a, b| a.1.total_cmp(&b.1))
            else {
                continue;
            };
            if planes[k].is_some() {
                continue;
            }
            let fan_n = Vector3::new(-fan.sin(), fan.cos(), 0.0);
            let m = &faces[k];
            // Reflect the plane (fan_n, 0) through the face (m.normal, m.d).
            let n2 = fan_n - m.normal * (2.0 * fan_n.dot(&m.normal));
            let p0 = m.normal * m.d; // a point on the face; its image is itself
            let p_on = p0 - fan_n * fan_n.dot(&p0); // a point of the fan plane
            let p_img = p_on - m.normal * (2.0 * (m.normal.dot(&p_on) - m.d));
            planes[k] = Some(Plane {
                normal: n2,
                d: n2.dot(&p_img),
            });
        }
        ImpliedPlanes { planes }
    }
}

/// A face's measured plane: unit normal, offset along it, centroid of its points.
type FacePlane = (Vector3<f64>, f64, Vector3<f64>);

fn wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

/// Checks one frame's profiles (probe-frame points per face) against the implied planes.
pub fn check_frame(
    implied: &ImpliedPlanes,
    profiles: &[Vec<[f64; 3]>; 4],
    limits: &CalibCheckLimits,
) -> CalibCheck {
    let mut out = CalibCheck::default();
    // Measured plane per face (normal, d) and its centroid.
    let mut measured: [Option<FacePlane>; 4] = [None; 4];
    let mut implied_used: [Option<Plane>; 4] = [None; 4];
    for k in 0..4 {
        let (Some(pl), pts) = (implied.planes[k], &profiles[k]) else {
            continue;
        };
        if pts.len() < limits.min_points.max(3) {
            continue;
        }
        let n = pts.len() as f64;
        let mut c = Vector3::zeros();
        let mut s2 = 0.0;
        for p in pts {
            let v = Vector3::new(p[0], p[1], p[2]);
            c += v;
            let d = pl.normal.dot(&v) - pl.d;
            s2 += d * d;
        }
        c /= n;
        let mut cov = Matrix3::zeros();
        for p in pts {
            let v = Vector3::new(p[0], p[1], p[2]) - c;
            cov += v * v.transpose();
        }
        let eig = SymmetricEigen::new(cov / n);
        let (imin, _) = eig
            .eigenvalues
            .iter()
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(b.1))
            .unwrap_or((0, &0.0));
        let mut nm: Vector3<f64> = eig.eigenvectors.column(imin).into_owned();
        if nm.dot(&pl.normal) < 0.0 {
            nm = -nm;
        }
        let flat = eig.eigenvalues[imin].max(0.0).sqrt();
        out.faces += 1;
        let rms = (s2 / n).sqrt();
        // The points' distances from the implied plane split into their best plane's distance
        // from it and their scatter about their best plane (orthogonal in least squares).
        let systematic = (rms * rms - flat * flat).max(0.0).sqrt();
        out.plane_residual_um = out.plane_residual_um.max(systematic * 1e3);
        out.plane_rms_um = out.plane_rms_um.max(rms * 1e3);
        out.flatness_rms_um = out.flatness_rms_um.max(flat * 1e3);
        measured[k] = Some((nm, nm.dot(&c), c));
        implied_used[k] = Some(pl);
    }
    if out.faces >= 3 {
        let axis = |planes: &[Option<(Vector3<f64>, f64)>; 4]| common_axis(planes);
        let meas: [Option<(Vector3<f64>, f64)>; 4] =
            std::array::from_fn(|k| measured[k].map(|(n, d, _)| (n, d)));
        let imp: [Option<(Vector3<f64>, f64)>; 4] =
            std::array::from_fn(|k| implied_used[k].map(|p| (p.normal, p.d)));
        let z_mid = {
            let (mut s, mut m) = (0.0, 0.0);
            for (_, _, c) in measured.iter().flatten() {
                s += c.z;
                m += 1.0;
            }
            s / m
        };
        if let (Some((pa, da)), Some((pb, db))) = (axis(&meas), axis(&imp)) {
            let db = if da.dot(&db) < 0.0 { -db } else { db };
            out.axis_angle_deg = da.cross(&db).norm().asin().to_degrees();
            // Points of both axes at the mid-wall height.
            let at = |p: Vector3<f64>, d: Vector3<f64>| {
                if d.z.abs() > 1e-9 {
                    p + d * ((z_mid - p.z) / d.z)
                } else {
                    p
                }
            };
            out.axis_offset_mm = (at(pa, da) - at(pb, db)).norm();
        }
    }
    out.suspect = out.faces > 0
        && (out.plane_residual_um > limits.plane_residual_um
            || out.axis_offset_mm > limits.axis_offset_mm
            || out.axis_angle_deg > limits.axis_angle_deg);
    out
}

/// The line that lies closest to all the given planes: direction most perpendicular to their
/// normals, point by least squares (the point nearest the origin's axis foot).
fn common_axis(planes: &[Option<(Vector3<f64>, f64)>; 4]) -> Option<(Vector3<f64>, Vector3<f64>)> {
    let mut nn = Matrix3::zeros();
    let mut nd = Vector3::zeros();
    let mut count = 0;
    for (n, d) in planes.iter().flatten() {
        nn += n * n.transpose();
        nd += n * *d;
        count += 1;
    }
    if count < 2 {
        return None;
    }
    let eig = SymmetricEigen::new(nn);
    let (imin, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))?;
    let mut dir: Vector3<f64> = eig.eigenvectors.column(imin).into_owned();
    if dir.z < 0.0 {
        dir = -dir;
    }
    // Least-squares point with no component along the axis: solve in the plane normal to it
    // (N N^T + dir dir^T is regular when the normals span the other two directions).
    let m = nn + dir * dir.transpose();
    let p = m.lu().solve(&nd)?;
    Some((p, dir))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn planes_through_z() -> ImpliedPlanes {
        let mk = |deg: f64| {
            let a = deg.to_radians();
            Some(Plane {
                normal: Vector3::new(-a.sin(), a.cos(), 0.0),
                d: 0.0,
            })
        };
        ImpliedPlanes {
            planes: [mk(45.0), mk(135.0), mk(225.0), mk(315.0)],
        }
    }

    fn profiles(bend_mm: f64, shift: [f64; 3]) -> [Vec<[f64; 3]>; 4] {
        std::array::from_fn(|k| {
            let a = (45.0 + 90.0 * k as f64).to_radians();
            (0..200)
                .map(|i| {
                    let z = 10.0 + i as f64 * 0.05;
                    let r = 35.0 + 0.5 * (z * 2.5).sin();
                    // Out of the plane: a bend along z.
                    let off = bend_mm * ((z - 15.0) / 5.0).powi(2);
                    let (s, c) = a.sin_cos();
                    [
                        r * c - off * s + shift[0],
                        r * s + off * c + shift[1],
                        z + shift[2],
                    ]
                })
                .collect()
        })
    }

    #[test]
    fn points_on_their_planes_pass_and_bent_or_moved_sections_are_flagged() {
        let lim = CalibCheckLimits::default();
        let ok = check_frame(&planes_through_z(), &profiles(0.0, [0.0; 3]), &lim);
        assert_eq!(ok.faces, 4);
        assert!(ok.plane_rms_um < 1e-6 && ok.axis_offset_mm < 1e-9, "{ok:?}");
        assert!(!ok.suspect);
        // A bend of the section is scatter about its best plane, and that plane moves.
        let bent = check_frame(&planes_through_z(), &profiles(0.06, [0.0; 3]), &lim);
        assert!(bent.suspect && bent.plane_residual_um > 7.0, "{bent:?}");
        // The sections moved off the axis by 0.06 mm: the common axis moves with them.
        let moved = check_frame(&planes_through_z(), &profiles(0.0, [0.06, 0.0, 0.0]), &lim);
        assert!(moved.suspect && moved.flatness_rms_um < 1e-3, "{moved:?}");
        assert!((moved.axis_offset_mm - 0.06).abs() < 1e-6, "{moved:?}");
        assert!(moved.axis_angle_deg < 1e-6, "{moved:?}");
    }
}
