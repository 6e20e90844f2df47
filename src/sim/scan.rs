//! Scans: the twin's probe carried along a whole box by the twin's stage ([`super::stage`]),
//! rendered at successive stage positions (several frames per position, turned between them)
//! into one capture whose frames carry their stage position and whose truth carries the
//! carriage's true pose per frame and the connection's exact figures.
//!
//! Stage travel `s` places the prism base plane at pipe z = `home_mm + s` (the carriage's true
//! travel, stage errors included); `home_mm` is where the prism base sits at travel 0,
//! [`HOME_PRISM_Z_MM`] by default (the box face plane). docs/twin-connection.md.

use super::capture::{thread_manifest, LaserMode, FRAME_PERIOD_US};
use super::render::{SimError, Simulator};
use super::stage::{Approach, StageErrors};
use super::surface::ProbePose;
use crate::base::connection::ConnectionFigures;
use crate::base::stage::{CarriagePose, StagePosition};
use crate::base::LaserState;
use crate::capture::{CaptureError, CaptureWriter, FrameRecord, Manifest, ScanInfo};
use crate::thread::connection_form::connection_figures;
use std::path::Path;

/// Pipe z of the prism base plane at stage travel 0 (home), mm: the box face plane.
pub const HOME_PRISM_Z_MM: f64 = 0.0;

/// Resolution of the twin's open-loop stepper, mm per step (a 2 mm lead screw, 200 full steps
/// with 4 microsteps per turn) [U]: what it reports is the commanded travel in whole steps.
pub const STAGE_STEP_MM: f64 = 0.0025;

/// Overlap of successive views in a full scan, pitches: a whole tooth in common needs its
/// period seen in both frames, so one tooth of overlap is two pitches of view.
pub const FULL_SCAN_OVERLAP_PITCHES: f64 = 2.0;

/// Margin past the box face and past the end of the thread a full scan covers, mm.
pub const FULL_SCAN_MARGIN_MM: f64 = 1.0;

/// Errors of a scan.
#[derive(Debug, thiserror::Error)]
pub enum ScanError {
    /// The scan's layout is impossible.
    #[error("scan: {0}")]
    Invalid(String),
    /// The renderer refused.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// Writing the capture failed.
    #[error(transparent)]
    Capture(#[from] CaptureError),
}

/// Which stage positions a scan visits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ScanRange {
    /// From `from_mm` to `to_mm` (inclusive, either direction) every `step_mm` of travel.
    Travel {
        /// First position, mm of travel.
        from_mm: f64,
        /// Last position, mm of travel.
        to_mm: f64,
        /// Distance between positions, mm (positive).
        step_mm: f64,
    },
    /// The whole threaded length from the box face to the end of the thread, with the largest
    /// step that keeps one tooth of overlap per face ([`plan`]).
    Full,
}

/// How a scan is made.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScanOptions {
    /// The positions.
    pub range: ScanRange,
    /// Frames rendered at each position.
    pub frames_per_position: u32,
    /// Probe rotation about its axis between the frames of one position, degrees (frame j of
    /// every position is turned j times this).
    pub rotate_deg_per_frame: f64,
    /// The stage's errors.
    pub stage: StageErrors,
    /// Pipe z of the prism base plane at travel 0, mm.
    pub home_mm: f64,
    /// The stage's step, mm (the reported position is the commanded one in whole steps).
    pub stage_step_mm: f64,
    /// Laser state of the frames.
    pub laser: LaserMode,
    /// Azimuth along which the truth's connection figures are computed, degrees.
    pub truth_azimuth_deg: f64,
}

impl Default for ScanOptions {
    /// A full scan, one frame per position, a perfect stage, home at the box face.
    fn default() -> ScanOptions {
        ScanOptions {
            range: ScanRange::Full,
            frames_per_position: 1,
            rotate_deg_per_frame: 0.0,
            stage: StageErrors::default(),
            home_mm: HOME_PRISM_Z_MM,
            stage_step_mm: STAGE_STEP_MM,
            laser: LaserMode::On,
            truth_azimuth_deg: 0.0,
        }
    }
}

