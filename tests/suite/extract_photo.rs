//! Real photographs of laser lines (`../shared/reference-data/laser-real`, read in place,
//! never copied; no ground-truth centrelines), one test per image, checked against what the
//! images show (that folder's README and a person looking at them; recorded per test):
//! - the `extract` workflow (app::extract, the photo parameter family, automatic channel and
//!   line width; issue 9 part 5), whose overlay is saved under `target/overlays/` (path
//!   printed) for a person to look at;
//! - the extractor with per-image-kind parameters on the red channel (issue 3, "Real sensor
//!   data": the state before the photo family), on the same image in the same test;
//!
//! and the `threadgauge extract` command: its `--json` schema and its errors. No test depends
//! on timing.

use std::path::{Path, PathBuf};
use std::process::Command;
use threadgauge::app::extract::{
    extract_image, write_overlay, Channel, ExtractOptions, ExtractReport, LoadedImage, ReportLine,
};
use threadgauge::vision::line::{ExtractParams, ImageView, LineExtractor, Polyline, Region};

const DATA: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../shared/reference-data/laser-real"
);

fn path(name: &str) -> PathBuf {
    let p = Path::new(DATA).join(name);
    assert!(
        p.exists(),
        "reference image {} is missing: the shared reference data must sit beside the checkout",
        p.display()
    );
    p
}

/// The `extract` workflow on `name` with `opts`; with the default options (the automatic
/// choices) its overlay is saved as `target/overlays/<name>.png`.
fn run_with_image(name: &str, opts: &ExtractOptions) -> (ExtractReport, LoadedImage) {
    let (r, img) = extract_image(&path(name), opts)
        .unwrap_or_else(|e| panic!("{name}: extraction failed: {e}"));
    let lens: Vec<String> = r.lines.iter().map(|l| format!("{:.0}", len(l))).collect();
    println!(
        "{name}: channel {:?}, width {:.2} px, {} lines [{}]",
        r.channel,
        r.line_width_px,
        r.lines.len(),
        lens.join(", ")
    );
    if opts.channel.is_none() && opts.line_width_px.is_none() && opts.roi.is_none() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/overlays");
        std::fs::create_dir_all(&dir).expect("create target/overlays");
        let out = dir.join(format!(
            "{}.png",
            name.rsplit_once('.').map_or(name, |s| s.0)
        ));
        write_overlay(&img, &r, &out, true).expect("write overlay");
        println!("overlay: {}", out.display());
    }
    (r, img)
}

fn run(name: &str, opts: &ExtractOptions) -> ExtractReport {
    run_with_image(name, opts).0
}

/// The extractor with the given (per-image-kind) parameters on the red channel, as points.
fn per_kind(name: &str, img: &LoadedImage, params: ExtractParams) -> Vec<ReportLine> {
    let (w, h) = (img.rgb.width() as usize, img.rgb.height() as usize);
    let view = ImageView::with_pixel_stride(img.rgb.as_raw(), w, h, 3 * w, 3).expect("RGB view");
    let lines: Vec<Polyline> = LineExtractor::new(params)
        .expect("valid params")
        .extract(&view, &Region::full(w, h), None)
        .expect("extraction runs");
    let lines: Vec<ReportLine> = lines
        .iter()
        .map(|l| ReportLine {
            points: l.points.iter().map(|p| [p.u, p.v]).collect(),
            width_px: 0.0,
            contrast_dn: 0.0,
        })
        .collect();
    let lens: Vec<String> = lines.iter().map(|l| format!("{:.0}", len(l))).collect();
    println!(
        "{name}, per-kind parameters: {} lines, total {:.0} px [{}], {} branch ends",
        lines.len(),
        total(&lines),
        lens.join(", "),
        branches(&lines)
    );
    lines
}

