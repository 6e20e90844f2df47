//! Image to 3D: regions of interest ([`roi`]), laser-line clean-up and Steger sub-pixel
//! centrelines ([`line`]), epipolar stereo matching ([`stereo`]), triangulation with
//! un-reflection through the prism faces ([`triangulate`]), the per-frame [`pipeline`] and its
//! calibration self-check ([`calcheck`]).
//! Reads frames and a [`crate::base::Calibration`]; knows no device.

pub mod calcheck;
pub mod line;
pub mod pipeline;
pub mod roi;
pub mod stereo;
pub mod triangulate;
