//! One `Camera` trait for every backend (GenICam, V4L2, replay, simulated), each in its own
//! module, plus the frame pool and pixel mapping they share. Owns camera I/O only: it does not
//! touch the frame path (`acquire`), the laser driver or any measurement code.

use crate::base::LaserState;
use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::Arc;
use std::time::Duration;

#[cfg(feature = "genicam")]
pub mod genicam;
pub mod pixel;
pub mod pool;
pub mod replay;
#[cfg(feature = "v4l2")]
pub mod v4l2;

pub use pool::{Frame, FrameMeta, FramePool};

/// Errors of the camera drivers; each names the camera id and what was expected.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    /// The id is not of a known form.
    #[error("camera id {id:?} is not understood: expected genicam:<aravis id>, v4l2:<path>, replay:<dir> or a registered camera such as sim")]
    BadId {
        /// The id as given.
        id: String,
    },
    /// The backend for this id is not compiled in.
    #[error("camera {id}: backend {backend} is not built in (enable cargo feature {backend})")]
    BackendDisabled {
        /// The id.
        id: String,
        /// The cargo feature needed.
        backend: &'static str,
    },
    /// No camera with this id; `available` lists the ids that do exist.
    #[error("camera {id} not found; cameras present: {}", if available.is_empty() { "none".to_string() } else { available.join(", ") })]
    NotFound {
        /// The id asked for.
        id: String,
        /// Ids found by the backend.
        available: Vec<String>,
    },
    /// A device or library call failed.
    #[error("camera {id}: {what}: {detail}")]
    Device {
        /// The camera id.
        id: String,
        /// What was being done (feature name, call).
        what: String,
        /// The library's message.
        detail: String,
    },
    /// A setting is not supported by this camera.
    #[error("camera {id}: {what} is not supported: {detail}")]
    Unsupported {
        /// The camera id.
        id: String,
        /// The setting.
        what: String,
        /// Why, or what is supported.
        detail: String,
    },
    /// No frame came within the timeout.
    #[error("camera {id}: no frame within {timeout_ms} ms")]
    Timeout {
        /// The camera id.
        id: String,
        /// The timeout.
        timeout_ms: u64,
    },
    /// A frame arrived damaged (missing packets, size mismatch, ...) and was discarded.
    #[error("camera {id}: frame {frame_id} incomplete ({status})")]
    Incomplete {
        /// The camera id.
        id: String,
        /// Device frame id of the damaged frame.
        frame_id: u64,
        /// Buffer status as reported by the driver.
        status: String,
    },
    /// The frame pool had no free buffer: downstream holds them all; the frame was dropped.
    #[error("camera {id}: frame pool exhausted ({capacity} buffers all held downstream), {frames_lost} frame(s) lost")]
    PoolExhausted {
        /// The camera id.
        id: String,
        /// Pool size.
        capacity: usize,
        /// Frames lost for want of a buffer.
        frames_lost: u64,
    },
    /// The device stopped answering (unplugged, powered off, control lost).
    #[error("camera {id}: device lost: {detail}; will try to reconnect")]
    DeviceLost {
        /// The camera id.
        id: String,
        /// What was seen.
        detail: String,
    },
    /// The source has no more frames (replay without looping).
    #[error("camera {id}: end of stream")]
    EndOfStream {
        /// The camera id.
        id: String,
    },
    /// The camera is not started.
    #[error("camera {id}: not started")]
    NotStarted {
        /// The camera id.
        id: String,
    },
    /// Reading a capture directory failed.
    #[error("camera {id}: {source}")]
    Capture {
        /// The camera id.
        id: String,
        /// The capture error.
        source: crate::capture::CaptureError,
    },
}

pub use crate::base::PixelFormat;

/// Region of interest on the sensor, pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Roi {
    /// Left column.
    pub x_px: u32,
    /// Top row.
    pub y_px: u32,
    /// Width.
    pub width_px: u32,
    /// Height.
    pub height_px: u32,
}

/// Signal edge that fires a hardware trigger.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TriggerEdge {
    /// Low to high.
    Rising,
    /// High to low.
    Falling,
}

impl TriggerEdge {
    /// SFNC TriggerActivation value.
    pub fn sfnc_name(self) -> &'static str {
        match self {
            TriggerEdge::Rising => "RisingEdge",
            TriggerEdge::Falling => "FallingEdge",
        }
    }
}

