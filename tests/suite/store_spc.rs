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

/// A parsed `.dfq`: the header keys by (key, index) and the value sets in file order.
pub struct Dfq {
    /// K0100 and the part and characteristic keys.
    pub header: std::collections::BTreeMap<(String, u32), String>,
    /// One map per value set: (key, index) -> value.
    pub sets: Vec<std::collections::BTreeMap<(String, u32), String>>,
}

/// Parses a `.dfq` in the keyed notation, checking CR LF line ends and `Kxxxx[/i] value`.
pub fn parse_dfq(bytes: &[u8]) -> Dfq {
    let text = std::str::from_utf8(bytes).expect("utf-8");
    assert!(text.ends_with("\r\n"), "the last line ends with CR LF");
    let body = &text[..text.len() - 2];
    let mut header = std::collections::BTreeMap::new();
    let mut sets: Vec<std::collections::BTreeMap<(String, u32), String>> = Vec::new();
    let mut set = std::collections::BTreeMap::new();
    let mut common_seen = false;
    for line in body.split("\r\n") {
        assert!(
            !line.contains('\n') && !line.contains('\r'),
            "bare LF or CR in {line:?}"
        );
        let (key, value) = line.split_once(' ').expect("key and value");
        let (k, i) = match key.split_once('/') {
            Some((k, i)) => (k.to_string(), i.parse::<u32>().expect("index")),
            None => (key.to_string(), 0),
        };
        assert!(
            k.len() == 5 && k.starts_with('K') && k[1..].chars().all(|c| c.is_ascii_digit()),
            "{line:?}"
        );
        if k.starts_with("K00") && k != "K0100" {
            if k == "K0001" && common_seen {
                sets.push(std::mem::take(&mut set));
                common_seen = false;
            }
            if i == 0 {
                common_seen = true;
            }
            assert!(
                set.insert((k, i), value.to_string()).is_none(),
                "{line:?} twice in a set"
            );
        } else {
            assert!(
                sets.is_empty() && set.is_empty(),
                "header key {line:?} among the values"
            );
            header.insert((k, i), value.to_string());
        }
    }
    if !set.is_empty() {
        sets.push(set);
    }
    Dfq { header, sets }
}

fn key(k: &str, i: u32) -> (String, u32) {
    (k.to_string(), i)
}

