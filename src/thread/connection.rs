//! A whole connection from an axial scan: the walls measured at successive stage positions are
//! registered on the teeth themselves (the stage position only resolves the whole-pitch
//! ambiguity), stitched into one tooth series along the thread, and turned into lead over every
//! 1 in window and cumulatively over the full-crest length, pitch diameter and taper along z,
//! thread height per tooth, ovality, the full-crest length and anomalies, each judged against
//! API 5B.
//!
//! Coordinates: `z` along the pipe axis in mm, from the scan's origin (the box face where the
//! scan's home offset is known); azimuth in degrees about the pipe axis. A tooth crest seen at
//! azimuth `phi` lies at `z = U_n + P phi / 360` on the right-hand helix, so every wall's teeth
//! map onto one helix coordinate `u = z - P phi / 360` where tooth `n` sits at `U_n`.
//!
//! Registration (a linear least-squares problem): each tooth seen at position k through face f
//! gives `t + stage_k - P phi / 360 = U_n - d_k + c_f`, with unknown tooth positions `U_n`,
//! stage corrections `d_k` (the carriage's true travel is `stage_k + d_k`; their mean is held
//! at zero, so the stage fixes only the absolute origin) and face offsets `c_f` (face 0's held
//! at zero: they absorb each face's azimuth and phase error). Axial shift and probe rotation
//! cannot both be found from a helix (it is invariant under screw motion): the carriage is
//! taken not to turn.

use super::params::{ElementVerdict, ThreadNominal, Tolerance};
use crate::base::connection::{ConnectionFigures, Defect, ZValue, ZWindow};
use crate::base::stats::median;
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

/// One inch, mm.
const INCH_MM: f64 = 25.4;

/// One wall (one prism face's lit profile) of one frame of a scan, as the per-frame fit saw it.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct WallObs {
    /// Scan position index of the frame.
    pub position: u32,
    /// Frame sequence number.
    pub frame: u64,
    /// Prism face 0..3.
    pub face: u8,
    /// Azimuth of the wall about the pipe axis, degrees (the face's azimuth in the probe
    /// frame plus the probe's rotation).
    pub azimuth_deg: f64,
    /// Stage position of the frame as reported (else commanded), mm, plus the scan's home
    /// offset: the pipe z of the probe frame's origin as the stage believes it.
    pub stage_mm: f64,
    /// Crest positions of the teeth found, probe-frame z, mm.
    pub tooth_z_mm: Vec<f64>,
    /// Thread height of each tooth of `tooth_z_mm`, mm (NaN where unknown).
    pub tooth_height_mm: Vec<f64>,
    /// Crest-zone offset of each tooth of `tooth_z_mm` from the fitted form, mm.
    pub tooth_crest_offset_mm: Vec<f64>,
    /// Probe-frame z of each tooth period's worst departure from the form, mm.
    pub deviation_z_mm: Vec<f64>,
    /// That departure, mm (negative: wall nearer the axis).
    pub deviation_mm: Vec<f64>,
    /// RMS residual of the wall's form fit, micrometres (walls far above the scan's typical
    /// one, a fit on the counterbore or the run-out, are left out).
    pub rms_um: f64,
}

/// One section (two opposite walls) of one frame: its pitch diameter at one axial place.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SectionObs {
    /// Scan position index of the frame.
    pub position: u32,
    /// Frame sequence number.
    pub frame: u64,
    /// Which of the probe's two sections (0: faces 0/2, 1: faces 1/3).
    pub section: u8,
    /// Stage position as in [`WallObs::stage_mm`], mm.
    pub stage_mm: f64,
    /// Probe-frame z at which the pitch diameter was taken, mm.
    pub z_mm: f64,
    /// Pitch diameter there (sum of the two walls' pitch-line radii), mm.
    pub pitch_diameter_mm: f64,
    /// The larger RMS residual of its two walls' fits, micrometres.
    pub rms_um: f64,
}

/// Options of the stitching.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StitchOptions {
    /// A stage correction larger than this is reported as a disagreement between the stage
    /// and the registration, mm.
    pub stage_disagreement_mm: f64,
    /// A tooth departing from the fitted form by more than this is an anomaly, mm.
    pub anomaly_threshold_mm: f64,
    /// A tooth whose crest lies farther than this outside the form is not a full crest, mm.
    pub crest_threshold_mm: f64,
    /// Anomalies closer than this in z (and [`StitchOptions::merge_deg`] in azimuth) are one.
    pub merge_mm: f64,
    /// See [`StitchOptions::merge_mm`], degrees.
    pub merge_deg: f64,
    /// Scan positions expected (0..n); a missing one is reported.
    pub expected_positions: Option<u32>,
    /// A crest registers the scan only when its crest offset departs from the form by less
    /// than this, mm (chamfered and run-out teeth do not).
    pub register_crest_mm: f64,
    /// See [`StitchOptions::register_crest_mm`]: the height's departure from nominal, mm.
    pub register_height_mm: f64,
    /// Walls (and sections) whose fit RMS exceeds this many times the scan's median are left
    /// out.
    pub rms_factor: f64,
}

impl Default for StitchOptions {
    fn default() -> StitchOptions {
        StitchOptions {
            stage_disagreement_mm: 0.2,
            anomaly_threshold_mm: 0.04,
            crest_threshold_mm: 0.03,
            merge_mm: 2.5,
            merge_deg: 25.0,
            expected_positions: None,
            register_crest_mm: 0.05,
            register_height_mm: 0.25,
            rms_factor: 3.0,
        }
    }
}

/// Errors of the stitching.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConnectionError {
    /// Too little was measured to say anything of the connection.
    #[error("the scan measured too little to stitch: {0}")]
    TooLittle(String),
}

/// What the registration estimated of one scan position.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PositionRegistration {
    /// Scan position index.
    pub position: u32,
    /// Stage position (reported, plus home offset), mm.
    pub stage_mm: f64,
    /// Correction the teeth asked for: true travel minus the stage's, mm.
    pub correction_mm: f64,
    /// Standard uncertainty of the correction, mm.
    pub u_correction_mm: f64,
    /// Teeth of this position shared with other positions.
    pub shared_teeth: usize,
    /// RMS residual of this position's teeth, micrometres.
    pub rms_um: f64,
    /// False when the position shares no tooth with the rest and was placed by the stage.
    pub registered: bool,
}

