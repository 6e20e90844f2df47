//! Prism faces from a setting ring: each face's mirror plane in the stereo frame, estimated
//! from captures of a plain ring of known diameter (Levenberg-Marquardt, [`crate::base::lm`]):
//! the laser profiles triangulated through all four faces, un-reflected (Eq. 1) through the
//! face planes being solved, must lie on one cylinder of the ring's radius.
//!
//! Parameters: per face a meridional tilt, an azimuthal tilt (both about a pivot where the
//! face's rays meet it) and an offset along the normal; per frame the ring axis in the probe
//! frame (direction (tx, ty, 1), point (ox, oy) at the frame's mean z). Observability, to
//! first order: each face's profile on the ring is a generator line, so the ring sees only its
//! radial position and radial slope; a tangential move (the azimuthal tilt) changes the
//! distance from the axis only to second order, so that tilt is held at design by default
//! (the thread measurement is just as insensitive to it). The remaining 8 face parameters
//! and a ring pose per frame leave a 4-dimensional gauge: a common tilt or shift of every
//! ring against the probe axis that the faces undo exactly, however many ring poses are used
//! (the faces are fixed in the probe frame). The gauge is fixed explicitly (the face change
//! is kept orthogonal to it: the design's probe axis is kept), and every face parameter is
//! regularised towards the design with the design tolerance as prior sigma. The result says
//! how many directions the data do not determine; standard deviations come from the Jacobian.
//! The probe frame (`probe_from_left`) and the stereo pair are kept as given.
//!
//! A pure function of observations: measuring a ring capture into [`RingObservation`]s is the
//! app layer's (`app::ring`).

use crate::base::lm::{self, Problem};
use crate::base::{Calibration, Plane};
use crate::optics::truth::transform_plane;
use nalgebra::{DMatrix, Point3, Vector3};
use serde::{Deserialize, Serialize};

/// Errors of the setting-ring face solve.
#[derive(Debug, thiserror::Error)]
pub enum FacesError {
    /// The ring diameter is missing or invalid.
    #[error("setting ring diameter: {0}")]
    Diameter(String),
    /// Too little data to solve.
    #[error("too few ring points: {0}")]
    TooFewPoints(String),
    /// Bad solver options.
    #[error("face solve options: {0}")]
    Options(String),
}

/// A setting ring as recorded in a capture manifest's `target` (TOML `[setting_ring]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SettingRingSpec {
    /// Bore diameter, mm.
    pub diameter_mm: f64,
    /// Bore length, mm, where known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub length_mm: Option<f64>,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RingTargetToml {
    setting_ring: SettingRingSpec,
}

impl SettingRingSpec {
    /// The manifest `target` text of this ring.
    pub fn to_target_toml(&self) -> String {
        toml::to_string(&RingTargetToml {
            setting_ring: *self,
        })
        .unwrap_or_else(|_| format!("[setting_ring]\ndiameter_mm = {}\n", self.diameter_mm))
    }

    /// The ring a manifest `target` text describes; `None` if the text is not a setting ring.
    pub fn from_target_toml(text: &str) -> Option<SettingRingSpec> {
        toml::from_str::<RingTargetToml>(text)
            .ok()
            .map(|t| t.setting_ring)
    }
}

/// Options of the face solve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FaceSolveOptions {
    /// Design tolerance of a face's tilt (prior sigma of each tilt), degrees.
    pub tilt_sigma_deg: f64,
    /// Design tolerance of a face's position along its normal (prior sigma), mm.
    pub offset_sigma_mm: f64,
    /// At most this many points per face and frame (evenly thinned).
    pub max_points_per_face: usize,
    /// Points farther than this many sigmas from the cylinder are dropped after a first solve.
    pub outlier_sigmas: f64,
    /// Also solve each face's azimuthal tilt (off by default: a tilt of the normal about the
    /// face's meridional line moves the un-reflected profile tangentially along the ring, which
    /// changes its distance from the axis only to second order, so the ring hardly sees it,
    /// and for the same reason the thread measurement hardly depends on it).
    pub solve_azimuthal_tilt: bool,
}

