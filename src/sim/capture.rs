//! Writing simulated captures: frames, manifest, truth.json and calib.json (the rig's exact
//! calibration from `optics::true_calibration`).

use super::render::Simulator;
use crate::capture::{CameraInfo, CaptureError, CaptureWriter, FrameRecord, LaserState, Manifest};
use std::path::Path;

/// Laser state over a simulated capture.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LaserMode {
    /// Laser on in every frame.
    On,
    /// Laser off in every frame (ambient light only).
    Off,
    /// On in even frames, off in odd ones (for background subtraction).
    Alternate,
}

impl LaserMode {
    /// Whether the laser is on in frame `seq`.
    pub fn is_on(self, seq: u64) -> bool {
        match self {
            LaserMode::On => true,
            LaserMode::Off => false,
            LaserMode::Alternate => seq.is_multiple_of(2),
        }
    }
}

/// Simulated frame period, microseconds (30 frames per second).
pub const FRAME_PERIOD_US: u64 = 33_333;

/// Renders `frames` frames into a new capture directory `dir`; calls `progress(seq)` after each.
pub fn write_capture(
    sim: &Simulator,
    dir: &Path,
    frames: u64,
    laser: LaserMode,
    mut progress: impl FnMut(u64),
) -> Result<Manifest, CaptureError> {
    let rig = sim.rig();
    let manifest = Manifest {
        format_version: crate::capture::CAPTURE_FORMAT_VERSION,
        source: "simulate".into(),
        created: crate::capture::now_iso8601(),
        rig: Some(rig.clone()),
        camera: CameraInfo {
            id: "sim".into(),
            width_px: rig.camera.width_px,
            height_px: rig.camera.height_px,
            bit_depth: rig.camera.bit_depth,
            exposure_us: sim.options().exposure_us,
            gain_db: 0.0,
        },
        thread: Some(sim.thread().spec.form.name().to_string()),
        target: None,
        frames: Vec::new(),
        frames_failed: 0,
        complete: false,
    };
    let mut writer = CaptureWriter::create(dir, manifest)?;
    writer.write_json("calib.json", &crate::optics::true_calibration(rig))?;
    let mut truths = Vec::new();
    for seq in 0..frames {
        let on = laser.is_on(seq);
        let (img, truth) = sim.render_frame(seq, on);
        let record = FrameRecord {
            seq,
            file: String::new(),
            timestamp_us: seq * FRAME_PERIOD_US,
            device_timestamp_ns: Some(seq * FRAME_PERIOD_US * 1000),
            exposure_us: sim.options().exposure_us,
            laser: if on { LaserState::On } else { LaserState::Off },
            probe_rotation_deg: Some(sim.pose(seq).rotation_deg),
        };
        writer.add_frame(&img, record)?;
        truths.push(truth);
        progress(seq);
    }
    writer.write_json("truth.json", &sim.truth(truths))?;
    writer.finish()
}
