//! The rig loop: camera, laser (continuous or strobed per frame), the acquisition frame path
//! and the measurement processor; each frame's typed result goes to the caller as it comes,
//! with running statistics, until the frame count is reached, the camera ends or a stop is
//! requested. Also the camera list.

use crate::acquire::{
    AcqEvent, AcquireConfig, Exposure, FramePath, Processed, StatsReport, TriggerHook,
};
use crate::app::laser::{EmulatorWiring, LaserSession, LaserSessionError, EMULATOR_PORT};
use crate::app::measure::FrameReport;
use crate::app::output::OUTPUT_FORMAT_VERSION;
use crate::app::processor::{MeasureProcessor, Measured};
use crate::base::LaserState;
use crate::driver::camera::{
    self, CameraConfig, CameraError, LaserLine, TriggerEdge, TriggerInput, TriggerMode,
};
use crate::driver::laser::LaserError;
use crate::vision::pipeline::Pipeline;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Errors of the rig loop and the camera list.
#[derive(Debug, thiserror::Error)]
pub enum RigError {
    /// The options contradict each other or are out of range.
    #[error("{0}")]
    Options(String),
    /// The camera failed.
    #[error(transparent)]
    Camera(#[from] CameraError),
    /// The camera could not be configured.
    #[error("configuring camera {camera} ({trigger}): {source}")]
    Configure {
        /// The camera id.
        camera: String,
        /// The trigger mode asked for.
        trigger: String,
        /// The camera's error.
        source: Box<CameraError>,
    },
    /// The laser session failed.
    #[error(transparent)]
    Laser(#[from] LaserSessionError),
    /// A laser command failed.
    #[error("{what}: {source}")]
    LaserCommand {
        /// What the loop was doing.
        what: &'static str,
        /// The controller's error.
        source: LaserError,
    },
}

/// One camera as the camera list prints it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct CameraEntry {
    /// Camera id to pass to `--camera`.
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

/// The cameras the enabled backends can see.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct CameraList {
    /// Output format version.
    pub format_version: u32,
    /// The cameras.
    pub cameras: Vec<CameraEntry>,
}

/// Lists the cameras of every backend (`fake`: also libaravis's in-process Fake camera).
pub fn list_cameras(fake: bool) -> Result<CameraList, RigError> {
    enable_fake(fake);
    let cameras = crate::app::cameras::registry()
        .enumerate()?
        .into_iter()
        .map(|d| CameraEntry {
            id: d.id,
            backend: d.backend,
            vendor: d.vendor,
            model: d.model,
            serial: d.serial,
        })
        .collect();
    Ok(CameraList {
        format_version: OUTPUT_FORMAT_VERSION,
        cameras,
    })
}

/// Enables libaravis's in-process Fake camera when asked (genicam backend).
#[cfg(feature = "genicam")]
pub fn enable_fake(fake: bool) {
    if fake {
        camera::genicam::enable_fake_interface();
    }
}

/// Enables libaravis's in-process Fake camera when asked (genicam backend).
#[cfg(not(feature = "genicam"))]
pub fn enable_fake(fake: bool) {
    if fake {
        tracing::warn!("--fake needs the genicam feature; ignored");
    }
}

/// Pacing of a replayed capture.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ReplayPace {
    /// At the recorded timestamps.
    #[default]
    Recorded,
    /// As fast as the camera is read (frames processing cannot take are dropped and counted).
    Fast,
}

/// Which trigger starts a strobed frame's exposure.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum TriggerSource {
    /// The controller's camera line into the camera's Line0, rising edge.
    #[default]
    Hardware,
    /// The host triggers the camera after the controller acknowledged the strobe.
    Software,
}

/// Per-frame laser strobing.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Strobe {
    /// Strobe length, µs (default: trigger delay + exposure + 3000 µs of controller slack).
    pub strobe_us: Option<u32>,
    /// Delay from the strobe's start to the camera trigger, µs.
    pub trigger_delay_us: u32,
    /// The camera's trigger.
    pub trigger: TriggerSource,
    /// Every Nth frame (the first included) is exposed with the laser off and becomes the
    /// background subtracted from the frames after it.
    pub dark_every: Option<u64>,
}

