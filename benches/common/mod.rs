//! Set-up shared by the benchmarks: the reference rig and a twin of it, exiting with a message
//! where either cannot be made (a benchmark has no caller to return an error to).

#![allow(dead_code)]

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
