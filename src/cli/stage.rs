//! `threadgauge stage` and `threadgauge stage-emulator`.

use super::args;
use crate::app::stage::{
    self as app_stage, StageCommand, StageEmulatorKind, StageEmulatorNote, StageOptions,
};
use crate::cli::write_line;
use anyhow::Context;
use clap::{Args, Subcommand, ValueEnum};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Arguments of `stage`.
#[derive(Debug, Args)]
pub struct StageArgs {
    /// The stage: `sim[:backlash_um=30,step_um=10,...]`, `tgc:PORT` (the controller board's
    /// axis) or `grbl:PORT` (a GRBL 1.1 controller); docs/stage.md.
    #[arg(long, global = true, value_parser = args::non_empty_string)]
    pub stage: Option<String>,
    /// Print the result as one JSON object.
    #[arg(long, global = true)]
    pub json: bool,
    /// Longest wait for homing or a move, s (0 to 1e6).
    #[arg(long, default_value_t = 120.0, global = true, value_parser = args::duration_s, allow_negative_numbers = true)]
    pub timeout_s: f64,
    /// What to do.
    #[command(subcommand)]
    pub action: StageAction,
}

/// `stage` actions.
#[derive(Debug, Subcommand)]
pub enum StageAction {
    /// Print state, position and soft limits.
    Status,
    /// Run the homing cycle (the position is 0 at the home switch).
    Home,
    /// Move to Z mm from home and wait until the axis stands there.
    Move {
        /// Target position, mm from home.
        #[arg(value_parser = args::finite_f64, allow_negative_numbers = true)]
        z_mm: f64,
    },
    /// Stop the axis (decelerating; the position is kept).
    Stop,
    /// Clear a latched alarm (GRBL: soft reset and `$X`); home afterwards.
    Unlock,
}

/// Runs `stage`.
pub fn run_stage(args: StageArgs) -> anyhow::Result<()> {
    let id = crate::app::config::Config::device(
        args.stage.as_deref(),
        &super::config()?.file.devices.stage,
    )
    .context("no stage: pass --stage ID (sim, tgc:PORT or grbl:PORT) or set devices.stage in the config file")?;
    let command = match args.action {
        StageAction::Status => StageCommand::Status,
        StageAction::Home => StageCommand::Home,
        StageAction::Move { z_mm } => StageCommand::Move { target_mm: z_mm },
        StageAction::Stop => StageCommand::Stop,
        StageAction::Unlock => StageCommand::Unlock,
    };
    let report = app_stage::run_stage(&StageOptions {
        id,
        command,
        timeout: Duration::from_secs_f64(args.timeout_s),
    })?;
    if args.json {
        write_line(format_args!("{}", serde_json::to_string(&report)?))?;
    } else {
        write_line(format_args!("{}", app_stage::report_text(&report)))?;
    }
    Ok(())
}

/// Which controller `stage-emulator` emulates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum EmulatedController {
    /// GRBL 1.1h (open it as grbl:PTY).
    Grbl,
    /// The threadgauge controller board with its axis (open it as tgc:PTY).
    Tgc,
}

/// Arguments of `stage-emulator`.
#[derive(Debug, Args)]
pub struct StageEmulatorArgs {
    /// Which controller to emulate.
    #[arg(long, value_enum, default_value_t = EmulatedController::Grbl)]
    pub controller: EmulatedController,
    /// Create this symlink to the pty (an existing path is replaced only with --force, or when
    /// it is a symlink to a pty an emulator made).
    #[arg(long, value_parser = args::non_empty_path)]
    pub link: Option<PathBuf>,
    /// Replace an existing --link path.
    #[arg(long)]
    pub force: bool,
    /// Boot time from reset to the banner, ms.
    #[arg(long, default_value_t = 50, value_parser = args::millis, allow_negative_numbers = true)]
    pub boot_ms: u64,
    /// Do not reset when a host opens the port (a board without the Arduino auto-reset): the
    /// homed position survives between commands.
    #[arg(long)]
    pub no_reset_on_open: bool,
    /// Carriage position at power-up, mm from the home switch.
    #[arg(long, default_value_t = 40.0, value_parser = args::finite_f64, allow_negative_numbers = true)]
    pub start_mm: f64,
    /// Position of the high hard limit switch, mm from the home switch.
    #[arg(long, default_value_t = 305.0, value_parser = args::positive_f64, allow_negative_numbers = true)]
    pub limit_high_mm: f64,
    /// Lead-screw backlash, um.
    #[arg(long, default_value_t = 30.0, value_parser = args::finite_f64, allow_negative_numbers = true)]
    pub backlash_um: f64,
    /// Start with the interlock (GRBL: safety door) open.
    #[arg(long)]
    pub interlock_open: bool,
    /// Exit after this many seconds (default: until Ctrl-C or `quit` on stdin).
    #[arg(long, value_parser = args::duration_s, allow_negative_numbers = true)]
    pub duration_s: Option<f64>,
}

/// Runs `stage-emulator`.
pub fn run_emulator(args: StageEmulatorArgs) -> anyhow::Result<()> {
    if args.backlash_um < 0.0 {
        anyhow::bail!("--backlash-um {}: must be >= 0", args.backlash_um);
    }
    if args.start_mm >= args.limit_high_mm {
        anyhow::bail!(
            "--start-mm {} must be below --limit-high-mm {}",
            args.start_mm,
            args.limit_high_mm
        );
    }
    let opts = app_stage::StageEmulatorOptions {
        kind: match args.controller {
            EmulatedController::Grbl => StageEmulatorKind::Grbl,
            EmulatedController::Tgc => StageEmulatorKind::Tgc,
        },
        link: args.link.clone(),
        force: args.force,
        boot_ms: args.boot_ms,
        reset_on_open: !args.no_reset_on_open,
        start_mm: args.start_mm,
        limit_high_mm: args.limit_high_mm,
        backlash_mm: args.backlash_um * 1e-3,
        interlock_open: args.interlock_open,
        until: args
            .duration_s
            .map(|s| Instant::now() + Duration::from_secs_f64(s)),
    };
    let stop = super::devices::stop_flag();
    let cmd_rx = super::laser::stdin_lines()?;
    let mut failed: Option<std::io::Error> = None;
    app_stage::emulate_stage(&opts, &cmd_rx, &stop, &mut |n| {
        let written = match n {
            StageEmulatorNote::Started { pty, id } => write_line(format_args!(
                "stage emulator on {} (open it as --stage {id}; stdin: 'interlock open|closed', \
                 'miss N', 'where', 'quit')",
                pty.display()
            )),
            StageEmulatorNote::Info(m) => write_line(format_args!("{m}")),
            StageEmulatorNote::BadCommand(m) => {
                tracing::warn!("{m}");
                Ok(())
            }
            StageEmulatorNote::Stopped => Ok(()),
        };
        if let (Err(e), None) = (written, &failed) {
            failed = Some(e);
        }
    })?;
    if let Some(e) = failed {
        return Err(e.into());
    }
    Ok(())
}
