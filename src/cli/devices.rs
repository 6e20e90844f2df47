//! `threadgauge cameras`, `record` and `run`: the rig's devices and the live loop.

use super::args;
use super::progress::Progress;
use crate::app::config::Config;
use crate::app::inspect;
use crate::app::laser::{TriggerFailures, MAX_TRIGGER_FAILURES_IN_A_ROW};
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
    /// Camera id: genicam:<aravis id>, v4l2:<path>, replay:<dir> or sim (default: the config
    /// file's devices.camera).
    #[arg(long, value_parser = args::non_empty_string)]
    pub camera: Option<String>,
    /// Laser controller port (serial device), or `emulator` for an emulated controller
    /// (default: the config file's devices.laser; none: record without switching the laser).
    #[arg(long, value_parser = args::non_empty_string)]
    pub laser: Option<String>,
    /// Number of frames to record (at least 1).
    #[arg(long, value_parser = args::count, allow_negative_numbers = true)]
    pub frames: u64,
    /// Output capture directory (must not hold a capture).
    #[arg(long, value_parser = args::non_empty_path)]
    pub out: PathBuf,
    /// Exposure time, µs (greater than 0, at most 1e7).
    #[arg(long, value_parser = args::exposure_us, allow_negative_numbers = true)]
    pub exposure_us: Option<f64>,
    /// Gain, dB (-20 to 60).
    #[arg(long, value_parser = args::gain_db, allow_hyphen_values = true)]
    pub gain_db: Option<f64>,
    /// Frame rate, frames per second (0.01 to 100000).
    #[arg(long, value_parser = args::fps, allow_negative_numbers = true)]
    pub fps: Option<f64>,
    /// Pixel bit depth: 8, 12 or 16.
    #[arg(long, value_parser = args::bit_depth, allow_negative_numbers = true)]
    pub bit_depth: Option<u8>,
    /// Enable libaravis's in-process Fake camera (genicam backend).
    #[arg(long)]
    pub fake: bool,
    /// With `--laser emulator`: write the emulator's state changes as JSON lines to this file
    /// (an existing file is kept unless --force).
    #[arg(long, value_parser = args::non_empty_path)]
    pub emulator_json: Option<PathBuf>,
    /// Replace an existing --emulator-json file.
    #[arg(long)]
    pub force: bool,
    /// Print the summary as one JSON object (docs/output-rig.md).
    #[arg(long)]
    pub json: bool,
}

/// Arguments of `run`.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// Camera id: genicam:<aravis id>, v4l2:<path>, replay:<dir> or sim (default: the config
    /// file's devices.camera).
    #[arg(long, value_parser = args::non_empty_string)]
    pub camera: Option<String>,
    /// Laser controller port, or `emulator` (default: the config file's devices.laser).
    #[arg(long, value_parser = args::non_empty_string)]
    pub laser: Option<String>,
    /// Rig, calibration and thread form.
    #[command(flatten)]
    pub setup: super::measure::MeasureSetup,
    /// Stop after this many frames (default: run until Ctrl-C).
    #[arg(long, value_parser = args::count, allow_negative_numbers = true)]
    pub frames: Option<u64>,
    /// Free-run frame rate, frames per second (0.01 to 100000).
    #[arg(long, value_parser = args::fps, allow_negative_numbers = true)]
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
    #[arg(long, value_parser = args::positive_protocol_us, allow_negative_numbers = true)]
    pub strobe_us: Option<u32>,
    /// Delay from the strobe's start to the camera trigger line, µs (0 to 1000000, the
    /// controller's limit).
    #[arg(long, default_value_t = 100, value_parser = args::protocol_us, allow_negative_numbers = true)]
    pub trigger_delay_us: u32,
    /// Camera trigger with --strobe: `hardware` (the controller's line into Line0, rising edge)
    /// or `software` (the host triggers the camera after the controller acknowledged).
    #[arg(long, default_value = "hardware", value_parser = args::non_empty_string)]
    pub trigger: String,
    /// With --strobe: every Nth frame (the first included) is exposed with the laser off and
    /// becomes the background subtracted from the frames after it (at least 2).
    #[arg(long, value_parser = args::dark_every, allow_negative_numbers = true)]
    pub dark_every: Option<u64>,
    /// With `--laser emulator`: write the emulator's state changes as JSON lines to this file
    /// (an existing file is kept unless --force).
    #[arg(long, value_parser = args::non_empty_path)]
    pub emulator_json: Option<PathBuf>,
    /// Replace an existing --emulator-json file.
    #[arg(long)]
    pub force: bool,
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
    /// Record the run as an inspection of the probe's position (docs/store.md): the measured
    /// frames combined and judged, with the joint, end and operator.
    #[command(flatten)]
    pub record: super::inspections::RecordArgs,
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

