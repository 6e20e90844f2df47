//! Real sensor data (issue 3, "Real sensor data"): photographs of laser lines in
//! `../shared/reference-data/laser-real`. No ground truth centrelines exist: each test
//! checks the count and total length of the lines found against what a person sees in the
//! image (recorded below per image), and saves an overlay PNG under
//! `target/overlays/` for a person to look at (path printed).

use image::{Rgb, RgbImage};
use std::path::{Path, PathBuf};
use threadgauge::vision::line::{ExtractParams, ImageView, LineExtractor, Polyline, Region};

const DATA: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../shared/reference-data/laser-real"
);

/// Loads an image as RGB8; fails clearly if the shared data is missing.
fn load(name: &str) -> RgbImage {
    let path = Path::new(DATA).join(name);
    assert!(
        path.exists(),
        "reference image {} is missing: the shared reference data must sit beside the checkout",
        path.display()
    );
    image::open(&path)
        .unwrap_or_else(|e| panic!("cannot decode {}: {e}", path.display()))
        .to_rgb8()
}

/// Extracts on the red channel (the laser's) of an RGB image.
fn extract_red(img: &RgbImage, params: ExtractParams) -> Vec<Polyline> {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let raw = img.as_raw();
    let view = ImageView::with_pixel_stride(raw, w, h, 3 * w, 3).expect("valid RGB view");
    LineExtractor::new(params)
        .expect("valid params")
        .extract(&view, &Region::full(w, h), None)
        .expect("extraction runs")
}

/// Draws the polylines over a dimmed copy of the image and saves it; returns the path.
fn overlay(img: &RgbImage, lines: &[Polyline], name: &str) -> PathBuf {
    let mut out = RgbImage::from_fn(img.width(), img.height(), |x, y| {
        let p = img.get_pixel(x, y);
        Rgb([p[0] / 2, p[1] / 2, p[2] / 2])
    });
    let colours = [
        [0, 255, 0],
        [0, 200, 255],
        [255, 255, 0],
        [255, 0, 255],
        [0, 255, 160],
    ];
    for (k, l) in lines.iter().enumerate() {
        let c = colours[k % colours.len()];
        for p in &l.points {
            let (x, y) = (p.u.round() as i64, p.v.round() as i64);
            if x >= 0 && y >= 0 && (x as u32) < out.width() && (y as u32) < out.height() {
                out.put_pixel(x as u32, y as u32, Rgb(c));
            }
        }
        // Mark the start of each polyline.
        if let Some(p) = l.points.first() {
            for d in -2i64..=2 {
                for (x, y) in [(p.u as i64 + d, p.v as i64), (p.u as i64, p.v as i64 + d)] {
                    if x >= 0 && y >= 0 && (x as u32) < out.width() && (y as u32) < out.height() {
                        out.put_pixel(x as u32, y as u32, Rgb([255, 60, 60]));
                    }
                }
            }
        }
    }
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/overlays");
    std::fs::create_dir_all(&dir).expect("create target/overlays");
    let path = dir.join(format!("{name}.png"));
    out.save(&path).expect("save overlay");
    println!("overlay: {}", path.display());
    path
}

fn summary(name: &str, lines: &[Polyline]) -> (usize, f64) {
    let total: f64 = lines.iter().map(|l| l.length_px()).sum();
    let lens: Vec<String> = lines
        .iter()
        .map(|l| format!("{:.0}", l.length_px()))
        .collect();
    println!(
        "{name}: {} lines, total {total:.0} px, lengths [{}]",
        lines.len(),
        lens.join(", ")
    );
    (lines.len(), total)
}

