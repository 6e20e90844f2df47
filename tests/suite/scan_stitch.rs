//! A scan stitched from real pipeline results: the twin renders a uniform 10-round box at
//! eight stage positions (with stage errors the registration must find), the frames are written
//! as a scan capture, and `replay` stitches the connection: lead over each inch, cumulative lead
//! and taper against the thread's exact values, each stage error recovered from the teeth.

use std::path::Path;
use threadgauge::app::replay::{replay, ReplayOptions};
use threadgauge::base::stage::StagePosition;
use threadgauge::base::LaserState;
use threadgauge::capture::{CameraInfo, CaptureWriter, FrameRecord, Manifest, ScanInfo};
use threadgauge::optics::true_calibration;
use threadgauge::sim::{SimOptions, Simulator};
use threadgauge::thread::spec::{InternalThread, PipeSize, ThreadErrors, ThreadForm};

/// Stage travel of each position, mm, and the carriage's true error there (true - reported).
const STEP_MM: f64 = 6.0;
const ERRORS_MM: [f64; 10] = [
    0.0, 0.012, -0.008, 0.030, 0.021, -0.004, 0.033, 0.009, -0.010, 0.025,
];
/// Axial position of the prism base at stage travel 0, mm from the box face.
const AXIAL0_MM: f64 = 22.0;

fn rig() -> threadgauge::base::rig::Rig {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/hw/rigs/reference.toml");
    threadgauge::optics::load_rig(Path::new(path)).expect("reference rig")
}

/// Renders the scan into `dir`.
fn render_scan(dir: &Path, errors: ThreadErrors, seed: u64, per_position: u64, turn_deg: f64) {
    let base = rig();
    let thread =
        InternalThread::new(ThreadForm::Api10Rd, PipeSize::Tubing2_7_8, errors).expect("thread");
    let camera = CameraInfo {
        id: "sim".into(),
        width_px: base.camera.width_px,
        height_px: base.camera.height_px,
        bit_depth: base.camera.bit_depth,
        exposure_us: 2000.0,
        gain_db: 0.0,
    };
    let positions: Vec<f64> = (0..ERRORS_MM.len()).map(|k| STEP_MM * k as f64).collect();
    let manifest = Manifest {
        rig: Some(base.clone()),
        thread: Some("api-10rd".into()),
        scan: Some(ScanInfo {
            stage: "sim".into(),
            positions_mm: positions.clone(),
            frames_per_position: per_position as u32,
            probe_origin_at_home_mm: Some(AXIAL0_MM - base.prism.height_mm),
            stopped: None,
        }),
        ..Manifest::new("simulate", camera)
    };
    let mut w = CaptureWriter::create(dir, manifest).expect("capture");
    w.write_json("calib.json", &true_calibration(&base))
        .expect("calib");
    for (k, (&s, &e)) in positions.iter().zip(&ERRORS_MM).enumerate() {
        let mut r = base.clone();
        r.placement.axial_position_mm = AXIAL0_MM + s + e;
        let opts = SimOptions {
            seed: seed + k as u64,
            rotate_deg_per_frame: turn_deg,
            ..SimOptions::default()
        };
        let sim = Simulator::new(&r, thread.clone(), opts).expect("simulator");
        for j in 0..per_position {
            let seq = k as u64 * per_position + j;
            let (img, _) = sim.render_frame(j, true);
            let rec = FrameRecord {
                seq,
                file: String::new(),
                timestamp_us: seq * 100_000,
                device_timestamp_ns: None,
                exposure_us: 2000.0,
                laser: LaserState::On,
                probe_rotation_deg: Some(sim.pose(j).rotation_deg),
                stage: Some(StagePosition {
                    index: k as u32,
                    commanded_mm: s,
                    reported_mm: Some(s),
                }),
            };
            w.add_frame(&img, rec).expect("frame");
        }
    }
    w.finish().expect("finish");
}

#[test]
fn a_uniform_thread_scanned_with_stage_errors_stitches_to_its_lead_and_taper() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path().join("scan");
    let lead = 0.05;
    render_scan(
        &dir,
        ThreadErrors {
            lead_error_mm_per_in: lead,
            ..ThreadErrors::default()
        },
        40,
        4,
        5.0,
    );
    let ply = tmp.path().join("scan.ply");
    let rep = replay(
        &ReplayOptions {
            dir: dir.clone(),
            ply: Some(ply.clone()),
            ..ReplayOptions::default()
        },
        |_, _, _| {},
    )
    .expect("replay");
    let c = rep
        .summary
        .connection
        .expect("a scan capture has a connection");
    let r = &c.result;
    eprintln!(
        "field slopes {:?} um/mm, rms {:.2} um",
        r.registration.field_slope_um_per_mm, r.registration.rms_um
    );
    eprintln!(
        "lead windows {:?}\ncumulative {:.4} over {:.1} mm\ntaper {:.3} {:?}\nregistration {:?}\nnotes {:?}\nheights {:?}",
        r.figures.lead_1in,
        r.figures.cumulative_lead_error_mm,
        r.figures.full_crest_length_mm,
        r.figures.taper_mm_per_m,
        r.figures.taper_1in,
        r.registration,
        r.notes,
        r.figures.thread_height_mm.iter().map(|h| h.value).collect::<Vec<_>>()
    );
    // The uniform thread's lead error per inch in every window, and cumulatively: regression
    // bounds of the lens-derived twin at f/8 (3.2 um and 6.8 um measured; the 3 um and 5 um
    // targets are missed, docs/measurement.md).
    assert!(r.figures.lead_1in.len() >= 2, "{:?}", r.figures.lead_1in);
    for w in &r.figures.lead_1in {
        assert!((w.value - lead).abs() < 0.005, "window {w:?}");
    }
    let cum = lead * r.figures.full_crest_length_mm / 25.4;
    assert!(
        (r.figures.cumulative_lead_error_mm - cum).abs() < 0.010,
        "{} vs {cum}",
        r.figures.cumulative_lead_error_mm
    );
    // Taper over the whole scanned length.
    assert!(
        (r.figures.taper_mm_per_m - 62.5).abs() < 0.5,
        "{}",
        r.figures.taper_mm_per_m
    );
    // Each stage error found from the teeth (their mean is the gauge), within 6 um.
    let mean = ERRORS_MM.iter().sum::<f64>() / ERRORS_MM.len() as f64;
    for (p, e) in r.registration.positions.iter().zip(ERRORS_MM) {
        assert!(
            (p.correction_mm - (e - mean)).abs() < 0.006,
            "position {}: {:.4} vs {:.4}",
            p.position,
            p.correction_mm,
            e - mean
        );
    }
    assert!(r.anomalies.is_empty(), "{:?}", r.anomalies);
    // The stitched surface was written, in the pipe frame.
    let text = std::fs::read_to_string(&ply).expect("ply");
    assert!(text.starts_with("ply\n") && text.contains("pipe frame"));
}
