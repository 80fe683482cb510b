//! The fit checked where it matters: the run's scenario in lockstep with the run's plant and
//! with the fitted one, each against the recording, and a plot of the three.

use crate::trace::Trace;
use crate::{Identification, IdentifyError};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use twip_config::Scenario;
use twip_lockstep::sim::SimRun;
use twip_monitor::{Panel, Series, render_png};

/// The lockstep runs against the recording.
#[derive(Clone, Debug, PartialEq)]
pub struct Validation {
    /// RMS of (lockstep − recording) per channel φ, φ̇, x, ẋ with the run's plant.
    pub rms_before: [f64; 4],
    /// The same with the fitted plant.
    pub rms_after: [f64; 4],
    /// Samples compared.
    pub samples: usize,
    /// Span compared, s.
    pub span_s: f64,
    /// The run's plant fell in lockstep.
    pub fell_before: bool,
    /// The fitted plant fell in lockstep.
    pub fell_after: bool,
    /// The compared instants.
    pub series: Vec<ValidationPoint>,
}

/// One compared instant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ValidationPoint {
    /// Since the motion start, s.
    pub t_s: f64,
    /// The recorded state.
    pub recorded: [f64; 4],
    /// The lockstep state with the run's plant.
    pub before: [f64; 4],
    /// The lockstep state with the fitted plant.
    pub after: [f64; 4],
}

/// `run`'s state at `t_s`, linear between its rows (None outside them).
fn state_at(run: &SimRun, t_s: f64) -> Option<[f64; 4]> {
    let rows = &run.rows;
    let i = rows.partition_point(|r| r.t_s < t_s);
    let b = rows.get(i)?;
    if (b.t_s - t_s).abs() < 1e-12 {
        return Some(b.state);
    }
    let a = rows.get(i.checked_sub(1)?)?;
    let w = (t_s - a.t_s) / (b.t_s - a.t_s);
    Some(std::array::from_fn(|k| a.state[k] + w * (b.state[k] - a.state[k])))
}

impl Identification {
    /// Runs `scenario` (the run's configuration) in lockstep with the run's and with the
    /// fitted plant and compares both with `trace` over the span they share.
    pub fn validate(&self, trace: &Trace, scenario: &Scenario) -> Result<Validation, IdentifyError> {
        if scenario.control_law.is_none() {
            return Err(IdentifyError::Validation(
                "controller.law = \"external\": the lockstep twin needs the user's controller process; run \
                 `twip-rig sim` with the fitted block instead"
                    .into(),
            ));
        }
        let fitted = self.scenario(scenario)?;
        let sim = |s: &Scenario| {
            twip_lockstep::sim::run(s).map_err(|e| IdentifyError::Validation(format!("the lockstep run failed: {e}")))
        };
        let (before, after) = (sim(scenario)?, sim(&fitted)?);
        let mut series = Vec::new();
        let mut sums = ([0.0; 4], [0.0; 4]);
        for s in trace.moving_states() {
            let t = (s.sampled_ns - trace.motion_start_ns) as f64 * 1e-9;
            let (Some(b), Some(a)) = (state_at(&before, t), state_at(&after, t)) else {
                break;
            };
            for i in 0..4 {
                sums.0[i] += (b[i] - s.state[i]).powi(2);
                sums.1[i] += (a[i] - s.state[i]).powi(2);
            }
            series.push(ValidationPoint {
                t_s: t,
                recorded: s.state,
                before: b,
                after: a,
            });
        }
        if series.is_empty() {
            return Err(IdentifyError::Validation(
                "the lockstep runs share no instant with the recording".into(),
            ));
        }
        let n = series.len() as f64;
        Ok(Validation {
            rms_before: sums.0.map(|s| (s / n).sqrt()),
            rms_after: sums.1.map(|s| (s / n).sqrt()),
            samples: series.len(),
            span_s: series.last().map_or(0.0, |l| l.t_s) - series[0].t_s,
            fell_before: before.summary.fell,
            fell_after: after.summary.fell,
            series,
        })
    }

    /// Writes `identify-validation.png` into `dir`: φ, φ̇, x and ẋ recorded, in lockstep with
    /// the run's plant and with the fitted one. Needs the validation ([`crate::Options::validate`]).
    pub fn write_plots(&self, dir: &Path) -> Result<Vec<PathBuf>, IdentifyError> {
        let v = self.validation.as_ref().ok_or_else(|| {
            IdentifyError::Validation("no lockstep validation to plot (it was off or could not run)".into())
        })?;
        std::fs::create_dir_all(dir)
            .map_err(|e| IdentifyError::Validation(format!("cannot create {}: {e}", dir.display())))?;
        let names = [("φ", "rad"), ("φ̇", "rad/s"), ("x", "m"), ("ẋ", "m/s")];
        let panels: Vec<Panel> = names
            .iter()
            .enumerate()
            .map(|(i, (name, unit))| {
                let pick = |which: usize| {
                    v.series.iter().map(move |row| {
                        let x = match which {
                            0 => row.recorded,
                            1 => row.before,
                            _ => row.after,
                        };
                        (row.t_s, x[i])
                    })
                };
                Panel::new(
                    format!("{name}: recording, starting plant, fitted plant"),
                    "t [s]",
                    *unit,
                )
                .with_series(Series::new("recording", pick(0)))
                .with_series(Series::new(
                    format!("starting plant (RMS {:.2e})", v.rms_before[i]),
                    pick(1),
                ))
                .with_series(Series::new(format!("fitted (RMS {:.2e})", v.rms_after[i]), pick(2)))
            })
            .collect();
        let path = dir.join("identify-validation.png");
        render_png(&path, &panels, 2, (800, 420))?;
        Ok(vec![path])
    }
}

impl Validation {
    /// The validation section of the report.
    pub fn report(&self) -> String {
        let mut out = String::new();
        let _ = writeln!(
            out,
            "\nValidation: the run's scenario in lockstep against the recording, RMS over {:.2} s ({} samples):",
            self.span_s, self.samples
        );
        let channels = ["φ rad", "φ̇ rad/s", "x m", "ẋ m/s"];
        for (i, c) in channels.iter().enumerate() {
            let gain = self.rms_before[i] / self.rms_after[i];
            let gain = match gain {
                g if g > 1e3 => "more than 1000× smaller".to_owned(),
                g if g >= 1.0 => format!("{g:.1}× smaller"),
                g => format!("{:.1}× larger", 1.0 / g),
            };
            let _ = writeln!(
                out,
                "  {c:<9} start {:.3e}   fitted {:.3e}   ({gain})",
                self.rms_before[i], self.rms_after[i]
            );
        }
        if self.fell_before || self.fell_after {
            let _ = writeln!(
                out,
                "  the lockstep run fell with the {} plant",
                match (self.fell_before, self.fell_after) {
                    (true, true) => "run's and the fitted",
                    (true, false) => "run's",
                    _ => "fitted",
                }
            );
        }
        out
    }
}
