//! GenICam cameras through libaravis 0.8 (`aravis` crate): SFNC features, a queue of stream
//! buffers handed out zero-copy (pushed back only when the frame is dropped), GigE Vision packet
//! size negotiation, per-buffer status counters and reconnection after device loss.

use super::pool::Storage;
use super::{
    ActiveSettings, Camera, CameraConfig, CameraCounters, CameraDescriptor, CameraError, Frame,
    FrameMeta, LaserLine, PixelFormat, TriggerMode,
};
use aravis::prelude::*;
use aravis::{BufferStatus, Stream};
use std::ffi::CStr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Serialises libaravis's global device list (arv_update_device_list and friends).
static ARAVIS_GLOBAL: Mutex<()> = Mutex::new(());

/// Enables libaravis's in-process `Fake` interface (device id `Fake_1`), for tests and demos.
/// Also enabled when the environment variable `THREADGAUGE_ARAVIS_FAKE` is set.
pub fn enable_fake_interface() {
    let _g = ARAVIS_GLOBAL.lock();
    let name = c"Fake";
    // SAFETY: arv_enable_interface reads a NUL-terminated string that outlives the call; the
    // global interface table it touches is guarded by ARAVIS_GLOBAL.
    unsafe { aravis_sys::arv_enable_interface(name.as_ptr()) };
}

fn fake_from_env() {
    if std::env::var_os("THREADGAUGE_ARAVIS_FAKE").is_some() {
        enable_fake_interface();
    }
}

fn cstr(p: *const std::os::raw::c_char) -> String {
    if p.is_null() {
        String::new()
    } else {
        // SAFETY: libaravis returns NUL-terminated strings owned by its device list, valid until
        // the next update; we copy them out while holding ARAVIS_GLOBAL.
        unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned()
    }
}

/// Every GenICam device libaravis can see (GigE Vision, USB3 Vision, and Fake if enabled).
pub fn enumerate() -> Result<Vec<CameraDescriptor>, CameraError> {
    fake_from_env();
    let _g = ARAVIS_GLOBAL.lock();
    let mut out = Vec::new();
    // SAFETY: the device-list functions read libaravis's global list, which only this module
    // touches and only under ARAVIS_GLOBAL; indices stay below arv_get_n_devices().
    unsafe {
        aravis_sys::arv_update_device_list();
        let n = aravis_sys::arv_get_n_devices();
        for i in 0..n {
            out.push(CameraDescriptor {
                id: format!("genicam:{}", cstr(aravis_sys::arv_get_device_id(i))),
                backend: "genicam".into(),
                vendor: cstr(aravis_sys::arv_get_device_vendor(i)),
                model: cstr(aravis_sys::arv_get_device_model(i)),
                serial: cstr(aravis_sys::arv_get_device_serial_nbr(i)),
            });
        }
    }
    Ok(out)
}

/// (aravis device id, device address) of every device libaravis discovers.
fn enumerate_addresses() -> Vec<(String, String)> {
    fake_from_env();
    let _g = ARAVIS_GLOBAL.lock();
    // SAFETY: as in `enumerate`: global list read under ARAVIS_GLOBAL, indices in range.
    unsafe {
        aravis_sys::arv_update_device_list();
        (0..aravis_sys::arv_get_n_devices())
            .map(|i| {
                (
                    cstr(aravis_sys::arv_get_device_id(i)),
                    cstr(aravis_sys::arv_get_device_address(i)),
                )
            })
            .collect()
    }
}

/// A libaravis stream buffer held by a [`Frame`]; pushed back to its stream on drop.
pub struct HeldBuffer {
    buffer: Option<aravis::Buffer>,
    stream: Stream,
    data: *const u8,
    len: usize,
}

// SAFETY: `aravis::Buffer` and `aravis::Stream` are Send; the raw pointer points into the
// buffer's own memory, which the HeldBuffer keeps alive and which libaravis does not write while
// the buffer is out of the stream's queue (it is pushed back only in Drop).
unsafe impl Send for HeldBuffer {}

impl HeldBuffer {
    /// The image bytes.
    pub fn as_slice(&self) -> &[u8] {
        if self.data.is_null() {
            return &[];
        }
        // SAFETY: data/len come from arv_buffer_get_image_data for this buffer, which we own
        // (popped from the stream, not yet pushed back), so the memory is valid and unchanging.
        unsafe { std::slice::from_raw_parts(self.data, self.len) }
    }
}

impl Drop for HeldBuffer {
    fn drop(&mut self) {
        if let Some(b) = self.buffer.take() {
            // Only now, with no frame holding it, does the buffer return to the camera's queue.
            self.stream.push_buffer(b);
        }
    }
}

