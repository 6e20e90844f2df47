//! Frame-path benchmark: a replayed 1440x1080 capture through pool, channel and a do-nothing
//! processor (target >= 2000 frames/s, zero drops, p99 hand-off < 20 us), with the processing
//! thread spinning before it parks and, for comparison, parking at once; the real measurement
//! pipeline on a 200 fps replay of the digital twin (drops counted exactly); GenICam
//! software-trigger latency on libaravis's Fake camera (feature genicam).
//! Hand-off = the acquisition thread's `Instant` just before `try_send` to the processing
//! thread's `Instant` just after the frame was received.
//! Run: cargo bench --all-features --bench acquire_frame_path

#[path = "../tests/acquire_support/mod.rs"]
mod acquire_support;
mod common;

use acquire_support::replay;
use std::time::Duration;
use threadgauge::acquire::{AcquireConfig, FramePath, NoopProcessor};
use threadgauge::app::processor::MeasureProcessor;
use threadgauge::base::LaserState;
use threadgauge::driver::camera::replay::Pacing;

const W: u32 = 1440;
const H: u32 = 1080;

fn main() {
    let ncpu = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path().join("cap");
    acquire_support::write_capture(
        &dir,
        8,
        5000,
        |i| {
            image::GrayImage::from_fn(W, H, |u, v| {
                image::Luma([((u / 8 + v / 8 + i as u32) % 251) as u8])
            })
        },
        |_| LaserState::On,
    );

    // 1. Throughput and hand-off latency with a do-nothing processor: processing thread pinned
    //    to the last core, acquisition thread to the first, spin-then-park (default) and park.
    //    SCHED_FIFO for both threads where permitted (a few seconds in which ordinary tasks get
    //    only what RT throttling leaves them), for the processing thread only, for neither.
    let us = Duration::from_micros;
    for (label, spin, fifo, acq_fifo) in [
        (
            "spin <= 1 ms; both threads SCHED_FIFO",
            us(1000),
            Some(50),
            Some(40),
        ),
        (
            "spin <= 1 ms; processing SCHED_FIFO",
            us(1000),
            Some(50),
            None,
        ),
        ("spin <= 1 ms; normal priority", us(1000), None, None),
        (
            "park at once; both threads SCHED_FIFO",
            Duration::ZERO,
            Some(50),
            Some(40),
        ),
    ] {
        let n = 10_000;
        let load_before = common::loadavg();
        let path = FramePath::start(
            replay(&dir, Pacing::AsFastAsPossible, 32),
            NoopProcessor,
            AcquireConfig {
                max_frames: Some(n),
                channel_capacity: 16,
                progress_every: None,
                pin_core: Some(ncpu.saturating_sub(1)),
                acquire_core: (ncpu > 1).then_some(0),
                spin_before_park: spin,
                fifo_priority: fifo,
                acquire_fifo_priority: acq_fifo,
                ..AcquireConfig::default()
            },
            None,
        )
        .expect("start frame path");
        let (_, r) = path.wait();
        let fps = r.processed as f64 / r.elapsed_s;
        println!("== replay 1440x1080 Mono8, do-nothing processor, {n} frames, {label}");
        println!("{r}");
        println!(
            "RESULT [{label}] frame_path_fps={fps:.0} (target >= 2000: {}) drops={} (target 0: {}) handoff_p50_us={:.1} handoff_p99_us={:.1} (target < 20: {}) handoff_max_us={:.0} parked={} send_p99_us={:.1} loadavg before {load_before} after {}",
            if fps >= 2000.0 { "met" } else { "NOT met" },
            r.dropped(),
            if r.dropped() == 0 { "met" } else { "NOT met" },
            r.handoff.p50_us,
            r.handoff.p99_us,
            if r.handoff.p99_us < 20.0 { "met" } else { "NOT met" },
            r.handoff.max_us,
            r.handoff_parked.count,
            r.send.p99_us,
            common::loadavg(),
        );
    }

    // 2. The real pipeline on a 200 fps replay of the digital twin: drops counted exactly; with
    //    run's default plain threads and with run --realtime's pinning and SCHED_FIFO.
    let twin = tmp.path().join("twin");
    let mut first = Some(acquire_support::twin_capture(&twin, 2));
    let n = 600;
    for (label, realtime) in [("plain threads", false), ("realtime", true)] {
        let pipeline = first
            .take()
            .unwrap_or_else(acquire_support::reference_pipeline);
        let base = AcquireConfig {
            max_frames: Some(n),
            channel_capacity: 4,
            progress_every: None,
            ..AcquireConfig::default()
        };
        let path = FramePath::start(
            replay(&twin, Pacing::FixedRate(200.0), 16),
            MeasureProcessor::new(pipeline),
            if realtime { base.realtime() } else { base },
            None,
        )
        .expect("start frame path");
        let (_, r) = path.wait();
        println!(
            "\n== 200 fps twin replay, real pipeline (measure_view on the pooled frame), {n} frames, {label}"
        );
        println!("{r}");
        println!(
            "RESULT [{label}] acquired={} processed={} dropped={} exact={} process_p50_ms={:.1} loadavg {}",
            r.acquired,
            r.processed,
            r.dropped(),
            r.acquired == r.processed + r.dropped(),
            r.process.p50_us / 1000.0,
            common::loadavg(),
        );
    }

    #[cfg(feature = "genicam")]
    genicam_trigger_latency();
}

#[cfg(feature = "genicam")]
fn genicam_trigger_latency() {
    use threadgauge::driver::camera::genicam::{enable_fake_interface, enumerate};
    use threadgauge::driver::camera::{self, CameraConfig, TriggerMode};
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
