//! Frame buffers: a fixed pool allocated once, handed out with frame metadata and returned to the
//! pool (or to the driver's queue) only when the last holder drops the frame.

use super::PixelFormat;
use crate::base::{FrameImage, LaserState};
use crossbeam_channel::{Receiver, Sender};
use std::time::Instant;

/// Metadata of one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameMeta {
    /// Sequence number (the device's frame id where it has one; gaps mean lost frames).
    pub seq: u64,
    /// Device timestamp, nanoseconds, where the camera gives one.
    pub device_timestamp_ns: Option<u64>,
    /// Host monotonic time the frame was received.
    pub host_timestamp: Instant,
    /// Exposure time, microseconds.
    pub exposure_us: f64,
    /// Gain, dB.
    pub gain_db: f64,
    /// Laser state during the exposure.
    pub laser: LaserState,
    /// Width, pixels.
    pub width_px: u32,
    /// Height, pixels.
    pub height_px: u32,
    /// Pixel format of the data.
    pub pixel_format: PixelFormat,
    /// Probe rotation about its axis, degrees, where known (replayed or simulated).
    pub probe_rotation_deg: Option<f64>,
}

impl FrameMeta {
    /// Bytes of pixel data this frame holds.
    pub fn data_len(&self) -> usize {
        self.width_px as usize * self.height_px as usize * self.pixel_format.bytes_per_pixel()
    }
}

/// Backing store of a pool buffer: 16-bit words, so Mono12/Mono16 pixels can be borrowed as
/// `&[u16]` without a copy (and bytes as `&[u8]`).
type Backing = Box<[u16]>;

/// A fixed set of equally sized buffers, allocated once.
#[derive(Debug, Clone)]
pub struct FramePool {
    free_tx: Sender<Backing>,
    free_rx: Receiver<Backing>,
    capacity: usize,
    buffer_len: usize,
}

impl FramePool {
    /// Allocates `capacity` buffers of `buffer_len` bytes each.
    pub fn new(capacity: usize, buffer_len: usize) -> FramePool {
        let capacity = capacity.max(1);
        let (free_tx, free_rx) = crossbeam_channel::bounded(capacity);
        for _ in 0..capacity {
            // The channel holds exactly `capacity` entries, so this cannot fail.
            let _ = free_tx.try_send(vec![0u16; buffer_len.div_ceil(2)].into_boxed_slice());
        }
        FramePool {
            free_tx,
            free_rx,
            capacity,
            buffer_len,
        }
    }

    /// Number of buffers in the pool.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Size of each buffer, bytes.
    pub fn buffer_len(&self) -> usize {
        self.buffer_len
    }

    /// Buffers currently free (not held by any frame).
    pub fn free(&self) -> usize {
        self.free_rx.len()
    }

    /// Takes a free buffer, or `None` when every buffer is held downstream.
    pub fn try_take(&self) -> Option<PoolBuffer> {
        self.free_rx.try_recv().ok().map(|data| PoolBuffer {
            data: Some(data),
            len: self.buffer_len,
            home: self.free_tx.clone(),
        })
    }
}

/// A buffer taken from a [`FramePool`]; goes back to it on drop.
#[derive(Debug)]
pub struct PoolBuffer {
    data: Option<Backing>,
    len: usize,
    home: Sender<Backing>,
}

impl PoolBuffer {
    /// The whole buffer.
    pub fn as_slice(&self) -> &[u8] {
        let words = self.data.as_deref().unwrap_or(&[]);
        let bytes: &[u8] = bytemuck::cast_slice(words);
        &bytes[..self.len.min(bytes.len())]
    }

    /// The whole buffer, writable.
    pub fn as_mut_slice(&mut self) -> &mut [u8] {
        let len = self.len;
        let words = self.data.as_deref_mut().unwrap_or(&mut []);
        let bytes: &mut [u8] = bytemuck::cast_slice_mut(words);
        let n = len.min(bytes.len());
        &mut bytes[..n]
    }

    /// The buffer as 16-bit words (an odd byte length leaves the last word half used).
    pub fn as_words(&self) -> &[u16] {
        self.data.as_deref().unwrap_or(&[])
    }
}

impl Drop for PoolBuffer {
    fn drop(&mut self) {
        if let Some(d) = self.data.take() {
            // If the pool is gone (camera reconfigured or closed) the buffer is simply freed.
            let _ = self.home.try_send(d);
        }
    }
}

/// A frame's pixels borrowed in their sample type.
#[derive(Debug, Clone, Copy)]
pub enum Pixels<'a> {
    /// 8-bit samples.
    Mono8(&'a [u8]),
    /// 16-bit samples (Mono12 in the low 12 bits, Mono16), host byte order.
    Mono16(&'a [u16]),
}

/// Where a frame's pixels live.
pub(crate) enum Storage {
    /// A buffer of a [`FramePool`].
    Pool(PoolBuffer),
    /// A libaravis stream buffer, pushed back to its stream on drop.
    #[cfg(feature = "genicam")]
    Aravis(super::genicam::HeldBuffer),
}

/// One frame: pixels in a pooled buffer plus metadata. Not `Clone`: the buffer goes back to its
/// pool or driver queue exactly when this value is dropped.
pub struct Frame {
    meta: FrameMeta,
    storage: Storage,
}

impl std::fmt::Debug for Frame {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Frame").field("meta", &self.meta).finish()
    }
}