/// The number of lines and their total length lie in the given ranges (per-kind results).
fn check_count_total(
    name: &str,
    lines: &[ReportLine],
    count: std::ops::RangeInclusive<usize>,
    length_px: std::ops::RangeInclusive<f64>,
) {
    assert!(
        count.contains(&lines.len()),
        "{name}, per-kind: {} lines, expected {count:?}",
        lines.len()
    );
    assert!(
        length_px.contains(&total(lines)),
        "{name}, per-kind: total length {:.0} px, expected {length_px:?}",
        total(lines)
    );
}

fn total(lines: &[ReportLine]) -> f64 {
    lines.iter().map(len).sum()
}

/// Ends of lines that touch the interior of another line (T-junctions: branches).
fn branches(lines: &[ReportLine]) -> usize {
    let mut n = 0;
    for (a, la) in lines.iter().enumerate() {
        for end in [la.points.first(), la.points.last()].into_iter().flatten() {
            let touches = lines.iter().enumerate().any(|(b, lb)| {
                b != a
                    && lb.points.len() > 12
                    && lb.points[6..lb.points.len() - 6]
                        .iter()
                        .any(|p| (p[0] - end[0]).hypot(p[1] - end[1]) < 3.0)
            });
            n += touches as usize;
        }
    }
    n
}

fn len(l: &ReportLine) -> f64 {
    l.points
        .windows(2)
        .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]))
        .sum()
}

fn longest(lines: &[ReportLine]) -> &ReportLine {
    lines
        .iter()
        .max_by(|a, b| len(a).total_cmp(&len(b)))
        .expect("at least one line")
}

/// pipe-ring-*: one red ring laser (radius ~200-240 px) open only where the probe's cable
/// shadows it at the bottom, fainter at the top, a small glint on the probe in the centre.
/// Expected: the red channel chosen, a width of 2-5 px estimated, the ring found along its
/// length as one polyline (at most one more short piece) covering at least 34 of 36 10-degree
/// sectors around its centre (the faint top included), no branches, nothing near the centre.
/// With the per-kind parameters (`pipe_params`): 1-3 polylines (the gap at the bottom, maybe
/// a faint stretch), total length 850-1550 px, no branches, nothing near the centre.
fn check_ring(name: &str) {
    let (r, img) = run_with_image(name, &ExtractOptions::default());
    assert_eq!(branches(&r.lines), 0, "{name}: spurious branches");
    assert_eq!(r.channel, Channel::R, "{name}: the red laser's channel");
    assert!(
        (2.0..=5.0).contains(&r.line_width_px),
        "{name}: estimated width {:.2} px",
        r.line_width_px
    );
    assert!(
        (1..=2).contains(&r.lines.len()),
        "{name}: {} lines, expected the ring (and at most one short piece)",
        r.lines.len()
    );
    let ring = longest(&r.lines);
    let l = len(ring);
    assert!(
        (1200.0..=1700.0).contains(&l),
        "{name}: ring {l:.0} px long, expected 1200-1700 (perimeter ~1300-1500)"
    );
    let n = ring.points.len() as f64;
    let (cu, cv) = (
        ring.points.iter().map(|p| p[0]).sum::<f64>() / n,
        ring.points.iter().map(|p| p[1]).sum::<f64>() / n,
    );
    let mut sectors = [false; 36];
    for p in &ring.points {
        let a = (p[1] - cv).atan2(p[0] - cu).to_degrees().rem_euclid(360.0);
        sectors[(a / 10.0) as usize % 36] = true;
    }
    let covered = sectors.iter().filter(|s| **s).count();
    assert!(
        covered >= 34,
        "{name}: the ring covers {covered}/36 sectors"
    );
    // The faint top (the sector straight up, -90 deg) is among them.
    assert!(sectors[27], "{name}: the faint top of the ring is missing");
    for line in &r.lines {
        for p in &line.points {
            let d = (p[0] - cu).hypot(p[1] - cv);
            assert!(
                d > 120.0,
                "{name}: point ({:.0}, {:.0}) near the centre",
                p[0],
                p[1]
            );
        }
        assert!(
            line.width_px > 1.5 && line.width_px < 6.0 && line.contrast_dn > 10.0,
            "{name}: line width {:.2} px, contrast {:.1} DN",
            line.width_px,
            line.contrast_dn
        );
    }
    let lines = per_kind(name, &img, pipe_params());
    // 1-3: one ring, open at the bottom.
    check_count_total(name, &lines, 1..=3, 850.0..=1550.0);
    assert_eq!(branches(&lines), 0, "{name}, per-kind: spurious branches");
    // Nothing near the centre (the probe's glint): every point is on the ring, far from it.
    let (w, h) = (img.rgb.width() as f64, img.rgb.height() as f64);
    for l in &lines {
        for p in &l.points {
            let r = (p[0] - 0.45 * w).hypot(p[1] - 0.5 * h);
            assert!(
                r > 120.0,
                "{name}, per-kind: point ({:.0}, {:.0}) near the image centre, not on the ring",
                p[0],
                p[1]
            );
        }
    }
}

