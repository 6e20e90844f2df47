//! Single-camera calibration: homographies by normalised DLT, Zhang's closed form for the
//! intrinsics, then joint Levenberg-Marquardt refinement of intrinsics, Brown-Conrady distortion
//! and every target pose (Z. Zhang, MSR-TR-98-71, Sec. 3; OpenCV's calibrateCamera model).

use super::CalibError;
use crate::base::lm::{self, Problem};
use crate::base::{Intrinsics, RigidTransform};
use nalgebra::{DMatrix, Matrix3, Point2, Point3, Rotation3, SymmetricEigen, Vector3};
use serde::{Deserialize, Serialize};

/// Names of the intrinsic parameters, in the solver's order.
pub const INTRINSIC_NAMES: [&str; 10] =
    ["fx", "fy", "cx", "cy", "skew", "k1", "k2", "p1", "p2", "k3"];

/// One image of a planar target: detected image points and the matching target points (Z = 0).
#[derive(Debug, Clone, PartialEq)]
pub struct View {
    /// Image name (file), for reports.
    pub name: String,
    /// Detected feature positions, full-sensor pixels.
    pub image_points: Vec<Point2<f64>>,
    /// The same features on the target, mm (Z = 0).
    pub object_points: Vec<Point3<f64>>,
}

/// Which parameters the solver estimates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SolveOptions {
    /// Per parameter in [`INTRINSIC_NAMES`] order: true = held at its start value.
    pub fixed: [bool; 10],
    /// An image is flagged an outlier when its RMS exceeds this multiple of the median.
    pub outlier_factor: f64,
    /// Stereo only: both cameras share one set of intrinsics (the rig's two virtual cameras
    /// are one real lens seen through flat mirrors).
    #[serde(default)]
    pub shared_intrinsics: bool,
}

impl SolveOptions {
    /// Full Brown-Conrady (k1 k2 p1 p2 k3), zero skew: OpenCV's default model.
    pub fn brown_conrady() -> Self {
        let mut fixed = [false; 10];
        fixed[4] = true;
        Self {
            fixed,
            outlier_factor: 3.0,
            shared_intrinsics: false,
        }
    }

    /// Zhang's model: fx, fy, skew, principal point, radial k1 k2 only.
    pub fn zhang() -> Self {
        let mut fixed = [false; 10];
        fixed[7] = true;
        fixed[8] = true;
        fixed[9] = true;
        Self {
            fixed,
            outlier_factor: 3.0,
            shared_intrinsics: false,
        }
    }

    /// Stereo: both cameras share one set of intrinsics (see [`SolveOptions::shared_intrinsics`]).
    pub fn shared(mut self, shared: bool) -> Self {
        self.shared_intrinsics = shared;
        self
    }

    /// Holds the named parameters (from [`INTRINSIC_NAMES`]) fixed; unknown names are an error.
    pub fn fix(mut self, names: &[&str]) -> Result<Self, CalibError> {
        for n in names {
            let i = INTRINSIC_NAMES.iter().position(|x| x == n).ok_or_else(|| {
                CalibError::Options(format!(
                    "unknown parameter `{n}` to fix: expected one of {}",
                    INTRINSIC_NAMES.join(", ")
                ))
            })?;
            self.fixed[i] = true;
        }
        Ok(self)
    }
}

/// A target pose: camera-from-target as a Rodrigues rotation vector and translation (mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Rotation vector (axis * angle, radians).
    pub rvec: Vector3<f64>,
    /// Translation, mm.
    pub t: Vector3<f64>,
}

impl Pose {
    /// Rotation matrix.
    pub fn rotation(&self) -> Matrix3<f64> {
        Rotation3::from_scaled_axis(self.rvec).into_inner()
    }

    /// Maps a target point into the camera frame.
    pub fn apply(&self, p: &Point3<f64>) -> Point3<f64> {
        Point3::from(self.rotation() * p.coords + self.t)
    }

    /// As a [`RigidTransform`] (camera from target).
    pub fn to_transform(&self) -> RigidTransform {
        RigidTransform::from_parts(&self.rotation(), &self.t)
    }

