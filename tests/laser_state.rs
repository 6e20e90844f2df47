//! Frames know their own laser state: a strobed run on libaravis's Fake camera (free-running
//! at 200 fps behind a software trigger made here, as its own trigger mode paces frames by
//! itself) and the laser controller emulated on a pty, with a missing, an extra and a late
//! frame injected between the camera and the frame path. Every frame processed carries the
//! laser state of the trigger that exposed it; the others are dropped and counted by cause.
#![cfg(feature = "genicam")]

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use threadgauge::acquire::{AcquireConfig, Exposure, FramePath, Processor};
use threadgauge::base::LaserState;
use threadgauge::driver::camera::genicam::{enable_fake_interface, enumerate};
use threadgauge::driver::camera::{
    self, ActiveSettings, Camera, CameraConfig, CameraCounters, CameraDescriptor, CameraError,
    Frame, LaserLine, PixelFormat, TriggerMode,
};
use threadgauge::driver::laser::{Emulator, EmulatorConfig, LaserConfig, LaserController};

/// Which host trigger really exposed a frame (by the camera's frame id).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Truth {
    /// The n-th software trigger of the host (1-based).
    Trigger(u64),
    /// An exposure the host never asked for.
    Extra,
}

/// The faults to inject, by host trigger ordinal.
#[derive(Debug, Clone, Copy)]
struct Faults {
    /// This trigger's frame never reaches the host.
    missing: u64,
    /// One more exposure, untriggered, follows this trigger's frame.
    extra: u64,
    /// This trigger's frame is held back and delivered after the next trigger.
    late: u64,
}

/// Wall-clock time, ns (the Fake camera stamps its frames on this clock).
fn wall_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// A triggered camera made of libaravis's Fake camera free-running at 200 fps: a software
/// trigger exposes the next frame the Fake camera makes after it (earlier ones are discarded
/// unseen), and faults are injected between it and the frame path. The truth of each frame
/// delivered is known by construction.
struct FaultyCamera {
    inner: Box<dyn Camera>,
    faults: Faults,
    /// Software triggers so far, and the wall time of the last one.
    triggers: u64,
    trigger_ns: u64,
    /// The trigger whose frame is still to come.
    awaiting: Option<u64>,
    truth: Arc<Mutex<HashMap<u64, Truth>>>,
    /// The late frame held back, and the extra frame to deliver next.
    held: Option<Frame>,
    extra_due: bool,
}

impl FaultyCamera {
    fn timeout(timeout: Duration) -> CameraError {
        std::thread::sleep(timeout);
        CameraError::Timeout {
            id: "faulty".into(),
            timeout_ms: timeout.as_millis() as u64,
        }
    }

    fn note(&self, f: &Frame, t: Truth) {
        self.truth.lock().unwrap().insert(f.meta().seq, t);
    }
}

impl Camera for FaultyCamera {
    fn id(&self) -> &str {
        self.inner.id()
    }
    fn descriptor(&self) -> CameraDescriptor {
        self.inner.descriptor()
    }
    fn configure(&mut self, config: &CameraConfig) -> Result<ActiveSettings, CameraError> {
        self.inner.configure(config)
    }
    fn settings(&self) -> ActiveSettings {
        self.inner.settings()
    }
    fn attach_laser(&mut self, laser: LaserLine) {
        self.inner.attach_laser(laser)
    }
    fn start(&mut self) -> Result<(), CameraError> {
        self.inner.start()
    }
    fn stop(&mut self) -> Result<(), CameraError> {
        self.inner.stop()
    }
    fn software_trigger(&mut self) -> Result<(), CameraError> {
        self.triggers += 1;
        self.trigger_ns = wall_ns();
        self.awaiting = Some(self.triggers);
        Ok(())
    }
    fn next_frame(&mut self, timeout: Duration) -> Result<Frame, CameraError> {
        if self.awaiting.is_some() {
            if let Some(f) = self.held.take() {
                // The late frame arrives now, after the next trigger went out.
                return Ok(f);
            }
        }
        if self.extra_due {
            // An exposure nobody triggered, right after the last frame.
            self.extra_due = false;
            let f = loop {
                match self.inner.next_frame(timeout) {
                    Ok(f) => break f,
                    Err(CameraError::PoolExhausted { .. }) => continue,
                    Err(e) => return Err(e),
                }
            };
            self.note(&f, Truth::Extra);
            return Ok(f);
        }
        let Some(n) = self.awaiting else {
            return Err(Self::timeout(timeout));
        };
        let t0 = Instant::now();
        let f = loop {
            let f = match self.inner.next_frame(timeout) {
                Ok(f) => f,
                // The free-running Fake camera overran its buffers while nobody was waiting:
                // frames before the trigger, of no concern to this one.
                Err(CameraError::PoolExhausted { .. }) => continue,
                Err(e) => return Err(e),
            };
            if f.meta().device_timestamp_ns.unwrap_or(0) >= self.trigger_ns {
                break f;
            }
            if t0.elapsed() > timeout {
                return Err(Self::timeout(Duration::ZERO));
            }
        };
        self.awaiting = None;
        self.note(&f, Truth::Trigger(n));
        if n == self.faults.missing {
            return Err(Self::timeout(timeout));
        }
        if n == self.faults.late {
            self.held = Some(f);
            return Err(Self::timeout(timeout));
        }
        if n == self.faults.extra {
            self.extra_due = true;
        }
        Ok(f)
    }
    fn reconnect(&mut self) -> Result<(), CameraError> {
        self.inner.reconnect()
    }
    fn counters(&self) -> CameraCounters {
        self.inner.counters()
    }
}

