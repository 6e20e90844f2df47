//! The operator station's rig session (`threadgauge serve`, docs/api.md): one long-running rig
//! loop (`app::rig::run_with`) on its own thread, publishing the latest frame and result into
//! latest-value slots that the HTTP side reads when it wants; the inspection (a whole-connection
//! scan, `app::scan_live`) as a job between live runs, recorded into the results store; the
//! technician's commands (laser on / off / strobe, exposure, stage home / move, grab a frame).
//!
//! The real-time processing thread never waits for a reader: its tap copies a downscaled frame
//! only when a reader asked for one (an atomic flag) and hands it over with `try_lock`, so a
//! reader holding the slot costs that frame's copy, never a wait.

use crate::app::config::Units;
use crate::app::error::AppError;
use crate::app::inspect::{
    self, AdmissionPolicy, CalibrationRecord, InspectError, VerificationRecord,
};
use crate::app::measure::{thread_nominal, FrameReport};
use crate::app::output::format_version;
use crate::app::processor::{FrameTap, Measured};
use crate::app::rig::{self, RunEvent, RunHooks, RunOptions, Strobe, TriggerSource};
use crate::app::scan_live::{self, LaserDropout, ScanEvent, ScanOptions, ScanSummary};
use crate::app::stages::OpenedStage;
use crate::base::rig::Rig;
use crate::base::{Calibration, FrameImage, LaserState};
use crate::driver::camera::pool::Pixels;
use crate::driver::camera::Frame;
use crate::driver::laser::LaserController;
use crate::store::time;
use crate::thread::params::wall::WallFit;
use crate::vision::pipeline::{Pipeline, PipelineOptions};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// Longest pipe number accepted, characters.
pub const MAX_PIPE_NUMBER: usize = 64;
/// Longest operator name or reason accepted, characters.
pub const MAX_NAME: usize = 120;
/// The live view's downscale factor (each side).
pub const LIVE_SCALE: u32 = 4;
/// Histogram bins of the live view (8-bit DN / 4).
pub const HISTOGRAM_BINS: usize = 64;

/// Errors of the session; each says what was wrong and maps to one HTTP status.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// Bad input (a field out of range, odd characters, an unknown value).
    #[error("{0}")]
    Invalid(String),
    /// Not now: a scan is running, or the rig is busy.
    #[error("{0}")]
    Busy(String),
    /// Refused by the store's admission check or by the role.
    #[error("{0}")]
    Refused(String),
    /// No such thing.
    #[error("{0}")]
    NotFound(String),
    /// A device or the store failed.
    #[error("{0}")]
    Device(String),
    /// The session's thread is gone.
    #[error("the rig session has stopped")]
    Stopped,
}

impl From<InspectError> for SessionError {
    fn from(e: InspectError) -> SessionError {
        match e {
            InspectError::Invalid(m) => SessionError::Invalid(m),
            InspectError::Store(crate::store::StoreError::NotFound(m)) => SessionError::NotFound(m),
            InspectError::Store(crate::store::StoreError::Refused(m)) => SessionError::Refused(m),
            e => SessionError::Device(e.to_string()),
        }
    }
}

impl From<AppError> for SessionError {
    fn from(e: AppError) -> SessionError {
        match e {
            AppError::Invalid(m) => SessionError::Invalid(m),
            e => SessionError::Device(e.to_string()),
        }
    }
}

/// The scan an inspection runs (stage travel, frames per position).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScanPlan {
    /// First position, mm of stage travel.
    pub from_mm: f64,
    /// Last position, mm of stage travel.
    pub to_mm: f64,
    /// Step, mm.
    pub step_mm: f64,
    /// Frames at each position.
    pub frames_per_position: u32,
    /// The `sim` camera: fraction of the rig camera's resolution rendered.
    pub sim_pixel_scale: f64,
    /// Acquisitions a position may have: its rejected frames (no measurement) are taken again
    /// until it has `frames_per_position` measured frames or this many tries were made.
    #[serde(default = "default_max_tries")]
    pub max_tries: u32,
    /// The `sim` camera: laser dropouts of the twin (dark exposures at given positions).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub sim_laser_dropouts: Vec<LaserDropout>,
}

/// Tries a position of an inspection's scan gets by default (the first and two retakes).
pub const DEFAULT_MAX_TRIES: u32 = 3;

fn default_max_tries() -> u32 {
    DEFAULT_MAX_TRIES
}

impl Default for ScanPlan {
    fn default() -> Self {
        ScanPlan {
            from_mm: 30.0,
            to_mm: 51.2,
            step_mm: 5.3,
            frames_per_position: 2,
            sim_pixel_scale: 1.0,
            max_tries: DEFAULT_MAX_TRIES,
            sim_laser_dropouts: Vec::new(),
        }
    }
}

/// Options of a rig session.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionOptions {
    /// Camera id (`sim`, `genicam:...`, `v4l2:...`, `replay:DIR`).
    pub camera: String,
    /// Laser controller port or `emulator`.
    pub laser: String,
    /// Stage id (`sim`, `tgc:PORT`, `grbl:PORT`).
    pub stage: String,
    /// Rig file.
    pub rig: PathBuf,
    /// Calibration file (None: the `sim` camera's twin calibration, written to the data dir).
    pub calib: Option<PathBuf>,
    /// Thread form of the live view and the default of an inspection.
    pub thread: String,
    /// Results store (None: inspections are not recorded and cannot be started).
    pub db: Option<PathBuf>,
    /// Where scans and grabbed frames are written.
    pub data_dir: PathBuf,
    /// Free-run frame rate of the live view.
    pub fps: Option<f64>,
    /// The scan of an inspection.
    pub scan: ScanPlan,
    /// The store's admission rules.
    pub policy: AdmissionPolicy,
    /// Units the page shows lengths in (the API keeps mm).
    pub units: Units,
}

/// How the laser runs in the live view.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LaserMode {
    /// On for the whole run.
    On,
    /// Off: no live acquisition.
    Off,
    /// Strobed per frame (software trigger).
    Strobe,
}

impl LaserMode {
    /// Parses `on|off|strobe`.
    pub fn parse(s: &str) -> Result<LaserMode, SessionError> {
        match s {
            "on" => Ok(LaserMode::On),
            "off" => Ok(LaserMode::Off),
            "strobe" => Ok(LaserMode::Strobe),
            _ => Err(SessionError::Invalid(format!(
                "mode {s:?}: expected \"on\", \"off\" or \"strobe\""
            ))),
        }
    }
}

/// The devices and files of the session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DeviceSetup {
    /// Camera id.
    pub camera: String,
    /// Laser port.
    pub laser: String,
    /// Stage id.
    pub stage: String,
    /// Rig name.
    pub rig: String,
    /// Calibration file.
    pub calib: String,
    /// Thread form.
    pub thread: String,
    /// Results store, if any.
    pub db: Option<String>,
}

/// The laser as the station shows it.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct LaserView {
    /// Asked mode: `on`, `off` or `strobe`.
    pub mode: String,
    /// Emitting, as the controller last said.
    pub on: Option<bool>,
    /// Interlock open (laser inhibited).
    pub interlock_open: Option<bool>,
    /// Controller (diode) temperature, °C.
    pub temperature_c: Option<f64>,
    /// Fault bits.
    pub faults: Option<u16>,
    /// The controller latched off, and why.
    pub latched: Option<String>,
}