/// How exposures are started.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum TriggerMode {
    /// The camera runs at its frame rate.
    FreeRun,
    /// Each exposure starts on [`Camera::software_trigger`].
    Software,
    /// Each exposure starts on an edge of a hardware input line (e.g. `Line0`).
    Hardware {
        /// Input line name (SFNC TriggerSource, `Line0`, `Line1`, ...).
        line: String,
        /// Activation edge.
        edge: TriggerEdge,
    },
}

/// Settings applied by [`Camera::configure`]; `None` leaves the camera's current value.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraConfig {
    /// Exposure time, microseconds.
    pub exposure_us: Option<f64>,
    /// Analogue gain, dB.
    pub gain_db: Option<f64>,
    /// Pixel format.
    pub pixel_format: Option<PixelFormat>,
    /// Region of interest.
    pub roi: Option<Roi>,
    /// Frame rate in free-run, frames per second.
    pub frame_rate_hz: Option<f64>,
    /// Trigger mode.
    pub trigger: TriggerMode,
    /// Number of frame buffers in the pool.
    pub buffer_count: usize,
}

impl Default for CameraConfig {
    fn default() -> Self {
        CameraConfig {
            exposure_us: None,
            gain_db: None,
            pixel_format: None,
            roi: None,
            frame_rate_hz: None,
            trigger: TriggerMode::FreeRun,
            buffer_count: 16,
        }
    }
}

/// Settings the camera actually runs with, read back after [`Camera::configure`].
#[derive(Debug, Clone, PartialEq)]
pub struct ActiveSettings {
    /// Frame width, pixels.
    pub width_px: u32,
    /// Frame height, pixels.
    pub height_px: u32,
    /// Pixel format.
    pub pixel_format: PixelFormat,
    /// Exposure time, microseconds.
    pub exposure_us: f64,
    /// Gain, dB.
    pub gain_db: f64,
    /// Frame rate in free-run, frames per second (0 when unknown).
    pub frame_rate_hz: f64,
}

/// One camera as enumerated: what `threadgauge cameras` prints.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct CameraDescriptor {
    /// Camera id to pass to [`open`].
    pub id: String,
    /// Backend name (`genicam`, `v4l2`, `replay`, `sim`).
    pub backend: String,
    /// Vendor.
    pub vendor: String,
    /// Model.
    pub model: String,
    /// Serial number.
    pub serial: String,
}

/// Counters a camera keeps of frames it could not deliver.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct CameraCounters {
    /// Frames delivered.
    pub delivered: u64,
    /// Buffers with missing packets.
    pub missing_packets: u64,
    /// Buffers that timed out before all packets arrived.
    pub buffer_timeouts: u64,
    /// Buffers whose payload did not fit.
    pub size_mismatch: u64,
    /// Buffers with other bad status (wrong packet id, aborted, ...).
    pub other_incomplete: u64,
    /// Frames lost because no pool buffer was free.
    pub pool_exhausted: u64,
    /// Times the device was lost.
    pub device_lost: u64,
    /// Times the device came back.
    pub reconnects: u64,
}

/// Shared laser state stamped onto each frame at exposure time; set by whoever drives the laser.
#[derive(Debug, Clone)]
pub struct LaserLine(Arc<AtomicU8>);

impl Default for LaserLine {
    fn default() -> Self {
        LaserLine::new(LaserState::Unknown)
    }
}

impl LaserLine {
    /// A new line in the given state.
    pub fn new(state: LaserState) -> LaserLine {
        let l = LaserLine(Arc::new(AtomicU8::new(0)));
        l.set(state);
        l
    }

    /// Records the laser's current state.
    pub fn set(&self, state: LaserState) {
        let v = match state {
            LaserState::Off => 0,
            LaserState::On => 1,
            LaserState::Unknown => 2,
        };
        self.0.store(v, Ordering::Release);
    }

    /// The laser's current state.
    pub fn get(&self) -> LaserState {
        match self.0.load(Ordering::Acquire) {
            0 => LaserState::Off,
            1 => LaserState::On,
            _ => LaserState::Unknown,
        }
    }
}

/// One edge on a camera's hardware trigger input, with the laser light at that instant (what a
/// simulated exposure starting there sees).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TriggerPulse {
    /// Host time of the edge.
    pub at: std::time::Instant,
    /// Laser light at the edge.
    pub light: LaserState,
}

