//! The twin's whole connection: the truth figures of a box (clean, lead drift, one-inch local
//! lead error, taper error and change, local height error), its counterbore and run-out, the
//! exact ray hit on the new wall, and a small rendered scan capture read back.

use nalgebra::{Point3, Vector3};
use std::path::Path;
use std::process::Command;
use threadgauge::app::simulate::{self, ScanRequest, SimulateOptions};
use threadgauge::base::connection::ConnectionFigures;
use threadgauge::capture::Capture;
use threadgauge::sim::scan::{probe_pose, reported_mm, ScanRange, STAGE_STEP_MM};
use threadgauge::sim::stage::StageErrors;
use threadgauge::sim::WallMarcher;
use threadgauge::thread::connection_form::{
    connection_figures, BoxGeometry, Chatter, ConnectionErrors, LocalHeight, LocalLead, Ovality,
    TaperChange, TornCrest,
};
use threadgauge::thread::spec::{Dent, InternalThread, PipeSize, ThreadErrors, ThreadForm};

const RIG: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/hw/rigs/reference.toml");

fn box_thread(form: ThreadForm, uniform: ThreadErrors, e: ConnectionErrors) -> InternalThread {
    InternalThread::new(form, PipeSize::Tubing2_7_8, uniform)
        .expect("thread")
        .with_connection(BoxGeometry::api(form, PipeSize::Tubing2_7_8), e)
        .expect("box")
}

fn figures(form: ThreadForm, uniform: ThreadErrors, e: ConnectionErrors) -> ConnectionFigures {
    connection_figures(&box_thread(form, uniform, e), 0.0).expect("full-crest teeth")
}

#[test]
fn a_clean_box_has_no_lead_error_and_the_nominal_taper_and_height() {
    for form in [
        ThreadForm::Api10Rd,
        ThreadForm::Api8Rd,
        ThreadForm::Buttress,
    ] {
        let f = figures(form, ThreadErrors::default(), ConnectionErrors::default());
        let s = form.spec();
        assert!(
            f.lead_1in.len() >= 2,
            "{form:?}: {} lead windows",
            f.lead_1in.len()
        );
        assert_eq!(f.lead_1in.len(), f.taper_1in.len());
        for w in &f.lead_1in {
            assert!(w.value.abs() < 1e-9, "{form:?} {w:?}");
            assert!((w.z_to_mm - w.z_from_mm - 25.4).abs() < 1e-9);
        }
        // Windows start at the first full-crest tooth and step 1 in.
        assert!((f.lead_1in[0].z_from_mm - f.full_crest_from_mm).abs() < 1e-12);
        assert!((f.lead_1in[1].z_from_mm - f.lead_1in[0].z_to_mm).abs() < 1e-12);
        assert!(f.cumulative_lead_error_mm.abs() < 1e-9);
        assert!(
            (f.taper_mm_per_m - 62.5).abs() < 1e-6,
            "{form:?} {}",
            f.taper_mm_per_m
        );
        for w in &f.taper_1in {
            assert!((w.value - 62.5).abs() < 1e-6, "{form:?} {w:?}");
        }
        for t in &f.thread_height_mm {
            assert!(
                (t.value - s.thread_height_mm).abs() < 2e-6,
                "{form:?} tooth at {} mm: {}",
                t.z_mm,
                t.value
            );
        }
        // Pitch diameter falls along z at the taper.
        let pd = &f.pitch_diameter_mm;
        assert_eq!(pd.len(), f.thread_height_mm.len());
        let (a, b) = (pd[0], pd[pd.len() - 1]);
        assert!(((a.value - b.value) / (b.z_mm - a.z_mm) * 1e3 - 62.5).abs() < 1e-6);
        // Teeth one pitch apart, the full-crest region behind the counterbore and chamfer.
        assert!((pd[1].z_mm - pd[0].z_mm - s.pitch_mm).abs() < 1e-9);
        let g = BoxGeometry::api(form, PipeSize::Tubing2_7_8);
        assert!(f.full_crest_from_mm > g.counterbore_depth_mm);
        assert!(f.full_crest_from_mm + f.full_crest_length_mm < g.full_crest_end_mm);
        assert!(f.full_crest_length_mm > 2.0 * 25.4);
        assert_eq!(f.ovality_mm, 0.0);
        assert!(f.defects.is_empty());
    }
}

