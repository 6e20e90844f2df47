//! The process's shutdown request: SIGINT, SIGTERM and SIGHUP switch every laser off at once
//! and ask the workflows to stop; a panic anywhere switches the lasers off and asks the same.
//!
//! The binary installs the hooks ([`install`]) and decides the exit status ([`exit_status`]);
//! the workflows only poll the stop flag ([`stop_flag`]), finish their files and return.

use crate::driver::laser;
use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::Duration;

/// The signals that request a shutdown.
pub const SIGNALS: [i32; 3] = [
    signal_hook::consts::SIGINT,
    signal_hook::consts::SIGTERM,
    signal_hook::consts::SIGHUP,
];

/// What asked for the shutdown, in [`REQUEST`]: 0 none, a signal number, or [`PANIC`].
static REQUEST: AtomicI32 = AtomicI32::new(0);
/// [`REQUEST`] after a panic.
const PANIC: i32 = -1;
static STOP: OnceLock<Arc<AtomicBool>> = OnceLock::new();
static INSTALLED: OnceLock<Result<(), String>> = OnceLock::new();

/// Errors installing the hooks.
#[derive(Debug, thiserror::Error)]
#[error("cannot install the shutdown hooks (signals {signals:?}): {detail}")]
pub struct ShutdownError {
    /// The signals asked for.
    pub signals: [i32; 3],
    /// The OS error.
    pub detail: String,
}

/// The process-wide stop flag: set by a shutdown request, polled by every workflow.
pub fn stop_flag() -> Arc<AtomicBool> {
    STOP.get_or_init(|| Arc::new(AtomicBool::new(false)))
        .clone()
}

/// The cause of the shutdown request, if one came.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cause {
    /// A signal (its number).
    Signal(i32),
    /// A panic on some thread.
    Panic,
}

impl Cause {
    /// The conventional exit status: 128 + the signal number (130 SIGINT, 143 SIGTERM,
    /// 129 SIGHUP), 101 after a panic.
    pub fn exit_status(self) -> u8 {
        match self {
            Cause::Signal(s) => (128 + s).clamp(0, 255) as u8,
            Cause::Panic => 101,
        }
    }
}

impl std::fmt::Display for Cause {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Cause::Signal(s) => f.write_str(signal_name(*s)),
            Cause::Panic => f.write_str("a panic"),
        }
    }
}

/// The name of a signal number (`SIGINT`, ...).
pub fn signal_name(sig: i32) -> &'static str {
    match sig {
        signal_hook::consts::SIGINT => "SIGINT",
        signal_hook::consts::SIGTERM => "SIGTERM",
        signal_hook::consts::SIGHUP => "SIGHUP",
        _ => "a signal",
    }
}

/// What requested the shutdown, if anything has.
pub fn cause() -> Option<Cause> {
    match REQUEST.load(Ordering::SeqCst) {
        0 => None,
        PANIC => Some(Cause::Panic),
        s => Some(Cause::Signal(s)),
    }
}

/// Requests a shutdown: lasers off (latched), stop flag set. The first cause is kept.
pub fn request(cause: Cause) {
    let code = match cause {
        Cause::Signal(s) => s,
        Cause::Panic => PANIC,
    };
    let _ = REQUEST.compare_exchange(0, code, Ordering::SeqCst, Ordering::SeqCst);
    stop_flag().store(true, Ordering::SeqCst);
}

/// Installs the hooks once per process: a thread that, on SIGINT, SIGTERM or SIGHUP, switches
/// every open laser off (waiting up to 200 ms for each link) and sets the stop flag; a panic
/// hook that writes LASER OFF to every open controller and requests the shutdown. The stop
/// flag itself is set inside the signal handler too, so a loop sees it at once.
pub fn install() -> Result<(), ShutdownError> {
    let r = INSTALLED.get_or_init(|| {
        let stop = stop_flag();
        for sig in SIGNALS {
            signal_hook::flag::register(sig, stop.clone()).map_err(|e| e.to_string())?;
        }
        let mut signals =
            signal_hook::iterator::Signals::new(SIGNALS).map_err(|e| e.to_string())?;
        std::thread::Builder::new()
            .name("tg-signals".into())
            .spawn(move || {
                for sig in signals.forever() {
                    let first = cause().is_none();
                    request(Cause::Signal(sig));
                    let n = laser::switch_all_off(
                        &format!("{} received", signal_name(sig)),
                        Duration::from_millis(200),
                    );
                    if first {
                        tracing::warn!(
                            "{}: lasers switched off ({n} confirmed); stopping",
                            signal_name(sig)
                        );
                    }
                }
            })
            .map_err(|e| e.to_string())?;
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            laser::emergency_off("a panic");
            let _ = REQUEST.compare_exchange(0, PANIC, Ordering::SeqCst, Ordering::SeqCst);
            if let Some(stop) = STOP.get() {
                stop.store(true, Ordering::SeqCst);
            }
            previous(info);
        }));
        Ok(())
    });
    r.clone().map_err(|detail| ShutdownError {
        signals: SIGNALS,
        detail,
    })
}

/// The exit status the binary should end with after a shutdown request, if one came.
pub fn exit_status() -> Option<u8> {
    cause().map(Cause::exit_status)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exit_status_follows_the_signal() {
        assert_eq!(
            Cause::Signal(signal_hook::consts::SIGINT).exit_status(),
            130
        );
        assert_eq!(
            Cause::Signal(signal_hook::consts::SIGTERM).exit_status(),
            143
        );
        assert_eq!(
            Cause::Signal(signal_hook::consts::SIGHUP).exit_status(),
            129
        );
        assert_eq!(Cause::Panic.exit_status(), 101);
        assert_eq!(
            Cause::Signal(signal_hook::consts::SIGTERM).to_string(),
            "SIGTERM"
        );
    }
}
