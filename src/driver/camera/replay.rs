//! Replay camera: serves the frames of a capture directory (`crate::capture`) as a camera,
//! as fast as possible, at the recorded timestamps, or at a fixed rate, optionally looping.

use super::pixel::image_to_frame;
use super::{
    ActiveSettings, Camera, CameraConfig, CameraCounters, CameraDescriptor, CameraError, Frame,
    FrameMeta, FramePool, LaserLine, PixelFormat, TriggerMode,
};
use crate::base::FrameImage;
use crate::capture::Capture;
use std::path::Path;
use std::time::{Duration, Instant};

/// Largest frame a replayed capture may declare, pixels (100 Mpx): the frame pool is
/// allocated from the manifest's size, so a corrupt size is refused before allocating.
pub const MAX_REPLAY_FRAME_PX: u64 = 100_000_000;

/// How replayed frames are paced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pacing {
    /// As fast as the consumer asks.
    AsFastAsPossible,
    /// At the recorded host timestamps.
    Recorded,
    /// At a fixed rate, frames per second.
    FixedRate(f64),
}

/// Options of a replay camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReplayOptions {
    /// Pacing.
    pub pacing: Pacing,
    /// Start again from the first frame after the last.
    pub looping: bool,
    /// Decode every frame into memory at open (needed for high rates).
    pub preload: bool,
}

impl Default for ReplayOptions {
    fn default() -> Self {
        ReplayOptions {
            pacing: Pacing::Recorded,
            looping: false,
            preload: false,
        }
    }
}

/// A capture directory served as a camera.
pub struct ReplayCamera {
    id: String,
    capture: Capture,
    options: ReplayOptions,
    preloaded: Vec<FrameImage>,
    format: PixelFormat,
    pool: FramePool,
    buffer_count: usize,
    trigger: TriggerMode,
    pending_triggers: u64,
    started: Option<Instant>,
    index: usize,
    loops: u64,
    counters: CameraCounters,
    _laser: LaserLine,
}

impl ReplayCamera {
    /// Opens a capture directory for replay.
    pub fn open(dir: &Path, options: ReplayOptions) -> Result<ReplayCamera, CameraError> {
        let id = format!("replay:{}", dir.display());
        let capture = Capture::open(dir).map_err(|source| CameraError::Capture {
            id: id.clone(),
            source,
        })?;
        let cam = &capture.manifest.camera;
        let format =
            PixelFormat::from_bit_depth(cam.bit_depth).ok_or_else(|| CameraError::Unsupported {
                id: id.clone(),
                what: format!("camera.bit_depth {} in manifest.json", cam.bit_depth),
                detail: "expected 8, 12 or 16".into(),
            })?;
        let pixels = u64::from(cam.width_px) * u64::from(cam.height_px);
        if cam.width_px == 0 || cam.height_px == 0 || pixels > MAX_REPLAY_FRAME_PX {
            return Err(CameraError::Unsupported {
                id: id.clone(),
                what: format!(
                    "camera.width_px x camera.height_px = {} x {} in manifest.json",
                    cam.width_px, cam.height_px
                ),
                detail: format!("expected 1 to {MAX_REPLAY_FRAME_PX} pixels"),
            });
        }
        if capture.manifest.frames.is_empty() {
            return Err(CameraError::EndOfStream { id });
        }
        let mut preloaded = Vec::new();
        if options.preload {
            for rec in &capture.manifest.frames {
                let img = capture
                    .read_frame(rec)
                    .map_err(|source| CameraError::Capture {
                        id: id.clone(),
                        source,
                    })?;
                preloaded.push(img);
            }
        }
        let buffer_count = CameraConfig::default().buffer_count;
        let len = cam.width_px as usize * cam.height_px as usize * format.bytes_per_pixel();
        Ok(ReplayCamera {
            id,
            pool: FramePool::new(buffer_count, len),
            capture,
            options,
            preloaded,
            format,
            buffer_count,
            trigger: TriggerMode::FreeRun,
            pending_triggers: 0,
            started: None,
            index: 0,
            loops: 0,
            counters: CameraCounters::default(),
            _laser: LaserLine::default(),
        })
    }

    /// The capture being replayed.
    pub fn capture(&self) -> &Capture {
        &self.capture
    }

    fn alloc_pool(&mut self) {
        let cam = &self.capture.manifest.camera;
        let len = cam.width_px as usize * cam.height_px as usize * self.format.bytes_per_pixel();
        self.pool = FramePool::new(self.buffer_count, len);
    }

    /// Seq span of one pass, so looped sequence numbers keep increasing without gaps.
    fn seq_span(&self) -> u64 {
        let f = &self.capture.manifest.frames;
        match (f.first(), f.last()) {
            (Some(a), Some(b)) => b.seq.saturating_sub(a.seq) + 1,
            _ => 1,
        }
    }

    fn due(&self, start: Instant, k: u64) -> Instant {
        let frames = &self.capture.manifest.frames;
        match self.options.pacing {
            Pacing::AsFastAsPossible => Instant::now(),
            Pacing::FixedRate(hz) => start + Duration::from_secs_f64(k as f64 / hz.max(1e-6)),
            Pacing::Recorded => {
                let t0 = frames[0].timestamp_us;
                let span_us = frames
                    .last()
                    .map(|l| l.timestamp_us.saturating_sub(t0))
                    .unwrap_or(0);
                let n = frames.len() as u64;
                // One mean frame interval between the end of a pass and the next start.
                let gap_us = if n > 1 { span_us / (n - 1) } else { 0 };
                let rel = frames[self.index].timestamp_us.saturating_sub(t0)
                    + self.loops * (span_us + gap_us);
                start + Duration::from_micros(rel)
            }
        }
    }
}