#[test]
fn a_lead_drift_is_the_cumulative_lead_error_spread_over_every_window() {
    let drift = 0.20;
    let f = figures(
        ThreadForm::Api10Rd,
        ThreadErrors::default(),
        ConnectionErrors {
            lead_drift_mm: drift,
            ..Default::default()
        },
    );
    assert!(
        (f.cumulative_lead_error_mm - drift).abs() < 1e-9,
        "{}",
        f.cumulative_lead_error_mm
    );
    // The nominal full-crest length is the true one less the drift; every inch carries its
    // share.
    let per_in = drift * 25.4 / (f.full_crest_length_mm - drift);
    for w in &f.lead_1in {
        assert!((w.value - per_in).abs() < 1e-9, "{w:?} vs {per_in}");
    }
    // A drift moves the teeth, not the cone.
    assert!((f.taper_mm_per_m - 62.5).abs() < 1e-6);
}

#[test]
fn a_one_inch_local_lead_error_moves_only_its_window() {
    for form in [ThreadForm::Api10Rd, ThreadForm::Api8Rd] {
        let clean = figures(form, ThreadErrors::default(), ConnectionErrors::default());
        let w = clean.lead_1in[1];
        let f = figures(
            form,
            ThreadErrors::default(),
            ConnectionErrors {
                local_lead: Some(LocalLead {
                    from_mm: w.z_from_mm,
                    error_mm_per_in: 0.10,
                }),
                ..Default::default()
            },
        );
        assert_eq!(f.lead_1in.len(), clean.lead_1in.len());
        assert!(f.lead_1in[0].value.abs() < 1e-9, "{:?}", f.lead_1in[0]);
        assert!(
            (f.lead_1in[1].value - 0.10).abs() < 1e-9,
            "{:?}",
            f.lead_1in[1]
        );
        for later in &f.lead_1in[2..] {
            assert!(later.value.abs() < 1e-9);
        }
        assert!((f.cumulative_lead_error_mm - 0.10).abs() < 1e-9);
        // The window in error moved 0.10 mm at its far end only.
        assert!((f.lead_1in[1].z_from_mm - w.z_from_mm).abs() < 1e-9);
        assert!((f.lead_1in[1].z_to_mm - w.z_to_mm - 0.10).abs() < 1e-9);
    }
}

#[test]
fn a_taper_error_and_a_taper_change_show_in_their_windows() {
    let f = figures(
        ThreadForm::Api10Rd,
        ThreadErrors {
            taper_error_mm_per_m: 8.0,
            ..Default::default()
        },
        ConnectionErrors::default(),
    );
    assert!((f.taper_mm_per_m - 70.5).abs() < 1e-6);
    for w in &f.taper_1in {
        assert!((w.value - 70.5).abs() < 1e-6, "{w:?}");
    }
    assert!(f.cumulative_lead_error_mm.abs() < 1e-9);
    // A change at the start of the second inch: the first inch keeps the nominal taper.
    let clean = figures(
        ThreadForm::Api10Rd,
        ThreadErrors::default(),
        ConnectionErrors::default(),
    );
    let at = clean.taper_1in[1].z_from_mm;
    let f = figures(
        ThreadForm::Api10Rd,
        ThreadErrors::default(),
        ConnectionErrors {
            taper_change: Some(TaperChange {
                at_mm: at,
                delta_mm_per_m: 5.0,
            }),
            ..Default::default()
        },
    );
    assert!((f.taper_1in[0].value - 62.5).abs() < 1e-6);
    assert!((f.taper_1in[1].value - 67.5).abs() < 1e-6);
    let expect =
        62.5 + 5.0 * (f.full_crest_from_mm + f.full_crest_length_mm - at) / f.full_crest_length_mm;
    assert!((f.taper_mm_per_m - expect).abs() < 1e-6);
}

