//! The accuracy table of docs/measurement.md ("Accuracy end to end"): the twin with the lens
//! from the rig (f/4 and f/8), measured with the true calibration and with one solved from
//! rendered checkerboards (stereo pair) and a rendered setting ring (prism faces); single
//! frames and 8-frame captures turned 5 deg per frame; plus a wrong-distortion calibration and
//! how many of its frames the self-check flags.
//!
//! `cargo bench --bench accuracy_e2e` (ACC_CAPTURES=n captures per row, default 4; ACC_F=8
//! for one f-number only; ACC_EXTRA_DISTORTION_PX=x for the twin's distortion beyond Brown). Not a timing: the numbers are errors against the twin's truth.

mod common;

use common::solved::{rig, solved_calibration};
use std::time::Instant;
use threadgauge::base::rig::Rig;
use threadgauge::base::Calibration;
use threadgauge::optics::true_calibration;
use threadgauge::sim::{SimOptions, Simulator};
use threadgauge::thread::params::{combine_frames, ThreadNominal};
use threadgauge::thread::spec::{InternalThread, PipeSize, ThreadErrors, ThreadForm};
use threadgauge::vision::pipeline::{Pipeline, PipelineOptions};

const FRAMES: u64 = 8;

#[derive(Default)]
struct Row {
    single: [Vec<f64>; 3],
    combined: [Vec<f64>; 3],
    frames: usize,
    suspect: usize,
    plane_um: Vec<f64>,
}

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64).sqrt()
}

fn mae(v: &[f64]) -> f64 {
    v.iter().map(|x| x.abs()).sum::<f64>() / v.len().max(1) as f64
}

fn max_abs(v: &[f64]) -> f64 {
    v.iter().fold(0.0, |a, x| a.max(x.abs()))
}

/// `captures` captures of 8 frames turned 5 deg, placements cycling through offsets and tilts.
fn measure(rig: &Rig, cals: &[&Calibration], captures: usize) -> Vec<Row> {
    let nominal = ThreadNominal::from_spec(ThreadForm::Api10Rd.spec());
    let placements = [(0.0, 0.0), (0.5, 0.2), (1.0, -0.3), (0.3, 0.5)];
    let mut rows: Vec<Row> = cals.iter().map(|_| Row::default()).collect();
    for c in 0..captures {
        let (off, tilt) = placements[c % placements.len()];
        let mut r = rig.clone();
        r.placement.radial_offset_mm = off;
        r.placement.tilt_deg = tilt;
        let thread = InternalThread::new(
            ThreadForm::Api10Rd,
            PipeSize::Tubing2_7_8,
            ThreadErrors::default(),
        )
        .expect("thread");
        let sim = Simulator::new(
            &r,
            thread,
            SimOptions {
                seed: 300 + c as u64,
                rotate_deg_per_frame: 5.0,
                unmodelled: unmodelled(),
                ..SimOptions::default()
            },
        )
        .expect("sim");
        if c == 0 {
            let l = sim.lens();
            let fd = l.focus_distance_mm;
            eprintln!(
                "f/{}: grain {:.2} px, diffraction {:.2} px, focus {:.1} mm, blur at focus +-5 mm {:.2} / {:.2} px",
                r.camera.f_number,
                l.speckle_grain_px,
                l.diffraction_sigma_px,
                fd,
                sim.blur_sigma_px(fd - 5.0),
                sim.blur_sigma_px(fd + 5.0)
            );
        }
        let truth = sim.truth(Vec::new());
        let tv = [truth.pitch_mm, truth.thread_height_mm, truth.taper_mm_per_m];
        let scale = [1e3, 1e3, 1.0];
        let frames: Vec<_> = (0..FRAMES).map(|s| sim.render_frame(s, true).0).collect();
        for (row, cal) in rows.iter_mut().zip(cals) {
            let mut pipe =
                Pipeline::new(cal, &r, &nominal, PipelineOptions::default()).expect("pipeline");
            let mut results = Vec::new();
            for img in &frames {
                let res = pipe.measure_frame(img).expect("frame");
                row.frames += 1;
                row.suspect += res.calibration.suspect as usize;
                row.plane_um.push(res.calibration.plane_residual_um);
                if let Some(p) = &res.params {
                    let v = [p.pitch_mm, p.thread_height_mm, p.taper_mm_per_m];
                    for k in 0..3 {
                        row.single[k].push((v[k] - tv[k]) * scale[k]);
                    }
                }
                results.push(res.params);
            }
            if let Some(cp) = combine_frames(&results, &nominal) {
                let v = [cp.pitch.value, cp.thread_height.value, cp.taper.value];
                for k in 0..3 {
                    row.combined[k].push((v[k] - tv[k]) * scale[k]);
                }
            }
        }
    }
    rows
}

