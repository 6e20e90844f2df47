//! Speed of the full measurement pipeline on a rendered 1440x1080 reference frame (the twin's
//! reference rig, api-10rd, noise 2 DN, speckle): median and p90 per stage over repeated runs.
//! Run: `cargo bench --bench pipeline` (a few seconds after the one render).

use std::path::Path;
use std::time::Instant;
use threadgauge::optics::rig::Rig;
use threadgauge::optics::true_calibration;
use threadgauge::sim::{SimOptions, Simulator};
use threadgauge::thread::params::ThreadNominal;
use threadgauge::thread::spec::{InternalThread, PipeSize, ThreadErrors, ThreadForm};
use threadgauge::vision::pipeline::{Pipeline, PipelineOptions, StageTimings};

fn stats(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(|a, b| a.total_cmp(b));
    (v[v.len() / 2], v[(v.len() * 9) / 10])
}

fn main() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/hw/rigs/reference.toml");
    let rig = match Rig::load(Path::new(path)) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("cannot load the reference rig: {e}");
            std::process::exit(1);
        }
    };
    let thread = match InternalThread::new(
        ThreadForm::Api10Rd,
        PipeSize::Tubing2_7_8,
        ThreadErrors::default(),
    ) {
        Ok(t) => t,
        Err(e) => {
            eprintln!("thread: {e}");
            std::process::exit(1);
        }
    };
    let sim = match Simulator::new(
        &rig,
        thread,
        SimOptions {
            seed: 5,
            ..SimOptions::default()
        },
    ) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("simulator: {e}");
            std::process::exit(1);
        }
    };
    let t = Instant::now();
    let (img, _) = sim.render_frame(0, true);
    eprintln!(
        "rendered the reference frame in {:.2} s",
        t.elapsed().as_secs_f64()
    );
    let calib = true_calibration(&rig);
    let nominal = ThreadNominal::from_spec(ThreadForm::Api10Rd.spec());
    let t = Instant::now();
    let mut pipe = match Pipeline::new(&calib, &rig, &nominal, PipelineOptions::default()) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("pipeline: {e}");
            std::process::exit(1);
        }
    };
    eprintln!(
        "pipeline set-up (regions from the calibration) {:.2} s",
        t.elapsed().as_secs_f64()
    );
    let runs = 40;
    let mut timings: Vec<StageTimings> = Vec::with_capacity(runs);
    for i in 0..runs + 3 {
        let r = match pipe.measure_frame(&img) {
            Ok(r) => r,
            Err(e) => {
                eprintln!("measure: {e}");
                std::process::exit(1);
            }
        };
        if i == 0 {
            if let Some(p) = &r.params {
                println!(
                    "result: pitch {:.4} mm, height {:.4} mm, taper {:.2} mm/m, {}",
                    p.pitch_mm,
                    p.thread_height_mm,
                    p.taper_mm_per_m,
                    p.verdict.as_str()
                );
            }
            for f in &r.failures {
                println!("face {} failed at {:?}: {}", f.face, f.stage, f.reason);
            }
        }
        if i >= 3 {
            timings.push(r.timing);
        }
    }
    println!("pipeline on a 1440x1080 reference frame, {runs} runs (microseconds):");
    println!("{:<12} {:>10} {:>10}", "stage", "median", "p90");
    for (name, f) in [
        (
            "extract",
            (|t: &StageTimings| t.extract) as fn(&StageTimings) -> f64,
        ),
        ("stereo", |t| t.stereo),
        ("triangulate", |t| t.triangulate),
        ("params", |t| t.params),
        ("total", |t| t.total),
    ] {
        let (m, p90) = stats(timings.iter().map(f).collect());
        println!("{name:<12} {m:>10.0} {p90:>10.0}");
    }
}
