//! Optics core: Eq. 1 reflections, the virtual cameras against the paper's printed M and O_r,
//! the prism face matrix M_f1, pixel casting against projection, the laser planes and the true
//! calibration.

use nalgebra::{Matrix4, Point3, Vector3};
use std::path::{Path, PathBuf};
use threadgauge::base::rig::{Rig, RigError};
use threadgauge::base::Calibration;
use threadgauge::base::Plane;
use threadgauge::base::View;
use threadgauge::optics::prism::{paper_m_f1, Prism};
use threadgauge::optics::stereo::{paper_m, paper_o_r, VirtualCamera};
use threadgauge::optics::{true_calibration, Probe};

fn rig_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("hw/rigs")
        .join(name)
}

fn load(name: &str) -> Rig {
    let p = rig_path(name);
    threadgauge::optics::load_rig(&p)
        .unwrap_or_else(|e| panic!("rig {} must load: {e}", p.display()))
}

/// (alpha, beta, d, L) of Sec. 3, Fig. 4 (a)(b)(c), design C and design A.
const CONFIGS: [(f64, f64, f64, f64); 5] = [
    (45.0, 51.0, 8.0, 35.0),
    (45.0, 55.0, 20.0, 40.0),
    (44.0, 52.0, 10.0, 40.0),
    (38.5, 47.3, 36.9, 18.6),
    (31.0, 37.0, 20.5, 18.5),
];

fn max_abs(m: &Matrix4<f64>) -> f64 {
    m.iter().fold(0.0f64, |a, x| a.max(x.abs()))
}

#[test]
fn composed_m_and_o_r_match_the_printed_expressions() {
    for &(a, b, d, l) in &CONFIGS {
        let (ar, br) = (a.to_radians(), b.to_radians());
        let cam = VirtualCamera::new(View::Right, ar, br, d, l);
        let diff = max_abs(&(cam.matrix() - paper_m(ar, br, l)));
        assert!(
            diff < 1e-13,
            "M differs from Eq. 4 by {diff} for {a} {b} {d} {l}"
        );
        let o = cam.centre();
        let dif = (o - paper_o_r(ar, br, d, l)).norm();
        assert!(dif < 1e-12, "O_r differs by {dif} for {a} {b} {d} {l}");
        // The left camera is the mirror image x -> -x.
        let left = VirtualCamera::new(View::Left, ar, br, d, l).centre();
        assert!((left - Point3::new(-o.x, o.y, o.z)).norm() < 1e-12);
    }
    // Independent check from the design notes: (-43.940, 0, -42.060) for 45/51/8/35.
    let o = VirtualCamera::new(
        View::Right,
        45f64.to_radians(),
        51f64.to_radians(),
        8.0,
        35.0,
    )
    .centre();
    assert!((o.x + 43.940).abs() < 1e-3 && o.y.abs() < 1e-12 && (o.z + 42.060).abs() < 1e-3);
}

#[test]
fn reflections_are_involutions_with_det_minus_one() {
    let mirrors = [
        Plane::new(Vector3::new(0.3, -0.2, 0.9), 4.0),
        Plane::new(Vector3::new(-1.0, 0.0, 0.0), -7.5),
        Plane::new(Vector3::new(0.1, 0.7, -0.2), 0.0),
    ];
    let prism = Prism::new(44.5, 82.3, 45f64.to_radians(), 45f64.to_radians());
    for m in mirrors.iter().chain(prism.faces.iter().map(|f| &f.mirror)) {
        let mm = m.matrix();
        assert!(max_abs(&(mm * mm - Matrix4::identity())) < 1e-12);
        let det = mm.fixed_view::<3, 3>(0, 0).determinant();
        assert!((det + 1.0).abs() < 1e-14, "det {det}");
        for p in [
            Point3::new(1.0, 2.0, 3.0),
            Point3::new(-40.0, 13.0, 95.0),
            Point3::new(0.0, -35.0, 60.0),
        ] {
            let back = m.reflect_point(&m.reflect_point(&p));
            assert!((back - p).norm() < 1e-12);
            // The reflected point is the mirror image: same distance, opposite side.
            let q = m.reflect_point(&p);
            assert!((m.signed_distance(&q) + m.signed_distance(&p)).abs() < 1e-12);
        }
    }
}

