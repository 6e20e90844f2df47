//! The digital twin: renders what the probe's camera sees inside a threaded pipe or a plain
//! setting ring (laser profiles, calibration targets) and writes captures with ground truth.
//! Owns the wall intersection, laser sheets, speckle and sensor model; uses `optics` for every
//! ray through lens, mirrors and prism (never its own optics) and `capture` for the files.

pub mod camera;
pub mod capture;
pub mod render;
pub mod scan;
pub mod sensor;
pub mod stage;
pub mod stage_driver;
pub mod surface;
pub mod target;

pub use capture::{write_capture, LaserMode, RingFrameTruth, RingTruth};
pub use render::{LensModel, LitSection, SimError, SimOptions, Simulator, Unmodelled};
pub use surface::{ProbePose, SettingRing, WallMarcher};
