//! Stereo calibration of two cameras (or the rig's two virtual cameras on one sensor) from
//! paired views of a planar target: both single-camera calibrations, then a joint
//! Levenberg-Marquardt refinement of both intrinsics, the relative pose (OpenCV convention:
//! x_r = R x_l + T) and every left-camera target pose; the epipolar geometry follows from R, T.

use super::camera::{
    calibrate_camera, flag_outliers, intrinsics_from_slice, intrinsics_to_vec, view_residuals,
    MonoCalibration, Pose, SolveOptions, View,
};
use super::CalibError;
use crate::base::lm::{self, Problem};
use crate::base::{Intrinsics, RigidTransform};
use nalgebra::{DMatrix, Matrix3, Point2, Point3, Rotation3, Vector3};

/// One target placement seen by both cameras (same features, same order).
#[derive(Debug, Clone, PartialEq)]
pub struct StereoView {
    /// Name for reports (the image file(s)).
    pub name: String,
    /// Features in the left image, full-sensor pixels.
    pub left: Vec<Point2<f64>>,
    /// The same features in the right image, full-sensor pixels.
    pub right: Vec<Point2<f64>>,
    /// Target points, mm (Z = 0).
    pub object_points: Vec<Point3<f64>>,
}

/// Result of a stereo calibration.
#[derive(Debug, Clone)]
pub struct StereoCalibration {
    /// Left camera intrinsics.
    pub left: Intrinsics,
    /// Right camera intrinsics.
    pub right: Intrinsics,
    /// Right from left: x_r = R x_l + T.
    pub right_from_left: RigidTransform,
    /// |T|, mm.
    pub baseline_mm: f64,
    /// Overall RMS reprojection error over both images, pixels.
    pub rms_px: f64,
    /// RMS per view (both images), pixels.
    pub per_view_rms_px: Vec<f64>,
    /// Views flagged as outliers.
    pub outliers: Vec<usize>,
    /// Left-camera target pose of every view.
    pub left_poses: Vec<Pose>,
    /// Essential matrix E = [T]x R (normalised coordinates: x_r^T E x_l = 0).
    pub essential: Matrix3<f64>,
    /// Fundamental matrix for undistorted pixels: p_r^T F p_l = 0.
    pub fundamental: Matrix3<f64>,
    /// Standard deviations of R (rotation vector, rad) and T (mm): [rx ry rz tx ty tz].
    pub pose_std_devs: [f64; 6],
    /// Standard deviations of the left and right intrinsics from the joint solve, in
    /// [`super::camera::INTRINSIC_NAMES`] order (0 for fixed parameters).
    pub intrinsic_std_devs: [[f64; NI]; 2],
    /// The single-camera calibrations the joint solve started from.
    pub mono: [MonoCalibration; 2],
}

fn skew(t: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -t.z, t.y, t.z, 0.0, -t.x, -t.y, t.x, 0.0)
}

/// Epipolar geometry (E, F) of a calibrated pair.
pub fn epipolar(
    left: &Intrinsics,
    right: &Intrinsics,
    rt: &RigidTransform,
) -> (Matrix3<f64>, Matrix3<f64>) {
    let e = skew(&rt.t()) * rt.r();
    let kl = super::camera::camera_matrix(left);
    let kr = super::camera::camera_matrix(right);
    let f = match (kl.try_inverse(), kr.try_inverse()) {
        (Some(il), Some(ir)) => ir.transpose() * e * il,
        _ => Matrix3::zeros(),
    };
    (e, f)
}

struct StereoProblem<'a> {
    views: &'a [StereoView],
    base: Vec<f64>,
    free: Vec<usize>,
    offsets: Vec<usize>,
    /// The right camera uses the left camera's intrinsics (its own slots are unused).
    shared: bool,
}

const NI: usize = 10;
const POSE0: usize = 2 * NI + 6;

