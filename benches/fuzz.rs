//! The fuzz targets of `tests/fuzz_support` at full strength: ≥ 100,000 cases each, a new seed
//! per run (printed, so a failure can be replayed with `FUZZ_SEED`).
//!
//! `cargo bench --all-features --bench fuzz`; `FUZZ_CASES` (default 100000), `FUZZ_SEED`
//! (64 hex digits).

#[path = "../tests/fuzz_support/mod.rs"]
mod fuzz_support;

use fuzz_support as fz;
use proptest::prelude::*;
use std::time::Instant;

fn seed() -> [u8; 32] {
    let mut s = [0u8; 32];
    if let Ok(hex) = std::env::var("FUZZ_SEED") {
        for (i, b) in s.iter_mut().enumerate() {
            *b = hex
                .get(2 * i..2 * i + 2)
                .and_then(|h| u8::from_str_radix(h, 16).ok())
                .unwrap_or(0);
        }
        return s;
    }
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    for (i, b) in s.iter_mut().enumerate() {
        *b = (t >> ((i % 16) * 8)) as u8 ^ (i as u8).wrapping_mul(37);
    }
    s
}

fn report(name: &str, cases: u32, t0: Instant, r: Result<(), String>) -> bool {
    let s = t0.elapsed().as_secs_f64();
    match r {
        Ok(()) => {
            println!(
                "{name}: {cases} cases in {s:.1} s ({:.0}/s), no panic",
                f64::from(cases) / s
            );
            true
        }
        Err(e) => {
            println!("{name}: FAILED after {s:.1} s: {e}");
            false
        }
    }
}

fn main() {
    let cases: u32 = std::env::var("FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(100_000);
    let s = seed();
    println!(
        "seed {}",
        s.iter().map(|b| format!("{b:02x}")).collect::<String>()
    );
    let mut ok = true;
    let t0 = Instant::now();
    let r = fz::run(
        cases,
        Some(s),
        prop::collection::vec(any::<u8>(), 0..200),
        |b| fz::protocol(&b),
    );
    ok &= report("protocol decoder (random bytes)", cases, t0, r);
    let rig = fz::rig_text();
    let t0 = Instant::now();
    let r = fz::run(cases, Some(s), fz::mutation(), |m| fz::rig(&m.apply(&rig)));
    ok &= report("rig reader (mutated reference.toml)", cases, t0, r);
    let calib = fz::calib_text();
    let path = fz::scratch("calib.json");
    let t0 = Instant::now();
    let r = fz::run(cases, Some(s), fz::mutation(), |m| {
        fz::calib(&m.apply(&calib), &path)
    });
    ok &= report(
        "calibration reader (mutated reference-calib.json)",
        cases,
        t0,
        r,
    );
    let good = fz::png_bytes();
    let png = fz::scratch("frame.png");
    let t0 = Instant::now();
    let r = fz::run(cases, Some(s), fz::byte_mutation(), |m| {
        fz::png(&fz::mutate_bytes(&good, m), &png)
    });
    ok &= report("PNG frame loader (flipped and cut PNGs)", cases, t0, r);
    let seed_cap = fz::capture_seed();
    let dir = fz::scratch("capture");
    let t0 = Instant::now();
    let r = fz::run(cases, Some(s), (fz::mutation(), 0usize..3), |(m, which)| {
        fz::capture(&seed_cap, &dir, which, &m)
    });
    ok &= report(
        "capture readers (mutated manifest, frame log, truth log)",
        cases,
        t0,
        r,
    );
    let _ = std::fs::remove_file(&path);
    let _ = std::fs::remove_file(&png);
    let _ = std::fs::remove_dir_all(&dir);
    if !ok {
        std::process::exit(1);
    }
}