/// The registration of the scan on its teeth.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Registration {
    /// Per position.
    pub positions: Vec<PositionRegistration>,
    /// Per-face offsets c_f (face 0 held at 0), micrometres.
    pub face_offsets_um: [f64; 4],
    /// Per face, the slope of the crests' residuals along the face's view (a field error of the
    /// probe along z that the registration cannot absorb), micrometres per mm.
    pub field_slope_um_per_mm: [f64; 4],
    /// RMS residual of all tooth observations, micrometres.
    pub rms_um: f64,
    /// Tooth observations used, and rejected as outliers.
    pub observations: usize,
    /// Observations rejected (residual beyond 5 robust sigmas).
    pub rejected: usize,
    /// What the registration assumed: the carriage does not turn.
    pub assumption: String,
}

/// A tooth of the stitched thread.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StitchedTooth {
    /// Tooth number along the helix (0 = the first seen).
    pub n: i64,
    /// Crest position at azimuth 0, mm.
    pub z_mm: f64,
    /// Its standard uncertainty, mm.
    pub u_z_mm: f64,
    /// Observations (faces x positions x frames).
    pub seen: usize,
    /// Median thread height of its observations, mm (None where none measured it).
    pub height_mm: Option<f64>,
    /// Median crest offset from the form, mm.
    pub crest_offset_mm: Option<f64>,
    /// True when its crest is full (not truncated beyond the threshold).
    pub full_crest: bool,
}

/// A local departure of the wall from the thread form.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Anomaly {
    /// Axial position, mm.
    pub z_mm: f64,
    /// Azimuth about the pipe axis, degrees (0-360).
    pub azimuth_deg: f64,
    /// Signed size, mm (positive: the wall nearer the axis, a dent; negative: material
    /// missing, a torn crest), as the truth's defects.
    pub depth_mm: f64,
    /// Observations merged into it.
    pub seen: usize,
}

/// Ovality at one scan position.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OvalityAt {
    /// Scan position index.
    pub position: u32,
    /// Axial position, mm.
    pub z_mm: f64,
    /// The two pitch diameters 90 deg apart (sections 0 and 1), mm.
    pub diameters_mm: [f64; 2],
    /// Their difference, mm.
    pub ovality_mm: f64,
}

/// Verdicts of the connection's elements.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ConnectionVerdict {
    /// Worst lead error over any 1 in of full-crest threads (sliding), mm.
    pub lead_1in: Option<ElementVerdict>,
    /// Cumulative lead error over the full-crest length, mm.
    pub lead_cumulative: Option<ElementVerdict>,
    /// Taper deviation over the full-crest length, mm/m.
    pub taper: Option<ElementVerdict>,
    /// Worst taper deviation over a 1 in interval, mm/m.
    pub taper_1in: Option<ElementVerdict>,
    /// Worst thread height deviation of a full-crest tooth, mm.
    pub height: Option<ElementVerdict>,
    /// No anomaly found.
    pub no_anomaly: bool,
    /// False when the calibration's self-check found the calibration suspect on a frame of the
    /// scan ([`ConnectionResult::calibration`]): the figures may be moved by the calibration,
    /// so the connection cannot pass (it is `incomplete` unless an element fails).
    #[serde(default = "yes")]
    pub calibration_ok: bool,
    /// True when every element judged passes, no anomaly was found and the calibration was not
    /// suspect; false also when an element could not be judged.
    pub pass: bool,
}

fn yes() -> bool {
    true
}

impl ConnectionVerdict {
    /// True when an element that was judged fails, or an anomaly was found.
    pub fn any_fails(&self) -> bool {
        !self.no_anomaly
            || [
                &self.lead_1in,
                &self.lead_cumulative,
                &self.taper,
                &self.taper_1in,
                &self.height,
            ]
            .iter()
            .any(|v| v.as_ref().is_some_and(|v| !v.pass))
    }

    /// `fail` when a judged element fails (or an anomaly was found), else `incomplete` when
    /// `incomplete` (an element could not be judged), else `pass`.
    pub fn word(&self, incomplete: bool) -> &'static str {
        if self.any_fails() {
            "fail"
        } else if incomplete || !self.pass {
            "incomplete"
        } else {
            "pass"
        }
    }
}

/// Standard uncertainties of the connection's figures.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ConnectionUncertainty {
    /// Largest standard uncertainty of a 1 in lead window, mm.
    pub lead_1in_mm: f64,
    /// Of the cumulative lead error, mm.
    pub cumulative_lead_mm: f64,
    /// Of the full-length taper, mm/m.
    pub taper_mm_per_m: f64,
    /// Largest of a 1 in taper interval, mm/m.
    pub taper_1in_mm_per_m: f64,
    /// Typical (median) of a tooth's height, mm.
    pub thread_height_mm: f64,
    /// Typical of a pitch diameter, mm.
    pub pitch_diameter_mm: f64,
}

/// The calibration's self-check over the frames of a scan (each frame checks the calibration
/// against itself: its points on their laser planes, its faces agreeing on the axis).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct CalibrationHealth {
    /// Frames whose calibration was checked.
    pub frames_checked: usize,
    /// Frames on which the check found the calibration suspect.
    pub suspect_frames: usize,
    /// Worst face's plane residual over the checked frames, micrometres.
    pub worst_plane_residual_um: f64,
    /// Largest distance of a frame's common axis from the calibration's, mm.
    pub worst_axis_offset_mm: f64,
    /// Largest angle of a frame's common axis from the calibration's, degrees.
    pub worst_axis_angle_deg: f64,
    /// The limits the frames were checked against: plane residual (um), axis offset (mm),
    /// axis angle (deg).
    pub limits: [f64; 3],
}

impl CalibrationHealth {
    /// Adds one frame's check (`faces` 0: the frame was not checked).
    #[allow(clippy::too_many_arguments)]
    pub fn add(
        &mut self,
        faces: usize,
        plane_residual_um: f64,
        axis_offset_mm: f64,
        axis_angle_deg: f64,
        suspect: bool,
        limits: [f64; 3],
    ) {
        if faces == 0 {
            return;
        }
        self.frames_checked += 1;
        self.suspect_frames += usize::from(suspect);
        let worst = |a: f64, b: f64| if b.is_finite() { a.max(b) } else { a };
        self.worst_plane_residual_um = worst(self.worst_plane_residual_um, plane_residual_um);
        self.worst_axis_offset_mm = worst(self.worst_axis_offset_mm, axis_offset_mm);
        self.worst_axis_angle_deg = worst(self.worst_axis_angle_deg, axis_angle_deg);
        self.limits = limits;
    }