/// Options of the rig loop.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RunOptions {
    /// Camera id.
    pub camera: String,
    /// Laser controller port, or `emulator`.
    pub laser: String,
    /// Stop after this many frames (`None`: until stopped or the camera ends).
    pub frames: Option<u64>,
    /// Free-run frame rate, frames per second.
    pub fps: Option<f64>,
    /// Strobe the laser per frame (`None`: the laser stays on for the whole run).
    pub strobe: Option<Strobe>,
    /// With the emulated laser: its state changes as JSON lines to this file.
    pub emulator_json: Option<PathBuf>,
    /// Replay cameras: pacing.
    pub replay_pace: ReplayPace,
    /// Replay cameras: start again after the last frame.
    pub replay_loop: bool,
    /// Keep every frame's result in the summary (off for long runs: the results stream
    /// through the callback either way).
    pub keep_frames: bool,
    /// Keep every measured frame's thread parameters in the summary
    /// ([`RunSummary::measured`]), for an inspection of the run's position.
    pub keep_params: bool,
    /// Send a [`RunEvent::Stats`] this often (`None`: never).
    pub stats_every: Option<Duration>,
    /// Real-time scheduling: the processing thread and the pipeline's worker pinned to their
    /// own cores at SCHED_FIFO where the OS permits (what each got is logged).
    pub realtime: bool,
}

/// What one frame of the rig loop gave: a measurement, or a laser-off frame taken as the
/// background.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
// A measured frame is the common case; boxing it would allocate per frame.
#[allow(clippy::large_enum_variant)]
pub enum RunFrameResult {
    /// A laser-off frame, now the background subtracted from the frames after it.
    Background {
        /// Output format version.
        format_version: u32,
        /// Frame sequence number.
        frame: u64,
        /// Always true.
        background: bool,
    },
    /// A measured frame.
    Measured(FrameReport),
}

/// One frame of the rig loop (one JSON line of `run --json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunFrame {
    /// The laser during the exposure.
    pub laser: LaserState,
    /// Host latency from frame receipt to result, µs.
    pub latency_us: f64,
    /// The result.
    #[serde(flatten)]
    pub result: RunFrameResult,
}

impl RunFrame {
    /// Output format version of the line.
    pub fn format_version(&self) -> u32 {
        match &self.result {
            RunFrameResult::Background { format_version, .. } => *format_version,
            RunFrameResult::Measured(r) => r.format_version,
        }
    }

    /// Frame sequence number.
    pub fn frame(&self) -> u64 {
        match &self.result {
            RunFrameResult::Background { frame, .. } => *frame,
            RunFrameResult::Measured(r) => r.frame,
        }
    }

    /// The one-line text of the frame, as `run` prints it.
    pub fn text(&self) -> String {
        let laser = match self.laser {
            LaserState::On => "on",
            LaserState::Off => "off",
            LaserState::Unknown => "unknown",
        };
        match &self.result {
            RunFrameResult::Background { frame, .. } => {
                format!("frame {frame}: laser off, new background")
            }
            RunFrameResult::Measured(r) => format!("{} (laser {laser})", r.text()),
        }
    }
}

/// Frame accounting of the frame path: every acquired frame is processed or dropped.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct FrameAccounting {
    /// Frames the camera delivered.
    pub acquired: u64,
    /// Frames the processing thread took.
    pub processed: u64,
    /// Frames dropped after acquisition (processing busy, or too late).
    pub dropped: u64,
    /// Of those: the hand-off channel was full.
    pub dropped_channel_full: u64,
    /// Of those: too old when processing could start.
    pub dropped_late: u64,
    /// Frames lost before acquisition (camera, buffer pool, frame-id gaps).
    pub lost_before_acquisition: u64,
    /// Results the consumer did not take in time.
    pub results_dropped: u64,
    /// Camera errors the frame path went on after.
    pub camera_errors: u64,
    /// Wall time since the start, s.
    pub elapsed_s: f64,
    /// Processed frames per second.
    pub fps: f64,
}