impl StereoProblem<'_> {
    fn full(&self, p: &[f64]) -> Vec<f64> {
        lm::expand_free(&self.base, &self.free, p)
    }

    fn view_res(&self, f: &[f64], i: usize, out: &mut Vec<f64>) {
        let kl = intrinsics_from_slice(&f[0..NI]);
        let kr = if self.shared {
            kl
        } else {
            intrinsics_from_slice(&f[NI..2 * NI])
        };
        let rel = Pose {
            rvec: Vector3::new(f[2 * NI], f[2 * NI + 1], f[2 * NI + 2]),
            t: Vector3::new(f[2 * NI + 3], f[2 * NI + 4], f[2 * NI + 5]),
        };
        let o = POSE0 + 6 * i;
        let pl = Pose {
            rvec: Vector3::new(f[o], f[o + 1], f[o + 2]),
            t: Vector3::new(f[o + 3], f[o + 4], f[o + 5]),
        };
        let rr = rel.rotation() * pl.rotation();
        let pr = Pose::from_parts(&rr, &(rel.rotation() * pl.t + rel.t));
        let v = &self.views[i];
        let vl = View {
            name: String::new(),
            image_points: v.left.clone(),
            object_points: v.object_points.clone(),
        };
        let vr = View {
            name: String::new(),
            image_points: v.right.clone(),
            object_points: v.object_points.clone(),
        };
        view_residuals(&kl, &pl, &vl, out);
        view_residuals(&kr, &pr, &vr, out);
    }
}

impl Problem for StereoProblem<'_> {
    fn n_params(&self) -> usize {
        self.free.len()
    }

    fn residuals(&self, p: &[f64], out: &mut Vec<f64>) {
        let f = self.full(p);
        for i in 0..self.views.len() {
            self.view_res(&f, i, out);
        }
    }

    fn jacobian(&self, p: &[f64], j: &mut DMatrix<f64>) -> bool {
        lm::block_jacobian(
            &self.full(p),
            &self.free,
            POSE0,
            6,
            &self.offsets,
            j,
            |f, i, out| self.view_res(f, i, out),
        );
        true
    }
}

fn side_of(views: &[StereoView], right: bool) -> Vec<View> {
    views
        .iter()
        .map(|v| View {
            name: v.name.clone(),
            image_points: if right {
                v.right.clone()
            } else {
                v.left.clone()
            },
            object_points: v.object_points.clone(),
        })
        .collect()
}

fn relative(l: &Pose, r: &Pose) -> Matrix3<f64> {
    r.rotation() * l.rotation().transpose()
}

/// Rotation angle between two rotation matrices, radians. The trace is clamped: rounding can
/// put (trace - 1) / 2 just above 1 for nearly equal rotations, where `Rotation3::angle` gives NaN
/// (which once left a view's feature order unaligned).
fn angle_between(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    (((a.transpose() * b).trace() - 1.0) / 2.0)
        .clamp(-1.0, 1.0)
        .acos()
}

/// Reverses the right feature order of views whose relative pose disagrees with the majority
/// by a half turn; returns the views and the number reversed.
fn align_orderings(
    views: &[StereoView],
    left: &[Pose],
    right: &mut [Pose],
) -> (Vec<StereoView>, usize) {
    let half_turn = Matrix3::new(-1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0);
    let options: Vec<[Matrix3<f64>; 2]> = views
        .iter()
        .enumerate()
        .map(|(i, _)| {
            let flipped = Pose::from_parts(&(right[i].rotation() * half_turn), &right[i].t);
            [relative(&left[i], &right[i]), relative(&left[i], &flipped)]
        })
        .collect();
    // Reference: the candidate relative rotation most views agree with (within 5 degrees).
    let tol = 5f64.to_radians();
    let mut best = (
        0,
        options
            .first()
            .map(|o| o[0])
            .unwrap_or_else(Matrix3::identity),
    );
    for o in options.iter().flatten() {
        let n = options
            .iter()
            .filter(|p| p.iter().any(|q| angle_between(q, o) < tol))
            .count();
        if n > best.0 {
            best = (n, *o);
        }
    }
    let mut out = views.to_vec();
    let mut flips = 0;
    for (i, o) in options.iter().enumerate() {
        if angle_between(&o[1], &best.1) < angle_between(&o[0], &best.1) {
            out[i].right.reverse();
            flips += 1;
        }
    }
    (out, flips)
}