    /// From a rotation matrix and translation.
    pub fn from_parts(r: &Matrix3<f64>, t: &Vector3<f64>) -> Self {
        let rot = Rotation3::from_matrix_unchecked(*r);
        Self {
            rvec: rot.scaled_axis(),
            t: *t,
        }
    }
}

/// Result of a single-camera calibration.
#[derive(Debug, Clone)]
pub struct MonoCalibration {
    /// Estimated intrinsics and distortion.
    pub intrinsics: Intrinsics,
    /// Standard deviations in [`INTRINSIC_NAMES`] order (0 for fixed parameters).
    pub std_devs: [f64; 10],
    /// Camera-from-target pose of every view.
    pub poses: Vec<Pose>,
    /// RMS reprojection error per view, pixels.
    pub per_image_rms_px: Vec<f64>,
    /// Overall RMS reprojection error sqrt(sum |e|^2 / points), pixels (OpenCV's definition).
    pub rms_px: f64,
    /// Indices of views whose RMS is an outlier.
    pub outliers: Vec<usize>,
    /// Iterations of the refinement.
    pub iterations: usize,
}

/// Intrinsics as the solver's parameter vector.
pub fn intrinsics_to_vec(k: &Intrinsics) -> [f64; 10] {
    let [k1, k2, p1, p2, k3] = k.dist;
    [k.fx, k.fy, k.cx, k.cy, k.skew, k1, k2, p1, p2, k3]
}

/// Intrinsics from the solver's parameter vector.
pub fn intrinsics_from_slice(v: &[f64]) -> Intrinsics {
    Intrinsics {
        fx: v[0],
        fy: v[1],
        cx: v[2],
        cy: v[3],
        skew: v[4],
        dist: [v[5], v[6], v[7], v[8], v[9]],
    }
}

fn normalising_transform(pts: &[Point2<f64>]) -> Matrix3<f64> {
    let n = pts.len() as f64;
    let (mx, my) = pts.iter().fold((0.0, 0.0), |a, p| (a.0 + p.x, a.1 + p.y));
    let (mx, my) = (mx / n, my / n);
    let d: f64 = pts
        .iter()
        .map(|p| ((p.x - mx).powi(2) + (p.y - my).powi(2)).sqrt())
        .sum::<f64>()
        / n;
    let s = if d > 0.0 {
        std::f64::consts::SQRT_2 / d
    } else {
        1.0
    };
    Matrix3::new(s, 0.0, -s * mx, 0.0, s, -s * my, 0.0, 0.0, 1.0)
}

fn apply_h(h: &Matrix3<f64>, p: &Point2<f64>) -> Point2<f64> {
    let v = h * Vector3::new(p.x, p.y, 1.0);
    Point2::new(v.x / v.z, v.y / v.z)
}

fn smallest_eigenvector(m: DMatrix<f64>) -> nalgebra::DVector<f64> {
    let e = SymmetricEigen::new(m);
    let (mut best, mut bv) = (0, f64::INFINITY);
    for (i, v) in e.eigenvalues.iter().enumerate() {
        if *v < bv {
            bv = *v;
            best = i;
        }
    }
    e.eigenvectors.column(best).into_owned()
}

/// Homography image ~ H * (X, Y, 1) by the normalised DLT (Hartley & Zisserman, Alg. 4.2).
pub fn homography_dlt(object: &[Point2<f64>], image: &[Point2<f64>]) -> Option<Matrix3<f64>> {
    if object.len() < 4 || object.len() != image.len() {
        return None;
    }
    let to = normalising_transform(object);
    let ti = normalising_transform(image);
    let mut a = DMatrix::zeros(2 * object.len(), 9);
    for (k, (o, i)) in object.iter().zip(image).enumerate() {
        let o = apply_h(&to, o);
        let i = apply_h(&ti, i);
        let (x, y, u, v) = (o.x, o.y, i.x, i.y);
        let r0 = [-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u];
        let r1 = [0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v];
        for c in 0..9 {
            a[(2 * k, c)] = r0[c];
            a[(2 * k + 1, c)] = r1[c];
        }
    }
    let h = smallest_eigenvector(a.transpose() * &a);
    let hn = Matrix3::from_row_slice(h.as_slice());
    let h = ti.try_inverse()? * hn * to;
    let s = h[(2, 2)];
    if !s.is_finite() || s.abs() < 1e-300 {
        return Some(h);
    }
    Some(h / s)
}

