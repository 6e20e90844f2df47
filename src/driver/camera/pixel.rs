//! Pixel mapping from driver layouts (V4L2 GREY / Y16 / YUYV with row stride, capture images)
//! into the frame buffer layout: row-major, no padding, u8 or little-endian u16 words.

use super::PixelFormat;
use crate::base::FrameImage;

/// Source layouts the drivers hand us.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SourceLayout {
    /// 8-bit grey (V4L2 `GREY`).
    Grey,
    /// 16-bit little-endian grey (V4L2 `Y16 `).
    Y16,
    /// Packed YUV 4:2:2, `Y0 U Y1 V` (V4L2 `YUYV`); only luma is kept.
    Yuyv,
}

impl SourceLayout {
    /// Bytes per pixel in the source.
    pub fn bytes_per_pixel(self) -> usize {
        match self {
            SourceLayout::Grey => 1,
            SourceLayout::Y16 | SourceLayout::Yuyv => 2,
        }
    }

    /// The frame pixel format this layout maps to.
    pub fn frame_format(self) -> PixelFormat {
        match self {
            SourceLayout::Grey | SourceLayout::Yuyv => PixelFormat::Mono8,
            SourceLayout::Y16 => PixelFormat::Mono16,
        }
    }

    /// From a V4L2 FourCC (`GREY`, `Y16 `, `YUYV`).
    pub fn from_fourcc(fourcc: &[u8; 4]) -> Option<SourceLayout> {
        match fourcc {
            b"GREY" => Some(SourceLayout::Grey),
            b"Y16 " => Some(SourceLayout::Y16),
            b"YUYV" => Some(SourceLayout::Yuyv),
            _ => None,
        }
    }
}

/// Why a mapping could not be done.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PixelError {
    /// The source holds fewer bytes than width, height and stride need.
    #[error(
        "source has {got} bytes, {layout:?} {width}x{height} with stride {stride} needs {need}"
    )]
    ShortSource {
        /// Layout.
        layout: SourceLayout,
        /// Width, pixels.
        width: u32,
        /// Height, pixels.
        height: u32,
        /// Row stride, bytes.
        stride: usize,
        /// Bytes needed.
        need: usize,
        /// Bytes present.
        got: usize,
    },
    /// The destination is too small.
    #[error("destination has {got} bytes, needs {need}")]
    ShortDestination {
        /// Bytes needed.
        need: usize,
        /// Bytes present.
        got: usize,
    },
    /// The row stride is smaller than a row.
    #[error("stride {stride} bytes is less than a row of {row} bytes")]
    BadStride {
        /// Given stride.
        stride: usize,
        /// Bytes of one row.
        row: usize,
    },
}

/// Maps a driver image into `dst` (row-major, no padding); returns the bytes written.
/// `stride` is the source's bytes per line (V4L2 `bytesperline`; 0 means tightly packed).
pub fn map_to_frame(
    layout: SourceLayout,
    src: &[u8],
    width: u32,
    height: u32,
    stride: usize,
    dst: &mut [u8],
) -> Result<usize, PixelError> {
    let row = width as usize * layout.bytes_per_pixel();
    let stride = if stride == 0 { row } else { stride };
    if stride < row {
        return Err(PixelError::BadStride { stride, row });
    }
    let h = height as usize;
    let need = if h == 0 { 0 } else { stride * (h - 1) + row };
    if src.len() < need {
        return Err(PixelError::ShortSource {
            layout,
            width,
            height,
            stride,
            need,
            got: src.len(),
        });
    }
    let out_row = width as usize * layout.frame_format().bytes_per_pixel();
    let out_len = out_row * h;
    if dst.len() < out_len {
        return Err(PixelError::ShortDestination {
            need: out_len,
            got: dst.len(),
        });
    }
    for y in 0..h {
        let s = &src[y * stride..y * stride + row];
        let d = &mut dst[y * out_row..(y + 1) * out_row];
        match layout {
            // GREY and Y16 (already little-endian) copy straight through.
            SourceLayout::Grey | SourceLayout::Y16 => d.copy_from_slice(s),
            SourceLayout::Yuyv => {
                for (o, pair) in d.iter_mut().zip(s.chunks_exact(2)) {
                    *o = pair[0];
                }
            }
        }
    }
    Ok(out_len)
}

