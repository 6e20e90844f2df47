//! `design optimize`: structural parameters by Levenberg-Marquardt (the crate's solver,
//! [`crate::base::lm`]) under the paper's constraints (Sec. 5.1): the probe passes through the smaller pipe,
//! the common visible region through each prism face reaches the larger pipe's wall, and each face
//! shows the wanted axial length of thread in the smaller pipe; among such designs the longest
//! baseline is preferred.

use super::design::{evaluate, outer_mirror_max_radius_mm, DesignInput};
use crate::base::lm::{self, Problem};
use crate::base::rig::Rig;
use nalgebra::{DMatrix, DVector};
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

struct DesignProblem {
    base: DesignInput,
    free: Vec<String>,
    goal: OptimizeGoal,
}

impl DesignProblem {
    fn input(&self, x: &[f64]) -> DesignInput {
        let mut i = self.base;
        for (k, name) in self.free.iter().enumerate() {
            if let Some(v) = i.param_mut(name) {
                *v = x[k];
            }
        }
        i
    }
}

impl Problem for DesignProblem {
    fn n_params(&self) -> usize {
        self.free.len()
    }

    fn residuals(&self, x: &[f64], out: &mut Vec<f64>) {
        out.extend(residuals_of(&self.input(x), &self.goal).iter());
    }

    /// Central differences with a step of 1e-4 of the parameter (at least 1e-4 mm or deg):
    /// the design quantities come from ray traces and are not smooth below that.
    fn jacobian(&self, x: &[f64], j: &mut DMatrix<f64>) -> bool {
        let (mut xp, mut xm) = (x.to_vec(), x.to_vec());
        for k in 0..x.len() {
            let h = 1e-4 * x[k].abs().max(1.0);
            xp[k] = x[k] + h;
            xm[k] = x[k] - h;
            let d = (residuals_of(&self.input(&xp), &self.goal)
                - residuals_of(&self.input(&xm), &self.goal))
                / (2.0 * h);
            j.set_column(k, &d);
            xp[k] = x[k];
            xm[k] = x[k];
        }
        true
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
    let x0: Vec<f64> = free.iter().map(|f| base.param(f).unwrap_or(0.0)).collect();
    let start = residuals_of(&base, goal).norm();
    let problem = DesignProblem {
        base,
        free: free.to_vec(),
        goal: *goal,
    };
    // Stop at a relative cost change of 1.5e-8 (MINPACK's ftol): the weak baseline pull would
    // otherwise creep for the full 200 steps without changing the design materially.
    let opts = lm::Options {
        cost_tolerance: 1.5e-8,
        ..lm::Options::default()
    };
    let sol = lm::solve(&problem, &x0, &opts);
    let best = problem.input(&sol.params);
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
        "LM {:?} after {} steps: residual {:.4} -> {:.4}; baseline {:.2} mm; constraint penalties {:?}",
        sol.termination,
        sol.iterations,
        start,
        r.norm(),
        get(&qs, "baseline_mm").unwrap_or(f64::NAN),
        r.iter().take(8).map(|x| (x * 1000.0).round() / 1000.0).collect::<Vec<_>>()
    );
    Ok(OptimizeResult { rig: out, summary })
}
