//! `design optimize`: structural parameters by Levenberg-Marquardt (the `levenberg-marquardt`
//! crate) under the paper's constraints (Sec. 5.1): the probe passes through the smaller pipe,
//! the common visible region through each prism face reaches the larger pipe's wall, and each face
//! shows the wanted axial length of thread in the smaller pipe; among such designs the longest
//! baseline is preferred.

use super::design::{evaluate, outer_mirror_max_radius_mm, DesignInput};
use crate::base::rig::Rig;
use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use nalgebra::{storage::Owned, DMatrix, DVector, Dyn};
use std::path::Path;

/// A pipe by its bore.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pipe {
    /// Bore (thread crest) diameter, mm.
    pub bore_mm: f64,
}

impl Pipe {
    /// Parses `2-7/8` or `3-1/2` (API box sizes, approximate thread bores 70 and 86 mm) or a bore
    /// diameter in mm.
    pub fn parse(s: &str) -> Result<Pipe, String> {
        let bore_mm = match s {
            "2-7/8" => 70.0,
            "3-1/2" => 86.0,
            _ => s.parse::<f64>().map_err(|_| {
                format!("pipe `{s}`: expected 2-7/8, 3-1/2 or a bore diameter in mm")
            })?,
        };
        if !(bore_mm > 10.0 && bore_mm < 1000.0) {
            return Err(format!(
                "pipe `{s}`: bore {bore_mm} mm outside 10 to 1000 mm"
            ));
        }
        Ok(Pipe { bore_mm })
    }
}

/// What the optimisation must reach.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OptimizeGoal {
    /// The smaller pipe (the probe must pass it; the thread length is counted in it).
    pub small: Pipe,
    /// The larger pipe (the visible region must reach its wall).
    pub large: Pipe,
    /// Teeth of 10 TPI (2.54 mm) each face must show axially.
    pub teeth: f64,
}

/// The optimised rig and a one-line summary.
#[derive(Debug, Clone)]
pub struct OptimizeResult {
    /// The rig with the optimised structure.
    pub rig: Rig,
    /// What was reached.
    pub summary: String,
}

/// Clearance kept between probe parts and the thread crest, mm.
const CLEARANCE_MM: f64 = 2.5;

fn get(qs: &[super::design::Quantity], key: &str) -> Option<f64> {
    qs.iter().find(|q| q.key == key).and_then(|q| q.ray_traced)
}

/// Residuals of a design: hinge penalties on the constraints plus a baseline reward.
fn residuals_of(inp: &DesignInput, goal: &OptimizeGoal) -> DVector<f64> {
    let rs = goal.small.bore_mm / 2.0;
    let rl = goal.large.bore_mm / 2.0;
    let hinge = |x: Option<f64>, scale: f64| x.map_or(10.0, |x| x.max(0.0) / scale);
    let mut small = *inp;
    small.r_mm = rs;
    let mut large = *inp;
    large.r_mm = rl;
    let qs = evaluate(&small);
    let ql = evaluate(&large);
    let need_len = goal.teeth * 2.54;
    let ba = get(&qs, "baseline_mm");
    // Box bounds of the structure (strong hinges): alpha 10..70, beta alpha+1..85, d 5..150,
    // L 3..bore radius, l 5..bore, h 20..400 mm; tan(alpha) < 2f/Sx (docs/optics.md).
    let bound = |x: f64, lo: f64, hi: f64| 10.0 * ((lo - x).max(0.0) + (x - hi).max(0.0));
    let bounds = bound(inp.alpha_deg, 10.0, 70.0)
        + bound(inp.beta_deg, inp.alpha_deg + 1.0, 85.0)
        + bound(inp.d_mm, 5.0, 150.0)
        + bound(inp.l_mm, 3.0, rs)
        + bound(inp.base_mm, 5.0, 2.0 * rs)
        + bound(inp.h_mm, 20.0, 400.0)
        + 10.0 * (inp.alpha_deg.to_radians().tan() * inp.sx_mm / 2.0 - 0.95 * inp.f_mm).max(0.0);
    DVector::from_vec(vec![
        bounds,
        // Mirrors pass the smaller pipe.
        hinge(
            outer_mirror_max_radius_mm(inp).map(|r| r + CLEARANCE_MM - rs),
            1.0,
        ),
        // The prism's corners clear the smaller pipe's crest.
        hinge(
            Some(inp.base_mm / 2.0 * 2f64.sqrt() + CLEARANCE_MM - rs),
            1.0,
        ),
        // The prism base lies inside both virtual cameras' common field (Sec. 4.1).
        hinge(get(&qs, "prism_base_max_mm").map(|m| inp.base_mm - m), 1.0),
        // The common visible region through each face reaches the larger pipe's wall.
        hinge(get(&ql, "mir_vl1_mm").map(|v| rl - v), 1.0),
        hinge(get(&ql, "mir_vl2_mm").map(|v| rl - v), 1.0),
        // Each face shows the wanted thread length in the smaller pipe.
        hinge(get(&qs, "mir_fov_h1_mm").map(|v| need_len - v), 1.0),
        hinge(get(&qs, "mir_fov_h2_mm").map(|v| need_len - v), 1.0),
        // Prefer the longest baseline (a weak pull).
        ba.map_or(10.0, |b| 0.3 * 10.0 / b.max(1.0)),
    ])
}

