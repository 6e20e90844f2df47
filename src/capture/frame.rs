//! Frame images on disk: 8-bit or 16-bit greyscale PNG.

use super::CaptureError;
use crate::base::FrameImage;
use std::path::Path;

/// The largest frame side a capture may hold, pixels.
pub const MAX_FRAME_SIDE_PX: u32 = 16_384;
/// The most a frame's decoding may allocate, bytes (a 100 Mpx 16-bit frame is 200 MB).
pub const MAX_FRAME_ALLOC_BYTES: u64 = 256 << 20;

/// Reads a greyscale PNG frame; colour or other formats are refused with the reason, and so is
/// a file declaring a frame larger than [`MAX_FRAME_SIDE_PX`] or [`MAX_FRAME_ALLOC_BYTES`]
/// (before anything is allocated for it).
pub fn read_frame(path: &Path) -> Result<FrameImage, CaptureError> {
    let reader = image::ImageReader::open(path).map_err(|source| CaptureError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut reader = reader
        .with_guessed_format()
        .map_err(|source| CaptureError::Io {
            path: path.to_path_buf(),
            source,
        })?;
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(MAX_FRAME_SIDE_PX);
    limits.max_image_height = Some(MAX_FRAME_SIDE_PX);
    limits.max_alloc = Some(MAX_FRAME_ALLOC_BYTES);
    reader.limits(limits);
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

/// Encodes a frame as PNG into `out` (cleared first): fast compression, `Sub` filter (the
/// quickest of the filtered encodings on twin frames: docs/capture-format.md).
pub fn encode_png(img: &FrameImage, out: &mut Vec<u8>) -> Result<(), image::ImageError> {
    use image::codecs::png::{CompressionType, FilterType};
    encode_png_as(img, out, CompressionType::Fast, FilterType::Sub)
}

/// Encodes a frame as an uncompressed PNG (stored deflate blocks, no filter) into `out`
/// (cleared first): about 20x quicker than [`encode_png`], twice the bytes of a twin frame.
pub fn encode_png_stored(img: &FrameImage, out: &mut Vec<u8>) -> Result<(), image::ImageError> {
    use image::codecs::png::{CompressionType, FilterType};
    encode_png_as(
        img,
        out,
        CompressionType::Uncompressed,
        FilterType::NoFilter,
    )
}

fn encode_png_as(
    img: &FrameImage,
    out: &mut Vec<u8>,
    compression: image::codecs::png::CompressionType,
    filter: image::codecs::png::FilterType,
) -> Result<(), image::ImageError> {
    use image::codecs::png::PngEncoder;
    use image::ImageEncoder;
    out.clear();
    let enc = PngEncoder::new_with_quality(&mut *out, compression, filter);
    match img {
        FrameImage::Mono8(i) => enc.write_image(
            i.as_raw(),
            i.width(),
            i.height(),
            image::ExtendedColorType::L8,
        ),
        FrameImage::Mono16(i) => enc.write_image(
            bytemuck::cast_slice(i.as_raw()),
            i.width(),
            i.height(),
            image::ExtendedColorType::L16,
        ),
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