/// Live acquisition figures (updated once a second).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct LiveStats {
    /// The frame path's accounting (acquired, processed, drops by cause, fps).
    pub accounting: rig::FrameAccounting,
    /// Frames measured in this run.
    pub measured: u64,
    /// Of those, passing.
    pub passed: u64,
    /// Frames not reported because the laser went off around them.
    pub laser_off_dropped: u64,
    /// Frames the pipeline could not process.
    pub errors: u64,
    /// Host latency of the last frame, µs.
    pub latency_us: Option<f64>,
    /// Host latency over this run's frames (receipt to result), µs: median, 99th percentile,
    /// mean (in 50 µs bins).
    pub latency_p50_us: Option<f64>,
    /// See `latency_p50_us`.
    pub latency_p99_us: Option<f64>,
    /// See `latency_p50_us`.
    pub latency_mean_us: Option<f64>,
    /// Sequence number of the last frame.
    pub last_frame: Option<u64>,
    /// Live runs started (each laser or exposure change restarts the loop).
    pub runs: u64,
}

/// The stage as the station shows it.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct StageView {
    /// Axis state (`not-homed`, `idle`, `moving`, ...), as the controller said.
    pub state: Option<String>,
    /// Position, mm.
    pub position_mm: Option<f64>,
    /// Soft limits, mm.
    pub soft_limits_mm: Option<(f64, f64)>,
    /// The last stage error.
    pub error: Option<String>,
}

/// A running or finished inspection's scan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobView {
    /// `scanning`, `recording`, `done`, `failed` or `stopped`.
    pub phase: String,
    /// Pipe number.
    pub pipe_number: String,
    /// Connection end.
    pub end: String,
    /// Thread form.
    pub thread: String,
    /// Operator.
    pub operator: String,
    /// Positions planned.
    pub positions_planned: usize,
    /// Positions done.
    pub positions_done: usize,
    /// Frames recorded (retakes included).
    pub frames: u64,
    /// Frames at the done positions that gave no measurement (rejected), every try's.
    pub frames_rejected: u64,
    /// Frames taken again at a position because earlier frames there were rejected.
    pub frames_retaken: u64,
    /// Positions that needed a retake.
    pub positions_retaken: usize,
    /// Positions still short of measured frames after [`ScanPlan::max_tries`] tries.
    pub positions_failed: Vec<PositionDone>,
    /// Each done position: its frames, measured frames, tries.
    pub positions: Vec<PositionDone>,
    /// The position being moved to, mm.
    pub moving_to_mm: Option<f64>,
    /// Why it failed or stopped.
    pub error: Option<String>,
    /// Started, UTC.
    pub started_at: String,
}

/// One done position of an inspection's scan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PositionDone {
    /// Position index.
    pub position: u32,
    /// Commanded stage travel, mm.
    pub z_mm: f64,
    /// Frames recorded there (every try's).
    pub frames: u32,
    /// Of those, measured.
    pub measured: u32,
    /// Frames wanted measured (frames per position).
    pub wanted: u32,
    /// Acquisitions made there (1: no retake).
    pub tries: u32,
    /// Frames taken again.
    pub retaken: u32,
}

/// One failing element of an inspection.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FailingElement {
    /// Element name (`lead_1in`, `taper`, ...).
    pub element: String,
    /// Its value.
    pub value: f64,
    /// Lower limit.
    pub lower: Option<f64>,
    /// Upper limit.
    pub upper: Option<f64>,
    /// z range, mm, where it belongs to one.
    pub z_mm: Option<(f64, f64)>,
    /// Unit.
    pub unit: String,
}

/// The result of an inspection as the station shows it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InspectionResult {
    /// [`crate::app::output::OUTPUT_FORMAT_VERSION`].
    pub format_version: u32,
    /// The stored inspection's UUID (None when it was queued or not recorded).
    pub id: Option<String>,
    /// Pipe number.
    pub pipe_number: String,
    /// End.
    pub end: String,
    /// Thread form.
    pub thread: String,
    /// Operator.
    pub operator: String,
    /// `pass`, `fail` or `incomplete`.
    pub verdict: String,
    /// Elements that fail, with their values.
    pub failing: Vec<FailingElement>,
    /// Summary values of the elements (element, value, unit, pass).
    pub elements: Vec<inspect::ElementRecord>,
    /// The scan capture.
    pub capture_dir: String,
    /// Why the scan stopped early, where it did.
    pub stopped: Option<String>,
    /// What the stitching said: elements not judged and why, anomalies found (z, azimuth,
    /// depth), in words.
    pub notes: Vec<String>,
    /// Where the report is (`/api/inspections/{id}/report`).
    pub report_url: Option<String>,
    /// What the store said (queued, not recorded).
    pub store_note: Option<String>,
    /// Frames rejected over the scan (no measurement), every try's.
    pub frames_rejected: u64,
    /// Frames taken again at positions whose frames were rejected.
    pub frames_retaken: u64,
    /// Positions still short of measured frames after the tries (the verdict is then at best
    /// `incomplete`).
    pub positions_failed: Vec<PositionDone>,
}

/// Calibration and verification status, and whether an inspection may be recorded.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct AdmissionView {
    /// The check ran (a store is configured and could be read).
    pub checked: bool,
    /// Inspection blocked (reasons below) unless an engineer overrides.
    pub blocked: bool,
    /// Why.
    pub reasons: Vec<String>,
    /// Calibration id in use (sha256 of the file).
    pub calibration_id: Option<String>,
    /// The calibration as registered.
    pub calibration: Option<CalibrationRecord>,
    /// The rig's latest verification.
    pub verification: Option<VerificationRecord>,
    /// When the verification falls due (UTC).
    pub verification_due: Option<String>,
    /// Checked at (UTC).
    pub at: String,
}

/// A face region of the live view, full-sensor pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RegionRect {
    /// 0 = left, 1 = right virtual camera.
    pub view: u8,
    /// Prism face.
    pub face: u8,
    /// Left column.
    pub x: u32,
    /// Top row.
    pub y: u32,
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
}

/// The whole station state (`GET /api/state`, the SSE `state` event).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StationState {
    /// [`crate::app::output::OUTPUT_FORMAT_VERSION`].
    pub format_version: u32,
    /// Changes whenever anything below changes.
    pub version: u64,
    /// `starting`, `live`, `idle` (laser off), `scanning` or `error`.
    pub mode: String,
    /// Devices and files.
    pub devices: DeviceSetup,
    /// Laser.
    pub laser: LaserView,
    /// Exposure asked of the camera, µs (None: the camera's own).
    pub exposure_us: Option<f64>,
    /// Live acquisition.
    pub live: LiveStats,
    /// Stage.
    pub stage: StageView,
    /// The inspection's scan, while it runs and after.
    pub job: Option<JobView>,
    /// The last inspection's result.
    pub result: Option<InspectionResult>,
    /// Calibration / verification status.
    pub admission: AdmissionView,
    /// The face regions of the calibration (full-sensor pixels).
    pub regions: Vec<RegionRect>,
    /// Sensor size, pixels.
    pub sensor: (u32, u32),
    /// The last frame grabbed to a file.
    pub last_grab: Option<String>,
    /// The last error of the rig loop.
    pub error: Option<String>,
    /// Scan plan.
    pub scan: ScanPlan,
    /// Units the page shows lengths in (`mm` or `inch`, the config file's `units`); every
    /// value of the API stays in mm.
    pub units: Units,
}

/// One centreline of the live view, in downscaled pixels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LiveLine {
    /// 0 = left, 1 = right.
    pub view: u8,
    /// Face.
    pub face: u8,
    /// Points (u, v), downscaled pixels.
    pub points: Vec<[f32; 2]>,
}

/// One wall profile of the live measurement: points (z, r) and the fitted form over them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WallProfile {
    /// Face.
    pub face: u8,
    /// Points (z, r), mm, probe frame (decimated to at most 400).
    pub points: Vec<[f32; 2]>,
    /// The fitted form (sharp V truncated at the fitted crest and root envelopes, on the
    /// fitted taper), (z, r) mm; empty when the face was not fitted.
    pub fit: Vec<[f32; 2]>,
    /// Fitted pitch, mm.
    pub pitch_mm: Option<f64>,
    /// Fitted height, mm.
    pub thread_height_mm: Option<f64>,
    /// RMS residual, µm.
    pub rms_um: Option<f64>,
}

