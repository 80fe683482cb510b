//! `twip-rig identify`: the plant's parameters, its motor torque bias and its input delay τ
//! fitted from a recorded run, and the fit validated in lockstep.
//!
//! The method (docs/identification.md has the why of each choice):
//!
//! 1. **Output error by multiple shooting** against the rig's own RK4 plant ([`shooting`]): the
//!    run is cut into short segments, each restarted from its recorded state (plus a fitted
//!    correction) with the recorded commands replayed through the candidate τ, ω(t) and a push
//!    at their absolute time. The TWIP is open-loop unstable; short segments keep every
//!    simulation near the recording.
//! 2. **τ from the data alone**: a grid over `[0, max_delay_s]` of the shooting cost at the run's
//!    parameters gives the start; τ is then one coordinate of the fit (the cost is continuous in
//!    τ: the plant splits an RK4 step at each command's acting instant).
//! 3. **Identifiability** ([`select`]): the Fisher information at the start decides which keys
//!    the run separates, in an order of preference; the rest are held at the run's values with a
//!    warning naming why.
//! 4. **Levenberg–Marquardt** ([`lm`]) with a finite-difference Jacobian, the segments' initial
//!    states marginalized through a Schur complement; standard errors from S⁻¹σ². A key whose
//!    relative standard error exceeds `max_relative_se` is held and the fit repeated.
//! 5. **Validation** ([`Validation`]): the run's scenario in lockstep with the run's and with the
//!    fitted plant, each against the recording.

mod delay;
pub mod keys;
mod lm;
mod report;
pub mod select;
mod shooting;
pub mod trace;
mod validation;

pub use keys::{ALL_KEYS, DEFAULT_KEYS, ParamKey, PlantValues, UnknownKey};
pub use select::Verdict;
pub use trace::{Trace, TracedCommand, TracedState};
pub use validation::{Validation, ValidationPoint};

use nalgebra::DMatrix;
use shooting::{Local, Shooting};
use twip_config::Scenario;

/// Why a fit was refused or failed.
#[derive(Debug, thiserror::Error)]
pub enum IdentifyError {
    /// No state sample from the motion start on.
    #[error("the recording has no state samples after the motion start: nothing to fit")]
    NoStates,
    /// No command.
    #[error(
        "the recording has no controller commands: the plant and its delay are fitted from how the states answer the commands"
    )]
    NoCommands,
    /// Samples or commands out of order.
    #[error("the recording's {what}s are out of time order at {what} {index}")]
    Unordered {
        /// `state sample` or `command`.
        what: &'static str,
        /// Its index.
        index: usize,
    },
    /// A non-finite value.
    #[error("the recording's {what} {index} holds a non-finite value")]
    NonFinite {
        /// `state sample` or `command`.
        what: &'static str,
        /// Its index.
        index: usize,
    },
    /// Too short for the segments.
    #[error(
        "the recording is too short: {span_s:.3} s of motion, the fit needs at least {needed_s:.3} s ({min_segments} segments of {segment_s} s)"
    )]
    TooShort {
        /// Its span, s.
        span_s: f64,
        /// What the fit needs, s.
        needed_s: f64,
        /// The fewest segments.
        min_segments: usize,
        /// The segment length, s.
        segment_s: f64,
    },
    /// The run does not excite what must be fitted.
    #[error("the recording does not excite the plant: {0}")]
    Unexcited(String),
    /// An option out of range.
    #[error("option {0}")]
    BadOption(String),
    /// The fit did not reach a plausible plant.
    #[error("the fit failed: {0}")]
    FitFailed(String),
    /// The lockstep validation could not run.
    #[error("validation: {0}")]
    Validation(String),
    /// The fitted values as overrides of the run's configuration were refused.
    #[error("the fitted values do not make a valid configuration: {0}")]
    Config(#[from] twip_config::ConfigError),
    /// A plot could not be written.
    #[error("plot: {0}")]
    Plot(#[from] twip_monitor::PlotError),
}

/// How to fit.
#[derive(Clone, Debug, PartialEq)]
pub struct Options {
    /// The keys to consider, in order of preference; empty: [`DEFAULT_KEYS`].
    pub params: Vec<ParamKey>,
    /// The shooting segments' length, s.
    pub segment_s: f64,
    /// The largest input delay the search considers, s.
    pub max_delay_s: f64,
    /// Levenberg–Marquardt iterations at most.
    pub max_iterations: usize,
    /// A `[plant.params]` key whose standard error exceeds this share of its value is held.
    pub max_relative_se: f64,
    /// Run the lockstep validation inside [`identify`].
    pub validate: bool,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            params: Vec::new(),
            segment_s: 0.3,
            max_delay_s: 0.1,
            max_iterations: 40,
            max_relative_se: 0.05,
            validate: true,
        }
    }
}

