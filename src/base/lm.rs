//! The one Levenberg-Marquardt solver of the crate (Marquardt's diagonal scaling): a problem
//! gives its residuals and, if it can, its Jacobian or its normal equations directly (the
//! default Jacobian is by central differences); parameters can be held fixed; a reusable
//! [`Workspace`] makes repeated solves of the same size allocate nothing after the first; the
//! normal matrix J^T J at the solution is kept for the parameters' covariance.
//!
//! Residuals r(p), Jacobian J = dr/dp; each step solves (J^T J + lambda diag(J^T J)) d = -J^T r
//! and is taken when it lowers the sum of squared residuals (lambda falls), else lambda grows
//! and the step is tried again.

use nalgebra::{DMatrix, DVector, DVectorView};

/// A nonlinear least-squares problem: minimise the sum of squared residuals over the parameters.
pub trait Problem {
    /// Number of parameters.
    fn n_params(&self) -> usize;

    /// Appends the residuals at `p` to `out` (the solver clears it first); the count must not
    /// depend on `p`.
    fn residuals(&self, p: &[f64], out: &mut Vec<f64>);

    /// Writes the Jacobian dr/dp at `p` into `j` (residuals x parameters, zeroed by the
    /// solver) and returns true; the default returns false and the solver differentiates
    /// the residuals centrally.
    fn jacobian(&self, _p: &[f64], _j: &mut DMatrix<f64>) -> bool {
        false
    }

    /// Writes J^T J and J^T r at `p` into `jtj` and `jtr` (zeroed by the solver) and returns
    /// true, for problems that accumulate them without forming J; the default returns false.
    fn normal_equations(
        &self,
        _p: &[f64],
        _jtj: &mut DMatrix<f64>,
        _jtr: &mut DVector<f64>,
    ) -> bool {
        false
    }

    /// Moves a trial point back into the feasible region after a step (default: nothing).
    fn project(&self, _p: &mut [f64]) {}
}

/// Stopping rules and damping schedule of the solver.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Options {
    /// Most iterations (accepted steps).
    pub max_iterations: usize,
    /// Most trial steps per iteration (lambda grows between them).
    pub max_tries: usize,
    /// Stop when an accepted step lowers the cost by less than this fraction of it.
    pub cost_tolerance: f64,
    /// Stop when an accepted step is shorter than this (Euclidean norm over the parameters).
    pub step_tolerance: f64,
    /// Damping at the start.
    pub initial_lambda: f64,
    /// Factor on lambda after an accepted step.
    pub lambda_down: f64,
    /// Factor on lambda after a rejected step.
    pub lambda_up: f64,
    /// Smallest lambda.
    pub min_lambda: f64,
    /// Floor of a diagonal entry of J^T J in the damping term.
    pub diagonal_floor: f64,
    /// Accept a step that leaves the cost unchanged (it then stops by `cost_tolerance`).
    pub accept_equal_cost: bool,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            max_iterations: 200,
            max_tries: 12,
            cost_tolerance: 1e-14,
            step_tolerance: 0.0,
            initial_lambda: 1e-3,
            lambda_down: 0.1,
            lambda_up: 10.0,
            min_lambda: 1e-12,
            diagonal_floor: 1e-12,
            accept_equal_cost: false,
        }
    }
}

/// Why the solver stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum Termination {
    /// An accepted step lowered the cost by less than [`Options::cost_tolerance`].
    CostTolerance,
    /// An accepted step was shorter than [`Options::step_tolerance`].
    StepTolerance,
    /// No trial step of an iteration lowered the cost (a minimum to working precision, or a
    /// problem the damping cannot descend).
    NoImprovement,
    /// [`Options::max_iterations`] steps were taken without meeting a tolerance.
    MaxIterations,
    /// The cost at the start is not finite, or the residual count changed between calls.
    NotFinite,
}