impl Frame {
    /// Wraps a pool buffer holding `meta.data_len()` bytes of pixels.
    pub fn from_pool(meta: FrameMeta, buffer: PoolBuffer) -> Frame {
        Frame {
            meta,
            storage: Storage::Pool(buffer),
        }
    }

    #[cfg(feature = "genicam")]
    pub(crate) fn from_storage(meta: FrameMeta, storage: Storage) -> Frame {
        Frame { meta, storage }
    }

    /// Sets the laser state of the exposure (as the frame path matched it to its trigger).
    pub fn set_laser(&mut self, laser: LaserState) {
        self.meta.laser = laser;
    }

    /// The frame's metadata.
    pub fn meta(&self) -> &FrameMeta {
        &self.meta
    }

    /// Pixel bytes, row-major, little-endian 16-bit words for Mono12/Mono16.
    pub fn bytes(&self) -> &[u8] {
        let all = match &self.storage {
            Storage::Pool(b) => b.as_slice(),
            #[cfg(feature = "genicam")]
            Storage::Aravis(b) => b.as_slice(),
        };
        &all[..self.meta.data_len().min(all.len())]
    }

    /// The pixels borrowed without a copy: bytes for Mono8, 16-bit words for Mono12/Mono16.
    /// `None` when 16-bit data cannot be viewed in place (a driver buffer that is not 2-byte
    /// aligned, or a big-endian host); [`Frame::to_frame_image`] still works then.
    pub fn pixels(&self) -> Option<Pixels<'_>> {
        let n = self.meta.width_px as usize * self.meta.height_px as usize;
        match self.meta.pixel_format {
            PixelFormat::Mono8 => self.bytes().get(..n).map(Pixels::Mono8),
            _ => {
                if cfg!(target_endian = "big") {
                    return None;
                }
                let words: &[u16] = match &self.storage {
                    Storage::Pool(b) => b.as_words(),
                    #[cfg(feature = "genicam")]
                    Storage::Aravis(b) => {
                        let bytes = b.as_slice();
                        bytemuck::try_cast_slice(&bytes[..bytes.len() & !1]).ok()?
                    }
                };
                words.get(..n).map(Pixels::Mono16)
            }
        }
    }

    /// Pixel value at column `u`, row `v` (DN of the frame's bit depth).
    pub fn pixel(&self, u: u32, v: u32) -> u16 {
        let i = v as usize * self.meta.width_px as usize + u as usize;
        let b = self.bytes();
        match self.meta.pixel_format {
            PixelFormat::Mono8 => b.get(i).copied().unwrap_or(0) as u16,
            _ => match b.get(2 * i..2 * i + 2) {
                Some(w) => u16::from_le_bytes([w[0], w[1]]),
                None => 0,
            },
        }
    }

    /// Copies the pixels out as a capture image (allocates; for writers and slow paths).
    pub fn to_frame_image(&self) -> FrameImage {
        let (w, h) = (self.meta.width_px, self.meta.height_px);
        match self.meta.pixel_format {
            PixelFormat::Mono8 => FrameImage::Mono8(
                image::GrayImage::from_raw(w, h, self.bytes().to_vec())
                    .unwrap_or_else(|| image::GrayImage::new(w, h)),
            ),
            _ => {
                let px: Vec<u16> = self
                    .bytes()
                    .chunks_exact(2)
                    .map(|c| u16::from_le_bytes([c[0], c[1]]))
                    .collect();
                FrameImage::Mono16(
                    image::ImageBuffer::from_raw(w, h, px)
                        .unwrap_or_else(|| image::ImageBuffer::new(w, h)),
                )
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn meta(seq: u64) -> FrameMeta {
        FrameMeta {
            seq,
            device_timestamp_ns: None,
            host_timestamp: Instant::now(),
            exposure_us: 100.0,
            gain_db: 0.0,
            laser: LaserState::On,
            width_px: 4,
            height_px: 2,
            pixel_format: PixelFormat::Mono16,
            probe_rotation_deg: None,
        }
    }

    #[test]
    fn buffer_returns_only_when_frame_dropped() {
        let pool = FramePool::new(2, 16);
        let mut a = pool.try_take().unwrap();
        a.as_mut_slice()[0] = 7;
        a.as_mut_slice()[2] = 0x34;
        a.as_mut_slice()[3] = 0x12;
        let fa = Frame::from_pool(meta(0), a);
        let fb = Frame::from_pool(meta(1), pool.try_take().unwrap());
        assert_eq!(pool.free(), 0);
        assert!(pool.try_take().is_none(), "pool must be exhausted");
        assert_eq!(fa.pixel(0, 0), 7);
        assert_eq!(fa.pixel(1, 0), 0x1234);
        let moved = std::thread::spawn(move || fa.pixel(1, 0)).join().unwrap();
        assert_eq!(moved, 0x1234);
        assert_eq!(pool.free(), 1, "dropping the frame returns its buffer");
        drop(fb);
        assert_eq!(pool.free(), 2);
    }

    #[test]
    fn frame_image_keeps_pixels() {
        let pool = FramePool::new(1, 16);
        let mut b = pool.try_take().unwrap();
        for (i, x) in b.as_mut_slice().iter_mut().enumerate() {
            *x = i as u8;
        }
        let f = Frame::from_pool(meta(3), b);
        match f.to_frame_image() {
            FrameImage::Mono16(img) => {
                assert_eq!(img.get_pixel(1, 0)[0], u16::from_le_bytes([2, 3]));
                assert_eq!(img.get_pixel(3, 1)[0], u16::from_le_bytes([14, 15]));
            }
            other => panic!("expected Mono16, got {other:?}"),
        }
    }
}
