//! The fit as text: the block to paste into launch.toml and the human report.

use crate::keys::ParamKey;
use crate::select::Verdict;
use crate::{Estimate, Identification};
use std::fmt::Write as _;

/// A value as TOML writes a float: the shortest form that reads back, always with a point or
/// an exponent (so it never parses as an integer).
pub(crate) fn toml_number(v: f64) -> String {
    let s = format!("{v}");
    if s.contains(['.', 'e', 'E']) || !v.is_finite() {
        s
    } else {
        format!("{s}.0")
    }
}

/// `v` to `digits` significant digits, as TOML writes it.
fn rounded(v: f64, digits: i32) -> String {
    if v == 0.0 || !v.is_finite() {
        return toml_number(v);
    }
    let scale = 10f64.powi(digits - 1 - v.abs().log10().floor() as i32);
    toml_number((v * scale).round() / scale)
}

/// A standard error for a comment: two significant digits in scientific form.
fn se_text(v: f64) -> String {
    format!("{v:.1e}")
}

/// The text of a verdict other than [`Verdict::Fitted`], with what would help.
pub(crate) fn verdict_text(key: ParamKey, verdict: &Verdict) -> String {
    match verdict {
        Verdict::Fitted => "fitted".into(),
        Verdict::NoEffect => format!(
            "the run does not move {}: changing it leaves the simulated states alike; a push \
             (plant.disturbance.push_nm) or a larger target (target.a) would excite it",
            key.name()
        ),
        Verdict::NotSeparable { from, separation } if from.is_empty() => format!(
            "not separable from the keys fitted before it (only {:.2} % of its effect is its own); held at its starting value",
            100.0 * separation
        ),
        Verdict::NotSeparable { from, separation } => format!(
            "not separable from {} ({:.3} % of its effect is its own): eq. (2) sees the [plant.params] only as \
             M l² + I_B, M l and M_w + M + I_w/r², so no excitation separates it; held at its starting value \
             (measure it, or list it earlier in the keys)",
            from.iter().map(|k| k.name()).collect::<Vec<_>>().join(", "),
            100.0 * separation
        ),
    }
}

impl Identification {
    /// A block to paste over the same keys of launch.toml: the fitted keys of `[plant]`,
    /// `[plant.params]` and `[plant.disturbance]`, each with its standard error as a comment.
    /// It is valid TOML on its own (a launch file of these keys and defaults elsewhere).
    pub fn toml_block(&self) -> String {
        let mut out = String::new();
        let _ = writeln!(
            out,
            "# Fitted by twip-rig identify from {:.2} s of the run; ± one standard error.",
            self.span_s
        );
        let line = |out: &mut String, e: &Estimate| {
            let _ = writeln!(
                out,
                "{} = {}   # ± {} {} (the start had {})",
                e.key.name(),
                rounded(e.value, 7),
                se_text(e.std_error),
                e.key.unit(),
                rounded(e.run_value, 7)
            );
        };
        let section = |out: &mut String, header: &str, pick: &dyn Fn(ParamKey) -> bool| {
            let _ = writeln!(out, "{header}");
            for e in self.estimates.iter().filter(|e| pick(e.key)) {
                line(out, e);
            }
            for h in self.held.iter().filter(|h| pick(h.key)) {
                let _ = writeln!(out, "# {} held at {} (not fitted)", h.key.name(), rounded(h.value, 7));
            }
        };
        section(&mut out, "[plant]", &|k| k == ParamKey::InputDelay);
        out.push('\n');
        section(&mut out, "[plant.params]", &|k| k.is_model_param());
        out.push('\n');
        section(&mut out, "[plant.disturbance]", &|k| k == ParamKey::TorqueBias);
        out
    }

    /// The human report: estimates ± standard errors, what was held and why, the combinations
    /// eq. (2) sees, the residuals and the lockstep validation.
    pub fn report(&self) -> String {
        let mut out = String::new();
        let _ = writeln!(
            out,
            "System identification: {:.2} s of motion, {} samples in {} shooting segments of {} s; \
             τ search started at {:.2} ms; {} Levenberg–Marquardt iterations.\n",
            self.span_s,
            self.samples,
            self.segments,
            self.segment_s,
            self.delay_search_s * 1e3,
            self.iterations
        );
        let _ = writeln!(out, "Fitted (± one standard error, from (JᵀJ)⁻¹σ²):");
        for e in &self.estimates {
            let relative = if e.value != 0.0 {
                100.0 * e.std_error / e.value.abs()
            } else {
                f64::NAN
            };
            let _ = writeln!(
                out,
                "  {:<36} {:>12} ± {:<9} {:<6} ({:.2} %; the start had {})",
                e.key.key(),
                rounded(e.value, 6),
                se_text(e.std_error),
                e.key.unit(),
                relative,
                rounded(e.run_value, 6)
            );
        }
        if !self.held.is_empty() {
            let _ = writeln!(out, "\nHeld at the starting values:");
            for h in &self.held {
                let _ = writeln!(out, "  {} = {}: {}", h.key.key(), rounded(h.value, 6), h.why);
            }
        }
        let _ = writeln!(out, "\nWhat eq. (2) sees of [plant.params] (start → fitted):");
        for (name, run, fitted) in self.combinations() {
            let _ = writeln!(
                out,
                "  {name:<18} {} → {} ({:+.2} %)",
                rounded(run, 6),
                rounded(fitted, 6),
                100.0 * (fitted / run - 1.0)
            );
        }
        let channels = ["φ rad", "φ̇ rad/s", "x m", "ẋ m/s"];
        let _ = writeln!(out, "\nShooting residual RMS (each segment from its recorded state):");
        for (i, c) in channels.iter().enumerate() {
            let _ = writeln!(
                out,
                "  {c:<9} start {:.3e}   fitted {:.3e}",
                self.residual_rms_run[i], self.residual_rms_fit[i]
            );
        }
        match &self.validation {
            Some(v) => out.push_str(&v.report()),
            None => {
                let _ = writeln!(out, "\nNo lockstep validation.");
            }
        }
        if !self.warnings.is_empty() {
            let _ = writeln!(out, "\nWarnings:");
            for w in &self.warnings {
                let _ = writeln!(out, "  - {w}");
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_read_back_as_toml_floats() {
        assert_eq!(toml_number(8.0), "8.0");
        assert_eq!(toml_number(0.015), "0.015");
        assert_eq!(rounded(0.01500000123, 7), "0.015");
        assert_eq!(rounded(1234.5678, 3), "1230.0");
        assert_eq!(rounded(-2.5e-7, 2), "-0.00000025");
    }
}
