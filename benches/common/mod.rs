//! Set-up shared by the benchmarks: the reference rig and a twin of it, exiting with a message
//! where either cannot be made (a benchmark has no caller to return an error to).

#![allow(dead_code)]

pub mod solved;

use std::path::Path;
use threadgauge::base::rig::Rig;
use threadgauge::sim::{SimOptions, Simulator};
use threadgauge::thread::spec::{InternalThread, PipeSize, ThreadErrors, ThreadForm};

/// Prints `what: error` and exits with status 1.
pub fn or_exit<T, E: std::fmt::Display>(r: Result<T, E>, what: &str) -> T {
    match r {
        Ok(v) => v,
        Err(e) => {
            eprintln!("{what}: {e}");
            std::process::exit(1);
        }
    }
}

/// The reference rig, hw/rigs/reference.toml.
pub fn reference_rig() -> Rig {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/hw/rigs/reference.toml");
    or_exit(
        threadgauge::optics::load_rig(Path::new(path)),
        "cannot load the reference rig",
    )
}

/// A twin of `rig` in a 2-7/8 in tubing box of `form` with `errors`.
pub fn simulator(rig: &Rig, form: ThreadForm, errors: ThreadErrors, opts: SimOptions) -> Simulator {
    let thread = or_exit(
        InternalThread::new(form, PipeSize::Tubing2_7_8, errors),
        "thread",
    );
    or_exit(Simulator::new(rig, thread, opts), "simulator")
}

/// The twin of the benchmarks' reference frame: `rig` in an API 10-round box, no thread
/// errors, default options with seed 5.
pub fn reference_simulator(rig: &Rig) -> Simulator {
    simulator(
        rig,
        ThreadForm::Api10Rd,
        ThreadErrors::default(),
        SimOptions {
            seed: 5,
            ..SimOptions::default()
        },
    )
}

/// CPU time of this thread, microseconds (robust to other processes on the machine).
pub fn thread_cpu_us() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec into the valid, exclusively borrowed `ts`.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    if rc != 0 {
        return f64::NAN;
    }
    ts.tv_sec as f64 * 1e6 + ts.tv_nsec as f64 * 1e-3
}

/// The machine's load averages over 1, 5 and 15 minutes ("?" where unreadable).
pub fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "?".into())
}
