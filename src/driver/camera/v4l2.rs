//! V4L2 cameras (`v4l` crate): mmap streaming, GREY / Y16 / YUYV mapped to grey frames through
//! [`super::pixel`], exposure and gain controls. Not yet run against a real device (README).

use super::pixel::{map_to_frame, SourceLayout};
use super::{
    ActiveSettings, Camera, CameraConfig, CameraCounters, CameraDescriptor, CameraError, Frame,
    FrameMeta, FramePool, LaserLine, PixelFormat, TriggerMode,
};
use std::time::{Duration, Instant};
use v4l::buffer::Type;
use v4l::io::traits::CaptureStream;
use v4l::video::Capture;
use v4l::{Device, FourCC};

/// V4L2 control id of the absolute exposure (units of 100 µs).
const CID_EXPOSURE_ABSOLUTE: u32 = 0x009a_0902;
/// V4L2 control id of auto exposure (1 = manual).
const CID_EXPOSURE_AUTO: u32 = 0x009a_0901;
/// V4L2 control id of gain (driver units; treated as 0.1 dB steps where unknown).
const CID_GAIN: u32 = 0x0098_0913;

/// Every `/dev/video*` node the kernel lists.
pub fn device_paths() -> Vec<String> {
    let mut v: Vec<String> = v4l::context::enum_devices()
        .iter()
        .map(|n| n.path().display().to_string())
        .collect();
    v.sort();
    v
}

/// Every V4L2 capture device.
pub fn enumerate() -> Vec<CameraDescriptor> {
    v4l::context::enum_devices()
        .iter()
        .map(|n| {
            let path = n.path().display().to_string();
            let caps = Device::with_path(n.path())
                .and_then(|d| d.query_caps())
                .ok();
            CameraDescriptor {
                id: format!("v4l2:{path}"),
                backend: "v4l2".into(),
                vendor: caps.as_ref().map(|c| c.driver.clone()).unwrap_or_default(),
                model: caps
                    .as_ref()
                    .map(|c| c.card.clone())
                    .or_else(|| n.name())
                    .unwrap_or_default(),
                serial: caps.map(|c| c.bus).unwrap_or_default(),
            }
        })
        .collect()
}

/// A V4L2 capture device.
pub struct V4l2Camera {
    id: String,
    device: Device,
    stream: Option<v4l::io::mmap::Stream<'static>>,
    layout: SourceLayout,
    width: u32,
    height: u32,
    stride: usize,
    config: CameraConfig,
    exposure_us: f64,
    gain_db: f64,
    pool: FramePool,
    laser: LaserLine,
    counters: CameraCounters,
    descriptor: CameraDescriptor,
}

fn io_err(id: &str, what: &str, e: std::io::Error) -> CameraError {
    CameraError::Device {
        id: id.to_string(),
        what: what.to_string(),
        detail: e.to_string(),
    }
}

impl V4l2Camera {
    /// Opens a device node; a missing one fails naming the `/dev/video*` nodes found (or none).
    pub fn open(path: &str) -> Result<V4l2Camera, CameraError> {
        let id = format!("v4l2:{path}");
        let device = Device::with_path(path).map_err(|_| CameraError::NotFound {
            id: id.clone(),
            available: device_paths()
                .into_iter()
                .map(|p| format!("v4l2:{p}"))
                .collect(),
        })?;
        let fmt = device
            .format()
            .map_err(|e| io_err(&id, "VIDIOC_G_FMT", e))?;
        let layout = SourceLayout::from_fourcc(&fmt.fourcc.repr).ok_or_else(|| {
            CameraError::Unsupported {
                id: id.clone(),
                what: format!("pixel format {}", fmt.fourcc),
                detail: "expected GREY, Y16 or YUYV".into(),
            }
        })?;
        let descriptor = enumerate()
            .into_iter()
            .find(|d| d.id == id)
            .unwrap_or(CameraDescriptor {
                id: id.clone(),
                backend: "v4l2".into(),
                vendor: String::new(),
                model: String::new(),
                serial: String::new(),
            });
        let config = CameraConfig::default();
        let pool = FramePool::new(
            config.buffer_count,
            fmt.width as usize * fmt.height as usize * layout.frame_format().bytes_per_pixel(),
        );
        Ok(V4l2Camera {
            id,
            device,
            stream: None,
            layout,
            width: fmt.width,
            height: fmt.height,
            stride: fmt.stride as usize,
            config,
            exposure_us: 0.0,
            gain_db: 0.0,
            pool,
            laser: LaserLine::default(),
            counters: CameraCounters::default(),
            descriptor,
        })
    }

    fn set_control(&self, id: u32, value: i64, what: &str) -> Result<(), CameraError> {
        self.device
            .set_control(v4l::control::Control {
                id,
                value: v4l::control::Value::Integer(value),
            })
            .map_err(|e| io_err(&self.id, what, e))
    }
}

impl Camera for V4l2Camera {
    fn id(&self) -> &str {
        &self.id
    }

    fn descriptor(&self) -> CameraDescriptor {
        self.descriptor.clone()
    }