/// What the tap copied of one frame (the latest-value slot's content).
#[derive(Debug, Clone)]
pub struct LiveCapture {
    /// Frame sequence number.
    pub seq: u64,
    /// Sensor size.
    pub full: (u32, u32),
    /// Downscaled size.
    pub small: (u32, u32),
    /// Downscaled 8-bit pixels.
    pub grey: Vec<u8>,
    /// Histogram of the sampled pixels, [`HISTOGRAM_BINS`] bins over 8-bit DN.
    pub histogram: Vec<u32>,
    /// Sampled pixels at full scale (255 in 8 bits).
    pub saturated: u32,
    /// Pixels sampled.
    pub sampled: u32,
    /// Centrelines.
    pub lines: Vec<LiveLine>,
    /// Wall profiles.
    pub profiles: Vec<WallProfile>,
    /// The frame's result.
    pub report: Option<FrameReport>,
    /// The frame's laser state.
    pub laser: LaserState,
    /// Exposure, µs.
    pub exposure_us: f64,
}

/// The latest-value slots between the real-time thread and the readers.
#[derive(Default)]
pub struct LiveSlot {
    wanted: AtomicBool,
    latest: Mutex<Option<Arc<LiveCapture>>>,
    grab_wanted: AtomicBool,
    grab: Mutex<Option<(u64, FrameImage)>>,
    frames: AtomicU64,
}

impl LiveSlot {
    /// Asks the tap for the next frame.
    pub fn want(&self) {
        self.wanted.store(true, Ordering::Release);
    }

    /// The latest frame copied, if any.
    pub fn latest(&self) -> Option<Arc<LiveCapture>> {
        self.latest.lock().ok().and_then(|g| g.clone())
    }

    /// Frames the live loop has delivered (all runs).
    pub fn frames(&self) -> u64 {
        self.frames.load(Ordering::Acquire)
    }

    /// Forgets the last frame (a new live run numbers its frames from 0 again).
    fn clear(&self) {
        if let Ok(mut g) = self.latest.lock() {
            *g = None;
        }
    }

    fn publish(&self, cap: LiveCapture) {
        // try_lock: a reader holding the slot costs this frame, never a wait.
        if let Ok(mut g) = self.latest.try_lock() {
            *g = Some(Arc::new(cap));
            self.wanted.store(false, Ordering::Release);
        }
    }
}

/// A command of the technician or the operator (the POSTs under `/api/`).
#[derive(Debug, Clone, PartialEq)]
pub enum Command {
    /// Laser mode.
    Laser(LaserMode),
    /// Exposure, µs (None: the camera's own again).
    Exposure(Option<f64>),
}

/// An inspection to start.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StartInspection {
    /// Pipe (joint) number: letters, digits, `-`, `_`, `.`, `/`, 1 to 64 characters.
    pub pipe_number: String,
    /// `box` or `coupling`.
    pub end: String,
    /// Thread form (default: the session's).
    #[serde(default)]
    pub thread: Option<String>,
    /// Operator's name.
    pub operator: String,
    /// An engineer's reason to record despite a refusal of the admission check.
    #[serde(default)]
    pub override_reason: Option<String>,
}

/// What a caller is allowed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// Runs inspections, records dispositions, uses the technician's controls.
    Operator,
    /// Also overrides the admission check, registers calibrations and verifications.
    Engineer,
}

struct Shared {
    opts: SessionOptions,
    rig: Rig,
    calib_path: PathBuf,
    state: Mutex<StationState>,
    version: AtomicU64,
    live: LiveSlot,
    stop_live: AtomicBool,
    shutdown: AtomicBool,
    job_busy: AtomicBool,
    job_stop: AtomicBool,
    pending_job: Mutex<Option<StartInspection>>,
    stage: Mutex<Option<OpenedStage>>,
    laser: Mutex<Option<Arc<LaserController>>>,
}

impl Shared {
    fn state(&self) -> MutexGuard<'_, StationState> {
        // A panic while holding the state leaves plain data: keep using it.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn update(&self, f: impl FnOnce(&mut StationState)) {
        let mut s = self.state();
        f(&mut s);
        s.version = self.version.fetch_add(1, Ordering::AcqRel) + 1;
    }
}

/// A running rig session.
pub struct Session {
    shared: Arc<Shared>,
    threads: Mutex<Vec<std::thread::JoinHandle<()>>>,
}

/// Checks a pipe number: 1 to 64 letters, digits or `-_./`, no spaces or control characters.
pub fn check_pipe_number(p: &str) -> Result<String, SessionError> {
    let t = p.trim();
    if t.is_empty() {
        return Err(SessionError::Invalid(
            "pipe_number: empty; type it or scan its barcode".into(),
        ));
    }
    if t.chars().count() > MAX_PIPE_NUMBER {
        return Err(SessionError::Invalid(format!(
            "pipe_number: {} characters, at most {MAX_PIPE_NUMBER}",
            t.chars().count()
        )));
    }
    if let Some(c) = t
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.' | '/')))
    {
        return Err(SessionError::Invalid(format!(
            "pipe_number {t:?}: the character {c:?} is not allowed (letters, digits and - _ . / only)"
        )));
    }
    Ok(t.to_string())
}

fn check_name(field: &str, v: &str) -> Result<String, SessionError> {
    let t = v.trim();
    if t.is_empty() {
        return Err(SessionError::Invalid(format!(
            "{field}: empty; a name is required"
        )));
    }
    if t.chars().count() > MAX_NAME || t.chars().any(char::is_control) {
        return Err(SessionError::Invalid(format!(
            "{field}: at most {MAX_NAME} characters, no control characters"
        )));
    }
    Ok(t.to_string())
}

/// The twin's calibration of `rig`, written once to `dir/twin-calib.json` (kept if it is
/// already there), for a `sim` camera run without `--calib`.
fn twin_calibration(rig: &Rig, dir: &Path) -> Result<PathBuf, SessionError> {
    let path = dir.join("twin-calib.json");
    if !path.exists() {
        let calib = crate::optics::true_calibration(rig);
        let text = serde_json::to_string_pretty(&calib)
            .map_err(|e| SessionError::Device(format!("twin calibration: {e}")))?;
        crate::base::fs::write_atomic(&path, text.as_bytes())
            .map_err(|e| SessionError::Device(format!("{}: {e}", path.display())))?;
    }
    Ok(path)
}