/// Calibrates a stereo pair. `centre_guess` per camera: the principal point to start from if
/// Zhang's closed form is degenerate (e.g. the centre of that camera's sensor region).
pub fn calibrate_stereo(
    views: &[StereoView],
    image_size: [u32; 2],
    centre_guess: [[f64; 2]; 2],
    opts: &SolveOptions,
) -> Result<StereoCalibration, CalibError> {
    let side = |right: bool| side_of(views, right);
    let ml = calibrate_camera(&side(false), image_size, centre_guess[0], opts)?;
    let mut mr = calibrate_camera(&side(true), image_size, centre_guess[1], opts)?;
    // A grid target is symmetric under a 180-degree turn: make the right images' feature order
    // agree with the left ones, choosing per view the order whose relative pose agrees with
    // the majority of views.
    let (aligned, flips) = align_orderings(views, &ml.poses, &mut mr.poses);
    let views: &[StereoView] = &aligned;
    if flips > 0 {
        mr = calibrate_camera(&side_of(views, true), image_size, centre_guess[1], opts)?;
    }
    // Start R, T: the view whose relative pose is the median in translation.
    let rels: Vec<Pose> = ml
        .poses
        .iter()
        .zip(&mr.poses)
        .map(|(l, r)| {
            let rot = r.rotation() * l.rotation().transpose();
            Pose::from_parts(&rot, &(r.t - rot * l.t))
        })
        .collect();
    let mut idx: Vec<usize> = (0..rels.len()).collect();
    idx.sort_by(|&a, &b| rels[a].t.norm().total_cmp(&rels[b].t.norm()));
    let rel0 = rels[idx[idx.len() / 2]];

    let mut base: Vec<f64> = intrinsics_to_vec(&ml.intrinsics).to_vec();
    base.extend_from_slice(&intrinsics_to_vec(&mr.intrinsics));
    base.extend_from_slice(&[
        rel0.rvec.x,
        rel0.rvec.y,
        rel0.rvec.z,
        rel0.t.x,
        rel0.t.y,
        rel0.t.z,
    ]);
    for p in &ml.poses {
        base.extend_from_slice(&[p.rvec.x, p.rvec.y, p.rvec.z, p.t.x, p.t.y, p.t.z]);
    }
    let mut offsets = Vec::new();
    let mut acc = 0;
    for v in views {
        offsets.push(acc);
        acc += 2 * (v.left.len() + v.right.len());
    }
    offsets.push(acc);
    let shared = opts.shared_intrinsics;
    let free: Vec<usize> = (0..base.len())
        .filter(|&i| i >= 2 * NI || !(opts.fixed[i % NI] || (shared && i >= NI)))
        .collect();
    let prob = StereoProblem {
        views,
        base,
        free,
        offsets: offsets.clone(),
        shared,
    };
    let start: Vec<f64> = prob.free.iter().map(|&i| prob.base[i]).collect();
    let res = lm::solve(&prob, &start, &lm::Options::default());
    let f = prob.full(&res.params);
    let sd = res.std_devs();
    let mut pose_std_devs = [0.0; 6];
    let mut intrinsic_std_devs = [[0.0; NI]; 2];
    for (k, &gi) in prob.free.iter().enumerate() {
        if (2 * NI..POSE0).contains(&gi) {
            pose_std_devs[gi - 2 * NI] = sd[k];
        } else if gi < 2 * NI {
            intrinsic_std_devs[gi / NI][gi % NI] = sd[k];
        }
    }
    if shared {
        intrinsic_std_devs[1] = intrinsic_std_devs[0];
    }
    let left = intrinsics_from_slice(&f[0..NI]);
    let right = if shared {
        left
    } else {
        intrinsics_from_slice(&f[NI..2 * NI])
    };
    let rel = Pose {
        rvec: Vector3::new(f[2 * NI], f[2 * NI + 1], f[2 * NI + 2]),
        t: Vector3::new(f[2 * NI + 3], f[2 * NI + 4], f[2 * NI + 5]),
    };
    let right_from_left =
        RigidTransform::from_parts(&Rotation3::from_scaled_axis(rel.rvec).into_inner(), &rel.t);
    let per_view_rms_px: Vec<f64> = (0..views.len())
        .map(|i| {
            let r = &res.residuals[offsets[i]..offsets[i + 1]];
            (r.iter().map(|x| x * x).sum::<f64>() / (r.len() / 2) as f64).sqrt()
        })
        .collect();
    let rms_px = (res.cost / (acc / 2) as f64).sqrt();
    let left_poses = (0..views.len())
        .map(|i| {
            let o = POSE0 + 6 * i;
            Pose {
                rvec: Vector3::new(f[o], f[o + 1], f[o + 2]),
                t: Vector3::new(f[o + 3], f[o + 4], f[o + 5]),
            }
        })
        .collect();
    let (essential, fundamental) = epipolar(&left, &right, &right_from_left);
    Ok(StereoCalibration {
        left,
        right,
        baseline_mm: rel.t.norm(),
        right_from_left,
        rms_px,
        outliers: flag_outliers(&per_view_rms_px, opts.outlier_factor),
        per_view_rms_px,
        left_poses,
        essential,
        fundamental,
        pose_std_devs,
        intrinsic_std_devs,
        mono: [ml, mr],
    })
}
