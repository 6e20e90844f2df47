//! The command-line edge: argument parsing and dispatch, one file per command group.
//! Uses `anyhow` for errors; everything below it returns typed errors.

use clap::{Parser, Subcommand};
use std::io::Write;
use std::process::ExitCode;

/// Writes one line of the command's output to stdout and returns from the calling function
/// with the error if stdout is gone (e.g. `| head` closed it): no panic, and `main` ends
/// quietly on a closed pipe.
macro_rules! outln {
    ($($t:tt)*) => {
        $crate::cli::write_line(format_args!($($t)*))?
    };
}

pub mod args;
pub mod calib;
pub mod calib_faces;
pub mod config;
pub mod demo;
pub mod design;
pub mod devices;
pub mod extract;
pub mod inspections;
pub mod laser;
pub mod measure;
pub mod progress;
pub mod report;
pub mod scan;
pub mod serve;
pub mod simulate;
pub mod spc;
pub mod stage;
pub mod sync;

/// threadgauge: laser stereo-vision gauging of internal oilfield pipe threads.
#[derive(Debug, Parser)]
#[command(name = "threadgauge", version, about)]
pub struct Cli {
    /// Configuration file (default: $THREADGAUGE_CONFIG, else /etc/threadgauge/threadgauge.toml
    /// if it exists); flags override its entries.
    #[arg(long, global = true, value_parser = args::non_empty_path)]
    pub config: Option<std::path::PathBuf>,
    /// The command to run.
    #[command(subcommand)]
    pub command: Command,
}

/// Top-level commands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Render a reference capture with the digital twin and measure it (the first command to try).
    Demo(demo::DemoArgs),
    /// Print the optical design parameters of a rig; optimize or sweep its structure.
    Design(design::DesignArgs),
    /// Render captures with the digital twin.
    Simulate(simulate::SimulateArgs),
    /// Measure one frame.
    Measure(measure::MeasureArgs),
    /// Measure every frame of a capture directory.
    Replay(measure::ReplayArgs),
    /// List the cameras the enabled backends can see.
    Cameras(devices::CamerasArgs),
    /// Record a capture session to disk.
    Record(devices::RecordArgs),
    /// Run the rig loop: laser, camera, real-time measurement.
    Run(devices::RunArgs),
    /// Talk to the laser/trigger controller.
    Laser(laser::LaserArgs),
    /// Emulate the laser/trigger controller on a pseudo-terminal.
    LaserEmulator(laser::EmulatorArgs),
    /// Scan a whole connection along the stage: live per position, stitched at the end.
    Scan(scan::ScanArgs),
    /// The operator station: the rig, the inspection workflow and the store in a browser.
    Serve(serve::ServeArgs),
    /// Home, move or query the probe's axial stage.
    Stage(stage::StageArgs),
    /// Emulate a stage controller (GRBL, or the controller board's axis) on a pseudo-terminal.
    StageEmulator(stage::StageEmulatorArgs),
    /// Extract the laser lines of any image (no rig or calibration needed).
    Extract(extract::ExtractArgs),
    /// Calibration: capture, solve, verify.
    #[command(subcommand)]
    Calib(calib::CalibCommand),
    /// The results store: list, show, export, dispose and correct inspections.
    #[command(subcommand)]
    Inspections(inspections::InspectionsCommand),
    /// The results store: register calibrations.
    #[command(subcommand)]
    Calibrations(inspections::CalibrationsCommand),
    /// The results store: record setting-ring or master verifications.
    #[command(subcommand)]
    Verifications(inspections::VerificationsCommand),
    /// Individuals and moving-range chart of an element over the stored inspections.
    Spc(spc::SpcArgs),
    /// The configuration file: check it.
    #[command(subcommand)]
    Config(config::ConfigCommand),
    /// The report of one stored inspection as PDF or HTML, for a QA engineer to file.
    Report(report::ReportArgs),
    /// The plant server: the outbox's status, and its delivery (docs/store.md, "Plant server").
    #[command(subcommand)]
    Sync(sync::SyncCommand),
}

