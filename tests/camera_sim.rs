//! The `sim` camera serves the digital twin's reference scene and honours the laser state.

use std::time::Duration;
use threadgauge::capture::LaserState;
use threadgauge::driver::camera::{open, LaserLine};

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
