//! `threadgauge cameras`, `record` and `run`: the rig's devices and the live loop.

use crate::acquire::{AcqEvent, AcquireConfig, FramePath, Processed};
use crate::app::processor::{MeasureProcessor, Measured};
use crate::base::{now_iso8601, LaserState};
use crate::capture::{CameraInfo, CaptureWriter, FrameRecord, Manifest};
use crate::driver::camera::{
    self, CameraConfig, Frame, LaserLine, PixelFormat, TriggerEdge, TriggerInput, TriggerMode,
};
use crate::driver::laser::emulator::{Emulator, EmulatorConfig, EmulatorEvent};
use crate::driver::laser::host::LaserController;
use anyhow::{bail, Context};
use clap::Args;
use std::io::Write;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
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
    /// With `--laser emulator`: write the emulator's state changes as JSON lines to this file.
    #[arg(long)]
    pub emulator_json: Option<PathBuf>,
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
    /// Rig, calibration and thread form.
    #[command(flatten)]
    pub setup: super::measure::MeasureSetup,
    /// Stop after this many frames (default: run until Ctrl-C).
    #[arg(long)]
    pub frames: Option<u64>,
    /// Free-run frame rate, frames per second.
    #[arg(long)]
    pub fps: Option<f64>,
    /// Results as JSON lines.
    #[arg(long)]
    pub json: bool,
    /// Strobe the laser per frame: before each frame the controller's TRIGGER (laser strobe,
    /// then the camera trigger line after --trigger-delay-us), the camera in trigger mode.
    /// Without it the laser stays on for the whole run.
    #[arg(long)]
    pub strobe: bool,
    /// Strobe length, µs (default: trigger delay + exposure + 3000 µs of controller slack).
    #[arg(long)]
    pub strobe_us: Option<u32>,
    /// Delay from the strobe's start to the camera trigger line, µs.
    #[arg(long, default_value_t = 100)]
    pub trigger_delay_us: u32,
    /// Camera trigger with --strobe: `hardware` (the controller's line into Line0, rising edge)
    /// or `software` (the host triggers the camera after the controller acknowledged).
    #[arg(long, default_value = "hardware")]
    pub trigger: String,
    /// With --strobe: every Nth frame (the first included) is exposed with the laser off and
    /// becomes the background subtracted from the frames after it.
    #[arg(long)]
    pub dark_every: Option<u64>,
    /// With `--laser emulator`: write the emulator's state changes as JSON lines to this file.
    #[arg(long)]
    pub emulator_json: Option<PathBuf>,
    /// Replay cameras: `recorded` (at the recorded timestamps) or `fast` (as fast as the
    /// camera is read: frames processing cannot take are dropped and counted); --fps sets a
    /// fixed rate instead.
    #[arg(long, value_enum, default_value_t = ReplayPace::Recorded)]
    pub replay_pace: ReplayPace,
    /// Replay cameras: start again from the first frame after the last (until --frames or
    /// Ctrl-C).
    #[arg(long)]
    pub replay_loop: bool,
}

/// Pacing of a replayed capture in `run`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ReplayPace {
    /// At the recorded timestamps.
    Recorded,
    /// As fast as the camera is read.
    Fast,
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
    let list = crate::app::cameras::registry()
        .enumerate()
        .context("enumerating cameras")?;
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

/// The laser for a session: a controller on a port, or one on an emulator started here (whose
/// events are relayed: logged as JSON lines, and its camera line wired to a camera input).
pub(super) struct Laser {
    /// The controller.
    pub(super) controller: Arc<LaserController>,
    emulator: Option<Emulator>,
    relay: Option<JoinHandle<std::io::Result<()>>>,
}

/// What an emulated controller is connected to.
#[derive(Default)]
pub(super) struct EmulatorWiring {
    /// Its JSON event log.
    json: Option<PathBuf>,
    /// The camera input its trigger line drives.
    camera_input: Option<TriggerInput>,
}

impl Laser {
    /// Switches the laser off, closes the controller (and emulator) and ends the relay.
    pub(super) fn close(mut self) -> anyhow::Result<()> {
        let off = self.controller.off().context("switching the laser off");
        drop(self.controller);
        drop(self.emulator.take());
        if let Some(h) = self.relay.take() {
            h.join()
                .map_err(|_| anyhow::anyhow!("emulator relay panicked"))?
                .context("writing the emulator's JSON log")?;
        }
        off
    }
}