/// Zhang's closed-form intrinsics from three or more homographies (MSR-TR-98-71, Sec. 3.1 and
/// Appendix B); `zero_skew` adds the constraint B12 = 0. `None` when the views are degenerate.
pub fn zhang_closed_form(
    homographies: &[Matrix3<f64>],
    image_size: [u32; 2],
    zero_skew: bool,
) -> Option<Matrix3<f64>> {
    // Condition: work in image coordinates scaled to about [-1, 1].
    let s = 2.0 / f64::from(image_size[0].max(image_size[1]));
    let n = Matrix3::new(
        s,
        0.0,
        -s * f64::from(image_size[0]) / 2.0,
        0.0,
        s,
        -s * f64::from(image_size[1]) / 2.0,
        0.0,
        0.0,
        1.0,
    );
    let rows = 2 * homographies.len() + usize::from(zero_skew);
    let mut v = DMatrix::zeros(rows, 6);
    let vij = |h: &Matrix3<f64>, i: usize, j: usize| {
        let hi = h.column(i);
        let hj = h.column(j);
        [
            hi[0] * hj[0],
            hi[0] * hj[1] + hi[1] * hj[0],
            hi[1] * hj[1],
            hi[2] * hj[0] + hi[0] * hj[2],
            hi[2] * hj[1] + hi[1] * hj[2],
            hi[2] * hj[2],
        ]
    };
    for (k, h) in homographies.iter().enumerate() {
        let h = n * h;
        let h = h / h.column(0).norm().max(1e-300);
        let v12 = vij(&h, 0, 1);
        let v11 = vij(&h, 0, 0);
        let v22 = vij(&h, 1, 1);
        for c in 0..6 {
            v[(2 * k, c)] = v12[c];
            v[(2 * k + 1, c)] = v11[c] - v22[c];
        }
    }
    if zero_skew {
        v[(rows - 1, 1)] = 10.0;
    }
    let b = smallest_eigenvector(v.transpose() * &v);
    let (mut b11, mut b12, mut b22, mut b13, mut b23, mut b33) =
        (b[0], b[1], b[2], b[3], b[4], b[5]);
    if b11 < 0.0 {
        b11 = -b11;
        b12 = -b12;
        b22 = -b22;
        b13 = -b13;
        b23 = -b23;
        b33 = -b33;
    }
    let den = b11 * b22 - b12 * b12;
    if den <= 0.0 {
        return None;
    }
    let v0 = (b12 * b13 - b11 * b23) / den;
    let lambda = b33 - (b13 * b13 + v0 * (b12 * b13 - b11 * b23)) / b11;
    if lambda / b11 <= 0.0 {
        return None;
    }
    let alpha = (lambda / b11).sqrt();
    let beta = (lambda * b11 / den).sqrt();
    let gamma = -b12 * alpha * alpha * beta / lambda;
    let u0 = gamma * v0 / beta - b13 * alpha * alpha / lambda;
    let kn = Matrix3::new(alpha, gamma, u0, 0.0, beta, v0, 0.0, 0.0, 1.0);
    let k = n.try_inverse()? * kn;
    let k = k / k[(2, 2)];
    let ok = k.iter().all(|x| x.is_finite()) && k[(0, 0)] > 0.0 && k[(1, 1)] > 0.0;
    ok.then_some(k)
}

