//! Writing simulated captures: frames, manifest, truth.jsonl (streamed: the capture-level
//! truth at the start, one line per frame) and calib.json (the rig's exact
//! calibration from `optics::true_calibration`, as built: prism face errors included); for a
//! setting ring also ring.json (the ring and its axis in the probe frame per frame).

use super::render::Simulator;
use crate::base::LaserState;
use crate::capture::{CameraInfo, CaptureError, CaptureWriter, FrameRecord, Manifest};
use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// `ring.json` of a simulated setting-ring capture: what the twin rendered.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RingTruth {
    /// Bore diameter, mm.
    pub diameter_mm: f64,
    /// Bore length, mm.
    pub length_mm: f64,
    /// The ring's axis per frame, in manifest order.
    pub frames: Vec<RingFrameTruth>,
}

/// The ring's axis in one frame, in the probe frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RingFrameTruth {
    /// Sequence number of the frame.
    pub seq: u64,
    /// A point of the axis (the centre of the ring's front face), probe frame, mm.
    pub axis_point_mm: [f64; 3],
    /// Unit direction of the axis, probe frame.
    pub axis_direction: [f64; 3],
}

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

/// The manifest of a simulated thread or ring capture of `sim` (no frames yet).
pub(crate) fn thread_manifest(sim: &Simulator) -> Manifest {
    let rig = sim.rig();
    let camera = CameraInfo {
        id: "sim".into(),
        width_px: rig.camera.width_px,
        height_px: rig.camera.height_px,
        bit_depth: rig.camera.bit_depth,
        exposure_us: sim.options().exposure_us,
        gain_db: 0.0,
    };
    Manifest {
        rig: Some(rig.clone()),
        thread: match sim.ring() {
            Some(_) => None,
            None => Some(sim.thread().spec.form.name().to_string()),
        },
        target: sim.ring().map(|r| {
            crate::calib::faces::SettingRingSpec {
                diameter_mm: r.diameter_mm,
                length_mm: Some(r.length_mm),
            }
            .to_target_toml()
        }),
        ..Manifest::new("simulate", camera)
    }
}

/// Renders `frames` frames into a new capture directory `dir`; calls `progress(seq)` after each.
pub fn write_capture(
    sim: &Simulator,
    dir: &Path,
    frames: u64,
    laser: LaserMode,
    mut progress: impl FnMut(u64),
) -> Result<Manifest, CaptureError> {
    let manifest = thread_manifest(sim);
    let rig = sim.rig();
    let mut writer = CaptureWriter::create(dir, manifest)?;
    writer.write_json("calib.json", &crate::optics::true_calibration(rig))?;
    let mut truth = writer.create_log(crate::capture::TRUTH_LOG)?;
    truth.append(&sim.truth(Vec::new()).header())?;
    for seq in 0..frames {
        let on = laser.is_on(seq);
        let (img, frame_truth) = sim.render_frame(seq, on);
        let record = FrameRecord {
            seq,
            file: String::new(),
            timestamp_us: seq * FRAME_PERIOD_US,
            device_timestamp_ns: Some(seq * FRAME_PERIOD_US * 1000),
            exposure_us: sim.options().exposure_us,
            laser: if on { LaserState::On } else { LaserState::Off },
            probe_rotation_deg: Some(sim.pose(seq).rotation_deg),
            stage: None,
        };
        writer.add_frame(&img, record)?;
        truth.append(&frame_truth)?;
        progress(seq);
    }
    truth.sync()?;
    if let Some(r) = sim.ring() {
        let frames = (0..frames)
            .map(|seq| {
                let probe_from_ring = sim.pose(seq).pipe_from_probe().inverse();
                let o = probe_from_ring * Point3::origin();
                let d = probe_from_ring * Vector3::z();
                RingFrameTruth {
                    seq,
                    axis_point_mm: [o.x, o.y, o.z],
                    axis_direction: [d.x, d.y, d.z],
                }
            })
            .collect();
        let truth = RingTruth {
            diameter_mm: r.diameter_mm,
            length_mm: r.length_mm,
            frames,
        };
        writer.write_json("ring.json", &truth)?;
    }
    writer.finish()
}
