//! Frame images on disk: 8-bit or 16-bit greyscale PNG.

use super::CaptureError;
use image::{GrayImage, ImageBuffer, Luma};
use std::path::Path;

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

/// Reads a greyscale PNG frame; colour or other formats are refused with the reason.
pub fn read_frame(path: &Path) -> Result<FrameImage, CaptureError> {
    let reader = image::ImageReader::open(path).map_err(|source| CaptureError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let reader = reader
        .with_guessed_format()
        .map_err(|source| CaptureError::Io {
            path: path.to_path_buf(),
            source,
        })?;
    let img = reader.decode().map_err(|e| CaptureError::Frame {
        path: path.to_path_buf(),
        message: format!("not a readable image: {e}"),
    })?;
    match img {
        image::DynamicImage::ImageLuma8(i) => Ok(FrameImage::Mono8(i)),
        image::DynamicImage::ImageLuma16(i) => Ok(FrameImage::Mono16(i)),
        other => Err(CaptureError::Frame {
            path: path.to_path_buf(),
            message: format!(
                "expected an 8- or 16-bit greyscale image, found {:?}",
                other.color()
            ),
        }),
    }
}

/// Writes a frame as PNG.
pub fn write_frame(path: &Path, img: &FrameImage) -> Result<(), CaptureError> {
    let res = match img {
        FrameImage::Mono8(i) => i.save_with_format(path, image::ImageFormat::Png),
        FrameImage::Mono16(i) => i.save_with_format(path, image::ImageFormat::Png),
    };
    res.map_err(|e| CaptureError::Frame {
        path: path.to_path_buf(),
        message: format!("cannot write PNG: {e}"),
    })
}