impl Session {
    /// Opens the stage, loads the rig and calibration, and starts the rig thread (live view
    /// with the laser on) and the status poller.
    pub fn start(opts: SessionOptions) -> Result<Session, SessionError> {
        std::fs::create_dir_all(&opts.data_dir).map_err(|e| {
            SessionError::Invalid(format!("data directory {}: {e}", opts.data_dir.display()))
        })?;
        thread_nominal(&opts.thread)?;
        let rig = crate::optics::load_rig(&opts.rig)
            .map_err(|e| SessionError::Invalid(format!("--rig {}: {e}", opts.rig.display())))?;
        let calib_path = match &opts.calib {
            Some(p) => p.clone(),
            None if opts.camera == "sim" => twin_calibration(&rig, &opts.data_dir)?,
            None => {
                return Err(SessionError::Invalid(format!(
                    "--camera {}: --calib FILE is required (only the sim camera has its own)",
                    opts.camera
                )))
            }
        };
        Calibration::load(&calib_path)
            .map_err(|e| SessionError::Invalid(format!("--calib {}: {e}", calib_path.display())))?;
        let stage = crate::app::stages::open(&opts.stage)
            .map_err(|e| SessionError::Invalid(format!("--stage {}: {e}", opts.stage)))?;
        let state = StationState {
            format_version: format_version(),
            version: 0,
            mode: "starting".into(),
            devices: DeviceSetup {
                camera: opts.camera.clone(),
                laser: opts.laser.clone(),
                stage: opts.stage.clone(),
                rig: rig.name.clone(),
                calib: calib_path.display().to_string(),
                thread: opts.thread.clone(),
                db: opts.db.as_ref().map(|d| d.display().to_string()),
            },
            laser: LaserView {
                mode: "on".into(),
                ..LaserView::default()
            },
            exposure_us: None,
            live: LiveStats::default(),
            stage: StageView::default(),
            job: None,
            result: None,
            admission: AdmissionView::default(),
            regions: Vec::new(),
            sensor: (rig.camera.width_px, rig.camera.height_px),
            last_grab: None,
            error: None,
            scan: opts.scan.clone(),
            units: opts.units,
        };
        let shared = Arc::new(Shared {
            opts,
            rig,
            calib_path,
            state: Mutex::new(state),
            version: AtomicU64::new(0),
            live: LiveSlot::default(),
            stop_live: AtomicBool::new(false),
            shutdown: AtomicBool::new(false),
            job_busy: AtomicBool::new(false),
            job_stop: AtomicBool::new(false),
            pending_job: Mutex::new(None),
            stage: Mutex::new(Some(stage)),
            laser: Mutex::new(None),
        });
        let session = Session {
            shared: shared.clone(),
            threads: Mutex::new(Vec::new()),
        };
        let _ = session.refresh_admission();
        let _ = session.stage_status();
        let mut threads = Vec::new();
        let rig_shared = shared.clone();
        let t = std::thread::Builder::new()
            .name("tg-rig".into())
            .spawn(move || rig_thread(&rig_shared))
            .map_err(|e| SessionError::Device(format!("starting the rig thread: {e}")))?;
        threads.push(t);
        let poll_shared = shared;
        let t = std::thread::Builder::new()
            .name("tg-status".into())
            .spawn(move || status_thread(&poll_shared))
            .map_err(|e| SessionError::Device(format!("starting the status thread: {e}")))?;
        threads.push(t);
        if let Ok(mut g) = session.threads.lock() {
            *g = threads;
        }
        Ok(session)
    }

    /// The current state.
    pub fn state(&self) -> StationState {
        self.shared.state().clone()
    }

    /// The state's version (changes on every change).
    pub fn version(&self) -> u64 {
        self.shared.version.load(Ordering::Acquire)
    }

    /// The live slot.
    pub fn live(&self) -> &LiveSlot {
        &self.shared.live
    }

    /// The session's options.
    pub fn options(&self) -> &SessionOptions {
        &self.shared.opts
    }

    /// Runs a technician's command: the live loop restarts with the new laser mode or
    /// exposure (refused while an inspection's scan runs).
    pub fn command(&self, c: Command) -> Result<StationState, SessionError> {
        if self.shared.job_busy.load(Ordering::Acquire) {
            return Err(SessionError::Busy(
                "an inspection's scan is running: the laser and camera are its own until it ends"
                    .into(),
            ));
        }
        match c {
            Command::Laser(m) => {
                let word = match m {
                    LaserMode::On => "on",
                    LaserMode::Off => "off",
                    LaserMode::Strobe => "strobe",
                };
                self.shared.update(|s| s.laser.mode = word.into());
            }
            Command::Exposure(e) => {
                if let Some(e) = e {
                    if !(e.is_finite() && e > 0.0 && e <= 1e6) {
                        return Err(SessionError::Invalid(format!(
                            "exposure_us {e}: expected a time above 0 and at most 1000000 µs \
                             (null: the camera's own)"
                        )));
                    }
                }
                self.shared.update(|s| s.exposure_us = e);
            }
        }
        self.shared.stop_live.store(true, Ordering::Release);
        Ok(self.state())
    }

    /// Reads the stage's status into the state.
    pub fn stage_status(&self) -> Result<StageView, SessionError> {
        self.with_stage(|st| st.status())
    }

    /// Homes the stage.
    pub fn stage_home(&self) -> Result<StageView, SessionError> {
        self.with_stage(|st| st.home(Duration::from_secs(60)))
    }

    /// Moves the stage to `z_mm`.
    pub fn stage_move(&self, z_mm: f64) -> Result<StageView, SessionError> {
        if !z_mm.is_finite() {
            return Err(SessionError::Invalid(format!(
                "z_mm {z_mm}: expected a finite position in mm"
            )));
        }
        self.with_stage(|st| st.move_to(z_mm, Duration::from_secs(60)))
    }

    fn with_stage(
        &self,
        f: impl FnOnce(
            &mut dyn crate::driver::stage::Stage,
        )
            -> Result<crate::driver::stage::StageStatus, crate::driver::stage::StageError>,
    ) -> Result<StageView, SessionError> {
        if self.shared.job_busy.load(Ordering::Acquire) {
            return Err(SessionError::Busy(
                "an inspection's scan is running: the stage is its own until it ends".into(),
            ));
        }
        let mut g = self.shared.stage.lock().unwrap_or_else(|p| p.into_inner());
        let Some(st) = g.as_mut() else {
            return Err(SessionError::Busy("the stage is in use by the scan".into()));
        };
        let r = f(st.stage.as_mut());
        let view = match &r {
            Ok(s) => StageView {
                state: Some(axis_word(&s.state)),
                position_mm: s.position_mm,
                soft_limits_mm: Some(s.soft_limits_mm),
                error: None,
            },
            Err(e) => StageView {
                error: Some(e.to_string()),
                ..self.shared.state().stage.clone()
            },
        };
        self.shared.update(|s| s.stage = view.clone());
        match r {
            Ok(_) => Ok(view),
            Err(e) => Err(SessionError::Device(format!("stage: {e}"))),
        }
    }

    /// Grabs the next live frame at full resolution to a new PNG file in the data directory.
    pub fn grab(&self, timeout: Duration) -> Result<PathBuf, SessionError> {
        let sh = &self.shared;
        if sh.state().mode != "live" {
            return Err(SessionError::Busy(
                "no live acquisition (laser off, or a scan is running): nothing to grab".into(),
            ));
        }
        if let Ok(mut g) = sh.live.grab.lock() {
            *g = None;
        }
        sh.live.grab_wanted.store(true, Ordering::Release);
        let t0 = Instant::now();
        let (seq, img) = loop {
            if let Some(x) = sh.live.grab.lock().ok().and_then(|mut g| g.take()) {
                break x;
            }
            if t0.elapsed() > timeout {
                sh.live.grab_wanted.store(false, Ordering::Release);
                return Err(SessionError::Device(format!(
                    "no frame came within {:.1} s",
                    timeout.as_secs_f64()
                )));
            }
            std::thread::sleep(Duration::from_millis(10));
        };
        let dir = sh.opts.data_dir.join("grabs");
        std::fs::create_dir_all(&dir)
            .map_err(|e| SessionError::Device(format!("{}: {e}", dir.display())))?;
        let stamp = time::now().replace([':', '.'], "");
        let mut path = dir.join(format!("grab-{stamp}-{seq}.png"));
        let mut k = 1;
        while path.exists() {
            path = dir.join(format!("grab-{stamp}-{seq}-{k}.png"));
            k += 1;
        }
        let saved = match &img {
            FrameImage::Mono8(i) => i.save_with_format(&path, image::ImageFormat::Png),
            FrameImage::Mono16(i) => i.save_with_format(&path, image::ImageFormat::Png),
        };
        saved.map_err(|e| SessionError::Device(format!("{}: {e}", path.display())))?;
        let shown = path.display().to_string();
        sh.update(|s| s.last_grab = Some(shown));
        Ok(path)
    }