impl Default for FaceSolveOptions {
    fn default() -> Self {
        Self {
            tilt_sigma_deg: 0.5,
            offset_sigma_mm: 0.2,
            max_points_per_face: 400,
            outlier_sigmas: 4.0,
            solve_azimuthal_tilt: false,
        }
    }
}

/// The triangulated ring profiles of one frame: virtual points (behind the mirror, before
/// un-reflection) per face, in the stereo (left camera) frame, mm.
#[derive(Debug, Clone, PartialEq)]
pub struct RingObservation {
    /// Frame sequence number.
    pub seq: u64,
    /// Virtual points per face.
    pub points: [Vec<Point3<f64>>; 4],
}

/// One face's result.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FaceResult {
    /// The face plane in the stereo frame.
    pub plane: Plane,
    /// Change of the normal from the start, degrees.
    pub angle_change_deg: f64,
    /// Change of the plane's position along its normal at the pivot, mm.
    pub offset_change_mm: f64,
    /// Standard deviations of [meridional tilt, azimuthal tilt] (deg) and offset (mm).
    pub sigma: [f64; 3],
    /// Ratio of each of those sigmas to its prior sigma (near 1: set by the prior, not by
    /// the ring data).
    pub sigma_over_prior: [f64; 3],
    /// Points of this face used (all frames).
    pub points: usize,
    /// RMS distance of this face's un-reflected points from the cylinder, mm.
    pub rms_mm: f64,
}

/// The ring axis found in one frame, probe frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RingPoseResult {
    /// Frame sequence number.
    pub seq: u64,
    /// A point of the axis, mm.
    pub axis_point_mm: [f64; 3],
    /// Unit direction of the axis.
    pub axis_direction: [f64; 3],
    /// Standard deviations of [tx, ty] (rad) and [ox, oy] (mm).
    pub sigma: [f64; 4],
    /// RMS distance of this frame's points from the cylinder, mm.
    pub rms_mm: f64,
}

/// Result of the face solve.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FaceSolution {
    /// Ring diameter used, mm.
    pub diameter_mm: f64,
    /// Faces 0..3.
    pub faces: Vec<FaceResult>,
    /// Ring pose per frame.
    pub rings: Vec<RingPoseResult>,
    /// RMS distance of all used points from the cylinder, after the solve, mm.
    pub residual_rms_mm: f64,
    /// The same with the starting faces (each frame's ring pose fitted alone), mm.
    pub start_residual_rms_mm: f64,
    /// Points used.
    pub points_used: usize,
    /// Points dropped as outliers.
    pub points_rejected: usize,
    /// Frames used.
    pub frames: usize,
    /// Directions of the 12 face parameters the ring data alone do not determine (data-only
    /// information, ring poses marginalised, below 1e-6 of the largest): held by the prior.
    pub unobservable_directions: usize,
    /// Directions of the face parameters where the ring data carry less information than
    /// the prior (the unobservable ones included).
    pub prior_dominated_directions: usize,
    /// Face parameters held at the design values (not solved: the azimuthal tilts unless
    /// asked for).
    pub held_at_design: usize,
    /// The gauge: face-parameter directions (per face [meridional tilt, azimuthal tilt,
    /// offset], in prior-sigma units, unit norm) that a common tilt or shift of the ring
    /// relative to the probe axis undoes at first order; the solved change from the design
    /// is kept orthogonal to them (the design's probe axis is kept).
    pub gauge_directions: Vec<[f64; 12]>,
    /// Solver iterations.
    pub iterations: usize,
    /// Prior and thinning options used.
    pub options: FaceSolveOptions,
}

/// Face parameterisation around the starting planes, in the probe frame.
#[derive(Debug, Clone)]
struct FaceBasis {
    n0: Vector3<f64>,
    e1: Vector3<f64>,
    e2: Vector3<f64>,
    pivot: Point3<f64>,
}

