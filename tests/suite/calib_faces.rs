//! Prism faces from a setting ring, against the digital twin: the reference rig built with
//! face errors (0.1-0.3 deg tilts, 0.03-0.05 mm offsets), a 70 mm ring with the probe offset
//! and tilted in it and turned between frames; the solve starts from the design faces.
//! Renders once per binary (OnceLock): 3 ring frames and 1 thread frame at the full sensor.

use nalgebra::{Point3, Vector3};
use std::path::Path;
use std::sync::OnceLock;
use threadgauge::app::ring::{observe_frame, ring_pipeline};
use threadgauge::base::rig::{FaceErrorSpec, Rig};
use threadgauge::base::FrameImage;
use threadgauge::base::{Calibration, Plane};
use threadgauge::calib::faces::{
    apply_solution, solve_faces, FaceSolution, FaceSolveOptions, RingObservation,
};
use threadgauge::capture::FrameTruth;
use threadgauge::optics::true_calibration;
use threadgauge::sim::{SettingRing, SimOptions, Simulator};
use threadgauge::thread::params::ThreadNominal;
use threadgauge::thread::spec::{InternalThread, PipeSize, ThreadErrors, ThreadForm};
use threadgauge::vision::pipeline::{Pipeline, PipelineOptions};

const DIAMETER_MM: f64 = 70.0;
const RING_FRAMES: u64 = 3;

/// The reference rig as built: face errors, probe offset 0.4 mm and tilted 0.3 deg.
fn as_built_rig() -> Rig {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/hw/rigs/reference.toml");
    let mut rig = threadgauge::optics::load_rig(Path::new(path))
        .unwrap_or_else(|e| panic!("reference rig missing or invalid ({path}): {e}"));
    let e = |g: f64, a: f64, o: f64| FaceErrorSpec {
        gamma_error_deg: g,
        azimuth_error_deg: a,
        offset_mm: o,
    };
    rig.prism.face_errors = Some([
        e(0.20, -0.15, 0.05),
        e(-0.25, 0.10, -0.04),
        e(0.10, 0.30, 0.03),
        e(-0.15, -0.20, -0.05),
    ]);
    rig.placement.radial_offset_mm = 0.4;
    rig.placement.tilt_deg = 0.3;
    rig.validate(Path::new(path)).expect("as-built rig valid");
    rig
}

struct Fixture {
    rig: Rig,
    /// Design faces, exact stereo pair: where the solve starts.
    start: Calibration,
    /// The as-built truth.
    truth: Calibration,
    obs: Vec<RingObservation>,
    /// True ring axis per ring frame (probe frame): point, direction.
    axes: Vec<(Point3<f64>, Vector3<f64>)>,
    thread_frame: (FrameImage, FrameTruth),
    thread_truth: threadgauge::capture::Truth,
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let rig = as_built_rig();
        let start = true_calibration(&rig.nominal());
        let truth = true_calibration(&rig);
        let thread = InternalThread::new(
            ThreadForm::Api10Rd,
            PipeSize::Tubing2_7_8,
            ThreadErrors::default(),
        )
        .expect("thread");
        let opts = SimOptions {
            seed: 5,
            rotate_deg_per_frame: 120.0,
            ..SimOptions::default()
        };
        let sim = Simulator::new(&rig, thread, opts).expect("simulator");
        let thread_frame = sim.render_frame(0, true);
        let thread_truth = sim.truth(vec![thread_frame.1.clone()]);
        let ring = sim
            .clone()
            .with_ring(SettingRing {
                diameter_mm: DIAMETER_MM,
                length_mm: 80.0,
            })
            .expect("ring");
        let mut pipe = ring_pipeline(&start, &rig, DIAMETER_MM).expect("ring pipeline");
        let mut obs = Vec::new();
        let mut axes = Vec::new();
        for seq in 0..RING_FRAMES {
            let (img, _) = ring.render_frame(seq, true);
            obs.push(observe_frame(&mut pipe, &img, seq).expect("ring frame"));
            let probe_from_ring = ring.pose(seq).pipe_from_probe().inverse();
            axes.push((
                probe_from_ring * Point3::origin(),
                probe_from_ring * Vector3::z(),
            ));
        }
        Fixture {
            rig,
            start,
            truth,
            obs,
            axes,
            thread_frame,
            thread_truth,
        }
    })
}