#[test]
fn the_qdas_file_carries_the_characteristics_and_one_value_set_per_current_inspection() {
    use threadgauge::store::{ElementRecord, Filter};
    let dir = tempfile::tempdir().expect("tempdir");
    let db = dir.path().join("tg.db");
    let pd = |v: f64| ElementRecord {
        element: "pitch_diameter".into(),
        position: None,
        section: None,
        z_from_mm: None,
        z_to_mm: None,
        value: v,
        nominal: Some(88.05),
        lower: Some(88.0),
        upper: Some(88.1),
        uncertainty: Some(0.002),
        margin_low: None,
        margin_high: None,
        pass: Some(true),
    };
    let r0 = record("J-0", "2026-12-18T08:00:00.000Z", 62.0);
    let r1 = record("J-1", "2026-12-18T08:01:00.000Z", 63.5);
    let mut r2 = record("J-2", "2026-12-18T08:02:30.000Z", 64.0);
    r2.operator = "Bo Ørsted".into();
    r2.rig = "rig-b".into();
    r2.calibration_id = "0123456789abcdef".repeat(4);
    r2.joint.heat_lot = None;
    r2.elements.push(pd(88.0612));
    // J-3 has no taper: its value set carries the pitch diameter only.
    let mut r3 = record("J-3", "2026-12-18T08:03:00.000Z", 62.9);
    r3.elements.retain(|e| e.element != "taper");
    r3.elements.push(pd(88.0487));
    {
        let mut s = Store::open(&db, Duration::from_secs(1)).expect("open");
        // Inserted out of time order: the file is in time order.
        for r in [&r3, &r1, &r0, &r2] {
            s.insert_inspection(r).expect("insert");
        }
    }
    let corrected = inspect::supersede(&db, &r1.uuid, "wrong joint number", |r| {
        r.joint.pipe_number = "J-1B".into()
    })
    .expect("supersede");
    // Even given the superseded record, the file leaves it out.
    let all = inspect::list(
        &db,
        &Filter {
            include_superseded: true,
            ..Default::default()
        },
    )
    .expect("list");
    assert_eq!(all.len(), 5);
    let out = dir.path().join("all.dfq");
    let n = inspect::export_dfq(&all, None, &out, false).expect("export");
    assert_eq!(n, 4);
    let bytes = std::fs::read(&out).expect("read");
    let f = parse_dfq(&bytes);
    let h = &f.header;
    // Two characteristics of part 1 (api-8rd): taper (1) and pitch_diameter (2).
    assert_eq!(h[&key("K0100", 0)], "2");
    assert_eq!(h[&key("K1001", 1)], "api-8rd");
    assert_eq!(h[&key("K1002", 1)], "api-8rd (API 5B)");
    assert_eq!(h[&key("K2001", 1)], "taper");
    assert_eq!(h[&key("K2002", 1)], "taper");
    assert_eq!(h[&key("K2142", 1)], "mm/m");
    assert_eq!(h[&key("K2022", 1)], "3");
    let num = |k: &str, i: u32| h[&key(k, i)].parse::<f64>().expect("number");
    assert_eq!(num("K2101", 1), 62.5);
    assert_eq!(num("K2110", 1), 62.5 - 5.2);
    assert_eq!(num("K2111", 1), 62.5 + 10.4);
    assert_eq!(h[&key("K2001", 2)], "pitch_diameter");
    assert_eq!(h[&key("K2142", 2)], "mm");
    assert_eq!(h[&key("K2022", 2)], "4");
    assert_eq!(
        (num("K2101", 2), num("K2110", 2), num("K2111", 2)),
        (88.05, 88.0, 88.1)
    );
    // lead_1in of the records is a window, not a summary: no characteristic.
    assert!(!h.values().any(|v| v == "lead_1in"));
    // One value set per current inspection, oldest first; the superseded J-1 absent.
    assert_eq!(f.sets.len(), 4);
    let joints: Vec<&str> = f
        .sets
        .iter()
        .map(|s| s[&key("K0014", 0)].as_str())
        .collect();
    assert_eq!(joints, ["J-0", "J-1B", "J-2", "J-3"]);
    assert!(!f.sets.iter().any(|s| s[&key("K0009", 0)] == r1.uuid));
    let uuids: Vec<&str> = f
        .sets
        .iter()
        .map(|s| s[&key("K0009", 0)].as_str())
        .collect();
    assert_eq!(
        uuids,
        [r0.uuid.as_str(), &corrected.uuid, &r2.uuid, &r3.uuid]
    );
    let s0 = &f.sets[0];
    assert_eq!(s0[&key("K0001", 1)].parse::<f64>().expect("value"), 62.0);
    assert_eq!(s0[&key("K0002", 1)], "0");
    assert!(
        !s0.contains_key(&key("K0001", 2)),
        "J-0 has no pitch diameter"
    );
    assert_eq!(s0[&key("K0004", 0)], "18.12.2026/08:00:00");
    assert_eq!(s0[&key("K0006", 0)], "H123");
    assert_eq!(s0[&key("K0054", 0)], "Ana");
    assert_eq!(s0[&key("K0055", 0)], "rig-a");
    assert_eq!(s0[&key("K0056", 0)], "cd".repeat(15));
    let s2 = &f.sets[2];
    assert_eq!(s2[&key("K0001", 1)].parse::<f64>().expect("value"), 64.0);
    assert_eq!(s2[&key("K0001", 2)].parse::<f64>().expect("value"), 88.0612);
    assert_eq!(s2[&key("K0004", 0)], "18.12.2026/08:02:30");
    assert_eq!(s2[&key("K0054", 0)], "Bo Ørsted");
    assert_eq!(s2[&key("K0055", 0)], "rig-b");
    assert_eq!(s2[&key("K0056", 0)], r2.calibration_id[..30]);
    assert!(!s2.contains_key(&key("K0006", 0)), "no heat recorded");
    let s3 = &f.sets[3];
    assert!(
        !s3.contains_key(&key("K0001", 1)),
        "J-3 has no taper: not written as 0"
    );
    assert!(!s3.contains_key(&key("K0002", 1)));
    assert_eq!(s3[&key("K0001", 2)].parse::<f64>().expect("value"), 88.0487);
    // An existing file is kept without force, replaced with it.
    let before = std::fs::read(&out).expect("read");
    let one = &all[..1];
    let e = inspect::export_dfq(one, None, &out, false).expect_err("exists");
    assert!(
        e.to_string().contains("--dfq") && e.to_string().contains("exists"),
        "{e}"
    );
    assert_eq!(std::fs::read(&out).expect("read"), before);
    assert_eq!(
        inspect::export_dfq(one, None, &out, true).expect("force"),
        1
    );
    assert_eq!(parse_dfq(&std::fs::read(&out).expect("read")).sets.len(), 1);
    // Nothing to export: an error naming the flag, no file.
    let none = dir.path().join("none.dfq");
    let e = inspect::export_dfq(&[], None, &none, false).expect_err("empty");
    assert!(e.to_string().starts_with("--dfq"), "{e}");
    assert!(!none.exists());
    // spc --dfq: the one charted element over the chart's inspections.
    let q = SeriesQuery {
        element: "pitch_diameter".into(),
        rig: None,
        since: None,
        last: None,
    };
    let sp = dir.path().join("pd.dfq");
    assert_eq!(inspect::spc_dfq(&db, &q, &sp, false).expect("spc dfq"), 2);
    let f = parse_dfq(&std::fs::read(&sp).expect("read"));
    assert_eq!(f.header[&key("K0100", 0)], "1");
    assert_eq!(f.header[&key("K2001", 1)], "pitch_diameter");
    let v: Vec<f64> = f
        .sets
        .iter()
        .map(|s| s[&key("K0001", 1)].parse().expect("value"))
        .collect();
    assert_eq!(v, [88.0612, 88.0487]);
    let q = SeriesQuery {
        element: "roundness".into(),
        ..q
    };
    let e = inspect::spc_dfq(&db, &q, &sp, true).expect_err("unknown element");
    assert!(e.to_string().starts_with("--element roundness"), "{e}");
}
