//! The twin's axial stage as a driver [`Stage`] (`sim`, `sim:backlash_um=30,step_um=10,...`):
//! homed and moved in simulated time (a move takes its trapezoidal time on the stage's own clock,
//! not on the wall clock), reporting the commanded position, while the carriage's true pose comes
//! from [`StageErrors::pose`] (backlash, step error, run-out, wobble). A [`SimStageHandle`] (an
//! `Arc`) lets the twin's camera or a scan read the true pose of the present position.

use super::stage::{Approach, StageErrors};
use crate::base::stage::CarriagePose;
use crate::driver::stage::axis::move_time_s;
use crate::driver::stage::{AxisState, Stage, StageBackend, StageError, StageInfo, StageStatus};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

/// Settings of the twin's stage.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimStageConfig {
    /// The stage's errors.
    pub errors: StageErrors,
    /// Soft limits of travel, mm.
    pub soft_limits_mm: (f64, f64),
    /// Cruise speed, mm/s.
    pub speed_mm_s: f64,
    /// Acceleration, mm/s².
    pub accel_mm_s2: f64,
    /// Travel per motor step, mm (commanded positions are rounded to it).
    pub mm_per_step: f64,
    /// Start homed (at 0) instead of with an unknown position.
    pub homed: bool,
    /// A hard limit switch closes at this travel, mm (None: none within reach).
    pub limit_high_mm: Option<f64>,
}

impl SimStageConfig {
    /// The reference scan stage of issue 11: [`StageErrors::reference`], 0..300 mm, 20 mm/s,
    /// 100 mm/s², 3.125 um steps, not homed.
    pub fn reference(seed: u64) -> SimStageConfig {
        SimStageConfig {
            errors: StageErrors::reference(seed),
            soft_limits_mm: (0.0, 300.0),
            speed_mm_s: 20.0,
            accel_mm_s2: 100.0,
            mm_per_step: 0.003_125,
            homed: false,
            limit_high_mm: None,
        }
    }

    /// Parses the options of a `sim:` id: `backlash_um`, `step_um`, `runout_um`, `wobble_deg`,
    /// `period_mm`, `seed`, `travel_mm`, `speed_mm_s`, `accel_mm_s2`, `homed` (0/1),
    /// `limit_high_mm`, comma-separated `key=value`; unset keys keep [`SimStageConfig::reference`].
    pub fn parse(opts: &str) -> Result<SimStageConfig, StageError> {
        let bad = |message: String| StageError::Link {
            device: format!("sim:{opts}"),
            message,
        };
        let mut seed = 1u64;
        let mut pairs = Vec::new();
        for kv in opts.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            let (k, v) = kv
                .split_once('=')
                .ok_or_else(|| bad(format!("option {kv:?} is not key=value")))?;
            let x: f64 = v
                .trim()
                .parse()
                .map_err(|_| bad(format!("option {k}: {v:?} is not a number")))?;
            if !x.is_finite() {
                return Err(bad(format!("option {k}: {v:?} is not finite")));
            }
            if k == "seed" {
                if x < 0.0 || x.fract() != 0.0 {
                    return Err(bad(format!(
                        "option seed: {v:?} is not a whole number >= 0"
                    )));
                }
                seed = x as u64;
            } else {
                pairs.push((k.trim().to_string(), x));
            }
        }
        let mut c = SimStageConfig::reference(seed);
        for (k, x) in pairs {
            let non_neg = |name: &str, x: f64| {
                if x < 0.0 {
                    Err(bad(format!("option {name}: {x} must be >= 0")))
                } else {
                    Ok(x)
                }
            };
            let positive = |name: &str, x: f64| {
                if x <= 0.0 {
                    Err(bad(format!("option {name}: {x} must be > 0")))
                } else {
                    Ok(x)
                }
            };
            match k.as_str() {
                "backlash_um" => c.errors.backlash_mm = non_neg(&k, x)? * 1e-3,
                "step_um" => c.errors.step_error_mm = non_neg(&k, x)? * 1e-3,
                "runout_um" => c.errors.runout_mm = non_neg(&k, x)? * 1e-3,
                "wobble_deg" => c.errors.wobble_deg = non_neg(&k, x)?,
                "period_mm" => c.errors.straightness_period_mm = positive(&k, x)?,
                "travel_mm" => c.soft_limits_mm = (0.0, positive(&k, x)?),
                "speed_mm_s" => c.speed_mm_s = positive(&k, x)?,
                "accel_mm_s2" => c.accel_mm_s2 = positive(&k, x)?,
                "homed" => c.homed = x != 0.0,
                "limit_high_mm" => c.limit_high_mm = Some(positive(&k, x)?),
                other => {
                    return Err(bad(format!(
                        "unknown option {other:?} (expected backlash_um, step_um, runout_um, \
                         wobble_deg, period_mm, seed, travel_mm, speed_mm_s, accel_mm_s2, \
                         homed, limit_high_mm)"
                    )))
                }
            }
        }
        Ok(c)
    }
}