    fn configure(&mut self, config: &CameraConfig) -> Result<ActiveSettings, CameraError> {
        if config.trigger != TriggerMode::FreeRun {
            return Err(CameraError::Unsupported {
                id: self.id.clone(),
                what: "trigger modes".into(),
                detail: "V4L2 offers free-run only".into(),
            });
        }
        let mut fmt = self
            .device
            .format()
            .map_err(|e| io_err(&self.id, "VIDIOC_G_FMT", e))?;
        if let Some(roi) = config.roi {
            fmt.width = roi.width_px;
            fmt.height = roi.height_px;
        }
        if let Some(pf) = config.pixel_format {
            fmt.fourcc = FourCC::new(match pf {
                PixelFormat::Mono8 => b"GREY",
                _ => b"Y16 ",
            });
        }
        let fmt = self
            .device
            .set_format(&fmt)
            .map_err(|e| io_err(&self.id, "VIDIOC_S_FMT", e))?;
        self.layout = SourceLayout::from_fourcc(&fmt.fourcc.repr).ok_or_else(|| {
            CameraError::Unsupported {
                id: self.id.clone(),
                what: format!("pixel format {}", fmt.fourcc),
                detail: "the driver chose a format other than GREY, Y16 or YUYV".into(),
            }
        })?;
        self.width = fmt.width;
        self.height = fmt.height;
        self.stride = fmt.stride as usize;
        if let Some(us) = config.exposure_us {
            self.set_control(CID_EXPOSURE_AUTO, 1, "exposure_auto=manual")?;
            self.set_control(
                CID_EXPOSURE_ABSOLUTE,
                (us / 100.0).round() as i64,
                "exposure_absolute",
            )?;
            self.exposure_us = us;
        }
        if let Some(db) = config.gain_db {
            self.set_control(CID_GAIN, (db * 10.0).round() as i64, "gain")?;
            self.gain_db = db;
        }
        if let Some(hz) = config.frame_rate_hz {
            let params = v4l::video::capture::Parameters::with_fps(hz.round().max(1.0) as u32);
            self.device
                .set_params(&params)
                .map_err(|e| io_err(&self.id, "VIDIOC_S_PARM", e))?;
        }
        self.config = config.clone();
        self.pool = FramePool::new(
            config.buffer_count,
            self.width as usize
                * self.height as usize
                * self.layout.frame_format().bytes_per_pixel(),
        );
        Ok(self.settings())
    }

    fn settings(&self) -> ActiveSettings {
        ActiveSettings {
            width_px: self.width,
            height_px: self.height,
            pixel_format: self.layout.frame_format(),
            exposure_us: self.exposure_us,
            gain_db: self.gain_db,
            frame_rate_hz: self.config.frame_rate_hz.unwrap_or(0.0),
        }
    }

    fn attach_laser(&mut self, laser: LaserLine) {
        self.laser = laser;
    }

    fn start(&mut self) -> Result<(), CameraError> {
        let stream = v4l::io::mmap::Stream::with_buffers(
            &self.device,
            Type::VideoCapture,
            self.config.buffer_count.clamp(2, 32) as u32,
        )
        .map_err(|e| io_err(&self.id, "VIDIOC_REQBUFS (mmap)", e))?;
        self.stream = Some(stream);
        Ok(())
    }

    fn stop(&mut self) -> Result<(), CameraError> {
        self.stream = None;
        Ok(())
    }

    fn software_trigger(&mut self) -> Result<(), CameraError> {
        Err(CameraError::Unsupported {
            id: self.id.clone(),
            what: "software trigger".into(),
            detail: "V4L2 offers free-run only".into(),
        })
    }

    fn next_frame(&mut self, timeout: Duration) -> Result<Frame, CameraError> {
        let id = self.id.clone();
        let stream = self
            .stream
            .as_mut()
            .ok_or_else(|| CameraError::NotStarted { id: id.clone() })?;
        stream.set_timeout(timeout);
        let (data, meta) = match stream.next() {
            Ok(x) => x,
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {
                return Err(CameraError::Timeout {
                    id,
                    timeout_ms: timeout.as_millis() as u64,
                })
            }
            Err(e) if e.raw_os_error() == Some(libc::ENODEV) => {
                self.counters.device_lost += 1;
                return Err(CameraError::DeviceLost {
                    id,
                    detail: e.to_string(),
                });
            }
            Err(e) => return Err(io_err(&id, "VIDIOC_DQBUF", e)),
        };
        let host_timestamp = Instant::now();
        let Some(mut buf) = self.pool.try_take() else {
            self.counters.pool_exhausted += 1;
            return Err(CameraError::PoolExhausted {
                id,
                capacity: self.pool.capacity(),
                frames_lost: 1,
            });
        };
        let used = (meta.bytesused as usize).min(data.len());
        if let Err(e) = map_to_frame(
            self.layout,
            &data[..used],
            self.width,
            self.height,
            self.stride,
            buf.as_mut_slice(),
        ) {
            self.counters.size_mismatch += 1;
            return Err(CameraError::Incomplete {
                id,
                frame_id: meta.sequence as u64,
                status: e.to_string(),
            });
        }
        let ts = meta.timestamp;
        let fm = FrameMeta {
            seq: meta.sequence as u64,
            device_timestamp_ns: Some(ts.sec as u64 * 1_000_000_000 + ts.usec as u64 * 1000),
            host_timestamp,
            exposure_us: self.exposure_us,
            gain_db: self.gain_db,
            laser: self.laser.get(),
            width_px: self.width,
            height_px: self.height,
            pixel_format: self.layout.frame_format(),
            probe_rotation_deg: None,
        };
        self.counters.delivered += 1;
        Ok(Frame::from_pool(fm, buf))
    }

    fn reconnect(&mut self) -> Result<(), CameraError> {
        let path = self.id.trim_start_matches("v4l2:").to_string();
        let mut fresh = V4l2Camera::open(&path)?;
        let cfg = self.config.clone();
        fresh.configure(&cfg)?;
        fresh.counters = self.counters;
        fresh.counters.reconnects += 1;
        fresh.laser = self.laser.clone();
        *self = fresh;
        self.start()
    }

    fn counters(&self) -> CameraCounters {
        self.counters
    }
}
