//! `threadgauge cameras`, `record` and `run`: the rig's devices and the live loop.

use crate::acquire::{AcqEvent, AcquireConfig, FramePath};
use crate::capture::{now_iso8601, CameraInfo, CaptureWriter, FrameRecord, LaserState, Manifest};
use crate::driver::camera::{self, CameraConfig, Frame, LaserLine, PixelFormat};
use crate::driver::laser::emulator::{Emulator, EmulatorConfig};
use crate::driver::laser::host::LaserController;
use anyhow::{bail, Context};
use clap::Args;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Arguments of `cameras`.
#[derive(Debug, Args)]
pub struct CamerasArgs {
    /// One JSON object per camera (id, backend, vendor, model, serial), one per line.
    #[arg(long)]
    pub json: bool,
    /// Also list libaravis's in-process Fake camera (genicam backend).
    #[arg(long)]
    pub fake: bool,
}

/// Arguments of `record`.
#[derive(Debug, Args)]
pub struct RecordArgs {
    /// Camera id: genicam:<aravis id>, v4l2:<path>, replay:<dir> or sim.
    #[arg(long)]
    pub camera: String,
    /// Laser controller port (serial device), or `emulator` for an emulated controller.
    #[arg(long)]
    pub laser: Option<String>,
    /// Number of frames to record.
    #[arg(long)]
    pub frames: u64,
    /// Output capture directory (must not hold a capture).
    #[arg(long)]
    pub out: PathBuf,
    /// Exposure time, µs.
    #[arg(long)]
    pub exposure_us: Option<f64>,
    /// Gain, dB.
    #[arg(long)]
    pub gain_db: Option<f64>,
    /// Frame rate, frames per second.
    #[arg(long)]
    pub fps: Option<f64>,
    /// Pixel bit depth: 8, 12 or 16.
    #[arg(long)]
    pub bit_depth: Option<u8>,
    /// Enable libaravis's in-process Fake camera (genicam backend).
    #[arg(long)]
    pub fake: bool,
}

/// Arguments of `run`.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// Camera id: genicam:<aravis id>, v4l2:<path>, replay:<dir> or sim.
    #[arg(long)]
    pub camera: String,
    /// Laser controller port, or `emulator`.
    #[arg(long)]
    pub laser: String,
    /// Rig file (TOML).
    #[arg(long)]
    pub rig: PathBuf,
    /// Calibration file (JSON).
    #[arg(long)]
    pub calib: PathBuf,
    /// Thread form measured: api-10rd or api-8rd.
    #[arg(long, default_value = "api-10rd")]
    pub thread: String,
    /// Stop after this many frames (default: run until Ctrl-C).
    #[arg(long)]
    pub frames: Option<u64>,
    /// Free-run frame rate, frames per second.
    #[arg(long)]
    pub fps: Option<f64>,
    /// Results as JSON lines.
    #[arg(long)]
    pub json: bool,
}

/// Enables libaravis's in-process Fake camera when asked (genicam backend).
#[cfg(feature = "genicam")]
pub(super) fn enable_fake(fake: bool) {
    if fake {
        camera::genicam::enable_fake_interface();
    }
}

/// Enables libaravis's in-process Fake camera when asked (genicam backend).
#[cfg(not(feature = "genicam"))]
pub(super) fn enable_fake(fake: bool) {
    if fake {
        eprintln!("warning: --fake needs the genicam feature; ignored");
    }
}

/// Runs `cameras`.
pub fn run_cameras(args: CamerasArgs) -> anyhow::Result<()> {
    enable_fake(args.fake);
    let list = camera::enumerate().context("enumerating cameras")?;
    for d in &list {
        if args.json {
            println!("{}", serde_json::to_string(d)?);
        } else {
            println!(
                "{:<40} {:<8} {:<20} {:<24} {}",
                d.id, d.backend, d.vendor, d.model, d.serial
            );
        }
    }
    Ok(())
}

/// The laser for a session: a controller on a port, or one on an emulator started here.
pub(super) struct Laser {
    /// The controller.
    pub(super) controller: LaserController,
    _emulator: Option<Emulator>,
}