impl Camera for ReplayCamera {
    fn id(&self) -> &str {
        &self.id
    }

    fn descriptor(&self) -> CameraDescriptor {
        CameraDescriptor {
            id: self.id.clone(),
            backend: "replay".into(),
            vendor: "threadgauge".into(),
            model: format!("replay of {}", self.capture.manifest.camera.id),
            serial: String::new(),
        }
    }

    fn configure(&mut self, config: &CameraConfig) -> Result<ActiveSettings, CameraError> {
        let unsupported = |what: &str| CameraError::Unsupported {
            id: self.id.clone(),
            what: what.into(),
            detail: "a replayed capture keeps its recorded value".into(),
        };
        if config.exposure_us.is_some() {
            return Err(unsupported("exposure_us"));
        }
        if config.gain_db.is_some() {
            return Err(unsupported("gain_db"));
        }
        if config.roi.is_some() {
            return Err(unsupported("roi"));
        }
        if let TriggerMode::Hardware { .. } = config.trigger {
            return Err(unsupported("hardware trigger"));
        }
        if let Some(hz) = config.frame_rate_hz {
            // The pacing divides by the rate: a non-finite or non-positive one is refused.
            if !(hz.is_finite() && hz > 0.0) {
                return Err(CameraError::Unsupported {
                    id: self.id.clone(),
                    what: format!("frame_rate_hz {hz}"),
                    detail: "expected a finite rate above 0 frames per second".into(),
                });
            }
            self.options.pacing = Pacing::FixedRate(hz);
        }
        if let Some(f) = config.pixel_format {
            self.format = f;
        }
        self.trigger = config.trigger.clone();
        self.buffer_count = config.buffer_count.max(1);
        self.alloc_pool();
        Ok(self.settings())
    }

    fn settings(&self) -> ActiveSettings {
        let cam = &self.capture.manifest.camera;
        ActiveSettings {
            width_px: cam.width_px,
            height_px: cam.height_px,
            pixel_format: self.format,
            exposure_us: cam.exposure_us,
            gain_db: cam.gain_db,
            frame_rate_hz: match self.options.pacing {
                Pacing::FixedRate(hz) => hz,
                _ => 0.0,
            },
        }
    }

    fn attach_laser(&mut self, laser: LaserLine) {
        // Replay reports the recorded laser state; the line is kept only to honour the trait.
        self._laser = laser;
    }

    fn start(&mut self) -> Result<(), CameraError> {
        self.started = Some(Instant::now());
        self.index = 0;
        self.loops = 0;
        self.pending_triggers = 0;
        Ok(())
    }

    fn stop(&mut self) -> Result<(), CameraError> {
        self.started = None;
        Ok(())
    }

    fn software_trigger(&mut self) -> Result<(), CameraError> {
        if self.started.is_none() {
            return Err(CameraError::NotStarted {
                id: self.id.clone(),
            });
        }
        self.pending_triggers += 1;
        Ok(())
    }

    fn next_frame(&mut self, timeout: Duration) -> Result<Frame, CameraError> {
        let start = self.started.ok_or_else(|| CameraError::NotStarted {
            id: self.id.clone(),
        })?;
        let n = self.capture.manifest.frames.len();
        if self.index >= n {
            if !self.options.looping {
                return Err(CameraError::EndOfStream {
                    id: self.id.clone(),
                });
            }
            self.index = 0;
            self.loops += 1;
        }
        let timed_out = || CameraError::Timeout {
            id: self.id.clone(),
            timeout_ms: timeout.as_millis() as u64,
        };
        if self.trigger == TriggerMode::Software {
            if self.pending_triggers == 0 {
                std::thread::sleep(timeout);
                return Err(timed_out());
            }
            self.pending_triggers -= 1;
        } else {
            let k = self.loops * n as u64 + self.index as u64;
            let due = self.due(start, k);
            let now = Instant::now();
            if due > now {
                if due - now > timeout {
                    std::thread::sleep(timeout);
                    return Err(timed_out());
                }
                std::thread::sleep(due - now);
            }
        }
        let i = self.index;
        self.index += 1;
        // Borrowed, not cloned: the per-frame path allocates nothing when preloaded.
        let rec = &self.capture.manifest.frames[i];
        let seq = rec.seq + self.loops * self.seq_span();
        let Some(mut buf) = self.pool.try_take() else {
            self.counters.pool_exhausted += 1;
            return Err(CameraError::PoolExhausted {
                id: self.id.clone(),
                capacity: self.pool.capacity(),
                frames_lost: 1,
            });
        };
        let loaded;
        let img = if self.options.preload {
            &self.preloaded[i]
        } else {
            loaded = self
                .capture
                .read_frame(rec)
                .map_err(|source| CameraError::Capture {
                    id: self.id.clone(),
                    source,
                })?;
            &loaded
        };
        image_to_frame(img, self.format, buf.as_mut_slice()).map_err(|e| CameraError::Device {
            id: self.id.clone(),
            what: format!("frame {}", rec.file),
            detail: e.to_string(),
        })?;
        let cam = &self.capture.manifest.camera;
        let meta = FrameMeta {
            seq,
            device_timestamp_ns: rec.device_timestamp_ns,
            host_timestamp: Instant::now(),
            exposure_us: rec.exposure_us,
            gain_db: cam.gain_db,
            laser: rec.laser,
            width_px: cam.width_px,
            height_px: cam.height_px,
            pixel_format: self.format,
            probe_rotation_deg: rec.probe_rotation_deg,
        };
        self.counters.delivered += 1;
        Ok(Frame::from_pool(meta, buf))
    }

    fn reconnect(&mut self) -> Result<(), CameraError> {
        self.start()
    }

    fn counters(&self) -> CameraCounters {
        self.counters
    }
}