/// Records each processed frame's id and laser state.
struct Recorder(Arc<Mutex<Vec<(u64, LaserState)>>>);

impl Processor for Recorder {
    type Output = ();
    fn process(&mut self, frame: &Frame) {
        self.0
            .lock()
            .unwrap()
            .push((frame.meta().seq, frame.meta().laser));
    }
}

#[test]
fn missing_extra_and_late_frames_never_take_another_exposures_laser_state() {
    enable_fake_interface();
    let list = enumerate().unwrap();
    let fake = list
        .iter()
        .find(|d| d.id.starts_with("genicam:") && d.id.contains("Fake") && !d.id.contains("GV"))
        .unwrap_or_else(|| panic!("no Fake-interface camera in {list:?}"));
    let mut inner = camera::open(&fake.id).unwrap();
    inner
        .configure(&CameraConfig {
            exposure_us: Some(1000.0),
            pixel_format: Some(PixelFormat::Mono8),
            frame_rate_hz: Some(200.0),
            trigger: TriggerMode::FreeRun,
            buffer_count: 16,
            ..CameraConfig::default()
        })
        .unwrap();
    let truth = Arc::new(Mutex::new(HashMap::new()));
    let faults = Faults {
        missing: 4,
        extra: 7,
        late: 10,
    };
    let cam = FaultyCamera {
        inner,
        faults,
        triggers: 0,
        trigger_ns: 0,
        awaiting: None,
        truth: truth.clone(),
        held: None,
        extra_due: false,
    };
    // The strobes come from a real (emulated) controller: lit, except every third dark.
    let emu = Emulator::start(EmulatorConfig::default()).unwrap();
    let laser = Arc::new(
        LaserController::open_with(
            threadgauge::driver::laser::PortTarget::Path(emu.port_path()),
            LaserConfig {
                banner_timeout: Duration::from_millis(1000),
                ..LaserConfig::default()
            },
        )
        .unwrap(),
    );
    let strobes: Arc<Mutex<Vec<LaserState>>> = Arc::default();
    let hook_laser = laser.clone();
    let hook_strobes = strobes.clone();
    let mut ordinal = 0u64;
    let hook = Box::new(move |_k: u64| {
        // A strobed run at about 20 fps.
        std::thread::sleep(Duration::from_millis(50));
        ordinal += 1;
        let dark = ordinal.is_multiple_of(3);
        let sent = Instant::now();
        let count = hook_laser
            .trigger(0, if dark { 0 } else { 5000 })
            .map_err(|e| e.to_string())?;
        let state = if dark {
            LaserState::Off
        } else {
            LaserState::On
        };
        hook_strobes.lock().unwrap().push(state);
        Ok(Exposure {
            laser: state,
            trigger_count: Some(count),
            sent: Some(sent),
        })
    });
    let seen: Arc<Mutex<Vec<(u64, LaserState)>>> = Arc::default();
    let path = FramePath::start(
        Box::new(cam),
        Recorder(seen.clone()),
        AcquireConfig {
            max_frames: Some(12),
            frame_timeout: Duration::from_millis(400),
            software_trigger: true,
            ..AcquireConfig::default()
        },
        Some(hook),
    )
    .unwrap();
    let t0 = Instant::now();
    while !path.acquisition_finished() {
        assert!(t0.elapsed() < Duration::from_secs(60), "acquisition hangs");
        std::thread::sleep(Duration::from_millis(20));
    }
    let (_, report) = path.stop();
    let seen = seen.lock().unwrap().clone();
    let truth = truth.lock().unwrap().clone();
    let strobes = strobes.lock().unwrap().clone();
    println!("{report}");
    println!("processed {seen:?}");
    assert_eq!(seen.len(), 12, "12 frames matched and processed");
    for (seq, state) in &seen {
        match truth.get(seq) {
            Some(Truth::Trigger(n)) => {
                let want = strobes[(*n - 1) as usize];
                assert_eq!(
                    *state, want,
                    "frame {seq} of trigger {n} labelled {state:?}, was {want:?}"
                );
            }
            other => panic!("frame {seq} processed though it was {other:?}"),
        }
    }
    // The injected faults, each counted by its cause: the missing frame and the late one's
    // first wait are triggers without a frame; the late frame and the extra one are stale.
    assert_eq!(report.missing_frames, 2, "{report}");
    assert_eq!(report.unmatched_stale, 2, "{report}");
    assert_eq!(report.unmatched_unexpected, 0, "{report}");
    assert_eq!(report.trigger_count_jumps, 0, "{report}");
    drop(laser);
}