#[derive(Debug)]
struct State {
    cfg: SimStageConfig,
    homed: bool,
    position_mm: f64,
    approach: Approach,
    clock_s: f64,
    fault: Option<AxisState>,
}

/// A shared view of the twin's stage: where it is and where the carriage truly is.
#[derive(Debug, Clone)]
pub struct SimStageHandle(Arc<Mutex<State>>);

impl SimStageHandle {
    fn lock(&self) -> MutexGuard<'_, State> {
        self.0.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The true carriage pose at the present position (None before homing).
    pub fn pose(&self) -> Option<CarriagePose> {
        let s = self.lock();
        s.homed
            .then(|| s.cfg.errors.pose(s.position_mm, s.approach))
    }

    /// The commanded (and reported) position, mm (None before homing).
    pub fn position_mm(&self) -> Option<f64> {
        let s = self.lock();
        s.homed.then_some(s.position_mm)
    }

    /// The stage's simulated clock: seconds spent homing and moving.
    pub fn clock_s(&self) -> f64 {
        self.lock().clock_s
    }

    /// The configuration.
    pub fn config(&self) -> SimStageConfig {
        self.lock().cfg
    }
}

/// The twin's stage.
#[derive(Debug)]
pub struct SimStage {
    id: String,
    handle: SimStageHandle,
}

impl SimStage {
    /// A stage of `cfg`, reported under `id`.
    pub fn new(id: &str, cfg: SimStageConfig) -> SimStage {
        SimStage {
            id: id.to_string(),
            handle: SimStageHandle(Arc::new(Mutex::new(State {
                cfg,
                homed: cfg.homed,
                position_mm: 0.0,
                approach: Approach::FromBelow,
                clock_s: 0.0,
                fault: None,
            }))),
        }
    }

    /// Opens `sim` or `sim:OPTIONS` (the options after the colon).
    pub fn open(opts: &str) -> Result<SimStage, StageError> {
        let cfg = SimStageConfig::parse(opts)?;
        let id = if opts.is_empty() {
            "sim".to_string()
        } else {
            format!("sim:{opts}")
        };
        Ok(SimStage::new(&id, cfg))
    }

    /// The shared handle to its true pose.
    pub fn handle(&self) -> SimStageHandle {
        self.handle.clone()
    }

    fn status_of(s: &State) -> StageStatus {
        StageStatus {
            state: match (&s.fault, s.homed) {
                (Some(f), _) => f.clone(),
                (None, true) => AxisState::Idle,
                (None, false) => AxisState::NotHomed,
            },
            position_mm: s.homed.then_some(s.position_mm),
            soft_limits_mm: s.cfg.soft_limits_mm,
        }
    }
}

impl Stage for SimStage {
    fn info(&self) -> StageInfo {
        StageInfo {
            id: self.id.clone(),
            backend: "sim".into(),
            firmware: "threadgauge digital twin".into(),
            mm_per_step: self.handle.lock().cfg.mm_per_step,
        }
    }

    fn home(&mut self, timeout: Duration) -> Result<StageStatus, StageError> {
        let mut s = self.handle.lock();
        // From wherever it was (the far end of travel at worst) at the homing speed, a quarter of
        // the cruise speed.
        let from = if s.homed {
            s.position_mm
        } else {
            s.cfg.soft_limits_mm.1 / 2.0
        };
        let t = move_time_s(from, s.cfg.speed_mm_s / 4.0, s.cfg.accel_mm_s2);
        if t > timeout.as_secs_f64() {
            return Err(StageError::Timeout {
                device: self.id.clone(),
                what: "homing".into(),
                timeout,
            });
        }
        s.clock_s += t;
        s.homed = true;
        s.position_mm = 0.0;
        // The homing cycle ends backing off the switch: approached from below.
        s.approach = Approach::FromBelow;
        s.fault = None;
        Ok(SimStage::status_of(&s))
    }

