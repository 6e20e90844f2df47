//! What a frame is: its pixels (8- or 16-bit greyscale), the laser state it was exposed under,
//! and which virtual camera looks through which sensor half.

use image::{GrayImage, ImageBuffer, Luma};
use serde::{Deserialize, Serialize};

/// A greyscale frame, 8-bit or 16-bit (12-bit data is stored in the low bits of 16).
#[derive(Debug, Clone, PartialEq)]
pub enum FrameImage {
    /// 8 bits per pixel.
    Mono8(GrayImage),
    /// 16 bits per pixel.
    Mono16(ImageBuffer<Luma<u16>, Vec<u16>>),
}

impl FrameImage {
    /// Width in pixels.
    pub fn width(&self) -> u32 {
        match self {
            FrameImage::Mono8(i) => i.width(),
            FrameImage::Mono16(i) => i.width(),
        }
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        match self {
            FrameImage::Mono8(i) => i.height(),
            FrameImage::Mono16(i) => i.height(),
        }
    }

    /// True for 16-bit storage.
    pub fn is_16bit(&self) -> bool {
        matches!(self, FrameImage::Mono16(_))
    }

    /// Pixels as f32 in row-major order (in DN of the stored depth).
    pub fn to_f32(&self) -> Vec<f32> {
        match self {
            FrameImage::Mono8(i) => i.as_raw().iter().map(|&v| v as f32).collect(),
            FrameImage::Mono16(i) => i.as_raw().iter().map(|&v| v as f32).collect(),
        }
    }
}

/// Laser state at exposure time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LaserState {
    /// Laser on during the exposure.
    On,
    /// Laser off during the exposure.
    Off,
    /// Not known (no controller).
    Unknown,
}

/// Which virtual camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum View {
    /// The paper's left virtual camera O_l.
    Left,
    /// The paper's right virtual camera O_r.
    Right,
}
