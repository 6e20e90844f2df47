//! The extractor on frames rendered by the digital twin (reference rig, api-10rd, the twin's
//! noise, shot noise, speckle and blur), through the pipeline's own regions, against the
//! twin's true image centrelines (truth.json `centrelines`); and the pipeline's laser-off
//! background subtraction on a frame with strong ambient light. Frames are rendered once per
//! binary (OnceLock).

use std::path::Path;
use std::sync::OnceLock;
use threadgauge::base::rig::Rig;
use threadgauge::base::{FrameImage, View};
use threadgauge::capture::CentrelineTruth;
use threadgauge::optics::true_calibration;
use threadgauge::sim::{SimOptions, Simulator};
use threadgauge::thread::params::ThreadNominal;
use threadgauge::thread::spec::{InternalThread, PipeSize, ThreadErrors, ThreadForm};
use threadgauge::vision::line::{ImageView, Polyline};
use threadgauge::vision::pipeline::{FrameView, Pipeline, PipelineOptions};

/// Per-point centreline error bounds on the twin's frames (speckle 25 % in 1.5 px grains,
/// shot noise, read noise 2 DN, blur 0.5 px): measured RMS 0.073 px, bias +0.0001 px (see the
/// printout); the bounds leave a margin for other seeds.
const TWIN_RMS_MAX_PX: f64 = 0.10;
const TWIN_BIAS_MAX_PX: f64 = 0.02;

struct Rendered {
    rig: Rig,
    /// Reference frame (default twin options) and its true centrelines.
    frame: FrameImage,
    truth: Vec<CentrelineTruth>,
    /// Strong ambient light: laser-on frame, laser-off frame.
    ambient_on: FrameImage,
    ambient_off: FrameImage,
    ambient_truth: Vec<CentrelineTruth>,
}

fn reference_rig() -> Rig {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/hw/rigs/reference.toml");
    threadgauge::optics::load_rig(Path::new(path))
        .unwrap_or_else(|e| panic!("reference rig missing or invalid ({path}): {e}"))
}

fn simulator(rig: &Rig, opts: SimOptions) -> Simulator {
    let thread = InternalThread::new(
        ThreadForm::Api10Rd,
        PipeSize::Tubing2_7_8,
        ThreadErrors::default(),
    )
    .expect("api-10rd thread");
    Simulator::new(rig, thread, opts).expect("simulator")
}

fn rendered() -> &'static Rendered {
    static R: OnceLock<Rendered> = OnceLock::new();
    R.get_or_init(|| {
        let rig = reference_rig();
        let sim = simulator(
            &rig,
            SimOptions {
                seed: 21,
                ..SimOptions::default()
            },
        );
        let (frame, ft) = sim.render_frame(0, true);
        // Ambient 10x the default (0.35 of full scale on a facing wall): above the clean-up's
        // binarisation threshold, so without the laser-off frame the walls flood the mask.
        let amb = simulator(
            &rig,
            SimOptions {
                seed: 22,
                ambient_level: 0.35,
                ..SimOptions::default()
            },
        );
        let (ambient_on, at) = amb.render_frame(0, true);
        let (ambient_off, _) = amb.render_frame(1, false);
        Rendered {
            rig,
            frame,
            truth: ft.centrelines,
            ambient_on,
            ambient_off,
            ambient_truth: at.centrelines,
        }
    })
}

fn pipeline(rig: &Rig) -> Pipeline {
    let calib = true_calibration(rig);
    let nominal = ThreadNominal::from_spec(ThreadForm::Api10Rd.spec());
    Pipeline::new(&calib, rig, &nominal, PipelineOptions::default()).expect("pipeline")
}