#[test]
fn face_matrix_matches_printed_m_f1_at_any_theta_and_gamma() {
    for gamma in [20.0f64, 35.0, 45.0, 60.0, 80.0] {
        for theta in [0.0f64, 12.0, 30.0, 45.0, 48.0, -70.0] {
            let (g, t) = (gamma.to_radians(), theta.to_radians());
            let prism = Prism::new(40.0, 64.0, g, t);
            let diff = max_abs(&(prism.faces[0].mirror.matrix() - paper_m_f1(20.0, 64.0, g, t)));
            assert!(
                diff < 1e-13,
                "M_f1 differs by {diff} at gamma {gamma} theta {theta}"
            );
            // Every face plane holds its three vertices.
            for f in &prism.faces {
                for v in &f.vertices {
                    assert!(f.mirror.signed_distance(v).abs() < 1e-12);
                }
            }
        }
    }
}

#[test]
fn cast_and_project_agree_to_1e_9_px() {
    let rig = load("reference.toml");
    let probe = Probe::new(&rig);
    let mut checked = [0usize; 2];
    for j in 0..27 {
        for i in 0..36 {
            let u = i as f64 * 40.0 + 3.3;
            let v = j as f64 * 40.0 + 7.7;
            for with_prism in [false, true] {
                let Some(hit) = probe.cast(u, v, with_prism) else {
                    continue;
                };
                for dist in [5.0, 30.0] {
                    let p = hit.ray.at(dist);
                    let px = probe
                        .project(&p, hit.view, hit.face)
                        .unwrap_or_else(|| panic!("({u},{v}) cast but does not project back"));
                    let err = ((px.x - u).powi(2) + (px.y - v).powi(2)).sqrt();
                    assert!(err < 1e-9, "({u},{v}) round trip error {err} px");
                }
                checked[with_prism as usize] += 1;
            }
        }
    }
    assert!(
        checked[0] > 800 && checked[1] > 500,
        "too few rays traced: {checked:?}"
    );
}

#[test]
fn project_refuses_points_off_the_light_path() {
    let probe = Probe::new(&load("reference.toml"));
    let hit = (0..1440)
        .step_by(7)
        .find_map(|u| {
            probe
                .cast(u as f64, 540.0, true)
                .filter(|h| h.view == View::Right)
        })
        .expect("some right-half pixel sees a face");
    let p = hit.ray.at(20.0);
    let face = hit.face.expect("traced with the prism");
    assert!(probe.project(&p, View::Right, Some(face)).is_some());
    // The same point through the opposite face is not on a real light path.
    assert!(probe
        .project(&p, View::Right, Some((face + 2) % 4))
        .is_none());
    // A point behind the last mirror is not seen.
    assert!(probe
        .project(&hit.ray.at(-5.0), View::Right, Some(face))
        .is_none());
}

#[test]
fn every_view_sees_every_face_of_the_shipped_rigs() {
    for name in ["reference.toml", "paper-sec3.toml"] {
        let probe = Probe::new(&load(name));
        let seen = probe.faces_seen(48, 36);
        for (v, counts) in seen.iter().enumerate() {
            for (f, &n) in counts.iter().enumerate() {
                assert!(
                    n > 20,
                    "{name}: view {v} sees face {f} on only {n} of 1728 grid pixels"
                );
            }
        }
    }
}

