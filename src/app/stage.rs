//! The technician's stage workflows: `stage --stage ID home|move Z|status|stop|unlock` with a
//! typed result, and the stage emulators (`stage-emulator`: GRBL, or the controller board with
//! its axis) on a pseudo-terminal.

use crate::app::output::OUTPUT_FORMAT_VERSION;
use crate::driver::laser::emulator::{Emulator, EmulatorConfig, EmulatorError};
use crate::driver::stage::axis::AxisMechanics;
use crate::driver::stage::grbl_emulator::{GrblEmulator, GrblEmulatorConfig, GrblSettings};
use crate::driver::stage::{StageError, StageInfo, StageStatus};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// What to do with the stage.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StageCommand {
    /// Report state and position.
    Status,
    /// Run the homing cycle.
    Home,
    /// Move to a position, mm from home.
    Move {
        /// Target, mm.
        target_mm: f64,
    },
    /// Stop the axis.
    Stop,
    /// Clear a latched alarm (GRBL `$X`); home afterwards.
    Unlock,
}

impl StageCommand {
    /// The command's name as printed (`home`, `move`, ...).
    pub fn name(&self) -> &'static str {
        match self {
            StageCommand::Status => "status",
            StageCommand::Home => "home",
            StageCommand::Move { .. } => "move",
            StageCommand::Stop => "stop",
            StageCommand::Unlock => "unlock",
        }
    }
}

/// Options of `stage`.
#[derive(Debug, Clone)]
pub struct StageOptions {
    /// Stage id (`sim[:...]`, `tgc:PORT`, `grbl:PORT`).
    pub id: String,
    /// What to do.
    pub command: StageCommand,
    /// Longest wait for homing or a move.
    pub timeout: Duration,
}

/// The result of one `stage` command (`--json`; docs/output-rig.md "stage").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageReport {
    /// Output format version (docs/output.md).
    pub format_version: u32,
    /// The stage opened.
    pub stage: StageInfo,
    /// The command run (`status`, `home`, `move`, `stop`, `unlock`).
    pub command: String,
    /// The target of a move, mm (null otherwise).
    pub target_mm: Option<f64>,
    /// The stage after the command.
    pub status: StageStatus,
    /// Wall-clock time the command took, s.
    pub elapsed_s: f64,
}

/// Opens the stage `opts.id` from [`crate::app::stages::registry`] and runs the command.
pub fn run_stage(opts: &StageOptions) -> Result<StageReport, StageError> {
    let t0 = Instant::now();
    let mut stage = crate::app::stages::registry().open(&opts.id)?;
    let status = match opts.command {
        StageCommand::Status => stage.status()?,
        StageCommand::Home => stage.home(opts.timeout)?,
        // A signal (Ctrl-C) stops the axis rather than waiting for the move to end.
        StageCommand::Move { target_mm } => {
            stage.move_to_until(target_mm, opts.timeout, &crate::app::shutdown::stop_flag())?
        }
        StageCommand::Stop => {
            stage.stop()?;
            stage.status()?
        }
        StageCommand::Unlock => stage.unlock()?,
    };
    Ok(StageReport {
        format_version: OUTPUT_FORMAT_VERSION,
        stage: stage.info(),
        command: opts.command.name().to_string(),
        target_mm: match opts.command {
            StageCommand::Move { target_mm } => Some(target_mm),
            _ => None,
        },
        status,
        elapsed_s: t0.elapsed().as_secs_f64(),
    })
}

/// One line of text for a report.
pub fn report_text(r: &StageReport) -> String {
    let pos = match r.status.position_mm {
        Some(p) => format!("{p:.4} mm"),
        None => "unknown".to_string(),
    };
    format!(
        "{} {}: {}, position {pos}, soft limits [{:.3}, {:.3}] mm ({:.2} s)",
        r.stage.id,
        r.command,
        r.status.state,
        r.status.soft_limits_mm.0,
        r.status.soft_limits_mm.1,
        r.elapsed_s
    )
}

/// Which controller a stage emulator emulates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StageEmulatorKind {
    /// GRBL 1.1h (`grbl:PTY`).
    Grbl,
    /// The threadgauge controller board with its axis (`tgc:PTY`, also the laser).
    Tgc,
}

/// Options of `stage-emulator`.
#[derive(Debug, Clone)]
pub struct StageEmulatorOptions {
    /// Which controller.
    pub kind: StageEmulatorKind,
    /// Create this symlink to the pty (replacing only a link to a pty unless `force`).
    pub link: Option<PathBuf>,
    /// Replace whatever is at `link`.
    pub force: bool,
    /// Delay from reset to the banner, ms.
    pub boot_ms: u64,
    /// Reset when a host opens the port (the Arduino auto-reset): the position is lost.
    pub reset_on_open: bool,
    /// The carriage at power-up, mm from the home switch.
    pub start_mm: f64,
    /// The high hard limit switch, mm.
    pub limit_high_mm: f64,
    /// Lead-screw backlash, mm.
    pub backlash_mm: f64,
    /// Start with the interlock (GRBL: safety door) open.
    pub interlock_open: bool,
    /// Stop at this instant (None: on `stop` or `quit`).
    pub until: Option<Instant>,
}

