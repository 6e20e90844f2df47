//! Shared by the measure_twin_* tests: renders captures with the digital twin (sim's pub API)
//! on the reference rig and measures them with the pipeline.
#![allow(dead_code)]

use std::path::Path;
use threadgauge::base::rig::Rig;
use threadgauge::capture::Truth;
use threadgauge::optics::true_calibration;
use threadgauge::sim::{SimOptions, Simulator};
use threadgauge::thread::params::{ThreadNominal, ThreadParams};
use threadgauge::thread::spec::{InternalThread, PipeSize, ThreadErrors, ThreadForm};
use threadgauge::vision::pipeline::{FrameResult, Pipeline, PipelineOptions};

/// The reference rig, placed with the given radial offset and tilt.
pub fn reference_rig(offset_mm: f64, tilt_deg: f64) -> Rig {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/hw/rigs/reference.toml");
    let mut rig = threadgauge::optics::load_rig(Path::new(path))
        .unwrap_or_else(|e| panic!("reference rig missing or invalid ({path}): {e}"));
    rig.placement.radial_offset_mm = offset_mm;
    rig.placement.tilt_deg = tilt_deg;
    rig
}

/// One rendered-and-measured capture.
pub struct Measured {
    /// Per-frame results.
    pub frames: Vec<FrameResult>,
    /// The twin's truth.
    pub truth: Truth,
}

/// Renders `frames` frames (probe turned `rotate_deg` between frames) and measures each.
pub fn render_and_measure(
    form: ThreadForm,
    errors: ThreadErrors,
    offset_mm: f64,
    tilt_deg: f64,
    seed: u64,
    frames: u64,
    rotate_deg: f64,
) -> Measured {
    let opts = SimOptions {
        seed,
        rotate_deg_per_frame: rotate_deg,
        ..SimOptions::default()
    };
    render_and_measure_with(form, errors, offset_mm, tilt_deg, opts, frames)
}

/// As [`render_and_measure`] with the twin's options given in full (noise, speckle, blur,
/// seed and the turn between frames all from `opts`).
pub fn render_and_measure_with(
    form: ThreadForm,
    errors: ThreadErrors,
    offset_mm: f64,
    tilt_deg: f64,
    opts: SimOptions,
    frames: u64,
) -> Measured {
    let rig = reference_rig(offset_mm, tilt_deg);
    let thread = InternalThread::new(form, PipeSize::Tubing2_7_8, errors).expect("thread");
    let sim = Simulator::new(&rig, thread, opts).expect("simulator");
    let calib = true_calibration(&rig);
    let nominal = ThreadNominal::from_spec(form.spec());
    let mut pipe =
        Pipeline::new(&calib, &rig, &nominal, PipelineOptions::default()).expect("pipeline");
    let mut out = Vec::new();
    let mut truths = Vec::new();
    for seq in 0..frames {
        let (img, ft) = sim.render_frame(seq, true);
        out.push(pipe.measure_frame(&img).expect("frame"));
        truths.push(ft);
    }
    Measured {
        frames: out,
        truth: sim.truth(truths),
    }
}

/// Frame parameters, failing the test with the frame's failures if none.
pub fn params(r: &FrameResult) -> &ThreadParams {
    r.params
        .as_ref()
        .unwrap_or_else(|| panic!("frame not measured: {:?}", r.failures))
}