/// The stage positions of a scan and what decided them.
#[derive(Debug, Clone, PartialEq)]
pub struct ScanPlan {
    /// Commanded positions in visiting order, mm of travel.
    pub positions_mm: Vec<f64>,
    /// Step between positions, mm.
    pub step_mm: f64,
    /// Axial window of wall every face sees on a smooth bore, relative to the prism base
    /// plane (pipe z minus the base's z), mm: `[near, far]`.
    pub view_mm: [f64; 2],
    /// Shortest axial extent one face sees, mm.
    pub face_view_mm: f64,
    /// Axial overlap of successive positions per face, mm (`face_view_mm - step_mm`).
    pub overlap_mm: f64,
}

/// The axial window of wall each face sees, relative to the prism base plane, `[near, far]`
/// (the intersection over faces and over the crest and root radii at mid-thread), and the
/// shortest per-face extent, mm.
pub fn visible_window(sim: &Simulator) -> Result<([f64; 2], f64), ScanError> {
    let probe = sim.probe();
    let th = sim.thread();
    let mid = match th.connection_wall() {
        Some(c) => 0.5 * c.geometry.full_crest_end_mm,
        None => 0.5 * th.length_mm,
    };
    let radii = [
        th.crest_radius_mm(mid),
        th.crest_radius_mm(mid) + th.thread_height_mm(),
    ];
    let h = probe.prism.h_mm;
    let mut window = [f64::MIN, f64::MAX];
    let mut shortest = f64::MAX;
    for face in 0..4u8 {
        if probe.laser_plane(face).is_none() {
            continue;
        }
        for r in radii {
            let z = probe.visible_axial_range(face, r, 0.02).ok_or_else(|| {
                ScanError::Invalid(format!(
                    "face {face} sees no lit wall on a {:.2} mm bore",
                    2.0 * r
                ))
            })?;
            window = [window[0].max(z[0] - h), window[1].min(z[1] - h)];
            shortest = shortest.min(z[1] - z[0]);
        }
    }
    if window[1] <= window[0] || window[0].is_nan() || window[1].is_nan() {
        return Err(ScanError::Invalid(
            "the faces share no axial window of wall".into(),
        ));
    }
    Ok((window, shortest))
}

/// The positions of a scan of `sim`'s thread with `opts`.
pub fn plan(sim: &Simulator, opts: &ScanOptions) -> Result<ScanPlan, ScanError> {
    let (view, face_view) = visible_window(sim)?;
    let pitch = sim.thread().spec.pitch_mm;
    let (positions, step) = match opts.range {
        ScanRange::Travel {
            from_mm,
            to_mm,
            step_mm,
        } => {
            if !(from_mm.is_finite()
                && to_mm.is_finite()
                && from_mm.abs() < 1e4
                && to_mm.abs() < 1e4)
            {
                return Err(ScanError::Invalid(format!(
                    "positions {from_mm}:{to_mm}: expected finite travel within 10 m"
                )));
            }
            if !(step_mm.is_finite() && step_mm > 0.0) {
                return Err(ScanError::Invalid(format!(
                    "step {step_mm} mm: expected a positive step"
                )));
            }
            let n = ((to_mm - from_mm).abs() / step_mm + 1e-9).floor() as usize + 1;
            if n > 10_000 {
                return Err(ScanError::Invalid(format!(
                    "{from_mm}:{to_mm}:{step_mm} makes {n} positions: expected at most 10000"
                )));
            }
            let dir = if to_mm >= from_mm { 1.0 } else { -1.0 };
            let p = (0..n).map(|k| from_mm + dir * step_mm * k as f64).collect();
            (p, step_mm)
        }
        ScanRange::Full => {
            let th = sim.thread();
            let c = th.connection_wall().ok_or_else(|| {
                ScanError::Invalid("a full scan needs a whole box (a connection model)".into())
            })?;
            // One whole tooth in common per face: a crest counts only where a frame sees
            // its whole period, so successive views overlap by the tooth plus a pitch
            // (docs/measurement.md, registration).
            let step = ((face_view - FULL_SCAN_OVERLAP_PITCHES * pitch) * 100.0).floor() / 100.0;
            if step <= 0.0 {
                return Err(ScanError::Invalid(format!(
                    "each face sees {face_view:.2} mm: less than {FULL_SCAN_OVERLAP_PITCHES} \
                     pitches ({:.3} mm) to overlap",
                    FULL_SCAN_OVERLAP_PITCHES * pitch
                )));
            }
            // Window [home + s + view0, home + s + view1] from just before the face to just
            // past the end of the thread.
            // The first position in whole hundredths of a millimetre.
            let s0 = ((-FULL_SCAN_MARGIN_MM - opts.home_mm - view[0]) * 100.0).floor() / 100.0;
            let s1 = c.thread_end_mm() + FULL_SCAN_MARGIN_MM - opts.home_mm - view[1];
            let n = ((s1 - s0) / step).ceil().max(0.0) as usize + 1;
            ((0..n).map(|k| s0 + step * k as f64).collect(), step)
        }
    };
    Ok(ScanPlan {
        positions_mm: positions,
        step_mm: step,
        view_mm: view,
        face_view_mm: face_view,
        overlap_mm: face_view - step,
    })
}

