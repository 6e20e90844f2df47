//! `threadgauge cameras`, `record` and `run`: the rig's devices and the live loop.

use super::progress::Progress;
use crate::app::record::{self, RecordEvent, RecordOptions, RecordSummary};
use crate::app::rig::{self, RunEvent, RunOptions, Strobe, TriggerSource};
use anyhow::{bail, Context};
use clap::Args;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;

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
    /// Print the summary as one JSON object (docs/output-rig.md).
    #[arg(long)]
    pub json: bool,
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
    /// Real-time scheduling: pin the processing thread and the pipeline's worker to their own
    /// cores at SCHED_FIFO (where the OS permits; said on stderr if it refuses).
    #[arg(long)]
    pub realtime: bool,
}

/// Pacing of a replayed capture in `run`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ReplayPace {
    /// At the recorded timestamps.
    Recorded,
    /// As fast as the camera is read.
    Fast,
}

/// A live status line on stderr with a message (the run's statistics, the coverage of a
/// calibration session): drawn only where `cli::progress` draws its bars (stdout a terminal,
/// no `--json`), hidden otherwise.
pub(super) fn live_bar(json: bool, len: Option<u64>) -> ProgressBar {
    let bar = match len {
        Some(n) => ProgressBar::with_draw_target(Some(n), ProgressDrawTarget::hidden()),
        None => ProgressBar::hidden(),
    };
    if super::progress::visible(json) {
        bar.set_draw_target(ProgressDrawTarget::stderr());
        let template = if len.is_some() {
            "[{bar:30}] {pos}/{len} {msg}"
        } else {
            "{spinner} {pos} frames {msg}"
        };
        if let Ok(style) = ProgressStyle::with_template(template) {
            bar.set_style(style.progress_chars("#>-"));
        }
        bar.enable_steady_tick(Duration::from_millis(200));
    }
    bar
}

/// A stop flag set by Ctrl-C.
pub(super) fn ctrl_c_flag() -> Arc<AtomicBool> {
    let stop = Arc::new(AtomicBool::new(false));
    if let Err(e) = signal_hook::flag::register(signal_hook::consts::SIGINT, stop.clone()) {
        tracing::warn!("cannot install the Ctrl-C handler: {e}");
    }
    stop
}

/// Runs `cameras`.
pub fn run_cameras(args: CamerasArgs) -> anyhow::Result<()> {
    let list = rig::list_cameras(args.fake).context("enumerating cameras")?;
    for d in &list.cameras {
        if args.json {
            outln!("{}", serde_json::to_string(d)?);
        } else {
            outln!(
                "{:<40} {:<8} {:<20} {:<24} {}",
                d.id,
                d.backend,
                d.vendor,
                d.model,
                d.serial
            );
        }
    }
    Ok(())
}

/// Runs `record`.
pub fn run_record(args: RecordArgs) -> anyhow::Result<()> {
    let opts = RecordOptions {
        camera: args.camera.clone(),
        laser: args.laser.clone(),
        frames: args.frames,
        out: args.out.clone(),
        exposure_us: args.exposure_us,
        gain_db: args.gain_db,
        fps: args.fps,
        bit_depth: args.bit_depth,
        fake: args.fake,
        emulator_json: args.emulator_json.clone(),
    };
    let stop = ctrl_c_flag();
    let bar = Progress::bar(args.frames, "frames written", args.json);
    let summary = record::record(&opts, &stop, &mut |ev| match ev {
        RecordEvent::Progress(p) => bar.set(p.written),
        RecordEvent::Acquisition(ev) => rig::log_acquisition(&ev),
    });
    bar.finish();
    let summary = summary?;
    print_record(&summary, args.json)
}

fn print_record(s: &RecordSummary, json: bool) -> anyhow::Result<()> {
    // The frame path's report stays on stderr: it is the run's diagnostics.
    eprintln!("{}", s.report);
    for e in &s.write_errors {
        eprintln!("write error: {e}");
    }
    if json {
        outln!("{}", serde_json::to_string(s)?);
    } else {
        outln!(
            "recorded {} frames to {} ({} could not be written, {} dropped by the writer)",
            s.frames_recorded,
            s.out.display(),
            s.frames_failed,
            s.dropped_writer
        );
        if let Some(e) = &s.first_error {
            outln!("first write error: {e}");
        }
    }
    Ok(())
}

/// The rig loop's options from the command line.
fn run_options(args: &RunArgs) -> anyhow::Result<RunOptions> {
    if args.dark_every.is_some() && !args.strobe {
        bail!("--dark-every needs --strobe (the laser is switched per frame only when strobed)");
    }
    let trigger = match args.trigger.as_str() {
        "hardware" => TriggerSource::Hardware,
        "software" => TriggerSource::Software,
        t => bail!("--trigger {t}: expected hardware or software"),
    };
    Ok(RunOptions {
        camera: args.camera.clone(),
        laser: args.laser.clone(),
        frames: args.frames,
        fps: args.fps,
        strobe: args.strobe.then_some(Strobe {
            strobe_us: args.strobe_us,
            trigger_delay_us: args.trigger_delay_us,
            trigger,
            dark_every: args.dark_every,
        }),
        emulator_json: args.emulator_json.clone(),
        replay_pace: match args.replay_pace {
            ReplayPace::Recorded => rig::ReplayPace::Recorded,
            ReplayPace::Fast => rig::ReplayPace::Fast,
        },
        replay_loop: args.replay_loop,
        realtime: args.realtime,
        keep_frames: false,
        stats_every: Some(Duration::from_secs(1)),
    })
}

/// Runs `run`: laser on (or strobed), camera, every frame measured in the real-time thread.
pub fn run_rig(args: RunArgs) -> anyhow::Result<()> {
    let pipeline = args.setup.pipeline()?;
    let opts = run_options(&args)?;
    let stop = ctrl_c_flag();
    let bar = live_bar(args.json, args.frames);
    let mut write_err: Option<std::io::Error> = None;
    let summary = rig::run(&opts, pipeline, &stop, &mut |ev| match ev {
        RunEvent::Frame(f) => {
            let line = if args.json {
                serde_json::to_string(&f).map_err(std::io::Error::from)
            } else {
                Ok(f.text())
            };
            let written =
                line.and_then(|l| bar.suspend(|| crate::cli::write_line(format_args!("{l}"))));
            if let (Err(e), None) = (written, &write_err) {
                // Nobody reads the results any more (e.g. `| head`): stop the run cleanly.
                stop.store(true, std::sync::atomic::Ordering::SeqCst);
                write_err = Some(e);
            }
            bar.inc(1);
        }
        RunEvent::FrameError { frame, message } => {
            bar.suspend(|| eprintln!("frame {frame}: {message}"));
            bar.inc(1);
        }
        RunEvent::Acquisition(ev) => bar.suspend(|| rig::log_acquisition(&ev)),
        RunEvent::Stats(s) => bar.set_message(format!(
            "{} measured, {} dropped, {:.1} fps{}",
            s.measured,
            s.accounting.dropped,
            s.accounting.fps,
            s.pitch_mm
                .map(|p| format!(", pitch {:.4} mm", p.mean))
                .unwrap_or_default()
        )),
    });
    bar.finish_and_clear();
    let summary = summary?;
    if let Some(e) = write_err {
        return Err(anyhow::Error::new(e).context("writing the results"));
    }
    // The frame path's report (frame accounting, latencies) goes to stderr, after the results.
    eprintln!("{}", summary.report);
    Ok(())
}
