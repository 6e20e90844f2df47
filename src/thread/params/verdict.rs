//! The verdict: each element (lead, thread height, taper) judged against its tolerance band.

use super::form::{ThreadNominal, Tolerance};
use super::section::lead_error_per_inch;

/// Pass/fail of one element with the margin to each tolerance limit.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ElementVerdict {
    /// Measured deviation from nominal (for lead: the lead error per inch itself).
    pub deviation: f64,
    /// Distance to the lower limit (positive = inside).
    pub margin_low: f64,
    /// Distance to the upper limit (positive = inside).
    pub margin_high: f64,
    /// True when inside both limits.
    pub pass: bool,
}

impl ElementVerdict {
    /// Judges a deviation against a tolerance band.
    pub fn judge(deviation: f64, tol: &Tolerance) -> ElementVerdict {
        let margin_low = deviation - tol.minus;
        let margin_high = tol.plus - deviation;
        ElementVerdict {
            deviation,
            margin_low,
            margin_high,
            pass: margin_low >= 0.0 && margin_high >= 0.0,
        }
    }
}

/// The verdict on the three elements.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Verdict {
    /// Lead error per inch against its tolerance, mm.
    pub lead: ElementVerdict,
    /// Thread height deviation against its tolerance, mm.
    pub height: ElementVerdict,
    /// Taper deviation against its tolerance, mm/m.
    pub taper: ElementVerdict,
    /// True when all three pass.
    pub pass: bool,
}

impl Verdict {
    /// Judges measured values against the nominal thread's tolerances.
    pub fn judge(
        nominal: &ThreadNominal,
        pitch_mm: f64,
        thread_height_mm: f64,
        taper_mm_per_m: f64,
    ) -> Verdict {
        let lead = ElementVerdict::judge(
            lead_error_per_inch(pitch_mm, nominal.form.pitch_mm),
            &nominal.lead_per_inch_tol_mm,
        );
        let height = ElementVerdict::judge(
            thread_height_mm - nominal.form.thread_height_mm(),
            &nominal.height_tol_mm,
        );
        let taper = ElementVerdict::judge(
            taper_mm_per_m - nominal.taper_mm_per_m,
            &nominal.taper_tol_mm_per_m,
        );
        Verdict {
            pass: lead.pass && height.pass && taper.pass,
            lead,
            height,
            taper,
        }
    }

    /// "pass" or "fail".
    pub fn as_str(&self) -> &'static str {
        if self.pass {
            "pass"
        } else {
            "fail"
        }
    }
}