    /// Queues an inspection (a scan of the connection, recorded into the store): refused while
    /// one runs, with bad input, without a store, or when the admission check refuses and no
    /// engineer's override is given.
    pub fn start_inspection(
        &self,
        req: StartInspection,
        role: Role,
    ) -> Result<JobView, SessionError> {
        let pipe_number = check_pipe_number(&req.pipe_number)?;
        let operator = check_name("operator", &req.operator)?;
        let end = match req.end.trim() {
            "box" | "coupling" => req.end.trim().to_string(),
            e => {
                return Err(SessionError::Invalid(format!(
                    "end {e:?}: expected \"box\" or \"coupling\""
                )))
            }
        };
        let thread = req
            .thread
            .clone()
            .filter(|t| !t.trim().is_empty())
            .unwrap_or_else(|| self.shared.opts.thread.clone());
        thread_nominal(&thread).map_err(|_| {
            SessionError::Invalid(format!(
                "thread {thread:?}: expected api-10rd, api-8rd or buttress"
            ))
        })?;
        let override_reason = match &req.override_reason {
            Some(r) if !r.trim().is_empty() => {
                if role != Role::Engineer {
                    return Err(SessionError::Refused(
                        "override_reason: overriding the admission check is the engineer's (send the engineer token)".into(),
                    ));
                }
                Some(check_name("override_reason", r)?)
            }
            _ => None,
        };
        if self.shared.opts.db.is_none() {
            return Err(SessionError::Refused(
                "no results store (--db FILE or [store] db): an inspection would not be recorded"
                    .into(),
            ));
        }
        let adm = self.refresh_admission()?;
        if adm.blocked && override_reason.is_none() {
            return Err(SessionError::Refused(format!(
                "inspection blocked: {}",
                adm.reasons.join("; ")
            )));
        }
        if self
            .shared
            .job_busy
            .compare_exchange(false, true, Ordering::AcqRel, Ordering::Acquire)
            .is_err()
        {
            return Err(SessionError::Busy(
                "an inspection is already running: wait for its result or stop it".into(),
            ));
        }
        let job = JobView {
            phase: "scanning".into(),
            pipe_number: pipe_number.clone(),
            end: end.clone(),
            thread: thread.clone(),
            operator: operator.clone(),
            positions_planned: scan_live::scan_positions(
                self.shared.opts.scan.from_mm,
                self.shared.opts.scan.to_mm,
                self.shared.opts.scan.step_mm,
            )
            .map(|p| p.len())
            .unwrap_or(0),
            positions_done: 0,
            frames: 0,
            frames_rejected: 0,
            frames_retaken: 0,
            positions_retaken: 0,
            positions_failed: Vec::new(),
            positions: Vec::new(),
            moving_to_mm: None,
            error: None,
            started_at: time::now(),
        };
        self.shared.job_stop.store(false, Ordering::Release);
        if let Ok(mut g) = self.shared.pending_job.lock() {
            *g = Some(StartInspection {
                pipe_number,
                end,
                thread: Some(thread),
                operator,
                override_reason,
            });
        }
        let j = job.clone();
        self.shared.update(|s| {
            s.job = Some(j);
            s.result = None;
        });
        self.shared.stop_live.store(true, Ordering::Release);
        Ok(job)
    }

    /// Asks the running inspection's scan to stop (what was measured is kept and recorded as
    /// incomplete).
    pub fn stop_inspection(&self) -> Result<(), SessionError> {
        if !self.shared.job_busy.load(Ordering::Acquire) {
            return Err(SessionError::NotFound("no inspection is running".into()));
        }
        self.shared.job_stop.store(true, Ordering::Release);
        Ok(())
    }

    /// Re-reads the calibration and verification status from the store.
    pub fn refresh_admission(&self) -> Result<AdmissionView, SessionError> {
        let sh = &self.shared;
        let view = admission_view(sh);
        let v = view.clone();
        sh.update(|s| s.admission = v);
        Ok(view)
    }

    /// The store file, or an error saying none is configured.
    pub fn db(&self) -> Result<&Path, SessionError> {
        self.shared.opts.db.as_deref().ok_or_else(|| {
            SessionError::NotFound("no results store (--db FILE or [store] db)".into())
        })
    }

    /// The calibration file in use.
    pub fn calib_path(&self) -> &Path {
        &self.shared.calib_path
    }

    /// The rig's name.
    pub fn rig_name(&self) -> &str {
        &self.shared.rig.name
    }

    /// Stops the rig loop and waits for the threads.
    pub fn shutdown(&self) {
        self.shared.shutdown.store(true, Ordering::Release);
        self.shared.stop_live.store(true, Ordering::Release);
        self.shared.job_stop.store(true, Ordering::Release);
        let threads = match self.threads.lock() {
            Ok(mut g) => std::mem::take(&mut *g),
            Err(_) => Vec::new(),
        };
        for t in threads {
            let _ = t.join();
        }
    }

    /// The I-MR chart of `element` over the stored inspections as SVG (the last `last`),
    /// its values in `units` (the store's mm converted; taper in mm/m or in/in).
    pub fn spc_svg(
        &self,
        element: &str,
        last: Option<usize>,
        units: Units,
    ) -> Result<String, SessionError> {
        use crate::store::spc;
        if !spc::ELEMENTS.contains(&element) {
            return Err(SessionError::Invalid(format!(
                "element {element:?}: expected one of {}",
                spc::ELEMENTS.join(", ")
            )));
        }
        let db = self.db()?;
        let store = inspect::open(db)?;
        let q = spc::SeriesQuery {
            element: element.to_string(),
            rig: None,
            since: None,
            last,
        };
        let mut points = store.series(&q).map_err(InspectError::from)?;
        let (k, unit) = display_unit(element, units);
        for p in &mut points {
            p.value *= k;
            p.nominal = p.nominal.map(|v| v * k);
            p.lower = p.lower.map(|v| v * k);
            p.upper = p.upper.map(|v| v * k);
        }
        let values: Vec<f64> = points.iter().map(|p| p.value).collect();
        let (lsl, usl) = points
            .last()
            .map(|p| (p.lower, p.upper))
            .unwrap_or((None, None));
        let stats = spc::imr(&values, lsl, usl).ok_or_else(|| {
            SessionError::NotFound(format!(
                "spc {element}: {} stored value(s); a chart needs at least 2",
                points.len()
            ))
        })?;
        spc::chart_svg(element, unit, &points, &stats)
            .map_err(|e| SessionError::Device(format!("drawing the chart: {e}")))
    }
}

/// The factor from the store's unit of `element` (mm, or mm/m for taper) to `units`, and the
/// unit's name: mm or in; taper in mm/m or in/in (on diameter, as API 5B states it).
pub fn display_unit(element: &str, units: Units) -> (f64, &'static str) {
    match (element.starts_with("taper"), units) {
        (true, Units::Mm) => (1.0, "mm/m"),
        (true, Units::Inch) => (1e-3, "in/in"),
        (false, Units::Mm) => (1.0, "mm"),
        (false, Units::Inch) => (1.0 / 25.4, "in"),
    }
}

fn axis_word(s: &crate::driver::stage::AxisState) -> String {
    serde_json::to_value(s)
        .ok()
        .and_then(|v| v.get("state").and_then(|x| x.as_str()).map(str::to_string))
        .unwrap_or_else(|| format!("{s:?}"))
}

