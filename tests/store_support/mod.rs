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