#[test]
fn a_local_height_error_lowers_only_its_teeth_and_defects_are_listed() {
    let clean = figures(
        ThreadForm::Api10Rd,
        ThreadErrors::default(),
        ConnectionErrors::default(),
    );
    let z = clean.thread_height_mm[8].z_mm;
    let p = ThreadForm::Api10Rd.spec().pitch_mm;
    // Three teeth: from half a pitch before the 9th to half a pitch after the 11th.
    let f = figures(
        ThreadForm::Api10Rd,
        ThreadErrors::default(),
        ConnectionErrors {
            local_height: Some(LocalHeight {
                from_mm: z - 0.5 * p,
                to_mm: z + 2.5 * p,
                delta_mm: -0.15,
            }),
            dents: vec![Dent {
                axial_mm: 40.0,
                azimuth_deg: 100.0,
                depth_mm: 0.1,
                radius_mm: 1.0,
            }],
            torn_crests: vec![TornCrest {
                axial_mm: 30.0,
                azimuth_deg: -45.0,
                depth_mm: 0.3,
                radius_mm: 0.8,
            }],
            ..Default::default()
        },
    );
    let h = ThreadForm::Api10Rd.spec().thread_height_mm;
    for (i, t) in f.thread_height_mm.iter().enumerate() {
        let expect = if (8..=10).contains(&i) { h - 0.15 } else { h };
        // The teeth beside the region see one of their roots raised by the ramp.
        if i == 7 || i == 11 {
            assert!(t.value < h && t.value > h - 0.15, "tooth {i}: {}", t.value);
            continue;
        }
        assert!(
            (t.value - expect).abs() < 2e-6,
            "tooth {i} at {}: {}",
            t.z_mm,
            t.value
        );
    }
    // The pitch line and lead do not move.
    assert!(f.cumulative_lead_error_mm.abs() < 1e-9);
    assert!((f.taper_mm_per_m - 62.5).abs() < 1e-6);
    assert_eq!(f.defects.len(), 2);
    assert_eq!((f.defects[0].z_mm, f.defects[0].depth_mm), (40.0, 0.1));
    assert_eq!(
        (f.defects[1].azimuth_deg, f.defects[1].depth_mm),
        (315.0, -0.3)
    );
}