impl From<&StatsReport> for FrameAccounting {
    fn from(r: &StatsReport) -> Self {
        FrameAccounting {
            acquired: r.acquired,
            processed: r.processed,
            dropped: r.dropped(),
            dropped_channel_full: r.dropped_channel_full,
            dropped_late: r.dropped_late,
            lost_before_acquisition: r.lost_before_acquisition(),
            results_dropped: r.results_dropped,
            camera_errors: r.camera_errors,
            elapsed_s: r.elapsed_s,
            fps: if r.elapsed_s > 0.0 {
                r.processed as f64 / r.elapsed_s
            } else {
                0.0
            },
        }
    }
}

/// Mean, minimum and maximum of one measured quantity over the frames.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Spread {
    /// Frames with a value.
    pub n: u64,
    /// Mean.
    pub mean: f64,
    /// Minimum.
    pub min: f64,
    /// Maximum.
    pub max: f64,
}

impl Spread {
    fn add(s: &mut Option<Spread>, v: f64) {
        match s {
            None => {
                *s = Some(Spread {
                    n: 1,
                    mean: v,
                    min: v,
                    max: v,
                })
            }
            Some(s) => {
                s.n += 1;
                s.mean += (v - s.mean) / s.n as f64;
                s.min = s.min.min(v);
                s.max = s.max.max(v);
            }
        }
    }
}

/// Running statistics of the rig loop.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct RunStats {
    /// The frame path's accounting.
    pub accounting: FrameAccounting,
    /// Results received (measured + no measurement + backgrounds + errors).
    pub results: u64,
    /// Frames with a measurement (pitch, height, taper).
    pub measured: u64,
    /// Frames measured that passed.
    pub passed: u64,
    /// Frames processed without a measurement (no section).
    pub no_measurement: u64,
    /// Laser-off frames taken as the background.
    pub backgrounds: u64,
    /// Frames the pipeline could not process (errors).
    pub errors: u64,
    /// Frames not reported because the laser went off by itself around their exposure (the
    /// controller could not confirm it was still on after them).
    #[serde(default)]
    pub laser_off_dropped: u64,
    /// Pitch over the measured frames, mm.
    pub pitch_mm: Option<Spread>,
    /// Thread height over the measured frames, mm.
    pub thread_height_mm: Option<Spread>,
    /// Taper over the measured frames, mm/m.
    pub taper_mm_per_m: Option<Spread>,
    /// Measured frames whose calibration self-check found the calibration suspect.
    #[serde(default)]
    pub calibration_suspect: u64,
}

/// The measured frames of a run as an inspection combines them (with
/// [`RunOptions::keep_params`]).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MeasuredFrames {
    /// One entry per laser-on frame processed (`None`: no measurement).
    pub params: Vec<Option<crate::thread::params::ThreadParams>>,
    /// Their sequence numbers.
    pub seqs: Vec<u64>,
    /// Pipeline time of each measured frame, µs.
    pub totals_us: Vec<f64>,
}

/// The result of a rig loop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    /// Output format version.
    pub format_version: u32,
    /// The camera id.
    pub camera: String,
    /// The laser port.
    pub laser: String,
    /// The laser was strobed per frame.
    pub strobed: bool,
    /// Why the loop ended: `frames` (the count reached), `camera` (the camera ended),
    /// `stopped` (a stop request) or `laser-off` (the controller switched the laser off).
    pub ended_by: String,
    /// When the laser went off by itself: the host's account of why.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub laser_off: Option<String>,
    /// Statistics at the end.
    pub stats: RunStats,
    /// Every frame's result (with [`RunOptions::keep_frames`]).
    pub frames: Vec<RunFrame>,
    /// The measured frames' parameters (with [`RunOptions::keep_params`]); not part of the
    /// JSON.
    #[serde(skip)]
    pub measured: MeasuredFrames,
    /// The frame path's full report (latencies, camera counters); not part of the JSON.
    #[serde(skip)]
    pub report: StatsReport,
}

