//! The digital twin: renders what the probe's camera sees inside a threaded pipe (laser
//! profiles, calibration targets) and writes captures with ground truth.

pub mod target;
