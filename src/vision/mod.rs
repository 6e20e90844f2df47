//! Image to 3D: regions of interest, laser-line clean-up, Steger sub-pixel centrelines
//! ([`line`]), epipolar stereo matching and triangulation with un-reflection through the
//! prism faces. Reads frames and a [`crate::calib::model::Calibration`]; knows no device.

pub mod line;
