//! Property-based fuzzing of every reader of outside input, a fixed-seed run of each (the
//! ≥ 100,000-case runs are `cargo bench --all-features --bench fuzz`): the laser protocol
//! decoder and response parsers, the rig and calibration readers, the PNG frame loader. No
//! input may make them panic (proptest reports a panicking case as a failure) or allocate
//! without bound (the frame loader's limits).

mod fuzz_support;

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

#[test]
fn number_replacement_finds_the_numbers() {
    assert_eq!(
        fz::replace_number("a = 1.5\nb = -2e3", 1, "nan"),
        "a = 1.5\nb = nan"
    );
    assert_eq!(fz::replace_number("x1 = 3", 0, "inf"), "x1 = inf");
}
