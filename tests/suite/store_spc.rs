//! SPC: I-MR statistics on a hand-computed series, Western Electric rules, the chart's content.

use crate::store_support;

use std::time::Duration;
use store_support::record;
use threadgauge::app::inspect;
use threadgauge::store::spc::{imr, western_electric, SeriesQuery};
use threadgauge::store::Store;

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-9
}

#[test]
fn imr_limits_and_capability_match_a_hand_computation() {
    // x = 10 12 11 13 12: mean 11.6; MR = 2 1 2 1, MR-bar 1.5.
    let s = imr(&[10.0, 12.0, 11.0, 13.0, 12.0], Some(8.0), Some(16.0)).expect("stats");
    assert!(close(s.mean, 11.6));
    assert_eq!(s.moving_ranges, vec![2.0, 1.0, 2.0, 1.0]);
    assert!(close(s.mr_bar, 1.5));
    assert!(close(s.ucl_x, 11.6 + 2.66 * 1.5)); // 15.59
    assert!(close(s.lcl_x, 11.6 - 2.66 * 1.5)); // 7.61
    assert!(close(s.ucl_mr, 3.267 * 1.5)); // 4.9005
    let sigma = 1.5 / 1.128;
    assert!(close(s.sigma, sigma));
    assert!(close(s.cp.expect("cp"), 8.0 / (6.0 * sigma))); // 1.0027
    assert!(close(s.cpk.expect("cpk"), 3.6 / (3.0 * sigma))); // 0.9024
    assert!(s.flags.is_empty());
    // One limit: Cpk only.
    let s = imr(&[10.0, 12.0, 11.0, 13.0, 12.0], None, Some(16.0)).expect("stats");
    assert!(s.cp.is_none());
    assert!(close(s.cpk.expect("cpk"), 4.4 / (3.0 * sigma)));
    assert!(imr(&[1.0], None, None).is_none());
}

#[test]
fn western_electric_rules_flag_the_point_that_completes_the_pattern() {
    // Rule 1: mean 0, sigma 1; the point at 3.5.
    let f = western_electric(&[0.0, 0.5, -0.5, 3.5], 0.0, 1.0);
    assert_eq!(
        f.iter().map(|r| (r.index, r.rule)).collect::<Vec<_>>(),
        vec![(3, 1)]
    );
    // Rule 2: two of three beyond 2 sigma on the same side.
    let f = western_electric(&[0.0, 2.5, 0.3, 2.2], 0.0, 1.0);
    assert_eq!(
        f.iter().map(|r| (r.index, r.rule)).collect::<Vec<_>>(),
        vec![(3, 2)]
    );
    // Not on opposite sides.
    assert!(western_electric(&[0.0, 2.5, 0.3, -2.2], 0.0, 1.0).is_empty());
    // Rule 3: four of five beyond 1 sigma on one side.
    let f = western_electric(&[1.5, 1.2, 0.2, 1.4, 1.1], 0.0, 1.0);
    assert_eq!(
        f.iter().map(|r| (r.index, r.rule)).collect::<Vec<_>>(),
        vec![(4, 3)]
    );
    // Rule 4: eight in a row above the centre (small, so no other rule).
    let v = [0.2, 0.4, 0.1, 0.3, 0.5, 0.2, 0.6, 0.3, 0.1];
    let f = western_electric(&v, 0.0, 1.0);
    assert_eq!(
        f.iter().map(|r| (r.index, r.rule)).collect::<Vec<_>>(),
        vec![(7, 4), (8, 4)]
    );
}

#[test]
fn the_chart_and_csv_carry_the_limits_and_the_points() {
    let dir = tempfile::tempdir().expect("tempdir");
    let db = dir.path().join("tg.db");
    let tapers = [62.0, 63.5, 62.8, 64.0, 63.1, 62.6];
    {
        let mut s = Store::open(&db, Duration::from_secs(1)).expect("open");
        for (i, t) in tapers.iter().enumerate() {
            let rec = record(
                &format!("J-{i}"),
                &format!("2026-12-18T08:0{i}:00.000Z"),
                *t,
            );
            s.insert_inspection(&rec).expect("insert");
        }
    }
    let svg = dir.path().join("taper.svg");
    let csv = dir.path().join("taper.csv");
    let q = SeriesQuery {
        element: "taper".into(),
        rig: Some("rig-a".into()),
        since: None,
        last: None,
    };
    let r = inspect::spc(&db, &q, &svg, Some(&csv)).expect("spc");
    assert_eq!(r.points.len(), 6);
    let expected = imr(&tapers, Some(62.5 - 5.2), Some(62.5 + 10.4)).expect("stats");
    assert_eq!(r.stats, expected);
    let text = std::fs::read_to_string(&svg).expect("svg");
    assert!(text.starts_with("<svg"), "{}", &text[..80.min(text.len())]);
    for label in [
        format!("UCL {:.5}", expected.ucl_x),
        format!("LCL {:.5}", expected.lcl_x),
        format!("CL {:.5}", expected.mean),
        format!("USL {:.5}", 62.5 + 10.4),
        format!("LSL {:.5}", 62.5 - 5.2),
        format!("UCL_MR {:.5}", expected.ucl_mr),
    ] {
        assert!(text.contains(&label), "SVG lacks {label}");
    }
    assert!(text.contains("<polyline") || text.contains("<path") || text.contains("<line"));
    let c = std::fs::read_to_string(&csv).expect("csv");
    let lines: Vec<&str> = c.lines().collect();
    assert_eq!(
        lines[0],
        "time,inspection,joint,operator,rig,calibration_id,element,value,nominal,lower,upper"
    );
    assert_eq!(lines.len(), 7);
    assert!(
        lines[4].contains(",J-3,Ana,rig-a,") && lines[4].contains(",taper,64,62.5,57.3,72.9"),
        "{}",
        lines[4]
    );
    // --last N takes the newest N.
    let q = SeriesQuery { last: Some(3), ..q };
    let r = inspect::spc(&db, &q, &svg, None).expect("spc");
    assert_eq!(
        r.points.iter().map(|p| p.value).collect::<Vec<_>>(),
        vec![64.0, 63.1, 62.6]
    );
    // Too few points: a clear error.
    let q = SeriesQuery {
        element: "thread_height".into(),
        rig: None,
        since: None,
        last: None,
    };
    let e = inspect::spc(&db, &q, &svg, None).expect_err("no points");
    assert!(e.to_string().contains("at least 2"), "{e}");
}