/// What a stage emulator session reports.
#[derive(Debug, Clone, PartialEq)]
pub enum StageEmulatorNote {
    /// Serving on this pty; the id a host opens it with.
    Started {
        /// The pty slave.
        pty: PathBuf,
        /// `grbl:PATH` or `tgc:PATH`.
        id: String,
    },
    /// An answer to a stdin command (`where`).
    Info(String),
    /// A command that was not understood.
    BadCommand(String),
    /// The session ended.
    Stopped,
}

/// Errors of the stage emulator session.
#[derive(Debug, thiserror::Error)]
pub enum StageEmulatorError {
    /// The emulator could not start.
    #[error("starting the stage emulator: {0}")]
    Emulator(#[from] EmulatorError),
    /// The --link path may not be replaced.
    #[error(transparent)]
    Link(#[from] crate::app::laser::LaserSessionError),
}

enum Running {
    Grbl(GrblEmulator),
    Tgc(Emulator),
}

/// Runs a stage emulator until `stop`, `opts.until` or `quit`; stdin-like `commands`:
/// `interlock open|closed` (or `door ...`), `miss N` (the next N steps are lost), `where`.
pub fn emulate_stage(
    opts: &StageEmulatorOptions,
    commands: &crossbeam_channel::Receiver<String>,
    stop: &AtomicBool,
    on_note: &mut dyn FnMut(StageEmulatorNote),
) -> Result<(), StageEmulatorError> {
    if let (Some(link), false) = (&opts.link, opts.force) {
        crate::app::laser::check_link(link)?;
    }
    let mech = AxisMechanics {
        start_mm: opts.start_mm,
        limit_high_mm: opts.limit_high_mm,
        backlash_mm: opts.backlash_mm,
        ..AxisMechanics::default()
    };
    let emu = match opts.kind {
        StageEmulatorKind::Grbl => Running::Grbl(GrblEmulator::start(GrblEmulatorConfig {
            settings: GrblSettings::default(),
            mechanics: AxisMechanics {
                encoder: false,
                ..mech
            },
            boot_ms: opts.boot_ms,
            reset_on_open: opts.reset_on_open,
            door_open: opts.interlock_open,
            link: opts.link.clone(),
        })?),
        StageEmulatorKind::Tgc => Running::Tgc(Emulator::start(EmulatorConfig {
            boot_ms: opts.boot_ms,
            reset_on_open: opts.reset_on_open,
            interlock_open: opts.interlock_open,
            link: opts.link.clone(),
            axis: Some(mech),
            ..EmulatorConfig::default()
        })?),
    };
    let (pty, id) = match &emu {
        Running::Grbl(g) => (g.pty_path(), format!("grbl:{}", g.port_path().display())),
        Running::Tgc(t) => (t.pty_path(), format!("tgc:{}", t.port_path().display())),
    };
    on_note(StageEmulatorNote::Started { pty, id });
    loop {
        if stop.load(Ordering::SeqCst) || opts.until.is_some_and(|u| Instant::now() >= u) {
            break;
        }
        if let Running::Tgc(t) = &emu {
            while t.events().try_recv().is_ok() {}
        }
        let Some(line) = crate::app::laser::next_command(commands) else {
            continue;
        };
        let words: Vec<&str> = line.split_whitespace().collect();
        match (words.as_slice(), &emu) {
            ([w, state @ ("open" | "closed")], _) if *w == "interlock" || *w == "door" => {
                let open = *state == "open";
                match &emu {
                    Running::Grbl(g) => g.set_door_open(open),
                    Running::Tgc(t) => t.set_interlock_open(open),
                }
            }
            (["miss", n], _) => match n.parse::<u32>() {
                Ok(n) => match &emu {
                    Running::Grbl(g) => g.miss_steps(n),
                    Running::Tgc(t) => t.axis_miss_steps(n),
                },
                Err(_) => on_note(StageEmulatorNote::BadCommand(format!(
                    "miss: expected a number of steps, got {n:?}"
                ))),
            },
            (["where"], Running::Grbl(g)) => on_note(StageEmulatorNote::Info(format!(
                "state {}, MPos Z {:.3} mm, carriage {:.4} mm",
                g.state().report(),
                g.mpos_z(),
                g.carriage_mm()
            ))),
            (["where"], Running::Tgc(t)) => on_note(StageEmulatorNote::Info(format!(
                "axis {:?}, carriage {:.4} mm",
                t.axis_report(),
                t.axis_carriage_mm().unwrap_or(f64::NAN)
            ))),
            (["quit"], _) => break,
            ([], _) => {}
            _ => on_note(StageEmulatorNote::BadCommand(format!(
                "unknown emulator command {line:?} (expected 'interlock open|closed', \
                 'door open|closed', 'miss N', 'where', 'quit')"
            ))),
        }
    }
    match emu {
        Running::Grbl(g) => g.stop(),
        Running::Tgc(t) => t.stop(),
    }
    on_note(StageEmulatorNote::Stopped);
    Ok(())
}