impl FaceBasis {
    fn new(plane: &Plane, near: &Point3<f64>) -> FaceBasis {
        let n0 = Vector3::from(plane.normal).normalize();
        let z = Vector3::z();
        let m = z - n0 * z.dot(&n0);
        let e1 = if m.norm() > 1e-6 {
            m.normalize()
        } else {
            n0.cross(&Vector3::x()).normalize()
        };
        let e2 = n0.cross(&e1);
        let pivot = near - n0 * (n0.dot(&near.coords) - plane.d);
        FaceBasis { n0, e1, e2, pivot }
    }

    /// The plane for parameters [a (meridional tilt, rad), b (azimuthal tilt, rad), offset].
    fn plane(&self, p: &[f64]) -> Plane {
        let n = (self.n0 + self.e1 * p[0] + self.e2 * p[1]).normalize();
        let d = n.dot(&self.pivot.coords) + p[2];
        Plane { normal: n, d }
    }
}

/// The ring-cylinder problem in the probe frame over the full parameter vector: 12 face
/// parameters (per face: meridional tilt, azimuthal tilt, offset) then 4 per frame.
struct RingProblem<'a> {
    bases: [FaceBasis; 4],
    /// Per frame, per face: virtual points in the probe frame.
    frames: &'a [[Vec<Point3<f64>>; 4]],
    z_ref: Vec<f64>,
    radius_mm: f64,
    point_sigma_mm: f64,
    prior_sigma: [f64; 3],
    /// Gauge directions over the 12 face parameters (each row: a face change that a common
    /// move of every ring undoes at first order), scaled to unit prior norm; the face change
    /// is held orthogonal to them (in the prior's metric) by stiff residual rows.
    gauge: Vec<[f64; 12]>,
}

/// Weight of the gauge rows (against unit-sigma point and prior rows).
const GAUGE_WEIGHT: f64 = 1e4;

