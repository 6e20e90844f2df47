//! Target detection in grey images: checkerboard corners ([`checkerboard`]) and dot centres
//! ([`dots`]), both with sub-pixel positions, and the lattice assembly they share ([`grid`]).
//! Written here: the Rust detectors found (calib-targets, chess-corners) pull a large
//! dependency tree (image with every codec, nalgebra 0.35, rayon) for this 2-core build.

pub mod checkerboard;
pub mod dots;
pub mod grid;

use nalgebra::Point2;

/// A grey image as f32 samples (row-major), any range.
#[derive(Debug, Clone)]
pub struct GreyImage {
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Samples, row-major.
    pub data: Vec<f32>,
}

impl GreyImage {
    /// Wraps samples; `data.len()` must be `width * height`.
    pub fn new(width: usize, height: usize, data: Vec<f32>) -> Self {
        debug_assert_eq!(data.len(), width * height);
        Self {
            width,
            height,
            data,
        }
    }

    /// Sample at integer coordinates, clamped to the border.
    pub fn at(&self, x: isize, y: isize) -> f32 {
        let x = x.clamp(0, self.width as isize - 1) as usize;
        let y = y.clamp(0, self.height as isize - 1) as usize;
        self.data[y * self.width + x]
    }

    /// Bilinear sample at (x, y), clamped to the border.
    pub fn bilinear(&self, x: f64, y: f64) -> f64 {
        let x0 = x.floor();
        let y0 = y.floor();
        let (fx, fy) = (x - x0, y - y0);
        let (x0, y0) = (x0 as isize, y0 as isize);
        let a = f64::from(self.at(x0, y0));
        let b = f64::from(self.at(x0 + 1, y0));
        let c = f64::from(self.at(x0, y0 + 1));
        let d = f64::from(self.at(x0 + 1, y0 + 1));
        a * (1.0 - fx) * (1.0 - fy) + b * fx * (1.0 - fy) + c * (1.0 - fx) * fy + d * fx * fy
    }

    /// Columns [start, end) as a new image.
    pub fn crop_columns(&self, start: usize, end: usize) -> GreyImage {
        let end = end.min(self.width);
        let start = start.min(end);
        let w = end - start;
        let mut data = Vec::with_capacity(w * self.height);
        for y in 0..self.height {
            data.extend_from_slice(&self.data[y * self.width + start..y * self.width + end]);
        }
        GreyImage::new(w, self.height, data)
    }

    /// Separable Gaussian blur with standard deviation `sigma` pixels.
    pub fn gaussian(&self, sigma: f64) -> GreyImage {
        if sigma <= 0.0 {
            return self.clone();
        }
        let r = (3.0 * sigma).ceil() as isize;
        let k: Vec<f32> = (-r..=r)
            .map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp() as f32)
            .collect();
        let s: f32 = k.iter().sum();
        let k: Vec<f32> = k.iter().map(|x| x / s).collect();
        let (w, h) = (self.width as isize, self.height as isize);
        let mut tmp = vec![0f32; self.data.len()];
        for y in 0..h {
            for x in 0..w {
                let mut acc = 0f32;
                for (i, kv) in k.iter().enumerate() {
                    let xx = (x + i as isize - r).clamp(0, w - 1);
                    acc += kv * self.data[(y * w + xx) as usize];
                }
                tmp[(y * w + x) as usize] = acc;
            }
        }
        let mut out = vec![0f32; self.data.len()];
        for y in 0..h {
            for x in 0..w {
                let mut acc = 0f32;
                for (i, kv) in k.iter().enumerate() {
                    let yy = (y + i as isize - r).clamp(0, h - 1);
                    acc += kv * tmp[(yy * w + x) as usize];
                }
                out[(y * w + x) as usize] = acc;
            }
        }
        GreyImage::new(self.width, self.height, out)
    }

    /// Reads an image file (PNG, JPEG; colour is converted to luma).
    pub fn load(path: &std::path::Path) -> Result<GreyImage, super::CalibError> {
        let img = image::open(path).map_err(|e| super::CalibError::Image {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        let g = img.to_luma32f();
        let (w, h) = g.dimensions();
        Ok(GreyImage::new(
            w as usize,
            h as usize,
            g.into_raw().into_iter().map(|v| v * 255.0).collect(),
        ))
    }
}

/// Why a target was not found in an image.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DetectError {
    /// Nothing that looks like the target.
    #[error("no {what} found ({candidates} candidate features)")]
    NotFound {
        /// What was searched for.
        what: String,
        /// Candidate features seen.
        candidates: usize,
    },
    /// A grid of a different size than the target's.
    #[error("found a {found_cols}x{found_rows} grid, expected {cols}x{rows}{hint}")]
    WrongSize {
        /// Columns found.
        found_cols: usize,
        /// Rows found.
        found_rows: usize,
        /// Columns expected.
        cols: usize,
        /// Rows expected.
        rows: usize,
        /// "(partial view)" or "(wrong pattern size?)".
        hint: String,
    },
}

/// A detected target: features in target order (row-major, index = row * cols + col).
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    /// Feature positions, pixels of the image given to the detector.
    pub points: Vec<Point2<f64>>,
    /// Columns of the grid.
    pub cols: usize,
    /// Rows of the grid.
    pub rows: usize,
}