/// OpenCV-style start when the closed form fails: principal point given, fx, fy from the
/// orthogonality constraints of every homography (least squares).
pub fn focal_from_homographies(
    homographies: &[Matrix3<f64>],
    cx: f64,
    cy: f64,
) -> Option<(f64, f64)> {
    let t = Matrix3::new(1.0, 0.0, -cx, 0.0, 1.0, -cy, 0.0, 0.0, 1.0);
    let mut a = DMatrix::zeros(2 * homographies.len(), 2);
    let mut b = nalgebra::DVector::zeros(2 * homographies.len());
    for (k, h) in homographies.iter().enumerate() {
        let h = t * h;
        let (h1, h2) = (h.column(0).into_owned(), h.column(1).into_owned());
        let s = h1.norm().max(h2.norm()).max(1e-300);
        let (h1, h2) = (h1 / s, h2 / s);
        a[(2 * k, 0)] = h1.x * h2.x;
        a[(2 * k, 1)] = h1.y * h2.y;
        b[2 * k] = -h1.z * h2.z;
        a[(2 * k + 1, 0)] = h1.x * h1.x - h2.x * h2.x;
        a[(2 * k + 1, 1)] = h1.y * h1.y - h2.y * h2.y;
        b[2 * k + 1] = -(h1.z * h1.z - h2.z * h2.z);
    }
    let x = (a.transpose() * &a).try_inverse()? * a.transpose() * &b;
    if x[0] <= 0.0 || x[1] <= 0.0 {
        // Fall back to a common focal length (one unknown).
        let num: f64 = (0..a.nrows()).map(|i| (a[(i, 0)] + a[(i, 1)]) * b[i]).sum();
        let den: f64 = (0..a.nrows())
            .map(|i| (a[(i, 0)] + a[(i, 1)]).powi(2))
            .sum();
        let w = num / den;
        return (w > 0.0).then(|| (1.0 / w.sqrt(), 1.0 / w.sqrt()));
    }
    Some((1.0 / x[0].sqrt(), 1.0 / x[1].sqrt()))
}

/// Target pose from a homography and the camera matrix (Zhang Sec. 3.1), re-orthonormalised.
pub fn pose_from_homography(k: &Matrix3<f64>, h: &Matrix3<f64>) -> Option<Pose> {
    let kinv = k.try_inverse()?;
    let m = kinv * h;
    let (a1, a2, a3) = (
        m.column(0).into_owned(),
        m.column(1).into_owned(),
        m.column(2).into_owned(),
    );
    let mut lam = 1.0 / a1.norm();
    if (lam * a3).z < 0.0 {
        lam = -lam;
    }
    let r1 = a1 * lam;
    let r2 = a2 * lam;
    let r3 = r1.cross(&r2);
    let q = Matrix3::from_columns(&[r1, r2, r3]);
    let svd = q.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let mut r = u * vt;
    if r.determinant() < 0.0 {
        r = -r;
    }
    let t = a3 * lam;
    Some(Pose::from_parts(&r, &t))
}

/// Pixel residuals (projected - observed) of one view, 2 per point.
pub fn view_residuals(k: &Intrinsics, pose: &Pose, view: &View, out: &mut Vec<f64>) {
    let r = pose.rotation();
    for (x, m) in view.object_points.iter().zip(&view.image_points) {
        let pc = r * x.coords + pose.t;
        let z = if pc.z.abs() < 1e-9 { 1e-9 } else { pc.z };
        let (xd, yd) = k.distort_normalized(pc.x / z, pc.y / z);
        let p = k.normalized_to_pixel(xd, yd);
        out.push(p.x - m.x);
        out.push(p.y - m.y);
    }
}

struct MonoProblem<'a> {
    views: &'a [View],
    /// Full parameter vector at the start: 10 intrinsics then 6 per view.
    base: Vec<f64>,
    /// Indices of the free parameters in the full vector.
    free: Vec<usize>,
    /// Residual row offset of each view.
    offsets: Vec<usize>,
}

impl MonoProblem<'_> {
    fn full(&self, p: &[f64]) -> Vec<f64> {
        lm::expand_free(&self.base, &self.free, p)
    }

    fn view_res(&self, f: &[f64], i: usize, out: &mut Vec<f64>) {
        let k = intrinsics_from_slice(&f[0..10]);
        let o = 10 + 6 * i;
        let pose = Pose {
            rvec: Vector3::new(f[o], f[o + 1], f[o + 2]),
            t: Vector3::new(f[o + 3], f[o + 4], f[o + 5]),
        };
        view_residuals(&k, &pose, &self.views[i], out);
    }
}

