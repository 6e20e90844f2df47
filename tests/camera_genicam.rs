//! GenICam backend against real libaravis: the in-process Fake interface and
//! `arv-fake-gv-camera-0.8` serving GigE Vision on 127.0.0.1 (started and stopped here).
#![cfg(feature = "genicam")]

use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};
use threadgauge::acquire::{AcqEvent, AcquireConfig, FramePath, NoopProcessor};
use threadgauge::driver::camera::genicam::{enable_fake_interface, enumerate, GenicamCamera};
use threadgauge::driver::camera::{self, CameraConfig, CameraError, PixelFormat, TriggerMode};

/// Only one fake GigE camera may listen on 127.0.0.1:3956 at a time.
static GV_LOCK: Mutex<()> = Mutex::new(());

const FAKE_GV: &str = "/usr/bin/arv-fake-gv-camera-0.8";
const GV_ID: &str = "Aravis-Fake-GV01";

struct FakeGv(Child);

impl FakeGv {
    fn start() -> FakeGv {
        assert!(
            std::path::Path::new(FAKE_GV).exists(),
            "{FAKE_GV} missing: install aravis-tools (scripts/test-all)"
        );
        let gv = FakeGv(
            Command::new(FAKE_GV)
                .args(["-i", "127.0.0.1"])
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .expect("start arv-fake-gv-camera-0.8"),
        );
        // Wait until discovery sees it.
        let t = Instant::now();
        while t.elapsed() < Duration::from_secs(10) {
            if enumerate()
                .unwrap()
                .iter()
                .any(|d| d.id == format!("genicam:{GV_ID}"))
            {
                return gv;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        panic!("arv-fake-gv-camera did not appear in discovery within 10 s");
    }

    fn kill(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl Drop for FakeGv {
    fn drop(&mut self) {
        self.kill();
    }
}

#[test]
fn fake_interface_lists_opens_and_streams() {
    enable_fake_interface();
    let list = enumerate().unwrap();
    let fake = list
        .iter()
        .find(|d| d.id.starts_with("genicam:") && d.id.contains("Fake") && !d.id.contains("GV"))
        .unwrap_or_else(|| panic!("no Fake-interface camera in {list:?}"));
    assert_eq!(fake.backend, "genicam");
    assert!(!fake.model.is_empty(), "{fake:?}");
    let mut cam = camera::open(&fake.id).unwrap();
    let s = cam
        .configure(&CameraConfig {
            exposure_us: Some(1000.0),
            pixel_format: Some(PixelFormat::Mono8),
            frame_rate_hz: Some(50.0),
            buffer_count: 4,
            ..CameraConfig::default()
        })
        .unwrap();
    assert!(s.width_px > 0 && s.height_px > 0);
    assert!((s.exposure_us - 1000.0).abs() < 1.0, "{s:?}");
    cam.start().unwrap();
    let mut last = None;
    for _ in 0..5 {
        let f = cam.next_frame(Duration::from_secs(2)).unwrap();
        assert_eq!(f.meta().width_px, s.width_px);
        assert_eq!(f.bytes().len(), (s.width_px * s.height_px) as usize);
        if let Some(p) = last {
            assert!(f.meta().seq > p, "frame ids increase");
        }
        last = Some(f.meta().seq);
    }
    cam.stop().unwrap();
}

#[test]
fn unknown_id_lists_the_ids_that_exist() {
    enable_fake_interface();
    match GenicamCamera::open("No-Such-Camera-42") {
        Err(CameraError::NotFound { id, available }) => {
            assert_eq!(id, "genicam:No-Such-Camera-42");
            assert!(
                available.iter().any(|a| a.contains("Fake")),
                "available ids should list the fake camera: {available:?}"
            );
            let msg = CameraError::NotFound {
                id: id.clone(),
                available: available.clone(),
            }
            .to_string();
            assert!(msg.contains(&available[0]), "{msg}");
        }
        Err(e) => panic!("expected NotFound, got {e}"),
        Ok(_) => panic!("a camera that does not exist was opened"),
    }
}

#[test]
fn gv_300_frames_at_30_fps_over_loopback_zero_lost() {
    let _g = GV_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    let _gv = FakeGv::start();
    let mut cam = camera::open(&format!("genicam:{GV_ID}")).unwrap();
    let s = cam
        .configure(&CameraConfig {
            frame_rate_hz: Some(30.0),
            pixel_format: Some(PixelFormat::Mono8),
            buffer_count: 16,
            ..CameraConfig::default()
        })
        .unwrap();
    assert!((s.frame_rate_hz - 30.0).abs() < 0.5, "{s:?}");
    let path = FramePath::start(
        cam,
        NoopProcessor,
        AcquireConfig {
            max_frames: Some(300),
            frame_timeout: Duration::from_secs(2),
            channel_capacity: 8,
            progress_every: None,
            ..AcquireConfig::default()
        },
        None,
    )
    .unwrap();
    let (cam, r) = path.wait();
    let cam = cam.unwrap();
    println!("{r}");
    assert_eq!(r.acquired, 300, "{r}");
    assert_eq!(r.processed, 300, "{r}");
    assert_eq!(r.dropped(), 0, "{r}");
    assert_eq!(r.frame_id_gaps, 0, "{r}");
    assert_eq!(r.camera_incomplete, 0, "{r}");
    assert_eq!(r.pool_exhausted, 0, "{r}");
    let c = cam.counters();
    assert_eq!(c.missing_packets + c.buffer_timeouts + c.size_mismatch, 0);
    // 300 frames at 30 fps take about 10 s.
    assert!(r.elapsed_s > 9.0 && r.elapsed_s < 13.0, "{r}");
}

#[test]
fn gv_software_trigger_gives_a_frame() {
    let _g = GV_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    let _gv = FakeGv::start();
    let mut cam = camera::open(&format!("genicam:{GV_ID}")).unwrap();
    cam.configure(&CameraConfig {
        trigger: TriggerMode::Software,
        buffer_count: 4,
        ..CameraConfig::default()
    })
    .unwrap();
    cam.start().unwrap();
    // Nothing comes without a trigger.
    assert!(matches!(
        cam.next_frame(Duration::from_millis(300)),
        Err(CameraError::Timeout { .. })
    ));
    for _ in 0..3 {
        let t = Instant::now();
        cam.software_trigger().unwrap();
        let f = cam.next_frame(Duration::from_secs(2)).unwrap();
        println!("trigger to frame: {:?}", t.elapsed());
        assert!(f.meta().width_px > 0);
    }
    cam.stop().unwrap();
}

#[test]
fn gv_device_loss_is_reported_and_acquisition_resumes() {
    let _g = GV_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    let mut gv = FakeGv::start();
    let mut cam = camera::open(&format!("genicam:{GV_ID}")).unwrap();
    cam.configure(&CameraConfig {
        frame_rate_hz: Some(30.0),
        buffer_count: 8,
        ..CameraConfig::default()
    })
    .unwrap();
    let path = FramePath::start(
        cam,
        NoopProcessor,
        AcquireConfig {
            frame_timeout: Duration::from_millis(500),
            reconnect_interval: Duration::from_millis(300),
            progress_every: None,
            ..AcquireConfig::default()
        },
        None,
    )
    .unwrap();
    let wait_for = |n: u64, secs: u64| {
        let t = Instant::now();
        while path.report().processed < n {
            if t.elapsed() > Duration::from_secs(secs) {
                let ev: Vec<_> = path.events().try_iter().collect();
                panic!(
                    "only {} frames; events {ev:?}\n{}",
                    path.report().processed,
                    path.report()
                );
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    };
    wait_for(10, 10);
    gv.kill();
    let lost = path
        .events()
        .recv_timeout(Duration::from_secs(15))
        .expect("device loss must be reported");
    match &lost {
        AcqEvent::DeviceLost(msg) => {
            assert!(msg.contains(GV_ID) && msg.contains("lost"), "{msg}")
        }
        other => panic!("expected DeviceLost, got {other:?}"),
    }
    let before = path.report().processed;
    let gv2 = FakeGv::start();
    let back = path
        .events()
        .recv_timeout(Duration::from_secs(20))
        .expect("acquisition must resume");
    assert!(matches!(back, AcqEvent::Reconnected(_)), "{back:?}");
    wait_for(before + 10, 10);
    let (_, r) = path.stop();
    println!("{r}");
    assert_eq!(r.device_lost, 1, "{r}");
    assert_eq!(r.reconnects, 1, "{r}");
    drop(gv2);
}
