//! Which trigger exposed a frame: each frame of a triggered run is matched to the exposure the
//! trigger hook caused, by the camera's own exposure timestamps, so a missing, extra or late
//! frame never takes another exposure's laser state.

use crate::base::LaserState;
use std::time::{Duration, Instant};

/// One exposure the trigger hook caused, as the host knows it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Exposure {
    /// The laser during the exposure: `On` for an acknowledged strobe, `Off` for a dark frame.
    pub laser: LaserState,
    /// The controller's trigger count after this trigger, where a controller counts them.
    pub trigger_count: Option<u32>,
    /// Host time just before the trigger went out (`None`: before the hook ran).
    pub sent: Option<Instant>,
}

/// An [`Exposure`] with the host window in which the camera was told to expose: from before
/// the trigger was sent to after it was acknowledged (and the software trigger given).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Triggered {
    /// What the hook said of the exposure.
    pub exposure: Exposure,
    /// Host time before the trigger was sent.
    pub from: Instant,
    /// Host time after it was acknowledged.
    pub to: Instant,
}

/// What a frame is, against the exposure awaited.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Match {
    /// The frame of the exposure awaited.
    Matched,
    /// Exposed before the exposure awaited: a late frame of an earlier trigger, or an extra
    /// frame the host did not trigger.
    Stale,
    /// Exposed later than the exposure awaited can have been: not triggered by the host.
    Unexpected,
}

/// Matches frames to exposures by the camera's exposure timestamps: the time between two
/// frames' exposures, on the camera's clock, must fall within the host's windows of their
/// triggers (plus a tolerance for the camera's clock and the trigger's jitter).
#[derive(Debug, Clone)]
pub struct ExposureMatcher {
    last: Option<(u64, Triggered)>,
    tolerance: Duration,
}

impl Default for ExposureMatcher {
    fn default() -> Self {
        ExposureMatcher::new(Duration::from_millis(20))
    }
}

impl ExposureMatcher {
    /// A matcher allowing `tolerance` beyond the trigger windows.
    pub fn new(tolerance: Duration) -> ExposureMatcher {
        ExposureMatcher {
            last: None,
            tolerance,
        }
    }

    /// Whether a frame with exposure timestamp `device_ns` (camera clock) belongs to `t`;
    /// a matched frame becomes the reference for the next. Without a device timestamp, or
    /// before the first match, a frame matches by order.
    pub fn check(&mut self, t: &Triggered, device_ns: Option<u64>) -> Match {
        let (Some(dev), Some((dev0, t0))) = (device_ns, self.last) else {
            if let Some(d) = device_ns {
                self.last = Some((d, *t));
            }
            return Match::Matched;
        };
        let ddev = dev as f64 - dev0 as f64;
        let ns = |d: Duration| d.as_secs_f64() * 1e9;
        let tol = ns(self.tolerance) + 0.02 * ddev.abs();
        // The earliest and latest the exposure can follow the reference's.
        let lo = ns(t.from.saturating_duration_since(t0.to));
        let hi = ns(t.to.saturating_duration_since(t0.from));
        if ddev < lo - tol {
            Match::Stale
        } else if ddev > hi + tol {
            Match::Unexpected
        } else {
            self.last = Some((dev, *t));
            Match::Matched
        }
    }

    /// Forgets the reference (after the camera or controller restarted).
    pub fn reset(&mut self) {
        self.last = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trig(base: Instant, from_ms: u64, to_ms: u64) -> Triggered {
        Triggered {
            exposure: Exposure {
                laser: LaserState::On,
                trigger_count: None,
                sent: None,
            },
            from: base + Duration::from_millis(from_ms),
            to: base + Duration::from_millis(to_ms),
        }
    }

    #[test]
    fn frames_match_their_triggers_and_stale_or_extra_ones_do_not() {
        let b = Instant::now();
        let mut m = ExposureMatcher::default();
        let ms = |v: u64| Some(v * 1_000_000 + 7_000_000_000);
        assert_eq!(m.check(&trig(b, 0, 2), ms(0)), Match::Matched);
        assert_eq!(m.check(&trig(b, 100, 103), ms(101)), Match::Matched);
        // Trigger 3 waited 300 ms for a frame that did not come; trigger 4 goes out at 410 ms.
        // The late frame of trigger 3 (exposed at 201 ms) arrives now: stale.
        let t4 = trig(b, 410, 412);
        assert_eq!(m.check(&t4, ms(201)), Match::Stale);
        // An extra frame a millisecond after the last matched one: stale too.
        assert_eq!(m.check(&t4, ms(102)), Match::Stale);
        // A frame exposed long after trigger 4 could have fired: not ours.
        assert_eq!(m.check(&t4, ms(900)), Match::Unexpected);
        // The frame of trigger 4.
        assert_eq!(m.check(&t4, ms(411)), Match::Matched);
        // No device timestamp: by order.
        assert_eq!(m.check(&trig(b, 500, 501), None), Match::Matched);
    }
}
