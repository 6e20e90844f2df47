//! Rigs recorded in captures, checked exactly as a `--rig` file is: ranges and closed-form
//! conditions (`Rig::validate`) and the ray-traced imaging check (`optics::check_imaging`).

use crate::base::rig::{Rig, RigError};
use std::path::Path;

/// Checks the rig a capture's manifest records; `dir` is the capture (named in the error as
/// its `manifest.json`).
pub fn check_recorded_rig(rig: &Rig, dir: &Path) -> Result<(), RigError> {
    let path = dir.join("manifest.json");
    rig.validate(&path)?;
    crate::optics::check_imaging(rig).map_err(|reason| RigError::Geometry { path, reason })
}

/// The rig a capture's manifest records, checked ([`check_recorded_rig`]); `None` if it has none.
pub fn recorded_rig(rig: Option<&Rig>, dir: &Path) -> Result<Option<Rig>, RigError> {
    rig.map(|r| check_recorded_rig(r, dir).map(|()| r.clone()))
        .transpose()
}
