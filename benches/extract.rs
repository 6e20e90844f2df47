//! Extraction benchmark (harness = false): a synthetic 1440x1080 8-bit frame with 8
//! tooth-shaped laser profiles (~330 px each, 2.5 px ripple over 55 px, FWHM 4 px, noise
//! 2 DN), one ROI per (sensor half, prism face) as the measure stage passes them. Prints
//! median and p90 per stage, writes the frame and ROIs for the OpenCV peer
//! (benches/peer/extract_opencv.py) to target/extract-bench/.
//! Run: cargo bench --bench extract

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
