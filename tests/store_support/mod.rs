//! Records for the store tests.
#![allow(dead_code)]

use threadgauge::store::{ElementRecord, InspectionRecord, JointRecord, Verdict};

/// An inspection record of joint `pipe` with a summary `taper` value and one lead window.
pub fn record(pipe: &str, started_at: &str, taper: f64) -> InspectionRecord {
    InspectionRecord {
        uuid: uuid::Uuid::new_v4().to_string(),
        supersedes: None,
        correction_reason: None,
        joint: JointRecord {
            pipe_number: pipe.into(),
            heat_lot: Some("H123".into()),
            grade: Some("L80".into()),
            ..Default::default()
        },
        end: "box".into(),
        side: Some("field".into()),
        thread_form: "api-8rd".into(),
        spec_edition: "API 5B".into(),
        tolerance_hash: "ab".repeat(32),
        rig: "rig-a".into(),
        calibration_id: "cd".repeat(32),
        verification_id: None,
        operator: "Ana".into(),
        software_version: "test".into(),
        started_at: started_at.into(),
        finished_at: started_at.into(),
        verdict: if (taper - 62.5).abs() <= 5.2 {
            Verdict::Pass
        } else {
            Verdict::Fail
        },
        capture_dir: "/captures/x".into(),
        manifest_sha256: "ef".repeat(32),
        override_reason: None,
        admission_note: None,
        elements: vec![
            ElementRecord {
                element: "taper".into(),
                position: None,
                section: None,
                z_from_mm: None,
                z_to_mm: None,
                value: taper,
                nominal: Some(62.5),
                lower: Some(62.5 - 5.2),
                upper: Some(62.5 + 10.4),
                uncertainty: Some(0.3),
                margin_low: Some(taper - (62.5 - 5.2)),
                margin_high: Some(62.5 + 10.4 - taper),
                pass: Some(true),
            },
            ElementRecord {
                element: "lead_1in".into(),
                position: None,
                section: None,
                z_from_mm: Some(3.0),
                z_to_mm: Some(28.4),
                value: 0.012,
                nominal: Some(0.0),
                lower: Some(-0.076),
                upper: Some(0.076),
                uncertainty: Some(0.004),
                margin_low: Some(0.088),
                margin_high: Some(0.064),
                pass: Some(true),
            },
        ],
        summary_json: None,
    }
}

/// The name of the reference rig (hw/rigs/reference.toml).
pub fn reference_rig_name() -> String {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/hw/rigs/reference.toml");
    toml::from_str::<toml::Value>(&std::fs::read_to_string(path).expect("rig")).expect("toml")
        ["name"]
        .as_str()
        .expect("name")
        .to_string()
}

/// Registers each of `calibs` (calib.json files) for `rig` in the store `db`, valid 30 days,
/// and a passing verification of the rig on ring RING-88, through the real binary; panics with
/// its stderr where one is refused.
pub fn register_rig(db: &std::path::Path, rig: &str, calibs: &[&std::path::Path]) {
    let s = |p: &std::path::Path| p.to_str().expect("utf-8 path").to_string();
    let run = |args: &[&str]| {
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_threadgauge"))
            .args(args)
            .env_remove("THREADGAUGE_DB")
            .env_remove("THREADGAUGE_CONFIG")
            .output()
            .expect("run threadgauge");
        assert!(
            o.status.success(),
            "{args:?} failed: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    };
    let db = s(db);
    for calib in calibs {
        run(&[
            "calibrations",
            "add",
            &s(calib),
            "--db",
            &db,
            "--rig",
            rig,
            "--valid-days",
            "30",
            "--approved-by",
            "Eng Kim",
        ]);
    }
    run(&[
        "verifications",
        "add",
        "--db",
        &db,
        "--rig",
        rig,
        "--standard",
        "RING-88",
        "--certificate",
        "CERT-2026-1",
        "--result",
        "pass",
    ]);
}