/// The fewest segments a fit takes.
pub const MIN_SEGMENTS: usize = 3;
/// The shortest motion a fit takes, s.
pub const MIN_SPAN_S: f64 = 1.0;

impl Options {
    /// The keys in preference order, each once.
    pub fn keys(&self) -> Vec<ParamKey> {
        let wanted: &[ParamKey] = if self.params.is_empty() {
            &DEFAULT_KEYS
        } else {
            &self.params
        };
        let mut keys: Vec<ParamKey> = Vec::new();
        for k in wanted {
            if !keys.contains(k) {
                keys.push(*k);
            }
        }
        keys
    }

    fn check(&self) -> Result<(), IdentifyError> {
        let bad = |what: String| Err(IdentifyError::BadOption(what));
        if !(self.segment_s.is_finite() && self.segment_s > 0.0 && self.segment_s <= 5.0) {
            return bad(format!("segment_s = {}: must be in (0, 5] s", self.segment_s));
        }
        if !(self.max_delay_s.is_finite() && self.max_delay_s > 0.0 && self.max_delay_s <= 1.0) {
            return bad(format!("max_delay_s = {}: must be in (0, 1] s", self.max_delay_s));
        }
        if self.max_iterations == 0 {
            return bad("max_iterations = 0: must be at least 1".into());
        }
        if self.max_relative_se.is_nan() || self.max_relative_se <= 0.0 {
            return bad(format!("max_relative_se = {}: must be > 0", self.max_relative_se));
        }
        Ok(())
    }
}

/// One fitted key.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Estimate {
    /// Which.
    pub key: ParamKey,
    /// The fitted value.
    pub value: f64,
    /// Its standard error, in the key's unit.
    pub std_error: f64,
    /// The run's configured value.
    pub run_value: f64,
}

/// A key held at the run's value, and why.
#[derive(Clone, Debug, PartialEq)]
pub struct Held {
    /// Which.
    pub key: ParamKey,
    /// The run's value, kept.
    pub value: f64,
    /// Why it was not fitted, and what would help.
    pub why: String,
}

/// What [`identify`] found.
#[derive(Clone, Debug, PartialEq)]
pub struct Identification {
    /// The fitted keys.
    pub estimates: Vec<Estimate>,
    /// The keys considered but held.
    pub held: Vec<Held>,
    /// Everything a reader should doubt.
    pub warnings: Vec<String>,
    /// The run's values of every key.
    pub run: PlantValues,
    /// The fitted values of every key (held ones at the run's).
    pub fitted: PlantValues,
    /// Where the τ search started the fit, s.
    pub delay_search_s: f64,
    /// Motion fitted, s.
    pub span_s: f64,
    /// Samples fitted.
    pub samples: usize,
    /// Shooting segments.
    pub segments: usize,
    /// Their length, s.
    pub segment_s: f64,
    /// Levenberg–Marquardt iterations (of the last fit).
    pub iterations: usize,
    /// The shooting residuals' RMS per channel at the run's values (initial states as
    /// recorded), in the channels' units.
    pub residual_rms_run: [f64; 4],
    /// The same at the fit (initial states corrected).
    pub residual_rms_fit: [f64; 4],
    /// The lockstep validation ([`Options::validate`]).
    pub validation: Option<Validation>,
}

/// The fit from one start of τ, with what it held and warned.
struct Candidate {
    /// Where τ ended.
    tau_s: f64,
    fit: lm::Fit,
    free: Vec<ParamKey>,
    warnings: Vec<String>,
    held: Vec<Held>,
}

