//! The physics of an emulated stepper axis, shared by the controller emulators (the project's
//! board, `driver::laser::emulator`, and GRBL, [`super::grbl_emulator`]): a step generator with
//! a trapezoidal profile (speed, acceleration), the motor that follows the steps (missing some on
//! request), the carriage that follows the motor through the lead screw's backlash, and the
//! switches the carriage closes (home, low and high hard limits).
//!
//! Everything is in steps and seconds except the carriage and the switch positions (mm from the
//! home switch, positive into the pipe).

/// The mechanics of an emulated axis.
#[derive(Debug, Clone, PartialEq)]
pub struct AxisMechanics {
    /// Carriage travel per motor step, mm.
    pub mm_per_step: f64,
    /// Carriage position at power-up, mm from the home switch.
    pub start_mm: f64,
    /// The home switch is closed while the carriage is at or below this, mm.
    pub home_switch_mm: f64,
    /// The low hard limit switch is closed at or below this, mm (below the home switch).
    pub limit_low_mm: f64,
    /// The high hard limit switch is closed at or above this, mm.
    pub limit_high_mm: f64,
    /// Lead-screw backlash, mm: reversing, the motor turns this far before the carriage follows.
    pub backlash_mm: f64,
    /// Fastest step rate the driver makes, steps/s.
    pub max_rate_sps: u32,
    /// The axis has a motor encoder (it sees missed steps, not backlash).
    pub encoder: bool,
}

impl Default for AxisMechanics {
    /// The reference axis: 3.125 um a step, carriage powered up at 40 mm, home switch at 0,
    /// limits at -3 and 305 mm, 30 um backlash, 40 000 steps/s, with an encoder.
    fn default() -> AxisMechanics {
        AxisMechanics {
            mm_per_step: 0.003_125,
            start_mm: 40.0,
            home_switch_mm: 0.0,
            limit_low_mm: -3.0,
            limit_high_mm: 305.0,
            backlash_mm: 0.030,
            max_rate_sps: 40_000,
            encoder: true,
        }
    }
}

/// The switches the carriage closes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Switches {
    /// Home switch closed.
    pub home: bool,
    /// Low hard limit closed.
    pub limit_low: bool,
    /// High hard limit closed.
    pub limit_high: bool,
}

/// An emulated axis in motion: step generator, motor, carriage.
#[derive(Debug, Clone)]
pub struct AxisPhysics {
    mech: AxisMechanics,
    /// Step generator position, steps since power-up (fractional between steps).
    gen: f64,
    /// Steps issued, since power-up (the controller's raw counter).
    counter: i64,
    /// Steps the motor really made (counter minus missed ones).
    motor: i64,
    /// Step generator velocity, steps/s (signed).
    v: f64,
    target: Option<f64>,
    speed: f64,
    accel: f64,
    miss_pending: u32,
    carriage_mm: f64,
}

impl AxisPhysics {
    /// An axis at power-up, standing.
    pub fn new(mech: AxisMechanics) -> AxisPhysics {
        let carriage_mm = mech.start_mm;
        AxisPhysics {
            mech,
            gen: 0.0,
            counter: 0,
            motor: 0,
            v: 0.0,
            target: None,
            speed: 1.0,
            accel: 1.0,
            miss_pending: 0,
            carriage_mm,
        }
    }

    /// The mechanics.
    pub fn mechanics(&self) -> &AxisMechanics {
        &self.mech
    }

    /// Steps issued since power-up.
    pub fn counter(&self) -> i64 {
        self.counter
    }

    /// Steps the motor really made since power-up (what an encoder counts).
    pub fn motor_steps(&self) -> i64 {
        self.motor
    }

    /// Where the carriage really is, mm from the home switch.
    pub fn carriage_mm(&self) -> f64 {
        self.carriage_mm
    }

    /// Step generator velocity, steps/s.
    pub fn velocity_sps(&self) -> f64 {
        self.v
    }

    /// Whether the step generator is moving or has a target to reach.
    pub fn moving(&self) -> bool {
        self.target.is_some() || self.v != 0.0
    }

    /// The switches as the carriage sets them now.
    pub fn switches(&self) -> Switches {
        Switches {
            home: self.carriage_mm <= self.mech.home_switch_mm,
            limit_low: self.carriage_mm <= self.mech.limit_low_mm,
            limit_high: self.carriage_mm >= self.mech.limit_high_mm,
        }
    }

    /// The next `n` steps issued do not move the motor (a stalled or overloaded motor).
    pub fn miss_steps(&mut self, n: u32) {
        self.miss_pending = self.miss_pending.saturating_add(n);
    }

    /// Heads for `target` (raw counter steps) at up to `speed` steps/s with `accel` steps/s²,
    /// from the present velocity (a new target while moving re-plans smoothly).
    pub fn go_to(&mut self, target: f64, speed: f64, accel: f64) {
        self.target = Some(target);
        self.speed = speed.clamp(1.0, f64::from(self.mech.max_rate_sps.max(1)));
        self.accel = accel.max(1.0);
    }