#[test]
fn the_counterbore_and_the_run_out_show_no_crests() {
    for form in [ThreadForm::Api10Rd, ThreadForm::Api8Rd] {
        let th = box_thread(form, ThreadErrors::default(), ConnectionErrors::default());
        let c = th.connection_wall().expect("box");
        let g = c.geometry;
        let f = connection_figures(&th, 0.0).expect("figures");
        let h = th.thread_height_mm();
        for k in 0..36 {
            let phi = k as f64 * 10f64.to_radians();
            // Counterbore: one plain radius from the face to its depth.
            for i in 0..200 {
                let z = g.counterbore_depth_mm * i as f64 / 200.0;
                let r = th.wall_radius_mm(z, phi);
                assert!(
                    (r - 0.5 * g.counterbore_diameter_mm).abs() < 1e-12,
                    "{form:?} z {z}"
                );
            }
            // Beyond the end of the thread: the plain bore.
            let end = c.thread_end_mm();
            for i in 0..200 {
                let z = end + 1e-6 + (c.length_mm() - end) * i as f64 / 200.0;
                assert!((th.wall_radius_mm(z, phi) - c.bore_radius_mm()).abs() < 1e-12);
            }
            // The full-crest region swings over the whole thread height every pitch.
            let z0 = f.full_crest_from_mm;
            let (mut lo, mut hi) = (f64::MAX, f64::MIN);
            for i in 0..2000 {
                let r = th.wall_radius_mm(z0 + th.pitch_mm() * i as f64 / 2000.0, phi);
                let r = r - th.crest_radius_mm(z0);
                lo = lo.min(r);
                hi = hi.max(r);
            }
            assert!(hi - lo > 0.95 * h, "{form:?}: swing {}", hi - lo);
            // In the run-out the thread loses height tooth by tooth.
            let p = th.pitch_mm();
            let swing = |za: f64| {
                (0..2000)
                    .map(|i| th.wall_radius_mm(za + p * i as f64 / 2000.0, phi))
                    .fold((f64::MAX, f64::MIN), |(a, b), r| (a.min(r), b.max(r)))
            };
            let mut prev = h;
            for t in 0..(g.imperfect_threads as usize) {
                let (a, b) = swing(g.full_crest_end_mm + p * t as f64);
                assert!(b - a < prev + 1e-9, "{form:?} run-out tooth {t}: {}", b - a);
                // The crests are cut flat at the bore.
                assert!((a - c.bore_radius_mm()).abs() < 1e-9);
                prev = b - a;
            }
        }
    }
}

fn dense_first_hit(
    m: &WallMarcher,
    o: &Point3<f64>,
    d: &Vector3<f64>,
    t_max: f64,
    len: f64,
) -> Option<f64> {
    let n = 400_000;
    let mut prev = m.gap_mm(o);
    for i in 1..=n {
        let t = t_max * i as f64 / n as f64;
        let p = o + d * t;
        let g = m.gap_mm(&p);
        if prev < 0.0 && g >= 0.0 {
            // The box is open in front of its face and ends `len` in.
            return (p.z >= 0.0 && p.z <= len).then_some(t);
        }
        prev = g;
    }
    None
}

#[test]
fn the_ray_hit_on_the_whole_box_matches_a_dense_march() {
    let errors = ConnectionErrors {
        lead_drift_mm: 0.2,
        local_lead: Some(LocalLead {
            from_mm: 30.0,
            error_mm_per_in: 0.1,
        }),
        local_height: Some(LocalHeight {
            from_mm: 20.0,
            to_mm: 28.0,
            delta_mm: -0.15,
        }),
        dents: vec![Dent {
            axial_mm: 12.0,
            azimuth_deg: 20.0,
            depth_mm: 0.1,
            radius_mm: 1.0,
        }],
        torn_crests: vec![TornCrest {
            axial_mm: 50.0,
            azimuth_deg: 200.0,
            depth_mm: 0.4,
            radius_mm: 1.0,
        }],
        chatter: Some(Chatter {
            amplitude_mm: 0.002,
            wavelength_mm: 0.5,
            lobes: 11,
        }),
        ovality: Some(Ovality {
            ovality_mm: 0.05,
            major_azimuth_deg: 30.0,
        }),
        ..Default::default()
    };
    for form in [ThreadForm::Api10Rd, ThreadForm::Buttress] {
        let th = box_thread(form, ThreadErrors::default(), errors.clone());
        let m = WallMarcher::new(&th);
        let len = th.connection_wall().expect("box").length_mm();
        let mut worst: f64 = 0.0;
        let mut hits = 0;
        for k in 0..48 {
            let a = k as f64 * 0.41;
            // Along the whole box: counterbore, chamfer, full crests, run-out, plain bore.
            let z = 1.0 + (len - 2.0) * k as f64 / 47.0;
            let o = Point3::new(2.0 * a.cos(), 1.0 * a.sin(), z);
            let axial = -0.9 + 1.8 * ((k * 7) % 48) as f64 / 47.0;
            let d = Vector3::new(a.cos(), a.sin(), axial).normalize();
            let hit = m.first_hit(&o, &d, 200.0);
            let dense = dense_first_hit(&m, &o, &d, 200.0, len);
            match (hit, dense) {
                (Some(h), Some(t)) => {
                    assert!(m.gap_mm(&h.point).abs() < 1e-6);
                    worst = worst.max((h.t_mm - t).abs());
                    hits += 1;
                }
                (None, None) => {}
                (h, t) => panic!("{form:?} ray {k}: marcher {h:?}, dense march {t:?}"),
            }
        }
        assert!(hits > 30, "{form:?}: {hits} hits");
        // The dense march resolves 200 mm / 4e5 = 0.5 um.
        assert!(worst < 1e-3, "{form:?}: worst {worst}");
    }
}