/// Writes a capture image into `dst` as `format` (8-bit images widen, 16-bit narrow by shift);
/// returns the bytes written.
pub fn image_to_frame(
    img: &FrameImage,
    format: PixelFormat,
    dst: &mut [u8],
) -> Result<usize, PixelError> {
    let n = img.width() as usize * img.height() as usize;
    let need = n * format.bytes_per_pixel();
    if dst.len() < need {
        return Err(PixelError::ShortDestination {
            need,
            got: dst.len(),
        });
    }
    match (img, format) {
        (FrameImage::Mono8(i), PixelFormat::Mono8) => dst[..n].copy_from_slice(i.as_raw()),
        (FrameImage::Mono8(i), f) => {
            let shift = f.bit_depth() - 8;
            for (d, &v) in dst.chunks_exact_mut(2).zip(i.as_raw()) {
                d.copy_from_slice(&((v as u16) << shift).to_le_bytes());
            }
        }
        (FrameImage::Mono16(i), PixelFormat::Mono8) => {
            for (d, &v) in dst.iter_mut().zip(i.as_raw()) {
                *d = (v >> 8) as u8;
            }
        }
        (FrameImage::Mono16(i), _) => {
            for (d, &v) in dst.chunks_exact_mut(2).zip(i.as_raw()) {
                d.copy_from_slice(&v.to_le_bytes());
            }
        }
    }
    Ok(need)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yuyv_keeps_luma_and_skips_stride_padding() {
        // 2x2 image, stride 6 bytes (2 bytes padding per row).
        let src = [10, 200, 11, 201, 0xEE, 0xEE, 12, 202, 13, 203];
        let mut dst = [0u8; 4];
        let n = map_to_frame(SourceLayout::Yuyv, &src, 2, 2, 6, &mut dst).unwrap();
        assert_eq!(n, 4);
        assert_eq!(dst, [10, 11, 12, 13]);
    }

    #[test]
    fn grey_and_y16_copy_rows() {
        let src = [1, 2, 3, 9, 4, 5, 6];
        let mut dst = [0u8; 6];
        map_to_frame(SourceLayout::Grey, &src, 3, 2, 4, &mut dst).unwrap();
        assert_eq!(dst, [1, 2, 3, 4, 5, 6]);
        let src16 = [0x34, 0x12, 0xff, 0x0f];
        let mut d16 = [0u8; 4];
        map_to_frame(SourceLayout::Y16, &src16, 2, 1, 0, &mut d16).unwrap();
        assert_eq!(u16::from_le_bytes([d16[0], d16[1]]), 0x1234);
        assert_eq!(u16::from_le_bytes([d16[2], d16[3]]), 0x0fff);
    }

    #[test]
    fn short_buffers_are_refused() {
        let mut dst = [0u8; 4];
        assert!(matches!(
            map_to_frame(SourceLayout::Yuyv, &[0; 7], 2, 2, 0, &mut dst),
            Err(PixelError::ShortSource {
                need: 8,
                got: 7,
                ..
            })
        ));
        assert!(matches!(
            map_to_frame(SourceLayout::Grey, &[0; 8], 4, 2, 2, &mut dst),
            Err(PixelError::BadStride { .. })
        ));
        let mut small = [0u8; 3];
        assert!(matches!(
            map_to_frame(SourceLayout::Grey, &[0; 4], 2, 2, 0, &mut small),
            Err(PixelError::ShortDestination { .. })
        ));
    }

    #[test]
    fn fourcc_mapping() {
        assert_eq!(SourceLayout::from_fourcc(b"GREY"), Some(SourceLayout::Grey));
        assert_eq!(SourceLayout::from_fourcc(b"Y16 "), Some(SourceLayout::Y16));
        assert_eq!(SourceLayout::from_fourcc(b"YUYV"), Some(SourceLayout::Yuyv));
        assert_eq!(SourceLayout::from_fourcc(b"MJPG"), None);
        assert_eq!(SourceLayout::Yuyv.frame_format(), PixelFormat::Mono8);
    }

    #[test]
    fn capture_images_widen_and_narrow() {
        let img8 = FrameImage::Mono8(image::GrayImage::from_raw(2, 1, vec![1, 255]).unwrap());
        let mut d = [0u8; 4];
        image_to_frame(&img8, PixelFormat::Mono12, &mut d).unwrap();
        assert_eq!(u16::from_le_bytes([d[2], d[3]]), 255 << 4);
        let img16 =
            FrameImage::Mono16(image::ImageBuffer::from_raw(2, 1, vec![0x1200, 0xff00]).unwrap());
        let mut d8 = [0u8; 2];
        image_to_frame(&img16, PixelFormat::Mono8, &mut d8).unwrap();
        assert_eq!(d8, [0x12, 0xff]);
    }
}