    /// Decelerates to a stop at the present acceleration (the position stays known).
    pub fn decelerate(&mut self) {
        if self.v == 0.0 {
            self.target = None;
            return;
        }
        let stop = self.v * self.v / (2.0 * self.accel);
        self.target = Some(self.gen + stop * self.v.signum());
    }

    /// Stops the step generator at once (an emergency stop: the position is not trusted).
    pub fn halt(&mut self) {
        self.v = 0.0;
        self.target = None;
        self.gen = self.counter as f64;
    }

    /// Advances time by `dt_s`; returns the steps issued (signed).
    pub fn advance(&mut self, dt_s: f64) -> i64 {
        let Some(target) = self.target else {
            return 0;
        };
        let dt = dt_s.clamp(0.0, 0.05);
        let d = target - self.gen;
        let dir = if d >= 0.0 { 1.0 } else { -1.0 };
        // The slowest speed the profile uses (a stepper's start/stop speed): one step's worth of
        // braking, so the end is reached; it makes a move up to a few % shorter than the ideal
        // trapezoid of `move_time_s`.
        let v_min = (2.0 * self.accel * 0.5).sqrt().min(self.speed);
        if d.abs() < 0.5 && self.v.abs() <= v_min * 1.01 {
            let before = self.counter;
            self.gen = target;
            self.issue_to(target.round() as i64);
            self.v = 0.0;
            self.target = None;
            return self.counter - before;
        }
        let stop_dist = self.v * self.v / (2.0 * self.accel);
        let mut speed = self.v.abs();
        if self.v * dir < 0.0 {
            // Moving the wrong way: brake first.
            speed -= self.accel * dt;
            if speed <= 0.0 {
                self.v = 0.0;
                return 0;
            }
            self.v = -dir * speed;
        } else if stop_dist >= d.abs() {
            speed = (speed - self.accel * dt).max(v_min);
            self.v = dir * speed;
        } else {
            speed = (speed + self.accel * dt).min(self.speed).max(v_min);
            self.v = dir * speed;
        }
        let next = self.gen + self.v * dt;
        let before = self.counter;
        if (target - next) * dir <= 0.0 && self.v * dir > 0.0 {
            self.gen = target;
            self.v = 0.0;
            self.target = None;
        } else {
            self.gen = next;
        }
        self.issue_to(self.gen.round() as i64);
        self.counter - before
    }

    fn issue_to(&mut self, counter: i64) {
        while self.counter != counter {
            let s = (counter - self.counter).signum();
            self.counter += s;
            if self.miss_pending > 0 {
                self.miss_pending -= 1;
            } else {
                self.motor += s;
            }
        }
        // The carriage follows the motor within the backlash: pushed from below it sits where
        // the motor is, pulled from above it lags by the backlash (sits higher).
        let motor_mm = self.mech.start_mm + self.motor as f64 * self.mech.mm_per_step;
        self.carriage_mm = self
            .carriage_mm
            .clamp(motor_mm, motor_mm + self.mech.backlash_mm.max(0.0));
    }
}

/// Time a trapezoidal (or triangular) move of `distance` takes at `speed` and `accel`, s.
pub fn move_time_s(distance: f64, speed: f64, accel: f64) -> f64 {
    let d = distance.abs();
    if d == 0.0 || speed <= 0.0 || accel <= 0.0 {
        return 0.0;
    }
    let d_acc = speed * speed / accel; // accelerating and braking together
    if d >= d_acc {
        2.0 * speed / accel + (d - d_acc) / speed
    } else {
        2.0 * (d / accel).sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(p: &mut AxisPhysics, dt: f64) -> f64 {
        let mut t = 0.0;
        while p.moving() && t < 100.0 {
            p.advance(dt);
            t += dt;
        }
        t
    }

    #[test]
    fn a_move_ends_on_its_target_in_the_trapezoid_time() {
        let mut p = AxisPhysics::new(AxisMechanics::default());
        p.go_to(3200.0, 6400.0, 32_000.0);
        let t = run(&mut p, 0.001);
        assert_eq!(p.counter(), 3200);
        // The ideal trapezoid, less what the start/stop speed (one step's worth of braking, as a
        // stepper driver's pull-in speed) saves at both ends: within 5 %.
        let want = move_time_s(3200.0, 6400.0, 32_000.0);
        assert!(t <= want && t > 0.95 * want, "{t} vs {want}");
        // 3200 steps of 3.125 um: 10 mm, pushed from below.
        assert!((p.carriage_mm() - 50.0).abs() < 1e-9, "{}", p.carriage_mm());
    }

    #[test]
    fn backlash_on_reversal_and_missed_steps_shift_the_carriage() {
        let mut p = AxisPhysics::new(AxisMechanics::default());
        p.go_to(-3200.0, 6400.0, 32_000.0);
        run(&mut p, 0.001);
        assert!((p.carriage_mm() - (30.0 + 0.030)).abs() < 1e-9);
        p.miss_steps(100);
        p.go_to(0.0, 6400.0, 32_000.0);
        run(&mut p, 0.001);
        assert_eq!(p.counter() - p.motor_steps(), 100);
        assert!((p.carriage_mm() - (40.0 - 100.0 * 0.003_125)).abs() < 1e-9);
    }
}