/// How long a GigE Vision stream waits for a frame's missing packets after its last one, µs
/// (Aravis' default is 100 ms; 0.3 s spans a few frame intervals at the rig's 10-30 fps and
/// stays below the time the pool's buffers cover).
const GV_FRAME_RETENTION_US: u32 = 300_000;

fn device_err(id: &str, what: impl Into<String>, e: glib::Error) -> CameraError {
    CameraError::Device {
        id: id.to_string(),
        what: what.into(),
        detail: e.message().to_string(),
    }
}

use aravis::glib;

/// A GenICam camera opened through libaravis.
pub struct GenicamCamera {
    id: String,
    device_id: String,
    camera: Option<aravis::Camera>,
    stream: Option<Stream>,
    lost: Arc<AtomicBool>,
    config: CameraConfig,
    settings: ActiveSettings,
    descriptor: CameraDescriptor,
    packet_size: Option<u32>,
    laser: LaserLine,
    counters: CameraCounters,
    last_underruns: u64,
    started: bool,
    seq_base: u64,
    last_raw_id: Option<u64>,
}

impl GenicamCamera {
    /// Opens a device by aravis id (`Aravis-Fake-GV01`, `Fake_1`, an IP address, ...).
    pub fn open(device_id: &str) -> Result<GenicamCamera, CameraError> {
        fake_from_env();
        let id = format!("genicam:{device_id}");
        let camera = Self::connect(&id, device_id)?;
        let lost = Arc::new(AtomicBool::new(false));
        Self::watch_control_lost(&camera, &lost);
        let descriptor = CameraDescriptor {
            id: id.clone(),
            backend: "genicam".into(),
            vendor: camera
                .vendor_name()
                .map(|s| s.to_string())
                .unwrap_or_default(),
            model: camera
                .model_name()
                .map(|s| s.to_string())
                .unwrap_or_default(),
            serial: camera
                .device_serial_number()
                .map(|s| s.to_string())
                .unwrap_or_default(),
        };
        let mut cam = GenicamCamera {
            id,
            device_id: device_id.to_string(),
            camera: Some(camera),
            stream: None,
            lost,
            config: CameraConfig::default(),
            settings: ActiveSettings {
                width_px: 0,
                height_px: 0,
                pixel_format: PixelFormat::Mono8,
                exposure_us: 0.0,
                gain_db: 0.0,
                frame_rate_hz: 0.0,
            },
            descriptor,
            packet_size: None,
            laser: LaserLine::default(),
            counters: CameraCounters::default(),
            last_underruns: 0,
            started: false,
            seq_base: 0,
            last_raw_id: None,
        };
        cam.settings = cam.read_settings()?;
        Ok(cam)
    }

    fn connect(id: &str, device_id: &str) -> Result<aravis::Camera, CameraError> {
        let r = {
            // Discover first: opening by id without a fresh list may bind the stream to the
            // wrong host interface.
            let address = enumerate_addresses()
                .into_iter()
                .find(|(i, _)| i == device_id)
                .map(|(_, a)| a);
            let _g = ARAVIS_GLOBAL.lock();
            match address {
                // A device on the loopback network: talk to it from the loopback interface, so
                // that its stream comes back to 127.0.0.1 and never leaves the machine.
                Some(a) if a.starts_with("127.") => {
                    let lo = gio::InetAddress::from_string("127.0.0.1");
                    let dev = gio::InetAddress::from_string(&a);
                    match (lo, dev) {
                        (Some(lo), Some(dev)) => aravis::GvDevice::new(&lo, &dev)
                            .and_then(|d| aravis::Camera::with_device(&d)),
                        _ => aravis::Camera::new(Some(device_id)),
                    }
                }
                _ => aravis::Camera::new(Some(device_id)),
            }
        };
        match r {
            Ok(c) => Ok(c),
            Err(e) => {
                let available: Vec<String> = enumerate()?.into_iter().map(|d| d.id).collect();
                if available.iter().any(|a| a == id) {
                    Err(device_err(id, "open", e))
                } else {
                    Err(CameraError::NotFound {
                        id: id.to_string(),
                        available,
                    })
                }
            }
        }
    }

    fn watch_control_lost(camera: &aravis::Camera, lost: &Arc<AtomicBool>) {
        if let Some(dev) = camera.device() {
            let flag = lost.clone();
            dev.connect_control_lost(move |_| flag.store(true, Ordering::Release));
        }
    }

    /// GigE Vision packet size negotiated at the last start, bytes.
    pub fn packet_size(&self) -> Option<u32> {
        self.packet_size
    }