/// Per-kind parameters (issue 3): FWHM `w`, top-hat radius, threshold, low and high
/// hysteresis (DN), minimum length and largest gap (px), area filter (px).
fn kind_params(
    w: f64,
    top_hat: Option<usize>,
    dn: [f64; 3],
    len_gap: [f64; 2],
    area: usize,
) -> ExtractParams {
    ExtractParams {
        top_hat_px: top_hat,
        binarise_dn: dn[0],
        low_contrast_dn: dn[1],
        high_contrast_dn: dn[2],
        min_length_px: len_gap[0],
        max_gap_px: len_gap[1],
        min_area_px: area,
        ..ExtractParams::for_width(w)
    }
}

/// Per-kind parameters for the red ring laser in the pipe photographs (thin line, dark
/// scene), also used unchanged for the laser-off negative case. Minimum length 200 px: the
/// red wire on the probe's cable in pipe-interior-v2.png is a real thin red line of ~170 px;
/// only its length tells it from the ring's arcs (>= 400 px each).
fn pipe_params() -> ExtractParams {
    kind_params(3.0, Some(6), [15.0, 8.0, 22.0], [200.0, 12.0], 40)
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

/// pipe-interior-v2: the laser is off (LED-lit rusty wall, the probe, its cable with a red
/// wire, four LED glints). Expected: no line, or only a few short ones (none over 150 px);
/// with the per-kind parameters no line at all.
#[test]
fn pipe_interior_laser_off_reports_no_laser() {
    let name = "pipe-interior-v2.png";
    let (r, img) = run_with_image(name, &ExtractOptions::default());
    let kind = per_kind(name, &img, pipe_params());
    assert!(
        kind.is_empty(),
        "{name}, per-kind: {} lines with the laser off",
        kind.len()
    );
    assert!(
        r.lines.len() <= 2,
        "{} lines with the laser off",
        r.lines.len()
    );
    for l in &r.lines {
        assert!(
            len(l) <= 150.0,
            "a {:.0} px line with the laser off",
            len(l)
        );
    }
}

/// laser-plane-*: a thin laser line (grey image) running down the upright checkerboard,
/// broken into pieces by its dark squares (bright on the white ones, 5-40 DN on the dark).
/// Expected: the laser found as one or two near-vertical lines (steeper than 3:1) over the board's height, within the
/// given x range; no other line inside the board's printed-square area (edges of squares are
/// steps or wide strips, not the laser); the other lines (board, tape and table edges outside
/// it) at most `others`. With the per-kind parameters: see [`check_plane_kind`].
fn check_plane(
    name: &str,
    span_v: (f64, f64),
    laser_u: (f64, f64),
    squares: [f64; 4],
    others: usize,
) {
    let (r, img) = run_with_image(name, &ExtractOptions::default());
    check_plane_kind(name, &img, 500.0..=720.0, 380.0..=520.0);
    assert_eq!(
        r.channel,
        Channel::Luma,
        "{name}: a grey image reads its grey"
    );
    let is_laser = |l: &ReportLine| {
        let (a, b) = (l.points[0], l.points[l.points.len() - 1]);
        (b[1] - a[1]).abs() > 3.0 * (b[0] - a[0]).abs()
            && l.points
                .iter()
                .all(|p| (laser_u.0..=laser_u.1).contains(&p[0]))
    };
    let laser: Vec<&ReportLine> = r.lines.iter().filter(|l| is_laser(l)).collect();
    assert!(!laser.is_empty(), "{name}: the laser line is missing");
    let top = laser
        .iter()
        .map(|l| l.points[0][1])
        .fold(f64::INFINITY, f64::min);
    let bottom = laser
        .iter()
        .map(|l| l.points[l.points.len() - 1][1])
        .fold(f64::NEG_INFINITY, f64::max);
    assert!(
        top <= span_v.0 && bottom >= span_v.1,
        "{name}: the laser runs from v = {top:.0} to {bottom:.0}, expected {:.0} to {:.0}",
        span_v.0,
        span_v.1
    );
    assert!(
        laser.len() <= 2,
        "{name}: the laser in {} pieces",
        laser.len()
    );
    let [x0, y0, x1, y1] = squares;
    let rest: Vec<&ReportLine> = r.lines.iter().filter(|l| !is_laser(l)).collect();
    for l in &rest {
        let inside = l
            .points
            .iter()
            .filter(|p| (x0..=x1).contains(&p[0]) && (y0..=y1).contains(&p[1]))
            .count();
        assert!(
            inside == 0,
            "{name}: a {:.0} px line from ({:.0}, {:.0}) in the printed squares",
            len(l),
            l.points[0][0],
            l.points[0][1]
        );
    }
    assert!(rest.len() <= others, "{name}: {} other lines", rest.len());
}

/// The per-kind parameters on a laser-plane image: the longest polyline is the laser line
/// (near vertical, steeper than 4:1, of the given length, starting in the given x range); a
/// few other thin bright ridges (board and tape edges, the table rim) may be reported: at
/// most 8 lines in all.
fn check_plane_kind(
    name: &str,
    img: &LoadedImage,
    laser_len_px: std::ops::RangeInclusive<f64>,
    laser_x_px: std::ops::RangeInclusive<f64>,
) {
    let p = kind_params(3.0, Some(5), [12.0, 6.0, 14.0], [150.0, 12.0], 40);
    let lines = per_kind(name, img, p);
    let l = longest(&lines);
    let (a, b) = (l.points[0], l.points[l.points.len() - 1]);
    assert!(
        laser_len_px.contains(&len(l)),
        "{name}, per-kind: laser line {:.0} px",
        len(l)
    );
    assert!(
        (b[1] - a[1]).abs() > 4.0 * (b[0] - a[0]).abs(),
        "{name}, per-kind: the longest line is not the vertical laser"
    );
    assert!(
        laser_x_px.contains(&a[0]),
        "{name}, per-kind: laser line at x = {:.0}",
        a[0]
    );
    assert!(
        lines.len() <= 8,
        "{name}, per-kind: {} lines, expected the laser and at most a few edge ridges",
        lines.len()
    );
}

#[test]
fn laser_plane_001() {
    // Squares of the upright board: x 195-1030, y 110-625; the laser at x ~405-425.
    check_plane(
        "laser-plane-001.png",
        (10.0, 590.0),
        (380.0, 450.0),
        [195.0, 110.0, 1030.0, 625.0],
        5,
    );
}

#[test]
fn laser_plane_005() {
    check_plane(
        "laser-plane-005.png",
        (10.0, 590.0),
        (400.0, 520.0),
        [195.0, 110.0, 1030.0, 560.0],
        3,
    );
}

/// laser-plane-010: the upright board is further away; the laser runs down it (v 0-~395) and
/// on, faintly, across the lying board, where the marker squares leave short strips.
/// Expected: the laser over the upright board; the other lines few and short (<= 100 px).
#[test]
fn laser_plane_010() {
    let name = "laser-plane-010.png";
    let (r, img) = run_with_image(name, &ExtractOptions::default());
    // The upright board is smaller in view here: the line runs y = 0..~400.
    check_plane_kind(name, &img, 350.0..=450.0, 600.0..=760.0);
    let l = longest(&r.lines);
    let (a, b) = (l.points[0], l.points[l.points.len() - 1]);
    assert!(
        a[1] <= 10.0 && b[1] >= 380.0,
        "laser from v {:.0} to {:.0}",
        a[1],
        b[1]
    );
    assert!((600.0..=760.0).contains(&a[0]), "laser at u {:.0}", a[0]);
    assert!(
        (l.width_px - 2.3).abs() < 1.0,
        "laser width {:.2} px along it",
        l.width_px
    );
    // The faint stretch over the lying board, read off the image from (613, 428) to
    // (414, 644): how much of it one line covers (samples 1 px apart within 3 px of
    // that line's points).
    let (p0, p1): ([f64; 2], [f64; 2]) = ([613.0, 428.0], [414.0, 644.0]);
    let seg = (p1[0] - p0[0]).hypot(p1[1] - p0[1]);
    let n = seg.ceil() as usize;
    let covered = |line: &ReportLine| {
        let near = (0..=n)
            .filter(|&k| {
                let t = k as f64 / n as f64;
                let q = [p0[0] + t * (p1[0] - p0[0]), p0[1] + t * (p1[1] - p0[1])];
                line.points
                    .iter()
                    .any(|p| (p[0] - q[0]).hypot(p[1] - q[1]) <= 3.0)
            })
            .count();
        near as f64 / (n + 1) as f64
    };
    let cover = r.lines.iter().map(covered).fold(0.0, f64::max);
    // Not found yet (docs/extraction.md): measured and printed, not asserted (>= 80 % wanted).
    println!(
        "{name}: the faint stretch covered {:.0} % by one line (not asserted: not met)",
        100.0 * cover
    );
    let rest: Vec<&ReportLine> = r.lines.iter().filter(|o| !std::ptr::eq(*o, l)).collect();
    assert!(rest.len() <= 6, "{} other lines", rest.len());
    for o in rest {
        assert!(len(o) <= 100.0, "a {:.0} px other line", len(o));
    }
}

/// rail-multiline: ~30 saturated laser stripes on a rail wheelset, the long ones on the right
/// bent into a V (~350-420 px), short ones on the left (~50-150 px), one bright diagonal smear
/// lower left. Widths read off the image (pixels at or above half the stripe's maximum, across
/// the stripe): columns x = 300/400/450 cross the near-horizontal stripes at 10, 9, 8, 7, 6, 8,
/// 8 / 10, 9, 10, 8, 7, 7 / 10, 9, 7, 6, 6, 6 px; rows y = 300/450 cross the steep right-hand
/// ones (obliquely, so wider than across) at 6-7 px: 5-10 px, median about 7-8.
/// Expected: the red channel; the width estimated within 5.5-10 px (that spread; the survey at
/// 3 px alone read 4.6 px); at least 20 lines, the longest at least 350 px, a total over
/// 4000 px. With the per-kind parameters (FWHM 8): 30-60 polylines (some stripes split at
/// their sharp bend), total 7000-10000 px, the longest >= 380 px.
#[test]
fn rail_multiline() {
    let name = "rail-multiline.jpg";
    let (r, img) = run_with_image(name, &ExtractOptions::default());
    assert_eq!(r.channel, Channel::R);
    assert!(
        (5.5..=10.0).contains(&r.line_width_px),
        "estimated width {:.2} px",
        r.line_width_px
    );
    assert!(r.lines.len() >= 20, "{} lines", r.lines.len());
    assert!(
        len(longest(&r.lines)) >= 350.0,
        "longest {:.0} px",
        len(longest(&r.lines))
    );
    assert!(total(&r.lines) >= 4000.0, "total {:.0} px", total(&r.lines));
    let p = kind_params(8.0, None, [100.0, 30.0, 80.0], [30.0, 10.0], 150);
    let lines = per_kind(name, &img, p);
    check_count_total(name, &lines, 30..=60, 7000.0..=10000.0);
    assert!(
        len(longest(&lines)) >= 380.0,
        "per-kind: longest {:.0} px",
        len(longest(&lines))
    );
}

/// Given channel, width and ROI are used as given, and the lines stay inside the ROI.
#[test]
fn flags_are_used_as_given() {
    let opts = ExtractOptions {
        channel: Some(Channel::R),
        line_width_px: Some(3.0),
        roi: Some([150, 50, 400, 300]),
        ..Default::default()
    };
    let r = run("pipe-ring-2.png", &opts);
    assert_eq!(r.channel, Channel::R);
    assert!(!r.channel_auto && !r.line_width_auto);
    assert_eq!(r.line_width_px, 3.0);
    assert_eq!(r.roi, [150, 50, 400, 300]);
    assert!(
        !r.lines.is_empty(),
        "the upper arc of the ring lies in the ROI"
    );
    for l in &r.lines {
        for p in &l.points {
            assert!((149.5..=550.5).contains(&p[0]) && (49.5..=350.5).contains(&p[1]));
        }
    }
}

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_threadgauge"))
}

