//! The digital twin as a camera: frames rendered on demand by a [`SimRenderer`], honouring the
//! laser state (a laser-off exposure gives a dark frame); registered with the camera registry
//! as `sim` ([`backend`]).

use crate::base::LaserState;
use crate::driver::camera::pool::PoolBuffer;
use crate::driver::camera::{
    ActiveSettings, Camera, CameraConfig, CameraCounters, CameraDescriptor, CameraError, Frame,
    FrameMeta, FramePool, LaserLine, PixelFormat, TriggerInput, TriggerMode,
};
use crossbeam_channel::{Receiver, Sender};
use std::time::{Duration, Instant};

/// Renders one simulated exposure into a frame buffer.
pub trait SimRenderer: Send {
    /// Sensor size, pixels (width, height).
    fn size(&self) -> (u32, u32);
    /// Renders frame `seq` with the laser on into `dst` (row-major, `format` layout).
    fn render_lit(&mut self, seq: u64, format: PixelFormat, dst: &mut [u8]);
    /// Probe rotation at frame `seq`, degrees, if the scene has one.
    fn probe_rotation_deg(&self, _seq: u64) -> Option<f64> {
        None
    }
}

/// Options of the simulated camera.
pub struct SimOptions {
    /// Renderer; `None` uses the digital twin's reference scene.
    pub renderer: Option<Box<dyn SimRenderer>>,
    /// Pixel format delivered.
    pub pixel_format: PixelFormat,
    /// Free-run frame rate, frames per second.
    pub frame_rate_hz: f64,
    /// Exposure time reported, microseconds.
    pub exposure_us: f64,
}

impl Default for SimOptions {
    fn default() -> Self {
        SimOptions {
            renderer: None,
            pixel_format: PixelFormat::Mono8,
            frame_rate_hz: 30.0,
            exposure_us: 2000.0,
        }
    }
}

/// Black level of a dark (laser-off) frame, in 8-bit DN.
pub const DARK_LEVEL_DN8: u8 = 2;

/// A lit exposure handed to the render thread: its buffer comes back rendered.
struct RenderJob {
    generation: u64,
    seq: u64,
    format: PixelFormat,
    buf: PoolBuffer,
}

/// A rendered exposure, with the scene's probe rotation at it.
struct Rendered {
    generation: u64,
    buf: PoolBuffer,
    probe_rotation_deg: Option<f64>,
}

/// The render thread: lit frames are rendered off the caller's thread, so `next_frame` waits
/// no longer than its timeout and `stop` returns at once even while a frame (about 1 s at
/// full size) is being rendered.
struct RenderThread {
    jobs: Sender<RenderJob>,
    done: Receiver<Rendered>,
}

impl RenderThread {
    fn spawn(mut renderer: Box<dyn SimRenderer>) -> Result<RenderThread, CameraError> {
        let (jobs, job_rx) = crossbeam_channel::unbounded::<RenderJob>();
        let (done_tx, done) = crossbeam_channel::unbounded();
        std::thread::Builder::new()
            .name("tg-sim-render".into())
            .spawn(move || {
                // Ends when the camera (the job sender) is dropped.
                while let Ok(mut job) = job_rx.recv() {
                    renderer.render_lit(job.seq, job.format, job.buf.as_mut_slice());
                    let rendered = Rendered {
                        generation: job.generation,
                        probe_rotation_deg: renderer.probe_rotation_deg(job.seq),
                        buf: job.buf,
                    };
                    if done_tx.send(rendered).is_err() {
                        break;
                    }
                }
            })
            .map_err(|e| CameraError::Device {
                id: "sim".into(),
                what: "spawn the render thread".into(),
                detail: e.to_string(),
            })?;
        Ok(RenderThread { jobs, done })
    }
}

/// The digital twin served as a camera.
pub struct SimCamera {
    /// The renderer until the render thread takes it at the first lit exposure.
    renderer: Option<Box<dyn SimRenderer>>,
    render: Option<RenderThread>,
    /// Sensor size, pixels (the renderer's, fixed).
    size: (u32, u32),
    /// Bumped by `stop`: a frame still rendering for an earlier start is discarded.
    generation: u64,
    /// The exposure the render thread is working on, waited for by `next_frame`.
    in_flight: Option<FrameMeta>,
    format: PixelFormat,
    frame_rate_hz: f64,
    exposure_us: f64,
    gain_db: f64,
    trigger: TriggerMode,
    pending_triggers: u64,
    buffer_count: usize,
    pool: FramePool,
    laser: LaserLine,
    trigger_input: Option<TriggerInput>,
    started: Option<Instant>,
    seq: u64,
    counters: CameraCounters,
}