/// A hardware trigger input that is not a physical wire: whoever drives it (e.g. the laser
/// controller emulator's camera line, relayed) fires pulses, the camera waits for them.
#[derive(Debug, Clone)]
pub struct TriggerInput {
    tx: crossbeam_channel::Sender<TriggerPulse>,
    rx: crossbeam_channel::Receiver<TriggerPulse>,
}

impl Default for TriggerInput {
    fn default() -> Self {
        let (tx, rx) = crossbeam_channel::bounded(64);
        TriggerInput { tx, rx }
    }
}

impl TriggerInput {
    /// Fires one edge; `false` if 64 edges are already pending (the edge is lost, as a camera
    /// busy exposing would miss it).
    pub fn fire(&self, light: LaserState) -> bool {
        self.tx
            .try_send(TriggerPulse {
                at: std::time::Instant::now(),
                light,
            })
            .is_ok()
    }

    /// Waits up to `timeout` for the next edge.
    pub fn wait(&self, timeout: Duration) -> Option<TriggerPulse> {
        self.rx.recv_timeout(timeout).ok()
    }

    /// Forgets pending edges.
    pub fn clear(&self) {
        while self.rx.try_recv().is_ok() {}
    }
}

/// A camera of any backend.
pub trait Camera: Send {
    /// The camera id (`genicam:...`, `v4l2:...`, `replay:...`, `sim`).
    fn id(&self) -> &str;
    /// Vendor, model and serial.
    fn descriptor(&self) -> CameraDescriptor;
    /// Applies settings (only while stopped) and returns what the camera runs with.
    fn configure(&mut self, config: &CameraConfig) -> Result<ActiveSettings, CameraError>;
    /// The settings in force.
    fn settings(&self) -> ActiveSettings;
    /// Uses this line for the laser state stamped onto frames (and, for `sim`, rendered).
    fn attach_laser(&mut self, laser: LaserLine);
    /// Connects the hardware trigger input to a [`TriggerInput`]; cameras whose input is a
    /// physical line (GenICam, V4L2) and replay refuse.
    fn attach_trigger_input(&mut self, _input: TriggerInput) -> Result<(), CameraError> {
        Err(CameraError::Unsupported {
            id: self.id().to_string(),
            what: "a software-driven hardware trigger input".into(),
            detail: "this camera's trigger input is a physical line: wire it to the controller"
                .into(),
        })
    }
    /// Starts acquisition.
    fn start(&mut self) -> Result<(), CameraError>;
    /// Stops acquisition; frames still held downstream stay valid.
    fn stop(&mut self) -> Result<(), CameraError>;
    /// Fires one exposure in software-trigger mode.
    fn software_trigger(&mut self) -> Result<(), CameraError>;
    /// Waits up to `timeout` for the next frame, in a buffer from the camera's pool.
    fn next_frame(&mut self, timeout: Duration) -> Result<Frame, CameraError>;
    /// Tries once to bring a lost device back with the same settings, restarting acquisition.
    fn reconnect(&mut self) -> Result<(), CameraError>;
    /// Counters of frames the camera could not deliver.
    fn counters(&self) -> CameraCounters;
}

/// Camera id, parsed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CameraId {
    /// A GenICam device by aravis device id.
    Genicam(String),
    /// A V4L2 device by path.
    V4l2(String),
    /// A capture directory replayed.
    Replay(String),
    /// A camera registered from above the drivers by a bare name (the twin's `sim`).
    Registered(String),
}

impl CameraId {
    /// Parses `genicam:<id>`, `v4l2:<path>`, `replay:<dir>` or a bare registered name (`sim`).
    pub fn parse(id: &str) -> Result<CameraId, CameraError> {
        let bad = || CameraError::BadId { id: id.to_string() };
        if !id.is_empty()
            && id
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
        {
            return Ok(CameraId::Registered(id.to_string()));
        }
        let (kind, rest) = id.split_once(':').ok_or_else(bad)?;
        if rest.is_empty() {
            return Err(bad());
        }
        match kind {
            "genicam" => Ok(CameraId::Genicam(rest.to_string())),
            "v4l2" => Ok(CameraId::V4l2(rest.to_string())),
            "replay" => Ok(CameraId::Replay(rest.to_string())),
            _ => Err(bad()),
        }
    }
}

/// A camera backend registered by a layer above the drivers (the digital twin's `sim`
/// camera lives in `sim`, which the drivers do not know).
#[derive(Debug, Clone, Copy)]
pub struct Backend {
    /// The bare id that opens it (`sim`).
    pub id: &'static str,
    /// What `cameras` lists for it.
    pub descriptor: fn() -> CameraDescriptor,
    /// Opens it.
    pub open: fn() -> Result<Box<dyn Camera>, CameraError>,
}

