//! Probe optics: rig description, plane mirrors (Eq. 1), the two virtual cameras (Eq. 2, 4),
//! the reflecting prism (Sec. 4), pixel ray casting and the optical design formulas (Eq. 8-12).
//! Owns the geometry of light in the probe; it renders nothing (sim/) and solves nothing from
//! images (calib/). Conventions: docs/optics.md.

pub mod design;
pub mod feasible;
pub mod optimize;
pub mod prism;
pub mod probe;
pub mod stereo;
pub mod truth;

pub use feasible::{check_imaging, load_rig, parse_rig, reference_rig};
pub use prism::{Prism, PrismFace};
pub use probe::{LaserPlane, PixelRay, Probe};
pub use stereo::VirtualCamera;
pub use truth::true_calibration;