impl SimCamera {
    /// The descriptor `cameras` lists for the simulated camera.
    pub fn descriptor_static() -> CameraDescriptor {
        CameraDescriptor {
            id: "sim".into(),
            backend: "sim".into(),
            vendor: "threadgauge".into(),
            model: "digital twin".into(),
            serial: String::new(),
        }
    }

    /// A simulated camera; without a renderer the digital twin's reference scene is used.
    pub fn new(options: SimOptions) -> Result<SimCamera, CameraError> {
        let renderer = match options.renderer {
            Some(r) => r,
            None => default_renderer()?,
        };
        let (w, h) = renderer.size();
        let buffer_count = CameraConfig::default().buffer_count;
        Ok(SimCamera {
            pool: FramePool::new(
                buffer_count,
                w as usize * h as usize * options.pixel_format.bytes_per_pixel(),
            ),
            renderer: Some(renderer),
            render: None,
            size: (w, h),
            generation: 0,
            in_flight: None,
            format: options.pixel_format,
            frame_rate_hz: options.frame_rate_hz,
            exposure_us: options.exposure_us,
            gain_db: 0.0,
            trigger: TriggerMode::FreeRun,
            pending_triggers: 0,
            buffer_count,
            laser: LaserLine::new(LaserState::On),
            trigger_input: None,
            started: None,
            seq: 0,
            counters: CameraCounters::default(),
        })
    }

    /// Fills a laser-off exposure: the sensor's black level.
    fn fill_dark(&self, dst: &mut [u8]) {
        match self.format {
            PixelFormat::Mono8 => dst.fill(DARK_LEVEL_DN8),
            f => {
                let v = (DARK_LEVEL_DN8 as u16) << (f.bit_depth() - 8);
                for c in dst.chunks_exact_mut(2) {
                    c.copy_from_slice(&v.to_le_bytes());
                }
            }
        }
    }

    /// The render thread, started at the first lit exposure.
    fn render_thread(&mut self) -> Result<&RenderThread, CameraError> {
        let r = match self.render.take() {
            Some(r) => r,
            None => {
                let renderer = self.renderer.take().ok_or_else(|| CameraError::Device {
                    id: "sim".into(),
                    what: "render thread".into(),
                    detail: "the renderer was lost with an earlier render thread".into(),
                })?;
                RenderThread::spawn(renderer)?
            }
        };
        Ok(self.render.insert(r))
    }

    /// Waits up to `timeout` for the exposure in flight; it stays in flight on a timeout.
    fn collect(&mut self, timeout: Duration, timed_out: CameraError) -> Result<Frame, CameraError> {
        let Some(done) = self.render.as_ref().map(|r| &r.done) else {
            self.in_flight = None;
            return Err(CameraError::Device {
                id: "sim".into(),
                what: "render thread".into(),
                detail: "not running".into(),
            });
        };
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match done.recv_timeout(left) {
                // An exposure of an earlier start: its buffer goes back to the pool.
                Ok(r) if r.generation != self.generation => continue,
                Ok(r) => {
                    let Some(mut meta) = self.in_flight.take() else {
                        continue;
                    };
                    meta.host_timestamp = Instant::now();
                    meta.probe_rotation_deg = r.probe_rotation_deg;
                    self.counters.delivered += 1;
                    return Ok(Frame::from_pool(meta, r.buf));
                }
                Err(crossbeam_channel::RecvTimeoutError::Timeout) => return Err(timed_out),
                Err(crossbeam_channel::RecvTimeoutError::Disconnected) => {
                    self.in_flight = None;
                    return Err(CameraError::Device {
                        id: "sim".into(),
                        what: "render thread".into(),
                        detail: "ended (the renderer panicked)".into(),
                    });
                }
            }
        }
    }
}