/// Signed distance of (u, v) to the nearest segment of a truth polyline (sign: the left
/// normal of the polyline's direction), if the foot lies inside the polyline (not beyond an
/// end) and within `reach` px.
fn distance_to(truth: &[[f64; 2]], u: f64, v: f64, reach: f64) -> Option<f64> {
    let mut best: Option<(f64, f64)> = None;
    for (k, s) in truth.windows(2).enumerate() {
        let (ax, ay) = (s[0][0], s[0][1]);
        let (dx, dy) = (s[1][0] - ax, s[1][1] - ay);
        let l2 = dx * dx + dy * dy;
        if l2 < 1e-18 {
            continue;
        }
        let t = ((u - ax) * dx + (v - ay) * dy) / l2;
        let first = k == 0;
        let last = k + 2 == truth.len();
        if (first && t < 0.0) || (last && t > 1.0) {
            continue;
        }
        let t = t.clamp(0.0, 1.0);
        let (fx, fy) = (ax + t * dx, ay + t * dy);
        let d = ((u - fx).powi(2) + (v - fy).powi(2)).sqrt();
        let l = l2.sqrt();
        let side = ((u - ax) * -dy + (v - ay) * dx) / l;
        if d <= reach && best.is_none_or(|(bd, _)| d < bd) {
            best = Some((d, if side < 0.0 { -d } else { d }));
        }
    }
    best.map(|(_, s)| s)
}

struct Errors {
    n: usize,
    rms_px: f64,
    bias_px: f64,
    /// Points farther than 1.5 px from every true centreline (spurious or wrong).
    outliers: usize,
}

/// Errors of the extracted points of each (view, face) against that face's true centrelines;
/// points within `end_px` of a truth end are left out (truth ends where the wall is occluded).
fn errors(lines: &[[Vec<Polyline>; 4]; 2], truth: &[CentrelineTruth]) -> Errors {
    let (mut n, mut s1, mut s2, mut outliers) = (0usize, 0.0, 0.0, 0usize);
    for (vi, view) in [(0usize, View::Left), (1, View::Right)] {
        for face in 0..4u8 {
            let tr: Vec<&CentrelineTruth> = truth
                .iter()
                .filter(|c| c.view == view && c.face == face && c.points_px.len() >= 2)
                .collect();
            for p in lines[vi][face as usize].iter().flat_map(|l| &l.points) {
                let near_end = tr.iter().any(|c| {
                    [c.points_px[0], c.points_px[c.points_px.len() - 1]]
                        .iter()
                        .any(|e| ((e[0] - p.u).powi(2) + (e[1] - p.v).powi(2)).sqrt() < 6.0)
                });
                if near_end {
                    continue;
                }
                let d = tr
                    .iter()
                    .filter_map(|c| distance_to(&c.points_px, p.u, p.v, 1.5))
                    .min_by(|a, b| a.abs().total_cmp(&b.abs()));
                match d {
                    Some(d) => {
                        n += 1;
                        s1 += d;
                        s2 += d * d;
                    }
                    None => outliers += 1,
                }
            }
        }
    }
    let nf = n.max(1) as f64;
    Errors {
        n,
        rms_px: (s2 / nf).sqrt(),
        bias_px: s1 / nf,
        outliers,
    }
}

fn view_of(img: &FrameImage) -> FrameView<'_> {
    let (w, h) = (img.width() as usize, img.height() as usize);
    match img {
        FrameImage::Mono8(g) => {
            FrameView::Mono8(ImageView::new(g.as_raw(), w, h, w).expect("view"))
        }
        FrameImage::Mono16(g) => {
            FrameView::Mono16(ImageView::new(g.as_raw(), w, h, w).expect("view"))
        }
    }
}

#[test]
fn twin_frame_centrelines_match_the_truth() {
    let r = rendered();
    let mut pipe = pipeline(&r.rig);
    let res = pipe.measure_frame(&r.frame).expect("frame measured");
    let extract_failures: Vec<_> = res
        .failures
        .iter()
        .filter(|f| f.stage == threadgauge::vision::pipeline::Stage::Extract)
        .collect();
    assert!(
        extract_failures.is_empty(),
        "extraction failed on faces: {extract_failures:?}"
    );
    let e = errors(pipe.lines(), &r.truth);
    let truth_len: usize = r.truth.iter().map(|c| c.points_px.len()).sum();
    println!(
        "twin frame: {} points compared, rms {:.4} px, bias {:+.4} px, {} outliers (truth {} points)",
        e.n, e.rms_px, e.bias_px, e.outliers, truth_len
    );
    for (vi, name) in [(0, "left"), (1, "right")] {
        for face in 0..4 {
            let l = &pipe.lines()[vi][face];
            println!(
                "  {name} face {face}: {} polylines, {} points",
                l.len(),
                l.iter().map(|p| p.points.len()).sum::<usize>()
            );
        }
    }
    assert!(e.n >= 2000, "only {} points matched a true centreline", e.n);
    assert!(
        e.outliers * 100 <= e.n,
        "{} of {} points are off every true centreline",
        e.outliers,
        e.n
    );
    assert!(e.rms_px <= TWIN_RMS_MAX_PX, "rms {:.4} px", e.rms_px);
    assert!(
        e.bias_px.abs() <= TWIN_BIAS_MAX_PX,
        "bias {:+.4} px",
        e.bias_px
    );
}