#[test]
fn a_small_scan_capture_reads_back_with_stage_positions_and_carriage_poses() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("scan");
    let opts = SimulateOptions {
        seed: 4,
        pixel_scale: 0.25,
        rotate_deg_per_frame: 5.0,
        scan: Some(ScanRequest {
            range: ScanRange::Travel {
                from_mm: 30.0,
                to_mm: 38.0,
                step_mm: 4.0,
            },
            frames_per_position: 2,
            stage: StageErrors::reference(4),
            ..ScanRequest::full()
        }),
        connection_errors: ConnectionErrors {
            lead_drift_mm: 0.1,
            ..Default::default()
        },
        ..SimulateOptions::new(RIG.into(), out.clone())
    };
    let mut progress = Vec::new();
    let report = simulate::simulate(&opts, |d, n| progress.push((d, n))).expect("scan renders");
    assert_eq!(report.frames, 6);
    assert_eq!(progress.last(), Some(&(6, 6)));
    let layout = report.scan.as_ref().expect("scan layout");
    assert_eq!(layout.positions, 3);
    assert_eq!(layout.travel_mm, [30.0, 38.0]);
    let cap = Capture::open(&out).expect("capture opens");
    assert!(cap.manifest.complete);
    let frames = &cap.manifest.frames;
    assert_eq!(frames.len(), 6);
    let truth = cap
        .read_truth()
        .expect("truth")
        .expect("a simulated capture has truth");
    assert_eq!(truth.frames.len(), 6);
    let th = simulate::build_simulator(&opts).expect("simulator");
    let expect = connection_figures(th.thread(), 0.0).expect("figures");
    let got = truth.connection.as_ref().expect("truth connection");
    // JSON keeps the figures to the last digit or so.
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * (1.0 + a.abs());
    assert!(close(
        got.cumulative_lead_error_mm,
        expect.cumulative_lead_error_mm
    ));
    assert!(close(got.taper_mm_per_m, expect.taper_mm_per_m));
    assert!(close(got.full_crest_from_mm, expect.full_crest_from_mm));
    assert_eq!(got.lead_1in.len(), expect.lead_1in.len());
    for (a, b) in got.lead_1in.iter().zip(&expect.lead_1in) {
        assert!(close(a.value, b.value) && close(a.z_from_mm, b.z_from_mm));
    }
    assert_eq!(got.thread_height_mm.len(), expect.thread_height_mm.len());
    assert!((expect.cumulative_lead_error_mm - 0.1).abs() < 1e-9);
    for (i, (rec, t)) in frames.iter().zip(&truth.frames).enumerate() {
        let stage = rec.stage.expect("stage position");
        assert_eq!(stage.index as usize, i / 2);
        let commanded = 30.0 + 4.0 * (i / 2) as f64;
        assert_eq!(stage.commanded_mm, commanded);
        assert_eq!(
            stage.reported_mm,
            Some(reported_mm(commanded, STAGE_STEP_MM))
        );
        assert_eq!(rec.probe_rotation_deg, Some(5.0 * (i % 2) as f64));
        let c = t.carriage.expect("carriage pose");
        // Step error (10 um 1-sigma) and run-out (20 um) of the reference stage.
        assert!((c.axial_mm - commanded).abs() < 0.06, "{c:?}");
        assert!(c.axial_mm != commanded);
        assert!((c.offset_x_mm.hypot(c.offset_y_mm) - 0.020).abs() < 1e-9);
        let img = cap.read_frame(rec).expect("frame");
        assert_eq!((img.width(), img.height()), (360, 270));
        // Each face's lit section lies on the wall where the true carriage pose (run-out in
        // x and y, wobble about both axes) put the probe.
        assert_eq!(t.sections.len(), 4);
        assert!(t.sections.iter().all(|s| s.points_mm.len() > 100));
        let pose = probe_pose(&th, &c, 0.0, 5.0 * (i % 2) as f64);
        assert!(pose.offset_y_mm != 0.0 && pose.tilt_x_deg != 0.0);
        let pipe = pose.pipe_from_probe();
        let m = WallMarcher::new(th.thread());
        for s in &t.sections {
            for p in s.points_mm.iter().step_by(50) {
                let q = pipe * Point3::new(p[0], p[1], p[2]);
                assert!(
                    m.gap_mm(&q).abs() < 1e-5,
                    "frame {i} face {}: {q:?}",
                    s.face
                );
            }
        }
    }
    // Frames at one position share the carriage pose.
    assert_eq!(truth.frames[0].carriage, truth.frames[1].carriage);
}

