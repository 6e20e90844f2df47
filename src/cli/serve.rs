//! `threadgauge serve`: the operator station (docs/api.md): the rig loop, the inspection
//! workflow and the store in a browser.

use super::args;
use crate::app::config::Config;
use crate::app::inspect::AdmissionPolicy;
use crate::app::session::{ScanPlan, Session, SessionOptions};
use crate::station::{self, ServeOptions};
use anyhow::Context;
use clap::Args;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

/// Arguments of `serve`.
#[derive(Debug, Args)]
pub struct ServeArgs {
    /// Address to listen on (default: station.bind of the config file, else 127.0.0.1:8470;
    /// port 0: any free port, printed). Any address but loopback needs station.token.
    #[arg(long)]
    pub bind: Option<SocketAddr>,
    /// Camera id: genicam:<aravis id>, v4l2:<path>, replay:<dir> or sim.
    #[arg(long, value_parser = args::non_empty_string)]
    pub camera: Option<String>,
    /// Laser controller port, or `emulator`.
    #[arg(long, value_parser = args::non_empty_string)]
    pub laser: Option<String>,
    /// The stage: `sim`, `tgc:PORT` or `grbl:PORT`.
    #[arg(long, value_parser = args::non_empty_string)]
    pub stage: Option<String>,
    /// Rig file.
    #[arg(long, value_parser = args::non_empty_path)]
    pub rig: Option<PathBuf>,
    /// Calibration file (the `sim` camera uses the twin's own without it).
    #[arg(long, value_parser = args::non_empty_path)]
    pub calib: Option<PathBuf>,
    /// Results store (SQLite); without it inspections cannot be started.
    #[arg(long, value_parser = args::non_empty_path)]
    pub db: Option<PathBuf>,
    /// Thread form: api-10rd, api-8rd or buttress.
    #[arg(long, value_parser = args::non_empty_string)]
    pub thread: Option<String>,
    /// Where inspection scans and grabbed frames are written (default: ./threadgauge-data).
    #[arg(long, value_parser = args::non_empty_path)]
    pub data_dir: Option<PathBuf>,
    /// Live view frame rate, frames per second.
    #[arg(long, value_parser = args::fps, allow_negative_numbers = true)]
    pub fps: Option<f64>,
    /// Inspection scan: first position, mm of stage travel.
    #[arg(long, default_value_t = 30.0, value_parser = args::finite_f64, allow_negative_numbers = true)]
    pub scan_from: f64,
    /// Inspection scan: last position, mm of stage travel.
    #[arg(long, default_value_t = 51.2, value_parser = args::finite_f64, allow_negative_numbers = true)]
    pub scan_to: f64,
    /// Inspection scan: step, mm.
    #[arg(long, default_value_t = 5.3, value_parser = args::positive_f64)]
    pub scan_step: f64,
    /// Inspection scan: frames at each position.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub frames_per_position: u32,
    /// `sim` camera in the scan: render at this fraction of the rig camera's resolution.
    #[arg(long, default_value_t = 1.0, value_parser = args::positive_f64)]
    pub pixel_scale: f64,
    /// Inspection scan: tries a position gets when its frames are rejected (1: no retake).
    #[arg(long, default_value_t = crate::app::session::DEFAULT_MAX_TRIES, value_parser = clap::value_parser!(u32).range(1..=20))]
    pub max_tries: u32,
    /// `sim` camera in the scan: a laser dropout of the twin, Z_MM:FRAMES (the first FRAMES
    /// exposures after each arrival at stage travel Z_MM are dark); repeatable.
    #[arg(long, value_parser = laser_dropout)]
    pub sim_laser_dropout: Vec<crate::app::scan_live::LaserDropout>,
    /// Hours a passed verification stays in force (default: store.verification_interval_h of
    /// the config file, else 12).
    #[arg(long, value_parser = args::positive_f64)]
    pub verification_interval_h: Option<f64>,
}

fn laser_dropout(s: &str) -> Result<crate::app::scan_live::LaserDropout, String> {
    crate::app::scan_live::LaserDropout::parse(s).map_err(|e| e.to_string())
}

/// The tokens: `[station] token` / `engineer_token` of the config file, else the environment
/// (`THREADGAUGE_STATION_TOKEN`, `THREADGAUGE_STATION_ENGINEER_TOKEN`).
fn tokens(cfg: &Config) -> (Option<String>, Option<String>) {
    let get = |k: &str| std::env::var(k).ok().filter(|v| !v.is_empty());
    (
        cfg.file
            .station
            .token
            .clone()
            .or_else(|| get("THREADGAUGE_STATION_TOKEN")),
        cfg.file
            .station
            .engineer_token
            .clone()
            .or_else(|| get("THREADGAUGE_STATION_ENGINEER_TOKEN")),
    )
}

/// Runs `serve` until SIGINT / SIGTERM.
pub fn run(a: ServeArgs) -> anyhow::Result<()> {
    let cfg = super::config()?;
    let d = &cfg.file.devices;
    let camera = super::devices::camera_of(a.camera.as_deref())?;
    let laser = Config::device(a.laser.as_deref(), &d.laser)
        .context("no laser: pass --laser PORT|emulator or set devices.laser in the config file")?;
    let stage = Config::device(a.stage.as_deref(), &d.stage)
        .context("no stage: pass --stage ID or set devices.stage in the config file")?;
    let rig = cfg
        .rig(a.rig.as_deref())
        .context("no rig: pass --rig FILE or set devices.rig in the config file")?;
    let opts = SessionOptions {
        camera,
        laser,
        stage,
        rig,
        calib: cfg.calibration(a.calib.as_deref()),
        thread: super::measure::thread_or_default(a.thread.as_deref())?,
        db: cfg.db(a.db.as_deref()),
        data_dir: a
            .data_dir
            .clone()
            .unwrap_or_else(|| PathBuf::from("threadgauge-data")),
        fps: a.fps,
        scan: ScanPlan {
            from_mm: a.scan_from,
            to_mm: a.scan_to,
            step_mm: a.scan_step,
            frames_per_position: a.frames_per_position,
            sim_pixel_scale: a.pixel_scale,
            max_tries: a.max_tries,
            sim_laser_dropouts: a.sim_laser_dropout.clone(),
        },
        policy: AdmissionPolicy {
            verification_interval_h: a
                .verification_interval_h
                .or(cfg.file.store.verification_interval_h)
                .unwrap_or(12.0),
        },
        units: cfg.file.units,
    };
    let (token, engineer_token) = tokens(cfg);
    let bind = match a.bind {
        Some(b) => b,
        None => cfg.bind_addr()?,
    };
    let serve = ServeOptions {
        bind,
        token,
        engineer_token,
    };
    if station::token_required(&bind) && serve.token.is_none() {
        anyhow::bail!(
            "--bind {bind}: any address but loopback needs the operator token ([station] token)"
        );
    }
    let session = Arc::new(Session::start(opts).context("starting the rig session")?);
    let server = match station::start(session.clone(), serve) {
        Ok(s) => s,
        Err(e) => {
            session.shutdown();
            return Err(e.into());
        }
    };
    outln!("listening on http://{}", server.addr);
    let stop = crate::app::shutdown::stop_flag();
    while !stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(100));
    }
    server.stop();
    session.shutdown();
    Ok(())
}