struct Problem {
    base: DesignInput,
    free: Vec<String>,
    x: DVector<f64>,
    goal: OptimizeGoal,
}

impl Problem {
    fn input(&self, x: &DVector<f64>) -> DesignInput {
        let mut i = self.base;
        for (k, name) in self.free.iter().enumerate() {
            if let Some(v) = i.param_mut(name) {
                *v = x[k];
            }
        }
        i
    }
}

impl LeastSquaresProblem<f64, Dyn, Dyn> for Problem {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;

    fn set_params(&mut self, x: &DVector<f64>) {
        self.x = x.clone();
    }

    fn params(&self) -> DVector<f64> {
        self.x.clone()
    }

    fn residuals(&self) -> Option<DVector<f64>> {
        Some(residuals_of(&self.input(&self.x), &self.goal))
    }

    fn jacobian(&self) -> Option<DMatrix<f64>> {
        let r0 = self.residuals()?;
        let mut j = DMatrix::zeros(r0.len(), self.x.len());
        for k in 0..self.x.len() {
            let h = 1e-4 * self.x[k].abs().max(1.0);
            let mut xp = self.x.clone();
            xp[k] += h;
            let mut xm = self.x.clone();
            xm[k] -= h;
            let d = (residuals_of(&self.input(&xp), &self.goal)
                - residuals_of(&self.input(&xm), &self.goal))
                / (2.0 * h);
            j.set_column(k, &d);
        }
        Some(j)
    }
}

/// Optimises the `free` structural parameters of `rig` for `goal`; the result is validated as
/// a rig file.
pub fn optimize(rig: &Rig, free: &[String], goal: &OptimizeGoal) -> Result<OptimizeResult, String> {
    let base = DesignInput::from_rig(
        rig,
        goal.small.bore_mm / 2.0,
        super::design::api_taper_delta_deg(),
    );
    let allowed = ["alpha", "beta", "d", "L", "l", "h"];
    for f in free {
        if !allowed.contains(&f.as_str()) {
            return Err(format!(
                "--free {f}: only {} can be optimised",
                allowed.join(", ")
            ));
        }
    }
    let x0 = DVector::from_iterator(
        free.len(),
        free.iter().map(|f| base.param(f).unwrap_or(0.0)),
    );
    let start = residuals_of(&base, goal).norm();
    let problem = Problem {
        base,
        free: free.to_vec(),
        x: x0,
        goal: *goal,
    };
    let (problem, report) = LevenbergMarquardt::new().minimize(problem);
    let best = problem.input(&problem.x);
    let mut out = rig.clone();
    out.name = format!("{}-optimized", rig.name);
    out.stereo.alpha_deg = best.alpha_deg;
    out.stereo.beta_deg = best.beta_deg;
    out.stereo.d_mm = best.d_mm;
    out.stereo.l_mm = best.l_mm;
    out.prism.base_mm = best.base_mm;
    out.prism.height_mm = best.h_mm;
    out.validate(Path::new("<optimized rig>"))
        .map_err(|e| format!("the optimised design is not a valid rig: {e}"))?;
    let r = residuals_of(&best, goal);
    let qs = evaluate(&best);
    let summary = format!(
        "LM {:?} after {} evaluations: residual {:.4} -> {:.4}; baseline {:.2} mm; constraint penalties {:?}",
        report.termination,
        report.number_of_evaluations,
        start,
        r.norm(),
        get(&qs, "baseline_mm").unwrap_or(f64::NAN),
        r.iter().take(8).map(|x| (x * 1000.0).round() / 1000.0).collect::<Vec<_>>()
    );
    Ok(OptimizeResult { rig: out, summary })
}
