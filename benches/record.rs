//! Recording benchmark: `record`'s frame path and capture writer fed by a looping, preloaded
//! replay of the digital twin (1440x1080, 8-bit) at 200 frames/s, for RECORD_BENCH_FRAMES frames
//! (default 10,000). Reports frames lost (to the writer's queue, to the frame path, to write
//! errors), the rate written (MB/s of PNG files and of raw pixels), and memory: VmRSS sampled
//! every 100 ms and VmHWM, to show it stays flat however long the recording.
//! The capture is written under RECORD_BENCH_DIR (default: the system temp dir) and removed.
//! Run: RECORD_BENCH_FRAMES=10000 cargo bench --all-features --bench record

#[path = "../tests/acquire_support/mod.rs"]
mod acquire_support;
mod common;

use common::or_exit;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use threadgauge::app::record::{self, RecordEvent, RecordOptions};
use threadgauge::driver::camera::replay::{Pacing, ReplayCamera, ReplayOptions};
use threadgauge::driver::camera::{Camera, CameraConfig};

const FPS: f64 = 200.0;
/// Distinct twin frames the replay loops over.
const DISTINCT: u64 = 4;

/// A `/proc/self/status` field in kB (0 where unreadable).
fn status_kb(field: &str) -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with(field))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|v| v.parse().ok())
        })
        .unwrap_or(0)
}

fn dir_bytes(dir: &std::path::Path) -> u64 {
    std::fs::read_dir(dir)
        .map(|it| {
            it.filter_map(|e| e.ok())
                .filter_map(|e| e.metadata().ok())
                .map(|m| m.len())
                .sum()
        })
        .unwrap_or(0)
}

/// Time of the writer's two stages alone on one twin frame: PNG encoding, and writing plus
/// `fdatasync` of the encoded file.
fn breakdown(src: &std::path::Path, dir: &std::path::Path) {
    use std::io::Write;
    let cap = or_exit(threadgauge::capture::Capture::open(src), "source capture");
    let img = or_exit(cap.read_frame(&cap.manifest.frames[0]), "source frame");
    let mut png = Vec::new();
    let n = 20;
    let t = Instant::now();
    for _ in 0..n {
        or_exit(threadgauge::capture::encode_png(&img, &mut png), "encode");
    }
    let enc = t.elapsed().as_secs_f64() / n as f64;
    {
        use image::codecs::png::{CompressionType as C, FilterType as F, PngEncoder};
        use image::ImageEncoder;
        if let threadgauge::base::FrameImage::Mono8(g) = &img {
            for (c, f, name) in [
                (C::Fast, F::NoFilter, "fast, no filter"),
                (C::Fast, F::Sub, "fast, sub"),
                (C::Fast, F::Up, "fast, up"),
                (C::Uncompressed, F::NoFilter, "stored, no filter"),
            ] {
                let t = Instant::now();
                let mut out = Vec::new();
                for _ in 0..n {
                    out.clear();
                    let e = PngEncoder::new_with_quality(&mut out, c, f);
                    or_exit(
                        e.write_image(
                            g.as_raw(),
                            g.width(),
                            g.height(),
                            image::ExtendedColorType::L8,
                        ),
                        "encode",
                    );
                }
                println!(
                    "  PNG {name}: {:.1} ms, {} kB",
                    t.elapsed().as_secs_f64() * 1e3 / n as f64,
                    out.len() / 1000
                );
            }
        }
    }
    let t = Instant::now();
    for i in 0..n {
        let p = dir.join(format!("probe{i}.png"));
        let mut f = or_exit(std::fs::File::create(&p), "probe file");
        or_exit(f.write_all(&png).and_then(|_| f.sync_data()), "probe write");
        let _ = std::fs::remove_file(&p);
    }
    let wr = t.elapsed().as_secs_f64() / n as f64;
    println!(
        "stages alone: PNG encode {:.1} ms ({} kB), write + fdatasync {:.1} ms: at most {:.0} and {:.0} frames/s",
        enc * 1e3,
        png.len() / 1000,
        wr * 1e3,
        1.0 / enc,
        1.0 / wr
    );
    // The capture writer alone on encoded frames: batches of 32 made durable with one syncfs
    // (the default where the kernel reports errors through it) or file by file.
    for by_file in [false, true] {
        let out = dir.join(if by_file { "w-by-file" } else { "w-batched" });
        let m = threadgauge::capture::Manifest::new("bench", cap.manifest.camera.clone());
        let mut w = or_exit(
            threadgauge::capture::CaptureWriter::create(&out, m),
            "writer",
        );
        if by_file {
            w.sync_file_by_file();
        }
        let n = 128;
        let t = Instant::now();
        for seq in 0..n {
            let mut rec = cap.manifest.frames[0].clone();
            rec.seq = seq;
            or_exit(w.add_png(&png, rec), "add_png");
        }
        or_exit(w.finish(), "finish");
        let per = t.elapsed().as_secs_f64() / n as f64;
        println!(
            "  capture writer, {}: {:.2} ms a frame, at most {:.0} frames/s",
            if by_file {
                "fdatasync file by file"
            } else {
                "one syncfs a batch"
            },
            per * 1e3,
            1.0 / per
        );
        let _ = std::fs::remove_dir_all(&out);
    }
}