impl RingProblem<'_> {
    /// Signed distances (mm) from the cylinder of every point, frame by frame, face by face.
    fn distances(&self, p: &[f64], mut each: impl FnMut(usize, usize, f64)) {
        let planes: [Plane; 4] = std::array::from_fn(|k| self.bases[k].plane(&p[3 * k..3 * k + 3]));
        for (j, frame) in self.frames.iter().enumerate() {
            let q = &p[12 + 4 * j..12 + 4 * j + 4];
            let axis = Vector3::new(q[0], q[1], 1.0).normalize();
            let o = Vector3::new(q[2], q[3], self.z_ref[j]);
            for (k, pts) in frame.iter().enumerate() {
                for v in pts {
                    let real = planes[k].reflect_point(v);
                    let w = real.coords - o;
                    let radial = w - axis * w.dot(&axis);
                    each(j, k, radial.norm() - self.radius_mm);
                }
            }
        }
    }

    /// Point residuals (distance over the point sigma), then the prior rows of the free face
    /// parameters.
    fn residuals_full(&self, p: &[f64], free: &[usize]) -> Vec<f64> {
        let mut r = Vec::new();
        let s = self.point_sigma_mm;
        self.distances(p, |_, _, d| r.push(d / s));
        for &i in free.iter().filter(|&&i| i < 12) {
            r.push(p[i] / self.prior_sigma[i % 3]);
        }
        if free.iter().any(|&i| i < 12) {
            for g in &self.gauge {
                let c: f64 = (0..12).map(|i| g[i] * p[i] / self.prior_sigma[i % 3]).sum();
                r.push(GAUGE_WEIGHT * c);
            }
        }
        r
    }

    /// The first-order gauge of the problem at `x`: for each common move of all rings (tilt
    /// x, y; shift x, y), the change of the `face_free` face parameters that undoes it best
    /// (least squares on the point residuals), in prior units, normalised.
    fn gauge_directions(&self, x: &[f64], face_free: &[usize]) -> Vec<[f64; 12]> {
        let cols = |dirs: &[Vec<f64>]| -> DMatrix<f64> {
            let base = self.point_residuals(x);
            let mut m = DMatrix::zeros(base.len(), dirs.len());
            for (c, d) in dirs.iter().enumerate() {
                let h = 1e-6;
                let xp: Vec<f64> = x.iter().zip(d).map(|(a, b)| a + h * b).collect();
                let xm: Vec<f64> = x.iter().zip(d).map(|(a, b)| a - h * b).collect();
                let (rp, rm) = (self.point_residuals(&xp), self.point_residuals(&xm));
                for i in 0..base.len() {
                    m[(i, c)] = (rp[i] - rm[i]) / (2.0 * h);
                }
            }
            m
        };
        let n = x.len();
        let unit = |i: usize, scale: f64| {
            let mut v = vec![0.0; n];
            v[i] = scale;
            v
        };
        let face_dirs: Vec<Vec<f64>> = face_free
            .iter()
            .map(|&i| unit(i, self.prior_sigma[i % 3]))
            .collect();
        let ring_dirs: Vec<Vec<f64>> = (0..4)
            .map(|m| {
                let mut v = vec![0.0; n];
                for j in 0..self.frames.len() {
                    v[12 + 4 * j + m] = if m < 2 { 1e-3 } else { 0.1 };
                }
                v
            })
            .collect();
        let jf = cols(&face_dirs);
        let jr = cols(&ring_dirs);
        let Some(inv) = (jf.transpose() * &jf).try_inverse() else {
            return Vec::new();
        };
        let sol = -(inv * jf.transpose() * jr);
        (0..4)
            .filter_map(|m| {
                let col = sol.column(m);
                let norm = col.norm();
                (norm > 1e-12).then(|| {
                    let mut g = [0.0; 12];
                    for (k, &i) in face_free.iter().enumerate() {
                        g[i] = col[k] / norm;
                    }
                    g
                })
            })
            .collect()
    }

    /// Point residuals only (distance over the point sigma).
    fn point_residuals(&self, p: &[f64]) -> Vec<f64> {
        let mut r = Vec::new();
        self.distances(p, |_, _, d| r.push(d / self.point_sigma_mm));
        r
    }
}

/// The problem over its free parameters only (the others held at `base`).
struct FreeProblem<'a> {
    inner: &'a RingProblem<'a>,
    base: Vec<f64>,
    free: Vec<usize>,
}

impl Problem for FreeProblem<'_> {
    fn n_params(&self) -> usize {
        self.free.len()
    }

    fn residuals(&self, p: &[f64], out: &mut Vec<f64>) {
        let full = lm::expand_free(&self.base, &self.free, p);
        out.extend(self.inner.residuals_full(&full, &self.free));
    }
}

/// One LM solve over the parameters `free` from `base`; returns the full parameter vector and
/// the solver's result over the free ones.
fn solve_free(problem: &RingProblem<'_>, base: &[f64], free: &[usize]) -> (Vec<f64>, lm::Solution) {
    let fp = FreeProblem {
        inner: problem,
        base: base.to_vec(),
        free: free.to_vec(),
    };
    let x0: Vec<f64> = free.iter().map(|&i| base[i]).collect();
    let res = lm::solve(&fp, &x0, &lm::Options::default());
    (lm::expand_free(base, free, &res.params), res)
}