#[test]
fn pipeline_background_subtraction_under_strong_ambient_light() {
    let r = rendered();
    let mut pipe = pipeline(&r.rig);
    // Without the laser-off frame.
    let plain = pipe.measure_frame(&r.ambient_on).expect("frame");
    let e_plain = errors(pipe.lines(), &r.ambient_truth);
    let pts_plain: usize = pipe
        .lines()
        .iter()
        .flatten()
        .flatten()
        .map(|l| l.points.len())
        .sum();
    // With it.
    pipe.set_background(Some(&view_of(&r.ambient_off)))
        .expect("background of the right size");
    assert!(pipe.has_background());
    let with = pipe.measure_frame(&r.ambient_on).expect("frame");
    let e_with = errors(pipe.lines(), &r.ambient_truth);
    println!(
        "ambient 0.35: without background {} points ({} matched, {} outliers, rms {:.4}), {} failures, params {};\n\
         with background {} matched, {} outliers, rms {:.4} px, bias {:+.4} px, {} failures, params {}",
        pts_plain,
        e_plain.n,
        e_plain.outliers,
        e_plain.rms_px,
        plain.failures.len(),
        plain.params.is_some(),
        e_with.n,
        e_with.outliers,
        e_with.rms_px,
        e_with.bias_px,
        with.failures.len(),
        with.params.is_some()
    );
    assert!(
        with.failures.is_empty(),
        "with the background: {:?}",
        with.failures
    );
    assert!(with.params.is_some(), "no parameters with the background");
    assert!(
        e_with.n >= 2000,
        "only {} points with the background",
        e_with.n
    );
    assert!(e_with.outliers * 100 <= e_with.n);
    assert!(e_with.rms_px <= TWIN_RMS_MAX_PX, "rms {:.4}", e_with.rms_px);
    // The background is what makes the difference: without it the ambient walls pass the
    // binarisation and the result is worse (fewer good points or more outliers).
    assert!(
        e_plain.n < e_with.n || e_plain.outliers > e_with.outliers || !plain.failures.is_empty(),
        "ambient light did not hurt without the background: the test scene is too easy"
    );
    // A wrong-size background is refused; None clears it.
    let small = FrameImage::Mono8(image::GrayImage::new(10, 10));
    assert!(pipe.set_background(Some(&view_of(&small))).is_err());
    pipe.set_background(None).expect("clear");
    assert!(!pipe.has_background());
}

/// A background is checked to be dark before use: once a lit frame was measured, the laser-off
/// frame under heavy ambient light (ten times the default) passes and the same scene with the
/// laser on is refused; before any, the lit one is refused too.
#[test]
fn only_a_dark_frame_passes_the_background_check() {
    use threadgauge::vision::pipeline::{FrameError, FrameView};
    let r = rendered();
    let mut p = pipeline(&r.rig);
    let dark = FrameView::of(&r.ambient_off).expect("view");
    let lit = FrameView::of(&r.ambient_on).expect("view");
    let refused = |p: &mut Pipeline| match p.check_dark(&lit) {
        Err(FrameError::NotDark { line_px, limit_px }) => {
            println!("lit frame refused: {line_px:.0} px of ridge (limit {limit_px:.0})");
        }
        other => panic!("a lit frame taken for a background: {other:?}"),
    };
    refused(&mut p);
    p.measure_frame(&r.frame).expect("a lit frame measured");
    match p.check_dark(&dark) {
        Ok(()) => {}
        Err(e) => panic!("the laser-off frame refused: {e}"),
    }
    refused(&mut p);
}