/// Opens the laser controller on `port`, or on an emulator started here for `emulator`.
pub(super) fn open_laser(port: &str, wiring: EmulatorWiring) -> anyhow::Result<Laser> {
    if port == "emulator" {
        let emu = Emulator::start(EmulatorConfig::default())
            .context("starting the laser controller emulator")?;
        let log = match &wiring.json {
            Some(p) => Some(std::io::BufWriter::new(
                std::fs::File::create(p)
                    .with_context(|| format!("creating emulator log {}", p.display()))?,
            )),
            None => None,
        };
        let relay = relay_emulator(emu.events().clone(), wiring.camera_input, log)?;
        let path = emu.port_path();
        let controller = LaserController::open(&path)
            .with_context(|| format!("opening emulated laser controller {}", path.display()))?;
        Ok(Laser {
            controller: Arc::new(controller),
            emulator: Some(emu),
            relay: Some(relay),
        })
    } else {
        if wiring.json.is_some() {
            bail!("--emulator-json needs --laser emulator (a real controller has no event log)");
        }
        let controller = LaserController::open(port)
            .with_context(|| format!("opening laser controller {port}"))?;
        Ok(Laser {
            controller: Arc::new(controller),
            emulator: None,
            relay: None,
        })
    }
}

/// Relays the emulator's events until it stops: each one to the JSON log, and each camera
/// trigger-line edge to the camera input with the laser light at that instant (the events come
/// in the emulator's order, so the light is exact whatever the relay's own delay).
fn relay_emulator(
    events: crossbeam_channel::Receiver<EmulatorEvent>,
    camera_input: Option<TriggerInput>,
    mut log: Option<std::io::BufWriter<std::fs::File>>,
) -> anyhow::Result<JoinHandle<std::io::Result<()>>> {
    std::thread::Builder::new()
        .name("laser-relay".into())
        .spawn(move || {
            let mut light = LaserState::Off;
            for ev in events.iter() {
                match &ev {
                    EmulatorEvent::Laser { on, .. } => {
                        light = if *on { LaserState::On } else { LaserState::Off };
                    }
                    EmulatorEvent::CameraTrigger { .. } => {
                        if let Some(input) = &camera_input {
                            input.fire(light);
                        }
                    }
                    _ => {}
                }
                if let Some(w) = log.as_mut() {
                    writeln!(w, "{}", ev.to_json())?;
                }
            }
            if let Some(w) = log.as_mut() {
                w.flush()?;
            }
            Ok(())
        })
        .context("starting the emulator relay thread")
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
    if args.emulator_json.is_some() && args.laser.as_deref() != Some("emulator") {
        bail!("--emulator-json needs --laser emulator");
    }
    enable_fake(args.fake);
    let pixel_format = match args.bit_depth {
        None => None,
        Some(b) => Some(
            PixelFormat::from_bit_depth(b)
                .with_context(|| format!("--bit-depth {b}: expected 8, 12 or 16"))?,
        ),
    };
    let mut cam = crate::app::cameras::registry().open(&args.camera)?;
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
            let wiring = EmulatorWiring {
                json: args.emulator_json.clone(),
                camera_input: None,
            };
            let l = open_laser(p, wiring)?;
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
    let laser_closed = laser.map(Laser::close).transpose();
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
    laser_closed?;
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
    let pipeline = args.setup.pipeline()?;
    if args.dark_every.is_some() && !args.strobe {
        bail!("--dark-every needs --strobe (the laser is switched per frame only when strobed)");
    }
    if args.dark_every == Some(0) {
        bail!("--dark-every 0: expected a frame count of at least 1");
    }
    let software = match args.trigger.as_str() {
        "hardware" => false,
        "software" => true,
        t => bail!("--trigger {t}: expected hardware or software"),
    };
    let trigger = match (args.strobe, software) {
        (false, _) => TriggerMode::FreeRun,
        (true, false) => TriggerMode::Hardware {
            line: "Line0".into(),
            edge: TriggerEdge::Rising,
        },
        (true, true) => TriggerMode::Software,
    };
    let replay_options = camera::replay::ReplayOptions {
        pacing: match args.replay_pace {
            ReplayPace::Recorded => camera::replay::Pacing::Recorded,
            ReplayPace::Fast => camera::replay::Pacing::AsFastAsPossible,
        },
        looping: args.replay_loop,
        ..camera::replay::ReplayOptions::default()
    };
    let mut cam = crate::app::cameras::registry().open_with(&args.camera, replay_options)?;
    let settings = cam
        .configure(&CameraConfig {
            frame_rate_hz: args.fps,
            trigger: trigger.clone(),
            ..CameraConfig::default()
        })
        .with_context(|| format!("configuring camera {} ({trigger:?})", args.camera))?;
    let laser_line = LaserLine::new(LaserState::Unknown);
    cam.attach_laser(laser_line.clone());
    let mut wiring = EmulatorWiring {
        json: args.emulator_json.clone(),
        camera_input: None,
    };
    if args.strobe && !software && args.laser == "emulator" {
        // The emulated controller's camera line drives the camera's trigger input, if the
        // camera has one that is not a physical wire (sim); others must be wired for real.
        let input = TriggerInput::default();
        if cam.attach_trigger_input(input.clone()).is_ok() {
            wiring.camera_input = Some(input);
        }
    }
    let laser = open_laser(&args.laser, wiring)?;
    let hook: Option<crate::acquire::TriggerHook> = if args.strobe {
        let delay_us = args.trigger_delay_us;
        let strobe_us = args
            .strobe_us
            .unwrap_or_else(|| delay_us + settings.exposure_us.ceil() as u32 + 3000);
        if f64::from(strobe_us) < f64::from(delay_us) + settings.exposure_us {
            bail!(
                "--strobe-us {strobe_us} does not cover the exposure: the camera line fires after \
                 {delay_us} us and exposes for {} us",
                settings.exposure_us
            );
        }
        laser
            .controller
            .off()
            .context("switching the laser off for strobing")?;
        let controller = laser.controller.clone();
        let line = laser_line.clone();
        let dark_every = args.dark_every;
        Some(Box::new(move |k: u64| {
            // The strobe covers the exposure by construction, so a frame triggered by an
            // acknowledged strobe was exposed with the laser on; a dark frame's TRIGGER has no
            // strobe (camera line only).
            let dark = dark_every.is_some_and(|n| k.is_multiple_of(n));
            line.set(LaserState::Off);
            controller
                .trigger(delay_us, if dark { 0 } else { strobe_us })
                .map_err(|e| format!("frame {k}: laser TRIGGER: {e}"))?;
            if !dark {
                line.set(LaserState::On);
            }
            Ok(())
        }))
    } else {
        laser.controller.on().context("switching the laser on")?;
        laser_line.set(LaserState::On);
        None
    };

    // The real-time thread measures each pooled frame in place (no copy, no allocation by the
    // frame path); results go back over the frame path's results channel.
    let processor = if args.dark_every.is_some() {
        MeasureProcessor::with_dark_frames(pipeline)
    } else {
        MeasureProcessor::new(pipeline)
    };
    let path = FramePath::start(
        cam,
        processor,
        AcquireConfig {
            max_frames: args.frames,
            // Two frames in flight at most: when the pipeline is slower than the camera, the
            // newest frame is dropped rather than results going stale behind a long queue.
            channel_capacity: 2,
            frame_timeout: Duration::from_secs(5),
            software_trigger: args.strobe && software,
            ..AcquireConfig::default()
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
    let interrupted = Arc::new(AtomicBool::new(false));
    let _ = signal_hook::flag::register(signal_hook::consts::SIGINT, interrupted.clone());
    let print = |r: Processed<Measured>| {
        let laser = serde_json::to_value(r.meta.laser).unwrap_or_default();
        match r.output {
            Measured::Frame(Ok(res)) if args.json => {
                let mut v = super::measure::frame_json(r.meta.seq, &res, 0.0);
                if let Some(o) = v.as_object_mut() {
                    o.insert("laser".into(), laser);
                }
                println!("{v}");
            }
            Measured::Frame(Ok(res)) => println!(
                "{} (laser {})",
                super::measure::frame_text(r.meta.seq, &res),
                laser.as_str().unwrap_or("?")
            ),
            Measured::Background(Ok(())) if args.json => println!(
                "{}",
                serde_json::json!({"frame": r.meta.seq, "laser": laser, "background": true})
            ),
            Measured::Background(Ok(())) => {
                println!("frame {}: laser off, new background", r.meta.seq)
            }
            Measured::Frame(Err(e)) | Measured::Background(Err(e)) => {
                eprintln!("frame {}: {e}", r.meta.seq)
            }
        }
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
    laser.close()?;
    eprintln!("{report}");
    Ok(())
}