impl Termination {
    /// True when a tolerance was met or no step could lower the cost further.
    pub fn converged(self) -> bool {
        matches!(
            self,
            Termination::CostTolerance | Termination::StepTolerance | Termination::NoImprovement
        )
    }
}

/// Outcome of one solve (the parameters are written in place; residuals and J^T J stay in the
/// [`Workspace`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Report {
    /// Sum of squared residuals at the returned parameters.
    pub cost: f64,
    /// Accepted steps.
    pub iterations: usize,
    /// Why it stopped.
    pub termination: Termination,
    /// Residuals.
    pub n_residuals: usize,
    /// Free parameters.
    pub n_free: usize,
}

/// Reusable buffers of the solver: after a first solve of a given size, further solves of
/// that size allocate nothing.
#[derive(Debug, Default, Clone)]
pub struct Workspace {
    r: Vec<f64>,
    r_trial: Vec<f64>,
    p_trial: Vec<f64>,
    fd: Vec<f64>,
    r_plus: Vec<f64>,
    r_minus: Vec<f64>,
    jac: DMatrix<f64>,
    jtj: DMatrix<f64>,
    jtr: DVector<f64>,
    a: DMatrix<f64>,
    delta: DVector<f64>,
}

fn sum_sq(r: &[f64]) -> f64 {
    r.iter().map(|x| x * x).sum()
}

/// Resizes a matrix to `r x c` (allocating only when the size changes) and zeroes it.
fn zero_matrix(m: &mut DMatrix<f64>, r: usize, c: usize) {
    if m.shape() != (r, c) {
        *m = DMatrix::zeros(r, c);
    } else {
        m.fill(0.0);
    }
}

fn zero_vector(v: &mut DVector<f64>, n: usize) {
    if v.len() != n {
        *v = DVector::zeros(n);
    } else {
        v.fill(0.0);
    }
}

/// Solves `a x = b` in place for a symmetric positive definite `a` (its lower triangle is
/// overwritten by the Cholesky factor, `b` by `x`); false when `a` is not positive definite.
fn cholesky_solve(a: &mut DMatrix<f64>, b: &mut DVector<f64>) -> bool {
    let n = a.nrows();
    for j in 0..n {
        let mut d = a[(j, j)];
        for k in 0..j {
            d -= a[(j, k)] * a[(j, k)];
        }
        if !(d > 0.0 && d.is_finite()) {
            return false;
        }
        let d = d.sqrt();
        a[(j, j)] = d;
        for i in j + 1..n {
            let mut s = a[(i, j)];
            for k in 0..j {
                s -= a[(i, k)] * a[(j, k)];
            }
            a[(i, j)] = s / d;
        }
    }
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= a[(i, k)] * b[k];
        }
        b[i] = s / a[(i, i)];
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            s -= a[(k, i)] * b[k];
        }
        b[i] = s / a[(i, i)];
    }
    true
}

impl Workspace {
    /// An empty workspace (buffers grow on the first solve).
    pub fn new() -> Workspace {
        Workspace::default()
    }

    /// Sizes the residual buffers for `n_residuals` residuals and the normal equations for
    /// `n_params` parameters (the dense Jacobian, used only by problems without their own
    /// normal equations, still grows on first use).
    pub fn reserve(&mut self, n_residuals: usize, n_params: usize) {
        self.r.reserve(n_residuals);
        self.r_trial.reserve(n_residuals);
        self.p_trial.reserve(n_params);
        zero_matrix(&mut self.jtj, n_params, n_params);
        zero_matrix(&mut self.a, n_params, n_params);
        zero_vector(&mut self.jtr, n_params);
        zero_vector(&mut self.delta, n_params);
    }

    /// Residuals at the parameters of the last solve.
    pub fn residuals(&self) -> &[f64] {
        &self.r
    }

    /// J^T J at the parameters of the last solve (rows and columns of held parameters zero).
    pub fn normal_matrix(&self) -> &DMatrix<f64> {
        &self.jtj
    }

