//! The bottom layer: plain data and geometry that every room may use and that uses no room.
//!
//! Geometry ([`geom`]: ray, plane, rigid transform, triangulation), the one lens model
//! ([`lens`]), what a frame is ([`frame`]: pixels, pixel format, laser state, view), the rig
//! description ([`rig`]) and the calibration data ([`calibration`]), atomic file writes
//! ([`fs`]), the one Levenberg-Marquardt solver ([`lm`]), the robust statistics ([`stats`]),
//! and the one way of running work in parallel ([`par`]: persistent worker pools, thread
//! pinning and SCHED_FIFO).

pub mod calibration;
pub mod connection;
pub mod frame;
pub mod fs;
pub mod geom;
pub mod lens;
pub mod lm;
pub mod par;
pub mod rig;
pub mod stage;
pub mod stats;

pub use calibration::{
    CalibFileError, Calibration, Provenance, VirtualCameraCalib, CALIBRATION_FORMAT_VERSION,
};
pub use frame::{FrameImage, LaserState, PixelFormat, View};
pub use fs::{now_iso8601, write_atomic};
pub use geom::{apply_h, triangulate_midpoint, Plane, Ray, RayMidpoint, RigidTransform};
pub use lens::Intrinsics;