    /// True when a frame found the calibration suspect.
    pub fn suspect(&self) -> bool {
        self.suspect_frames > 0
    }
}

/// The result of a whole connection.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConnectionResult {
    /// The figures, with the keys of a simulated capture's truth.
    #[serde(flatten)]
    pub figures: ConnectionFigures,
    /// Worst lead error over any 1 in window (sliding tooth by tooth), mm.
    pub lead_1in_worst_mm: Option<f64>,
    /// Worst 1 in taper interval, mm/m.
    pub taper_1in_worst_mm_per_m: Option<f64>,
    /// Verdicts with margins.
    pub verdict: ConnectionVerdict,
    /// Standard uncertainties.
    pub uncertainty: ConnectionUncertainty,
    /// The stitched teeth.
    pub teeth: Vec<StitchedTooth>,
    /// Anomalies (full-crest threads only).
    pub anomalies: Vec<Anomaly>,
    /// Ovality per position.
    pub ovality: Vec<OvalityAt>,
    /// What the registration estimated.
    pub registration: Registration,
    /// The calibration's self-check over the scan's frames (all zero when not given).
    #[serde(default)]
    pub calibration: CalibrationHealth,
    /// True when something expected is missing (a position, an overlap, a judged element) or
    /// the calibration was suspect.
    pub incomplete: bool,
    /// What is missing or doubtful, each naming the position.
    pub notes: Vec<String>,
}

impl ConnectionResult {
    /// Records the calibration's self-check over the scan's frames. A suspect calibration (on
    /// any frame) withholds the pass: the result becomes incomplete with a note naming the
    /// frames and the worst figure; failing elements still fail.
    pub fn apply_calibration(&mut self, health: CalibrationHealth) {
        self.calibration = health;
        if !health.suspect() {
            return;
        }
        self.verdict.calibration_ok = false;
        self.verdict.pass = false;
        self.incomplete = true;
        self.notes.push(format!(
            "calibration suspect on {} of {} frames (worst plane residual {:.1} um, limit \
             {:.1} um; axis {:.3} mm / {:.3} deg, limits {:.3} mm / {:.3} deg): the figures may \
             be moved by the calibration, the connection is not passed; verify the calibration \
             and scan again",
            health.suspect_frames,
            health.frames_checked,
            health.worst_plane_residual_um,
            health.limits[0],
            health.worst_axis_offset_mm,
            health.worst_axis_angle_deg,
            health.limits[1],
            health.limits[2],
        ));
    }
}

/// Observations of one tooth crest, resolved to a helix tooth.
struct ToothObs {
    pos: usize,
    face: usize,
    n: i64,
    /// t + stage - P phi / 360.
    u: f64,
    /// Probe-frame z of the crest, mm.
    t: f64,
    height: f64,
    crest: f64,
    keep: bool,
}