/// The stop flag of the process: set by SIGINT, SIGTERM or SIGHUP (and a panic), which also
/// switch the lasers off (`app::shutdown`, installed by main).
pub(super) fn stop_flag() -> Arc<AtomicBool> {
    crate::app::shutdown::stop_flag()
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

/// Refuses an existing `--emulator-json` file unless `--force` (it would be truncated).
fn check_emulator_json(path: Option<&std::path::Path>, force: bool) -> anyhow::Result<()> {
    if let (Some(p), false) = (path, force) {
        if std::fs::symlink_metadata(p).is_ok() {
            bail!(
                "--emulator-json {}: the file exists: refusing to overwrite it (pass --force to \
                 replace it)",
                p.display()
            );
        }
    }
    Ok(())
}

/// The camera: `flag`, else the config file's devices.camera.
pub fn camera_of(flag: Option<&str>) -> anyhow::Result<String> {
    Config::device(flag, &super::config()?.file.devices.camera)
        .context("no camera: pass --camera ID or set devices.camera in the config file")
}

/// Runs `record`.
pub fn run_record(args: RecordArgs) -> anyhow::Result<()> {
    check_emulator_json(args.emulator_json.as_deref(), args.force)?;
    let cfg = super::config()?;
    let opts = RecordOptions {
        camera: camera_of(args.camera.as_deref())?,
        laser: Config::device(args.laser.as_deref(), &cfg.file.devices.laser),
        frames: args.frames,
        out: args.out.clone(),
        exposure_us: args.exposure_us,
        gain_db: args.gain_db,
        fps: args.fps,
        bit_depth: args.bit_depth,
        fake: args.fake,
        emulator_json: args.emulator_json.clone(),
    };
    let stop = stop_flag();
    let bar = Progress::bar(args.frames, "frames written", args.json);
    let summary = record::record(&opts, &stop, &mut |ev| match ev {
        RecordEvent::Progress(p) => bar.set(p.written),
        RecordEvent::Acquisition(ev) => rig::log_acquisition(&ev),
    });
    bar.finish();
    let summary = summary?;
    print_record(&summary, args.json)?;
    // Nothing recorded is a failure (docs/output.md, exit status).
    if summary.frames_recorded == 0 {
        bail!(
            "no frame was recorded to {} ({} could not be written)",
            summary.out.display(),
            summary.frames_failed
        );
    }
    Ok(())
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
        if s.frames_stored > 0 {
            outln!(
                "{} stored uncompressed (the encoders fell behind)",
                s.frames_stored
            );
        }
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
    let cfg = super::config()?;
    Ok(RunOptions {
        camera: camera_of(args.camera.as_deref())?,
        laser: Config::device(args.laser.as_deref(), &cfg.file.devices.laser).context(
            "no laser: pass --laser PORT|emulator or set devices.laser in the config file",
        )?,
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
        keep_params: false,
        stats_every: Some(Duration::from_secs(1)),
    })
}

/// Runs `run`: laser on (or strobed), camera, every frame measured in the real-time thread.
pub fn run_rig(args: RunArgs) -> anyhow::Result<()> {
    check_emulator_json(args.emulator_json.as_deref(), args.force)?;
    let setup = args.setup.to_setup()?;
    let pipeline = setup.pipeline()?;
    let mut opts = run_options(&args)?;
    // Refused (expired calibration, overdue verification) before the laser goes on.
    let record = args.record.options()?;
    let admitted = match &record {
        Some(o) => Some(inspect::admit_scan(o, &setup.rig, &setup.calib)?),
        None => None,
    };
    opts.keep_params = record.is_some();
    let stop = stop_flag();
    let bar = live_bar(args.json, args.frames);
    let mut write_err: Option<std::io::Error> = None;
    let mut triggers = TriggerFailures::default();
    let summary = rig::run(&opts, pipeline, &stop, &mut |ev| match ev {
        RunEvent::Frame(f) => {
            triggers.frame();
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
        RunEvent::Acquisition(ev) => {
            bar.suspend(|| rig::log_acquisition(&ev));
            if triggers.note(&ev) {
                // The controller refuses every strobe: no frame can come; stop with its reason.
                stop.store(true, std::sync::atomic::Ordering::SeqCst);
            }
        }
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
    // Recorded first, whatever follows: a run the laser ended is an incomplete inspection.
    if let (Some(o), Some(a)) = (&record, &admitted) {
        let (rec, out) = inspect::record_run(o, a, &setup.thread, &opts.camera, &summary)?;
        super::inspections::say_recorded(o, &rec, &out);
    }
    if let Some(e) = write_err {
        return Err(anyhow::Error::new(e).context("writing the results"));
    }
    if let Some(reason) = triggers.reason() {
        eprintln!("{}", summary.report);
        bail!(
            "stopped: the controller failed TRIGGER {MAX_TRIGGER_FAILURES_IN_A_ROW} times in a \
             row ({reason})"
        );
    }
    // The frame path's report (frame accounting, latencies) goes to stderr, after the results.
    eprintln!("{}", summary.report);
    eprintln!(
        "run ended: {} ({} results, {} measured, {} passed, {} not confirmed lit)",
        summary.ended_by,
        summary.stats.results,
        summary.stats.measured,
        summary.stats.passed,
        summary.stats.laser_off_dropped
    );
    if let Some(cause) = &summary.laser_off {
        bail!(
            "the laser went off by itself: {cause}; {} frames around it were not reported",
            summary.stats.laser_off_dropped
        );
    }
    // Nothing measured is a failure (docs/output.md, exit status); a stop by a signal keeps
    // its own status (main).
    if summary.stats.measured == 0 {
        bail!(
            "no frame was measured ({} results; run ended: {})",
            summary.stats.results,
            summary.ended_by
        );
    }
    Ok(())
}
