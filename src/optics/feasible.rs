//! Whether a rig can image, by ray tracing its optics, and the rig loaders that check it.

use super::probe::Probe;
use crate::base::rig::{Rig, RigError, REFERENCE_RIG_TOML};
use std::path::Path;

/// Checks by ray tracing that each laser fan hits its own prism face and that every virtual
/// camera sees a prism face.
pub fn check_imaging(rig: &Rig) -> Result<(), String> {
    let probe = Probe::new(rig);
    if probe.laser_planes.len() != 4 || (0..4u8).any(|k| probe.laser_plane(k).is_none()) {
        return Err(format!(
            "laser fans at {:?} deg do not hit the four prism faces one each (theta = {} deg: \
                 use theta + k * 90 deg)",
            rig.laser.fan_azimuths_deg, rig.prism.theta_deg
        ));
    }
    let faces = probe.faces_seen(24, 18);
    for (view, seen) in [("O_r (right)", faces[0]), ("O_l (left)", faces[1])] {
        if seen.iter().all(|&n| n == 0) {
            return Err(format!(
                "the virtual camera {view} sees no prism face (prism base {} mm, height {} mm)",
                rig.prism.base_mm, rig.prism.height_mm
            ));
        }
    }
    Ok(())
}

/// Reads a rig file and checks its ranges, its closed-form conditions and that it can image.
pub fn load_rig(path: &Path) -> Result<Rig, RigError> {
    checked(Rig::load(path)?, path)
}

/// Parses rig TOML text with every check of [`load_rig`]; `path` names it in errors.
pub fn parse_rig(text: &str, path: &Path) -> Result<Rig, RigError> {
    checked(Rig::parse(text, path)?, path)
}

/// The built-in reference rig (hw/rigs/reference.toml), checked.
pub fn reference_rig() -> Result<Rig, RigError> {
    parse_rig(REFERENCE_RIG_TOML, Path::new("hw/rigs/reference.toml"))
}

fn checked(rig: Rig, path: &Path) -> Result<Rig, RigError> {
    check_imaging(&rig).map_err(|reason| RigError::Geometry {
        path: path.to_path_buf(),
        reason,
    })?;
    Ok(rig)
}