fn admission_view(sh: &Shared) -> AdmissionView {
    let mut v = AdmissionView {
        at: time::now(),
        ..AdmissionView::default()
    };
    let id = match inspect::sha256_file(&sh.calib_path) {
        Ok(id) => id,
        Err(e) => {
            v.blocked = true;
            v.reasons.push(e.to_string());
            return v;
        }
    };
    v.calibration_id = Some(id.clone());
    let Some(db) = &sh.opts.db else {
        v.blocked = true;
        v.reasons
            .push("no results store configured (--db FILE or [store] db)".into());
        return v;
    };
    let store = match inspect::open(db) {
        Ok(s) => s,
        Err(e) => {
            v.blocked = true;
            v.reasons.push(format!("store {}: {e}", db.display()));
            return v;
        }
    };
    v.checked = true;
    v.calibration = store.calibration(&id).ok().flatten();
    v.verification = store
        .latest_verification(&sh.rig.name, &v.at)
        .ok()
        .flatten();
    v.verification_due = v.verification.as_ref().and_then(|r| {
        time::plus(
            &r.at,
            Duration::from_secs_f64(sh.opts.policy.verification_interval_h * 3600.0),
        )
    });
    match store.admission(&sh.rig.name, &id, &v.at, &sh.opts.policy) {
        Ok(a) => {
            v.blocked = !a.refusals.is_empty();
            v.reasons = a.refusals;
        }
        Err(e) => {
            v.blocked = true;
            v.reasons.push(e.to_string());
        }
    }
    v
}

/// Polls the laser controller's status once a second while the live loop has it open.
fn status_thread(sh: &Shared) {
    while !sh.shutdown.load(Ordering::Acquire) {
        std::thread::sleep(Duration::from_millis(1000));
        let c = sh.laser.lock().ok().and_then(|g| g.clone());
        let Some(c) = c else { continue };
        if let Ok(st) = c.status() {
            let latched = c.latched();
            sh.update(|s| {
                s.laser.on = Some(st.laser_on);
                s.laser.interlock_open = Some(st.interlock_open);
                s.laser.temperature_c = Some(f64::from(st.temperature_centi_c) / 100.0);
                s.laser.faults = Some(st.faults);
                s.laser.latched = latched;
            });
        }
    }
}

fn rig_thread(sh: &Arc<Shared>) {
    while !sh.shutdown.load(Ordering::Acquire) {
        let job = sh.pending_job.lock().ok().and_then(|mut g| g.take());
        if let Some(job) = job {
            sh.update(|s| s.mode = "scanning".into());
            run_job(sh, job);
            sh.job_busy.store(false, Ordering::Release);
            continue;
        }
        let (mode, exposure) = {
            let s = sh.state();
            (s.laser.mode.clone(), s.exposure_us)
        };
        sh.stop_live.store(false, Ordering::Release);
        if mode == "off" {
            sh.update(|s| {
                s.mode = "idle".into();
                s.laser.on = Some(false);
            });
            while !sh.stop_live.load(Ordering::Acquire) && !sh.shutdown.load(Ordering::Acquire) {
                std::thread::sleep(Duration::from_millis(50));
            }
            continue;
        }
        if let Err(e) = run_live(sh, mode == "strobe", exposure) {
            sh.update(|s| {
                s.mode = "error".into();
                s.error = Some(e.to_string());
            });
            // Wait for a command (or a second) before trying again.
            let t0 = Instant::now();
            while !sh.stop_live.load(Ordering::Acquire)
                && !sh.shutdown.load(Ordering::Acquire)
                && t0.elapsed() < Duration::from_secs(2)
            {
                std::thread::sleep(Duration::from_millis(50));
            }
        }
    }
}

fn build_pipeline(sh: &Shared, thread: &str) -> Result<Pipeline, SessionError> {
    let calib = Calibration::load(&sh.calib_path)
        .map_err(|e| SessionError::Invalid(format!("--calib {}: {e}", sh.calib_path.display())))?;
    let nominal = thread_nominal(thread)?;
    Pipeline::new(&calib, &sh.rig, &nominal, PipelineOptions::default())
        .map_err(|e| SessionError::Device(format!("building the pipeline: {e}")))
}

fn run_live(sh: &Arc<Shared>, strobe: bool, exposure_us: Option<f64>) -> Result<(), SessionError> {
    let pipeline = build_pipeline(sh, &sh.opts.thread)?;
    let regions: Vec<RegionRect> = pipeline
        .regions()
        .regions
        .iter()
        .enumerate()
        .flat_map(|(v, faces)| {
            faces.iter().enumerate().map(move |(f, r)| RegionRect {
                view: v as u8,
                face: f as u8,
                x: r.x as u32,
                y: r.y as u32,
                width: r.width as u32,
                height: r.height as u32,
            })
        })
        .filter(|r| r.width > 0 && r.height > 0)
        .collect();
    let opts = RunOptions {
        camera: sh.opts.camera.clone(),
        laser: sh.opts.laser.clone(),
        frames: None,
        fps: sh.opts.fps,
        strobe: strobe.then(|| Strobe {
            trigger: TriggerSource::Software,
            ..Strobe::default()
        }),
        replay_loop: true,
        stats_every: Some(Duration::from_millis(1000)),
        ..RunOptions::default()
    };
    let tap_shared = sh.clone();
    let tap: FrameTap =
        Box::new(move |frame, pipe, out| tap_frame(&tap_shared.live, frame, pipe, out));
    let laser_shared = sh.clone();
    let hooks = RunHooks {
        tap: Some(tap),
        exposure_us,
        on_laser: Some(Box::new(move |c| {
            if let Ok(mut g) = laser_shared.laser.lock() {
                *g = Some(c);
            }
        })),
    };
    sh.live.clear();
    sh.update(|s| {
        s.mode = "live".into();
        s.error = None;
        s.regions = regions;
        s.live.runs += 1;
        s.live.accounting = Default::default();
    });
    let stop = &sh.stop_live;
    let mut lat = LatencyHistogram::default();
    let result = rig::run_with(&opts, pipeline, hooks, stop, &mut |ev| match ev {
        RunEvent::Frame(f) => {
            sh.live.frames.fetch_add(1, Ordering::AcqRel);
            lat.add(f.latency_us);
            // The last frame's number and latency only; the state's version moves with the
            // once-a-second statistics, not per frame.
            if let Ok(mut s) = sh.state.try_lock() {
                s.live.latency_us = Some(f.latency_us);
                s.live.last_frame = Some(f.frame());
            }
        }
        RunEvent::FrameError { .. } => {}
        RunEvent::Acquisition(ev) => rig::log_acquisition(&ev),
        RunEvent::Stats(st) => sh.update(|s| {
            s.live.accounting = st.accounting;
            s.live.measured = st.measured;
            s.live.passed = st.passed;
            s.live.laser_off_dropped = st.laser_off_dropped;
            s.live.errors = st.errors;
            s.live.latency_p50_us = lat.quantile(0.5);
            s.live.latency_p99_us = lat.quantile(0.99);
            s.live.latency_mean_us = lat.mean();
        }),
    });
    if let Ok(mut g) = sh.laser.lock() {
        *g = None;
    }
    let summary = result.map_err(|e| SessionError::Device(format!("live view: {e}")))?;
    sh.update(|s| {
        s.live.accounting = summary.stats.accounting;
        s.laser.on = Some(false);
        if let Some(cause) = &summary.laser_off {
            s.error = Some(format!("the laser went off by itself: {cause}"));
        }
    });
    if summary.laser_off.is_some() {
        // Do not switch it on again by itself: the technician decides.
        sh.update(|s| s.laser.mode = "off".into());
    }
    if summary.ended_by == "camera" && !sh.stop_live.load(Ordering::Acquire) {
        return Err(SessionError::Device("the camera ended".into()));
    }
    Ok(())
}

/// Latencies of a run in 50 µs bins up to 1 s (the last bin holds everything above).
struct LatencyHistogram {
    bins: Vec<u32>,
    n: u64,
    sum: f64,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        LatencyHistogram {
            bins: vec![0; 20_000],
            n: 0,
            sum: 0.0,
        }
    }
}