/// Holds the results of a continuous-laser run until the controller has confirmed that the
/// laser was still on after each frame arrived (a heartbeat's reply, at most one heartbeat
/// period later); strobed runs pass through (their frames are matched to their triggers).
struct LitGate {
    held: std::collections::VecDeque<Processed<Measured>>,
    enabled: bool,
}

impl LitGate {
    /// The results now confirmed lit, in order.
    fn release(&mut self, confirmed_on: Option<Instant>) -> Vec<Processed<Measured>> {
        if !self.enabled {
            return self.held.drain(..).collect();
        }
        let mut out = Vec::new();
        while let Some(front) = self.held.front() {
            if confirmed_on.is_some_and(|c| c >= front.meta.host_timestamp) {
                out.extend(self.held.pop_front());
            } else {
                break;
            }
        }
        out
    }
}

/// What the rig loop tells its caller while it runs.
#[derive(Debug, Clone)]
pub enum RunEvent {
    /// A frame's result.
    Frame(RunFrame),
    /// A frame the pipeline could not process.
    FrameError {
        /// Frame sequence number.
        frame: u64,
        /// Why.
        message: String,
    },
    /// Something the acquisition reported (device lost, reconnected, camera error, ended).
    Acquisition(AcqEvent),
    /// Running statistics (every [`RunOptions::stats_every`]).
    Stats(RunStats),
}

/// Logs an acquisition event as a diagnostic.
pub fn log_acquisition(ev: &AcqEvent) {
    match ev {
        AcqEvent::DeviceLost(m) => tracing::error!("{m}"),
        AcqEvent::Reconnected(m) => tracing::warn!("{m}"),
        AcqEvent::CameraError(m) => tracing::warn!("camera error: {m}"),
        AcqEvent::Ended(m) => tracing::info!("{m}"),
    }
}

fn validate(opts: &RunOptions) -> Result<(), RigError> {
    if let Some(s) = &opts.strobe {
        if s.dark_every == Some(0) {
            return Err(RigError::Options(
                "--dark-every 0: expected a frame count of at least 1".into(),
            ));
        }
    }
    if opts.frames == Some(0) {
        return Err(RigError::Options("--frames must be at least 1".into()));
    }
    Ok(())
}

/// What a long-running caller (the operator station) adds to the rig loop.
#[derive(Default)]
pub struct RunHooks {
    /// Called on the processing thread after each frame (must not block).
    pub tap: Option<crate::app::processor::FrameTap>,
    /// Exposure time asked of the camera, µs.
    pub exposure_us: Option<f64>,
    /// Given the laser controller once it is open (for status queries from another thread).
    pub on_laser:
        Option<Box<dyn FnOnce(std::sync::Arc<crate::driver::laser::LaserController>) + Send>>,
}

/// Runs the rig loop with `pipeline` until the frame count, the camera's end or `stop`; each
/// frame's result, each acquisition event and the periodic statistics go to `on_event`.
pub fn run(
    opts: &RunOptions,
    pipeline: Pipeline,
    stop: &AtomicBool,
    on_event: &mut dyn FnMut(RunEvent),
) -> Result<RunSummary, RigError> {
    run_with(opts, pipeline, RunHooks::default(), stop, on_event)
}