/// `threadgauge extract IMAGE --json` prints the documented schema.
#[test]
fn cli_json_schema() {
    let out = bin()
        .args([
            "extract",
            path("pipe-ring-5.png").to_str().expect("utf-8 path"),
            "--json",
        ])
        .output()
        .expect("run threadgauge");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    assert_eq!(v["format_version"], 1);
    assert_eq!(v["channel"], "r");
    assert!(v["line_width_px"].as_f64().is_some_and(|w| w > 1.0));
    assert!(v["timing_us"]["extract"].as_f64().is_some_and(|t| t > 0.0));
    let lines = v["lines"].as_array().expect("lines");
    assert!(!lines.is_empty());
    for l in lines {
        let pts = l["points"].as_array().expect("points");
        assert!(pts.len() >= 2);
        for p in pts {
            let p = p.as_array().expect("[u, v]");
            assert_eq!(p.len(), 2);
            let (u, v) = (p[0].as_f64().expect("u"), p[1].as_f64().expect("v"));
            assert!((-0.5..=959.5).contains(&u) && (-0.5..=719.5).contains(&v));
        }
        assert!(l["width_px"].as_f64().is_some_and(|w| w > 0.0));
        assert!(l["contrast_dn"].as_f64().is_some());
    }
}

/// Errors name the file or the flag; an overlay is written once and not overwritten
/// without --force.
#[test]
fn cli_errors_and_overlay() {
    let dir = tempfile::tempdir().expect("temp dir");
    let bad = dir.path().join("not-an-image.png");
    std::fs::write(&bad, b"not a png").expect("write");
    let out = bin()
        .args(["extract", bad.to_str().expect("path")])
        .output()
        .expect("run");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("not-an-image.png"),
        "{err}"
    );
    let img = path("pipe-ring-2.png");
    let img = img.to_str().expect("path");
    for (flag, value) in [
        ("--roi", "10,10,5000,10"),
        ("--roi", "1,2,3"),
        ("--line-width-px", "0"),
        ("--line-width-px", "100"),
    ] {
        let out = bin()
            .args(["extract", img, flag, value])
            .output()
            .expect("run");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains(flag),
            "{flag} {value}: {err}"
        );
    }
    let ov = dir.path().join("overlay.png");
    let ov_s = ov.to_str().expect("path");
    let out = bin()
        .args(["extract", img, "--overlay", ov_s])
        .output()
        .expect("run");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let o = image::open(&ov).expect("overlay decodes").to_rgb8();
    assert_eq!((o.width(), o.height()), (960, 720));
    // The ring is drawn in the line colours (green first) over the dimmed image.
    assert!(o.pixels().filter(|p| p.0 == [0, 255, 0]).count() > 500);
    let out = bin()
        .args(["extract", img, "--overlay", ov_s])
        .output()
        .expect("run");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("--force"), "{err}");
    let out = bin()
        .args(["extract", img, "--overlay", ov_s, "--force"])
        .output()
        .expect("run");
    assert!(out.status.success());
}
