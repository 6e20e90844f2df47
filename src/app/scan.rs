//! Axial scans of a whole connection: the per-frame results of a scan capture turned into the
//! walls and sections [`crate::thread::connection`] stitches, the connection's result with its
//! comparison to a simulated capture's truth, and the stitched surface as a PLY point cloud.

use crate::app::error::AppError;
use crate::base::connection::{ConnectionFigures, ZValue, ZWindow};
use crate::base::stage::StagePosition;
use crate::thread::connection::{
    stitch, CalibrationHealth, ConnectionResult, SectionObs, StitchOptions, WallObs,
};
pub use crate::thread::params::ElementVerdict;
use crate::thread::params::ThreadNominal;
use crate::vision::pipeline::{FrameResult, Pipeline};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The connection part of a scan's summary: the stitched result and, with `--truth`, its
/// errors against the capture's truth.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConnectionReport {
    /// The result (the truth's keys, plus verdicts, uncertainties, teeth, registration).
    #[serde(flatten)]
    pub result: ConnectionResult,
    /// With `--truth`: measured minus true, per element.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<ConnectionErrors>,
}

/// Measured minus true figures of a connection (a simulated scan with `--truth`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ConnectionErrors {
    /// Per measured 1 in lead window matched to a true one (by overlap): measured - true, mm.
    pub lead_1in: Vec<ZWindow>,
    /// Largest |error| over the lead windows, mm.
    pub lead_1in_max_abs_mm: Option<f64>,
    /// Cumulative lead error, mm.
    pub cumulative_lead_mm: Option<f64>,
    /// Taper over the full-crest length, mm/m.
    pub taper_mm_per_m: Option<f64>,
    /// Per 1 in taper interval, mm/m.
    pub taper_1in: Vec<ZWindow>,
    /// Largest |error| over the taper intervals, mm/m.
    pub taper_1in_max_abs_mm_per_m: Option<f64>,
    /// RMS of the per-tooth height errors (measured teeth matched to true ones), mm.
    pub thread_height_rms_mm: Option<f64>,
    /// Largest |error| of a pitch diameter (truth interpolated at the measured z), mm.
    pub pitch_diameter_max_abs_mm: Option<f64>,
    /// Mean pitch diameter error (a constant offset), mm.
    pub pitch_diameter_mean_mm: Option<f64>,
    /// Ovality, mm.
    pub ovality_mm: f64,
    /// Full-crest length, mm.
    pub full_crest_length_mm: f64,
    /// Each true defect: the nearest measured anomaly's offset (dz mm, dazimuth deg), or None
    /// when none lies within 5 mm and 45 deg.
    pub defects: Vec<Option<[f64; 2]>>,
    /// Measured anomalies with no true defect within 5 mm and 45 deg.
    pub false_anomalies: usize,
}

/// A 3D profile of one frame kept for the stitched PLY.
struct KeptProfile {
    face: u8,
    position: u32,
    stage_mm: f64,
    rotation_deg: f64,
    points: Vec<[f64; 3]>,
}

/// Collects a scan's frames as they are measured and stitches them at the end.
pub struct ScanCollector {
    walls: Vec<WallObs>,
    sections: Vec<SectionObs>,
    profiles: Vec<KeptProfile>,
    keep_points: bool,
    origin_mm: f64,
    expected_positions: Option<u32>,
    calibration: CalibrationHealth,
}

impl ScanCollector {
    /// A collector; `origin_mm` is the pipe z of the probe frame's origin at stage travel 0
    /// (0 when unknown: z is then travel from home); `keep_points` keeps the 3D profiles for
    /// [`ScanCollector::write_ply`].
    pub fn new(origin_mm: f64, expected_positions: Option<u32>, keep_points: bool) -> Self {
        ScanCollector {
            walls: Vec::new(),
            sections: Vec::new(),
            profiles: Vec::new(),
            keep_points,
            origin_mm,
            expected_positions,
            calibration: CalibrationHealth::default(),
        }
    }

    /// Frames added so far with a wall.
    pub fn walls(&self) -> usize {
        self.walls.len()
    }

