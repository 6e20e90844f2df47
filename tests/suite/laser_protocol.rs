//! The codec against the test vectors of hw/PROTOCOL.md §9, read from the document itself (the
//! vectors there were computed by hw/testvectors.py from the document, not by this crate).

use threadgauge::driver::laser::protocol::{
    crc16, Event, Frame, FrameDecoder, FrameError, HelloInfo, Reason, Request, StatusCode,
    StatusReport, RESPONSE_FLAG,
};

const PROTOCOL_MD: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/hw/PROTOCOL.md");

/// (label, wire bytes) of every vector in §9.
fn vectors() -> Vec<(String, Vec<u8>)> {
    let text = std::fs::read_to_string(PROTOCOL_MD)
        .unwrap_or_else(|e| panic!("cannot read {PROTOCOL_MD}: {e}"));
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::new();
    for (i, l) in lines.iter().enumerate() {
        if l.starts_with('V') && l.chars().nth(1).is_some_and(|c| c.is_ascii_digit()) {
            let hex = lines
                .get(i + 1)
                .unwrap_or_else(|| panic!("{PROTOCOL_MD}: vector {l:?} has no bytes line"));
            let bytes = hex
                .split_whitespace()
                .map(|h| u8::from_str_radix(h, 16).unwrap_or_else(|e| panic!("bad hex {h}: {e}")))
                .collect();
            let label = l.split_whitespace().next().unwrap_or_default().to_string();
            out.push((label, bytes));
        }
    }
    assert_eq!(out.len(), 15, "{PROTOCOL_MD} §9 should hold V1..V15");
    out
}

fn vector(name: &str) -> Vec<u8> {
    vectors()
        .into_iter()
        .find(|(l, _)| l == name)
        .unwrap_or_else(|| panic!("vector {name} missing from {PROTOCOL_MD}"))
        .1
}

fn decode_one(bytes: &[u8]) -> Frame {
    let mut d = FrameDecoder::new();
    let got = d.feed(bytes);
    assert_eq!(
        got.len(),
        1,
        "expected exactly one frame in {bytes:02X?}, got {got:?}"
    );
    got.into_iter().next().unwrap().expect("vector must decode")
}

#[test]
fn crc_check_value_matches_document() {
    assert_eq!(crc16(b"123456789"), 0x29B1);
}

#[test]
fn requests_encode_to_the_document_bytes() {
    let cases = [
        ("V1", Request::Hello, 1),
        ("V2", Request::Laser(true), 2),
        ("V3", Request::Laser(false), 3),
        ("V4", Request::Power(750), 4),
        ("V5", Request::Pulse { duration_us: 250 }, 5),
        (
            "V6",
            Request::Trigger {
                delay_us: 50,
                strobe_us: 200,
            },
            6,
        ),
        ("V7", Request::Status, 7),
        ("V8", Request::Heartbeat, 8),
    ];
    for (name, req, seq) in cases {
        let wire = vector(name);
        assert_eq!(
            req.to_frame(seq).encode(),
            wire,
            "{name}: {req:?} seq {seq}"
        );
        let f = decode_one(&wire);
        assert_eq!(f.seq, seq, "{name}");
        assert_eq!(Request::from_frame(&f), Ok(req), "{name}");
    }
}

fn hello_v9() -> HelloInfo {
    HelloInfo {
        protocol: 1,
        firmware: (1, 2, 0),
        caps: 0x003F,
        watchdog_ms: 500,
        serial: "TG-EMU-0001".into(),
    }
}

#[test]
fn hello_response_and_banner_match_document() {
    for (name, seq) in [("V9", 1u8), ("V10", 0u8)] {
        let wire = vector(name);
        let f = decode_one(&wire);
        assert_eq!((f.seq, f.kind), (seq, 0x01 | RESPONSE_FLAG), "{name}");
        assert_eq!(StatusCode::from_code(f.data[0]), StatusCode::Ok);
        assert_eq!(HelloInfo::from_data(&f.data).unwrap(), hello_v9(), "{name}");
        assert_eq!(
            Frame::new(seq, 0x81, hello_v9().to_data()).encode(),
            wire,
            "{name}"
        );
    }
}

