//! The `extract` workflow (app::extract, the photo parameter family, automatic channel and
//! line width) on every real photograph in `../shared/reference-data/laser-real` (read in
//! place, never copied), checked against what the images show (that folder's README and a
//! person looking at them; recorded per test); and the `threadgauge extract` command: its
//! `--json` schema and its errors. No test depends on timing.

use std::path::{Path, PathBuf};
use std::process::Command;
use threadgauge::app::extract::{
    extract_image, Channel, ExtractOptions, ExtractReport, ReportLine,
};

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

fn run(name: &str, opts: &ExtractOptions) -> ExtractReport {
    let (r, _) = extract_image(&path(name), opts)
        .unwrap_or_else(|e| panic!("{name}: extraction failed: {e}"));
    let lens: Vec<String> = r.lines.iter().map(|l| format!("{:.0}", len(l))).collect();
    println!(
        "{name}: channel {:?}, width {:.2} px, {} lines [{}]",
        r.channel,
        r.line_width_px,
        r.lines.len(),
        lens.join(", ")
    );
    r
}

fn len(l: &ReportLine) -> f64 {
    l.points
        .windows(2)
        .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]))
        .sum()
}

fn longest(r: &ExtractReport) -> &ReportLine {
    r.lines
        .iter()
        .max_by(|a, b| len(a).total_cmp(&len(b)))
        .expect("at least one line")
}

/// pipe-ring-*: one red ring laser (radius ~200-240 px) open only where the probe's cable
/// shadows it at the bottom, fainter at the top, a small glint on the probe in the centre.
/// Expected: the red channel chosen, a width of 2-5 px estimated, the ring found along its
/// length as one polyline (at most one more short piece) covering at least 34 of 36 10-degree
/// sectors around its centre (the faint top included), nothing near the centre.
fn check_ring(name: &str) {
    let r = run(name, &ExtractOptions::default());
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
    let ring = longest(&r);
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
/// wire, four LED glints). Expected: no line, or only a few short ones (none over 150 px).
#[test]
fn pipe_interior_laser_off_reports_no_laser() {
    let r = run("pipe-interior-v2.png", &ExtractOptions::default());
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
/// it) at most `others`.
fn check_plane(
    name: &str,
    span_v: (f64, f64),
    laser_u: (f64, f64),
    squares: [f64; 4],
    others: usize,
) {
    let r = run(name, &ExtractOptions::default());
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
    let r = run("laser-plane-010.png", &ExtractOptions::default());
    let l = longest(&r);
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
    let rest: Vec<&ReportLine> = r.lines.iter().filter(|o| !std::ptr::eq(*o, l)).collect();
    assert!(rest.len() <= 6, "{} other lines", rest.len());
    for o in rest {
        assert!(len(o) <= 100.0, "a {:.0} px other line", len(o));
    }
}

/// rail-multiline: ~30 saturated laser stripes on a rail wheelset, the long ones on the right
/// bent into a V (~350-420 px). Expected: the red channel; at least 20 lines, the longest at
/// least 350 px, a total over 4000 px.
#[test]
fn rail_multiline() {
    let r = run("rail-multiline.jpg", &ExtractOptions::default());
    assert_eq!(r.channel, Channel::R);
    let total: f64 = r.lines.iter().map(len).sum();
    assert!(r.lines.len() >= 20, "{} lines", r.lines.len());
    assert!(
        len(longest(&r)) >= 350.0,
        "longest {:.0} px",
        len(longest(&r))
    );
    assert!(total >= 4000.0, "total {total:.0} px");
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
