//! Calibration: the calibration model the pipeline reads ([`model`]), target definitions,
//! target detection, camera/stereo/prism solvers and the dot-target accuracy check.

pub mod model;
