//! Stages 4-6 on synthetic centrelines made from the calibration model alone: a tapered
//! 60-degree round-thread wall is sampled on the four laser half-planes, mirrored through each
//! prism face, projected into both virtual cameras with `Intrinsics::project`, perturbed by
//! centreline noise, and fed to the pipeline's stereo -> triangulation -> parameters chain.

use nalgebra::{Matrix3, Point3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use threadgauge::base::{
    Calibration, Intrinsics, Plane, Provenance, RigidTransform, VirtualCameraCalib,
};
use threadgauge::thread::params::ThreadNominal;
use threadgauge::vision::line::{LinePoint, Polyline};
use threadgauge::vision::pipeline::{Pipeline, PipelineOptions};

const W: u32 = 1440;
const H: u32 = 1080;

/// A hand-made probe: parallel virtual cameras 60 mm apart, a 45-degree four-face pyramid
/// (faces at azimuths 45 + k 90 deg) with its apex 120 mm in front of the cameras.
fn calibration() -> Calibration {
    calibration_theta(45.0)
}

/// The hand-made probe with the prism turned by `theta_deg`.
fn calibration_theta(theta_deg: f64) -> Calibration {
    let f = 12.0 / 0.00345;
    let intr = |cx: f64| Intrinsics {
        fx: f,
        fy: f,
        cx,
        cy: 540.0,
        skew: 0.0,
        dist: [-0.04, 0.01, 0.0002, -0.0001, 0.0],
    };
    // Cameras at (+-30, 0, -135) in the probe frame, both aimed at the apex (the origin).
    let cam = |cx_mm: f64| -> RigidTransform {
        let c = Vector3::new(cx_mm, 0.0, -135.0);
        let z = (-c).normalize();
        let y = Vector3::new(0.0, 1.0, 0.0);
        let x = y.cross(&z).normalize();
        let y = z.cross(&x);
        RigidTransform::from_parts(&Matrix3::from_columns(&[x, y, z]), &c) // probe_from_cam
    };
    let probe_from_left = cam(30.0);
    let probe_from_right = cam(-30.0);
    let left_from_probe = probe_from_left.inverse();
    let right_from_probe = probe_from_right.inverse();
    let rfl_r = right_from_probe.r() * probe_from_left.r();
    let rfl_t = right_from_probe.r() * probe_from_left.t() + right_from_probe.t();
    let g = 45f64.to_radians();
    let faces = [0, 1, 2, 3].map(|k| {
        let t = (theta_deg + 90.0 * k as f64).to_radians();
        let n_probe = Vector3::new(g.sin() * t.cos(), g.sin() * t.sin(), -g.cos());
        let n = left_from_probe.r() * n_probe;
        let apex = left_from_probe.apply(&Point3::origin());
        Plane {
            normal: n,
            d: n.dot(&apex.coords),
        }
    });
    Calibration {
        format_version: 1,
        image_size: [W, H],
        left: VirtualCameraCalib {
            columns: [720, 1440],
            intrinsics: intr(1080.0),
        },
        right: VirtualCameraCalib {
            columns: [0, 720],
            intrinsics: intr(360.0),
        },
        right_from_left: RigidTransform::from_parts(&rfl_r, &rfl_t),
        prism_faces: faces,
        probe_from_left,
        provenance: Provenance {
            source: "synthetic".into(),
            ..Default::default()
        },
    }
}

/// Independent tooth form: sharp V of half-angle 30 deg, crest/root arcs tangent to the flanks,
/// radial profile of a box thread (crest = nearest the axis) about the V's centre line.
fn tooth(zeta: f64, p: f64, fc: f64, fr: f64) -> f64 {
    let hh = p / (2.0 * 30f64.to_radians().tan()) / 2.0;
    let zm = zeta - p * (zeta / p).round();
    let a = zm.abs();
    let s = 0.5f64; // sin 30
    let cpsi = 3f64.sqrt() / 2.0;
    let rc = fc / (1.0 / s - 1.0);
    let rr = fr / (1.0 / s - 1.0);
    if a <= rc * cpsi {
        return -hh + rc / s - (rc * rc - a * a).sqrt();
    }
    let e = p / 2.0 - a;
    if e <= rr * cpsi {
        return hh - rr / s + (rr * rr - e * e).sqrt();
    }
    -hh + a * 3f64.sqrt()
}

struct Thread {
    pitch: f64,
    fc: f64,
    fr: f64,
    taper_mm_per_m: f64,
    radius: f64,
}

impl Thread {
    fn height(&self) -> f64 {
        self.pitch / (2.0 * 30f64.to_radians().tan()) - self.fc - self.fr
    }
    /// Wall radius at axial z and azimuth phi (helix: phase advances with azimuth).
    fn radius_at(&self, z: f64, phi: f64) -> f64 {
        let zeta = z - self.pitch * phi / std::f64::consts::TAU;
        self.radius + 0.5e-3 * self.taper_mm_per_m * z + tooth(zeta, self.pitch, self.fc, self.fr)
    }
}

/// Centrelines of every (view, face), as a line extractor would return them.
#[allow(clippy::needless_range_loop)]
fn render_lines(
    calib: &Calibration,
    theta: f64,
    th: &Thread,
    noise_px: f64,
    seed: u64,
) -> [[Vec<Polyline>; 4]; 2] {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let nd = Normal::new(0.0, noise_px.max(1e-12)).unwrap();
    let left_from_probe = calib.probe_from_left.inverse();
    let mut out: [[Vec<Polyline>; 4]; 2] = Default::default();
    for k in 0..4usize {
        let phi = (theta + 90.0 * k as f64).to_radians();
        let plane = calib.prism_faces[k];
        for (vi, cam) in [(0usize, &calib.left), (1, &calib.right)] {
            let mut pts: Vec<[f64; 2]> = Vec::new();
            let mut z = 4.0;
            while z < 20.0 {
                let r = th.radius_at(z, phi);
                let p = Point3::new(r * phi.cos(), r * phi.sin(), z);
                let v = plane.reflect_point(&left_from_probe.apply(&p));
                let pc = if vi == 0 {
                    v
                } else {
                    calib.right_from_left.apply(&v)
                };
                if let Some(px) = cam.intrinsics.project(&pc) {
                    if px.x >= cam.columns[0] as f64
                        && px.x < cam.columns[1] as f64
                        && px.y >= 0.0
                        && px.y < H as f64
                    {
                        pts.push([px.x, px.y]);
                    }
                }
                z += 0.02;
            }
            // Perturb across the local line direction, like centreline noise.
            let mut poly = Polyline::default();
            for i in 0..pts.len() {
                let a = pts[i.saturating_sub(1)];
                let b = pts[(i + 1).min(pts.len() - 1)];
                let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
                let n = (dx * dx + dy * dy).sqrt().max(1e-12);
                let nrm = [-dy / n, dx / n];
                let e = if noise_px > 0.0 {
                    nd.sample(&mut rng)
                } else {
                    0.0
                };
                poly.points.push(LinePoint {
                    u: pts[i][0] + e * nrm[0],
                    v: pts[i][1] + e * nrm[1],
                    normal: nrm,
                    width_px: 5.0,
                    strength: 1.0,
                });
            }
            out[vi][k].push(poly);
        }
    }
    out
}

fn run(
    calib: &Calibration,
    th: &Thread,
    noise: f64,
    seed: u64,
) -> threadgauge::vision::pipeline::FrameResult {
    let nominal = ThreadNominal::api_round((25.4 / 2.54f64).round() as u32);
    let nominal = if (th.pitch - 3.175).abs() < 0.05 {
        ThreadNominal::api_round(8)
    } else {
        nominal
    };
    let lines = render_lines(calib, 45.0, th, noise, seed);
    let mut pipe = Pipeline::from_calibration(calib, &nominal, PipelineOptions::default());
    let refs: [[&[Polyline]; 4]; 2] = [0, 1].map(|v| [0, 1, 2, 3].map(|k| lines[v][k].as_slice()));
    pipe.measure_polylines(&refs, 0.0, Vec::new())
}

fn ten_round(pitch: f64, taper: f64, dh: f64) -> Thread {
    let nom = ThreadNominal::api_round(10);
    Thread {
        pitch,
        fc: nom.form.crest_truncation_mm - dh / 2.0,
        fr: nom.form.root_truncation_mm - dh / 2.0,
        taper_mm_per_m: taper,
        radius: 35.0,
    }
}

#[test]
fn noise_free_centrelines_give_the_true_parameters() {
    let calib = calibration();
    let th = ten_round(2.54, 62.5, 0.0);
    let res = run(&calib, &th, 0.0, 1);
    assert!(res.failures.is_empty(), "failures: {:?}", res.failures);
    assert_eq!(res.sections.len(), 2);
    let p = res.params.expect("params");
    assert!((p.pitch_mm - th.pitch).abs() < 2e-4, "pitch {}", p.pitch_mm);
    assert!(
        (p.thread_height_mm - th.height()).abs() < 1e-3,
        "height {} vs {}",
        p.thread_height_mm,
        th.height()
    );
    assert!(
        (p.taper_mm_per_m - 62.5).abs() < 0.3,
        "taper {}",
        p.taper_mm_per_m
    );
    assert!(p.verdict.pass);
}

#[test]
fn centreline_noise_and_deliberate_errors() {
    let calib = calibration();
    // 0.05 px centreline noise: the pipeline still meets the single-frame targets.
    let th = ten_round(2.54, 62.5, 0.0);
    let res = run(&calib, &th, 0.05, 7);
    let p = res.params.expect("params");
    assert!(
        (p.pitch_mm - th.pitch).abs() < 0.002,
        "pitch {}",
        p.pitch_mm
    );
    assert!(
        (p.thread_height_mm - th.height()).abs() < 0.010,
        "height {}",
        p.thread_height_mm
    );
    assert!(
        (p.taper_mm_per_m - 62.5).abs() < 1.5,
        "taper {}",
        p.taper_mm_per_m
    );
    // Lead +0.10 mm/in, taper +8 mm/m, height -0.15 mm each fail.
    let lead = run(
        &calib,
        &ten_round(2.54 * (1.0 + 0.1 / 25.4), 62.5, 0.0),
        0.05,
        8,
    )
    .params
    .unwrap();
    assert!(
        !lead.verdict.lead.pass && lead.verdict.height.pass,
        "{:?}",
        lead.verdict
    );
    let taper = run(&calib, &ten_round(2.54, 70.5, 0.0), 0.05, 9)
        .params
        .unwrap();
    assert!(
        !taper.verdict.taper.pass && taper.verdict.lead.pass,
        "{:?}",
        taper.verdict
    );
    let height = run(&calib, &ten_round(2.54, 62.5, -0.15), 0.05, 10)
        .params
        .unwrap();
    assert!(
        !height.verdict.height.pass && height.verdict.taper.pass,
        "{:?}",
        height.verdict
    );
}

/// The same chain on the reference rig's true calibration (optics), with visibility from the
/// probe's real light paths: the regions computed from the calibration must contain every
/// visible centreline point of their face, and the parameters must come out right.
#[test]
fn reference_rig_true_calibration_chain() {
    use threadgauge::base::View;
    use threadgauge::optics::{true_calibration, Probe};
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/hw/rigs/reference.toml");
    let rig = threadgauge::optics::load_rig(std::path::Path::new(path))
        .unwrap_or_else(|e| panic!("{path}: {e}"));
    let calib = true_calibration(&rig);
    let probe = Probe::new(&rig);
    let th = Thread {
        radius: 35.0,
        ..ten_round(2.54, 62.5, 0.0)
    };
    let nominal = ThreadNominal::api_round(10);
    let mut pipe = Pipeline::from_calibration(&calib, &nominal, PipelineOptions::default());
    let mut lines: [[Vec<Polyline>; 4]; 2] = Default::default();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let nd = Normal::new(0.0, 0.03).unwrap();
    for lp in &probe.laser_planes {
        let k = lp.face;
        for (vi, view) in [(0usize, View::Left), (1, View::Right)] {
            // The lit half-plane: try both sides of the axis, keep the visible one.
            let mut best: Vec<[f64; 2]> = Vec::new();
            for phi in [
                lp.fan_azimuth_rad,
                lp.fan_azimuth_rad + std::f64::consts::PI,
            ] {
                let mut pts = Vec::new();
                let mut z = 20.0;
                while z < 140.0 {
                    let r = th.radius_at(z, phi);
                    let p = Point3::new(r * phi.cos(), r * phi.sin(), z);
                    if let Some(px) = probe.project(&p, view, Some(k)) {
                        pts.push([px.x, px.y]);
                    }
                    z += 0.02;
                }
                if pts.len() > best.len() {
                    best = pts;
                }
            }
            assert!(
                best.len() > 200,
                "face {k} {view:?}: only {} visible points",
                best.len()
            );
            let reg = pipe.regions().get(view, k);
            let inside = best
                .iter()
                .filter(|p| {
                    let (u, v) = (
                        p[0].round() as isize - reg.x as isize,
                        p[1].round() as isize - reg.y as isize,
                    );
                    u >= 0
                        && v >= 0
                        && (u as usize) < reg.width
                        && (v as usize) < reg.height
                        && reg.mask[v as usize * reg.width + u as usize] != 0
                })
                .count();
            assert!(
                inside as f64 >= 0.97 * best.len() as f64,
                "face {k} {view:?}: {inside} of {} points in its region",
                best.len()
            );
            let poly = Polyline {
                points: best
                    .iter()
                    .map(|p| LinePoint {
                        u: p[0] + nd.sample(&mut rng),
                        v: p[1] + nd.sample(&mut rng),
                        normal: [0.0, 1.0],
                        width_px: 5.0,
                        strength: 1.0,
                    })
                    .collect(),
            };
            lines[vi][k as usize].push(poly);
        }
    }
    let refs: [[&[Polyline]; 4]; 2] = [0, 1].map(|v| [0, 1, 2, 3].map(|k| lines[v][k].as_slice()));
    let res = pipe.measure_polylines(&refs, 0.0, Vec::new());
    assert!(res.failures.is_empty(), "{:?}", res.failures);
    let p = res.params.expect("params");
    eprintln!(
        "reference rig: pitch {:.5} height {:.5} taper {:.3}, points {:?}",
        p.pitch_mm, p.thread_height_mm, p.taper_mm_per_m, res.points_per_face
    );
    assert!((p.pitch_mm - 2.54).abs() < 0.002, "pitch {}", p.pitch_mm);
    assert!(
        (p.thread_height_mm - th.height()).abs() < 0.005,
        "height {}",
        p.thread_height_mm
    );
    assert!(
        (p.taper_mm_per_m - 62.5).abs() < 1.0,
        "taper {}",
        p.taper_mm_per_m
    );
}

/// With the prism not turned (theta = 0) the laser planes of faces 0 and 2 contain the stereo
/// baseline: their epipolar lines run along the profiles. Those faces are reported degenerate,
/// the other section is still measured, and the 3D profiles export as PLY.
#[test]
fn degenerate_faces_are_reported_and_profiles_export_as_ply() {
    use threadgauge::vision::pipeline::Stage;
    let calib = calibration_theta(0.0);
    let th = ten_round(2.54, 62.5, 0.0);
    let lines = render_lines(&calib, 0.0, &th, 0.02, 5);
    let nominal = ThreadNominal::api_round(10);
    let mut pipe = Pipeline::from_calibration(&calib, &nominal, PipelineOptions::default());
    let refs: [[&[Polyline]; 4]; 2] = [0, 1].map(|v| [0, 1, 2, 3].map(|k| lines[v][k].as_slice()));
    let res = pipe.measure_polylines(&refs, 0.0, Vec::new());
    let degenerate: Vec<u8> = res
        .failures
        .iter()
        .filter(|f| f.stage == Stage::Stereo && f.reason.contains("degenerate"))
        .map(|f| f.face)
        .collect();
    assert_eq!(degenerate, vec![0, 2], "failures: {:?}", res.failures);
    assert_eq!(res.sections.len(), 1);
    assert_eq!(res.sections[0].faces, [1, 3]);
    let p = res.params.expect("the other section is measured");
    assert!(
        (p.thread_height_mm - th.height()).abs() < 0.005,
        "height {}",
        p.thread_height_mm
    );
    let dir = tempfile::tempdir().expect("tempdir");
    let ply = dir.path().join("profiles.ply");
    let profiles: Vec<(u8, &[[f64; 3]])> = (0..4u8).map(|k| (k, pipe.profile(k))).collect();
    threadgauge::vision::triangulate::write_ply(&ply, &profiles).expect("ply");
    let text = std::fs::read_to_string(&ply).expect("read ply");
    let n: usize = res.points_per_face.iter().sum();
    assert!(text.starts_with("ply\nformat ascii 1.0"));
    assert!(
        text.contains(&format!("element vertex {n}\n")),
        "vertex count {n}"
    );
    assert_eq!(text.lines().count(), n + 9);
}