    /// Adds one measured frame at `stage` (probe turned by `rotation_deg` about its axis).
    pub fn add(
        &mut self,
        frame: u64,
        stage: &StagePosition,
        rotation_deg: Option<f64>,
        res: &FrameResult,
        pipe: &Pipeline,
    ) {
        let stage_mm = stage.reported_mm.unwrap_or(stage.commanded_mm) + self.origin_mm;
        let rot = rotation_deg.unwrap_or(0.0);
        // No command sets the pipeline's limits: they are the defaults of docs/measurement.md.
        let (c, l) = (
            &res.calibration,
            crate::vision::calcheck::CalibCheckLimits::default(),
        );
        self.calibration.add(
            c.faces,
            c.plane_residual_um,
            c.axis_offset_mm,
            c.axis_angle_deg,
            c.suspect,
            [l.plane_residual_um, l.axis_offset_mm, l.axis_angle_deg],
        );
        for sec in &res.sections {
            for (wall, &face) in sec.walls.iter().zip(&sec.faces) {
                let pts = pipe.profile(face);
                let (sx, sy) = pts
                    .iter()
                    .fold((0.0, 0.0), |(x, y), p| (x + p[0], y + p[1]));
                let azimuth = sy.atan2(sx).to_degrees() + rot;
                self.walls.push(WallObs {
                    position: stage.index,
                    frame,
                    face,
                    azimuth_deg: azimuth,
                    stage_mm,
                    tooth_z_mm: wall.tooth_z_mm.to_vec(),
                    tooth_height_mm: wall.tooth_height_mm.to_vec(),
                    tooth_crest_offset_mm: wall.tooth_crest_offset_mm.to_vec(),
                    deviation_z_mm: wall.deviation_z_mm.to_vec(),
                    deviation_mm: wall.deviation_mm.to_vec(),
                    rms_um: wall.rms_um,
                });
            }
            // The pitch line of API's round threads is the sharp V's centre line (where
            // thread and groove are equally wide), not midway between the truncated crest and
            // root: their truncations differ (0.003 in for 8- and 10-round).
            let z_c = 0.5 * (sec.walls[0].z_ref_mm + sec.walls[1].z_ref_mm);
            let centre = |w: &crate::thread::params::WallFit| {
                w.centre_radius_mm + w.slope * (z_c - w.z_ref_mm)
            };
            self.sections.push(SectionObs {
                position: stage.index,
                frame,
                section: sec.faces[0].min(sec.faces[1]).min(1),
                stage_mm,
                z_mm: z_c,
                pitch_diameter_mm: centre(&sec.walls[0]) + centre(&sec.walls[1]),
                rms_um: sec.walls[0].rms_um.max(sec.walls[1].rms_um),
            });
        }
        if self.keep_points {
            for face in 0..4u8 {
                let pts = pipe.profile(face);
                if !pts.is_empty() {
                    self.profiles.push(KeptProfile {
                        face,
                        position: stage.index,
                        stage_mm,
                        rotation_deg: rot,
                        points: pts.to_vec(),
                    });
                }
            }
        }
    }

    /// Stitches what was collected into the connection's result.
    pub fn finish(&self, nominal: &ThreadNominal) -> Result<ConnectionResult, AppError> {
        let opts = StitchOptions {
            expected_positions: self.expected_positions,
            ..StitchOptions::default()
        };
        let mut result = stitch(&self.walls, &self.sections, nominal, &opts)
            .map_err(|e| AppError::Invalid(format!("scan: {e}")))?;
        result.apply_calibration(self.calibration);
        Ok(result)
    }