#[test]
fn laser_and_trigger_responses_match_document() {
    let f = decode_one(&vector("V11"));
    assert_eq!((f.seq, f.kind), (2, 0x82));
    assert_eq!(StatusCode::from_code(f.data[0]), StatusCode::InterlockOpen);
    assert_eq!(f.data[1], 0, "laser off");
    assert_eq!(
        Frame::new(2, 0x82, vec![0x04, 0x00]).encode(),
        vector("V11")
    );

    let f = decode_one(&vector("V12"));
    assert_eq!(f.data, vec![0x00, 0x01]);

    let f = decode_one(&vector("V13"));
    assert_eq!((f.seq, f.kind), (6, 0x85));
    assert_eq!(f.data[0], 0);
    assert_eq!(
        u32::from_le_bytes([f.data[1], f.data[2], f.data[3], f.data[4]]),
        1
    );
}

#[test]
fn status_response_matches_document() {
    let f = decode_one(&vector("V14"));
    assert_eq!((f.seq, f.kind), (7, 0x86));
    let s = StatusReport::from_data(&f.data).unwrap();
    let expect = StatusReport {
        laser_on: true,
        interlock_open: false,
        temperature_centi_c: 3125,
        faults: 0,
        power_permille: 750,
        last_reason: Reason::Command,
        rx_bad: 0,
        trigger_count: 1,
        uptime_ms: 123_456,
    };
    assert_eq!(s, expect);
    assert!((s.temperature_c() - 31.25).abs() < 1e-9);
    assert_eq!(
        Frame::new(7, 0x86, expect.to_data()).encode(),
        vector("V14")
    );
}

#[test]
fn event_matches_document() {
    let f = decode_one(&vector("V15"));
    assert_eq!((f.seq, f.kind), (0, 0xC0));
    let ev = Event::from_data(&f.data).unwrap();
    assert_eq!(
        ev,
        Event {
            laser_on: false,
            reason: Reason::Watchdog,
            faults: 0x0004
        }
    );
    assert_eq!(Frame::new(0, 0xC0, ev.to_data()).encode(), vector("V15"));
}

#[test]
fn resynchronisation_example_of_section_9() {
    let mut stream = vec![0x13, 0x37, 0xFF];
    stream.extend(vector("V2"));
    stream.extend([0x00, 0xA5, 0x5A, 0x00]);
    stream.extend(vector("V7"));
    let got = FrameDecoder::new().feed(&stream);
    let bad: Vec<_> = got.iter().filter(|r| r.is_err()).collect();
    let good: Vec<_> = got.iter().filter_map(|r| r.as_ref().ok()).collect();
    assert_eq!(bad.len(), 2, "{got:?}");
    assert!(bad
        .iter()
        .all(|e| matches!(e, Err(FrameError::Cobs { .. }))));
    assert_eq!(good.len(), 2);
    assert_eq!(Request::from_frame(good[0]), Ok(Request::Laser(true)));
    assert_eq!(good[0].seq, 2);
    assert_eq!(Request::from_frame(good[1]), Ok(Request::Status));
    assert_eq!(good[1].seq, 7);
}

#[test]
fn every_single_byte_error_in_a_vector_is_rejected() {
    // §3: a flipped byte anywhere must never yield a good frame different from the original.
    for (name, wire) in vectors() {
        let original = decode_one(&wire);
        for i in 0..wire.len() {
            for x in [0x01u8, 0x80, 0xFF] {
                let mut w = wire.clone();
                w[i] ^= x;
                for f in FrameDecoder::new().feed(&w).into_iter().flatten() {
                    assert_eq!(
                        f, original,
                        "{name}: byte {i} ^ {x:02X} gave a wrong good frame"
                    );
                }
            }
        }
    }
}

#[test]
fn wrong_length_for_type_is_bad_length() {
    let f = Frame::new(9, 0x02, vec![1, 1]);
    assert_eq!(Request::from_frame(&f), Err(StatusCode::BadLength));
    let f = Frame::new(9, 0x02, vec![7]);
    assert_eq!(Request::from_frame(&f), Err(StatusCode::BadArgument));
    let f = Frame::new(9, 0x33, vec![]);
    assert_eq!(Request::from_frame(&f), Err(StatusCode::UnknownType));
}
