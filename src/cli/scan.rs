//! `threadgauge scan`: an axial scan of a whole connection, printed live, stitched at the end.

use super::args;
use super::measure::print_connection;
use crate::app::config::Config;
use crate::app::inspect;
use crate::app::scan_live::{self, ScanEvent, ScanOptions};
use anyhow::Context;
use clap::Args;
use std::path::PathBuf;

/// Arguments of `scan`.
#[derive(Debug, Args)]
pub struct ScanArgs {
    /// The stage: `sim[:...]`, `tgc:PORT` or `grbl:PORT` (docs/stage.md; default: the config
    /// file's devices.stage).
    #[arg(long, value_parser = args::non_empty_string)]
    pub stage: Option<String>,
    /// The camera id (`sim`: the twin's box, following the `sim` stage; default:
    /// devices.camera).
    #[arg(long, value_parser = args::non_empty_string)]
    pub camera: Option<String>,
    /// Laser controller port or `emulator` (on for each position's frames, off for moves;
    /// default: devices.laser).
    #[arg(long, value_parser = args::non_empty_string)]
    pub laser: Option<String>,
    /// Rig file (default: devices.rig).
    #[arg(long, value_parser = args::non_empty_path)]
    pub rig: Option<PathBuf>,
    /// Calibration file (default: devices.calibration; the `sim` camera uses the twin's own
    /// without either).
    #[arg(long, value_parser = args::non_empty_path)]
    pub calib: Option<PathBuf>,
    /// Thread form: api-10rd, api-8rd or buttress (default: devices.thread, else api-10rd).
    #[arg(long, value_parser = args::non_empty_string)]
    pub thread: Option<String>,
    /// First position, mm of stage travel.
    #[arg(long, value_parser = args::finite_f64, allow_negative_numbers = true)]
    pub from: f64,
    /// Last position, mm of stage travel.
    #[arg(long, value_parser = args::finite_f64, allow_negative_numbers = true)]
    pub to: f64,
    /// Step between positions, mm (successive views must share a whole tooth: at most the
    /// view less two pitches, 5.8 mm for 10-round on the reference rig).
    #[arg(long, default_value_t = 5.5, value_parser = args::positive_f64)]
    pub step: f64,
    /// Frames at each position.
    #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub frames_per_position: u32,
    /// Output capture directory (must not hold a capture).
    #[arg(long, value_parser = args::non_empty_path)]
    pub out: PathBuf,
    /// Pipe z of the probe frame's origin at stage travel 0, mm (from the rig's setting of the
    /// box face); without it z is stage travel (the `sim` stage knows its own).
    #[arg(long, value_parser = args::finite_f64, allow_negative_numbers = true)]
    pub origin_mm: Option<f64>,
    /// Write the stitched surface (pipe frame) as a PLY point cloud.
    #[arg(long, value_parser = args::non_empty_path)]
    pub ply: Option<PathBuf>,
    /// Overwrite an existing PLY file.
    #[arg(long, requires = "ply")]
    pub force: bool,
    /// Longest a move may take, s.
    #[arg(long, default_value_t = 60.0, value_parser = args::duration_s)]
    pub move_timeout_s: f64,
    /// `sim` camera: probe turn between the frames of a position, degrees.
    #[arg(long, default_value_t = 5.0, value_parser = args::angle_deg, allow_negative_numbers = true)]
    pub rotate_deg_per_frame: f64,
    /// `sim` camera: render at this fraction of the rig camera's resolution (0.1 to 1).
    #[arg(long, default_value_t = 1.0, value_parser = args::positive_f64)]
    pub pixel_scale: f64,
    /// One JSON line per position and a final summary line.
    #[arg(long)]
    pub json: bool,
    /// Record the inspection in the results store (`--db`, `--joint`, `--end`, `--operator`).
    #[command(flatten)]
    pub record: super::inspections::RecordArgs,
}