    /// Routes a camera signal (e.g. `ExposureActive`) to an output line (e.g. `Line1`) as the
    /// laser strobe: SFNC LineSelector, LineMode=Output, LineSource.
    pub fn set_strobe_output(&mut self, line: &str, source: &str) -> Result<(), CameraError> {
        let c = self.cam()?;
        c.set_string("LineSelector", line)
            .map_err(|e| device_err(&self.id, format!("LineSelector={line}"), e))?;
        c.set_string("LineMode", "Output")
            .map_err(|e| device_err(&self.id, "LineMode=Output", e))?;
        c.set_string("LineSource", source)
            .map_err(|e| device_err(&self.id, format!("LineSource={source}"), e))
    }

    /// Reads a GenICam feature as a string (any type), for diagnostics and tests.
    pub fn feature_string(&self, name: &str) -> Result<String, CameraError> {
        self.cam()?
            .string(name)
            .map(|s| s.to_string())
            .map_err(|e| device_err(&self.id, format!("read {name}"), e))
    }

    fn read_settings(&self) -> Result<ActiveSettings, CameraError> {
        let c = self.cam()?;
        let (_, _, w, h) = c
            .region()
            .map_err(|e| device_err(&self.id, "read Width/Height", e))?;
        let pf = c
            .pixel_format()
            .map_err(|e| device_err(&self.id, "read PixelFormat", e))?;
        let pixel_format = map_arv_format(pf).ok_or_else(|| CameraError::Unsupported {
            id: self.id.clone(),
            what: format!("PixelFormat 0x{:08x}", pf.raw()),
            detail: "expected Mono8, Mono12 or Mono16".into(),
        })?;
        Ok(ActiveSettings {
            width_px: w.max(0) as u32,
            height_px: h.max(0) as u32,
            pixel_format,
            exposure_us: c.exposure_time().unwrap_or(0.0),
            gain_db: c.gain().unwrap_or(0.0),
            frame_rate_hz: c.frame_rate().unwrap_or(0.0),
        })
    }

    fn apply(&mut self, config: &CameraConfig) -> Result<(), CameraError> {
        let id = self.id.clone();
        let c = self.cam()?;
        if let Some(roi) = config.roi {
            c.set_region(
                roi.x_px as i32,
                roi.y_px as i32,
                roi.width_px as i32,
                roi.height_px as i32,
            )
            .map_err(|e| device_err(&id, "OffsetX/OffsetY/Width/Height", e))?;
        }
        if let Some(pf) = config.pixel_format {
            c.set_pixel_format_from_string(pf.sfnc_name())
                .map_err(|e| {
                    let avail = c
                        .dup_available_pixel_formats_as_strings()
                        .map(|v| {
                            v.iter()
                                .map(|s| s.to_string())
                                .collect::<Vec<_>>()
                                .join(", ")
                        })
                        .unwrap_or_default();
                    CameraError::Unsupported {
                        id: id.clone(),
                        what: format!("PixelFormat={}", pf.sfnc_name()),
                        detail: format!("{} (available: {avail})", e.message()),
                    }
                })?;
        }
        if let Some(us) = config.exposure_us {
            // arv_camera_set_exposure_time writes SFNC ExposureTime (or ExposureTimeAbs).
            c.set_exposure_time(us)
                .map_err(|e| device_err(&id, format!("ExposureTime={us} us"), e))?;
        }
        if let Some(db) = config.gain_db {
            c.set_gain(db)
                .map_err(|e| device_err(&id, format!("Gain={db} dB"), e))?;
        }
        if let Some(hz) = config.frame_rate_hz {
            c.set_frame_rate(hz)
                .map_err(|e| device_err(&id, format!("AcquisitionFrameRate={hz}"), e))?;
        }
        // TriggerMode, TriggerSource and TriggerActivation are selected by TriggerSelector: each
        // trigger (AcquisitionStart, FrameStart, ...) has its own copy. TriggerSelector must be
        // written first, or TriggerMode would switch whichever trigger happens to be selected
        // (often AcquisitionStart) and leave FrameStart free-running.
        let set = |name: &str, value: &str| {
            c.set_string(name, value)
                .map_err(|e| device_err(&id, format!("{name}={value}"), e))
        };
        match &config.trigger {
            TriggerMode::FreeRun => {
                set("TriggerSelector", "FrameStart")?;
                set("TriggerMode", "Off")?;
            }
            TriggerMode::Software => {
                set("TriggerSelector", "FrameStart")?;
                set("TriggerMode", "On")?;
                set("TriggerSource", "Software")?;
            }
            TriggerMode::Hardware { line, edge } => {
                set("TriggerSelector", "FrameStart")?;
                set("TriggerMode", "On")?;
                set("TriggerSource", line)?;
                set("TriggerActivation", edge.sfnc_name())?;
            }
        }
        Ok(())
    }