/// Fits the plant of `scenario` (the run's own configuration) to `trace`.
pub fn identify(trace: &Trace, scenario: &Scenario, options: &Options) -> Result<Identification, IdentifyError> {
    options.check()?;
    trace.check()?;
    let states = trace.moving_states();
    let segment_len = segment_len(states, options.segment_s);
    let span_s = trace.span_s();
    let needed_s = MIN_SPAN_S.max(MIN_SEGMENTS as f64 * options.segment_s);
    if span_s < needed_s || states.len() < MIN_SEGMENTS * segment_len {
        return Err(IdentifyError::TooShort {
            span_s,
            needed_s,
            min_segments: MIN_SEGMENTS,
            segment_s: options.segment_s,
        });
    }
    check_excitation(trace, states, span_s)?;
    let mut shooting = Shooting::new(
        states,
        &trace.commands,
        trace.motion_start_ns,
        scenario.plant,
        segment_len,
    );
    let candidates = options.keys();
    let run = shooting.run;
    let residual_rms_run = {
        shooting.free = Vec::new();
        rms(&shooting, &residuals(&shooting, &[], &zero_locals(&shooting)))
    };
    let fits_delay = candidates.contains(&ParamKey::InputDelay);
    let mut starts = vec![run.input_delay_s];
    if fits_delay {
        let max = options.max_delay_s;
        let by_equation = delay::equation_error(states, &trace.commands, trace.motion_start_ns, &scenario.plant, max);
        let by_shooting = delay::shooting_grid(&mut shooting, max);
        starts = vec![by_equation];
        if (by_shooting - by_equation).abs() > 0.5e-3 {
            starts.push(by_shooting);
        }
    }
    let delay_search_s = starts[0];
    let start = PlantValues {
        input_delay_s: delay_search_s,
        ..run
    };
    let (fitted_keys, held_at_start) = choose_keys(&mut shooting, &candidates, &start)?;
    // From each start, keep the fit of least cost.
    let mut best: Option<Candidate> = None;
    for &tau in &starts {
        // A later start the fits so far already reached (within the grid's 2 ms) adds nothing.
        if best.as_ref().is_some_and(|b| (b.tau_s - tau).abs() < 2e-3) {
            continue;
        }
        let start = PlantValues {
            input_delay_s: tau,
            ..run
        };
        let mut held = held_at_start.clone();
        let (fit, free, warnings) = fit_keys(&mut shooting, fitted_keys.clone(), &start, options, &mut held)?;
        if best.as_ref().is_none_or(|b| lm::sum_sq(&fit.r) < lm::sum_sq(&b.fit.r)) {
            best = Some(Candidate {
                tau_s: shooting.values(&fit.theta).input_delay_s,
                fit,
                free,
                warnings,
                held,
            });
        }
    }
    let Candidate {
        tau_s: _,
        fit,
        free,
        warnings,
        held,
    } = best.ok_or_else(|| IdentifyError::FitFailed("no start for the delay".into()))?;
    shooting.free = free.clone();
    let covariance = covariance(&fit)?;
    let fitted = shooting.values(&fit.theta);
    let estimates = free
        .iter()
        .enumerate()
        .map(|(k, &key)| Estimate {
            key,
            value: key.get(&fitted),
            std_error: (key.value_of_theta(1.0, &run) - key.value_of_theta(0.0, &run)).abs()
                * covariance[(k, k)].max(0.0).sqrt(),
            run_value: key.get(&run),
        })
        .collect();
    let mut identification = Identification {
        estimates,
        held,
        warnings,
        run,
        fitted,
        delay_search_s,
        span_s,
        samples: shooting.residual_len() / 4,
        segments: shooting.segments.len(),
        segment_s: options.segment_s,
        iterations: fit.iterations,
        residual_rms_run,
        residual_rms_fit: rms(&shooting, &fit.r),
        validation: None,
    };
    if !fit.converged {
        identification.warnings.push(format!(
            "the fit stopped at the iteration limit ({}) before the cost settled: raise max_iterations",
            options.max_iterations
        ));
    }
    // Values the configuration refuses are no fit to print.
    if let Err(e) = identification.scenario(scenario) {
        return Err(IdentifyError::FitFailed(format!(
            "the fitted values are outside the configuration's ranges: {e}"
        )));
    }
    if options.validate {
        match identification.validate(trace, scenario) {
            Ok(v) => {
                let worse: Vec<&str> = ["φ", "φ̇", "x", "ẋ"]
                    .iter()
                    .enumerate()
                    .filter(|&(i, _)| v.rms_after[i] > 1.05 * v.rms_before[i])
                    .map(|(_, c)| *c)
                    .collect();
                if !worse.is_empty() {
                    identification.warnings.push(format!(
                        "in lockstep the fitted plant follows the recording worse than the run's plant in {}:                          the model misses something this run shows (do not paste the block without looking at the plot)",
                        worse.join(", ")
                    ));
                }
                identification.validation = Some(v);
            }
            Err(e) => identification.warnings.push(format!("no lockstep validation: {e}")),
        }
    }
    Ok(identification)
}

