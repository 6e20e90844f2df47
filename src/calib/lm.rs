//! A small dense Levenberg-Marquardt solver (Marquardt's diagonal scaling) used by the camera,
//! stereo and prism solvers, with the normal matrix kept for parameter standard deviations.
//! Written here rather than using the `levenberg-marquardt` crate so the solvers can supply
//! block-structured numeric Jacobians (a pose parameter touches one image's residuals only).

use nalgebra::{DMatrix, DVector};

/// A nonlinear least-squares problem: minimise the sum of squared residuals over the parameters.
pub trait LeastSquares {
    /// Number of parameters.
    fn n_params(&self) -> usize;
    /// Residual vector at `p`.
    fn residuals(&self, p: &[f64]) -> Vec<f64>;
    /// Jacobian d residuals / d p at `p` (rows = residuals); default: central differences.
    fn jacobian(&self, p: &[f64], n_res: usize) -> DMatrix<f64> {
        let mut j = DMatrix::zeros(n_res, p.len());
        let mut q = p.to_vec();
        for k in 0..p.len() {
            let h = 1e-6 * p[k].abs().max(1e-3);
            q[k] = p[k] + h;
            let rp = self.residuals(&q);
            q[k] = p[k] - h;
            let rm = self.residuals(&q);
            q[k] = p[k];
            for i in 0..n_res {
                j[(i, k)] = (rp[i] - rm[i]) / (2.0 * h);
            }
        }
        j
    }
}

/// Central-difference Jacobian of a problem whose residuals come in per-view blocks: a full
/// parameter below `n_global` touches every view, one at or above it touches only view
/// `(index - n_global) / per_view`. `full` holds every parameter, `free` the full-vector index of
/// each column, `offsets[i]` the first residual row of view `i`, and `view_res(f, i, out)`
/// appends view `i`'s residuals at the full parameters `f`.
pub fn view_block_jacobian(
    full: &[f64],
    free: &[usize],
    n_global: usize,
    per_view: usize,
    offsets: &[usize],
    n_res: usize,
    view_res: impl Fn(&[f64], usize, &mut Vec<f64>),
) -> DMatrix<f64> {
    let n_views = offsets.len().saturating_sub(1);
    let mut j = DMatrix::zeros(n_res, free.len());
    let (mut rp, mut rm) = (Vec::new(), Vec::new());
    let (mut fp, mut fm) = (full.to_vec(), full.to_vec());
    for (col, &gi) in free.iter().enumerate() {
        let h = 1e-6 * full[gi].abs().max(1e-3);
        fp[gi] = full[gi] + h;
        fm[gi] = full[gi] - h;
        let views = if gi < n_global {
            0..n_views
        } else {
            let v = (gi - n_global) / per_view;
            v..(v + 1).min(n_views)
        };
        for i in views {
            rp.clear();
            rm.clear();
            view_res(&fp, i, &mut rp);
            view_res(&fm, i, &mut rm);
            let o = offsets[i];
            for (r, (a, b)) in rp.iter().zip(&rm).enumerate() {
                j[(o + r, col)] = (a - b) / (2.0 * h);
            }
        }
        fp[gi] = full[gi];
        fm[gi] = full[gi];
    }
    j
}

/// Stopping rules of [`solve`].
#[derive(Debug, Clone, Copy)]
pub struct LmOptions {
    /// Maximum number of iterations.
    pub max_iterations: usize,
    /// Stop when the relative decrease of the cost falls below this.
    pub cost_tolerance: f64,
}

impl Default for LmOptions {
    fn default() -> Self {
        Self {
            max_iterations: 200,
            cost_tolerance: 1e-14,
        }
    }
}

/// Outcome of [`solve`].
#[derive(Debug, Clone)]
pub struct LmResult {
    /// Parameters at the minimum.
    pub params: Vec<f64>,
    /// Residuals at the minimum.
    pub residuals: Vec<f64>,
    /// Sum of squared residuals at the minimum.
    pub sse: f64,
    /// J^T J at the minimum (for covariances).
    pub normal_matrix: DMatrix<f64>,
    /// Iterations run.
    pub iterations: usize,
}

impl LmResult {
    /// Standard deviations of the parameters: sqrt(diag((J^T J)^-1) * sse / (m - n)).
    pub fn std_devs(&self) -> Vec<f64> {
        let n = self.params.len();
        let m = self.residuals.len();
        let dof = m.saturating_sub(n).max(1) as f64;
        let s2 = self.sse / dof;
        match self.normal_matrix.clone().try_inverse() {
            Some(inv) => (0..n).map(|i| (inv[(i, i)].max(0.0) * s2).sqrt()).collect(),
            None => vec![f64::NAN; n],
        }
    }
}

/// The full parameter vector: `base` with the free entries (indices `free`) set from `p`.
pub fn expand_free(base: &[f64], free: &[usize], p: &[f64]) -> Vec<f64> {
    let mut f = base.to_vec();
    for (k, &i) in free.iter().enumerate() {
        f[i] = p[k];
    }
    f
}

fn sse(r: &[f64]) -> f64 {
    r.iter().map(|x| x * x).sum()
}

/// Minimises the problem's sum of squared residuals from `start`.
pub fn solve<P: LeastSquares + ?Sized>(problem: &P, start: &[f64], opts: LmOptions) -> LmResult {
    let n = start.len();
    let mut p = start.to_vec();
    let mut r = problem.residuals(&p);
    let mut cost = sse(&r);
    let mut lambda = 1e-3;
    let mut iterations = 0;
    let mut j = problem.jacobian(&p, r.len());
    let mut jtj = j.transpose() * &j;
    let mut jtr = j.transpose() * DVector::from_column_slice(&r);
    while iterations < opts.max_iterations {
        iterations += 1;
        let mut improved = false;
        for _ in 0..12 {
            let mut a = jtj.clone();
            for i in 0..n {
                a[(i, i)] += lambda * jtj[(i, i)].max(1e-12);
            }
            let Some(chol) = a.cholesky() else {
                lambda *= 10.0;
                continue;
            };
            let delta = chol.solve(&(-&jtr));
            let q: Vec<f64> = p.iter().zip(delta.iter()).map(|(a, b)| a + b).collect();
            let rq = problem.residuals(&q);
            let cq = sse(&rq);
            if cq.is_finite() && cq < cost {
                let rel = (cost - cq) / cost.max(1e-300);
                p = q;
                r = rq;
                cost = cq;
                lambda = (lambda / 10.0).max(1e-12);
                improved = true;
                j = problem.jacobian(&p, r.len());
                jtj = j.transpose() * &j;
                jtr = j.transpose() * DVector::from_column_slice(&r);
                if rel < opts.cost_tolerance {
                    return LmResult {
                        params: p,
                        residuals: r,
                        sse: cost,
                        normal_matrix: jtj,
                        iterations,
                    };
                }
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    LmResult {
        params: p,
        residuals: r,
        sse: cost,
        normal_matrix: jtj,
        iterations,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Rosenbrock;
    impl LeastSquares for Rosenbrock {
        fn n_params(&self) -> usize {
            2
        }
        fn residuals(&self, p: &[f64]) -> Vec<f64> {
            vec![10.0 * (p[1] - p[0] * p[0]), 1.0 - p[0]]
        }
    }

    #[test]
    fn rosenbrock_reaches_its_minimum() {
        let r = solve(&Rosenbrock, &[-1.2, 1.0], LmOptions::default());
        assert!((r.params[0] - 1.0).abs() < 1e-8, "{:?}", r.params);
        assert!((r.params[1] - 1.0).abs() < 1e-8, "{:?}", r.params);
    }
}