/// Entry point of the binary.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    // The flag is read by `config()` when a command first needs the file.
    let _ = CONFIG_FLAG.set(cli.config.clone());
    let result = match cli.command {
        Command::Demo(a) => demo::run(a),
        Command::Design(a) => design::run(a),
        Command::Simulate(a) => simulate::run(a),
        Command::Measure(a) => measure::run_measure(a),
        Command::Replay(a) => measure::run_replay(a),
        Command::Cameras(a) => devices::run_cameras(a),
        Command::Record(a) => devices::run_record(a),
        Command::Run(a) => devices::run_rig(a),
        Command::Laser(a) => laser::run_laser(a),
        Command::LaserEmulator(a) => laser::run_emulator(a),
        Command::Scan(a) => scan::run(a),
        Command::Serve(a) => serve::run(a),
        Command::Stage(a) => stage::run_stage(a),
        Command::StageEmulator(a) => stage::run_emulator(a),
        Command::Extract(a) => extract::run(a),
        Command::Calib(c) => calib::run(c),
        Command::Inspections(c) => inspections::run(c),
        Command::Calibrations(c) => inspections::run_calibrations(c),
        Command::Verifications(c) => inspections::run_verifications(c),
        Command::Spc(a) => spc::run(a),
        Command::Config(c) => config::run(c),
        Command::Report(a) => report::run(a),
        Command::Sync(c) => sync::run(c),
    };
    let status = match result {
        Ok(()) => ExitCode::SUCCESS,
        // The reader of stdout went away: nothing to tell it, and not this program's failure.
        Err(e) if is_closed_pipe(&e) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", error_chain(&e));
            ExitCode::FAILURE
        }
    };
    // Stopped by a signal (or after a panic): the command finished its files and printed its
    // summary; the status says why it ended (130 SIGINT, 143 SIGTERM, 129 SIGHUP, 101 panic).
    match crate::app::shutdown::cause() {
        Some(cause) => {
            tracing::info!("stopped by {cause}");
            ExitCode::from(cause.exit_status())
        }
        None => status,
    }
}

static CONFIG_FLAG: std::sync::OnceLock<Option<std::path::PathBuf>> = std::sync::OnceLock::new();
static CONFIG: std::sync::OnceLock<crate::app::config::Config> = std::sync::OnceLock::new();

/// The configuration in force (`--config`, `$THREADGAUGE_CONFIG`, the default file, or none),
/// read once when a command first asks.
pub fn config() -> anyhow::Result<&'static crate::app::config::Config> {
    if let Some(c) = CONFIG.get() {
        return Ok(c);
    }
    let flag = CONFIG_FLAG.get().and_then(|f| f.as_deref());
    let cfg = crate::app::config::load(flag)?;
    Ok(CONFIG.get_or_init(|| cfg))
}

/// One line of the command's output on stdout, flushed (so a closed pipe shows at once).
pub(crate) fn write_line(args: std::fmt::Arguments<'_>) -> std::io::Result<()> {
    let mut out = std::io::stdout().lock();
    out.write_fmt(args)?;
    out.write_all(b"\n")?;
    out.flush()
}

/// True if `e` or one of its causes is a write to a closed pipe.
fn is_closed_pipe(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
    })
}

/// The error and its causes joined by ": ", leaving out a cause whose text the message before
/// it already ends with (library errors often print their source themselves).
fn error_chain(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if out.ends_with(&text) {
            continue;
        }
        if !out.is_empty() {
            out.push_str(": ");
        }
        out.push_str(&text);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::error_chain;

    #[test]
    fn error_chain_prints_a_cause_once() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
        let e = anyhow::Error::new(io).context("calibration file x.json: no such file");
        assert_eq!(error_chain(&e), "calibration file x.json: no such file");
        let e = anyhow::anyhow!("inner").context("outer");
        assert_eq!(error_chain(&e), "outer: inner");
    }
}