/// The digital twin's reference scene: the reference rig in a 2-7/8 in API 10-round box.
fn default_renderer() -> Result<Box<dyn SimRenderer>, CameraError> {
    let unsupported = |detail: String| CameraError::Unsupported {
        id: "sim".into(),
        what: "the digital-twin reference scene".into(),
        detail,
    };
    let rig = crate::optics::reference_rig().map_err(|e| unsupported(e.to_string()))?;
    let thread = crate::thread::spec::InternalThread::new(
        crate::thread::spec::ThreadForm::Api10Rd,
        crate::thread::spec::PipeSize::Tubing2_7_8,
        crate::thread::spec::ThreadErrors::default(),
    )
    .map_err(|e| unsupported(e.to_string()))?;
    let sim = super::Simulator::new(&rig, thread, super::SimOptions::default())
        .map_err(|e| unsupported(e.to_string()))?;
    Ok(Box::new(TwinRenderer { sim }))
}

/// [`SimRenderer`] over the digital twin's [`super::Simulator`].
pub struct TwinRenderer {
    sim: super::Simulator,
}

impl TwinRenderer {
    /// Serves frames of an already configured simulator.
    pub fn new(sim: super::Simulator) -> TwinRenderer {
        TwinRenderer { sim }
    }
}

impl SimRenderer for TwinRenderer {
    fn size(&self) -> (u32, u32) {
        let c = &self.sim.rig().camera;
        (c.width_px, c.height_px)
    }

    fn render_lit(&mut self, seq: u64, format: PixelFormat, dst: &mut [u8]) {
        let (image, _truth) = self.sim.render_frame(seq, true);
        // The pool sizes `dst` for the sensor, so this cannot be short.
        let _ = crate::driver::camera::pixel::image_to_frame(&image, format, dst);
    }

    fn probe_rotation_deg(&self, seq: u64) -> Option<f64> {
        Some(self.sim.pose(seq).rotation_deg)
    }
}

impl Camera for SimCamera {
    fn id(&self) -> &str {
        "sim"
    }

    fn descriptor(&self) -> CameraDescriptor {
        Self::descriptor_static()
    }

    fn configure(&mut self, config: &CameraConfig) -> Result<ActiveSettings, CameraError> {
        if self.in_flight.is_some() {
            return Err(CameraError::Device {
                id: "sim".into(),
                what: "configure".into(),
                detail: "a frame is being rendered: stop the camera first".into(),
            });
        }
        if config.roi.is_some() {
            return Err(CameraError::Unsupported {
                id: "sim".into(),
                what: "roi".into(),
                detail: "the twin renders the full sensor".into(),
            });
        }
        if let Some(e) = config.exposure_us {
            self.exposure_us = e;
        }
        if let Some(g) = config.gain_db {
            self.gain_db = g;
        }
        if let Some(f) = config.pixel_format {
            self.format = f;
        }
        if let Some(hz) = config.frame_rate_hz {
            self.frame_rate_hz = hz;
        }
        self.trigger = config.trigger.clone();
        self.buffer_count = config.buffer_count.max(1);
        let (w, h) = self.size;
        self.pool = FramePool::new(
            self.buffer_count,
            w as usize * h as usize * self.format.bytes_per_pixel(),
        );
        Ok(self.settings())
    }

    fn settings(&self) -> ActiveSettings {
        let (w, h) = self.size;
        ActiveSettings {
            width_px: w,
            height_px: h,
            pixel_format: self.format,
            exposure_us: self.exposure_us,
            gain_db: self.gain_db,
            frame_rate_hz: self.frame_rate_hz,
        }
    }

    fn attach_laser(&mut self, laser: LaserLine) {
        self.laser = laser;
    }

    fn attach_trigger_input(&mut self, input: TriggerInput) -> Result<(), CameraError> {
        self.trigger_input = Some(input);
        Ok(())
    }

    fn start(&mut self) -> Result<(), CameraError> {
        self.started = Some(Instant::now());
        self.pending_triggers = 0;
        if let Some(input) = &self.trigger_input {
            input.clear();
        }
        Ok(())
    }

    fn stop(&mut self) -> Result<(), CameraError> {
        self.started = None;
        // A frame still rendering is not waited for: it is discarded when it comes back.
        self.in_flight = None;
        self.generation += 1;
        Ok(())
    }

