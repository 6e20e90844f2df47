//! The twin's axial stage: where the carriage really is when the stage was commanded to a
//! position, with the errors of a real linear axis (backlash on reversal, step / lead-screw
//! error, straightness as radial run-out and tilt wobble along the travel).

use crate::base::stage::CarriagePose;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

/// The errors of the twin's stage.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StageErrors {
    /// Backlash: lost motion on reversing, mm. Approached from below (moving +), the carriage
    /// is where the screw says; approached from above it lags by the backlash (sits higher).
    pub backlash_mm: f64,
    /// Step / lead-screw error: the standard deviation of the true travel about the commanded
    /// one, mm (independent per commanded position, repeatable for one position and seed).
    pub step_error_mm: f64,
    /// Straightness: amplitude of the radial run-out of the probe axis along the travel, mm.
    pub runout_mm: f64,
    /// Straightness: amplitude of the tilt wobble of the probe axis, degrees.
    pub wobble_deg: f64,
    /// Travel over which run-out and wobble go through one cycle, mm.
    pub straightness_period_mm: f64,
    /// Seed of the step error and of the run-out's phase.
    pub seed: u64,
}

impl Default for StageErrors {
    /// A perfect stage.
    fn default() -> StageErrors {
        StageErrors {
            backlash_mm: 0.0,
            step_error_mm: 0.0,
            runout_mm: 0.0,
            wobble_deg: 0.0,
            straightness_period_mm: 150.0,
            seed: 0,
        }
    }
}

/// Which way the carriage last moved (what backlash depends on).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Approach {
    /// The last move was towards +z (into the pipe).
    FromBelow,
    /// The last move was towards -z.
    FromAbove,
}

impl StageErrors {
    /// The reference rig's scan stage of issue 11's targets: 30 um backlash, 10 um step
    /// error, 20 um run-out (and a matching 0.01 deg wobble).
    pub fn reference(seed: u64) -> StageErrors {
        StageErrors {
            backlash_mm: 0.030,
            step_error_mm: 0.010,
            runout_mm: 0.020,
            wobble_deg: 0.01,
            straightness_period_mm: 150.0,
            seed,
        }
    }

    /// True pose of the carriage when it stands at `commanded_mm`, reached by `approach`.
    pub fn pose(&self, commanded_mm: f64, approach: Approach) -> CarriagePose {
        // The step error belongs to the commanded position (the screw and the motor's step
        // angle at that place): a seeded draw per micrometre of travel.
        let key = (commanded_mm * 1000.0).round() as i64 as u64;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(
            self.seed ^ key.wrapping_mul(0x9E37_79B9_7F4A_7C15),
        );
        let step = match Normal::new(0.0, self.step_error_mm.max(0.0)) {
            Ok(n) if self.step_error_mm > 0.0 => n.sample(&mut rng),
            _ => 0.0,
        };
        let lag = match approach {
            Approach::FromBelow => 0.0,
            Approach::FromAbove => self.backlash_mm,
        };
        let phase0 = (self.seed % 360) as f64 * std::f64::consts::PI / 180.0;
        let w = 2.0 * std::f64::consts::PI / self.straightness_period_mm.max(1.0);
        let a = w * commanded_mm + phase0;
        CarriagePose {
            axial_mm: commanded_mm + step + lag,
            offset_x_mm: self.runout_mm * a.cos(),
            offset_y_mm: self.runout_mm * a.sin(),
            tilt_x_deg: self.wobble_deg * (a + 1.0).sin(),
            tilt_y_deg: self.wobble_deg * (a + 1.0).cos(),
        }
    }

    /// True poses of a sequence of commanded positions visited in order, starting from a
    /// carriage last moved `first` (the approach of each is the sign of its move).
    pub fn poses(&self, commanded_mm: &[f64], first: Approach) -> Vec<CarriagePose> {
        let mut approach = first;
        let mut last: Option<f64> = None;
        commanded_mm
            .iter()
            .map(|&z| {
                if let Some(prev) = last {
                    if z > prev {
                        approach = Approach::FromBelow;
                    } else if z < prev {
                        approach = Approach::FromAbove;
                    }
                }
                last = Some(z);
                self.pose(z, approach)
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_perfect_stage_is_where_it_is_told() {
        let p = StageErrors::default().pose(12.5, Approach::FromAbove);
        assert_eq!(p.axial_mm, 12.5);
        assert_eq!((p.offset_x_mm, p.offset_y_mm), (0.0, 0.0));
    }

    #[test]
    fn backlash_appears_on_reversal_and_step_error_is_repeatable() {
        let e = StageErrors {
            step_error_mm: 0.0,
            ..StageErrors::reference(7)
        };
        let p = e.poses(&[0.0, 5.0, 10.0, 5.0], Approach::FromBelow);
        assert!((p[1].axial_mm - 5.0).abs() < 1e-12);
        assert!((p[3].axial_mm - 5.030).abs() < 1e-12, "{}", p[3].axial_mm);
        let e = StageErrors::reference(7);
        let a = e.pose(5.0, Approach::FromBelow).axial_mm - 5.0;
        let b = e.pose(5.0, Approach::FromBelow).axial_mm - 5.0;
        assert_eq!(a, b);
        // Over many positions the step error has about the standard deviation asked for.
        let errs: Vec<f64> = (0..2000)
            .map(|i| e.pose(i as f64 * 0.1, Approach::FromBelow).axial_mm - i as f64 * 0.1)
            .collect();
        let sd = (errs.iter().map(|x| x * x).sum::<f64>() / errs.len() as f64).sqrt();
        assert!((sd - 0.010).abs() < 0.001, "{sd}");
        // Run-out stays within its amplitude.
        let r = e.pose(33.0, Approach::FromBelow);
        assert!((r.offset_x_mm.hypot(r.offset_y_mm) - 0.020).abs() < 1e-12);
    }
}