/// The camera backends: the drivers' own (GenICam, V4L2, replay) and those registered from
/// above.
#[derive(Debug, Clone, Default)]
pub struct Registry {
    extra: Vec<Backend>,
}

impl Registry {
    /// The drivers' own backends only.
    pub fn new() -> Registry {
        Registry::default()
    }

    /// Adds a backend opened by its bare id; a later registration of the same id replaces it.
    pub fn register(&mut self, backend: Backend) {
        self.extra.retain(|b| b.id != backend.id);
        self.extra.push(backend);
    }

    /// Every camera the enabled and registered backends can see (replay needs a directory).
    pub fn enumerate(&self) -> Result<Vec<CameraDescriptor>, CameraError> {
        #[allow(unused_mut)]
        let mut out = Vec::new();
        #[cfg(feature = "genicam")]
        out.extend(genicam::enumerate()?);
        #[cfg(feature = "v4l2")]
        out.extend(v4l2::enumerate());
        out.extend(self.extra.iter().map(|b| (b.descriptor)()));
        Ok(out)
    }

    /// Opens a camera by id (see [`CameraId`]); replay uses [`replay::Pacing::Recorded`].
    pub fn open(&self, id: &str) -> Result<Box<dyn Camera>, CameraError> {
        self.open_with(id, replay::ReplayOptions::default())
    }

    /// Opens a camera by id, a replay camera with the given pacing and looping.
    pub fn open_with(
        &self,
        id: &str,
        replay_options: replay::ReplayOptions,
    ) -> Result<Box<dyn Camera>, CameraError> {
        match CameraId::parse(id)? {
            CameraId::Registered(name) => match self.extra.iter().find(|b| b.id == name) {
                Some(b) => (b.open)(),
                None => Err(CameraError::BadId { id: id.to_string() }),
            },
            CameraId::Replay(dir) => Ok(Box::new(replay::ReplayCamera::open(
                std::path::Path::new(&dir),
                replay_options,
            )?)),
            #[cfg(feature = "genicam")]
            CameraId::Genicam(dev) => Ok(Box::new(genicam::GenicamCamera::open(&dev)?)),
            #[cfg(not(feature = "genicam"))]
            CameraId::Genicam(_) => Err(CameraError::BackendDisabled {
                id: id.to_string(),
                backend: "genicam",
            }),
            #[cfg(feature = "v4l2")]
            CameraId::V4l2(path) => Ok(Box::new(v4l2::V4l2Camera::open(&path)?)),
            #[cfg(not(feature = "v4l2"))]
            CameraId::V4l2(_) => Err(CameraError::BackendDisabled {
                id: id.to_string(),
                backend: "v4l2",
            }),
        }
    }
}

/// Every camera the drivers' own backends can see.
pub fn enumerate() -> Result<Vec<CameraDescriptor>, CameraError> {
    Registry::new().enumerate()
}

/// Opens a camera of the drivers' own backends by id.
pub fn open(id: &str) -> Result<Box<dyn Camera>, CameraError> {
    Registry::new().open(id)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_parse() {
        assert_eq!(
            CameraId::parse("sim").unwrap(),
            CameraId::Registered("sim".into())
        );
        let reg = Registry::new();
        assert!(matches!(reg.open("sim"), Err(CameraError::BadId { .. })));
        assert_eq!(
            CameraId::parse("genicam:Aravis-Fake-GV01").unwrap(),
            CameraId::Genicam("Aravis-Fake-GV01".into())
        );
        assert_eq!(
            CameraId::parse("v4l2:/dev/video0").unwrap(),
            CameraId::V4l2("/dev/video0".into())
        );
        assert!(matches!(
            CameraId::parse("usb:3"),
            Err(CameraError::BadId { .. })
        ));
        assert!(matches!(
            CameraId::parse("replay:"),
            Err(CameraError::BadId { .. })
        ));
    }

    #[test]
    fn laser_line_round_trips() {
        let l = LaserLine::default();
        assert_eq!(l.get(), LaserState::Unknown);
        let l2 = l.clone();
        l2.set(LaserState::On);
        assert_eq!(l.get(), LaserState::On);
        l2.set(LaserState::Off);
        assert_eq!(l.get(), LaserState::Off);
    }
}
