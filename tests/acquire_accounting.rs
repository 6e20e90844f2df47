//! Frame path accounting with a replayed capture (real files written by CaptureWriter).

mod acquire_support;

use acquire_support::{indexed_capture as write_capture, quiet, replay};
use std::time::{Duration, Instant};
use threadgauge::acquire::{AcquireConfig, BusyWaitProcessor, FramePath, NoopProcessor};
use threadgauge::base::LaserState;
use threadgauge::driver::camera::replay::{Pacing, ReplayCamera, ReplayOptions};
use threadgauge::driver::camera::Camera;

#[test]
fn replay_delivers_frames_in_order_with_recorded_metadata() {
    let tmp = tempfile::tempdir().unwrap();
    let cap = write_capture(tmp.path(), 6, 32, 8);
    let mut cam = ReplayCamera::open(
        &cap,
        ReplayOptions {
            pacing: Pacing::AsFastAsPossible,
            looping: true,
            preload: true,
        },
    )
    .unwrap();
    cam.start().unwrap();
    for k in 0..12u64 {
        let f = cam.next_frame(Duration::from_millis(100)).unwrap();
        assert_eq!(f.meta().seq, k, "looped seq keeps counting");
        assert_eq!(f.pixel(0, 0) as u64, k % 6);
        let want = if k % 2 == 0 {
            LaserState::On
        } else {
            LaserState::Off
        };
        assert_eq!(f.meta().laser, want);
    }
}

#[test]
fn replay_paces_at_recorded_timestamps() {
    let tmp = tempfile::tempdir().unwrap();
    let cap = write_capture(tmp.path(), 5, 16, 4); // 5 ms apart
    let mut cam = ReplayCamera::open(&cap, ReplayOptions::default()).unwrap();
    cam.start().unwrap();
    let t = Instant::now();
    for _ in 0..5 {
        cam.next_frame(Duration::from_millis(100)).unwrap();
    }
    let dt = t.elapsed();
    assert!(dt >= Duration::from_millis(20), "{dt:?}");
    assert!(matches!(
        cam.next_frame(Duration::from_millis(10)),
        Err(threadgauge::driver::camera::CameraError::EndOfStream { .. })
    ));
}

#[test]
fn slow_processor_drops_are_counted_exactly() {
    let tmp = tempfile::tempdir().unwrap();
    let cap = write_capture(tmp.path(), 20, 64, 48);
    let cam = replay(&cap, Pacing::FixedRate(200.0), 8);
    // 200 fps source, 12 ms per frame processing: about 60 % must be dropped.
    let path = FramePath::start(
        cam,
        BusyWaitProcessor {
            per_frame: Duration::from_millis(12),
        },
        AcquireConfig {
            channel_capacity: 2,
            ..quiet(300)
        },
        None,
    )
    .unwrap();
    let (_, r) = path.wait();
    println!("{r}");
    assert_eq!(r.acquired, 300);
    assert!(r.dropped_channel_full > 100, "{r}");
    assert_eq!(r.acquired, r.processed + r.dropped(), "{r}");
    assert_eq!(r.pool_exhausted, 0, "{r}");
    assert_eq!(r.frame_id_gaps, 0, "{r}");
}

#[test]
fn late_frames_are_dropped_and_counted_separately() {
    let tmp = tempfile::tempdir().unwrap();
    let cap = write_capture(tmp.path(), 10, 32, 8);
    let cam = replay(&cap, Pacing::FixedRate(500.0), 16);
    let path = FramePath::start(
        cam,
        BusyWaitProcessor {
            per_frame: Duration::from_millis(5),
        },
        AcquireConfig {
            channel_capacity: 8,
            late_after: Some(Duration::from_millis(6)),
            ..quiet(200)
        },
        None,
    )
    .unwrap();
    let (_, r) = path.wait();
    println!("{r}");
    assert!(r.dropped_late > 0, "{r}");
    assert_eq!(r.acquired, r.processed + r.dropped(), "{r}");
}

#[test]
fn buffers_held_downstream_are_not_reused() {
    // A processor that keeps every frame's pixels alive would exhaust a 4-buffer pool; here the
    // processor checks that each frame's content matches its sequence number (no reuse while
    // held), and the pool is never exhausted because buffers return after processing.
    let tmp = tempfile::tempdir().unwrap();
    let cap = write_capture(tmp.path(), 7, 32, 8);
    let cam = replay(&cap, Pacing::AsFastAsPossible, 4);
    let path = FramePath::start(
        cam,
        |f: &threadgauge::driver::camera::Frame| {
            let before = f.pixel(0, 0);
            std::thread::sleep(Duration::from_micros(200));
            (f.meta().seq % 7 == before as u64) && f.pixel(0, 0) == before
        },
        AcquireConfig {
            channel_capacity: 2,
            results_capacity: 4096,
            ..quiet(500)
        },
        None,
    )
    .unwrap();
    let mut ok = 0;
    let t = Instant::now();
    loop {
        if let Ok(p) = path.results().recv_timeout(Duration::from_millis(50)) {
            assert!(p.output, "frame {} content changed while held", p.meta.seq);
            ok += 1;
        }
        let r = path.report();
        if path.acquisition_finished()
            && r.processed + r.dropped() == r.acquired
            && ok == r.processed
        {
            break;
        }
        assert!(t.elapsed() < Duration::from_secs(20), "{r}");
    }
    let (_, r) = path.wait();
    assert_eq!(r.acquired, 500);
    assert_eq!(r.acquired, r.processed + r.dropped(), "{r}");
    assert_eq!(ok, r.processed);
    assert!(ok > 0);
}

#[test]
fn realtime_status_is_reported_and_accounting_holds() {
    let tmp = tempfile::tempdir().unwrap();
    let cap = write_capture(tmp.path(), 10, 64, 48);
    let cam = replay(&cap, Pacing::FixedRate(1000.0), 16);
    let cfg = AcquireConfig {
        pin_core: Some(0),
        fifo_priority: Some(10),
        ..quiet(500)
    };
    let path = FramePath::start(cam, NoopProcessor, cfg, None).unwrap();
    let (_, r) = path.wait();
    println!("{r}");
    let rt = r
        .realtime
        .clone()
        .expect("processing thread reports its real-time status");
    assert!(rt.affinity.contains("core 0"), "{rt:?}");
    assert!(rt.scheduling.contains("SCHED_FIFO"), "{rt:?}");
    assert_eq!(r.acquired, 500);
    // Zero drops at this rate is a speed target: see benches/acquire_frame_path.rs.
    assert_eq!(r.acquired, r.processed + r.dropped(), "{r}");
}