impl LatencyHistogram {
    const BIN_US: f64 = 50.0;

    fn add(&mut self, us: f64) {
        if !us.is_finite() || us < 0.0 {
            return;
        }
        let k = ((us / Self::BIN_US) as usize).min(self.bins.len() - 1);
        self.bins[k] += 1;
        self.n += 1;
        self.sum += us;
    }

    fn quantile(&self, q: f64) -> Option<f64> {
        if self.n == 0 {
            return None;
        }
        let want = (q * self.n as f64).ceil().max(1.0) as u64;
        let mut seen = 0u64;
        for (k, c) in self.bins.iter().enumerate() {
            seen += u64::from(*c);
            if seen >= want {
                return Some((k as f64 + 0.5) * Self::BIN_US);
            }
        }
        None
    }

    fn mean(&self) -> Option<f64> {
        (self.n > 0).then(|| self.sum / self.n as f64)
    }
}

/// The real-time thread's tap: copies a downscaled frame, its centrelines and profiles when a
/// reader asked for one, and the full frame when a grab is wanted. Never blocks.
fn tap_frame(slot: &LiveSlot, frame: &Frame, pipe: &Pipeline, out: &Measured) {
    if slot.grab_wanted.swap(false, Ordering::AcqRel) {
        if let Ok(mut g) = slot.grab.try_lock() {
            *g = Some((frame.meta().seq, frame.to_frame_image()));
        } else {
            slot.grab_wanted.store(true, Ordering::Release);
        }
    }
    if !slot.wanted.load(Ordering::Acquire) {
        return;
    }
    let m = frame.meta();
    let (w, h) = (m.width_px, m.height_px);
    let s = LIVE_SCALE;
    let (sw, shh) = (w / s, h / s);
    let mut grey = Vec::with_capacity((sw * shh) as usize);
    let mut histogram = vec![0u32; HISTOGRAM_BINS];
    let mut saturated = 0u32;
    let mut put = |v8: u8, grey: &mut Vec<u8>| {
        histogram[usize::from(v8) * HISTOGRAM_BINS / 256] += 1;
        saturated += u32::from(v8 == 255);
        grey.push(v8);
    };
    match frame.pixels() {
        Some(Pixels::Mono8(px)) => {
            for y in 0..shh {
                let row = (y * s) as usize * w as usize;
                for x in 0..sw {
                    let v = px.get(row + (x * s) as usize).copied().unwrap_or(0);
                    put(v, &mut grey);
                }
            }
        }
        Some(Pixels::Mono16(px)) => {
            let shift = m.pixel_format.bit_depth().saturating_sub(8);
            for y in 0..shh {
                let row = (y * s) as usize * w as usize;
                for x in 0..sw {
                    let v = px.get(row + (x * s) as usize).copied().unwrap_or(0);
                    put((v >> shift).min(255) as u8, &mut grey);
                }
            }
        }
        None => return,
    }
    let sampled = grey.len() as u32;
    let mut lines = Vec::new();
    let fs = s as f32;
    for (v, faces) in pipe.lines().iter().enumerate() {
        for (f, polys) in faces.iter().enumerate() {
            for p in polys {
                let step = (p.points.len() / 60).max(1);
                lines.push(LiveLine {
                    view: v as u8,
                    face: f as u8,
                    points: p
                        .points
                        .iter()
                        .step_by(step)
                        .map(|q| [q.u as f32 / fs, q.v as f32 / fs])
                        .collect(),
                });
            }
        }
    }
    let (report, fits) = match out {
        Measured::Frame(Ok(res)) => {
            let mut fits: [Option<&WallFit>; 4] = [None; 4];
            for sec in &res.sections {
                for (k, face) in sec.faces.iter().enumerate() {
                    if let Some(w) = sec.walls.get(k) {
                        fits[usize::from(*face) % 4] = Some(w);
                    }
                }
            }
            (
                Some(FrameReport::new(m.seq, res, 0.0)),
                fits.map(|f| f.map(FormParams::of)),
            )
        }
        _ => (None, [None; 4]),
    };
    let profiles = (0..4u8)
        .map(|face| {
            let pts = pipe.profile(face);
            let step = (pts.len() / 400).max(1);
            let fit = fits[usize::from(face)];
            WallProfile {
                face,
                points: pts
                    .iter()
                    .step_by(step)
                    .map(|p| [p[2] as f32, p[0].hypot(p[1]) as f32])
                    .collect(),
                fit: fit.map(|f| f.curve()).unwrap_or_default(),
                pitch_mm: fit.map(|f| f.pitch),
                thread_height_mm: fit.map(|f| f.height),
                rms_um: fit.map(|f| f.rms_um),
            }
        })
        .collect();
    slot.publish(LiveCapture {
        seq: m.seq,
        full: (w, h),
        small: (sw, shh),
        grey,
        histogram,
        saturated,
        sampled,
        lines,
        profiles,
        report,
        laser: m.laser,
        exposure_us: m.exposure_us,
    });
}

/// What the live measurement draws of a wall fit.
#[derive(Debug, Clone, Copy, PartialEq)]
struct FormParams {
    z_ref: f64,
    centre: f64,
    slope: f64,
    crest_z: f64,
    pitch: f64,
    crest_env: f64,
    root_env: f64,
    length: f64,
    height: f64,
    rms_um: f64,
}

impl FormParams {
    fn of(w: &WallFit) -> FormParams {
        FormParams {
            z_ref: w.z_ref_mm,
            centre: w.centre_radius_mm,
            slope: w.slope,
            crest_z: w.crest_z_mm,
            pitch: w.pitch_mm,
            crest_env: w.crest_envelope_mm,
            root_env: w.root_envelope_mm,
            length: w.length_mm,
            height: w.thread_height_mm,
            rms_um: w.rms_um,
        }
    }

    /// The sharp-V form (60° flanks: height 0.866 pitch) about the centre line, truncated at
    /// the fitted envelopes, on the fitted taper; 240 points over the wall's length.
    fn curve(&self) -> Vec<[f32; 2]> {
        if !(self.pitch.is_finite() && self.pitch > 0.0 && self.length.is_finite()) {
            return Vec::new();
        }
        let half_v = 0.433 * self.pitch;
        let sign = if self.crest_env >= self.centre {
            1.0
        } else {
            -1.0
        };
        let (lo, hi) = (
            self.crest_env.min(self.root_env),
            self.crest_env.max(self.root_env),
        );
        let n = 240;
        (0..=n)
            .map(|k| {
                let z = self.z_ref - self.length / 2.0 + self.length * f64::from(k) / f64::from(n);
                let phase = ((z - self.crest_z) / self.pitch).rem_euclid(1.0);
                let d = 2.0 * phase.min(1.0 - phase); // 0 at a crest apex, 1 at a root apex
                let r = sign * half_v * (1.0 - 2.0 * d);
                let taper = self.slope * (z - self.z_ref);
                let r = (self.centre + r).clamp(lo, hi) + taper;
                [z as f32, r as f32]
            })
            .collect()
    }
}