#[test]
fn a_full_scan_plan_covers_the_box_with_one_tooth_of_overlap() {
    let opts = SimulateOptions {
        pixel_scale: 0.25,
        scan: Some(ScanRequest::full()),
        ..SimulateOptions::new(RIG.into(), "unused".into())
    };
    let sim = simulate::build_simulator(&opts).expect("simulator");
    let plan = threadgauge::sim::scan::plan(&sim, &Default::default()).expect("plan");
    let p = ThreadForm::Api10Rd.spec().pitch_mm;
    // One whole tooth in common: two pitches of overlapping view.
    assert!((plan.overlap_mm - 2.0 * p).abs() < 0.011, "{plan:?}");
    assert!(
        plan.face_view_mm > 10.0 && plan.face_view_mm < 12.0,
        "{plan:?}"
    );
    let c = sim.thread().connection_wall().expect("box");
    let first = plan.positions_mm[0] + plan.view_mm[0];
    let last = plan.positions_mm[plan.positions_mm.len() - 1] + plan.view_mm[1];
    assert!(first <= 0.0 && last >= c.thread_end_mm(), "{first} {last}");
}

fn threadgauge(args: &[&str]) -> std::process::Output {
    assert!(Path::new(RIG).exists(), "reference rig {RIG} missing");
    Command::new(env!("CARGO_BIN_EXE_threadgauge"))
        .args(args)
        .output()
        .expect("run threadgauge")
}

#[test]
fn bad_scan_flags_are_refused_with_what_was_expected() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("cap");
    let out = out.to_str().expect("utf-8");
    let o = threadgauge(&["simulate", "--rig", RIG, "--scan", "0:10", "--out", out]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("FROM:TO:STEP"));
    let o = threadgauge(&[
        "simulate",
        "--rig",
        RIG,
        "--lead-drift-mm",
        "0.2",
        "--out",
        out,
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("need --scan"));
    assert!(
        !Path::new(out).exists(),
        "a refused run leaves nothing behind"
    );
    let o = threadgauge(&["simulate", "--rig", RIG, "--scan", "0:10:0", "--out", out]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("step"));
    let o = threadgauge(&[
        "simulate",
        "--rig",
        RIG,
        "--scan",
        "10:12:1",
        "--backlash-um",
        "-5",
        "--out",
        out,
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("backlash") && err.contains("expected 0 to"),
        "{err}"
    );
    assert!(
        !Path::new(out).exists(),
        "a refused scan leaves nothing behind"
    );
}
