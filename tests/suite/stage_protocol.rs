//! The protocol-2 axis messages against the test vectors of hw/PROTOCOL.md §11.6, read from the
//! document itself (computed by hw/testvectors.py from the document, not by this crate).

use threadgauge::driver::laser::protocol::{
    axis_flags, caps, AxisConfig, AxisEvent, AxisFault, AxisMode, AxisReport, Frame, FrameDecoder,
    HelloInfo, Request, StatusCode, RESPONSE_FLAG, TYPE_AXIS_EVENT,
};

const PROTOCOL_MD: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/hw/PROTOCOL.md");

fn vectors() -> Vec<(String, Vec<u8>)> {
    let text = std::fs::read_to_string(PROTOCOL_MD)
        .unwrap_or_else(|e| panic!("cannot read {PROTOCOL_MD}: {e}"));
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::new();
    for (i, l) in lines.iter().enumerate() {
        if l.starts_with('A') && l.chars().nth(1).is_some_and(|c| c.is_ascii_digit()) {
            let hex = lines.get(i + 1).expect("a bytes line after each vector");
            let bytes = hex
                .split_whitespace()
                .map(|h| u8::from_str_radix(h, 16).expect("hex byte"))
                .collect();
            out.push((l.split_whitespace().next().unwrap().to_string(), bytes));
        }
    }
    assert_eq!(out.len(), 16, "{PROTOCOL_MD} §11.6 should hold A1..A16");
    out
}

fn vector(name: &str) -> Vec<u8> {
    vectors()
        .into_iter()
        .find(|(l, _)| l == name)
        .unwrap_or_else(|| panic!("vector {name} missing"))
        .1
}

fn decode_one(bytes: &[u8]) -> Frame {
    let got = FrameDecoder::new().feed(bytes);
    assert_eq!(got.len(), 1, "{bytes:02X?}: {got:?}");
    got.into_iter().next().unwrap().expect("vector decodes")
}

#[test]
fn axis_requests_encode_to_the_document_bytes() {
    let cases = [
        ("A1", Request::AxisStatus, 9),
        ("A2", Request::AxisHome, 10),
        (
            "A3",
            Request::AxisMove {
                target_steps: 12800,
            },
            11,
        ),
        ("A4", Request::AxisMove { target_steps: -5 }, 12),
        ("A5", Request::AxisStop, 13),
        ("A6", Request::AxisConfig(AxisConfig::reference()), 14),
        ("A7", Request::AxisConfigGet, 15),
    ];
    for (name, req, seq) in cases {
        let wire = vector(name);
        assert_eq!(req.to_frame(seq).encode(), wire, "{name}: {req:?}");
        let f = decode_one(&wire);
        assert_eq!(f.seq, seq, "{name}");
        assert_eq!(Request::from_frame(&f), Ok(req), "{name}");
    }
}

#[test]
fn hello_of_protocol_2_reports_the_axis() {
    let f = decode_one(&vector("A8"));
    assert_eq!((f.seq, f.kind), (1, 0x01 | RESPONSE_FLAG));
    let h = HelloInfo::from_data(&f.data).unwrap();
    assert_eq!(h.protocol, 2);
    assert_ne!(h.caps & caps::AXIS, 0);
    assert_ne!(h.caps & caps::ENCODER, 0);
    assert_eq!(
        h.caps & caps::ALL,
        caps::ALL,
        "the protocol-1 capabilities stay"
    );
    assert_eq!(Frame::new(1, 0x81, h.to_data()).encode(), vector("A8"));
}

#[test]
fn axis_status_responses_match_the_document() {
    let moving = AxisReport {
        mode: AxisMode::Moving,
        flags: axis_flags::HOMED,
        fault: AxisFault::None,
        position_steps: 6400,
        target_steps: 12800,
        encoder_steps: 6398,
    };
    let f = decode_one(&vector("A9"));
    assert_eq!((f.seq, f.kind), (9, 0x88));
    assert_eq!(AxisReport::from_data(&f.data).unwrap(), moving);
    assert_eq!(Frame::new(9, 0x88, moving.to_data()).encode(), vector("A9"));
    let limit = AxisReport::from_data(&decode_one(&vector("A10")).data).unwrap();
    assert_eq!(limit.mode, AxisMode::NotHomed);
    assert_eq!(limit.fault, AxisFault::LimitHigh);
    assert!(!limit.homed());
    assert_eq!(limit.flags, axis_flags::LIMIT_HIGH);
    assert_eq!(Frame::new(9, 0x88, limit.to_data()).encode(), vector("A10"));
}

#[test]
fn move_home_and_config_responses_match_the_document() {
    let ok = decode_one(&vector("A11"));
    assert_eq!(StatusCode::from_code(ok.data[0]), StatusCode::Ok);
    assert_eq!(i32::from_le_bytes(ok.data[1..5].try_into().unwrap()), 12800);
    for (name, kind, status) in [
        ("A12", 0x8A, StatusCode::SoftLimit),
        ("A13", 0x8A, StatusCode::NotHomed),
        ("A14", 0x89, StatusCode::InterlockOpen),
    ] {
        let f = decode_one(&vector(name));
        assert_eq!(f.kind, kind, "{name}");
        assert_eq!(f.data.len(), 1, "{name}: error responses carry STATUS only");
        assert_eq!(StatusCode::from_code(f.data[0]), status, "{name}");
        assert_eq!(
            Frame::new(f.seq, kind, vec![status.code()]).encode(),
            vector(name)
        );
    }
    let f = decode_one(&vector("A15"));
    assert_eq!(
        AxisConfig::from_response(&f.data).unwrap(),
        AxisConfig::reference()
    );
    assert_eq!(
        Frame::new(14, 0x8C, AxisConfig::reference().to_response()).encode(),
        vector("A15")
    );
    assert!((AxisConfig::reference().mm_per_step() - 0.003_125).abs() < 1e-15);
}

#[test]
fn axis_event_matches_the_document() {
    let f = decode_one(&vector("A16"));
    assert_eq!((f.seq, f.kind), (0, TYPE_AXIS_EVENT));
    let ev = AxisEvent::from_data(&f.data).unwrap();
    assert_eq!(
        ev,
        AxisEvent {
            fault: AxisFault::Watchdog,
            position_steps: 20480
        }
    );
    assert_eq!(
        Frame::new(0, TYPE_AXIS_EVENT, ev.to_data()).encode(),
        vector("A16")
    );
}

#[test]
fn wrong_lengths_and_bad_configs_are_refused() {
    assert_eq!(
        Request::from_frame(&Frame::new(3, 0x0A, vec![1, 2, 3])),
        Err(StatusCode::BadLength)
    );
    assert_eq!(
        Request::from_frame(&Frame::new(3, 0x0C, vec![0; 20])),
        Err(StatusCode::BadLength)
    );
    let mut c = AxisConfig::reference();
    assert!(c.check(40_000).is_ok());
    c.soft_min_steps = c.soft_max_steps;
    assert!(c.check(40_000).is_err());
    let c = AxisConfig {
        home_speed_sps: 7000,
        ..AxisConfig::reference()
    };
    assert!(c.check(40_000).is_err());
}
