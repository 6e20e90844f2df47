//! The `threadgauge` command line.

use std::io::IsTerminal;
use tracing_subscriber::EnvFilter;

/// Log filter when `RUST_LOG` is not set: the application's own notes, and warnings of its
/// libraries.
const DEFAULT_FILTER: &str = "warn,threadgauge=info";

fn main() -> std::process::ExitCode {
    init_tracing();
    install_safety_hooks();
    threadgauge::cli::main()
}

/// SIGINT, SIGTERM and SIGHUP: the first switches every laser off and asks the command to stop
/// and finish its files (`app::shutdown`); a second one while it does ends the process at once,
/// with 128 + the signal number. A panic switches the lasers off.
fn install_safety_hooks() {
    use threadgauge::app::shutdown;
    let stop = shutdown::stop_flag();
    for sig in shutdown::SIGNALS {
        // Registered before the stop flag's own handler: it sees the flag of an earlier signal.
        if let Err(e) =
            signal_hook::flag::register_conditional_shutdown(sig, 128 + sig, stop.clone())
        {
            tracing::warn!("cannot install the second-signal exit: {e}");
        }
    }
    if let Err(e) = shutdown::install() {
        tracing::warn!("{e}");
    }
}

/// Diagnostics through `tracing` to stderr, filtered by `RUST_LOG` (default
/// [`DEFAULT_FILTER`]); plain lines (no colours, no timestamps) when stderr is not a terminal
/// or when journald reads it (`JOURNAL_STREAM`), which stamps lines itself.
fn init_tracing() {
    let (filter, bad) = match std::env::var("RUST_LOG") {
        Ok(spec) if !spec.trim().is_empty() => match EnvFilter::try_new(&spec) {
            Ok(f) => (f, None),
            Err(e) => (EnvFilter::new(DEFAULT_FILTER), Some(format!("{spec}: {e}"))),
        },
        _ => (EnvFilter::new(DEFAULT_FILTER), None),
    };
    let plain = !std::io::stderr().is_terminal() || std::env::var_os("JOURNAL_STREAM").is_some();
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(!plain)
        .with_target(false);
    // An already installed subscriber (none in this binary) would be kept.
    let _ = if plain {
        builder.without_time().try_init()
    } else {
        builder.try_init()
    };
    if let Some(bad) = bad {
        tracing::warn!("RUST_LOG ignored ({bad}); using `{DEFAULT_FILTER}`");
    }
}