    /// Writes the stitched surface (every kept profile in the pipe frame, each position placed
    /// by its registered travel) as an ASCII PLY.
    pub fn write_ply(&self, path: &Path, result: &ConnectionResult) -> Result<(), AppError> {
        let correction = |pos: u32| {
            result
                .registration
                .positions
                .iter()
                .find(|p| p.position == pos)
                .map_or(0.0, |p| p.correction_mm)
        };
        let placed: Vec<(u8, Vec<[f64; 3]>)> = self
            .profiles
            .iter()
            .map(|k| {
                let (s, c) = k.rotation_deg.to_radians().sin_cos();
                let dz = k.stage_mm + correction(k.position);
                let pts = k
                    .points
                    .iter()
                    .map(|p| [c * p[0] - s * p[1], s * p[0] + c * p[1], p[2] + dz])
                    .collect();
                (k.face, pts)
            })
            .collect();
        let refs: Vec<(u8, &[[f64; 3]])> = placed.iter().map(|(f, p)| (*f, p.as_slice())).collect();
        crate::vision::triangulate::write_ply_points(
            path,
            "stitched scan surface, pipe frame (z from the scan's origin), mm",
            &refs,
        )
        .map_err(|source| AppError::Io {
            context: format!("cannot write PLY {}", path.display()),
            source,
        })
    }
}

/// Linear interpolation of a z-sorted list at `z` (None outside it).
fn interpolate(list: &[ZValue], z: f64) -> Option<f64> {
    let i = list.partition_point(|v| v.z_mm < z);
    if i == 0 || i >= list.len() {
        return list
            .iter()
            .find(|v| (v.z_mm - z).abs() < 1e-9)
            .map(|v| v.value);
    }
    let (a, b) = (list[i - 1], list[i]);
    let t = (z - a.z_mm) / (b.z_mm - a.z_mm).max(1e-12);
    Some(a.value + t * (b.value - a.value))
}

/// The true window overlapping `w` most (at least half of it), if any.
fn matching_window<'a>(w: &ZWindow, truth: &'a [ZWindow]) -> Option<&'a ZWindow> {
    let overlap = |t: &ZWindow| (w.z_to_mm.min(t.z_to_mm) - w.z_from_mm.max(t.z_from_mm)).max(0.0);
    truth
        .iter()
        .filter(|t| overlap(t) >= 0.5 * (w.z_to_mm - w.z_from_mm))
        .max_by(|a, b| overlap(a).total_cmp(&overlap(b)))
}

fn max_abs(v: &[ZWindow]) -> Option<f64> {
    v.iter().map(|w| w.value.abs()).reduce(f64::max)
}

