//! Speed of the full measurement pipeline on a rendered 1440x1080 reference frame (the twin's
//! reference rig, api-10rd, noise 2 DN, speckle): median and p90 per stage over repeated runs.
//! Run: `cargo bench --bench pipeline` (a few seconds after the one render).

mod common;

use std::time::Instant;
use threadgauge::optics::true_calibration;
use threadgauge::sim::SimOptions;
use threadgauge::thread::params::ThreadNominal;
use threadgauge::thread::spec::{ThreadErrors, ThreadForm};
use threadgauge::vision::pipeline::{Pipeline, PipelineOptions, StageTimings};

/// CPU time of this thread, microseconds (robust to other processes on the machine).
fn thread_cpu_us() -> f64 {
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

fn stats(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(|a, b| a.total_cmp(b));
    (v[v.len() / 2], v[(v.len() * 9) / 10])
}

fn main() {
    let rig = common::reference_rig();
    let sim = common::simulator(
        &rig,
        ThreadForm::Api10Rd,
        ThreadErrors::default(),
        SimOptions {
            seed: 5,
            ..SimOptions::default()
        },
    );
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
        let c0 = thread_cpu_us();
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
        cpu.push(thread_cpu_us() - c0);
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
        let c0 = thread_cpu_us();
        if let Ok(l) = ex.extract(&view, &full, None) {
            std::hint::black_box(l);
        }
        fr.push(t.elapsed().as_secs_f64() * 1e6);
        fc.push(thread_cpu_us() - c0);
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