#[test]
fn laser_fans_stay_in_their_longitudinal_planes() {
    for name in ["reference.toml", "paper-sec3.toml"] {
        let rig = load(name);
        let probe = Probe::new(&rig);
        assert_eq!(probe.laser_planes.len(), 4);
        for lp in &probe.laser_planes {
            let n = Vector3::from(lp.plane.normal);
            // A plane through the probe axis (each face normal lies in its fan plane).
            assert!(
                lp.plane.d.abs() < 1e-9 && n.z.abs() < 1e-12,
                "{name}: {lp:?}"
            );
            let max_elev = (rig.prism.base_mm / 2.0 / rig.prism.height_mm).atan();
            for frac in [0.1, 0.5, 0.9] {
                let (face, ray) = probe
                    .trace_laser_ray(lp.fan_azimuth_rad, frac * max_elev)
                    .expect("laser ray hits the prism");
                assert_eq!(face, lp.face, "{name}: fan hits face {face}");
                for t in [0.0, 10.0, 40.0] {
                    let p = ray.at(t);
                    assert!((n.dot(&p.coords) - lp.plane.d).abs() < 1e-9);
                }
                // The face normal lies in the fan plane, so the sheet keeps its plane.
                let fan_normal =
                    Vector3::new(-lp.fan_azimuth_rad.sin(), lp.fan_azimuth_rad.cos(), 0.0);
                let face_normal = probe.prism.faces[face as usize].mirror.normal;
                assert!(fan_normal.dot(&face_normal).abs() < 1e-12);
            }
        }
    }
}

fn project_via_calibration(
    cal: &Calibration,
    p: &Point3<f64>,
    view: View,
    face: u8,
) -> Option<nalgebra::Point2<f64>> {
    let x_l = cal.probe_from_left.inverse().apply(p);
    let x_l = cal.prism_faces[face as usize].reflect_point(&x_l);
    match view {
        View::Left => cal.left.intrinsics.project(&x_l),
        View::Right => cal
            .right
            .intrinsics
            .project(&cal.right_from_left.apply(&x_l)),
    }
}

#[test]
fn true_calibration_projects_like_the_probe() {
    for name in ["reference.toml", "paper-sec3.toml"] {
        let rig = load(name);
        let probe = Probe::new(&rig);
        let cal = true_calibration(&rig);
        assert_eq!(cal.provenance.source, "truth");
        assert_eq!(cal.right.columns, [0, rig.camera.width_px / 2]);
        assert_eq!(
            cal.left.columns,
            [rig.camera.width_px / 2, rig.camera.width_px]
        );
        let base = (probe.left.centre() - probe.right.centre()).norm();
        assert!((cal.baseline_mm() - base).abs() < 1e-9);
        let mut n = 0;
        for j in 0..18 {
            for i in 0..24 {
                let u = (i as f64 + 0.37) * rig.camera.width_px as f64 / 24.0;
                let v = (j as f64 + 0.61) * rig.camera.height_px as f64 / 18.0;
                let Some(hit) = probe.cast(u, v, true) else {
                    continue;
                };
                let p = hit.ray.at(25.0);
                let face = hit.face.expect("traced with the prism");
                let a = probe.project(&p, hit.view, Some(face)).expect("projects");
                let b = project_via_calibration(&cal, &p, hit.view, face).expect("in front");
                assert!((a - b).norm() < 1e-9, "{name} ({u},{v}): {a} vs {b}");
                n += 1;
            }
        }
        assert!(n > 40, "{name}: only {n} pixels traced");
        // The stereo frame is O_l's frame: its origin is O_l and its z axis O_l's optical axis.
        let origin = cal.probe_from_left.apply(&Point3::origin());
        assert!((origin - probe.left.centre()).norm() < 1e-9);
        let z = cal.probe_from_left.r() * Vector3::z();
        assert!((z - probe.left.axis()).norm() < 1e-12);
    }
}

#[test]
fn shipped_rigs_match_their_descriptions() {
    let rig = load("reference.toml");
    assert_eq!((rig.camera.width_px, rig.camera.height_px), (1440, 1080));
    let probe = Probe::new(&rig);
    let base = (probe.left.centre() - probe.right.centre()).norm();
    assert!(base > 60.0 && base < 65.0, "reference baseline {base} mm");
    let paper = Probe::new(&load("paper-sec3.toml"));
    let base = (paper.left.centre() - paper.right.centre()).norm();
    assert!(
        (base - 87.88).abs() < 0.01,
        "paper Sec. 3 baseline {base} mm"
    );
}