/// Samples per segment: `segment_s` over the median sample period.
fn segment_len(states: &[TracedState], segment_s: f64) -> usize {
    let mut gaps: Vec<u64> = states.windows(2).map(|w| w[1].sampled_ns - w[0].sampled_ns).collect();
    gaps.sort_unstable();
    let period_ns = gaps.get(gaps.len() / 2).copied().unwrap_or(1_000_000).max(1);
    ((segment_s * 1e9 / period_ns as f64).round() as usize).max(2)
}

/// Refuses a recording in which nothing moves or the commands never change.
fn check_excitation(trace: &Trace, states: &[TracedState], span_s: f64) -> Result<(), IdentifyError> {
    let from = trace.motion_start_ns;
    let torques = trace
        .commands
        .iter()
        .filter(|c| c.issued_ns >= from)
        .map(|c| c.torque_nm);
    let (lo, hi) = torques.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), u| (lo.min(u), hi.max(u)));
    let phi_range = states
        .iter()
        .map(|s| s.state[0])
        .fold(0.0_f64, |m, p| m.max((p - states[0].state[0]).abs()));
    let spread = hi - lo;
    if spread.is_nan() || spread <= 1e-9 {
        let held_at = if lo.is_finite() {
            format!("{lo} N·m")
        } else {
            "none after the motion start".into()
        };
        return Err(IdentifyError::Unexcited(format!(
            "the commands never change over {span_s:.2} s (all {held_at}, φ moves by {phi_range:.2e} rad): the input \
             delay and the plant show only in how the states answer a change of command; record a run with a target \
             (target.a > 0) or a push (plant.disturbance.push_nm)"
        )));
    }
    Ok(())
}

fn zero_locals(shooting: &Shooting) -> Vec<Local> {
    vec![[0.0; 4]; shooting.segments.len()]
}

fn residuals(shooting: &Shooting, theta: &[f64], locals: &[Local]) -> Vec<f64> {
    let mut r = vec![0.0; shooting.residual_len()];
    shooting.residuals(theta, locals, &mut r);
    r
}

/// RMS per channel of residuals `r`, in the channels' units.
fn rms(shooting: &Shooting, r: &[f64]) -> [f64; 4] {
    let n = (r.len() / 4).max(1) as f64;
    std::array::from_fn(|i| (r.iter().skip(i).step_by(4).map(|v| v * v).sum::<f64>() / n).sqrt() * shooting.scale[i])
}

/// The selection's verdicts at `start`: the keys to fit, and the held ones with why.
fn choose_keys(
    shooting: &mut Shooting,
    candidates: &[ParamKey],
    start: &PlantValues,
) -> Result<(Vec<ParamKey>, Vec<Held>), IdentifyError> {
    shooting.free = candidates.to_vec();
    let theta: Vec<f64> = candidates
        .iter()
        .map(|k| k.theta_of(k.get(start), &shooting.run))
        .collect();
    let locals = zero_locals(shooting);
    let r = residuals(shooting, &theta, &locals);
    let jac = shooting.jacobian(&theta, &locals, &r);
    let information = lm::Normal::of(shooting, &jac)
        .information()
        .ok_or_else(|| IdentifyError::FitFailed("the segments' initial states are not determined".into()))?;
    let verdicts = select::select(candidates, &information, r.len());
    let mut fitted = Vec::new();
    let mut held = Vec::new();
    for (&key, verdict) in candidates.iter().zip(&verdicts) {
        match verdict {
            Verdict::Fitted => fitted.push(key),
            _ if key == ParamKey::InputDelay => {
                return Err(IdentifyError::Unexcited(format!(
                    "the input delay does not show in the states ({}): a run whose commands change more (a larger \
                     target, a push) is needed",
                    report::verdict_text(key, verdict)
                )));
            }
            _ => held.push(Held {
                key,
                value: key.get(start),
                why: report::verdict_text(key, verdict),
            }),
        }
    }
    Ok((fitted, held))
}