/// RMS of a slice.
fn rms(v: &[f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
}

/// Thins `pts` evenly to at most `max` points.
fn thin(pts: &[Point3<f64>], max: usize) -> Vec<Point3<f64>> {
    if pts.len() <= max || max == 0 {
        return pts.to_vec();
    }
    (0..max).map(|i| pts[i * pts.len() / max]).collect()
}

/// Solves the four face planes from ring observations, starting from `start`'s faces (the
/// design values) and keeping its stereo pair and probe frame.
pub fn solve_faces(
    start: &Calibration,
    observations: &[RingObservation],
    diameter_mm: f64,
    opts: &FaceSolveOptions,
) -> Result<FaceSolution, FacesError> {
    if !(diameter_mm.is_finite() && diameter_mm > 1.0) {
        return Err(FacesError::Diameter(format!(
            "{diameter_mm} mm: expected a positive bore diameter"
        )));
    }
    if !(opts.tilt_sigma_deg > 0.0 && opts.offset_sigma_mm > 0.0 && opts.outlier_sigmas > 1.0) {
        return Err(FacesError::Options(format!(
            "tilt sigma {} deg, offset sigma {} mm, outlier limit {} sigma: expected positive \
             sigmas and a limit above 1",
            opts.tilt_sigma_deg, opts.offset_sigma_mm, opts.outlier_sigmas
        )));
    }
    let radius = 0.5 * diameter_mm;
    let probe_from_left = start.probe_from_left;
    let left_from_probe = probe_from_left.inverse();
    // Everything in the probe frame: virtual points and starting planes.
    let mut frames: Vec<[Vec<Point3<f64>>; 4]> = Vec::new();
    let mut seqs = Vec::new();
    for o in observations {
        let f: [Vec<Point3<f64>>; 4] = std::array::from_fn(|k| {
            thin(&o.points[k], opts.max_points_per_face)
                .iter()
                .map(|p| probe_from_left.apply(p))
                .collect()
        });
        // A frame needs points on at least three faces to place its ring.
        if f.iter().filter(|v| v.len() >= 20).count() >= 3 {
            frames.push(f);
            seqs.push(o.seq);
        }
    }
    let faces_seen = (0..4)
        .filter(|&k| frames.iter().map(|f| f[k].len()).sum::<usize>() >= 20)
        .count();
    if frames.is_empty() || faces_seen < 4 {
        return Err(FacesError::TooFewPoints(format!(
            "{} of {} frames show the ring on at least three faces, {faces_seen} of 4 faces have \
             20 points or more; need at least one frame and all four faces",
            frames.len(),
            observations.len()
        )));
    }
    let planes_probe: [Plane; 4] =
        std::array::from_fn(|k| transform_plane(&start.prism_faces[k], &probe_from_left));
    let bases: [FaceBasis; 4] = std::array::from_fn(|k| {
        let all: Vec<&Point3<f64>> = frames.iter().flat_map(|f| f[k].iter()).collect();
        let c = all.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / all.len().max(1) as f64;
        FaceBasis::new(&planes_probe[k], &Point3::from(c))
    });
    let prior_sigma = [
        opts.tilt_sigma_deg.to_radians(),
        opts.tilt_sigma_deg.to_radians(),
        opts.offset_sigma_mm,
    ];
    let n_frames = frames.len();
    let ring_params: Vec<usize> = (12..12 + 4 * n_frames).collect();
    let mut free: Vec<usize> = (0..12)
        .filter(|i| i % 3 != 1 || opts.solve_azimuthal_tilt)
        .collect();
    let n_face_free = free.len();
    free.extend(&ring_params);
    let base = vec![0.0; 12 + 4 * n_frames];
    let problem_for = |frames, sigma| RingProblem {
        bases: bases.clone(),
        frames,
        z_ref: z_refs(frames, &bases),
        radius_mm: radius,
        point_sigma_mm: sigma,
        prior_sigma,
        gauge: Vec::new(),
    };
    // 1. Ring poses with the starting faces (the "before" residual).
    let mut p0 = problem_for(&frames, 0.01);
    let (x0, _) = solve_free(&p0, &base, &ring_params);
    // The gauge at the design faces and their best ring poses.
    let gauge = p0.gauge_directions(&x0, &free[..n_face_free]);
    p0.gauge = gauge.clone();
    let mut start_d = Vec::new();
    p0.distances(&x0, |_, _, d| start_d.push(d));
    let start_rms = rms(&start_d);
    // 2. Faces and poses, then drop outliers and re-solve with the noise estimated.
    let (x1, _) = solve_free(&p0, &x0, &free);
    let mut d1 = Vec::new();
    p0.distances(&x1, |_, _, d| d1.push(d));
    let sigma1 = rms(&d1).max(1e-6);
    let limit = opts.outlier_sigmas * sigma1;
    let mut kept = Vec::with_capacity(frames.len());
    let mut rejected = 0usize;
    let mut idx = 0usize;
    let mut d_kept = Vec::new();
    for f in &frames {
        let g: [Vec<Point3<f64>>; 4] = std::array::from_fn(|k| {
            let mut out = Vec::with_capacity(f[k].len());
            for p in &f[k] {
                if d1[idx].abs() <= limit {
                    out.push(*p);
                    d_kept.push(d1[idx]);
                } else {
                    rejected += 1;
                }
                idx += 1;
            }
            out
        });
        kept.push(g);
    }
    let sigma2 = rms(&d_kept).max(1e-6);
    let mut problem = problem_for(&kept, sigma2);
    problem.gauge = gauge.clone();
    let (x, res) = solve_free(&problem, &x1, &free);

    // Residuals per face and frame.
    let mut all = Vec::new();
    let mut per_face: [Vec<f64>; 4] = Default::default();
    let mut per_frame: Vec<Vec<f64>> = vec![Vec::new(); kept.len()];
    problem.distances(&x, |j, k, d| {
        all.push(d);
        per_face[k].push(d);
        per_frame[j].push(d);
    });
    let sd_free = res.std_devs();
    // Standard deviations over the full vector (0 for held parameters).
    let mut sd = vec![0.0; x.len()];
    for (k, &i) in free.iter().enumerate() {
        sd[i] = sd_free[k];
    }
    // Observability: the data-only information on the free face parameters (prior rows
    // removed, ring poses marginalised), in units of the prior.
    let (unobservable, prior_dominated) = face_information(
        &res.normal_matrix,
        &free[..n_face_free],
        &prior_sigma,
        &gauge,
    );
    let held = 12 - n_face_free;
    let left_planes: Vec<FaceResult> = (0..4)
        .map(|k| {
            let pk = &x[3 * k..3 * k + 3];
            let plane_probe = bases[k].plane(pk);
            let n_new = Vector3::from(plane_probe.normal);
            let angle = n_new.angle(&bases[k].n0).to_degrees();
            let offset = n_new.dot(&bases[k].pivot.coords) - plane_probe.d;
            let sig = [
                sd[3 * k].to_degrees(),
                sd[3 * k + 1].to_degrees(),
                sd[3 * k + 2],
            ];
            let ratio = [
                sd[3 * k] / prior_sigma[0],
                sd[3 * k + 1] / prior_sigma[1],
                sd[3 * k + 2] / prior_sigma[2],
            ];
            FaceResult {
                plane: transform_plane(&plane_probe, &left_from_probe),
                angle_change_deg: angle,
                offset_change_mm: -offset,
                sigma: sig,
                sigma_over_prior: ratio,
                points: per_face[k].len(),
                rms_mm: rms(&per_face[k]),
            }
        })
        .collect();
    let rings = (0..kept.len())
        .map(|j| {
            let q = &x[12 + 4 * j..12 + 4 * j + 4];
            let a = Vector3::new(q[0], q[1], 1.0).normalize();
            RingPoseResult {
                seq: seqs[j],
                axis_point_mm: [q[2], q[3], problem.z_ref[j]],
                axis_direction: [a.x, a.y, a.z],
                sigma: std::array::from_fn(|i| sd[12 + 4 * j + i]),
                rms_mm: rms(&per_frame[j]),
            }
        })
        .collect();
    Ok(FaceSolution {
        diameter_mm,
        faces: left_planes,
        rings,
        residual_rms_mm: rms(&all),
        start_residual_rms_mm: start_rms,
        points_used: all.len(),
        points_rejected: rejected,
        frames: kept.len(),
        unobservable_directions: unobservable + held,
        prior_dominated_directions: prior_dominated + held,
        held_at_design: held,
        gauge_directions: gauge,
        iterations: res.iterations,
        options: *opts,
    })
}

/// Mean z of each frame's un-reflected points (through the starting faces), the height where
/// each ring axis is placed.
fn z_refs(frames: &[[Vec<Point3<f64>>; 4]], bases: &[FaceBasis; 4]) -> Vec<f64> {
    frames
        .iter()
        .map(|f| {
            let (mut s, mut n) = (0.0, 0usize);
            for (k, pts) in f.iter().enumerate() {
                let pl = bases[k].plane(&[0.0; 3]);
                for v in pts {
                    s += pl.reflect_point(v).z;
                    n += 1;
                }
            }
            s / n.max(1) as f64
        })
        .collect()
}

/// Directions of the free face parameters that the ring data alone do not determine: from the
/// normal matrix (free parameters, face ones first) without the prior rows, the ring poses
/// marginalised (Schur complement), scaled by the prior sigmas. Returns (eigenvalues below
/// 1e-6 of the largest: unobservable; eigenvalues below 1: the prior carries more
/// information than the data).
fn face_information(
    jtj: &DMatrix<f64>,
    face_free: &[usize],
    prior_sigma: &[f64; 3],
    gauge: &[[f64; 12]],
) -> (usize, usize) {
    let nf = face_free.len();
    let n = jtj.nrows();
    let sig: Vec<f64> = face_free.iter().map(|&i| prior_sigma[i % 3]).collect();
    let mut a = jtj.view((0, 0), (nf, nf)).clone_owned();
    for (k, s) in sig.iter().enumerate() {
        a[(k, k)] -= 1.0 / (s * s);
    }
    for g in gauge {
        let row: Vec<f64> = face_free
            .iter()
            .map(|&i| GAUGE_WEIGHT * g[i] / prior_sigma[i % 3])
            .collect();
        for i in 0..nf {
            for j in 0..nf {
                a[(i, j)] -= row[i] * row[j];
            }
        }
    }
    let prior_sigma = &sig;
    let b = jtj.view((0, nf), (nf, n - nf)).clone_owned();
    let c = jtj.view((nf, nf), (n - nf, n - nf)).clone_owned();
    let Some(c_inv) = c.try_inverse() else {
        return (nf, nf);
    };
    let info = a - &b * c_inv * b.transpose();
    let d = DMatrix::from_fn(nf, nf, |i, j| if i == j { prior_sigma[i] } else { 0.0 });
    let scaled = &d * info * &d;
    let sym = (&scaled + scaled.transpose()) * 0.5;
    let eig = sym.symmetric_eigen();
    let max = eig.eigenvalues.iter().cloned().fold(0.0, f64::max);
    let unobservable = eig.eigenvalues.iter().filter(|&&e| e < 1e-6 * max).count();
    let weak = eig.eigenvalues.iter().filter(|&&e| e < 1.0).count();
    (unobservable, weak)
}

/// `start` with the solved faces and a provenance saying where they came from.
pub fn apply_solution(start: &Calibration, sol: &FaceSolution, command: &str) -> Calibration {
    let mut cal = start.clone();
    for (k, f) in sol.faces.iter().enumerate() {
        cal.prism_faces[k] = f.plane;
    }
    let p = &mut cal.provenance;
    p.notes.retain(|n| !n.starts_with("prism faces"));
    p.notes.push(format!(
        "prism faces from setting ring D={:.3} mm, {} frames, {} points, residual RMS {:.4} mm \
         (design faces: {:.4} mm); prior: tilt sigma {} deg, offset sigma {} mm",
        sol.diameter_mm,
        sol.frames,
        sol.points_used,
        sol.residual_rms_mm,
        sol.start_residual_rms_mm,
        sol.options.tilt_sigma_deg,
        sol.options.offset_sigma_mm
    ));
    p.date = crate::base::now_iso8601();
    if !p.command.is_empty() {
        p.command = format!("{}; {command}", p.command);
    } else {
        p.command = command.to_string();
    }
    cal
}
