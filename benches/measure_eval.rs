//! Accuracy evaluation over 20 rendered captures of the reference rig (seeds 100..119, noise
//! 2 DN, speckle, radial offset up to 0.5 mm, tilt up to 0.3 deg, 8-round and 10-round):
//! single-frame mean absolute errors of pitch, height and taper against the twin's truth.
//! Too slow for the test suite (20 renders); the tests run a representative subset.
//! Run: `cargo bench --bench measure_eval`.

use std::path::Path;
use threadgauge::optics::rig::Rig;
use threadgauge::optics::true_calibration;
use threadgauge::sim::{SimOptions, Simulator};
use threadgauge::thread::params::ThreadNominal;
use threadgauge::thread::spec::{InternalThread, PipeSize, ThreadErrors, ThreadForm};
use threadgauge::vision::pipeline::{Pipeline, PipelineOptions};

fn main() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/hw/rigs/reference.toml");
    let base = match Rig::load(Path::new(path)) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("cannot load the reference rig: {e}");
            std::process::exit(1);
        }
    };
    let (mut ep, mut eh, mut et, mut n, mut failed) = (0.0, 0.0, 0.0, 0usize, 0usize);
    println!("seed form      offset  tilt   d_pitch_mm d_height_mm d_taper_mm_per_m");
    for i in 0..20u64 {
        let seed = 100 + i;
        let form = if i % 2 == 0 {
            ThreadForm::Api10Rd
        } else {
            ThreadForm::Api8Rd
        };
        // Deterministic spread of placements over the allowed range.
        let offset = 0.5 * (((i * 7) % 11) as f64 / 10.0) * if i % 3 == 0 { -1.0 } else { 1.0 };
        let tilt = 0.3 * (((i * 5) % 7) as f64 / 6.0) * if i % 4 < 2 { 1.0 } else { -1.0 };
        let mut rig = base.clone();
        rig.placement.radial_offset_mm = offset;
        rig.placement.tilt_deg = tilt;
        let thread = match InternalThread::new(form, PipeSize::Tubing2_7_8, ThreadErrors::default())
        {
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
                seed,
                ..SimOptions::default()
            },
        ) {
            Ok(s) => s,
            Err(e) => {
                eprintln!("simulator: {e}");
                std::process::exit(1);
            }
        };
        let calib = true_calibration(&rig);
        let nominal = ThreadNominal::from_spec(form.spec());
        let mut pipe = match Pipeline::new(&calib, &rig, &nominal, PipelineOptions::default()) {
            Ok(p) => p,
            Err(e) => {
                eprintln!("pipeline: {e}");
                std::process::exit(1);
            }
        };
        let (img, _) = sim.render_frame(0, true);
        let truth = sim.truth(Vec::new());
        match pipe.measure_frame(&img).ok().and_then(|r| r.params) {
            Some(p) => {
                let (dp, dh, dt) = (
                    p.pitch_mm - truth.pitch_mm,
                    p.thread_height_mm - truth.thread_height_mm,
                    p.taper_mm_per_m - truth.taper_mm_per_m,
                );
                println!(
                    "{seed:<4} {:<9} {offset:>6.2} {tilt:>6.2} {dp:>+11.5} {dh:>+11.5} {dt:>+11.3}",
                    form.name()
                );
                ep += dp.abs();
                eh += dh.abs();
                et += dt.abs();
                n += 1;
            }
            None => {
                println!(
                    "{seed:<4} {:<9} {offset:>6.2} {tilt:>6.2} not measured",
                    form.name()
                );
                failed += 1;
            }
        }
    }
    let nf = n.max(1) as f64;
    println!(
        "MAE over {n} captures ({failed} not measured): pitch {:.5} mm, height {:.5} mm, taper {:.3} mm/m (targets 0.002, 0.010, 1.5)",
        ep / nf,
        eh / nf,
        et / nf
    );
}
