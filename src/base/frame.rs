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

/// Pixel formats the cameras deliver (Mono12 sits in the low bits of 16-bit little-endian words).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum PixelFormat {
    /// 8 bits per pixel.
    Mono8,
    /// 12 significant bits in 16-bit words.
    Mono12,
    /// 16 bits per pixel.
    Mono16,
}

impl PixelFormat {
    /// Bytes per pixel in a frame buffer.
    pub fn bytes_per_pixel(self) -> usize {
        match self {
            PixelFormat::Mono8 => 1,
            PixelFormat::Mono12 | PixelFormat::Mono16 => 2,
        }
    }

    /// Significant bits per pixel.
    pub fn bit_depth(self) -> u8 {
        match self {
            PixelFormat::Mono8 => 8,
            PixelFormat::Mono12 => 12,
            PixelFormat::Mono16 => 16,
        }
    }

    /// The format for a significant bit depth (8, 12 or 16).
    pub fn from_bit_depth(bits: u8) -> Option<PixelFormat> {
        match bits {
            8 => Some(PixelFormat::Mono8),
            12 => Some(PixelFormat::Mono12),
            16 => Some(PixelFormat::Mono16),
            _ => None,
        }
    }

    /// SFNC name (`Mono8`, `Mono12`, `Mono16`).
    pub fn sfnc_name(self) -> &'static str {
        match self {
            PixelFormat::Mono8 => "Mono8",
            PixelFormat::Mono12 => "Mono12",
            PixelFormat::Mono16 => "Mono16",
        }
    }
}
