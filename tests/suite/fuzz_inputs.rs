//! Property-based fuzzing of every reader of outside input, a fixed-seed run of each (the
//! ≥ 100,000-case runs are `cargo bench --all-features --bench fuzz`): the laser protocol
//! decoder and response parsers, the rig and calibration readers, the PNG frame loader. No
//! input may make them panic (proptest reports a panicking case as a failure) or allocate
//! without bound (the frame loader's limits).

use crate::fuzz_support;

use fuzz_support as fz;
use proptest::prelude::*;

const CASES: u32 = 3000;

#[test]
fn the_protocol_decoder_takes_any_bytes() {
    fz::run(
        CASES,
        None,
        prop::collection::vec(any::<u8>(), 0..200),
        |b| fz::protocol(&b),
    )
    .unwrap();
    // Frames close to valid: delimiters and small bytes.
    fz::run(
        CASES,
        None,
        prop::collection::vec(
            prop::sample::select(vec![0u8, 1, 2, 3, 5, 0x81, 0xC0, 0xFF]),
            0..120,
        ),
        |b| fz::protocol(&b),
    )
    .unwrap();
}

#[test]
fn the_rig_reader_refuses_mutated_rigs_without_panicking() {
    let text = fz::rig_text();
    assert!(!text.is_empty(), "the reference rig");
    // The unmutated rig reads.
    threadgauge::optics::parse_rig(&text, std::path::Path::new("reference.toml"))
        .expect("the reference rig reads");
    fz::run(CASES / 3, None, fz::mutation(), |m| {
        fz::rig(&m.apply(&text))
    })
    .unwrap();
}

#[test]
fn the_calibration_reader_refuses_mutated_files_without_panicking() {
    let text = fz::calib_text();
    assert!(!text.is_empty(), "the reference calibration");
    let path = fz::scratch("calib.json");
    fz::run(CASES / 3, None, fz::mutation(), |m| {
        fz::calib(&m.apply(&text), &path)
    })
    .unwrap();
    let _ = std::fs::remove_file(&path);
}

#[test]
fn the_frame_loader_refuses_broken_pngs_without_panicking() {
    let good = fz::png_bytes();
    let path = fz::scratch("frame.png");
    std::fs::write(&path, &good).unwrap();
    threadgauge::capture::read_frame(&path).expect("the valid frame loads");
    fz::run(CASES / 3, None, fz::byte_mutation(), |m| {
        fz::png(&fz::mutate_bytes(&good, m), &path)
    })
    .unwrap();
    fz::run(
        CASES / 3,
        None,
        prop::collection::vec(any::<u8>(), 0..300),
        |b| fz::png(&b, &path),
    )
    .unwrap();
    let _ = std::fs::remove_file(&path);
}

/// CRC-32 (PNG chunks).
fn crc32(data: &[u8]) -> u32 {
    let mut c = 0xFFFF_FFFFu32;
    for &b in data {
        c ^= u32::from(b);
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xEDB8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

#[test]
fn a_png_declaring_a_giant_frame_is_refused_before_allocating() {
    let mut png = fz::png_bytes();
    // IHDR: length (4) type (4) at byte 8, width and height at 16..24, CRC at 29..33.
    png[16..20].copy_from_slice(&60_000u32.to_be_bytes());
    png[20..24].copy_from_slice(&60_000u32.to_be_bytes());
    let crc = crc32(&png[12..29]);
    png[29..33].copy_from_slice(&crc.to_be_bytes());
    let path = fz::scratch("giant.png");
    std::fs::write(&path, &png).unwrap();
    let err = threadgauge::capture::read_frame(&path).expect_err("a 3.6 Gpx frame");
    let _ = std::fs::remove_file(&path);
    let msg = err.to_string();
    assert!(msg.contains("giant.png"), "{msg}");
    assert!(msg.to_lowercase().contains("limit"), "{msg}");
}

#[test]
fn the_capture_readers_refuse_mutated_manifests_logs_and_truth_without_panicking() {
    let seed = fz::capture_seed();
    let dir = fz::scratch("capture");
    // The seed itself reads: two frames and the truth's header.
    fz::capture(&seed, &dir, 9, &fz::Mutation::DropLine(usize::MAX));
    let c = threadgauge::capture::Capture::open(&dir).expect("the seed capture reads");
    assert_eq!(c.manifest.frames.len(), 2);
    c.read_frame(&c.manifest.frames[1])
        .expect("its frame reads");
    assert!(c.read_truth_header().expect("truth header").is_some());
    fz::run(
        CASES / 3,
        None,
        (fz::mutation(), 0usize..3),
        |(m, which)| fz::capture(&seed, &dir, which, &m),
    )
    .unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn number_replacement_finds_the_numbers() {
    assert_eq!(
        fz::replace_number("a = 1.5\nb = -2e3", 1, "nan"),
        "a = 1.5\nb = nan"
    );
    assert_eq!(fz::replace_number("x1 = 3", 0, "inf"), "x1 = inf");
}
