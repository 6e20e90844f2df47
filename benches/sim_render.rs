//! Speed of the digital twin: one 1440x1080 reference frame (target: under 3 s on the
//! project's 2-core machine). Run: `cargo bench --bench sim_render`.

mod common;

use std::time::Instant;
use threadgauge::sim::SimOptions;
use threadgauge::thread::spec::{ThreadErrors, ThreadForm};

/// CPU time of this process (user + system), seconds, from /proc/self/stat.
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let rest = stat.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

fn main() {
    let rig = common::reference_rig();
    let opts = SimOptions {
        seed: 1,
        rotate_deg_per_frame: 5.0,
        ..SimOptions::default()
    };
    let sim = common::simulator(&rig, ThreadForm::Api10Rd, ThreadErrors::default(), opts);
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    let n = 5;
    let mut total = Vec::new();
    let cpu0 = cpu_seconds();
    let mut truth = Vec::new();
    for seq in 0..n {
        let pose = sim.pose(seq);
        let t0 = Instant::now();
        let sections = sim.lit_sections(&pose);
        let _ = sim.centrelines(&pose, &sections);
        truth.push(t0.elapsed().as_secs_f64());
        let t1 = Instant::now();
        let (img, _) = sim.render_frame(seq, true);
        total.push(t1.elapsed().as_secs_f64());
        assert_eq!(img.width(), 1440);
    }
    let cpu_per_frame = match (cpu0, cpu_seconds()) {
        (Some(a), Some(b)) => (b - a) / n as f64,
        _ => f64::NAN,
    };
    let t2 = Instant::now();
    let _ = sim.render_frame(0, false);
    let off = t2.elapsed().as_secs_f64();
    total.sort_by(f64::total_cmp);
    truth.sort_by(f64::total_cmp);
    println!(
        "sim_render: 1440x1080 reference frame, {cores} threads, {n} frames: median {:.3} s (min {:.3}, max {:.3}); \
         of which lit curves + true centrelines {:.3} s; laser-off frame {:.3} s; CPU {:.3} s per frame (wall time grows with other load on the machine)",
        total[n as usize / 2],
        total[0],
        total[n as usize - 1],
        truth[n as usize / 2],
        off,
        cpu_per_frame
    );
}