/// [`run`] with the station's hooks.
pub fn run_with(
    opts: &RunOptions,
    pipeline: Pipeline,
    hooks: RunHooks,
    stop: &AtomicBool,
    on_event: &mut dyn FnMut(RunEvent),
) -> Result<RunSummary, RigError> {
    validate(opts)?;
    let strobe = opts.strobe.as_ref();
    let software = strobe.is_some_and(|s| s.trigger == TriggerSource::Software);
    let trigger = match strobe {
        None => TriggerMode::FreeRun,
        Some(s) if s.trigger == TriggerSource::Hardware => TriggerMode::Hardware {
            line: "Line0".into(),
            edge: TriggerEdge::Rising,
        },
        Some(_) => TriggerMode::Software,
    };
    let replay_options = camera::replay::ReplayOptions {
        pacing: match opts.replay_pace {
            ReplayPace::Recorded => camera::replay::Pacing::Recorded,
            ReplayPace::Fast => camera::replay::Pacing::AsFastAsPossible,
        },
        looping: opts.replay_loop,
        ..camera::replay::ReplayOptions::default()
    };
    let mut cam = crate::app::cameras::registry().open_with(&opts.camera, replay_options)?;
    let settings = cam
        .configure(&CameraConfig {
            frame_rate_hz: opts.fps,
            exposure_us: hooks.exposure_us,
            trigger: trigger.clone(),
            ..CameraConfig::default()
        })
        .map_err(|source| RigError::Configure {
            camera: opts.camera.clone(),
            trigger: format!("{trigger:?}"),
            source: Box::new(source),
        })?;
    let laser_line = LaserLine::new(LaserState::Unknown);
    cam.attach_laser(laser_line.clone());
    let mut wiring = EmulatorWiring {
        json: opts.emulator_json.clone(),
        camera_input: None,
    };
    if strobe.is_some() && !software && opts.laser == EMULATOR_PORT {
        // The emulated controller's camera line drives the camera's trigger input, if the
        // camera has one that is not a physical wire (sim); others must be wired for real.
        let input = TriggerInput::default();
        if cam.attach_trigger_input(input.clone()).is_ok() {
            wiring.camera_input = Some(input);
        }
    }
    let laser = LaserSession::open(&opts.laser, wiring)?;
    if let Some(f) = hooks.on_laser {
        f(laser.controller.clone());
    }
    let hook = match strobe_hook(strobe, &laser, &laser_line, settings.exposure_us) {
        Ok(h) => h,
        Err(e) => {
            let _ = laser.close();
            return Err(e);
        }
    };
    // The real-time thread measures each pooled frame in place (no copy, no allocation by the
    // frame path); results come back over the frame path's results channel.
    let processor = if strobe.is_some_and(|s| s.dark_every.is_some()) {
        MeasureProcessor::with_dark_frames(pipeline)
    } else {
        MeasureProcessor::new(pipeline)
    }
    .with_tap(hooks.tap);
    let path = FramePath::start(
        cam,
        processor,
        AcquireConfig {
            max_frames: opts.frames,
            // Two frames in flight at most: when the pipeline is slower than the camera, the
            // newest frame is dropped rather than results going stale behind a long queue.
            channel_capacity: 2,
            frame_timeout: Duration::from_secs(5),
            software_trigger: strobe.is_some() && software,
            ..if opts.realtime {
                AcquireConfig::default().realtime()
            } else {
                AcquireConfig::default()
            }
        },
        hook,
    );
    let path = match path {
        Ok(p) => p,
        Err(e) => {
            let _ = laser.close();
            return Err(e.into());
        }
    };
    if opts.realtime {
        log_realtime(&path);
    }
    let mut stats = RunStats::default();
    let mut frames = Vec::new();
    let mut measured = MeasuredFrames::default();
    let mut take = |r: Processed<Measured>, stats: &mut RunStats, on: &mut dyn FnMut(RunEvent)| {
        stats.results += 1;
        let latency_us = r.latency.as_secs_f64() * 1e6;
        let result = match r.output {
            Measured::Frame(Ok(res)) => {
                match &res.params {
                    Some(p) => {
                        stats.measured += 1;
                        stats.passed += u64::from(p.verdict.pass);
                        Spread::add(&mut stats.pitch_mm, p.pitch_mm);
                        Spread::add(&mut stats.thread_height_mm, p.thread_height_mm);
                        Spread::add(&mut stats.taper_mm_per_m, p.taper_mm_per_m);
                    }
                    None => stats.no_measurement += 1,
                }
                stats.calibration_suspect += u64::from(res.calibration.suspect);
                if opts.keep_params {
                    measured.params.push(res.params.clone());
                    measured.seqs.push(r.meta.seq);
                    if res.params.is_some() {
                        measured.totals_us.push(res.timing.total);
                    }
                }
                RunFrameResult::Measured(FrameReport::new(r.meta.seq, &res, 0.0))
            }
            Measured::Background(Ok(())) => {
                stats.backgrounds += 1;
                RunFrameResult::Background {
                    format_version: OUTPUT_FORMAT_VERSION,
                    frame: r.meta.seq,
                    background: true,
                }
            }
            Measured::Frame(Err(e)) | Measured::Background(Err(e)) => {
                stats.errors += 1;
                on(RunEvent::FrameError {
                    frame: r.meta.seq,
                    message: e.to_string(),
                });
                return;
            }
        };
        let f = RunFrame {
            laser: r.meta.laser,
            latency_us,
            result,
        };
        if opts.keep_frames {
            frames.push(f.clone());
        }
        on(RunEvent::Frame(f));
    };
    let mut last_stats = Instant::now();
    let mut gate = LitGate {
        held: Default::default(),
        enabled: strobe.is_none(),
    };
    let mut laser_off: Option<String> = None;
    // The laser went off by itself: what is not confirmed lit is dropped, and the run ends.
    let check_trips = |gate: &mut LitGate, stats: &mut RunStats| -> Option<String> {
        let t = laser.controller.take_trips().into_iter().next()?;
        laser_line.set(LaserState::Off);
        stats.laser_off_dropped += gate.held.len() as u64;
        gate.held.clear();
        Some(t.cause)
    };
    while !path.acquisition_finished() && !stop.load(Ordering::Relaxed) {
        for ev in path.events().try_iter() {
            on_event(RunEvent::Acquisition(ev));
        }
        // One wait, then what is there: the loop comes back to the stop flag, the trips and
        // the gate at least every 50 ms however fast the frames come.
        if let Ok(r) = path.results().recv_timeout(Duration::from_millis(50)) {
            gate.held.push_back(r);
            gate.held.extend(path.results().try_iter());
        }
        if let Some(cause) = check_trips(&mut gate, &mut stats) {
            laser_off = Some(cause);
            break;
        }
        for r in gate.release(laser.controller.confirmed_on_at()) {
            take(r, &mut stats, on_event);
        }
        if opts.stats_every.is_some_and(|e| last_stats.elapsed() >= e) {
            last_stats = Instant::now();
            stats.accounting = (&path.report()).into();
            on_event(RunEvent::Stats(stats.clone()));
        }
    }
    let stopped = stop.load(Ordering::Relaxed);
    if !stopped && laser_off.is_none() {
        // The frame count or the camera's end: frames already queued are still measured; drain
        // until the processing thread goes quiet (a stop request ends the wait).
        let deadline = Instant::now() + Duration::from_secs(10);
        let mut quiet_since = Instant::now();
        while Instant::now() < deadline && !stop.load(Ordering::Relaxed) {
            match path.results().recv_timeout(Duration::from_millis(100)) {
                Ok(r) => {
                    gate.held.push_back(r);
                    quiet_since = Instant::now();
                }
                Err(crossbeam_channel::RecvTimeoutError::Timeout)
                    if quiet_since.elapsed() < Duration::from_millis(500) => {}
                Err(_) => break,
            }
        }
    }
    // A stop request (a signal): acquisition ends at once and queued frames are discarded,
    // not measured (the laser is already off). Otherwise stopping waits for the processing
    // thread to finish the frames still queued: their results (and any late event) are read
    // from the channels after it.
    let (results, events) = (path.results().clone(), path.events().clone());
    let (_, report) = if stop.load(Ordering::Relaxed) || laser_off.is_some() {
        path.abort()
    } else {
        path.stop()
    };
    gate.held.extend(results.try_iter());
    if laser_off.is_none() {
        // The last frames wait for the controller's next confirmation (one heartbeat); after
        // a stop request the laser is already off, so what is confirmed is all there is.
        let wait = if stopped {
            Duration::ZERO
        } else {
            Duration::from_millis(1000)
        };
        let deadline = Instant::now() + wait;
        loop {
            if let Some(cause) = check_trips(&mut gate, &mut stats) {
                laser_off = Some(cause);
                break;
            }
            for r in gate.release(laser.controller.confirmed_on_at()) {
                take(r, &mut stats, on_event);
            }
            if gate.held.is_empty() || Instant::now() >= deadline {
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        stats.laser_off_dropped += gate.held.len() as u64;
        gate.held.clear();
    }
    let mut camera_ended = false;
    for ev in events.try_iter() {
        camera_ended |= matches!(ev, AcqEvent::Ended(_));
        on_event(RunEvent::Acquisition(ev));
    }
    laser.close()?;
    stats.accounting = (&report).into();
    let ended_by = if laser_off.is_some() {
        "laser-off"
    } else if stopped {
        "stopped"
    } else if opts.frames.is_some_and(|n| report.acquired >= n) && !camera_ended {
        "frames"
    } else {
        "camera"
    };
    Ok(RunSummary {
        format_version: OUTPUT_FORMAT_VERSION,
        camera: opts.camera.clone(),
        laser: opts.laser.clone(),
        strobed: strobe.is_some(),
        ended_by: ended_by.into(),
        laser_off,
        stats,
        frames,
        measured,
        report,
    })
}

/// The per-frame TRIGGER of a strobed run (the laser switched off between frames), or the
/// laser switched on for a continuous one.
fn strobe_hook(
    strobe: Option<&Strobe>,
    laser: &LaserSession,
    laser_line: &LaserLine,
    exposure_us: f64,
) -> Result<Option<TriggerHook>, RigError> {
    let Some(s) = strobe else {
        laser
            .controller
            .on()
            .map_err(|source| RigError::LaserCommand {
                what: "switching the laser on",
                source,
            })?;
        laser_line.set(LaserState::On);
        return Ok(None);
    };
    let delay_us = s.trigger_delay_us;
    let strobe_us = s
        .strobe_us
        .unwrap_or_else(|| delay_us + exposure_us.ceil() as u32 + 3000);
    if f64::from(strobe_us) < f64::from(delay_us) + exposure_us {
        return Err(RigError::Options(format!(
            "--strobe-us {strobe_us} does not cover the exposure: the camera line fires after \
             {delay_us} us and exposes for {exposure_us} us"
        )));
    }
    laser
        .controller
        .off()
        .map_err(|source| RigError::LaserCommand {
            what: "switching the laser off for strobing",
            source,
        })?;
    let controller = laser.controller.clone();
    let line = laser_line.clone();
    let dark_every = s.dark_every;
    Ok(Some(Box::new(move |k: u64| {
        // The strobe covers the exposure by construction, so a frame triggered by an
        // acknowledged strobe was exposed with the laser on; a dark frame's TRIGGER has no
        // strobe (camera line only).
        let dark = dark_every.is_some_and(|n| k.is_multiple_of(n));
        line.set(LaserState::Off);
        let sent = Instant::now();
        let count = controller
            .trigger(delay_us, if dark { 0 } else { strobe_us })
            .map_err(|e| format!("frame {k}: laser TRIGGER: {e}"))?;
        let laser = if dark {
            LaserState::Off
        } else {
            line.set(LaserState::On);
            LaserState::On
        };
        Ok(Exposure {
            laser,
            trigger_count: Some(count),
            sent: Some(sent),
        })
    })))
}

/// Logs what real-time scheduling the processing thread and the pipeline's worker got
/// (waiting up to 2 s for both to have started), as a warning where the OS refused it.
fn log_realtime<O: Send + 'static>(path: &FramePath<O>) {
    let t0 = Instant::now();
    let mut r = path.report();
    while (r.realtime.is_none() || r.realtime_worker.is_none())
        && t0.elapsed() < Duration::from_secs(2)
    {
        std::thread::sleep(Duration::from_millis(5));
        r = path.report();
    }
    for (what, st) in [
        ("processing thread", &r.realtime),
        ("pipeline worker", &r.realtime_worker),
    ] {
        match st {
            Some(s) if s.refused() => tracing::warn!(
                "realtime: REFUSED for the {what}: {}; {}",
                s.affinity,
                s.scheduling
            ),
            Some(s) => tracing::info!("realtime: {what}: {}; {}", s.affinity, s.scheduling),
            None => tracing::warn!("realtime: the {what} has not reported its setup"),
        }
    }
}