fn main() {
    let frames: u64 = std::env::var("RECORD_BENCH_FRAMES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10_000);
    let base = std::env::var_os("RECORD_BENCH_DIR")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(std::env::temp_dir);
    let tmp = or_exit(tempfile::tempdir_in(&base), "temp dir");
    let src = tmp.path().join("twin");
    let t = Instant::now();
    acquire_support::twin_capture(&src, DISTINCT);
    println!(
        "source: {DISTINCT} twin frames 1440x1080 rendered in {:.1} s",
        t.elapsed().as_secs_f64()
    );
    breakdown(&src, tmp.path());
    let mut cam = or_exit(
        ReplayCamera::open(
            &src,
            ReplayOptions {
                pacing: Pacing::FixedRate(FPS),
                looping: true,
                preload: true,
            },
        ),
        "replay camera",
    );
    let settings = or_exit(
        cam.configure(&CameraConfig {
            frame_rate_hz: Some(FPS),
            ..CameraConfig::default()
        }),
        "configure",
    );
    let out = tmp.path().join("rec");
    let opts = RecordOptions {
        camera: format!("replay:{}", src.display()),
        frames,
        out: out.clone(),
        ..RecordOptions::default()
    };
    // Memory sampler: VmRSS every 100 ms while recording.
    let done = Arc::new(AtomicBool::new(false));
    let sampler = {
        let done = done.clone();
        std::thread::spawn(move || {
            let mut v = Vec::new();
            while !done.load(Ordering::Relaxed) {
                v.push(status_kb("VmRSS:"));
                std::thread::sleep(Duration::from_millis(100));
            }
            v
        })
    };
    let rss_before = status_kb("VmRSS:");
    let stop = AtomicBool::new(false);
    let t0 = Instant::now();
    let s = or_exit(
        record::record_frames(
            &opts,
            Box::new(cam),
            &settings,
            &stop,
            &mut |ev: RecordEvent| {
                if let RecordEvent::Acquisition(e) = ev {
                    eprintln!("{e:?}");
                }
            },
        ),
        "record",
    );
    let secs = t0.elapsed().as_secs_f64();
    done.store(true, Ordering::Relaxed);
    let rss = sampler.join().unwrap_or_default();
    let png_bytes = dir_bytes(&out.join("frames"));
    let log_bytes = dir_bytes(&out);
    let raw = s.frames_recorded as f64 * settings.width_px as f64 * settings.height_px as f64;
    let pct = |q: f64| -> u64 {
        if rss.is_empty() {
            return 0;
        }
        rss[((rss.len() - 1) as f64 * q) as usize]
    };
    println!(
        "record {frames} frames {}x{} 8-bit at {FPS} fps: {:.1} s ({:.1} frames/s written)",
        settings.width_px,
        settings.height_px,
        secs,
        s.frames_recorded as f64 / secs
    );
    println!(
        "  recorded {} ({} stored uncompressed while the encoders were behind), dropped by the writer {}, failed {} (frame path dropped {}), complete {}",
        s.frames_recorded,
        s.frames_stored,
        s.dropped_writer,
        s.frames_failed,
        s.accounting.dropped,
        s.complete
    );
    println!(
        "  written {:.1} MB/s of PNG ({:.0} kB a frame), {:.1} MB/s of raw pixels; manifest and log {} kB",
        png_bytes as f64 / secs / 1e6,
        png_bytes as f64 / s.frames_recorded.max(1) as f64 / 1e3,
        raw / secs / 1e6,
        log_bytes / 1000
    );
    println!(
        "  VmRSS before {} MB; while recording (100 ms samples) at 10 % {} MB, 50 % {} MB, 90 % {} MB, last {} MB; VmHWM {} MB",
        rss_before / 1024,
        pct(0.1) / 1024,
        pct(0.5) / 1024,
        pct(0.9) / 1024,
        rss.last().copied().unwrap_or(0) / 1024,
        status_kb("VmHWM:") / 1024
    );
    if let Some(e) = &s.first_error {
        println!("  first write error: {e}");
    }
    println!("  load average {}", common::loadavg());
}