impl Problem for MonoProblem<'_> {
    fn n_params(&self) -> usize {
        self.free.len()
    }

    fn residuals(&self, p: &[f64], out: &mut Vec<f64>) {
        let f = self.full(p);
        out.reserve(*self.offsets.last().unwrap_or(&0));
        for i in 0..self.views.len() {
            self.view_res(&f, i, out);
        }
    }

    fn jacobian(&self, p: &[f64], j: &mut DMatrix<f64>) -> bool {
        lm::block_jacobian(
            &self.full(p),
            &self.free,
            10,
            6,
            &self.offsets,
            j,
            |f, i, out| self.view_res(f, i, out),
        );
        true
    }
}

/// Minimum number of views the solver accepts.
pub const MIN_VIEWS: usize = 3;

/// Starting intrinsics from the views' homographies: Zhang's closed form, or OpenCV's
/// principal-point-at-centre start where the closed form is degenerate.
pub fn initial_intrinsics(
    views: &[View],
    image_size: [u32; 2],
    centre_guess: [f64; 2],
    zero_skew: bool,
) -> Result<(Intrinsics, Vec<Matrix3<f64>>), CalibError> {
    let mut hs = Vec::new();
    for v in views {
        let obj: Vec<Point2<f64>> = v
            .object_points
            .iter()
            .map(|p| Point2::new(p.x, p.y))
            .collect();
        let h = homography_dlt(&obj, &v.image_points).ok_or_else(|| {
            CalibError::Degenerate(format!(
                "view {}: homography could not be estimated",
                v.name
            ))
        })?;
        hs.push(h);
    }
    let inside = |k: &Matrix3<f64>| {
        let (w, h) = (f64::from(image_size[0]), f64::from(image_size[1]));
        k[(0, 2)] > -0.25 * w
            && k[(0, 2)] < 1.25 * w
            && k[(1, 2)] > -0.25 * h
            && k[(1, 2)] < 1.25 * h
            && (k[(0, 0)] / k[(1, 1)] - 1.0).abs() < 0.2
    };
    let k = match zhang_closed_form(&hs, image_size, zero_skew).filter(inside) {
        Some(k) => Intrinsics {
            fx: k[(0, 0)],
            fy: k[(1, 1)],
            cx: k[(0, 2)],
            cy: k[(1, 2)],
            skew: if zero_skew { 0.0 } else { k[(0, 1)] },
            dist: [0.0; 5],
        },
        None => {
            let (fx, fy) = focal_from_homographies(&hs, centre_guess[0], centre_guess[1])
                .ok_or_else(|| CalibError::Degenerate("no focal length fits the views' homographies (all views parallel to the image?)".into()))?;
            Intrinsics {
                fx,
                fy,
                cx: centre_guess[0],
                cy: centre_guess[1],
                skew: 0.0,
                dist: [0.0; 5],
            }
        }
    };
    Ok((k, hs))
}

/// The camera matrix of intrinsics (no distortion).
pub fn camera_matrix(k: &Intrinsics) -> Matrix3<f64> {
    Matrix3::new(k.fx, k.skew, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0)
}