    fn open_stream(&mut self) -> Result<(), CameraError> {
        let c = self.cam()?.clone();
        if c.is_gv_device() {
            // Negotiate the largest packet size the path carries (test packets of growing size).
            match c.gv_auto_packet_size() {
                Ok(()) => self.packet_size = c.gv_get_packet_size().ok(),
                Err(_) => {
                    // Fall back to a size every Ethernet path carries.
                    let _ = c.gv_set_packet_size(1500);
                    self.packet_size = c.gv_get_packet_size().ok();
                }
            }
        }
        let stream = c
            .create_stream()
            .map_err(|e| device_err(&self.id, "create stream", e))?;
        if let Some(gv) = glib::prelude::Cast::downcast_ref::<aravis::GvStream>(&stream) {
            // A busy host can be late to read the socket: wait longer for a frame's last
            // packets (and their resends) before giving the frame up as incomplete.
            gv.set_frame_retention(GV_FRAME_RETENTION_US);
        }
        let payload = c
            .payload()
            .map_err(|e| device_err(&self.id, "read PayloadSize", e))?;
        for _ in 0..self.config.buffer_count.max(2) {
            stream.push_buffer(aravis::Buffer::new_allocate(payload as usize));
        }
        self.last_underruns = 0;
        self.seq_base = 0;
        self.last_raw_id = None;
        self.stream = Some(stream);
        Ok(())
    }

    /// GigE Vision 1.x frame ids are 16 bits and run 1..=65535 then wrap to 1; this extends them
    /// to a monotonic 64-bit sequence so gaps can be counted across the wrap.
    fn extend_frame_id(&mut self, raw: u64) -> u64 {
        if let Some(last) = self.last_raw_id {
            if raw < last && last >= 0xF000 && raw < 0x1000 && last <= 0xFFFF {
                self.seq_base += 0xFFFF;
            }
        }
        self.last_raw_id = Some(raw);
        self.seq_base + raw
    }

    fn cam(&self) -> Result<&aravis::Camera, CameraError> {
        self.camera.as_ref().ok_or_else(|| CameraError::DeviceLost {
            id: self.id.clone(),
            detail: "not connected (reconnection pending)".into(),
        })
    }

    fn probe_alive(&self) -> bool {
        // A register read that must go to the device (not a cached value).
        match &self.camera {
            Some(c) => c.integer("PayloadSize").is_ok() || c.integer("Width").is_ok(),
            None => false,
        }
    }
}

fn map_arv_format(pf: aravis::PixelFormat) -> Option<PixelFormat> {
    if pf == aravis::PixelFormat::MONO_8 {
        Some(PixelFormat::Mono8)
    } else if pf == aravis::PixelFormat::MONO_12 {
        Some(PixelFormat::Mono12)
    } else if pf == aravis::PixelFormat::MONO_16 {
        Some(PixelFormat::Mono16)
    } else {
        None
    }
}

impl Camera for GenicamCamera {
    fn id(&self) -> &str {
        &self.id
    }

    fn descriptor(&self) -> CameraDescriptor {
        self.descriptor.clone()
    }

    fn configure(&mut self, config: &CameraConfig) -> Result<ActiveSettings, CameraError> {
        self.apply(config)?;
        self.config = config.clone();
        self.settings = self.read_settings()?;
        Ok(self.settings.clone())
    }

    fn settings(&self) -> ActiveSettings {
        self.settings.clone()
    }

    fn attach_laser(&mut self, laser: LaserLine) {
        self.laser = laser;
    }

    fn start(&mut self) -> Result<(), CameraError> {
        self.open_stream()?;
        self.cam()?
            .start_acquisition()
            .map_err(|e| device_err(&self.id, "AcquisitionStart", e))?;
        self.started = true;
        Ok(())
    }

    fn stop(&mut self) -> Result<(), CameraError> {
        self.started = false;
        let r = self
            .cam()?
            .stop_acquisition()
            .map_err(|e| device_err(&self.id, "AcquisitionStop", e));
        // Frames still held keep their own reference to the stream.
        self.stream = None;
        r
    }

    fn software_trigger(&mut self) -> Result<(), CameraError> {
        if !self.started {
            return Err(CameraError::NotStarted {
                id: self.id.clone(),
            });
        }
        self.cam()?
            .software_trigger()
            .map_err(|e| device_err(&self.id, "TriggerSoftware", e))
    }