/// Measured minus true figures of a connection; `pitch_mm` decides which true tooth a measured
/// one is.
pub fn compare(
    measured: &ConnectionFigures,
    truth: &ConnectionFigures,
    pitch_mm: f64,
) -> ConnectionErrors {
    let diff_windows = |m: &[ZWindow], t: &[ZWindow]| -> Vec<ZWindow> {
        m.iter()
            .filter_map(|w| {
                matching_window(w, t).map(|tw| ZWindow {
                    z_from_mm: w.z_from_mm,
                    z_to_mm: w.z_to_mm,
                    value: w.value - tw.value,
                })
            })
            .collect()
    };
    let lead = diff_windows(&measured.lead_1in, &truth.lead_1in);
    let taper = diff_windows(&measured.taper_1in, &truth.taper_1in);
    let finite = |x: f64| x.is_finite().then_some(x);
    let mut t_pd = truth.pitch_diameter_mm.clone();
    t_pd.sort_by(|a, b| a.z_mm.total_cmp(&b.z_mm));
    let pd_err: Vec<f64> = measured
        .pitch_diameter_mm
        .iter()
        .filter_map(|m| interpolate(&t_pd, m.z_mm).map(|t| m.value - t))
        .collect();
    let h_err: Vec<f64> = measured
        .thread_height_mm
        .iter()
        .filter_map(|m| {
            truth
                .thread_height_mm
                .iter()
                .filter(|t| (t.z_mm - m.z_mm).abs() <= 0.5 * pitch_mm)
                .min_by(|a, b| (a.z_mm - m.z_mm).abs().total_cmp(&(b.z_mm - m.z_mm).abs()))
                .map(|t| m.value - t.value)
        })
        .collect();
    let near = |a: &crate::base::connection::Defect, b: &crate::base::connection::Defect| {
        let dz = a.z_mm - b.z_mm;
        let da = (a.azimuth_deg - b.azimuth_deg + 180.0).rem_euclid(360.0) - 180.0;
        (dz.abs() <= 5.0 && da.abs() <= 45.0).then_some([dz, da])
    };
    let defects = truth
        .defects
        .iter()
        .map(|t| {
            measured
                .defects
                .iter()
                .filter_map(|m| near(m, t))
                .min_by(|a, b| a[0].abs().total_cmp(&b[0].abs()))
        })
        .collect();
    let false_anomalies = measured
        .defects
        .iter()
        .filter(|m| !truth.defects.iter().any(|t| near(m, t).is_some()))
        .count();
    ConnectionErrors {
        lead_1in_max_abs_mm: max_abs(&lead),
        lead_1in: lead,
        cumulative_lead_mm: finite(
            measured.cumulative_lead_error_mm - truth.cumulative_lead_error_mm,
        ),
        taper_mm_per_m: finite(measured.taper_mm_per_m - truth.taper_mm_per_m),
        taper_1in_max_abs_mm_per_m: max_abs(&taper),
        taper_1in: taper,
        thread_height_rms_mm: (!h_err.is_empty())
            .then(|| (h_err.iter().map(|e| e * e).sum::<f64>() / h_err.len() as f64).sqrt()),
        pitch_diameter_max_abs_mm: pd_err.iter().map(|e| e.abs()).reduce(f64::max),
        pitch_diameter_mean_mm: (!pd_err.is_empty())
            .then(|| pd_err.iter().sum::<f64>() / pd_err.len() as f64),
        ovality_mm: measured.ovality_mm - truth.ovality_mm,
        full_crest_length_mm: measured.full_crest_length_mm - truth.full_crest_length_mm,
        defects,
        false_anomalies,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::base::connection::Defect;

    #[test]
    fn comparison_matches_windows_teeth_and_defects() {
        let w = |a: f64, v: f64| ZWindow {
            z_from_mm: a,
            z_to_mm: a + 25.4,
            value: v,
        };
        let zv = |z: f64, v: f64| ZValue { z_mm: z, value: v };
        let truth = ConnectionFigures {
            lead_1in: vec![w(5.0, 0.0), w(30.4, 0.1)],
            cumulative_lead_error_mm: 0.1,
            taper_mm_per_m: 62.5,
            pitch_diameter_mm: vec![zv(0.0, 72.0), zv(60.0, 72.0 - 0.0625 * 60.0)],
            thread_height_mm: vec![zv(5.0, 1.4), zv(7.54, 1.3)],
            defects: vec![Defect {
                z_mm: 30.0,
                azimuth_deg: 355.0,
                depth_mm: 0.1,
            }],
            ..ConnectionFigures::default()
        };
        let measured = ConnectionFigures {
            lead_1in: vec![w(5.5, 0.002), w(30.9, 0.097)],
            cumulative_lead_error_mm: 0.099,
            taper_mm_per_m: 62.6,
            pitch_diameter_mm: vec![zv(30.0, 72.0 - 0.0625 * 30.0 + 0.004)],
            thread_height_mm: vec![zv(5.2, 1.403), zv(7.7, 1.297)],
            defects: vec![
                Defect {
                    z_mm: 30.5,
                    azimuth_deg: 3.0,
                    depth_mm: -0.09,
                },
                Defect {
                    z_mm: 50.0,
                    azimuth_deg: 90.0,
                    depth_mm: -0.05,
                },
            ],
            ..ConnectionFigures::default()
        };
        let e = compare(&measured, &truth, 2.54);
        assert_eq!(e.lead_1in.len(), 2);
        assert!((e.lead_1in[1].value + 0.003).abs() < 1e-12);
        assert!((e.lead_1in_max_abs_mm.expect("windows") - 0.003).abs() < 1e-12);
        assert!((e.cumulative_lead_mm.expect("finite") + 0.001).abs() < 1e-12);
        assert!((e.pitch_diameter_max_abs_mm.expect("pd") - 0.004).abs() < 1e-9);
        assert!((e.thread_height_rms_mm.expect("h") - 0.003).abs() < 1e-9);
        let d = e.defects[0].expect("found");
        assert!((d[0] - 0.5).abs() < 1e-12 && (d[1] - 8.0).abs() < 1e-9);
        assert_eq!(e.false_anomalies, 1);
    }
}
