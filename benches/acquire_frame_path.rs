//! Frame-path benchmark: a replayed 1440x1080 capture through pool, channel and a do-nothing
//! processor (target >= 2000 frames/s, zero drops, p99 hand-off < 20 us); a 200 fps source into
//! a slow (busy-wait stand-in) processor (drops counted exactly); GenICam software-trigger
//! latency on libaravis's Fake camera (feature genicam).
//! Run: cargo bench --all-features --bench acquire_frame_path

use std::path::Path;
use std::time::Duration;
use threadgauge::acquire::{AcquireConfig, BusyWaitProcessor, FramePath, NoopProcessor};
use threadgauge::capture::{
    now_iso8601, CameraInfo, CaptureWriter, FrameImage, FrameRecord, LaserState, Manifest,
};
use threadgauge::driver::camera::replay::{Pacing, ReplayCamera, ReplayOptions};
use threadgauge::driver::camera::{Camera, CameraConfig};

const W: u32 = 1440;
const H: u32 = 1080;

fn write_capture(out: &Path, n: u64) {
    let manifest = Manifest {
        format_version: 1,
        source: "record".into(),
        created: now_iso8601(),
        rig: None,
        camera: CameraInfo {
            id: "bench".into(),
            width_px: W,
            height_px: H,
            bit_depth: 8,
            exposure_us: 500.0,
            gain_db: 0.0,
        },
        thread: None,
        target: None,
        frames: vec![],
        frames_failed: 0,
        complete: false,
    };
    let mut wr = CaptureWriter::create(out, manifest).expect("create bench capture");
    for i in 0..n {
        let img = image::GrayImage::from_fn(W, H, |u, v| {
            image::Luma([((u / 8 + v / 8 + i as u32) % 251) as u8])
        });
        wr.add_frame(
            &FrameImage::Mono8(img),
            FrameRecord {
                seq: i,
                file: String::new(),
                timestamp_us: i * 5000,
                device_timestamp_ns: None,
                exposure_us: 500.0,
                laser: LaserState::On,
                probe_rotation_deg: None,
            },
        )
        .expect("write bench frame");
    }
    wr.finish().expect("finish bench capture");
}

fn replay(dir: &Path, pacing: Pacing, buffers: usize) -> Box<dyn Camera> {
    let mut cam = ReplayCamera::open(
        dir,
        ReplayOptions {
            pacing,
            looping: true,
            preload: true,
        },
    )
    .expect("open replay");
    cam.configure(&CameraConfig {
        buffer_count: buffers,
        ..CameraConfig::default()
    })
    .expect("configure replay");
    Box::new(cam)
}

fn main() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path().join("cap");
    write_capture(&dir, 8);

    // 1. Throughput and hand-off latency with a do-nothing processor.
    let n = 10_000;
    let path = FramePath::start(
        replay(&dir, Pacing::AsFastAsPossible, 32),
        NoopProcessor,
        AcquireConfig {
            max_frames: Some(n),
            channel_capacity: 16,
            progress_every: None,
            ..AcquireConfig::default()
        },
        None,
    )
    .expect("start frame path");
    let (_, r) = path.wait();
    let fps = r.processed as f64 / r.elapsed_s;
    println!("== replay 1440x1080 Mono8, do-nothing processor, {n} frames");
    println!("{r}");
    println!(
        "RESULT frame_path_fps={fps:.0} (target >= 2000: {}) drops={} (target 0: {}) handoff_p99_us={:.1} (target < 20: {})",
        if fps >= 2000.0 { "met" } else { "NOT met" },
        r.dropped(),
        if r.dropped() == 0 { "met" } else { "NOT met" },
        r.handoff.p99_us,
        if r.handoff.p99_us < 20.0 { "met" } else { "NOT met" },
    );

    // 2. 200 fps source into a processor that takes 7 ms per frame (stand-in for the pipeline).
    let n = 1000;
    let path = FramePath::start(
        replay(&dir, Pacing::FixedRate(200.0), 16),
        BusyWaitProcessor {
            per_frame: Duration::from_millis(7),
        },
        AcquireConfig {
            max_frames: Some(n),
            channel_capacity: 4,
            progress_every: None,
            ..AcquireConfig::default()
        },
        None,
    )
    .expect("start frame path");
    let (_, r) = path.wait();
    println!("\n== 200 fps source, 7 ms busy-wait processor, {n} frames");
    println!("{r}");
    println!(
        "RESULT acquired={} processed={} dropped={} exact={}",
        r.acquired,
        r.processed,
        r.dropped(),
        r.acquired == r.processed + r.dropped()
    );

    #[cfg(feature = "genicam")]
    genicam_trigger_latency();
}

#[cfg(feature = "genicam")]
fn genicam_trigger_latency() {
    use threadgauge::driver::camera::genicam::{enable_fake_interface, enumerate};
    use threadgauge::driver::camera::{self, TriggerMode};
    enable_fake_interface();
    let Some(id) = enumerate()
        .unwrap_or_default()
        .into_iter()
        .map(|d| d.id)
        .find(|id| id.contains("Fake") && !id.contains("GV"))
    else {
        println!("no libaravis Fake camera: trigger latency not measured");
        return;
    };
    let mut cam = match camera::open(&id) {
        Ok(c) => c,
        Err(e) => {
            println!("{e}: trigger latency not measured");
            return;
        }
    };
    if let Err(e) = cam.configure(&CameraConfig {
        trigger: TriggerMode::Software,
        buffer_count: 4,
        ..CameraConfig::default()
    }) {
        println!("{e}: trigger latency not measured");
        return;
    }
    let path = FramePath::start(
        cam,
        NoopProcessor,
        AcquireConfig {
            max_frames: Some(50),
            software_trigger: true,
            frame_timeout: Duration::from_secs(2),
            progress_every: None,
            ..AcquireConfig::default()
        },
        None,
    )
    .expect("start frame path");
    let (_, r) = path.wait();
    println!("\n== GenICam software trigger ({id}), 50 frames");
    println!("{r}");
    println!(
        "RESULT trigger_to_frame_p50_us={:.0} p99_us={:.0} max_us={:.0}",
        r.trigger_to_frame.p50_us, r.trigger_to_frame.p99_us, r.trigger_to_frame.max_us
    );
}