/// Ends of polylines that touch the interior of another polyline (T-junctions: branches).
fn branches(lines: &[Polyline]) -> usize {
    let mut n = 0;
    for (a, la) in lines.iter().enumerate() {
        for end in [la.points.first(), la.points.last()].into_iter().flatten() {
            let touches = lines.iter().enumerate().any(|(b, lb)| {
                b != a
                    && lb.points.len() > 12
                    && lb.points[6..lb.points.len() - 6]
                        .iter()
                        .any(|p| (p.u - end.u).hypot(p.v - end.v) < 3.0)
            });
            n += touches as usize;
        }
    }
    n
}

/// Parameters for the red ring laser in the pipe photographs (thin line, dark scene),
/// also used unchanged for the laser-off negative case.
fn pipe_params() -> ExtractParams {
    let mut p = ExtractParams::for_width(3.0);
    p.top_hat_px = Some(6);
    p.binarise_dn = 15.0;
    p.min_area_px = 40;
    p.low_contrast_dn = 8.0;
    p.high_contrast_dn = 22.0;
    // 200 px: the red wire on the probe's cable in pipe-interior-v2.png is a real thin red
    // line of ~170 px; only its length tells it from the ring's arcs (>= 400 px each).
    p.min_length_px = 200.0;
    p.max_gap_px = 12.0;
    p
}

/// What a person sees in every pipe-ring image: one red ring (a slightly elliptic circle,
/// radius about 200-240 px, perimeter about 1300-1500 px), open at the bottom where the
/// probe's cable shadows it, fainter at the top. Expected: 1-3 polylines (the gap at the
/// bottom, maybe a faint stretch), total length 850-1550 px, no branches, nothing else
/// (the small glint on the probe in the centre must not show).
fn check_ring(name: &str) {
    let img = load(name);
    let lines = extract_red(&img, pipe_params());
    overlay(&img, &lines, name.trim_end_matches(".png"));
    let (count, total) = summary(name, &lines);
    let b = branches(&lines);
    println!("{name}: {b} branch ends");
    assert!(
        (1..=3).contains(&count),
        "{name}: {count} lines, expected 1-3 (one ring, open at the bottom)"
    );
    assert!(
        (850.0..=1550.0).contains(&total),
        "{name}: total length {total:.0} px, expected 850-1550"
    );
    assert_eq!(b, 0, "{name}: spurious branches");
    // Nothing near the centre (the probe's glint): every point is on the ring, far from it.
    let (w, h) = (img.width() as f64, img.height() as f64);
    for l in &lines {
        for p in &l.points {
            let r = (p.u - 0.45 * w).hypot(p.v - 0.5 * h);
            assert!(
                r > 120.0,
                "{name}: point ({:.0}, {:.0}) near the image centre, not on the ring",
                p.u,
                p.v
            );
        }
    }
}

#[test]
fn pipe_ring_2() {
    check_ring("pipe-ring-2.png");
}

#[test]
fn pipe_ring_5() {
    check_ring("pipe-ring-5.png");
}

#[test]
fn pipe_ring_10() {
    check_ring("pipe-ring-10.png");
}

#[test]
fn pipe_ring_61() {
    check_ring("pipe-ring-61.png");
}

#[test]
fn pipe_ring_91() {
    check_ring("pipe-ring-91.png");
}

#[test]
fn pipe_ring_95() {
    check_ring("pipe-ring-95.png");
}

/// What a person sees: the pipe wall lit by LEDs (rusty texture), the probe and its cable
/// with a red wire, four LED glints at the bottom; the laser is off. Expected: no line.
#[test]
fn pipe_interior_laser_off_reports_no_line() {
    let name = "pipe-interior-v2.png";
    let img = load(name);
    let lines = extract_red(&img, pipe_params());
    overlay(&img, &lines, "pipe-interior-v2");
    let (count, _) = summary(name, &lines);
    assert_eq!(count, 0, "{name}: laser off, but {count} lines reported");
}

