//! Speed of the full measurement pipeline on a rendered 1440x1080 reference frame (the twin's
//! reference rig, api-10rd, noise 2 DN, speckle): median and p90 per stage over repeated runs.
//! Measured three ways: direct calls (with the pipeline's persistent worker), single-threaded,
//! and through `run`'s own code path (the frame replayed through the frame path, measured by
//! `MeasureProcessor` in the processing thread), with plain threads and with `--realtime`.
//! Run: `cargo bench --all-features --bench pipeline` (a few seconds after the one render).

#[path = "../tests/acquire_support/mod.rs"]
mod acquire_support;
mod common;

use std::time::Instant;
use threadgauge::acquire::{AcquireConfig, FramePath, StatsReport};
use threadgauge::app::processor::{MeasureProcessor, Measured};
use threadgauge::base::LaserState;
use threadgauge::driver::camera::replay::Pacing;
use threadgauge::optics::true_calibration;
use threadgauge::thread::params::ThreadNominal;
use threadgauge::thread::spec::ThreadForm;
use threadgauge::vision::pipeline::{Pipeline, PipelineOptions, StageTimings};

/// Threads of this process now (/proc/self/task).
fn threads_now() -> usize {
    std::fs::read_dir("/proc/self/task")
        .map(|d| d.count())
        .unwrap_or(0)
}

/// Prints median and p90 per stage (and the frame path's own processing time and real-time
/// outcome, when measured through it).
fn print_stages(label: &str, timings: &[StageTimings], report: Option<&StatsReport>) {
    if timings.is_empty() {
        println!("== {label}: no frame measured");
        return;
    }
    println!("== {label} (microseconds):");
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
    if let Some(r) = report {
        println!(
            "frame path: processing p50 {:.0} us p99 {:.0} us (histogram bucket edges); dropped {}",
            r.process.p50_us,
            r.process.p99_us,
            r.dropped()
        );
        for (what, st) in [
            ("processing thread", &r.realtime),
            ("worker", &r.realtime_worker),
        ] {
            if let Some(s) = st {
                println!("{what}: {}; {}", s.affinity, s.scheduling);
            }
        }
    }
    let (m, _) = stats(timings.iter().map(|t| t.total).collect());
    println!(
        "RESULT [{label}] median_total_ms={:.2} (target <= 5: {})",
        m / 1000.0,
        if m <= 5000.0 { "met" } else { "NOT met" }
    );
}

fn stats(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(|a, b| a.total_cmp(b));
    (v[v.len() / 2], v[(v.len() * 9) / 10])
}

