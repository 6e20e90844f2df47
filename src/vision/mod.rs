//! Image to 3D: regions of interest ([`roi`]), laser-line clean-up and Steger sub-pixel
//! centrelines ([`line`]), epipolar stereo matching ([`stereo`]), triangulation with
//! un-reflection through the prism faces ([`triangulate`]) and the per-frame [`pipeline`].
//! Reads frames and a [`crate::base::Calibration`]; knows no device.

pub mod line;
pub mod pipeline;
pub mod roi;
pub mod stereo;
pub mod triangulate;
