//! The `sim` camera serves the digital twin's reference scene and honours the laser state.

use std::time::Duration;
use threadgauge::base::LaserState;
use threadgauge::driver::camera::LaserLine;

fn open(
    id: &str,
) -> Result<Box<dyn threadgauge::driver::camera::Camera>, threadgauge::driver::camera::CameraError>
{
    threadgauge::app::cameras::registry().open(id)
}

#[test]
fn sim_camera_renders_laser_profiles_and_dark_frames() {
    let mut cam = open("sim").expect("the sim camera opens without hardware");
    let laser = LaserLine::new(LaserState::On);
    cam.attach_laser(laser.clone());
    cam.start().expect("start");

    let lit = cam
        .next_frame(Duration::from_secs(30))
        .expect("a lit frame");
    let meta = *lit.meta();
    assert_eq!((meta.width_px, meta.height_px), (1440, 1080));
    assert_eq!(meta.laser, LaserState::On);
    let px = lit.bytes();
    let bright = px.iter().filter(|&&v| v > 120).count();
    // Eight laser profiles of a few hundred pixels each, a few pixels wide.
    assert!(
        (1_000..100_000).contains(&bright),
        "expected laser lines, found {bright} bright pixels"
    );
    drop(lit);

    laser.set(LaserState::Off);
    let dark = cam
        .next_frame(Duration::from_secs(30))
        .expect("a dark frame");
    assert_eq!(dark.meta().laser, LaserState::Off);
    assert!(dark.meta().seq > meta.seq);
    let max = dark.bytes().iter().copied().max().unwrap_or(0);
    assert!(max < 20, "laser-off frame has a pixel at {max} DN");
    cam.stop().expect("stop");
}

#[test]
fn sim_camera_in_hardware_trigger_mode_exposes_on_each_edge_with_its_light() {
    use threadgauge::driver::camera::{
        CameraConfig, CameraError, TriggerEdge, TriggerInput, TriggerMode,
    };
    let mut cam = open("sim").expect("the sim camera opens without hardware");
    cam.configure(&CameraConfig {
        trigger: TriggerMode::Hardware {
            line: "Line0".into(),
            edge: TriggerEdge::Rising,
        },
        buffer_count: 2,
        ..CameraConfig::default()
    })
    .expect("hardware trigger mode");
    let input = TriggerInput::default();
    cam.attach_trigger_input(input.clone())
        .expect("the sim camera takes a trigger input");
    // The laser line says on; the edge's light decides what the exposure saw.
    cam.attach_laser(LaserLine::new(LaserState::On));
    cam.start().expect("start");
    assert!(
        matches!(
            cam.next_frame(Duration::from_millis(50)),
            Err(CameraError::Timeout { .. })
        ),
        "no edge, no frame"
    );
    input.fire(LaserState::Off);
    let dark = cam
        .next_frame(Duration::from_secs(5))
        .expect("a frame per edge");
    assert_eq!(dark.meta().laser, LaserState::Off);
    let max = dark.bytes().iter().copied().max().unwrap_or(0);
    assert!(max < 20, "edge with the laser off gave a pixel at {max} DN");
    drop(dark);
    input.fire(LaserState::On);
    let lit = cam
        .next_frame(Duration::from_secs(30))
        .expect("a frame per edge");
    assert_eq!(lit.meta().laser, LaserState::On);
    let bright = lit.bytes().iter().filter(|&&v| v > 120).count();
    assert!(
        bright > 1_000,
        "lit exposure shows laser lines ({bright} bright pixels)"
    );
    cam.stop().expect("stop");
}

/// A renderer that renders only when the test lets it: frame `seq` is filled with `seq + 10`.
struct Gated {
    go: crossbeam_channel::Receiver<()>,
}

impl threadgauge::sim::camera::SimRenderer for Gated {
    fn size(&self) -> (u32, u32) {
        (8, 4)
    }
    fn render_lit(
        &mut self,
        seq: u64,
        _format: threadgauge::driver::camera::PixelFormat,
        dst: &mut [u8],
    ) {
        let _ = self.go.recv();
        dst.fill(seq as u8 + 10);
    }
}

/// The twin renders off the caller's thread: a frame still rendering makes `next_frame` time
/// out (and come back later, not lost), `stop` does not wait for it, and after a restart the
/// frame of the earlier start is discarded, not delivered.
#[test]
fn sim_camera_stops_without_waiting_for_the_frame_in_the_renderer() {
    use threadgauge::driver::camera::{Camera, CameraError};
    use threadgauge::sim::camera::{SimCamera, SimOptions};
    let (go, gate) = crossbeam_channel::unbounded();
    let mut cam = SimCamera::new(SimOptions {
        renderer: Some(Box::new(Gated { go: gate })),
        frame_rate_hz: 0.0,
        ..SimOptions::default()
    })
    .expect("sim camera");
    cam.start().expect("start");
    // Frame 0 is in the renderer, which waits: the call times out, and so does the next.
    for _ in 0..2 {
        match cam.next_frame(Duration::from_millis(20)) {
            Err(CameraError::Timeout { .. }) => {}
            other => panic!("expected a timeout while rendering, got {other:?}"),
        }
    }
    go.send(()).expect("release frame 0");
    let f = cam
        .next_frame(Duration::from_secs(10))
        .expect("frame 0 once rendered");
    assert_eq!(f.meta().seq, 0);
    assert!(f.bytes().iter().all(|&v| v == 10), "frame 0's pixels");
    drop(f);

    // Frame 1 starts rendering; the camera is stopped while it does (stop returns at once:
    // the renderer is still blocked) and started again.
    assert!(matches!(
        cam.next_frame(Duration::from_millis(20)),
        Err(CameraError::Timeout { .. })
    ));
    cam.stop().expect("stop while a frame renders");
    cam.start().expect("start again");
    go.send(()).expect("release frame 1");
    go.send(()).expect("release frame 2");
    let f = cam
        .next_frame(Duration::from_secs(10))
        .expect("a frame of the new start");
    assert_eq!(f.meta().seq, 2, "frame 1 belonged to the earlier start");
    assert!(f.bytes().iter().all(|&v| v == 12), "frame 2's pixels");
    assert_eq!(cam.counters().delivered, 2);
}