    fn next_frame(&mut self, timeout: Duration) -> Result<Frame, CameraError> {
        let Some(stream) = self.stream.clone() else {
            return Err(CameraError::NotStarted {
                id: self.id.clone(),
            });
        };
        if self.lost.load(Ordering::Acquire) {
            self.counters.device_lost += 1;
            return Err(CameraError::DeviceLost {
                id: self.id.clone(),
                detail: "control lost (no heartbeat acknowledgement)".into(),
            });
        }
        let (_, _, underruns) = stream.statistics();
        if underruns > self.last_underruns {
            let lost = underruns - self.last_underruns;
            self.last_underruns = underruns;
            self.counters.pool_exhausted += lost;
            return Err(CameraError::PoolExhausted {
                id: self.id.clone(),
                capacity: self.config.buffer_count,
                frames_lost: lost,
            });
        }
        let Some(buffer) = stream.timeout_pop_buffer(timeout.as_micros() as u64) else {
            if self.lost.load(Ordering::Acquire) || !self.probe_alive() {
                self.counters.device_lost += 1;
                return Err(CameraError::DeviceLost {
                    id: self.id.clone(),
                    detail: format!(
                        "no frame for {} ms and the device does not answer register reads",
                        timeout.as_millis()
                    ),
                });
            }
            return Err(CameraError::Timeout {
                id: self.id.clone(),
                timeout_ms: timeout.as_millis() as u64,
            });
        };
        let host_timestamp = Instant::now();
        let status = buffer.status();
        let frame_id = self.extend_frame_id(buffer.frame_id());
        if status != BufferStatus::Success {
            match status {
                BufferStatus::MissingPackets => self.counters.missing_packets += 1,
                BufferStatus::Timeout => self.counters.buffer_timeouts += 1,
                BufferStatus::SizeMismatch => self.counters.size_mismatch += 1,
                _ => self.counters.other_incomplete += 1,
            }
            stream.push_buffer(buffer);
            return Err(CameraError::Incomplete {
                id: self.id.clone(),
                frame_id,
                status: format!("{status:?}"),
            });
        }
        let pf = buffer.image_pixel_format();
        let Some(pixel_format) = map_arv_format(pf) else {
            stream.push_buffer(buffer);
            return Err(CameraError::Unsupported {
                id: self.id.clone(),
                what: format!("buffer pixel format 0x{:08x}", pf.raw()),
                detail: "expected Mono8, Mono12 or Mono16".into(),
            });
        };
        let (w, h) = (buffer.image_width(), buffer.image_height());
        let mut size = 0usize;
        // SAFETY: the buffer is a valid ArvBuffer we own (popped from the stream); the returned
        // pointer stays valid as long as the buffer lives, and `size` is written by the call.
        let data = unsafe {
            use glib::translate::ToGlibPtr;
            aravis_sys::arv_buffer_get_image_data(buffer.to_glib_none().0, &mut size)
        } as *const u8;
        let meta = FrameMeta {
            seq: frame_id,
            device_timestamp_ns: Some(buffer.timestamp()),
            host_timestamp,
            exposure_us: self.settings.exposure_us,
            gain_db: self.settings.gain_db,
            laser: self.laser.get(),
            width_px: w.max(0) as u32,
            height_px: h.max(0) as u32,
            pixel_format,
            probe_rotation_deg: None,
        };
        if size < meta.data_len() {
            self.counters.size_mismatch += 1;
            stream.push_buffer(buffer);
            return Err(CameraError::Incomplete {
                id: self.id.clone(),
                frame_id,
                status: format!("image data {size} bytes, {w}x{h} needs {}", meta.data_len()),
            });
        }
        self.counters.delivered += 1;
        let held = HeldBuffer {
            buffer: Some(buffer),
            stream,
            data,
            len: size,
        };
        Ok(Frame::from_storage(meta, Storage::Aravis(held)))
    }

    fn reconnect(&mut self) -> Result<(), CameraError> {
        self.started = false;
        self.stream = None;
        // Drop the old connection first: when it is finalised it releases the control
        // privilege (CCP), which would otherwise hit the newly opened connection.
        self.camera = None;
        let camera = Self::connect(&self.id, &self.device_id)?;
        let lost = Arc::new(AtomicBool::new(false));
        Self::watch_control_lost(&camera, &lost);
        self.camera = Some(camera);
        self.lost = lost;
        let config = self.config.clone();
        self.apply(&config)?;
        self.settings = self.read_settings()?;
        self.start()?;
        self.counters.reconnects += 1;
        Ok(())
    }

    fn counters(&self) -> CameraCounters {
        self.counters
    }
}