/// Error of plane `p` against the true face `k`: tilt of its normal in the face's meridional
/// plane and about the meridional line (deg), and its distance (mm) from the point where face
/// `k`'s rays meet the true plane (midpoint of a virtual point and its true real point).
fn plane_error(f: &Fixture, k: usize, p: &Plane) -> [f64; 3] {
    let t = &f.truth.prism_faces[k];
    let pts: Vec<&Point3<f64>> = f.obs.iter().flat_map(|o| o.points[k].iter()).collect();
    let c = pts.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / pts.len() as f64;
    let v = Point3::from(c);
    let m = Point3::from((v.coords + t.reflect_point(&v).coords) * 0.5);
    let nt = Vector3::from(t.normal);
    let axis = f.truth.probe_from_left.r().transpose() * Vector3::z();
    let e1 = (axis - nt * axis.dot(&nt)).normalize();
    let e2 = nt.cross(&e1);
    let n = Vector3::from(p.normal);
    [
        n.dot(&e1).asin().to_degrees(),
        n.dot(&e2).asin().to_degrees(),
        n.dot(&m.coords) - p.d,
    ]
}

fn solve_with(frames: usize, azimuthal: bool) -> FaceSolution {
    let f = fixture();
    let opts = FaceSolveOptions {
        solve_azimuthal_tilt: azimuthal,
        ..FaceSolveOptions::default()
    };
    solve_faces(&f.start, &f.obs[..frames], DIAMETER_MM, &opts).expect("face solve")
}

/// Errors of the design and of the solved faces against the truth in the solver's parameter
/// units (per face: meridional tilt deg, azimuthal tilt deg, offset mm), the solved one with
/// its gauge components (a rigid tilt/shift of the bore against the probe axis, which no ring
/// capture can see) removed.
/// Per face [meridional tilt deg, azimuthal tilt deg, offset mm].
type FaceErrors = [[f64; 3]; 4];

fn errors(s: &FaceSolution) -> (FaceErrors, FaceErrors, FaceErrors) {
    let f = fixture();
    let o = FaceSolveOptions::default();
    let unit = [o.tilt_sigma_deg, o.tilt_sigma_deg, o.offset_sigma_mm];
    let to_param = |e: [f64; 3]| [e[0], e[1], -e[2]];
    let design: [[f64; 3]; 4] =
        std::array::from_fn(|k| to_param(plane_error(f, k, &f.start.prism_faces[k])));
    let solved: [[f64; 3]; 4] =
        std::array::from_fn(|k| to_param(plane_error(f, k, &s.faces[k].plane)));
    // Project the solved error (prior units) off the gauge directions.
    let e = nalgebra::DVector::from_fn(12, |i, _| solved[i / 3][i % 3] / unit[i % 3]);
    let g = nalgebra::DMatrix::from_fn(12, s.gauge_directions.len(), |i, m| {
        s.gauge_directions[m][i]
    });
    let perp = match (g.transpose() * &g).try_inverse() {
        Some(inv) => &e - &g * (inv * (g.transpose() * &e)),
        None => e.clone(),
    };
    let modulo: [[f64; 3]; 4] =
        std::array::from_fn(|k| std::array::from_fn(|i| perp[3 * k + i] * unit[i]));
    (design, solved, modulo)
}