    fn software_trigger(&mut self) -> Result<(), CameraError> {
        if self.started.is_none() {
            return Err(CameraError::NotStarted { id: "sim".into() });
        }
        self.pending_triggers += 1;
        Ok(())
    }

    fn next_frame(&mut self, timeout: Duration) -> Result<Frame, CameraError> {
        let start = self
            .started
            .ok_or_else(|| CameraError::NotStarted { id: "sim".into() })?;
        let timed_out = || CameraError::Timeout {
            id: "sim".into(),
            timeout_ms: timeout.as_millis() as u64,
        };
        if self.in_flight.is_some() {
            return self.collect(timeout, timed_out());
        }
        let asked = Instant::now();
        // Laser light at the start of the exposure: the line's state, or what a hardware
        // trigger edge saw.
        let mut light = None;
        match self.trigger {
            TriggerMode::Software => {
                if self.pending_triggers == 0 {
                    std::thread::sleep(timeout);
                    return Err(timed_out());
                }
                self.pending_triggers -= 1;
            }
            TriggerMode::Hardware { .. } => match &self.trigger_input {
                Some(input) => match input.wait(timeout) {
                    Some(pulse) => light = Some(pulse.light),
                    None => return Err(timed_out()),
                },
                // No trigger input attached: hardware triggers arrive at the frame rate.
                None => self.pace(start, timeout, timed_out())?,
            },
            TriggerMode::FreeRun => self.pace(start, timeout, timed_out())?,
        }
        let seq = self.seq;
        self.seq += 1;
        let laser = light.unwrap_or_else(|| self.laser.get());
        let Some(mut buf) = self.pool.try_take() else {
            self.counters.pool_exhausted += 1;
            return Err(CameraError::PoolExhausted {
                id: "sim".into(),
                capacity: self.pool.capacity(),
                frames_lost: 1,
            });
        };
        // The exposure starts now: the camera's timestamp is taken before the rendering.
        let exposed_ns = start.elapsed().as_nanos() as u64;
        let (w, h) = self.size;
        let meta = FrameMeta {
            seq,
            device_timestamp_ns: Some(exposed_ns),
            host_timestamp: Instant::now(),
            exposure_us: self.exposure_us,
            gain_db: self.gain_db,
            laser,
            width_px: w,
            height_px: h,
            pixel_format: self.format,
            probe_rotation_deg: None,
        };
        if laser == LaserState::Off {
            self.fill_dark(buf.as_mut_slice());
            self.counters.delivered += 1;
            return Ok(Frame::from_pool(meta, buf));
        }
        let job = RenderJob {
            generation: self.generation,
            seq,
            format: self.format,
            buf,
        };
        if self.render_thread()?.jobs.send(job).is_err() {
            return Err(CameraError::Device {
                id: "sim".into(),
                what: "render thread".into(),
                detail: "ended (the renderer panicked)".into(),
            });
        }
        self.in_flight = Some(meta);
        // What is left of this call's timeout for the rendering.
        let left = timeout.saturating_sub(asked.elapsed());
        self.collect(left, timed_out())
    }

    fn reconnect(&mut self) -> Result<(), CameraError> {
        self.start()
    }

    fn counters(&self) -> CameraCounters {
        self.counters
    }
}

impl SimCamera {
    fn pace(
        &self,
        start: Instant,
        timeout: Duration,
        timed_out: CameraError,
    ) -> Result<(), CameraError> {
        if self.frame_rate_hz <= 0.0 {
            return Ok(());
        }
        let due = start + Duration::from_secs_f64(self.seq as f64 / self.frame_rate_hz);
        let now = Instant::now();
        if due > now {
            if due - now > timeout {
                std::thread::sleep(timeout);
                return Err(timed_out);
            }
            std::thread::sleep(due - now);
        }
        Ok(())
    }
}

/// The `sim` camera backend for the camera registry (the twin's reference scene).
pub fn backend() -> crate::driver::camera::Backend {
    crate::driver::camera::Backend {
        id: "sim",
        descriptor: SimCamera::descriptor_static,
        open: || Ok(Box::new(SimCamera::new(SimOptions::default())?)),
    }
}
