//! Fuzz targets shared by `tests/suite/fuzz_inputs.rs` (a fixed-seed run in the suite) and
//! `benches/fuzz.rs` (≥ 100,000 cases each): every reader of outside input is fed random and
//! mutated input; none may panic, and every rejection must be a typed error.

#![allow(dead_code)]

use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestError, TestRng, TestRunner};
use std::path::{Path, PathBuf};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// Numbers that break readers that do not check them.
pub const NASTY: [&str; 12] = [
    "nan",
    "inf",
    "-inf",
    "1e308",
    "-1e308",
    "0",
    "-0",
    "1e-320",
    "-1",
    "4294967296",
    "1e19",
    "18446744073709551616",
];

/// The protocol decoder and the response parsers: random bytes off the wire.
pub fn protocol(bytes: &[u8]) {
    use threadgauge::driver::laser::protocol::FrameDecoder;
    use threadgauge::driver::laser::{HelloInfo, StatusReport};
    let mut d = FrameDecoder::new();
    for chunk in bytes.chunks(7) {
        for f in d.feed(chunk).into_iter().flatten() {
            let _ = HelloInfo::from_data(&f.data);
            let _ = StatusReport::from_data(&f.data);
            let _ = threadgauge::driver::laser::protocol::Event::from_data(&f.data);
        }
    }
    let _ = HelloInfo::from_data(bytes);
    let _ = StatusReport::from_data(bytes);
    let _ = threadgauge::driver::laser::protocol::Event::from_data(bytes);
}

/// Replaces the `k`-th number of `text` (counted over all numbers) with `with`.
pub fn replace_number(text: &str, k: usize, with: &str) -> String {
    let b = text.as_bytes();
    let mut out = String::with_capacity(text.len() + 16);
    let (mut i, mut n, mut last) = (0, 0, 0);
    while i < b.len() {
        let starts = (b[i].is_ascii_digit() || b[i] == b'-')
            && (i == 0 || !(b[i - 1].is_ascii_alphanumeric() || b[i - 1] == b'_'));
        if starts {
            let s = i;
            i += 1;
            while i < b.len()
                && (b[i].is_ascii_digit() || matches!(b[i], b'.' | b'e' | b'E' | b'-' | b'+'))
            {
                i += 1;
            }
            if n == k {
                out.push_str(&text[last..s]);
                out.push_str(with);
                last = i;
            }
            n += 1;
        } else {
            i += 1;
        }
    }
    out.push_str(&text[last..]);
    out
}

/// `text` with line `k` (mod the line count) removed.
pub fn drop_line(text: &str, k: usize) -> String {
    let lines: Vec<&str> = text.lines().collect();
    let k = k % lines.len().max(1);
    lines
        .iter()
        .enumerate()
        .filter(|(i, _)| *i != k)
        .map(|(_, l)| *l)
        .collect::<Vec<_>>()
        .join("\n")
}

/// A mutation of a known-good text file.
#[derive(Debug, Clone)]
pub enum Mutation {
    /// The `k`-th number replaced.
    Number(usize, String),
    /// Line `k` removed.
    DropLine(usize),
    /// Cut after `k` bytes (mod the length).
    Truncate(usize),
    /// Byte `k` (mod the length) replaced.
    Byte(usize, u8),
}

impl Mutation {
    /// Applies it to `text`.
    pub fn apply(&self, text: &str) -> String {
        match self {
            Mutation::Number(k, w) => replace_number(text, *k, w),
            Mutation::DropLine(k) => drop_line(text, *k),
            Mutation::Truncate(k) => {
                let mut k = k % text.len().max(1);
                while !text.is_char_boundary(k) {
                    k -= 1;
                }
                text[..k].to_string()
            }
            Mutation::Byte(k, b) => {
                let mut v = text.as_bytes().to_vec();
                if !v.is_empty() {
                    let k = k % v.len();
                    v[k] = *b;
                }
                String::from_utf8_lossy(&v).into_owned()
            }
        }
    }
}

/// Mutations of a text file: numbers replaced by nasty or random values, lines dropped, cuts,
/// stray bytes.
pub fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (0usize..400, prop::sample::select(NASTY.to_vec()))
            .prop_map(|(k, w)| Mutation::Number(k, w.to_string())),
        (0usize..400, any::<f64>()).prop_map(|(k, v)| Mutation::Number(k, format!("{v:e}"))),
        (0usize..400).prop_map(Mutation::DropLine),
        any::<usize>().prop_map(Mutation::Truncate),
        (any::<usize>(), any::<u8>()).prop_map(|(k, b)| Mutation::Byte(k, b)),
    ]
}

/// The reference rig's TOML.
pub fn rig_text() -> String {
    std::fs::read_to_string(format!("{ROOT}/hw/rigs/reference.toml")).unwrap_or_default()
}

/// The rig reader on a mutated reference rig.
pub fn rig(text: &str) {
    let _ = threadgauge::optics::parse_rig(text, Path::new("fuzz.toml"));
}

/// The reference calibration's JSON.
pub fn calib_text() -> String {
    std::fs::read_to_string(format!("{ROOT}/calib/reference/reference-calib.json"))
        .unwrap_or_default()
}

/// A scratch file of this process for the readers that take a path.
pub fn scratch(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("tg-fuzz-{}-{name}", std::process::id()))
}

/// The calibration reader on mutated calib.json text.
pub fn calib(text: &str, path: &Path) {
    if std::fs::write(path, text).is_ok() {
        let _ = threadgauge::base::calibration::Calibration::load(path);
    }
}