fn sanitize(p: &str) -> String {
    p.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

fn run_job(sh: &Arc<Shared>, job: StartInspection) {
    let thread = job.thread.clone().unwrap_or_else(|| sh.opts.thread.clone());
    let stamp = time::now().replace([':', '.'], "");
    let out = sh.opts.data_dir.join("scans").join(format!(
        "{stamp}-{}-{}",
        sanitize(&job.pipe_number),
        &uuid::Uuid::new_v4().to_string()[..8]
    ));
    if let Some(parent) = out.parent() {
        let _ = std::fs::create_dir_all(parent);
    }
    let Some(db) = sh.opts.db.clone() else {
        sh.update(|s| {
            if let Some(j) = &mut s.job {
                j.phase = "failed".into();
                j.error = Some("no results store".into());
            }
        });
        return;
    };
    let iopts = crate::app::station_record::options(
        &db,
        &sh.opts.policy,
        &job.pipe_number,
        &job.end,
        &job.operator,
        job.override_reason.clone(),
    );
    // Refused here, nothing is scanned.
    let admitted =
        match crate::app::inspect::admit_before_capture(&iopts, &sh.rig.name, &sh.calib_path) {
            Ok(a) => a,
            Err(e) => {
                let msg = format!("refused before the scan: {e}");
                sh.update(|s| {
                    if let Some(j) = &mut s.job {
                        j.phase = "failed".into();
                        j.error = Some(msg);
                    }
                });
                return;
            }
        };
    let plan = &sh.opts.scan;
    let mut so = ScanOptions::new(
        sh.opts.stage.clone(),
        sh.opts.camera.clone(),
        sh.opts.rig.clone(),
        out.clone(),
    );
    so.laser = Some(sh.opts.laser.clone());
    so.calib = Some(sh.calib_path.clone());
    so.thread = thread.clone();
    so.from_mm = plan.from_mm;
    so.to_mm = plan.to_mm;
    so.step_mm = plan.step_mm;
    so.frames_per_position = plan.frames_per_position;
    so.sim_pixel_scale = plan.sim_pixel_scale;
    so.sim_laser_dropouts = plan.sim_laser_dropouts.clone();
    so.max_tries = plan.max_tries;
    // The scan opens the stage itself: the session's is closed for it and opened again after.
    let held = sh.stage.lock().ok().and_then(|mut g| g.take());
    drop(held);
    let started = Instant::now();
    let summary = scan_live::scan(&so, &sh.job_stop, &mut |ev| match ev {
        ScanEvent::Moving { target_mm, .. } => {
            let t = *target_mm;
            sh.update(|s| {
                if let Some(j) = &mut s.job {
                    j.moving_to_mm = Some(t);
                }
            });
        }
        ScanEvent::Position(p) => {
            let done = PositionDone {
                position: p.position,
                z_mm: p.commanded_mm,
                frames: p.frames,
                measured: p.measured,
                wanted: plan.frames_per_position,
                tries: p.tries,
                retaken: p.retaken,
            };
            if done.measured < done.wanted {
                tracing::warn!(
                    "position {} (z {:.3} mm): {} of {} frames measured after {} tries",
                    done.position,
                    done.z_mm,
                    done.measured,
                    done.wanted,
                    done.tries
                );
            }
            sh.update(|s| {
                if let Some(j) = &mut s.job {
                    j.positions_done = done.position as usize + 1;
                    j.frames += u64::from(done.frames);
                    j.frames_rejected += u64::from(done.frames.saturating_sub(done.measured));
                    j.frames_retaken += u64::from(done.retaken);
                    j.positions_retaken += usize::from(done.tries > 1);
                    if done.measured < done.wanted {
                        j.positions_failed.push(done.clone());
                    }
                    j.positions.push(done);
                    j.moving_to_mm = None;
                }
            });
        }
    });
    tracing::info!(
        "inspection scan took {:.1} s",
        started.elapsed().as_secs_f64()
    );
    match crate::app::stages::open(&sh.opts.stage) {
        Ok(st) => {
            if let Ok(mut g) = sh.stage.lock() {
                *g = Some(st);
            }
        }
        Err(e) => sh.update(|s| s.stage.error = Some(format!("reopening the stage: {e}"))),
    }
    let summary = match summary {
        Ok(s) => s,
        Err(e) => {
            let msg = e.to_string();
            sh.update(|s| {
                if let Some(j) = &mut s.job {
                    j.phase = "failed".into();
                    j.error = Some(msg);
                }
            });
            return;
        }
    };
    sh.update(|s| {
        if let Some(j) = &mut s.job {
            j.phase = "recording".into();
        }
    });
    let scanned = sh.state().job.clone();
    let result = record_inspection(&iopts, &admitted, &job, &thread, &summary, scanned.as_ref());
    let stopped = summary.stopped.is_some();
    sh.update(|s| {
        if let Some(j) = &mut s.job {
            match &result {
                Ok(_) if stopped => {
                    j.phase = "stopped".into();
                    j.error = summary.stopped.clone();
                }
                Ok(_) => j.phase = "done".into(),
                Err(e) => {
                    j.phase = "failed".into();
                    j.error = Some(e.to_string());
                }
            }
        }
        if let Ok(r) = &result {
            s.result = Some(r.clone());
        }
    });
}

/// The stitching's notes and anomalies of a scan, in words.
fn connection_notes(summary: &ScanSummary) -> Vec<String> {
    let mut out = Vec::new();
    if let Some(e) = &summary.stitch_error {
        out.push(format!("not stitched: {e}"));
    }
    if let Some(c) = &summary.connection {
        out.extend(c.result.notes.iter().cloned());
        for a in &c.result.anomalies {
            out.push(format!(
                "anomaly at z {:.2} mm, azimuth {:.0}°: {} {:.3} mm",
                a.z_mm,
                a.azimuth_deg,
                if a.depth_mm >= 0.0 {
                    "dent"
                } else {
                    "material missing"
                },
                a.depth_mm.abs()
            ));
        }
    }
    out
}

/// Records the scan into the store and builds the result shown to the operator.
fn record_inspection(
    iopts: &inspect::InspectOptions,
    admitted: &inspect::Admitted,
    job: &StartInspection,
    thread: &str,
    summary: &ScanSummary,
    scanned: Option<&JobView>,
) -> Result<InspectionResult, SessionError> {
    let positions_failed = scanned
        .map(|j| j.positions_failed.clone())
        .unwrap_or_default();
    let short: Vec<String> = positions_failed.iter().map(short_position_note).collect();
    let rec = crate::app::station_record::record(iopts, admitted, thread, summary, &short)?;
    let unit = |e: &str| if e.starts_with("taper") { "mm/m" } else { "mm" }.to_string();
    let failing = rec
        .record
        .elements
        .iter()
        .filter(|e| e.pass == Some(false))
        .map(|e| FailingElement {
            element: e.element.clone(),
            value: e.value,
            lower: e.lower,
            upper: e.upper,
            z_mm: e.z_from_mm.zip(e.z_to_mm),
            unit: unit(&e.element),
        })
        .collect();
    let elements = rec
        .record
        .elements
        .iter()
        .filter(|e| e.z_from_mm.is_none() && e.position.is_none())
        .cloned()
        .collect();
    Ok(InspectionResult {
        format_version: format_version(),
        id: rec.stored.then(|| rec.record.uuid.clone()),
        pipe_number: job.pipe_number.clone(),
        end: job.end.clone(),
        thread: thread.to_string(),
        operator: job.operator.clone(),
        verdict: rec.record.verdict.as_str().into(),
        failing,
        elements,
        capture_dir: summary.out.display().to_string(),
        stopped: summary.stopped.clone(),
        notes: {
            let mut n = connection_notes(summary);
            n.extend(short.iter().cloned());
            n
        },
        report_url: rec
            .stored
            .then(|| format!("/api/inspections/{}/report", rec.record.uuid)),
        store_note: rec.note,
        frames_rejected: scanned.map_or(0, |j| j.frames_rejected),
        frames_retaken: scanned.map_or(0, |j| j.frames_retaken),
        positions_failed,
    })
}

/// The note of a position still short of measured frames after its tries.
fn short_position_note(p: &PositionDone) -> String {
    format!(
        "position {} at z {:.3} mm: {} of {} frames measured after {} tries: its frames are \
         rejected, the scan is incomplete there",
        p.position, p.z_mm, p.measured, p.wanted, p.tries
    )
}