/// Fits `keys`; a `[plant.params]` key the fit cannot pin down (relative standard error beyond
/// the option) is moved to `held` and the fit repeated without it.
fn fit_keys(
    shooting: &mut Shooting,
    mut keys: Vec<ParamKey>,
    start: &PlantValues,
    options: &Options,
    held: &mut Vec<Held>,
) -> Result<(lm::Fit, Vec<ParamKey>, Vec<String>), IdentifyError> {
    let mut warnings = Vec::new();
    loop {
        shooting.free = keys.clone();
        let theta: Vec<f64> = keys.iter().map(|k| k.theta_of(k.get(start), &shooting.run)).collect();
        let max_delay_ms = 1.5e3 * options.max_delay_s;
        let limit = 10.0 * shooting.run.torque_bias_nm.abs().max(1.0);
        let admissible = |t: &[f64]| {
            keys.iter().zip(t).all(|(k, &v)| match k {
                ParamKey::InputDelay => (0.0..=max_delay_ms).contains(&v),
                ParamKey::TorqueBias => v.abs() <= limit.max(100.0),
                _ => (0.05..=20.0).contains(&v),
            })
        };
        let fit = lm::minimize(shooting, theta, options.max_iterations, admissible);
        let covariance = covariance(&fit)?;
        let poor: Vec<(usize, f64)> = keys
            .iter()
            .enumerate()
            .filter(|(_, k)| k.is_model_param())
            .map(|(i, _)| (i, covariance[(i, i)].max(0.0).sqrt() / fit.theta[i].abs()))
            .filter(|&(_, rel)| rel.is_nan() || rel > options.max_relative_se)
            .collect();
        if poor.is_empty() {
            if let Some(i) = keys.iter().position(|k| *k == ParamKey::InputDelay) {
                let se_ms = covariance[(i, i)].max(0.0).sqrt();
                if se_ms > 0.5 {
                    warnings.push(format!(
                        "τ's standard error is {se_ms:.2} ms: the commands change too little for a sharper delay \
                         (a push or a larger target helps)"
                    ));
                }
            }
            return Ok((fit, keys, warnings));
        }
        for &(i, rel) in poor.iter().rev() {
            let key = keys.remove(i);
            held.push(Held {
                key,
                value: key.get(start),
                why: format!(
                    "poorly excited: its standard error would be {:.1} % of its value (limit {:.1} %); a push \
                     (plant.disturbance.push_nm) or a larger target (target.a) moves it more",
                    100.0 * rel,
                    100.0 * options.max_relative_se
                ),
            });
        }
    }
}

/// θ's covariance at `fit`: S⁻¹ σ², σ² the residuals' mean square over their degrees of freedom.
fn covariance(fit: &lm::Fit) -> Result<DMatrix<f64>, IdentifyError> {
    let p = fit.theta.len();
    let dof = fit.r.len().saturating_sub(p + 4 * fit.locals.len()).max(1);
    let sigma2 = lm::sum_sq(&fit.r) / dof as f64;
    let information = fit
        .normal
        .information()
        .ok_or_else(|| IdentifyError::FitFailed("the segments' initial states are not determined".into()))?;
    let inverse = information.clone().try_inverse().ok_or_else(|| {
        IdentifyError::FitFailed("the fitted keys' information is singular: they are not separable by this run".into())
    })?;
    Ok(inverse * sigma2)
}

impl Identification {
    /// The fitted value of `key`, or the run's when it was not fitted.
    pub fn value(&self, key: ParamKey) -> f64 {
        key.get(&self.fitted)
    }

    /// The estimate of `key`, when it was fitted.
    pub fn estimate(&self, key: ParamKey) -> Option<&Estimate> {
        self.estimates.iter().find(|e| e.key == key)
    }

    /// The fitted keys as `--set` overrides (`plant.params.com_height_m=1.2`).
    pub fn overrides(&self) -> Vec<String> {
        self.estimates
            .iter()
            .map(|e| format!("{}={}", e.key.key(), report::toml_number(e.value)))
            .collect()
    }

    /// The run's scenario with the fitted values.
    pub fn scenario(&self, scenario: &Scenario) -> Result<Scenario, IdentifyError> {
        Ok(scenario.with_overrides(&self.overrides())?)
    }

    /// The three combinations of the `[plant.params]` eq. (2) sees (with r and g fixed), at the
    /// run's and at the fitted values: (name, run, fitted).
    pub fn combinations(&self) -> [(&'static str, f64, f64); 3] {
        let (a, b) = (
            self.run.params.mass_matrix_upright(),
            self.fitted.params.mass_matrix_upright(),
        );
        [
            ("M l² + I_B", a.0, b.0),
            ("M l", a.1, b.1),
            ("M_w + M + I_w/r²", a.2, b.2),
        ]
    }
}