/// A small valid 8-bit PNG frame.
pub fn png_bytes() -> Vec<u8> {
    let mut img = image::GrayImage::new(24, 16);
    for (x, y, p) in img.enumerate_pixels_mut() {
        p.0[0] = ((x * 7 + y * 3) % 256) as u8;
    }
    let mut out = std::io::Cursor::new(Vec::new());
    let _ = img.write_to(&mut out, image::ImageFormat::Png);
    out.into_inner()
}

/// The frame loader on PNG bytes.
pub fn png(bytes: &[u8], path: &Path) {
    if std::fs::write(path, bytes).is_ok() {
        let _ = threadgauge::capture::read_frame(path);
    }
}

/// The texts of a small valid capture (format 2): manifest, frame log, truth log (a header
/// line and a cut frame line), and its one frame's PNG.
#[derive(Debug, Clone)]
pub struct CaptureSeed {
    /// manifest.json.
    pub manifest: String,
    /// frames.jsonl.
    pub log: String,
    /// truth.jsonl.
    pub truth: String,
    /// frames/000000.png.
    pub png: Vec<u8>,
}

/// A capture written by the capture writer, read back as text.
pub fn capture_seed() -> CaptureSeed {
    use threadgauge::capture::{CameraInfo, CaptureWriter, FrameRecord, Manifest};
    let dir = scratch("seed");
    let _ = std::fs::remove_dir_all(&dir);
    let img = threadgauge::base::FrameImage::Mono8(image::GrayImage::new(24, 16));
    let cam = CameraInfo {
        id: "fuzz".into(),
        width_px: 24,
        height_px: 16,
        bit_depth: 8,
        exposure_us: 500.0,
        gain_db: 0.0,
    };
    let mut w = CaptureWriter::create(&dir, Manifest::new("fuzz", cam)).expect("writer");
    for seq in 0..2 {
        let rec = FrameRecord {
            seq,
            file: String::new(),
            timestamp_us: seq * 1000,
            device_timestamp_ns: Some(seq * 1_000_000),
            exposure_us: 500.0,
            laser: threadgauge::base::LaserState::On,
            probe_rotation_deg: Some(1.5),
            stage: None,
        };
        w.add_frame(&img, rec).expect("frame");
    }
    w.finish().expect("finish");
    let read = |f: &str| std::fs::read_to_string(dir.join(f)).unwrap_or_default();
    let seed = CaptureSeed {
        manifest: read("manifest.json"),
        log: read("frames.jsonl"),
        truth: format!(
            "{}\n{{\"seq\":0,\"sections\":[{{\"face\":0,\"points\":[[1.0,2.0",
            serde_json::to_string(&threadgauge::capture::TruthHeader {
                thread: "api-10rd".into(),
                pitch_mm: 2.54,
                thread_height_mm: 1.412,
                taper_mm_per_m: 62.5,
                connection: None,
            })
            .unwrap_or_default()
        ),
        png: std::fs::read(dir.join("frames/000000.png")).unwrap_or_default(),
    };
    let _ = std::fs::remove_dir_all(&dir);
    seed
}

/// The capture reader on a capture whose manifest (`which` 0), frame log (1) or truth log (2)
/// is mutated: open it, read its truth and its frames.
pub fn capture(seed: &CaptureSeed, dir: &Path, which: usize, m: &Mutation) {
    let _ = std::fs::create_dir_all(dir.join("frames"));
    let pick = |k: usize, s: &str| {
        if k == which {
            m.apply(s)
        } else {
            s.to_string()
        }
    };
    let _ = std::fs::write(dir.join("manifest.json"), pick(0, &seed.manifest));
    let _ = std::fs::write(dir.join("frames.jsonl"), pick(1, &seed.log));
    let _ = std::fs::write(dir.join("truth.jsonl"), pick(2, &seed.truth));
    let _ = std::fs::write(dir.join("frames/000000.png"), &seed.png);
    let _ = std::fs::write(dir.join("frames/000001.png"), &seed.png);
    if let Ok(c) = threadgauge::capture::Capture::open(dir) {
        let _ = c.read_truth_header();
        let _ = c.read_truth();
        for rec in c.manifest.frames.iter().take(4) {
            let _ = c.read_frame(rec);
        }
    }
}

/// Byte mutations of a binary file: flips, cuts, and random tails.
pub fn byte_mutation() -> impl Strategy<Value = (usize, u8, usize)> {
    (any::<usize>(), any::<u8>(), any::<usize>())
}

/// Applies a byte mutation: byte `k` xor `x`, then cut at `cut` (mod len + 1).
pub fn mutate_bytes(src: &[u8], (k, x, cut): (usize, u8, usize)) -> Vec<u8> {
    let mut v = src.to_vec();
    if !v.is_empty() {
        let n = v.len();
        v[k % n] ^= x.max(1);
        v.truncate(cut % (n + 1) + n / 2);
    }
    v
}

/// Runs `cases` cases of `strategy` into `target` with a fixed seed (or `seed`): Err names a
/// case that panicked.
pub fn run<S: Strategy>(
    cases: u32,
    seed: Option<[u8; 32]>,
    strategy: S,
    target: impl Fn(S::Value),
) -> Result<(), String>
where
    S::Value: std::fmt::Debug,
{
    let rng = match seed {
        Some(s) => TestRng::from_seed(RngAlgorithm::ChaCha, &s),
        None => TestRng::deterministic_rng(RngAlgorithm::ChaCha),
    };
    let mut runner = TestRunner::new_with_rng(
        Config {
            cases,
            failure_persistence: None,
            max_shrink_iters: 64,
            ..Config::default()
        },
        rng,
    );
    runner
        .run(&strategy, |v| {
            target(v);
            Ok(())
        })
        .map_err(|e| match e {
            TestError::Fail(why, v) => format!("{why}: {v:?}"),
            TestError::Abort(why) => why.to_string(),
        })
}