/// Calibrates one camera from views of a planar target. `image_size` is the sensor (full-sensor
/// pixels); `centre_guess` the principal point to start from if Zhang's closed form is degenerate.
pub fn calibrate_camera(
    views: &[View],
    image_size: [u32; 2],
    centre_guess: [f64; 2],
    opts: &SolveOptions,
) -> Result<MonoCalibration, CalibError> {
    if views.len() < MIN_VIEWS {
        return Err(CalibError::TooFewViews {
            found: views.len(),
            needed: MIN_VIEWS,
        });
    }
    let (k0, hs) = initial_intrinsics(views, image_size, centre_guess, opts.fixed[4])?;
    let km = camera_matrix(&k0);
    let mut base: Vec<f64> = intrinsics_to_vec(&k0).to_vec();
    for (v, h) in views.iter().zip(&hs) {
        let pose = pose_from_homography(&km, h).ok_or_else(|| {
            CalibError::Degenerate(format!("view {}: no pose from its homography", v.name))
        })?;
        base.extend_from_slice(&[
            pose.rvec.x,
            pose.rvec.y,
            pose.rvec.z,
            pose.t.x,
            pose.t.y,
            pose.t.z,
        ]);
    }
    let mut offsets = Vec::new();
    let mut acc = 0;
    for v in views {
        offsets.push(acc);
        acc += 2 * v.image_points.len();
    }
    offsets.push(acc);
    let run = |base: Vec<f64>, fixed: &[bool; 10]| {
        let free: Vec<usize> = (0..base.len()).filter(|&i| i >= 10 || !fixed[i]).collect();
        let prob = MonoProblem {
            views,
            base,
            free,
            offsets: offsets.clone(),
        };
        let start: Vec<f64> = prob.free.iter().map(|&i| prob.base[i]).collect();
        let res = lm::solve(&prob, &start, &lm::Options::default());
        let full = prob.full(&res.params);
        (prob.free, full, res)
    };
    // Stage 1: intrinsics without distortion (a good start for strongly distorted lenses
    // is reached faster), then everything the options free.
    let mut stage1 = opts.fixed;
    for f in stage1.iter_mut().skip(5) {
        *f = true;
    }
    let (_, full1, _) = run(base, &stage1);
    let (free, full, res) = run(full1, &opts.fixed);
    let sd = res.std_devs();
    let mut std_devs = [0.0; 10];
    for (k, &gi) in free.iter().enumerate() {
        if gi < 10 {
            std_devs[gi] = sd[k];
        }
    }
    let intrinsics = intrinsics_from_slice(&full[0..10]);
    let poses: Vec<Pose> = (0..views.len())
        .map(|i| {
            let o = 10 + 6 * i;
            Pose {
                rvec: Vector3::new(full[o], full[o + 1], full[o + 2]),
                t: Vector3::new(full[o + 3], full[o + 4], full[o + 5]),
            }
        })
        .collect();
    let per_image_rms_px: Vec<f64> = (0..views.len())
        .map(|i| {
            let r = &res.residuals[offsets[i]..offsets[i + 1]];
            (r.iter().map(|x| x * x).sum::<f64>() / (r.len() / 2) as f64).sqrt()
        })
        .collect();
    let n_pts = acc / 2;
    let rms_px = (res.cost / n_pts as f64).sqrt();
    let outliers = flag_outliers(&per_image_rms_px, opts.outlier_factor);
    Ok(MonoCalibration {
        intrinsics,
        std_devs,
        poses,
        per_image_rms_px,
        rms_px,
        outliers,
        iterations: res.iterations,
    })
}

/// Indices of values above `factor` times the median (and above 0.1 px).
pub fn flag_outliers(per_image: &[f64], factor: f64) -> Vec<usize> {
    if per_image.is_empty() {
        return Vec::new();
    }
    let mut s = per_image.to_vec();
    let med = crate::base::stats::median(&mut s).unwrap_or(0.0);
    per_image
        .iter()
        .enumerate()
        .filter(|(_, &r)| r > factor * med && r > 0.1)
        .map(|(i, _)| i)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn homography_recovers_a_known_mapping() {
        let h = Matrix3::new(2.0, 0.1, 30.0, -0.2, 1.5, 40.0, 1e-3, 2e-3, 1.0);
        let obj: Vec<Point2<f64>> = (0..20)
            .map(|i| Point2::new(f64::from(i % 5) * 10.0, f64::from(i / 5) * 10.0))
            .collect();
        let img: Vec<Point2<f64>> = obj.iter().map(|p| apply_h(&h, p)).collect();
        let e = homography_dlt(&obj, &img).expect("homography");
        for (o, i) in obj.iter().zip(&img) {
            let q = apply_h(&e, o);
            assert!((q - i).norm() < 1e-8, "{q} vs {i}");
        }
    }
}