/// Opens the laser controller on `port`, or on an emulator started here for `emulator`.
pub(super) fn open_laser(port: &str) -> anyhow::Result<Laser> {
    if port == "emulator" {
        let emu = Emulator::start(EmulatorConfig::default())
            .context("starting the laser controller emulator")?;
        let path = emu.port_path();
        let controller = LaserController::open(&path)
            .with_context(|| format!("opening emulated laser controller {}", path.display()))?;
        Ok(Laser {
            controller,
            _emulator: Some(emu),
        })
    } else {
        let controller = LaserController::open(port)
            .with_context(|| format!("opening laser controller {port}"))?;
        Ok(Laser {
            controller,
            _emulator: None,
        })
    }
}

/// Runs `record`.
pub fn run_record(args: RecordArgs) -> anyhow::Result<()> {
    if args.out.join("manifest.json").exists() || args.out.join("frames").exists() {
        bail!(
            "{} already holds a capture: refusing to overwrite recorded data",
            args.out.display()
        );
    }
    if args.frames == 0 {
        bail!("--frames must be at least 1");
    }
    enable_fake(args.fake);
    let pixel_format = match args.bit_depth {
        None => None,
        Some(b) => Some(
            PixelFormat::from_bit_depth(b)
                .with_context(|| format!("--bit-depth {b}: expected 8, 12 or 16"))?,
        ),
    };
    let mut cam = camera::open(&args.camera)?;
    let settings = cam.configure(&CameraConfig {
        exposure_us: args.exposure_us,
        gain_db: args.gain_db,
        pixel_format,
        frame_rate_hz: args.fps,
        ..CameraConfig::default()
    })?;
    let laser_line = LaserLine::new(LaserState::Unknown);
    cam.attach_laser(laser_line.clone());
    let laser = match &args.laser {
        Some(p) => {
            let l = open_laser(p)?;
            l.controller.on().context("switching the laser on")?;
            laser_line.set(LaserState::On);
            Some(l)
        }
        None => None,
    };

    let manifest = Manifest {
        format_version: crate::capture::CAPTURE_FORMAT_VERSION,
        source: "record".into(),
        created: now_iso8601(),
        rig: None,
        camera: CameraInfo {
            id: args.camera.clone(),
            width_px: settings.width_px,
            height_px: settings.height_px,
            bit_depth: settings.pixel_format.bit_depth(),
            exposure_us: settings.exposure_us,
            gain_db: settings.gain_db,
        },
        thread: None,
        target: None,
        frames: Vec::new(),
        frames_failed: 0,
        complete: false,
    };
    let writer = CaptureWriter::create(&args.out, manifest)?;
    let writer = Arc::new(Mutex::new(Some(writer)));
    let write_errors = Arc::new(Mutex::new(Vec::<String>::new()));
    let t0 = Instant::now();
    let w = writer.clone();
    let errs = write_errors.clone();
    // The processing thread is the writer thread: PNG encoding of each frame happens there,
    // and frames it cannot keep up with are dropped by the frame path and counted below.
    let processor = move |f: &Frame| {
        let m = f.meta();
        let rec = FrameRecord {
            seq: m.seq,
            file: String::new(),
            timestamp_us: m.host_timestamp.saturating_duration_since(t0).as_micros() as u64,
            device_timestamp_ns: m.device_timestamp_ns,
            exposure_us: m.exposure_us,
            laser: m.laser,
            probe_rotation_deg: m.probe_rotation_deg,
        };
        let img = f.to_frame_image();
        if let Ok(mut g) = w.lock() {
            if let Some(wr) = g.as_mut() {
                if let Err(e) = wr.add_frame(&img, rec) {
                    if let Ok(mut v) = errs.lock() {
                        v.push(e.to_string());
                    }
                }
            }
        }
    };
    let path = FramePath::start(
        cam,
        processor,
        AcquireConfig {
            max_frames: Some(args.frames),
            channel_capacity: 8,
            frame_timeout: Duration::from_secs(2),
            ..AcquireConfig::default()
        },
        None,
    )?;
    let interrupted = Arc::new(AtomicBool::new(false));
    let _ = signal_hook::flag::register(signal_hook::consts::SIGINT, interrupted.clone());
    while !path.acquisition_finished() && !interrupted.load(Ordering::Relaxed) {
        for ev in path.events().try_iter() {
            report_event(&ev);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    for ev in path.events().try_iter() {
        report_event(&ev);
    }
    let (_, report) = path.stop();
    if let Some(l) = &laser {
        let _ = l.controller.off();
    }
    let mut g = writer
        .lock()
        .map_err(|_| anyhow::anyhow!("capture writer poisoned"))?;
    let mut wr = g.take().context("capture writer missing")?;
    for _ in 0..report.dropped() {
        wr.count_failed()?;
    }
    let manifest = wr.finish()?;
    eprintln!("{report}");
    let errs = write_errors.lock().map(|v| v.clone()).unwrap_or_default();
    for e in errs.iter().take(5) {
        eprintln!("write error: {e}");
    }
    println!(
        "recorded {} frames to {} ({} could not be written)",
        manifest.frames.len(),
        args.out.display(),
        manifest.frames_failed
    );
    Ok(())
}

fn report_event(ev: &AcqEvent) {
    match ev {
        AcqEvent::DeviceLost(m) => eprintln!("error: {m}"),
        AcqEvent::Reconnected(m) => eprintln!("{m}"),
        AcqEvent::CameraError(m) => eprintln!("camera error: {m}"),
        AcqEvent::Ended(m) => eprintln!("{m}"),
    }
}

/// Runs `run`: laser on, camera free-running, every frame measured in the real-time thread.
pub fn run_rig(args: RunArgs) -> anyhow::Result<()> {
    let rig = crate::optics::rig::Rig::load(&args.rig)?;
    let calib = crate::calib::model::Calibration::load(&args.calib)?;
    let nominal = super::measure::thread_nominal(&args.thread)?;
    let mut pipeline = crate::vision::pipeline::Pipeline::new(
        &calib,
        &rig,
        &nominal,
        crate::vision::pipeline::PipelineOptions::default(),
    )
    .with_context(|| {
        format!(
            "setting up the measurement for rig {} and calibration {}",
            args.rig.display(),
            args.calib.display()
        )
    })?;
    let mut cam = camera::open(&args.camera)?;
    cam.configure(&CameraConfig {
        frame_rate_hz: args.fps,
        ..CameraConfig::default()
    })?;
    let laser_line = LaserLine::new(LaserState::Unknown);
    cam.attach_laser(laser_line.clone());
    let laser = open_laser(&args.laser)?;
    laser.controller.on().context("switching the laser on")?;
    laser_line.set(LaserState::On);

    // The real-time thread measures; results go back over the frame path's results channel.
    let processor = move |f: &Frame| pipeline.measure_frame(&f.to_frame_image());
    let path = FramePath::start(
        cam,
        processor,
        AcquireConfig {
            max_frames: args.frames,
            channel_capacity: 4,
            frame_timeout: Duration::from_secs(5),
            ..AcquireConfig::default()
        },
        None,
    );
    let path = match path {
        Ok(p) => p,
        Err(e) => {
            let _ = laser.controller.off();
            return Err(e.into());
        }
    };
    let interrupted = Arc::new(AtomicBool::new(false));
    let _ = signal_hook::flag::register(signal_hook::consts::SIGINT, interrupted.clone());
    let print = |r: crate::acquire::Processed<
        Result<crate::vision::pipeline::FrameResult, crate::vision::pipeline::FrameError>,
    >| match r.output {
        Ok(res) if args.json => println!("{}", super::measure::frame_json(r.meta.seq, &res, 0.0)),
        Ok(res) => println!("{}", super::measure::frame_text(r.meta.seq, &res)),
        Err(e) => eprintln!("frame {}: {e}", r.meta.seq),
    };
    while !path.acquisition_finished() && !interrupted.load(Ordering::Relaxed) {
        for ev in path.events().try_iter() {
            report_event(&ev);
        }
        while let Ok(r) = path.results().recv_timeout(Duration::from_millis(50)) {
            print(r);
        }
    }
    // Frames already queued are still measured: drain until the processing thread goes quiet.
    let deadline = Instant::now() + Duration::from_secs(10);
    while Instant::now() < deadline {
        match path.results().recv_timeout(Duration::from_millis(500)) {
            Ok(r) => print(r),
            Err(_) => break,
        }
    }
    for ev in path.events().try_iter() {
        report_event(&ev);
    }
    let (_, report) = path.stop();
    laser.controller.off().context("switching the laser off")?;
    eprintln!("{report}");
    Ok(())
}