/// The twin's unmodelled errors; ACC_EXTRA_DISTORTION_PX overrides the distortion beyond Brown.
fn unmodelled() -> threadgauge::sim::Unmodelled {
    let mut u = threadgauge::sim::Unmodelled::default();
    if let Some(e) = std::env::var("ACC_EXTRA_DISTORTION_PX")
        .ok()
        .and_then(|s| s.parse().ok())
    {
        u.extra_distortion_px = e;
    }
    u
}

fn main() {
    let captures: usize = std::env::var("ACC_CAPTURES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(4);
    let fs: Vec<f64> = match std::env::var("ACC_F").ok().and_then(|s| s.parse().ok()) {
        Some(f) => vec![f],
        None => vec![4.0, 8.0],
    };
    println!(
        "| lens | calibration | pitch 1 frame MAE / max (um) | height 1 frame MAE / max (um) | taper 1 frame MAE / max (mm/m) | pitch 8 frames MAE / max (um) | height 8 frames MAE / max (um) | taper 8 frames MAE / max (mm/m) | flagged suspect | plane residual min / median / max (um) |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|");
    for f in fs {
        let t0 = Instant::now();
        let rig = rig(f);
        let truth = true_calibration(&rig);
        let (solved, info) = solved_calibration(&rig);
        let mut wrong = truth.clone();
        wrong.left.intrinsics.dist[0] += 0.052;
        wrong.right.intrinsics.dist[0] += 0.052;
        eprintln!("f/{f}: solved calibration: {info}");
        let rows = measure(&rig, &[&truth, &solved, &wrong], captures);
        for (name, row) in ["true", "solved", "wrong k1 (+0.052)"].iter().zip(rows) {
            let mut plane = row.plane_um.clone();
            plane.sort_by(f64::total_cmp);
            println!(
                "| f/{f} | {name} | {:.2} / {:.2} | {:.2} / {:.2} | {:.2} / {:.2} | {:.2} / {:.2} | {:.2} / {:.2} | {:.3} / {:.3} | {} of {} | {:.1} / {:.1} / {:.1} |",
                mae(&row.single[0]),
                max_abs(&row.single[0]),
                mae(&row.single[1]),
                max_abs(&row.single[1]),
                mae(&row.single[2]),
                max_abs(&row.single[2]),
                mae(&row.combined[0]),
                max_abs(&row.combined[0]),
                mae(&row.combined[1]),
                max_abs(&row.combined[1]),
                mae(&row.combined[2]),
                max_abs(&row.combined[2]),
                row.suspect,
                row.frames,
                plane.first().copied().unwrap_or(0.0),
                plane.get(plane.len() / 2).copied().unwrap_or(0.0),
                plane.last().copied().unwrap_or(0.0),
            );
            eprintln!(
                "  {name}: single-frame RMS pitch {:.2} um, height {:.2} um, taper {:.2} mm/m; {} of {} frames measured",
                rms(&row.single[0]),
                rms(&row.single[1]),
                rms(&row.single[2]),
                row.single[0].len(),
                row.frames
            );
        }
        eprintln!("f/{f}: {:.0} s", t0.elapsed().as_secs_f64());
    }
}
