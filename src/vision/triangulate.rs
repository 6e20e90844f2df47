//! Triangulation of matched undistorted points in the virtual stereo frame (the left virtual
//! camera's frame), un-reflection through the prism face into the real wall point, and the move
//! into the probe frame; PLY export of the 3D profiles.

use crate::base::{triangulate_midpoint, Calibration, Plane};
use crate::vision::stereo::StereoMatch;
use nalgebra::{Matrix3, Point3, Vector3};
use std::io::Write;
use std::path::Path;

/// Triangulates matches of one calibrated pair and maps them to the probe frame.
#[derive(Debug, Clone)]
pub struct Triangulator {
    /// R^T (left-from-right rotation).
    rt: Matrix3<f64>,
    /// Right camera centre in the left frame, mm.
    c_right: Vector3<f64>,
    faces: [Plane; 4],
    probe_r: Matrix3<f64>,
    probe_t: Vector3<f64>,
}

impl Triangulator {
    /// From a calibration.
    pub fn new(calib: &Calibration) -> Triangulator {
        let r = calib.right_from_left.r();
        let t = calib.right_from_left.t();
        Triangulator {
            rt: r.transpose(),
            c_right: -(r.transpose() * t),
            faces: calib.prism_faces,
            probe_r: calib.probe_from_left.r(),
            probe_t: calib.probe_from_left.t(),
        }
    }

    /// The (virtual, behind the mirror) point seen by both cameras, in the left frame.
    ///
    /// Midpoint of the common perpendicular of the two rays. The matcher puts every pair on
    /// its epipolar line, so the rays meet and this equals the paper's Eq. 3 (which solves z_l
    /// from u_l, v_l and u_r alone), written for undistorted normalised coordinates and a
    /// general relative pose. Eq. 3 as printed uses alpha_x in the numerator where the left
    /// camera's alpha_l belongs; with undistorted normalised points both are 1.
    /// Returns `None` for parallel rays or a point behind either camera.
    pub fn triangulate(&self, m: &StereoMatch) -> Option<Point3<f64>> {
        let dl = Vector3::new(m.left[0], m.left[1], 1.0);
        let dr = self.rt * Vector3::new(m.right[0], m.right[1], 1.0);
        triangulate_midpoint(&Point3::origin(), &dl, &Point3::from(self.c_right), &dr)
            .map(|m| m.point)
    }

    /// The real wall point in the probe frame: un-reflects the virtual point through the prism
    /// face (Eq. 1), then applies probe_from_left.
    pub fn to_probe(&self, face: u8, virtual_point: &Point3<f64>) -> Point3<f64> {
        let real = self.faces[face as usize % 4].reflect_point(virtual_point);
        Point3::from(self.probe_r * real.coords + self.probe_t)
    }
}

/// Writes 3D profiles as an ASCII PLY point cloud with a `face` property per vertex (mm).
pub fn write_ply(path: &Path, profiles: &[(u8, &[[f64; 3]])]) -> std::io::Result<()> {
    write_ply_points(path, "3D tooth profiles, probe frame, mm", profiles)
}

/// Writes point sets (tagged with their prism face) as an ASCII PLY, `what` in its comment.
pub fn write_ply_points(
    path: &Path,
    what: &str,
    profiles: &[(u8, &[[f64; 3]])],
) -> std::io::Result<()> {
    let n: usize = profiles.iter().map(|(_, p)| p.len()).sum();
    let mut text = Vec::with_capacity(64 + n * 40);
    writeln!(text, "ply\nformat ascii 1.0\ncomment threadgauge {what}")?;
    writeln!(text, "element vertex {n}\nproperty double x\nproperty double y\nproperty double z\nproperty uchar face\nend_header")?;
    for (face, pts) in profiles {
        for p in pts.iter() {
            writeln!(text, "{:.6} {:.6} {:.6} {}", p[0], p[1], p[2], face)?;
        }
    }
    crate::base::write_atomic(path, &text)
}