/// What an open-loop stepper reports after a move to `commanded_mm`: the travel in whole
/// steps of `step_mm` (the commanded travel itself for a step of 0).
pub fn reported_mm(commanded_mm: f64, step_mm: f64) -> f64 {
    if step_mm > 0.0 {
        (commanded_mm / step_mm).round() * step_mm
    } else {
        commanded_mm
    }
}

/// The carriage's true pose in the pipe frame: the stage's pose plus the rig's static
/// placement offset and tilt (the mount), as written to `FrameTruth.carriage`.
pub fn true_carriage(sim: &Simulator, stage: &CarriagePose) -> CarriagePose {
    let p = &sim.rig().placement;
    CarriagePose {
        axial_mm: stage.axial_mm,
        offset_x_mm: p.radial_offset_mm + stage.offset_x_mm,
        offset_y_mm: stage.offset_y_mm,
        tilt_x_deg: stage.tilt_x_deg,
        tilt_y_deg: p.tilt_deg + stage.tilt_y_deg,
    }
}

/// The probe's pose for a true carriage pose (from [`true_carriage`]), turned `rotation_deg`.
pub fn probe_pose(
    sim: &Simulator,
    carriage: &CarriagePose,
    home_mm: f64,
    rotation_deg: f64,
) -> ProbePose {
    ProbePose {
        axial_position_mm: home_mm + carriage.axial_mm,
        prism_base_z_mm: sim.rig().prism.height_mm,
        radial_offset_mm: carriage.offset_x_mm,
        tilt_deg: carriage.tilt_y_deg,
        rotation_deg,
        offset_y_mm: carriage.offset_y_mm,
        tilt_x_deg: carriage.tilt_x_deg,
    }
}

/// What [`render_scan`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct ScanSummary {
    /// The positions visited.
    pub plan: ScanPlan,
    /// Frames written.
    pub frames: u64,
    /// The connection's figures written to the truth (None for a thread without a box).
    pub connection: Option<ConnectionFigures>,
    /// The finished capture's manifest.
    pub manifest: Manifest,
}