#[test]
fn solved_faces_are_within_tolerance_of_the_truth() {
    for frames in [1usize, RING_FRAMES as usize] {
        let s = solve_with(frames, false);
        eprintln!(
            "{frames} frame(s): rms {:.4} mm (design {:.4}), {} points, {} rejected, \
             gauge {}, unobservable {}, prior-dominated {}, {} iterations",
            s.residual_rms_mm,
            s.start_residual_rms_mm,
            s.points_used,
            s.points_rejected,
            s.gauge_directions.len(),
            s.unobservable_directions,
            s.prior_dominated_directions,
            s.iterations
        );
        let (design, solved, modulo) = errors(&s);
        let (mut worst_t, mut worst_o, mut worst_t0, mut worst_o0) =
            (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for k in 0..4 {
            let (e0, e, m) = (design[k], solved[k], modulo[k]);
            eprintln!(
                "  face {k}: design {:+.4} {:+.4} deg {:+.4} mm -> solved {:+.4} {:+.4} deg {:+.4} mm, \
                 modulo gauge {:+.4} deg {:+.4} mm (sigma {:.4} deg {:.4} mm)",
                e0[0], e0[1], e0[2], e[0], e[1], e[2], m[0], m[2],
                s.faces[k].sigma[0], s.faces[k].sigma[2]
            );
            worst_t = worst_t.max(m[0].abs());
            worst_o = worst_o.max(m[2].abs());
            worst_t0 = worst_t0.max(e0[0].abs());
            worst_o0 = worst_o0.max(e0[2].abs());
        }
        assert!(
            worst_t < 0.03,
            "{frames} frames: meridional tilt error {worst_t} deg (design {worst_t0})"
        );
        assert!(
            worst_o < 0.01,
            "{frames} frames: offset error {worst_o} mm (design {worst_o0})"
        );
    }
}

/// RMS distance (mm) from the true ring of the observed points un-reflected through the true
/// faces, outliers beyond 4 robust sigmas (1.4826 MAD) dropped as the solver drops them: the
/// extraction and triangulation noise floor of the ring data.
fn truth_floor_rms_mm() -> f64 {
    let f = fixture();
    let mut d = Vec::new();
    for (o, (p0, dir)) in f.obs.iter().zip(&f.axes) {
        for k in 0..4 {
            for v in &o.points[k] {
                let real = f
                    .truth
                    .probe_from_left
                    .apply(&f.truth.prism_faces[k].reflect_point(v));
                let w = real - p0;
                d.push((w - dir * w.dot(dir)).norm() - 0.5 * DIAMETER_MM);
            }
        }
    }
    let mut a: Vec<f64> = d.iter().map(|x| x.abs()).collect();
    a.sort_by(f64::total_cmp);
    let robust = 1.4826 * a[a.len() / 2];
    let kept: Vec<f64> = d.into_iter().filter(|x| x.abs() <= 4.0 * robust).collect();
    (kept.iter().map(|x| x * x).sum::<f64>() / kept.len() as f64).sqrt()
}

#[test]
fn ring_residual_matches_the_extraction_noise() {
    let floor = truth_floor_rms_mm();
    let s = solve_with(RING_FRAMES as usize, false);
    eprintln!(
        "true faces and ring: rms {floor:.5} mm; solved {:.5} mm; design faces {:.5} mm",
        s.residual_rms_mm, s.start_residual_rms_mm
    );
    assert!(
        s.residual_rms_mm > 0.85 * floor && s.residual_rms_mm < 1.1 * floor,
        "solved residual {} mm vs noise floor {floor} mm",
        s.residual_rms_mm
    );
    assert!(
        s.start_residual_rms_mm > 3.0 * floor,
        "design faces fit too well: {} mm vs floor {floor} mm",
        s.start_residual_rms_mm
    );
    for r in &s.rings {
        assert!(r.rms_mm < 1.1 * floor, "frame {}: rms {}", r.seq, r.rms_mm);
    }
}

#[test]
fn thread_measured_with_solved_faces_beats_design_faces() {
    let f = fixture();
    let s = solve_with(RING_FRAMES as usize, false);
    let solved = apply_solution(&f.start, &s, "test");
    assert!(
        solved
            .provenance
            .notes
            .iter()
            .any(|n| n.contains("setting ring D=70.000 mm, 3 frames")),
        "{:?}",
        solved.provenance.notes
    );
    let nominal = ThreadNominal::from_spec(ThreadForm::Api10Rd.spec());
    let measure = |cal: &Calibration| {
        let mut p =
            Pipeline::new(cal, &f.rig, &nominal, PipelineOptions::default()).expect("pipeline");
        let r = p.measure_frame(&f.thread_frame.0).expect("thread frame");
        // 3D: RMS distance of the measured wall points from the true lit profile.
        let (mut sum, mut n) = (0.0, 0usize);
        for sec in &f.thread_frame.1.sections {
            for q in p.profile(sec.face) {
                let best = sec
                    .points_mm
                    .iter()
                    .map(|t| (t[0] - q[0]).powi(2) + (t[1] - q[1]).powi(2) + (t[2] - q[2]).powi(2))
                    .fold(f64::INFINITY, f64::min);
                sum += best;
                n += 1;
            }
        }
        let t = &f.thread_truth;
        let par = r
            .params
            .unwrap_or_else(|| panic!("thread not measured: {:?}", r.failures));
        (
            [
                par.pitch_mm - t.pitch_mm,
                par.thread_height_mm - t.thread_height_mm,
                par.taper_mm_per_m - t.taper_mm_per_m,
            ],
            (sum / n.max(1) as f64).sqrt(),
        )
    };
    let (d, d3) = measure(&f.start);
    let (e, e3) = measure(&solved);
    let (t, t3) = measure(&f.truth);
    eprintln!(
        "errors (pitch mm, height mm, taper mm/m): design faces {d:+.5?}, solved {e:+.5?}, \
         true faces {t:+.5?}; 3D points from the true profile RMS: design {d3:.4} mm, \
         solved {e3:.4} mm, true faces {t3:.4} mm"
    );
    assert!(
        e3 < 0.5 * d3,
        "3D profile RMS: solved {e3} mm vs design {d3} mm"
    );
    // Taper is what face tilts spoil; it must improve and meet the single-frame target.
    assert!(
        e[2].abs() < d[2].abs(),
        "taper: solved {} vs design {}",
        e[2],
        d[2]
    );
    assert!(
        e[2].abs() <= 1.5,
        "taper error with solved faces {} mm/m",
        e[2]
    );
    assert!(
        e[1].abs() <= 0.010,
        "height error with solved faces {} mm",
        e[1]
    );
    assert!(
        e[0].abs() <= 0.002,
        "pitch error with solved faces {} mm",
        e[0]
    );
    let score = |x: [f64; 3]| x[0].abs() / 0.002 + x[1].abs() / 0.010 + x[2].abs() / 1.5;
    assert!(score(e) < score(d), "solved {e:?} vs design {d:?}");
}