fn reference_text() -> String {
    let p = rig_path("reference.toml");
    std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

#[test]
fn malformed_rig_files_name_file_key_and_range() {
    let path = Path::new("bad.toml");
    let text = reference_text().replace("alpha_deg = 38.5", "alpha_deg = 95.0");
    match threadgauge::optics::parse_rig(&text, path) {
        Err(e @ RigError::Range { .. }) => {
            let msg = e.to_string();
            assert!(
                msg.contains("bad.toml") && msg.contains("stereo.alpha_deg"),
                "{msg}"
            );
            assert!(msg.contains("1 to 89"), "{msg}");
        }
        other => panic!("expected a range error, got {other:?}"),
    }
    let text = reference_text().replace("d_mm = 36.9", "d_mm = \"far\"");
    let msg = threadgauge::optics::parse_rig(&text, path)
        .expect_err("a string is no number")
        .to_string();
    assert!(msg.contains("bad.toml") && msg.contains("d_mm"), "{msg}");
    let text = reference_text().replace("l_mm = 18.6\n", "");
    let msg = threadgauge::optics::parse_rig(&text, path)
        .expect_err("missing key")
        .to_string();
    assert!(msg.contains("bad.toml") && msg.contains("l_mm"), "{msg}");
}

#[test]
fn impossible_rigs_fail_with_the_reason() {
    let path = Path::new("impossible.toml");
    // Edge rays of the half field cannot reach an inner mirror with so short a lens.
    let text = reference_text().replace("focal_length_mm = 12.0", "focal_length_mm = 1.5");
    let msg = threadgauge::optics::parse_rig(&text, path)
        .expect_err("too wide a field")
        .to_string();
    assert!(
        msg.contains("impossible.toml") && msg.contains("tan(alpha)"),
        "{msg}"
    );
    // A prism so small and far that neither virtual camera sees a face.
    let text = reference_text()
        .replace("base_mm = 44.5", "base_mm = 1.0")
        .replace("height_mm = 82.3", "height_mm = 400.0");
    let msg = threadgauge::optics::parse_rig(&text, path)
        .expect_err("prism not seen")
        .to_string();
    assert!(msg.contains("sees no prism face"), "{msg}");
    // Fans on the prism's edges hit no face of their own.
    let text = reference_text().replace(
        "fan_azimuths_deg = [45.0, 135.0, 225.0, 315.0]",
        "fan_azimuths_deg = [0.0, 90.0, 180.0, 270.0]",
    );
    let msg = threadgauge::optics::parse_rig(&text, path)
        .expect_err("fans on edges")
        .to_string();
    assert!(msg.contains("laser fans"), "{msg}");
}

#[test]
fn reference_rig_sees_four_teeth_of_10_tpi_on_every_face_in_the_70_mm_bore() {
    let probe = Probe::new(&load("reference.toml"));
    for face in 0..4u8 {
        let [z0, z1] = probe
            .visible_axial_range(face, 35.0, 0.02)
            .unwrap_or_else(|| panic!("face {face}: lit line not seen by both views"));
        assert!(
            z1 - z0 >= 4.0 * 2.54,
            "face {face}: only {:.2} mm seen",
            z1 - z0
        );
        // Every sampled point inside the range projects into both halves through that face.
        let lp = probe.laser_plane(face).expect("lit plane");
        let a = lp.fan_azimuth_rad;
        let mid = Point3::new(35.0 * a.cos(), 35.0 * a.sin(), 0.5 * (z0 + z1));
        assert!(probe.project(&mid, View::Right, Some(face)).is_some());
        assert!(probe.project(&mid, View::Left, Some(face)).is_some());
    }
}