/// What a person sees in laser-plane-*.png (grey): a thin bright laser line running
/// vertically (x ~ 400-500 in 001/005, ~640-720 in 010) from the top of the upright checkerboard down to its foot
/// (~600 px long in 001 and 005, ~400 px in 010), continuing faintly across the lying board. Checkerboard edges must not
/// produce lines. Expected: the longest polyline is that line (near vertical, 500-720 px);
/// a few other thin bright ridges (board and tape edges, the table rim: real thin bright
/// structures, not checkerboard edges) may be reported; no checkerboard-square edges.
fn check_plane(
    name: &str,
    laser_len_px: std::ops::RangeInclusive<f64>,
    laser_x_px: std::ops::RangeInclusive<f64>,
) {
    let img = load(name);
    let mut p = ExtractParams::for_width(3.0);
    p.top_hat_px = Some(5);
    p.binarise_dn = 12.0;
    p.min_area_px = 40;
    p.low_contrast_dn = 6.0;
    p.high_contrast_dn = 14.0;
    p.min_length_px = 150.0;
    p.max_gap_px = 12.0;
    let lines = extract_red(&img, p);
    overlay(&img, &lines, name.trim_end_matches(".png"));
    let (count, _) = summary(name, &lines);
    let longest = lines
        .iter()
        .max_by(|a, b| a.length_px().total_cmp(&b.length_px()))
        .expect("at least the laser line");
    let (a, b) = (longest.points[0], longest.points[longest.points.len() - 1]);
    println!(
        "{name}: longest {:.0} px from ({:.0},{:.0}) to ({:.0},{:.0}), {} branch ends",
        longest.length_px(),
        a.u,
        a.v,
        b.u,
        b.v,
        branches(&lines)
    );
    assert!(
        laser_len_px.contains(&longest.length_px()),
        "{name}: laser line {:.0} px",
        longest.length_px()
    );
    assert!(
        (b.v - a.v).abs() > 4.0 * (b.u - a.u).abs(),
        "{name}: longest line is not the vertical laser"
    );
    assert!(
        laser_x_px.contains(&a.u),
        "{name}: laser line at x = {:.0}",
        a.u
    );
    assert!(
        count <= 8,
        "{name}: {count} lines, expected the laser and at most a few edge ridges"
    );
}

#[test]
fn laser_plane_001() {
    check_plane("laser-plane-001.png", 500.0..=720.0, 380.0..=520.0);
}

#[test]
fn laser_plane_005() {
    check_plane("laser-plane-005.png", 500.0..=720.0, 380.0..=520.0);
}

#[test]
fn laser_plane_010() {
    // The upright board is smaller in view here: the line runs y = 0..~400.
    check_plane("laser-plane-010.png", 350.0..=450.0, 600.0..=760.0);
}

/// What a person sees in rail-multiline.jpg: about 30 saturated laser stripes (~8 px wide)
/// on a rail wheelset, the long ones on the right bent into a V (~350-420 px), short ones
/// on the left (~50-150 px), one bright diagonal smear lower left. Expected: 30-60
/// polylines (some stripes split at their sharp bend), total 7000-10000 px, the longest
/// >= 380 px.
#[test]
fn rail_multiline() {
    let img = load("rail-multiline.jpg");
    let mut p = ExtractParams::for_width(8.0);
    p.binarise_dn = 100.0;
    p.min_area_px = 150;
    p.low_contrast_dn = 30.0;
    p.high_contrast_dn = 80.0;
    p.min_length_px = 30.0;
    p.max_gap_px = 10.0;
    let lines = extract_red(&img, p);
    overlay(&img, &lines, "rail-multiline");
    let (count, total) = summary("rail-multiline.jpg", &lines);
    println!("rail: {} branch ends", branches(&lines));
    let longest = lines.iter().map(|l| l.length_px()).fold(0.0, f64::max);
    assert!((30..=60).contains(&count), "rail: {count} lines");
    assert!(
        (7000.0..=10000.0).contains(&total),
        "rail: total {total:.0} px"
    );
    assert!(longest >= 380.0, "rail: longest {longest:.0} px");
}