/// Renders a scan of `sim`'s thread into a new capture directory `dir`: every frame with its
/// `StagePosition` (commanded, reported in whole stage steps), every truth line with the
/// carriage's true pose, the truth header with the connection's figures. Frames are rendered
/// in parallel batches and written in order; `progress(done, total)` after each.
pub fn render_scan(
    sim: &Simulator,
    opts: &ScanOptions,
    dir: &Path,
    mut progress: impl FnMut(u64, u64),
) -> Result<ScanSummary, ScanError> {
    if opts.frames_per_position == 0 || opts.frames_per_position > 1000 {
        return Err(ScanError::Invalid(format!(
            "{} frames per position: expected 1 to 1000",
            opts.frames_per_position
        )));
    }
    if !(opts.rotate_deg_per_frame.is_finite() && opts.rotate_deg_per_frame.abs() <= 360.0) {
        return Err(ScanError::Invalid(format!(
            "rotation {} deg per frame: expected -360 to 360",
            opts.rotate_deg_per_frame
        )));
    }
    if !(opts.home_mm.is_finite() && opts.stage_step_mm >= 0.0 && opts.stage_step_mm < 10.0) {
        return Err(ScanError::Invalid(format!(
            "home {} mm, stage step {} mm: expected a finite home and a step of 0 to 10 mm",
            opts.home_mm, opts.stage_step_mm
        )));
    }
    let st = &opts.stage;
    for (name, v, max) in [
        ("backlash (mm)", st.backlash_mm, 5.0),
        ("step error (mm)", st.step_error_mm, 1.0),
        ("run-out (mm)", st.runout_mm, 5.0),
        ("wobble (deg)", st.wobble_deg, 3.0),
    ] {
        if !(v.is_finite() && (0.0..=max).contains(&v)) {
            return Err(ScanError::Invalid(format!(
                "stage {name} = {v}: expected 0 to {max}"
            )));
        }
    }
    if !(st.straightness_period_mm.is_finite() && st.straightness_period_mm >= 1.0) {
        return Err(ScanError::Invalid(format!(
            "stage straightness period {} mm: expected 1 mm or more",
            st.straightness_period_mm
        )));
    }
    let plan = plan(sim, opts)?;
    let first = match plan.positions_mm.first() {
        Some(&s) if s < 0.0 => Approach::FromAbove,
        _ => Approach::FromBelow,
    };
    let carriages: Vec<CarriagePose> = opts
        .stage
        .poses(&plan.positions_mm, first)
        .iter()
        .map(|c| true_carriage(sim, c))
        .collect();
    let fpp = opts.frames_per_position as u64;
    let total = plan.positions_mm.len() as u64 * fpp;
    if total > 100_000 {
        return Err(ScanError::Invalid(format!(
            "{total} frames: expected at most 100000"
        )));
    }
    let connection = connection_figures(sim.thread(), opts.truth_azimuth_deg);
    let manifest = Manifest {
        scan: Some(ScanInfo {
            stage: "sim".into(),
            positions_mm: plan.positions_mm.clone(),
            frames_per_position: opts.frames_per_position,
            probe_origin_at_home_mm: Some(opts.home_mm - sim.rig().prism.height_mm),
            stopped: None,
        }),
        ..thread_manifest(sim)
    };
    let mut writer = CaptureWriter::create(dir, manifest)?;
    writer.write_json("calib.json", &crate::optics::true_calibration(sim.rig()))?;
    let mut truth_log = writer.create_log(crate::capture::TRUTH_LOG)?;
    let mut header = sim.truth(Vec::new());
    header.connection = connection.clone();
    truth_log.append(&header.header())?;
    let frame = |seq: u64| {
        let index = (seq / fpp) as usize;
        let j = seq % fpp;
        let rotation = opts.rotate_deg_per_frame * j as f64;
        let pose = probe_pose(sim, &carriages[index], opts.home_mm, rotation);
        (index, rotation, pose)
    };
    let batch = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
        .clamp(1, 4) as u64;
    let mut seq0 = 0;
    while seq0 < total {
        let n = batch.min(total - seq0);
        let rendered = crate::base::par::map(n as usize, sim.options().threads == 1, |i| {
            let seq = seq0 + i as u64;
            let (_, _, pose) = frame(seq);
            sim.render_frame_at(seq, &pose, opts.laser.is_on(seq))
        });
        for (i, (img, mut t)) in rendered.into_iter().enumerate() {
            let seq = seq0 + i as u64;
            let (index, rotation, _) = frame(seq);
            let commanded = plan.positions_mm[index];
            let on = opts.laser.is_on(seq);
            let record = FrameRecord {
                seq,
                file: String::new(),
                timestamp_us: seq * FRAME_PERIOD_US,
                device_timestamp_ns: Some(seq * FRAME_PERIOD_US * 1000),
                exposure_us: sim.options().exposure_us,
                laser: if on { LaserState::On } else { LaserState::Off },
                probe_rotation_deg: Some(rotation),
                stage: Some(StagePosition {
                    index: index as u32,
                    commanded_mm: commanded,
                    reported_mm: Some(reported_mm(commanded, opts.stage_step_mm)),
                }),
            };
            t.carriage = Some(carriages[index]);
            writer.add_frame(&img, record)?;
            truth_log.append(&t)?;
            progress(seq + 1, total);
        }
        seq0 += n;
    }
    truth_log.sync()?;
    let manifest = writer.finish()?;
    Ok(ScanSummary {
        plan,
        frames: total,
        connection,
        manifest,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_open_loop_stepper_reports_whole_steps() {
        assert!((reported_mm(10.0011, 0.0025) - 10.0).abs() < 1e-12);
        assert!((reported_mm(10.0013, 0.0) - 10.0013).abs() < 1e-12);
        assert!((reported_mm(-0.0038, 0.0025) + 0.005).abs() < 1e-12);
    }
}
