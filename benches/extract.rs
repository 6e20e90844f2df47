//! Extraction benchmark (harness = false): a synthetic 1440x1080 8-bit frame with 8
//! tooth-shaped laser profiles (~330 px each, 2.5 px ripple over 55 px, FWHM 4 px, noise
//! 2 DN), one ROI per (sensor half, prism face) as the measure stage passes them. Prints
//! median and p90 per stage, writes the frame and ROIs for the OpenCV peer
//! (benches/peer/extract_opencv.py) to target/extract-bench/.
//! Run: cargo bench --bench extract

mod common;
#[path = "../tests/extract_support/mod.rs"]
mod extract_support;

use extract_support::{render_u8, Curve, Render};
use std::time::Instant;
use threadgauge::vision::line::{ExtractParams, ImageView, LineExtractor, Region};

const W: usize = 1440;
const H: usize = 1080;
const SUB_W: usize = 330;
const SUB_H: usize = 60;

fn pct(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

fn main() {
    if !std::env::args().any(|a| a == "--real-only") {
        twin_frame();
    }
    laser_real();
    if std::env::args().any(|a| a == "--real-only") {
        return;
    }
    let mut frame = vec![10u8; W * H];
    let mut rois = Vec::new();
    for k in 0..8 {
        let half = k / 4;
        let face = k % 4;
        let x0 = 40 + half * 720 + (face % 2) * 340;
        let y0 = 120 + face * 230;
        let o = Render {
            width: SUB_W,
            height: SUB_H,
            fwhm_px: 4.0,
            peak_dn: 150.0,
            background_dn: 10.0,
            noise_dn: 2.0,
            speckle: 0.0,
            speckle_grain_px: 1.5,
            seed: 1000 + k as u64,
        };
        let curve = Curve::Tooth {
            y0: 30.0,
            pp: 2.5,
            period: 55.0,
            flank: 0.2,
            round_px: 2.0,
            phase: 9.0 * k as f64,
        };
        let sub = render_u8(&[curve], &o);
        for j in 0..SUB_H {
            frame[(y0 + j) * W + x0..(y0 + j) * W + x0 + SUB_W]
                .copy_from_slice(&sub[j * SUB_W..(j + 1) * SUB_W]);
        }
        rois.push((x0, y0, SUB_W, SUB_H));
    }
    let out = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("target/extract-bench");
    std::fs::create_dir_all(&out).expect("create target/extract-bench");
    image::GrayImage::from_raw(W as u32, H as u32, frame.clone())
        .expect("frame size")
        .save(out.join("frame.png"))
        .expect("write frame.png");
    let roi_json: Vec<String> = rois
        .iter()
        .map(|r| format!("[{}, {}, {}, {}]", r.0, r.1, r.2, r.3))
        .collect();
    std::fs::write(
        out.join("rois.json"),
        format!("[{}]\n", roi_json.join(", ")),
    )
    .expect("write rois.json");

    let view = ImageView::new(&frame, W, H, W).expect("view");
    let mut p = ExtractParams::for_width(4.0);
    p.binarise_dn = 50.0;
    let mut ex = LineExtractor::new(p).expect("params");
    let iters = 300;
    let (mut tot, mut cl, mut fi, mut li, mut re) = (vec![], vec![], vec![], vec![], vec![]);
    let mut points = 0;
    for it in 0..iters + 20 {
        let t0 = Instant::now();
        let (mut c, mut f, mut l, mut r) = (0.0, 0.0, 0.0, 0.0);
        let mut n = 0;
        for &(x, y, w, h) in &rois {
            let lines = ex
                .extract(&view, &Region::rect(x, y, w, h), None)
                .expect("extract");
            n += lines.iter().map(|l| l.points.len()).sum::<usize>();
            let s = ex.stats();
            c += s.cleanup_us;
            f += s.filter_us;
            l += s.link_us;
            r += s.refine_us;
        }
        let t = t0.elapsed().as_secs_f64() * 1e6;
        if it >= 20 {
            tot.push(t);
            cl.push(c);
            fi.push(f);
            li.push(l);
            re.push(r);
            points = n;
        }
    }
    println!("extract bench: 1440x1080 u8 frame, 8 ROIs of {SUB_W}x{SUB_H}, {points} centreline points, {iters} iterations");
    for (name, v) in [
        ("cleanup", &mut cl),
        ("filter", &mut fi),
        ("link", &mut li),
        ("refine", &mut re),
        ("total", &mut tot),
    ] {
        let med = pct(v, 0.5);
        let p90 = pct(v, 0.9);
        let min = pct(v, 0.0);
        println!("  {name:8} median {med:8.1} us   p90 {p90:8.1} us   min {min:8.1} us");
    }
    // Whole frame as one region (no ROI from geometry).
    let mut ex2 = LineExtractor::new({
        let mut p = ExtractParams::for_width(4.0);
        p.binarise_dn = 50.0;
        p
    })
    .expect("params");
    let mut full = vec![];
    for it in 0..40 {
        let t0 = Instant::now();
        let lines = ex2
            .extract(&view, &Region::full(W, H), None)
            .expect("extract");
        std::hint::black_box(&lines);
        if it >= 5 {
            full.push(t0.elapsed().as_secs_f64() * 1e6);
        }
    }
    println!(
        "  full-frame region: median {:8.1} us   p90 {:8.1} us",
        pct(&mut full, 0.5),
        pct(&mut full, 0.9)
    );
    println!("frame and ROIs for the peer: {}", out.display());
}

/// The reference twin frame (reference rig, api-10rd, seed 5 as in benches/pipeline.rs)
/// through the pipeline's 8 regions in turn, with the pipeline's own parameters.
fn twin_frame() {
    use threadgauge::base::FrameImage;
    use threadgauge::optics::true_calibration;
    use threadgauge::thread::params::ThreadNominal;
    use threadgauge::thread::spec::ThreadForm;
    use threadgauge::vision::pipeline::{Pipeline, PipelineOptions};
    let rig = common::reference_rig();
    let sim = common::reference_simulator(&rig);
    let (img, _) = sim.render_frame(0, true);
    let calib = true_calibration(&rig);
    let nominal = ThreadNominal::from_spec(ThreadForm::Api10Rd.spec());
    let pipe = common::or_exit(
        Pipeline::new(&calib, &rig, &nominal, PipelineOptions::default()),
        "pipeline",
    );
    let FrameImage::Mono8(gray) = &img else {
        eprintln!("reference frame is not 8-bit");
        return;
    };
    let (w, h) = (gray.width() as usize, gray.height() as usize);
    let view = common::or_exit(ImageView::new(gray.as_raw(), w, h, w), "view");
    let mut ex = common::or_exit(LineExtractor::new(pipe.extract_params(8)), "extractor");
    let regs = pipe.regions();
    let (mut wall, mut cpu) = (Vec::new(), Vec::new());
    let mut points = 0;
    for it in 0..60 {
        let t = Instant::now();
        let c0 = common::thread_cpu_us();
        let mut n = 0;
        for vi in 0..2 {
            for reg in &regs.regions[vi] {
                if reg.area_px == 0 {
                    continue;
                }
                let region = Region::rect(reg.x, reg.y, reg.width, reg.height).with_mask(&reg.mask);
                let lines = common::or_exit(ex.extract(&view, &region, None), "extract");
                n += lines.iter().map(|l| l.points.len()).sum::<usize>();
            }
        }
        if it >= 10 {
            wall.push(t.elapsed().as_secs_f64() * 1e6);
            cpu.push(common::thread_cpu_us() - c0);
            points = n;
        }
    }
    println!(
        "twin reference frame, 8 pipeline regions in turn ({points} points): min {:.0} us, median {:.0} us, CPU median {:.0} us",
        pct(&mut wall.clone(), 0.0),
        pct(&mut wall, 0.5),
        pct(&mut cpu, 0.5)
    );
}

/// Every laser-real image through the `extract` workflow (automatic channel and width, the
/// photo family): wall time of `timing_us.extract` (min, median and max of 15) and its CPU
/// time (median).
fn laser_real() {
    use threadgauge::app::extract::{extract_loaded, load_image, ExtractOptions};
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/reference-data/laser-real");
    let entries = common::or_exit(std::fs::read_dir(&dir), "laser-real images");
    let mut names: Vec<_> = entries
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".png") || n.ends_with(".jpg"))
        .collect();
    names.sort();
    println!(
        "laser-real, `extract` workflow (auto channel and width, photo family), microseconds:"
    );
    for name in names {
        let path = dir.join(&name);
        let img = common::or_exit(load_image(&path), "image");
        let opts = ExtractOptions::default();
        let (mut wall, mut cpu) = (Vec::new(), Vec::new());
        let mut last = None;
        for _ in 0..15 {
            let c0 = common::thread_cpu_us();
            let r = common::or_exit(extract_loaded(&img, &path, &opts), "extract");
            cpu.push(common::thread_cpu_us() - c0);
            wall.push(r.timing_us.extract);
            last = Some(r);
        }
        let Some(r) = last else { continue };
        let st = r.timing_us.stages;
        println!(
            "  {name:24} extract min {:7.0} median {:7.0} max {:7.0}  CPU median {:7.0}  (auto {:6.0}, cleanup {:6.0}, filter {:6.0}, link {:6.0}, refine {:6.0})  {:?}, width {:.2} px, {} lines{}",
            pct(&mut wall.clone(), 0.0),
            pct(&mut wall, 0.5),
            pct(&mut wall, 1.0),
            pct(&mut cpu, 0.5),
            r.timing_us.auto,
            st[0],
            st[1],
            st[2],
            st[3],
            r.channel,
            r.line_width_px,
            r.lines.len(),
            if r.work_capped { ", work bound hit" } else { "" }
        );
    }
}