    /// Minimises the problem's sum of squared residuals over every parameter, starting from
    /// and writing into `params`.
    pub fn solve<P: Problem + ?Sized>(
        &mut self,
        problem: &P,
        params: &mut [f64],
        opts: &Options,
    ) -> Report {
        self.solve_masked(problem, params, &[], opts)
    }

    /// As [`Workspace::solve`] with the parameters whose `free` entry is false held at their
    /// start values (an empty `free` frees all).
    pub fn solve_masked<P: Problem + ?Sized>(
        &mut self,
        problem: &P,
        params: &mut [f64],
        free: &[bool],
        opts: &Options,
    ) -> Report {
        let n = params.len();
        let is_free = |k: usize| free.get(k).copied().unwrap_or(true);
        let n_free = (0..n).filter(|&k| is_free(k)).count();
        self.r.clear();
        problem.residuals(params, &mut self.r);
        let m = self.r.len();
        let mut cost = sum_sq(&self.r);
        let mut report = Report {
            cost,
            iterations: 0,
            termination: Termination::NotFinite,
            n_residuals: m,
            n_free,
        };
        if !cost.is_finite() {
            zero_matrix(&mut self.jtj, n, n);
            return report;
        }
        self.normal_equations(problem, params, free);
        let mut lambda = opts.initial_lambda;
        report.termination = Termination::MaxIterations;
        'outer: while report.iterations < opts.max_iterations {
            let mut improved = false;
            for _ in 0..opts.max_tries {
                zero_matrix(&mut self.a, n, n);
                self.a.copy_from(&self.jtj);
                zero_vector(&mut self.delta, n);
                for k in 0..n {
                    if is_free(k) {
                        let d = self.jtj[(k, k)];
                        self.a[(k, k)] += lambda * d.max(opts.diagonal_floor);
                        self.delta[k] = -self.jtr[k];
                    } else {
                        // A held parameter: its row and column are zero, its step is zero.
                        self.a[(k, k)] = 1.0;
                    }
                }
                if !cholesky_solve(&mut self.a, &mut self.delta) {
                    lambda *= opts.lambda_up;
                    continue;
                }
                self.p_trial.clear();
                self.p_trial
                    .extend(params.iter().zip(self.delta.iter()).map(|(p, d)| p + d));
                problem.project(&mut self.p_trial);
                self.r_trial.clear();
                problem.residuals(&self.p_trial, &mut self.r_trial);
                if self.r_trial.len() != m {
                    report.termination = Termination::NotFinite;
                    break 'outer;
                }
                let c = sum_sq(&self.r_trial);
                let accept = if opts.accept_equal_cost {
                    c <= cost
                } else {
                    c < cost
                };
                if c.is_finite() && accept {
                    let rel = (cost - c) / cost.max(1e-300);
                    params.copy_from_slice(&self.p_trial);
                    std::mem::swap(&mut self.r, &mut self.r_trial);
                    cost = c;
                    lambda = (lambda * opts.lambda_down).max(opts.min_lambda);
                    improved = true;
                    report.iterations += 1;
                    self.normal_equations(problem, params, free);
                    if rel < opts.cost_tolerance {
                        report.termination = Termination::CostTolerance;
                        break 'outer;
                    }
                    if self.delta.norm() < opts.step_tolerance {
                        report.termination = Termination::StepTolerance;
                        break 'outer;
                    }
                    break;
                }
                lambda *= opts.lambda_up;
            }
            if !improved {
                report.termination = Termination::NoImprovement;
                break;
            }
        }
        report.cost = cost;
        report
    }

    /// J^T J and J^T r at `p` into the workspace, held parameters' rows and columns zeroed.
    fn normal_equations<P: Problem + ?Sized>(&mut self, problem: &P, p: &[f64], free: &[bool]) {
        let n = p.len();
        let m = self.r.len();
        zero_matrix(&mut self.jtj, n, n);
        zero_vector(&mut self.jtr, n);
        if !problem.normal_equations(p, &mut self.jtj, &mut self.jtr) {
            zero_matrix(&mut self.jac, m, n);
            if !problem.jacobian(p, &mut self.jac) {
                self.central_differences(problem, p, free);
            }
            self.jac.tr_mul_to(&self.jac, &mut self.jtj);
            let r = DVectorView::from_slice(&self.r, m);
            self.jac.tr_mul_to(&r, &mut self.jtr);
        }
        for k in 0..n {
            if !free.get(k).copied().unwrap_or(true) {
                for i in 0..n {
                    self.jtj[(k, i)] = 0.0;
                    self.jtj[(i, k)] = 0.0;
                }
                self.jtr[k] = 0.0;
            }
        }
    }

    /// Central-difference Jacobian into `self.jac` (held parameters' columns left zero).
    fn central_differences<P: Problem + ?Sized>(&mut self, problem: &P, p: &[f64], free: &[bool]) {
        self.fd.clear();
        self.fd.extend_from_slice(p);
        for (k, &pk) in p.iter().enumerate() {
            if !free.get(k).copied().unwrap_or(true) {
                continue;
            }
            let h = 1e-6 * pk.abs().max(1e-3);
            self.fd[k] = pk + h;
            self.r_plus.clear();
            problem.residuals(&self.fd, &mut self.r_plus);
            self.fd[k] = pk - h;
            self.r_minus.clear();
            problem.residuals(&self.fd, &mut self.r_minus);
            self.fd[k] = pk;
            for (i, (a, b)) in self.r_plus.iter().zip(&self.r_minus).enumerate() {
                if i < self.jac.nrows() {
                    self.jac[(i, k)] = (a - b) / (2.0 * h);
                }
            }
        }
    }
}

