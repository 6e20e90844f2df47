//! Borrowed greyscale image views (u8, u16, f32; any row and pixel stride) and regions.

use super::ExtractError;

/// A pixel sample type the extractor reads: converts to f32 DN.
pub trait Sample: Copy + Send + Sync + 'static {
    /// The sample as f32 in DN.
    fn to_f32(self) -> f32;

    /// Largest sample of a slice in DN (negative infinity for an empty slice).
    #[inline]
    fn max_of(s: &[Self]) -> f32 {
        s.iter().fold(f32::NEG_INFINITY, |m, v| {
            if v.to_f32() > m {
                v.to_f32()
            } else {
                m
            }
        })
    }
}

/// Integer samples: the maximum is taken in the integer type (vectorises), then converted.
macro_rules! integer_sample {
    ($t:ty) => {
        impl Sample for $t {
            #[inline(always)]
            fn to_f32(self) -> f32 {
                self as f32
            }

            #[inline]
            fn max_of(s: &[Self]) -> f32 {
                if s.is_empty() {
                    return f32::NEG_INFINITY;
                }
                s.iter().fold(0, |m: $t, &v| m.max(v)) as f32
            }
        }
    };
}

integer_sample!(u8);
integer_sample!(u16);

impl Sample for f32 {
    #[inline(always)]
    fn to_f32(self) -> f32 {
        self
    }
}

/// A borrowed greyscale image: `data[y * row_stride + x * pixel_stride]` is pixel (x, y).
///
/// A pixel stride above 1 reads one channel of an interleaved colour image (e.g. the red
/// channel of RGB8 with `pixel_stride = 3` and the slice starting at the red byte).
#[derive(Debug, Clone, Copy)]
pub struct ImageView<'a, T: Sample> {
    data: &'a [T],
    width: usize,
    height: usize,
    row_stride: usize,
    pixel_stride: usize,
}

impl<'a, T: Sample> ImageView<'a, T> {
    /// A view of a single-channel image with `row_stride` samples per row.
    pub fn new(
        data: &'a [T],
        width: usize,
        height: usize,
        row_stride: usize,
    ) -> Result<Self, ExtractError> {
        Self::with_pixel_stride(data, width, height, row_stride, 1)
    }

    /// A view with `pixel_stride` samples between horizontally adjacent pixels.
    pub fn with_pixel_stride(
        data: &'a [T],
        width: usize,
        height: usize,
        row_stride: usize,
        pixel_stride: usize,
    ) -> Result<Self, ExtractError> {
        if width == 0 || height == 0 {
            return Err(ExtractError::EmptyImage { width, height });
        }
        if pixel_stride == 0 || row_stride < (width - 1) * pixel_stride + 1 {
            return Err(ExtractError::BadStride {
                width,
                row_stride,
                pixel_stride,
            });
        }
        let needed = (height - 1) * row_stride + (width - 1) * pixel_stride + 1;
        if data.len() < needed {
            return Err(ExtractError::BufferTooSmall {
                len: data.len(),
                needed,
                width,
                height,
            });
        }
        Ok(Self {
            data,
            width,
            height,
            row_stride,
            pixel_stride,
        })
    }

    /// Width, pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height, pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Pixel (x, y) as f32 DN; x < width, y < height.
    #[inline(always)]
    pub fn get(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.row_stride + x * self.pixel_stride].to_f32()
    }

    /// The pixels as a compact row-major copy (row stride = width, pixel stride 1).
    pub fn to_vec(&self) -> Vec<T> {
        let mut out = Vec::with_capacity(self.width * self.height);
        self.copy_into(&mut out);
        out
    }

    /// As [`ImageView::to_vec`], into `out` (its content replaced, its buffer reused).
    pub fn copy_into(&self, out: &mut Vec<T>) {
        out.clear();
        for y in 0..self.height {
            let start = y * self.row_stride;
            out.extend(
                self.data[start..]
                    .iter()
                    .step_by(self.pixel_stride)
                    .take(self.width)
                    .copied(),
            );
        }
    }

    /// Row `y`, columns x0..x0 + n as a slice, if the pixel stride is 1.
    #[inline(always)]
    pub(crate) fn row_slice(&self, y: usize, x0: usize, n: usize) -> Option<&[T]> {
        if self.pixel_stride != 1 {
            return None;
        }
        let start = y * self.row_stride + x0;
        self.data.get(start..start + n)
    }

    /// One row's samples starting at column x0 (stride `pixel_stride`), `n` pixels.
    #[inline(always)]
    pub(crate) fn row_iter(&self, y: usize, x0: usize, n: usize) -> impl Iterator<Item = f32> + '_ {
        let start = y * self.row_stride + x0 * self.pixel_stride;
        self.data[start..]
            .iter()
            .step_by(self.pixel_stride)
            .take(n)
            .map(|v| v.to_f32())
    }
}

/// The part of the image to search: a rectangle, optionally narrowed by a mask.
#[derive(Debug, Clone, Copy)]
pub struct Region<'m> {
    /// Left column, pixels.
    pub x: usize,
    /// Top row, pixels.
    pub y: usize,
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Optional mask, `width * height` bytes row-major over the rectangle; non-zero = may hold laser.
    pub mask: Option<&'m [u8]>,
}

impl<'m> Region<'m> {
    /// The whole image.
    pub fn full(width: usize, height: usize) -> Self {
        Self {
            x: 0,
            y: 0,
            width,
            height,
            mask: None,
        }
    }

    /// A rectangle without a mask.
    pub fn rect(x: usize, y: usize, width: usize, height: usize) -> Self {
        Self {
            x,
            y,
            width,
            height,
            mask: None,
        }
    }

    /// The same rectangle narrowed by a mask (`width * height` bytes, non-zero = allowed).
    pub fn with_mask(mut self, mask: &'m [u8]) -> Self {
        self.mask = Some(mask);
        self
    }

    /// Checks the region against an image size.
    pub(crate) fn check(&self, width: usize, height: usize) -> Result<(), ExtractError> {
        if self.width == 0
            || self.height == 0
            || self.x + self.width > width
            || self.y + self.height > height
        {
            return Err(ExtractError::RegionOutside {
                x: self.x,
                y: self.y,
                width: self.width,
                height: self.height,
                image_width: width,
                image_height: height,
            });
        }
        if let Some(m) = self.mask {
            if m.len() != self.width * self.height {
                return Err(ExtractError::MaskSize {
                    len: m.len(),
                    expected: self.width * self.height,
                });
            }
        }
        Ok(())
    }
}