/// Stitches the walls and sections of a scan into the connection's result.
pub fn stitch(
    walls: &[WallObs],
    sections: &[SectionObs],
    nominal: &ThreadNominal,
    opts: &StitchOptions,
) -> Result<ConnectionResult, ConnectionError> {
    let p = nominal.form.pitch_mm;
    let mut notes = Vec::new();
    let mut incomplete = false;
    // Positions present.
    let mut positions: Vec<u32> = walls.iter().map(|w| w.position).collect();
    positions.sort_unstable();
    positions.dedup();
    if positions.is_empty() {
        return Err(ConnectionError::TooLittle(
            "no wall of any frame was measured".into(),
        ));
    }
    if let Some(n) = opts.expected_positions {
        let missing: Vec<String> = (0..n)
            .filter(|k| positions.binary_search(k).is_err())
            .map(|k| k.to_string())
            .collect();
        if !missing.is_empty() {
            incomplete = true;
            notes.push(format!(
                "position(s) {} measured nothing: the thread there is not judged",
                missing.join(", ")
            ));
        }
    }
    let pos_index = |k: u32| positions.binary_search(&k).unwrap_or(0);
    let mut stage = vec![0.0; positions.len()];
    for w in walls {
        stage[pos_index(w.position)] = w.stage_mm;
    }

    // Walls whose form fit is far worse than the scan's typical one (the counterbore, the
    // run-out) say nothing reliable.
    let mut rms_all: Vec<f64> = walls
        .iter()
        .map(|w| w.rms_um)
        .filter(|r| r.is_finite())
        .collect();
    let rms_lim = median(&mut rms_all).map_or(f64::INFINITY, |m| opts.rms_factor * m.max(0.5));
    let walls: Vec<&WallObs> = walls.iter().filter(|w| w.rms_um <= rms_lim).collect();
    let sections: Vec<&SectionObs> = sections.iter().filter(|s| s.rms_um <= rms_lim).collect();
    let h_nom = nominal.form.thread_height_mm();
    // 1. Resolve every crest to a helix tooth number from the stage's placement; only teeth of
    // the full form register the scan.
    let mut obs: Vec<ToothObs> = Vec::new();
    for w in walls.iter().copied() {
        let k = pos_index(w.position);
        for (i, &t) in w.tooth_z_mm.iter().enumerate() {
            let u = t + w.stage_mm - p * w.azimuth_deg / 360.0;
            obs.push(ToothObs {
                pos: k,
                face: usize::from(w.face.min(3)),
                n: 0,
                u,
                t,
                height: w.tooth_height_mm.get(i).copied().unwrap_or(f64::NAN),
                crest: w.tooth_crest_offset_mm.get(i).copied().unwrap_or(f64::NAN),
                keep: true,
            });
            if let Some(o) = obs.last_mut() {
                o.keep = o.crest.abs() < opts.register_crest_mm
                    && (o.height - h_nom).abs() < opts.register_height_mm;
            }
        }
    }
    if obs.len() < 4 {
        return Err(ConnectionError::TooLittle(format!(
            "{} tooth crests in the whole scan",
            obs.len()
        )));
    }
    let u_first = obs.iter().map(|o| o.u).fold(f64::INFINITY, f64::min);
    for o in obs.iter_mut() {
        o.n = ((o.u - u_first) / p).round() as i64;
    }

    // 2. Which positions share teeth (connected components), so that each component's gauge
    // can be held.
    let comp = components(&obs, positions.len());
    let n_comp = comp.iter().copied().max().map_or(0, |c| c + 1);
    let mut comp_size = vec![0usize; n_comp];
    for &c in &comp {
        comp_size[c] += 1;
    }
    let main = (0..n_comp).max_by_key(|&c| comp_size[c]).unwrap_or(0);
    if n_comp > 1 {
        incomplete = true;
        let lone: Vec<String> = (0..positions.len())
            .filter(|&k| comp[k] != main)
            .map(|k| positions[k].to_string())
            .collect();
        notes.push(format!(
            "position(s) {} share no tooth with the rest of the scan (the positions do not \
             overlap): placed by the stage alone, their lead and taper not judged across the gap",
            lone.join(", ")
        ));
    }

    // 3. Least squares, with rounds of outlier rejection.
    let mut sol = solve(&obs, positions.len(), &comp, n_comp)?;
    let mut rejected = 0;
    for _ in 0..3 {
        let mut res: Vec<f64> = obs
            .iter()
            .filter(|o| o.keep)
            .map(|o| sol.residual(o).abs())
            .collect();
        let sigma = 1.4826 * median(&mut res).unwrap_or(0.0);
        let lim = (5.0 * sigma).max(0.010);
        let mut more = 0;
        for o in obs.iter_mut().filter(|o| o.keep) {
            if sol.residual(o).abs() > lim {
                o.keep = false;
                more += 1;
            }
        }
        if more == 0 {
            break;
        }
        rejected += more;
        sol = solve(&obs, positions.len(), &comp, n_comp)?;
    }
    if obs
        .iter()
        .any(|o| o.keep && sol.residual(o).abs() > 0.25 * p)
    {
        incomplete = true;
        notes.push(
            "some teeth do not register within a quarter pitch: the stage positions may be \
             off by more than a third of a pitch"
                .into(),
        );
    }

    // Per position.
    let mut pos_reg = Vec::with_capacity(positions.len());
    for k in 0..positions.len() {
        let mine: Vec<&ToothObs> = obs.iter().filter(|o| o.keep && o.pos == k).collect();
        let shared = mine
            .iter()
            .filter(|o| obs.iter().any(|q| q.keep && q.pos != k && q.n == o.n))
            .count();
        let rms = rms(mine.iter().map(|o| sol.residual(o)));
        let registered = comp[k] == main || comp_size[comp[k]] > 1;
        let d = sol.d[k];
        if d.abs() > opts.stage_disagreement_mm {
            incomplete = true;
            notes.push(format!(
                "position {}: the stage reported {:.3} mm but the teeth place it {:+.3} mm \
                 from there (limit {:.3} mm)",
                positions[k], stage[k], d, opts.stage_disagreement_mm
            ));
        }
        pos_reg.push(PositionRegistration {
            position: positions[k],
            stage_mm: stage[k],
            correction_mm: d,
            u_correction_mm: sol.u_d[k],
            shared_teeth: shared,
            rms_um: rms * 1e3,
            registered,
        });
    }
    let kept: Vec<&ToothObs> = obs.iter().filter(|o| o.keep).collect();
    let registration = Registration {
        positions: pos_reg,
        face_offsets_um: [0.0, sol.c[0] * 1e3, sol.c[1] * 1e3, sol.c[2] * 1e3],
        field_slope_um_per_mm: std::array::from_fn(|f| {
            let pts: Vec<(f64, f64)> = kept
                .iter()
                .filter(|o| o.face == f)
                .map(|o| (o.t, sol.residual(o) * 1e3))
                .collect();
            line_fit(&pts).map_or(0.0, |(b, _, _)| b)
        }),
        rms_um: rms(kept.iter().map(|o| sol.residual(o))) * 1e3,
        observations: kept.len(),
        rejected,
        assumption: "the carriage does not turn about the pipe axis (a helix cannot tell axial \
                     shift from rotation); probe rotation, where recorded, is taken as given"
            .into(),
    };

    // 4. Teeth.
    let mut teeth: Vec<StitchedTooth> = Vec::new();
    for (j, &n) in sol.teeth.iter().enumerate() {
        let mine: Vec<&&ToothObs> = kept.iter().filter(|o| o.n == n).collect();
        let mut hs: Vec<f64> = mine
            .iter()
            .map(|o| o.height)
            .filter(|h| h.is_finite())
            .collect();
        let mut cs: Vec<f64> = mine
            .iter()
            .map(|o| o.crest)
            .filter(|c| c.is_finite())
            .collect();
        let crest = median(&mut cs);
        teeth.push(StitchedTooth {
            n,
            z_mm: sol.u[j] + sol.u0,
            u_z_mm: sol.u_u[j],
            seen: mine.len(),
            height_mm: median(&mut hs),
            crest_offset_mm: crest,
            full_crest: crest.is_some_and(|c| c.abs() < opts.crest_threshold_mm),
        });
    }

    // Full-crest run: the longest run of consecutive full-crest teeth (in the main component).
    let (mut fa, mut fb) = longest_run(&teeth);
    // A run-out or chamfered tooth can keep its crest while its root is cut short: trim the
    // run's ends while their height falls short of the run's median by more than the crest
    // threshold (a height error inside the run stays, to be judged). Only short: a cut tooth
    // is never taller, and an end tooth seen in one or two frames can read taller by noise.
    let mut hs: Vec<f64> = teeth[fa..fb].iter().filter_map(|t| t.height_mm).collect();
    if let Some(mh) = median(&mut hs) {
        let off = |t: &StitchedTooth| {
            t.height_mm
                .is_some_and(|h| mh - h > opts.crest_threshold_mm)
        };
        while fb > fa && off(&teeth[fa]) {
            fa += 1;
        }
        while fb > fa && off(&teeth[fb - 1]) {
            fb -= 1;
        }
    }
    let full: &[StitchedTooth] = if fb > fa { &teeth[fa..fb] } else { &[] };
    if full.len() < 2 {
        incomplete = true;
        notes.push("fewer than two full-crest teeth were found: lead and taper not judged".into());
    }
    let tpi = (INCH_MM / p).round() as i64;
    let inch_nominal = tpi as f64 * p;

    // 5. Lead: stepped windows from the first full-crest tooth, and the worst sliding one.
    let mut lead_1in = Vec::new();
    let mut u_lead: f64 = 0.0;
    let mut worst_lead: Option<f64> = None;
    if let (Some(first), Some(last)) = (full.first(), full.last()) {
        let at = |n: i64| full.iter().position(|t| t.n == n);
        let mut n0 = first.n;
        while n0 + tpi <= last.n {
            if let (Some(a), Some(b)) = (at(n0), at(n0 + tpi)) {
                let (ta, tb) = (full[a], full[b]);
                lead_1in.push(ZWindow {
                    z_from_mm: ta.z_mm,
                    z_to_mm: tb.z_mm,
                    value: tb.z_mm - ta.z_mm - inch_nominal,
                });
                u_lead = u_lead.max(sol.u_diff(ta.n, tb.n));
            }
            n0 += tpi;
        }
        for ta in full {
            if let Some(b) = at(ta.n + tpi) {
                let e = full[b].z_mm - ta.z_mm - inch_nominal;
                if worst_lead.is_none_or(|w| e.abs() > w.abs()) {
                    worst_lead = Some(e);
                }
            }
        }
        if lead_1in.is_empty() {
            incomplete = true;
            notes.push(format!(
                "the full-crest threads ({:.1} mm) are shorter than 1 in: no lead window",
                last.z_mm - first.z_mm
            ));
        }
    }
    let (cum, u_cum) = match (full.first(), full.last()) {
        (Some(a), Some(b)) if b.n > a.n => (
            Some(b.z_mm - a.z_mm - (b.n - a.n) as f64 * p),
            sol.u_diff(a.n, b.n),
        ),
        _ => (None, 0.0),
    };
    let (full_from, full_len) = match (full.first(), full.last()) {
        (Some(a), Some(b)) => (a.z_mm, b.z_mm - a.z_mm),
        _ => (0.0, 0.0),
    };

    // 6. Pitch diameter along z, placed with the registered stage.
    let mut pd: Vec<(f64, f64, u32, u8)> = sections
        .iter()
        .filter(|s| s.pitch_diameter_mm.is_finite())
        .map(|s| {
            let k = pos_index(s.position);
            let d = if positions.get(k) == Some(&s.position) {
                sol.d[k]
            } else {
                0.0
            };
            (
                s.z_mm + s.stage_mm + d,
                s.pitch_diameter_mm,
                s.position,
                s.section,
            )
        })
        .collect();
    pd.sort_by(|a, b| a.0.total_cmp(&b.0));
    let in_full =
        |z: f64| full_len > 0.0 && z >= full_from - 0.5 * p && z <= full_from + full_len + 0.5 * p;
    let pd_full: Vec<(f64, f64)> = pd
        .iter()
        .filter(|x| in_full(x.0))
        .map(|x| (x.0, x.1))
        .collect();
    let (taper, u_taper) = match line_fit(&pd_full) {
        Some((slope, u_slope, _)) if full_len > 0.5 * INCH_MM => {
            (Some(-slope * 1e3), u_slope * 1e3)
        }
        _ => (None, 0.0),
    };
    if taper.is_none() {
        incomplete = true;
        notes.push(
            "pitch diameters span less than half an inch of full-crest threads: taper not judged"
                .into(),
        );
    }
    let mut taper_1in = Vec::new();
    let mut u_taper_1in: f64 = 0.0;
    if full_len >= INCH_MM {
        let mut z0 = full_from;
        while z0 + INCH_MM <= full_from + full_len + 0.5 * p {
            let win: Vec<(f64, f64)> = pd_full
                .iter()
                .copied()
                .filter(|x| x.0 >= z0 - 0.25 * p && x.0 <= z0 + INCH_MM + 0.25 * p)
                .collect();
            let span = win.last().map_or(0.0, |l| l.0) - win.first().map_or(0.0, |f| f.0);
            match line_fit(&win) {
                Some((slope, u_slope, _)) if span >= 0.5 * INCH_MM => {
                    taper_1in.push(ZWindow {
                        z_from_mm: z0,
                        z_to_mm: z0 + INCH_MM,
                        value: -slope * 1e3,
                    });
                    u_taper_1in = u_taper_1in.max(u_slope * 1e3);
                }
                _ => {
                    incomplete = true;
                    notes.push(format!(
                        "taper over {:.1}-{:.1} mm: pitch diameters span only {:.1} mm of it",
                        z0,
                        z0 + INCH_MM,
                        span
                    ));
                }
            }
            z0 += INCH_MM;
        }
    }
    // The pitch diameter at each position: the mean of its sections (two diameters 90 deg
    // apart, in each frame), which is the mean over azimuth an ovality does not move.
    let mut pitch_diameter: Vec<ZValue> = Vec::new();
    for &pos in &positions {
        let at: Vec<&(f64, f64, u32, u8)> = pd.iter().filter(|x| x.2 == pos).collect();
        if at.is_empty() {
            continue;
        }
        let n = at.len() as f64;
        pitch_diameter.push(ZValue {
            z_mm: at.iter().map(|x| x.0).sum::<f64>() / n,
            value: at.iter().map(|x| x.1).sum::<f64>() / n,
        });
    }
    pitch_diameter.sort_by(|a, b| a.z_mm.total_cmp(&b.z_mm));
    // The fitted pitch cone (diameter against z) over the full crests.
    let cone = line_fit_ab(&pd_full);
    // Spread of a section's pitch diameter about the fitted line, over the sections averaged
    // into a position's: the uncertainty of a position's pitch diameter.
    let per_position = pd.len() as f64 / pitch_diameter.len().max(1) as f64;
    let u_pd = match line_fit(&pd_full) {
        Some((_, _, resid_sd)) => resid_sd / per_position.max(1.0).sqrt(),
        None => 0.0,
    };

    // 7. Ovality per position: the two sections of each frame, averaged over the position.
    let mut ovality = Vec::new();
    for &pos in &positions {
        let of = |sec: u8| -> Vec<(f64, f64)> {
            pd.iter()
                .filter(|x| x.2 == pos && x.3 == sec)
                .map(|x| (x.0, x.1))
                .collect()
        };
        let (a, b) = (of(0), of(1));
        if a.is_empty() || b.is_empty() {
            continue;
        }
        let mean = |v: &[(f64, f64)], i: usize| -> f64 {
            v.iter()
                .map(|x| if i == 0 { x.0 } else { x.1 })
                .sum::<f64>()
                / v.len() as f64
        };
        let z = 0.5 * (mean(&a, 0) + mean(&b, 0));
        if !in_full(z) {
            continue;
        }
        // Each section's diameters taken to the position's common z along the fitted cone:
        // frames and sections sit up to ~0.1 mm apart in z, 6 um of diameter on a 1:16 taper.
        let at_z = |v: &[(f64, f64)]| -> f64 {
            match cone {
                Some((a0, b0)) => {
                    a0 + b0 * z
                        + v.iter().map(|x| x.1 - (a0 + b0 * x.0)).sum::<f64>() / v.len() as f64
                }
                None => mean(v, 1),
            }
        };
        let (da, db) = (at_z(&a), at_z(&b));
        ovality.push(OvalityAt {
            position: pos,
            z_mm: z,
            diameters_mm: [da, db],
            ovality_mm: (da - db).abs(),
        });
    }
    let ovality_max = ovality.iter().map(|o| o.ovality_mm).fold(0.0, f64::max);

    // 8. Height per tooth, over the full-crest threads.
    let heights: Vec<ZValue> = full
        .iter()
        .filter_map(|t| {
            t.height_mm.map(|h| ZValue {
                z_mm: t.z_mm,
                value: h,
            })
        })
        .collect();
    let u_height = {
        let mut spread: Vec<f64> = full
            .iter()
            .filter_map(|t| {
                let hs: Vec<f64> = kept
                    .iter()
                    .filter(|o| o.n == t.n && o.height.is_finite())
                    .map(|o| o.height)
                    .collect();
                (hs.len() >= 2).then(|| sd(&hs) / (hs.len() as f64).sqrt())
            })
            .collect();
        median(&mut spread).unwrap_or(0.0)
    };

    // 9. Anomalies over the full-crest threads.
    let mut raw: Vec<Anomaly> = Vec::new();
    for w in walls {
        let k = pos_index(w.position);
        let d = sol.d.get(k).copied().unwrap_or(0.0);
        for (&z, &dev) in w.deviation_z_mm.iter().zip(&w.deviation_mm) {
            if dev.abs() <= opts.anomaly_threshold_mm {
                continue;
            }
            let zp = z + w.stage_mm + d;
            let u = zp - p * w.azimuth_deg / 360.0;
            // The full-crest teeth proper: crests and half their flanks, not the roots where
            // the first and last full teeth meet the chamfer and the run-out.
            let margin = ANOMALY_END_MARGIN_PITCHES * p;
            if !(full_len > 0.0 && u >= full_from - margin && u <= full_from + full_len + margin) {
                continue;
            }
            raw.push(Anomaly {
                z_mm: zp,
                azimuth_deg: w.azimuth_deg.rem_euclid(360.0),
                depth_mm: -dev,
                seen: 1,
            });
        }
    }
    let mut anomalies = merge_anomalies(raw, opts);
    // Teeth whose measured height departs from the run's by more than the anomaly threshold
    // depart from the fitted form all round: departures within a pitch of them seen on three or
    // more of the four faces' quadrants are that height change, judged as thread height, not a
    // local anomaly (a dent is seen on one face).
    let mut full_h: Vec<f64> = full.iter().filter_map(|t| t.height_mm).collect();
    let run_h = median(&mut full_h).unwrap_or(f64::NAN);
    // Runs of consecutive such teeth, each judged on its own (z of its first and last tooth).
    let mut runs: Vec<(f64, f64)> = Vec::new();
    let mut last_n: Option<i64> = None;
    for t in full {
        if !t
            .height_mm
            .is_some_and(|h| (h - run_h).abs() > opts.anomaly_threshold_mm)
        {
            continue;
        }
        match (runs.last_mut(), last_n) {
            (Some(r), Some(n)) if t.n == n + 1 => r.1 = t.z_mm,
            _ => runs.push((t.z_mm, t.z_mm)),
        }
        last_n = Some(t.n);
    }
    for (lo, hi) in runs {
        let near = |a: &Anomaly| {
            let u = a.z_mm - p * a.azimuth_deg / 360.0;
            u >= lo - p && u <= hi + p
        };
        let mut quadrants = [false; 4];
        for a in anomalies.iter().filter(|a| near(a)) {
            quadrants[((a.azimuth_deg + 45.0).rem_euclid(360.0) / 90.0) as usize % 4] = true;
        }
        if quadrants.iter().filter(|q| **q).count() >= 3 {
            let before = anomalies.len();
            anomalies.retain(|a| !near(a));
            notes.push(format!(
                "{} departures from the form at {lo:.1}-{hi:.1} mm, seen all round, are the thread \
                 height error there (judged as thread height), not local anomalies",
                before - anomalies.len()
            ));
        }
    }

    // 10. Verdicts.
    let v_lead = worst_lead.map(|e| ElementVerdict::judge(e, &nominal.lead_per_inch_tol_mm));
    let v_cum = cum.map(|e| ElementVerdict::judge(e, &nominal.lead_cumulative_tol_mm));
    let v_taper = taper
        .map(|t| ElementVerdict::judge(t - nominal.taper_mm_per_m, &nominal.taper_tol_mm_per_m));
    let worst_taper_1in = taper_1in.iter().map(|w| w.value).max_by(|a, b| {
        (a - nominal.taper_mm_per_m)
            .abs()
            .total_cmp(&(b - nominal.taper_mm_per_m).abs())
    });
    let v_taper_1in = worst_taper_1in
        .map(|t| ElementVerdict::judge(t - nominal.taper_mm_per_m, &nominal.taper_tol_mm_per_m));
    let h_nom = nominal.form.thread_height_mm();
    let worst_h = heights.iter().map(|h| h.value - h_nom).max_by(|a, b| {
        band_excess(*a, &nominal.height_tol_mm).total_cmp(&band_excess(*b, &nominal.height_tol_mm))
    });
    let v_height = worst_h.map(|d| ElementVerdict::judge(d, &nominal.height_tol_mm));
    let judged = [v_lead, v_cum, v_taper, v_taper_1in, v_height];
    let pass = judged.iter().all(|v| v.is_some_and(|v| v.pass)) && anomalies.is_empty();
    for (name, v) in [
        "lead over 1 in",
        "cumulative lead",
        "taper",
        "taper over 1 in",
        "thread height",
    ]
    .iter()
    .zip(judged.iter())
    {
        if v.is_none() {
            incomplete = true;
            notes.push(format!("{name}: not judged (too little measured)"));
        }
    }
    notes.dedup();

    Ok(ConnectionResult {
        figures: ConnectionFigures {
            lead_1in,
            cumulative_lead_error_mm: cum.unwrap_or(f64::NAN),
            taper_mm_per_m: taper.unwrap_or(f64::NAN),
            taper_1in,
            pitch_diameter_mm: pitch_diameter,
            thread_height_mm: heights,
            ovality_mm: ovality_max,
            full_crest_length_mm: full_len,
            full_crest_from_mm: full_from,
            defects: anomalies
                .iter()
                .map(|a| Defect {
                    z_mm: a.z_mm,
                    azimuth_deg: a.azimuth_deg,
                    depth_mm: a.depth_mm,
                })
                .collect(),
        },
        lead_1in_worst_mm: worst_lead,
        taper_1in_worst_mm_per_m: worst_taper_1in,
        verdict: ConnectionVerdict {
            lead_1in: v_lead,
            lead_cumulative: v_cum,
            taper: v_taper,
            taper_1in: v_taper_1in,
            height: v_height,
            no_anomaly: anomalies.is_empty(),
            calibration_ok: true,
            pass,
        },
        uncertainty: ConnectionUncertainty {
            lead_1in_mm: u_lead,
            cumulative_lead_mm: u_cum,
            taper_mm_per_m: u_taper,
            taper_1in_mm_per_m: u_taper_1in,
            thread_height_mm: u_height,
            pitch_diameter_mm: u_pd,
        },
        teeth,
        anomalies,
        ovality,
        registration,
        calibration: CalibrationHealth::default(),
        incomplete,
        notes,
    })
}