fn main() {
    let rig = common::reference_rig();
    let sim = common::reference_simulator(&rig);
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
    // 1. Direct calls on this thread (the pipeline's worker beside it, started on the first
    //    frame): the figures of earlier sessions.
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
    print_stages(
        &format!("direct calls on the bench thread + the pipeline's worker, {runs} runs"),
        &timings,
        None,
    );
    let single = {
        let mut p = Pipeline::new(
            &calib,
            &rig,
            &nominal,
            PipelineOptions {
                single_thread: true,
                ..PipelineOptions::default()
            },
        )
        .unwrap_or_else(|e| {
            eprintln!("pipeline: {e}");
            std::process::exit(1)
        });
        let mut t = Vec::new();
        for i in 0..runs + 3 {
            if let Ok(r) = p.measure_frame(&img) {
                if i >= 3 {
                    t.push(r.timing);
                }
            }
        }
        t
    };
    print_stages(
        &format!("single-threaded (PipelineOptions::single_thread), {runs} runs"),
        &single,
        None,
    );

    // 2. run's own configuration: the frame is replayed through the frame path and measured by
    //    MeasureProcessor in the processing thread with the pipeline's persistent worker, with
    //    plain threads (run's default) and with run --realtime's pinning and SCHED_FIFO.
    let tmp = match tempfile::tempdir() {
        Ok(t) => t,
        Err(e) => {
            eprintln!("temp dir: {e}");
            std::process::exit(1);
        }
    };
    let cap = tmp.path().join("ref");
    acquire_support::write_images(
        &cap,
        std::slice::from_ref(&img),
        400.0,
        0.0,
        20_000,
        &|_| LaserState::On,
    );
    // What each half of --realtime buys: the cores pinned with normal scheduling, and
    // SCHED_FIFO without pinning (diagnostics of the plain-thread figure).
    let pinned_only = |c: AcquireConfig| {
        let rt = c.clone().realtime();
        AcquireConfig {
            pin_core: rt.pin_core,
            worker_core: rt.worker_core,
            ..c
        }
    };
    let fifo_only = |c: AcquireConfig| {
        let rt = c.clone().realtime();
        AcquireConfig {
            fifo_priority: rt.fifo_priority,
            worker_fifo_priority: rt.worker_fifo_priority,
            ..c
        }
    };
    type Mode = fn(AcquireConfig) -> AcquireConfig;
    let modes: [(&str, Mode); 4] = [
        ("run (plain threads)", std::convert::identity),
        ("run --realtime", AcquireConfig::realtime),
        ("pinned, normal scheduling", pinned_only),
        ("SCHED_FIFO, not pinned", fifo_only),
    ];
    // PIPELINE_BENCH_MODES=0,2 runs only those of the modes above (e.g. under `perf sched`).
    let only: Option<Vec<usize>> = std::env::var("PIPELINE_BENCH_MODES")
        .ok()
        .map(|v| v.split(',').filter_map(|k| k.trim().parse().ok()).collect());
    for (k, (label, mode)) in modes.into_iter().enumerate() {
        if only.as_ref().is_some_and(|o| !o.contains(&k)) {
            continue;
        }
        let pipe = match Pipeline::new(&calib, &rig, &nominal, PipelineOptions::default()) {
            Ok(p) => p,
            Err(e) => {
                eprintln!("pipeline: {e}");
                std::process::exit(1);
            }
        };
        let base = AcquireConfig {
            max_frames: Some(runs as u64 + 3),
            channel_capacity: 2,
            progress_every: None,
            ..AcquireConfig::default()
        };
        let cfg = mode(base);
        let threads_before = threads_now();
        // 25 fps: each frame is measured alone (no queueing behind the previous one).
        let path = match FramePath::start(
            acquire_support::replay(&cap, Pacing::FixedRate(25.0), 4),
            MeasureProcessor::new(pipe),
            cfg,
            None,
        ) {
            Ok(p) => p,
            Err(e) => {
                eprintln!("frame path: {e}");
                std::process::exit(1);
            }
        };
        let mut t = Vec::new();
        let mut k = 0;
        let mut threads_mid = 0;
        while let Ok(p) = path
            .results()
            .recv_timeout(std::time::Duration::from_secs(10))
        {
            if let Measured::Frame(Ok(r)) = p.output {
                if k >= 3 {
                    t.push(r.timing);
                }
                if k == 3 {
                    threads_mid = threads_now();
                }
            }
            k += 1;
            if k == runs + 3 {
                break;
            }
        }
        let threads_end = threads_now();
        let (_, report) = path.wait();
        print_stages(
            &format!(
                "{label}: processing thread + the pipeline's worker, {} frames (threads: {threads_before} before, {threads_mid} after 3 frames, {threads_end} at the end)",
                t.len()
            ),
            &t,
            Some(&report),
        );
    }
    println!("machine load (1/5/15 min): {}", common::loadavg());
    extract_detail(&pipe, &img);
}