/// Runs `scan`.
pub fn run(args: ScanArgs) -> anyhow::Result<()> {
    let cfg = super::config()?;
    let d = &cfg.file.devices;
    let stage = Config::device(args.stage.as_deref(), &d.stage)
        .context("no stage: pass --stage ID or set devices.stage in the config file")?;
    let rig = cfg
        .rig(args.rig.as_deref())
        .context("no rig: pass --rig FILE or set devices.rig in the config file")?;
    let mut opts = ScanOptions::new(
        stage,
        super::devices::camera_of(args.camera.as_deref())?,
        rig,
        args.out.clone(),
    );
    opts.laser = Config::device(args.laser.as_deref(), &d.laser);
    opts.calib = cfg.calibration(args.calib.as_deref());
    opts.thread = super::measure::thread_or_default(args.thread.as_deref())?;
    opts.from_mm = args.from;
    opts.to_mm = args.to;
    opts.step_mm = args.step;
    opts.frames_per_position = args.frames_per_position;
    opts.origin_mm = args.origin_mm;
    opts.ply = args.ply.clone();
    opts.force = args.force;
    opts.move_timeout_s = args.move_timeout_s;
    opts.sim_rotate_deg_per_frame = args.rotate_deg_per_frame;
    opts.sim_pixel_scale = args.pixel_scale;
    // Refused (expired calibration, overdue verification) before the stage moves.
    let record = args.record.options()?;
    let admitted = match &record {
        Some(o) => {
            let calib = opts.calib.as_ref().context(
                "--db: recording a scan needs --calib FILE (the registered calibration) or devices.calibration in the config file",
            )?;
            Some(inspect::admit_scan(o, &opts.rig, calib)?)
        }
        None => None,
    };
    let stop = crate::app::shutdown::stop_flag();
    let mut print_error: Option<anyhow::Error> = None;
    let json = args.json;
    let summary = scan_live::scan(&opts, &stop, &mut |ev| {
        let line = match ev {
            ScanEvent::Moving {
                position,
                target_mm,
            } => {
                if !json {
                    tracing::info!("position {position}: moving to {target_mm:.3} mm");
                }
                return;
            }
            ScanEvent::Position(p) if json => serde_json::to_string(p).map_err(anyhow::Error::from),
            ScanEvent::Position(p) => Ok(format!(
                "position {} at {:.3} mm (stage says {}): {} frames, {} measured, {} teeth{}{}",
                p.position,
                p.commanded_mm,
                p.reported_mm
                    .map_or("nothing".to_string(), |r| format!("{r:.4} mm")),
                p.frames,
                p.measured,
                p.teeth,
                p.pitch_mm
                    .map_or(String::new(), |x| format!(", pitch {x:.4} mm")),
                if p.errors.is_empty() {
                    String::new()
                } else {
                    format!("; {}", p.errors.join("; "))
                }
            )),
        };
        match line.and_then(|l| super::write_line(format_args!("{l}")).map_err(Into::into)) {
            Ok(()) => {}
            Err(e) => {
                print_error.get_or_insert(e);
            }
        }
    })?;
    // Recorded first, whatever follows: a stopped scan is an incomplete inspection.
    if let (Some(o), Some(a)) = (&record, &admitted) {
        let (rec, out) = inspect::record_scan(o, a, &opts.thread, &summary, &[])?;
        super::inspections::say_recorded(o, &rec, &out);
    }
    if let Some(e) = print_error {
        return Err(e);
    }
    if json {
        outln!("{}", serde_json::to_string(&summary)?);
    } else {
        outln!(
            "scan: {} of {} positions, {} frames recorded in {}: {}",
            summary.positions_done,
            summary.positions_planned,
            summary.frames_recorded,
            summary.out.display(),
            summary.verdict.to_uppercase()
        );
        if let Some(why) = &summary.stopped {
            outln!("  stopped: {why}");
        }
        if let Some(c) = &summary.connection {
            print_connection(c)?;
        }
        if let Some(e) = &summary.stitch_error {
            outln!("  not stitched: {e}");
        }
    }
    if let Some(why) = &summary.stopped {
        if crate::app::shutdown::cause().is_none() {
            anyhow::bail!("the scan stopped before its last position: {why} (what was recorded is kept in {})", summary.out.display());
        }
    }
    if summary.connection.is_none() {
        anyhow::bail!(
            "nothing of the scan could be stitched: {}",
            summary
                .stitch_error
                .as_deref()
                .unwrap_or("no frame measured")
        );
    }
    Ok(())
}