/// How far a deviation lies outside a tolerance band (negative inside).
fn band_excess(d: f64, tol: &Tolerance) -> f64 {
    (tol.minus - d).max(d - tol.plus)
}

fn rms(it: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = it.fold((0.0, 0usize), |(s, n), r| (s + r * r, n + 1));
    if n == 0 {
        0.0
    } else {
        (s / n as f64).sqrt()
    }
}

fn sd(v: &[f64]) -> f64 {
    if v.len() < 2 {
        return 0.0;
    }
    let m = v.iter().sum::<f64>() / v.len() as f64;
    (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt()
}

/// Least-squares line y = a + b x: (b, u(b), residual SD); None for fewer than 3 points or no
/// spread in x.
/// Intercept and slope of the least-squares line through `pts` (None under 3 points or
/// with no spread in x).
fn line_fit_ab(pts: &[(f64, f64)]) -> Option<(f64, f64)> {
    let nf = pts.len() as f64;
    if pts.len() < 3 {
        return None;
    }
    let mx = pts.iter().map(|p| p.0).sum::<f64>() / nf;
    let my = pts.iter().map(|p| p.1).sum::<f64>() / nf;
    let sxx = pts.iter().map(|p| (p.0 - mx).powi(2)).sum::<f64>();
    if sxx <= 1e-12 {
        return None;
    }
    let b = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum::<f64>() / sxx;
    Some((my - b * mx, b))
}

fn line_fit(pts: &[(f64, f64)]) -> Option<(f64, f64, f64)> {
    let (a, b) = line_fit_ab(pts)?;
    let nf = pts.len() as f64;
    let mx = pts.iter().map(|p| p.0).sum::<f64>() / nf;
    let sxx = pts.iter().map(|p| (p.0 - mx).powi(2)).sum::<f64>();
    let ss = pts.iter().map(|p| (p.1 - a - b * p.0).powi(2)).sum::<f64>();
    let s2 = ss / (nf - 2.0);
    Some((b, (s2 / sxx).sqrt(), s2.sqrt()))
}

/// Connected components of the positions, two positions joined when they see a common tooth.
fn components(obs: &[ToothObs], n_pos: usize) -> Vec<usize> {
    let mut parent: Vec<usize> = (0..n_pos).collect();
    fn find(parent: &mut [usize], mut x: usize) -> usize {
        while parent[x] != x {
            parent[x] = parent[parent[x]];
            x = parent[x];
        }
        x
    }
    let mut first_of: std::collections::HashMap<i64, usize> = std::collections::HashMap::new();
    for o in obs.iter().filter(|o| o.keep) {
        match first_of.get(&o.n) {
            Some(&k) => {
                let (a, b) = (find(&mut parent, k), find(&mut parent, o.pos));
                if a != b {
                    parent[a] = b;
                }
            }
            None => {
                first_of.insert(o.n, o.pos);
            }
        }
    }
    let mut label = std::collections::HashMap::new();
    (0..n_pos)
        .map(|k| {
            let r = find(&mut parent, k);
            let next = label.len();
            *label.entry(r).or_insert(next)
        })
        .collect()
}

/// How far past the first and last full-crest teeth' crests anomalies are looked for, in
/// pitches: their crests and half their flanks (the root beyond meets the chamfer or the
/// run-out, whose departure from the full form is no anomaly).
const ANOMALY_END_MARGIN_PITCHES: f64 = 0.25;

/// The longest run of consecutive (tooth number) full-crest teeth: index range.
fn longest_run(teeth: &[StitchedTooth]) -> (usize, usize) {
    let (mut best, mut start) = ((0, 0), None::<usize>);
    for i in 0..=teeth.len() {
        let ok = i < teeth.len()
            && teeth[i].full_crest
            && start.is_none_or(|s| teeth[i].n - teeth[s].n == (i - s) as i64);
        match (ok, start) {
            (true, None) => start = Some(i),
            (true, Some(_)) => {}
            (false, Some(s)) => {
                if i - s > best.1 - best.0 {
                    best = (s, i);
                }
                start = (i < teeth.len() && teeth[i].full_crest).then_some(i);
            }
            (false, None) => {}
        }
    }
    best
}

/// Merges anomalies close in z and azimuth into one, located at their size-weighted mean.
fn merge_anomalies(mut raw: Vec<Anomaly>, opts: &StitchOptions) -> Vec<Anomaly> {
    raw.sort_by(|a, b| b.depth_mm.abs().total_cmp(&a.depth_mm.abs()));
    let mut groups: Vec<Vec<Anomaly>> = Vec::new();
    for a in raw {
        let near = |g: &Vec<Anomaly>| {
            let c = g[0];
            let dphi = ((a.azimuth_deg - c.azimuth_deg + 180.0).rem_euclid(360.0) - 180.0).abs();
            (a.z_mm - c.z_mm).abs() <= opts.merge_mm && dphi <= opts.merge_deg
        };
        match groups.iter_mut().find(|g| near(g)) {
            Some(g) => g.push(a),
            None => groups.push(vec![a]),
        }
    }
    groups
        .into_iter()
        .map(|g| {
            let c = g[0];
            let w: f64 = g.iter().map(|a| a.depth_mm.abs()).sum();
            let z = g.iter().map(|a| a.z_mm * a.depth_mm.abs()).sum::<f64>() / w;
            let dphi = g
                .iter()
                .map(|a| {
                    ((a.azimuth_deg - c.azimuth_deg + 180.0).rem_euclid(360.0) - 180.0)
                        * a.depth_mm.abs()
                })
                .sum::<f64>()
                / w;
            Anomaly {
                z_mm: z,
                azimuth_deg: (c.azimuth_deg + dphi).rem_euclid(360.0),
                depth_mm: c.depth_mm,
                seen: g.len(),
            }
        })
        .collect()
}

/// The least-squares solution of the registration.
struct Solution {
    /// Tooth numbers, ascending, and their positions U_n - u0 with uncertainties.
    teeth: Vec<i64>,
    u: Vec<f64>,
    u_u: Vec<f64>,
    /// Stage corrections d_k and uncertainties.
    d: Vec<f64>,
    u_d: Vec<f64>,
    /// Face offsets c_1..c_3.
    c: [f64; 3],
    /// Offset subtracted from the observations (u0 is added back by the caller).
    u0: f64,
    /// Covariance of the tooth unknowns (for differences).
    cov_u: DMatrix<f64>,
}

impl Solution {
    fn tooth(&self, n: i64) -> Option<usize> {
        self.teeth.binary_search(&n).ok()
    }

    fn residual(&self, o: &ToothObs) -> f64 {
        let j = match self.tooth(o.n) {
            Some(j) => j,
            None => return f64::INFINITY,
        };
        let c = if o.face == 0 { 0.0 } else { self.c[o.face - 1] };
        (o.u - self.u0) - (self.u[j] - self.d[o.pos] + c)
    }

    /// Standard uncertainty of U_b - U_a.
    fn u_diff(&self, a: i64, b: i64) -> f64 {
        match (self.tooth(a), self.tooth(b)) {
            (Some(i), Some(j)) => (self.cov_u[(i, i)] + self.cov_u[(j, j)]
                - 2.0 * self.cov_u[(i, j)])
                .max(0.0)
                .sqrt(),
            _ => f64::NAN,
        }
    }
}

/// Solves the registration over the kept observations (normal equations; the gauge of each
/// component held by sum d_k = 0 over its positions, and c_0 = 0).
fn solve(
    obs: &[ToothObs],
    n_pos: usize,
    comp: &[usize],
    n_comp: usize,
) -> Result<Solution, ConnectionError> {
    let mut teeth: Vec<i64> = obs.iter().filter(|o| o.keep).map(|o| o.n).collect();
    teeth.sort_unstable();
    teeth.dedup();
    let nt = teeth.len();
    let faces_seen: Vec<bool> = (1..4)
        .map(|f| obs.iter().any(|o| o.keep && o.face == f))
        .collect();
    let nu = nt + n_pos + 3;
    let u0 = obs.iter().map(|o| o.u).sum::<f64>() / obs.len().max(1) as f64;
    let mut a = DMatrix::<f64>::zeros(nu, nu);
    let mut b = DVector::<f64>::zeros(nu);
    let mut m = 0usize;
    for o in obs.iter().filter(|o| o.keep) {
        let j = teeth.binary_search(&o.n).unwrap_or(0);
        // Row: +U_j - d_k + c_f = u - u0.
        let mut idx: [(usize, f64); 3] = [(j, 1.0), (nt + o.pos, -1.0), (usize::MAX, 0.0)];
        if o.face > 0 {
            idx[2] = (nt + n_pos + o.face - 1, 1.0);
        }
        let y = o.u - u0;
        for &(r, vr) in idx.iter().filter(|x| x.0 != usize::MAX) {
            b[r] += vr * y;
            for &(c, vc) in idx.iter().filter(|x| x.0 != usize::MAX) {
                a[(r, c)] += vr * vc;
            }
        }
        m += 1;
    }
    if m < nt + 2 {
        return Err(ConnectionError::TooLittle(format!(
            "{m} tooth observations for {nt} teeth"
        )));
    }
    // Gauge constraints (weighted rows): sum of d over each component = 0; unseen faces' c = 0;
    // positions with no observation d = 0.
    let w = 1e6;
    for c in 0..n_comp {
        let ks: Vec<usize> = (0..n_pos).filter(|&k| comp[k] == c).collect();
        for &r in &ks {
            for &s in &ks {
                a[(nt + r, nt + s)] += w;
            }
        }
    }
    for (f, seen) in faces_seen.iter().enumerate() {
        if !seen {
            a[(nt + n_pos + f, nt + n_pos + f)] += w;
        }
    }
    // Face 0 holds the faces' gauge; without it, the first face seen does.
    if !obs.iter().any(|o| o.keep && o.face == 0) {
        if let Some(f) = faces_seen.iter().position(|s| *s) {
            a[(nt + n_pos + f, nt + n_pos + f)] += w;
        }
    }
    for k in 0..n_pos {
        if !obs.iter().any(|o| o.keep && o.pos == k) {
            a[(nt + k, nt + k)] += w;
        }
    }
    let chol = a.clone().cholesky().ok_or_else(|| {
        ConnectionError::TooLittle("the teeth do not determine the registration".into())
    })?;
    let x = chol.solve(&b);
    let inv = chol.inverse();
    // Residual variance.
    let mut sol = Solution {
        u: (0..nt).map(|j| x[j]).collect(),
        u_u: vec![0.0; nt],
        d: (0..n_pos).map(|k| x[nt + k]).collect(),
        u_d: vec![0.0; n_pos],
        c: [x[nt + n_pos], x[nt + n_pos + 1], x[nt + n_pos + 2]],
        teeth,
        u0,
        cov_u: DMatrix::zeros(0, 0),
    };
    let ss: f64 = obs
        .iter()
        .filter(|o| o.keep)
        .map(|o| sol.residual(o).powi(2))
        .sum();
    let free =
        (nt + n_pos.saturating_sub(n_comp) + faces_seen.iter().filter(|s| **s).count()) as f64;
    let s2 = ss / (m as f64 - free).max(1.0);
    sol.u_u = (0..nt)
        .map(|j| (inv[(j, j)] * s2).max(0.0).sqrt())
        .collect();
    sol.u_d = (0..n_pos)
        .map(|k| (inv[(nt + k, nt + k)] * s2).max(0.0).sqrt())
        .collect();
    sol.cov_u = inv.view((0, 0), (nt, nt)) * s2;
    Ok(sol)
}

#[cfg(test)]
mod tests;