/// Runs the extractor alone over the pipeline's own regions: sub-stage split per region, and
/// writes the frame and the regions' bounding rectangles to target/extract-bench/ for the
/// OpenCV peer (benches/peer/extract_opencv.py), so both process exactly the same pixels.
fn extract_detail(pipe: &Pipeline, img: &threadgauge::base::FrameImage) {
    use threadgauge::base::FrameImage;
    use threadgauge::vision::line::{ImageView, LineExtractor, Region};
    let FrameImage::Mono8(gray) = img else {
        eprintln!("reference frame is not 8-bit; no extractor detail");
        return;
    };
    let (w, h) = (gray.width() as usize, gray.height() as usize);
    let view = match ImageView::new(gray.as_raw(), w, h, w) {
        Ok(v) => v,
        Err(e) => {
            eprintln!("view: {e}");
            return;
        }
    };
    let params = pipe.extract_params(8);
    let mut ex = match LineExtractor::new(params.clone()) {
        Ok(e) => e,
        Err(e) => {
            eprintln!("extractor: {e}");
            return;
        }
    };
    let regs = pipe.regions();
    let mut rects = Vec::new();
    println!(
        "extractor detail over the pipeline's regions (FWHM {:.2} px, sigma {:.2} px), microseconds:",
        params.line_width_px,
        params.sigma()
    );
    println!(
        "{:<10} {:>9} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>7}",
        "region",
        "rect",
        "mask px",
        "filt px",
        "cleanup",
        "filter",
        "link",
        "refine",
        "total",
        "points"
    );
    let runs = 30;
    let mut totals = Vec::new();
    for (vi, name) in [(0usize, "left"), (1, "right")] {
        for (face, reg) in regs.regions[vi].iter().enumerate() {
            if reg.area_px == 0 {
                continue;
            }
            rects.push(format!(
                "{{\"view\": \"{name}\", \"face\": {face}, \"rect\": [{}, {}, {}, {}]}}",
                reg.x, reg.y, reg.width, reg.height
            ));
            let region = Region::rect(reg.x, reg.y, reg.width, reg.height).with_mask(&reg.mask);
            let mut acc = vec![[0f64; 5]; 0];
            let mut pts = 0;
            let mut filt = 0;
            let mut nruns = 0;
            for _ in 0..runs {
                let tr = Instant::now();
                let lines = match ex.extract(&view, &region, None) {
                    Ok(l) => l,
                    Err(e) => {
                        eprintln!("extract: {e}");
                        return;
                    }
                };
                pts = lines.iter().map(|l| l.points.len()).sum::<usize>();
                let s = ex.stats();
                filt = s.filtered_px;
                nruns = s.filter_runs;
                acc.push([
                    s.cleanup_us,
                    s.filter_us,
                    s.link_us,
                    s.refine_us,
                    tr.elapsed().as_secs_f64() * 1e6,
                ]);
            }
            let med = |k: usize| {
                let mut v: Vec<f64> = acc.iter().map(|a| a[k]).collect();
                stats(std::mem::take(&mut v)).0
            };
            let m = [med(0), med(1), med(2), med(3), med(4)];
            totals.push(m);
            println!(
                "{:<10} {:>9} {:>8} {:>8} {:>8.0} {:>8.0} {:>8.0} {:>8.0} {:>8.0} {:>7}",
                format!("{name} {face}"),
                format!("{}x{}", reg.width, reg.height),
                reg.area_px,
                format!("{filt}/{nruns}"),
                m[0],
                m[1],
                m[2],
                m[3],
                m[4],
                pts
            );
        }
    }
    // All regions in turn, as the pipeline runs them.
    let mut seq = Vec::new();
    let mut stage_sum = [0f64; 4];
    let mut cpu = Vec::new();
    for _ in 0..runs {
        let t = Instant::now();
        let c0 = common::thread_cpu_us();
        for vi in 0..2 {
            for reg in &regs.regions[vi] {
                if reg.area_px == 0 {
                    continue;
                }
                let region = Region::rect(reg.x, reg.y, reg.width, reg.height).with_mask(&reg.mask);
                if let Ok(l) = ex.extract(&view, &region, None) {
                    std::hint::black_box(l);
                }
                let s = ex.stats();
                for (a, v) in
                    stage_sum
                        .iter_mut()
                        .zip([s.cleanup_us, s.filter_us, s.link_us, s.refine_us])
                {
                    *a += v / runs as f64;
                }
            }
        }
        seq.push(t.elapsed().as_secs_f64() * 1e6);
        cpu.push(common::thread_cpu_us() - c0);
    }
    let min = seq.iter().copied().fold(f64::INFINITY, f64::min);
    let cpu_min = cpu.iter().copied().fold(f64::INFINITY, f64::min);
    let (cpu_med, _) = stats(cpu);
    let (m, p90) = stats(seq);
    println!(
        "ours, 8 regions in turn: min {min:.0} us, median {m:.0} us, p90 {p90:.0} us; mean stages: cleanup {:.0}, filter {:.0}, link {:.0}, refine {:.0}",
        stage_sum[0], stage_sum[1], stage_sum[2], stage_sum[3]
    );
    println!("ours, 8 regions in turn, CPU time: min {cpu_min:.0} us, median {cpu_med:.0} us");
    // The whole frame as one region (no regions from the geometry).
    let full = Region::full(w, h);
    let (mut fr, mut fc) = (Vec::new(), Vec::new());
    for _ in 0..10 {
        let t = Instant::now();
        let c0 = common::thread_cpu_us();
        if let Ok(l) = ex.extract(&view, &full, None) {
            std::hint::black_box(l);
        }
        fr.push(t.elapsed().as_secs_f64() * 1e6);
        fc.push(common::thread_cpu_us() - c0);
    }
    let fmin = fr.iter().copied().fold(f64::INFINITY, f64::min);
    let (fm, _) = stats(fr);
    let (fcm, _) = stats(fc);
    println!(
        "ours, whole frame as one region: min {fmin:.0} us, median {fm:.0} us, CPU median {fcm:.0} us"
    );
    let sum = |k: usize| totals.iter().map(|m| m[k]).sum::<f64>();
    println!(
        "{:<10} {:>9} {:>8} {:>8} {:>8.0} {:>8.0} {:>8.0} {:>8.0}",
        "sum",
        "",
        "",
        "",
        sum(0),
        sum(1),
        sum(2),
        sum(3)
    );
    let out = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("target/extract-bench");
    let written = std::fs::create_dir_all(&out)
        .and_then(|_| {
            gray.save(out.join("pipeline-frame.png"))
                .map_err(std::io::Error::other)
        })
        .and_then(|_| {
            std::fs::write(
                out.join("pipeline-regions.json"),
                format!(
                    "{{\"fwhm_px\": {}, \"sigma_px\": {}, \"low_contrast_dn\": {}, \"regions\": [{}]}}\n",
                    params.line_width_px,
                    params.sigma(),
                    params.low_contrast_dn,
                    rects.join(", ")
                ),
            )
        });
    match written {
        Ok(()) => println!("frame and regions for the peer: {}", out.display()),
        Err(e) => eprintln!("cannot write {}: {e}", out.display()),
    }
}