/// Outcome of [`solve`]: parameters, residuals and J^T J at the minimum.
#[derive(Debug, Clone)]
pub struct Solution {
    /// Parameters at the minimum.
    pub params: Vec<f64>,
    /// Residuals at the minimum.
    pub residuals: Vec<f64>,
    /// Sum of squared residuals at the minimum.
    pub cost: f64,
    /// J^T J at the minimum (for covariances).
    pub normal_matrix: DMatrix<f64>,
    /// Accepted steps.
    pub iterations: usize,
    /// Why the solver stopped.
    pub termination: Termination,
}

impl Solution {
    /// Covariance of the parameters: (J^T J)^-1 times the residual variance cost / (m - n);
    /// None when J^T J is singular.
    pub fn covariance(&self) -> Option<DMatrix<f64>> {
        let n = self.params.len();
        let dof = self.residuals.len().saturating_sub(n).max(1) as f64;
        self.normal_matrix
            .clone()
            .try_inverse()
            .map(|inv| inv * (self.cost / dof))
    }

    /// Standard deviations of the parameters (square roots of the covariance's diagonal; NaN
    /// when J^T J is singular).
    pub fn std_devs(&self) -> Vec<f64> {
        match self.covariance() {
            Some(c) => (0..self.params.len())
                .map(|i| c[(i, i)].max(0.0).sqrt())
                .collect(),
            None => vec![f64::NAN; self.params.len()],
        }
    }
}

/// Minimises the problem's sum of squared residuals from `start` (a one-off solve with its own
/// workspace).
pub fn solve<P: Problem + ?Sized>(problem: &P, start: &[f64], opts: &Options) -> Solution {
    let mut ws = Workspace::new();
    let mut params = start.to_vec();
    let rep = ws.solve(problem, &mut params, opts);
    Solution {
        params,
        residuals: std::mem::take(&mut ws.r),
        cost: rep.cost,
        normal_matrix: std::mem::take(&mut ws.jtj),
        iterations: rep.iterations,
        termination: rep.termination,
    }
}

