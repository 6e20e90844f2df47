//! The exact calibration of a rig in the calibration model (`calib::model::Calibration`).
//!
//! Each virtual camera's frame is the real camera frame (x right, y down, z forward; axes
//! parallel to the paper frame, origin at Oc) carried by the channel's two reflections, a proper
//! rigid motion: a paper-frame point p has camera coordinates R_inner(R_outer(p)) - Oc. The
//! stereo frame is O_l's frame.

use super::probe::Probe;
use super::stereo::VirtualCamera;
use crate::base::rig::Rig;
use crate::base::{
    Calibration, Plane, Provenance, RigidTransform, VirtualCameraCalib, CALIBRATION_FORMAT_VERSION,
};
use nalgebra::{Matrix3, Point3, Vector3};

/// Camera-from-probe transform of one virtual camera: x_cam = R p + t.
pub fn camera_from_probe(cam: &VirtualCamera) -> RigidTransform {
    let t = cam.to_camera(&Point3::origin()).coords;
    let r = Matrix3::from_columns(&[
        cam.to_camera(&Point3::new(1.0, 0.0, 0.0)).coords - t,
        cam.to_camera(&Point3::new(0.0, 1.0, 0.0)).coords - t,
        cam.to_camera(&Point3::new(0.0, 0.0, 1.0)).coords - t,
    ]);
    RigidTransform::from_parts(&r, &t)
}

/// A plane moved by the rigid transform x' = R x + t.
pub fn transform_plane(plane: &Plane, tr: &RigidTransform) -> Plane {
    let n = tr.r() * Vector3::from(plane.normal);
    Plane {
        normal: n,
        d: plane.d + n.dot(&tr.t()),
    }
}

/// The exact calibration of `rig`: both virtual cameras' intrinsics (the real lens), their
/// columns, relative pose, the four prism face planes in the left-camera frame and the probe
/// pose; provenance "truth".
pub fn true_calibration(rig: &Rig) -> Calibration {
    let probe = Probe::new(rig);
    let left_from_probe = camera_from_probe(&probe.left);
    let right_from_probe = camera_from_probe(&probe.right);
    let probe_from_left = left_from_probe.inverse();
    let rl = right_from_probe.r() * probe_from_left.r();
    let tl = right_from_probe.r() * probe_from_left.t() + right_from_probe.t();
    let right_from_left = RigidTransform::from_parts(&rl, &tl);
    let prism_faces: [Plane; 4] =
        std::array::from_fn(|k| transform_plane(&probe.prism.faces[k].mirror, &left_from_probe));
    Calibration {
        format_version: CALIBRATION_FORMAT_VERSION,
        image_size: [probe.width_px, probe.height_px],
        left: VirtualCameraCalib {
            columns: probe.columns(crate::base::View::Left),
            intrinsics: probe.intrinsics,
        },
        right: VirtualCameraCalib {
            columns: probe.columns(crate::base::View::Right),
            intrinsics: probe.intrinsics,
        },
        right_from_left,
        prism_faces,
        probe_from_left,
        provenance: Provenance {
            source: "truth".into(),
            target: None,
            images: vec![],
            rms_px: Some(0.0),
            per_image_rms_px: vec![],
            date: crate::base::now_iso8601(),
            command: "optics::true_calibration".into(),
            notes: vec![format!("exact optics of rig `{}`", rig.name)],
        },
    }
}

/// The prism face planes of a calibration, as mirrors in the left-camera frame.
pub fn face_mirrors(cal: &Calibration) -> [Plane; 4] {
    std::array::from_fn(|k| cal.prism_faces[k])
}
