//! Laser-line extraction: ROI, binarise/dilate/area filter, Steger's sub-pixel centrelines,
//! linking into ordered polylines.

/// One sub-pixel centreline point of a laser line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinePoint {
    /// Column, full-sensor pixels (pixel centres at integers).
    pub u: f64,
    /// Row, full-sensor pixels.
    pub v: f64,
    /// Unit normal across the line (u, v components).
    pub normal: [f64; 2],
    /// Estimated line width (full width), pixels.
    pub width_px: f64,
    /// Line strength: magnitude of the second directional derivative across the line.
    pub strength: f64,
}

/// An ordered polyline of centreline points, one laser profile or a piece of it.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Polyline {
    /// Points in order along the line.
    pub points: Vec<LinePoint>,
}

impl Polyline {
    /// Length along the polyline, pixels.
    pub fn length_px(&self) -> f64 {
        self.points
            .windows(2)
            .map(|w| ((w[1].u - w[0].u).powi(2) + (w[1].v - w[0].v).powi(2)).sqrt())
            .sum()
    }
}