    fn move_to_until(
        &mut self,
        target_mm: f64,
        timeout: Duration,
        _stop: &std::sync::atomic::AtomicBool,
    ) -> Result<StageStatus, StageError> {
        // The twin's stage moves on a simulated clock: nothing to stop midway.
        let mut s = self.handle.lock();
        let refuse = |reason: String| StageError::Refused {
            device: self.id.clone(),
            target_mm,
            reason,
        };
        if !target_mm.is_finite() {
            return Err(refuse("not a finite position".into()));
        }
        if !s.homed {
            return Err(refuse("not homed: home the stage first".into()));
        }
        let (lo, hi) = s.cfg.soft_limits_mm;
        if target_mm < lo || target_mm > hi {
            return Err(refuse(format!(
                "outside the soft limits [{lo:.3}, {hi:.3}] mm"
            )));
        }
        let target = (target_mm / s.cfg.mm_per_step).round() * s.cfg.mm_per_step;
        if let Some(limit) = s.cfg.limit_high_mm {
            if target >= limit {
                // It runs onto the switch and stops there; the position is lost.
                let t = move_time_s(limit - s.position_mm, s.cfg.speed_mm_s, s.cfg.accel_mm_s2);
                s.clock_s += t;
                s.homed = false;
                let state = AxisState::Limit { end: "high".into() };
                s.fault = Some(state.clone());
                return Err(StageError::Fault {
                    device: self.id.clone(),
                    state,
                });
            }
        }
        let t = move_time_s(target - s.position_mm, s.cfg.speed_mm_s, s.cfg.accel_mm_s2);
        if t > timeout.as_secs_f64() {
            return Err(StageError::Timeout {
                device: self.id.clone(),
                what: format!("move to {target_mm:.3} mm"),
                timeout,
            });
        }
        if target > s.position_mm {
            s.approach = Approach::FromBelow;
        } else if target < s.position_mm {
            s.approach = Approach::FromAbove;
        }
        s.position_mm = target;
        s.clock_s += t;
        Ok(SimStage::status_of(&s))
    }

    fn status(&mut self) -> Result<StageStatus, StageError> {
        Ok(SimStage::status_of(&self.handle.lock()))
    }

    fn stop(&mut self) -> Result<(), StageError> {
        // Moves complete within their call: nothing is under way to stop.
        Ok(())
    }

    fn unlock(&mut self) -> Result<StageStatus, StageError> {
        let mut s = self.handle.lock();
        s.fault = None;
        Ok(SimStage::status_of(&s))
    }
}

fn open_backend(rest: &str) -> Result<Box<dyn Stage>, StageError> {
    Ok(Box::new(SimStage::open(rest)?))
}

/// The `sim` backend for the application's stage registry.
pub fn backend() -> StageBackend {
    StageBackend {
        prefix: "sim",
        describe: "the digital twin's stage, sim[:backlash_um=30,step_um=10,runout_um=20,...]",
        open: open_backend,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_handle_reports_the_true_pose_with_backlash_on_reversal() {
        let mut st = SimStage::open("backlash_um=30,step_um=0,runout_um=20,seed=4").unwrap();
        let h = st.handle();
        assert!(h.pose().is_none());
        let e = st.move_to(5.0, Duration::from_secs(10)).unwrap_err();
        assert!(e.to_string().contains("not homed"), "{e}");
        st.home(Duration::from_secs(60)).unwrap();
        st.move_to(10.0, Duration::from_secs(60)).unwrap();
        let up = h.pose().unwrap();
        st.move_to(20.0, Duration::from_secs(60)).unwrap();
        st.move_to(10.0, Duration::from_secs(60)).unwrap();
        let down = h.pose().unwrap();
        assert!((down.axial_mm - up.axial_mm - 0.030).abs() < 1e-12);
        assert!((up.offset_x_mm.hypot(up.offset_y_mm) - 0.020).abs() < 1e-12);
        // 10 mm at 20 mm/s and 100 mm/s²: 0.7 s on the stage's clock.
        assert!(h.clock_s() > 0.7 * 3.0);
        let e = st.move_to(301.0, Duration::from_secs(60)).unwrap_err();
        assert!(e.to_string().contains("soft limits"), "{e}");
        assert!(SimStage::open("backlash=3").is_err());
    }
}