/// The full parameter vector: `base` with the entries at indices `free` set from `p`.
pub fn expand_free(base: &[f64], free: &[usize], p: &[f64]) -> Vec<f64> {
    let mut f = base.to_vec();
    for (k, &i) in free.iter().enumerate() {
        f[i] = p[k];
    }
    f
}

/// Central-difference Jacobian into `j` of a problem whose residuals come in blocks: a full
/// parameter below `n_global` touches every block, one at or above it only block
/// `(index - n_global) / per_block`. `full` holds every parameter, `free` the full-vector index
/// of each column of `j`, `offsets[i]` the first residual row of block `i` (one entry more than
/// blocks), and `block_res(f, i, out)` appends block `i`'s residuals at the full parameters `f`.
pub fn block_jacobian(
    full: &[f64],
    free: &[usize],
    n_global: usize,
    per_block: usize,
    offsets: &[usize],
    j: &mut DMatrix<f64>,
    block_res: impl Fn(&[f64], usize, &mut Vec<f64>),
) {
    let n_blocks = offsets.len().saturating_sub(1);
    let (mut rp, mut rm) = (Vec::new(), Vec::new());
    let (mut fp, mut fm) = (full.to_vec(), full.to_vec());
    for (col, &gi) in free.iter().enumerate() {
        let h = 1e-6 * full[gi].abs().max(1e-3);
        fp[gi] = full[gi] + h;
        fm[gi] = full[gi] - h;
        let blocks = if gi < n_global {
            0..n_blocks
        } else {
            let v = (gi - n_global) / per_block.max(1);
            v..(v + 1).min(n_blocks)
        };
        for i in blocks {
            rp.clear();
            rm.clear();
            block_res(&fp, i, &mut rp);
            block_res(&fm, i, &mut rm);
            let o = offsets[i];
            for (r, (a, b)) in rp.iter().zip(&rm).enumerate() {
                j[(o + r, col)] = (a - b) / (2.0 * h);
            }
        }
        fp[gi] = full[gi];
        fm[gi] = full[gi];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Rosenbrock;
    impl Problem for Rosenbrock {
        fn n_params(&self) -> usize {
            2
        }
        fn residuals(&self, p: &[f64], out: &mut Vec<f64>) {
            out.extend([10.0 * (p[1] - p[0] * p[0]), 1.0 - p[0]]);
        }
    }

    /// y = a + b x + c x^2 sampled at known x with fixed residual pattern: a linear problem.
    struct Line {
        x: Vec<f64>,
        y: Vec<f64>,
        analytic: bool,
    }
    impl Problem for Line {
        fn n_params(&self) -> usize {
            3
        }
        fn residuals(&self, p: &[f64], out: &mut Vec<f64>) {
            out.extend(
                self.x
                    .iter()
                    .zip(&self.y)
                    .map(|(x, y)| p[0] + p[1] * x + p[2] * x * x - y),
            );
        }
        fn jacobian(&self, _p: &[f64], j: &mut DMatrix<f64>) -> bool {
            if !self.analytic {
                return false;
            }
            for (i, x) in self.x.iter().enumerate() {
                j[(i, 0)] = 1.0;
                j[(i, 1)] = *x;
                j[(i, 2)] = x * x;
            }
            true
        }
    }

    fn line(analytic: bool) -> Line {
        let x: Vec<f64> = (0..20).map(|i| i as f64 * 0.5).collect();
        // Known truth plus a deterministic +-0.1 zig-zag.
        let y = x
            .iter()
            .enumerate()
            .map(|(i, x)| 2.0 - 0.5 * x + 0.03 * x * x + if i % 2 == 0 { 0.1 } else { -0.1 })
            .collect();
        Line { x, y, analytic }
    }

    #[test]
    fn rosenbrock_reaches_its_minimum() {
        let r = solve(&Rosenbrock, &[-1.2, 1.0], &Options::default());
        assert!((r.params[0] - 1.0).abs() < 1e-8, "{:?}", r.params);
        assert!((r.params[1] - 1.0).abs() < 1e-8, "{:?}", r.params);
        assert!(r.termination.converged(), "{:?}", r.termination);
    }

    #[test]
    fn linear_problem_gives_the_least_squares_solution_and_its_covariance() {
        for analytic in [false, true] {
            let prob = line(analytic);
            let sol = solve(&prob, &[0.0, 0.0, 0.0], &Options::default());
            // Normal equations solved directly.
            let a = DMatrix::from_fn(prob.x.len(), 3, |i, k| prob.x[i].powi(k as i32));
            let y = DVector::from_column_slice(&prob.y);
            let ata = a.transpose() * &a;
            let inv = ata.clone().try_inverse().expect("full rank");
            let beta = &inv * a.transpose() * y;
            for k in 0..3 {
                assert!(
                    (sol.params[k] - beta[k]).abs() < 1e-9,
                    "{analytic}: {:?} vs {beta}",
                    sol.params
                );
            }
            let res = &a * &beta - DVector::from_column_slice(&prob.y);
            let s2 = res.norm_squared() / (prob.x.len() - 3) as f64;
            let cov = sol.covariance().expect("covariance");
            for i in 0..3 {
                for k in 0..3 {
                    let want = inv[(i, k)] * s2;
                    assert!(
                        (cov[(i, k)] - want).abs() <= 1e-6 * want.abs().max(1e-12),
                        "{analytic}: cov[{i},{k}] {} vs {want}",
                        cov[(i, k)]
                    );
                }
            }
            assert!((sol.std_devs()[1] - (inv[(1, 1)] * s2).sqrt()).abs() < 1e-9);
        }
    }

    #[test]
    fn held_parameters_stay_and_the_rest_fit_around_them() {
        let prob = line(true);
        let mut ws = Workspace::new();
        let mut p = [0.0, 0.0, 0.03];
        let rep = ws.solve_masked(&prob, &mut p, &[true, true, false], &Options::default());
        assert_eq!(p[2], 0.03);
        assert_eq!(rep.n_free, 2);
        // The two-parameter least squares with c = 0.03 held.
        let a = DMatrix::from_fn(prob.x.len(), 2, |i, k| prob.x[i].powi(k as i32));
        let y = DVector::from_iterator(
            prob.x.len(),
            prob.x.iter().zip(&prob.y).map(|(x, y)| y - 0.03 * x * x),
        );
        let beta = (a.transpose() * &a).try_inverse().expect("rank") * a.transpose() * y;
        assert!(
            (p[0] - beta[0]).abs() < 1e-9 && (p[1] - beta[1]).abs() < 1e-9,
            "{p:?} vs {beta}"
        );
        let jtj = ws.normal_matrix();
        assert!((0..3).all(|i| jtj[(2, i)] == 0.0 && jtj[(i, 2)] == 0.0));
        // A second solve of the same size reuses the buffers.
        let mut q = [0.0, 0.0, 0.03];
        let again = ws.solve_masked(&prob, &mut q, &[true, true, false], &Options::default());
        assert_eq!((p, rep.cost), (q, again.cost));
    }

    #[test]
    fn a_solve_stopped_early_says_why() {
        let opts = Options {
            max_iterations: 3,
            ..Options::default()
        };
        let r = solve(&Rosenbrock, &[-1.2, 1.0], &opts);
        assert_eq!(r.termination, Termination::MaxIterations);
        assert_eq!(r.iterations, 3);
        assert!(!r.termination.converged());
        assert!((r.params[0] - 1.0).abs() > 1e-3, "{:?}", r.params);

        struct Nan;
        impl Problem for Nan {
            fn n_params(&self) -> usize {
                1
            }
            fn residuals(&self, p: &[f64], out: &mut Vec<f64>) {
                out.push(p[0].ln());
            }
        }
        let r = solve(&Nan, &[-1.0], &Options::default());
        assert_eq!(r.termination, Termination::NotFinite);
        assert_eq!(r.params, vec![-1.0]);
    }
}
