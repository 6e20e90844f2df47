//! Image to 3D: regions of interest, laser-line clean-up, Steger sub-pixel centrelines,
//! epipolar stereo matching, triangulation and un-reflection through the prism faces.
