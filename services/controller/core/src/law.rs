//! The control law of Theorem 1: u = u0 + u1 on the predictor state (eqs. 14, 17–20).
//!
//! [`Controller::step`] is the one step function: the lockstep simulation and the real-time
//! controller process both call it. It does no I/O, never allocates and cannot fail; faults in
//! its input are answered with zero torque and a [`StepStatus`].

use crate::delay_estimator::DelayEstimator;
use crate::design::{Design, DesignParams};
use crate::exp_poly::ExpPoly;
use crate::pid::{CascadedPid, PidGains};
use crate::predictor::{IssuedCommand, Predictor};
use nalgebra::{RowVector4, Vector4};
use twip_shared_types::{StateVector, TimeNs, ns_to_seconds};

/// How the switched control u1 of eq. (19) follows the sliding functional s.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum SwitchingLaw {
    /// The paper's u1 = −ρ sgn(s): switches the full ±ρ at every sign change of s.
    #[default]
    Sign,
    /// A boundary layer: u1 = −ρ sat(s / width), linear inside |s| < width (width > 0, in the
    /// units of s). Smooth on a gearbox, at the price of a tracking error inside the layer;
    /// width → 0 gives the sign law back.
    Saturation {
        /// Half-width of the boundary layer.
        width: f64,
    },
}

impl SwitchingLaw {
    /// The factor u1 = −ρ × factor(s): sgn(s) (sgn(0) = 0), or sat(s / width).
    pub fn factor(&self, s: f64) -> f64 {
        match *self {
            SwitchingLaw::Sign => signum_or_zero(s),
            SwitchingLaw::Saturation { width } => (s / width).clamp(-1.0, 1.0),
        }
    }
}

/// Choices a user of the rig compares: what the law uses and how it is clocked.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LawOptions {
    /// Add the switched control u1 of eq. (19); false gives pure optimal tracking (eq. 14).
    pub switching: bool,
    /// How u1 switches: the paper's sign law or a boundary layer.
    pub switching_law: SwitchingLaw,
    /// Largest change of the command per second, N·m/s, against the previous command (zero
    /// before the first); 0 = no limit. Applied after the torque limit.
    pub torque_slew_limit_nm_per_s: f64,
    /// Use the predictor state Ȳ of Theorem 1; false uses the raw delayed measurement.
    pub predictor: bool,
    /// Symmetric torque limit applied to every command, N·m.
    pub torque_limit_nm: f64,
    /// Control period, ns: sizes the predictor buffer.
    pub period_ns: TimeNs,
    /// Oldest measurement age the predictor buffer must cover, ns.
    pub max_measurement_age_ns: TimeNs,
}

/// Which built-in law runs (`controller.law`), as what it makes of the design's inputs and of
/// the law's options: the configuration applies these, so a scenario's design and options are
/// the effective ones.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ControlLaw {
    /// Theorem 1 as configured: optimal tracking plus ISMC on the predictor state.
    Paper,
    /// The textbook baseline the paper improves on: infinite-horizon LQR on (A, B) with the
    /// same Q and R, tracking X̄ on the raw delayed state. It is the paper's design at τ = 0
    /// (B0 = B, Q̃ = Q: eq. 15 is the CARE on (A, B), b_z the tracking feed-forward of eq. 16),
    /// without the predictor and without u1.
    Lqr,
    /// The cascaded PID of [`crate::pid`] (u0 = its torque, u1 = s = 0).
    Pid(PidGains),
}

impl ControlLaw {
    /// The design inputs this law runs on: τ = 0 for the baselines (no delay compensation).
    pub fn design_params(&self, params: DesignParams) -> DesignParams {
        match self {
            Self::Paper => params,
            Self::Lqr | Self::Pid(_) => DesignParams { delay_s: 0.0, ..params },
        }
    }

    /// The options this law runs with: no predictor and no switching for the baselines.
    pub fn options(&self, options: LawOptions) -> LawOptions {
        match self {
            Self::Paper => options,
            Self::Lqr | Self::Pid(_) => LawOptions {
                predictor: false,
                switching: false,
                ..options
            },
        }
    }

    /// The controller of this law for `design` (made from [`Self::design_params`]) and
    /// `options` (from [`Self::options`]), its target time 0 at `start_ns`.
    pub fn controller(&self, design: Design, options: LawOptions, start_ns: TimeNs) -> Controller {
        let controller = Controller::new(design, options, start_ns);
        match *self {
            Self::Pid(gains) => controller.with_pid(gains),
            Self::Paper | Self::Lqr => controller,
        }
    }
}

/// `controller.delay = "measured"`: the predictor bridges the delay estimated from when
/// commands really acted, and the design follows the estimate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MeasuredDelayOptions {
    /// Observations in the estimator's window (its median is the estimate).
    pub window: usize,
    /// A re-design is asked for when the estimate is farther than this from the delay of the
    /// design in use, s.
    pub redesign_tolerance_s: f64,
    /// The largest delay the predictor bridges, ns: the estimate is clamped to it and the
    /// predictor buffer is sized for it.
    pub max_delay_ns: TimeNs,
}

/// The measured-delay state of a controller.
#[derive(Clone, Debug)]
struct MeasuredDelay {
    options: MeasuredDelayOptions,
    estimator: DelayEstimator,
    /// The delay of the design last asked for and not installed yet, s.
    requested_s: Option<f64>,
    /// Designs installed since the start.
    installs: u64,
}

/// A measured state and when it was sampled.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Measurement {
    /// Sampling instant of the state.
    pub sampled_ns: TimeNs,
    /// X = [φ, φ̇, x, ẋ].
    pub state: StateVector,
}

/// How a step went.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StepStatus {
    /// Normal step.
    Ok,
    /// The step came before the motion start: zero torque, nothing integrated.
    BeforeStart,
    /// The measurement had a NaN or infinite entry: zero torque, nothing integrated.
    NonFiniteMeasurement,
    /// The measurement is older than the predictor buffer covers: the prediction is approximate.
    MeasurementTooOld,
}

/// What one step computed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ControlOutput {
    /// When this command was issued.
    pub issued_ns: TimeNs,
    /// When the design expects it to act (issued + assumed delay).
    pub acts_at_ns: TimeNs,
    /// Optimal tracking part, eq. (14), N·m.
    pub u0: f64,
    /// Switched part, eq. (19), N·m.
    pub u1: f64,
    /// The command sent: u0 + u1 clamped to the torque limit, N·m.
    pub torque_nm: f64,
    /// True when the limit clamped the command.
    pub saturated: bool,
    /// True when the slew limit held the command back.
    pub slew_limited: bool,
    /// The sliding functional s of eq. (17).
    pub s: f64,
    /// The tracking error Ȳ the law used (predicted, or raw when the predictor is off).
    pub error_used: StateVector,
    /// Prediction horizon, ns (0 with the predictor off).
    pub horizon_ns: TimeNs,
    /// How the step went.
    pub status: StepStatus,
}

/// Scalar e^(−rate·t)(c₀ + c₁t + c₂t²).
#[derive(Clone, Copy, Debug, PartialEq)]
struct ScalarExpPoly {
    rate: f64,
    coeffs: [f64; 3],
}

impl ScalarExpPoly {
    fn eval(&self, t_s: f64) -> f64 {
        self.eval_with_decay(t_s, (-self.rate * t_s).exp())
    }

    /// [`Self::eval`] with e^(−rate·t) given: signals of one rate at one instant share it.
    fn eval_with_decay(&self, t_s: f64, decay: f64) -> f64 {
        let [c0, c1, c2] = self.coeffs;
        (c0 + (c1 + c2 * t_s) * t_s) * decay
    }
}

/// The running part of eq. (17): Z*(0) and the integral of the nominal closed loop.
#[derive(Clone, Copy, Debug, PartialEq)]
struct SlidingState {
    z_star0: Vector4<f64>,
    integral: f64,
    last_t_s: f64,
    last_integrand: f64,
}

/// What the law evaluates per step from a design: eqs. (14) and (17) precomputed.
#[derive(Clone, Copy, Debug)]
struct DesignTerms {
    g: RowVector4<f64>,
    g_closed_loop: RowVector4<f64>,
    /// R⁻¹ B0ᵀ b_z(t).
    feedforward: ScalarExpPoly,
    /// G (−B0 R⁻¹ B0ᵀ b_z(t) + e^(−Aτ) σ(t + τ)): the exogenous part of eq. (17)'s integrand.
    exogenous: ScalarExpPoly,
}

impl DesignTerms {
    fn of(design: &Design) -> Self {
        let g = RowVector4::from(design.params.g);
        let r = design.params.r;
        let rate = design.bz.rate;
        let feedforward = ScalarExpPoly {
            rate,
            coeffs: design.bz.project(&(design.b0 / r)),
        };
        let sigma_part = design
            .sigma
            .shifted(design.params.delay_s)
            .mapped(&design.exp_neg_a_tau)
            .project(&g.transpose());
        let exogenous = ScalarExpPoly {
            rate,
            coeffs: std::array::from_fn(|i| sigma_part[i] - design.g_b0 * feedforward.coeffs[i]),
        };
        Self {
            g_closed_loop: g * design.closed_loop,
            g,
            feedforward,
            exogenous,
        }
    }
}

/// The robust delayed optimal controller of Theorem 1 with its predictor buffer.
#[derive(Clone, Debug)]
pub struct Controller {
    /// Boxed so a design re-solved elsewhere is swapped in by a pointer ([`Controller::install_design`]).
    design: Box<Design>,
    options: LawOptions,
    start_ns: TimeNs,
    /// The delay the predictor bridges: the design's, or the measured estimate.
    delay_ns: TimeNs,
    predictor: Predictor,
    terms: DesignTerms,
    /// X̄(t).
    target: ExpPoly,
    sliding: Option<SlidingState>,
    /// The last command issued (zero torque before the first), for the slew limit.
    last_issued: Option<IssuedCommand>,
    /// `controller.delay = "measured"`.
    measured: Option<MeasuredDelay>,
    /// `controller.law = "pid"`: the cascaded PID replaces eqs. (14)–(19).
    pid: Option<CascadedPid>,
}

impl Controller {
    /// A controller for `design`, whose target time 0 is `start_ns`.
    pub fn new(design: Design, options: LawOptions, start_ns: TimeNs) -> Self {
        let delay_ns = twip_shared_types::seconds_to_ns(design.params.delay_s);
        let predictor = Self::predictor_for(&design, &options, delay_ns, delay_ns);
        Self {
            terms: DesignTerms::of(&design),
            target: design.params.target.state(),
            design: Box::new(design),
            options,
            start_ns,
            delay_ns,
            predictor,
            sliding: None,
            last_issued: None,
            measured: None,
            pid: None,
        }
    }

    /// The same controller running the cascaded PID of [`crate::pid`] with `gains` instead of
    /// eqs. (14)–(19): the same start, checks, torque limit, slew limit and record of commands.
    /// Call before the first step.
    pub fn with_pid(mut self, gains: PidGains) -> Self {
        self.pid = Some(CascadedPid::new(gains, self.options.torque_limit_nm));
        self
    }

    /// The cascaded PID's state, with `controller.law = "pid"`.
    pub fn pid(&self) -> Option<&CascadedPid> {
        self.pid.as_ref()
    }

    /// A predictor buffer that covers horizons up to `largest_delay_ns` plus the oldest
    /// measurement age, recording commands with `delay_ns`.
    fn predictor_for(design: &Design, options: &LawOptions, delay_ns: TimeNs, largest_delay_ns: TimeNs) -> Predictor {
        let period = options.period_ns.max(1);
        let capacity = ((largest_delay_ns + options.max_measurement_age_ns) / period) as usize + 4;
        // Chunks of a quarter of the shortest horizon (τ): a prediction spans about six.
        let chunk_len = (delay_ns / period / 4) as usize;
        Predictor::new(design.linear.a, design.linear.b, delay_ns, capacity).with_chunk_len(chunk_len)
    }

    /// The same controller with `controller.delay = "measured"`: the predictor bridges the
    /// delay estimated from [`Controller::observe_acting`] (the design's until the first
    /// report), its buffer sized for `options.max_delay_ns`, and [`Controller::redesign_wanted`]
    /// asks for a design at the estimate when it leaves the tolerance. Call before the first step.
    pub fn with_measured_delay(mut self, options: MeasuredDelayOptions) -> Self {
        let largest = options.max_delay_ns.max(self.delay_ns);
        self.predictor = Self::predictor_for(&self.design, &self.options, self.delay_ns, largest);
        self.measured = Some(MeasuredDelay {
            options,
            estimator: DelayEstimator::new(options.window),
            requested_s: None,
            installs: 0,
        });
        self
    }

    /// The plant's report that the command stamped `issued_ns` started acting at `acting_ns`
    /// (the newest one, from a state sample). With a measured delay it updates the estimate and
    /// the delay bridged from the next command on; with the design's delay it does nothing.
    /// Never allocates.
    pub fn observe_acting(&mut self, issued_ns: TimeNs, acting_ns: TimeNs) {
        let Some(m) = self.measured.as_mut() else {
            return;
        };
        if m.estimator.observe(issued_ns, acting_ns)
            && let Some(estimate) = m.estimator.estimate_ns()
        {
            self.delay_ns = estimate.min(m.options.max_delay_ns);
            self.predictor.set_delay_ns(self.delay_ns);
        }
    }

    /// The delay of the design to solve next, s, once per departure of the estimate beyond
    /// `redesign_tolerance_s` from the design in use (and from the design last asked for).
    /// `None` with the design's delay, before the first report, and within the tolerance.
    pub fn redesign_wanted(&mut self) -> Option<f64> {
        let current_s = self.design.params.delay_s;
        let m = self.measured.as_mut()?;
        if m.estimator.is_empty() {
            return None;
        }
        let estimate_s = ns_to_seconds(self.delay_ns);
        let tolerance = m.options.redesign_tolerance_s;
        if (estimate_s - current_s).abs() <= tolerance
            || m.requested_s.is_some_and(|r| (estimate_s - r).abs() <= tolerance)
        {
            return None;
        }
        m.requested_s = Some(estimate_s);
        Some(estimate_s)
    }

    /// Swaps in `design` (the same model, weights and target, solved for another delay) and
    /// returns the one it replaces, so that whoever built it also frees it. Call between steps:
    /// the next step uses the new B0, P_z, b_z and switching gain, and the integral sliding
    /// manifold of eq. (17) restarts there (s = 0 at the swap, Z*(0) the first Z under the new
    /// design), as at the motion start. Never allocates.
    pub fn install_design(&mut self, design: Box<Design>) -> Box<Design> {
        self.terms = DesignTerms::of(&design);
        let old = std::mem::replace(&mut self.design, design);
        self.sliding = None;
        if let Some(m) = self.measured.as_mut() {
            m.installs += 1;
            if m.requested_s == Some(self.design.params.delay_s) {
                m.requested_s = None;
            }
        }
        old
    }

    /// A live change of the tunables (`twip-rig param set`): `design` solved off the control
    /// thread for the changed weights, gains or target, the changed `options` (switching, its
    /// law and boundary, the slew limit) and, for the PID, its `pid_gains`. Call between steps:
    /// the change acts from the next one. The predictor's buffer, the last command (for the slew
    /// limit) and the PID's integrals carry over; the sliding manifold of eq. (17) restarts there
    /// as in [`Controller::install_design`]. Returns the replaced design, for its builder to
    /// free. Never allocates.
    pub fn retune(&mut self, design: Box<Design>, options: LawOptions, pid_gains: Option<PidGains>) -> Box<Design> {
        self.retune_law(options, pid_gains);
        self.target = design.params.target.state();
        let old = std::mem::replace(&mut self.design, design);
        self.terms = DesignTerms::of(&self.design);
        self.sliding = None;
        old
    }

    /// A live change of the law's options (switching, its law and boundary, the slew limit) and,
    /// for the PID, its gains, on the design in use. Call between steps. Never allocates.
    pub fn retune_law(&mut self, options: LawOptions, pid_gains: Option<PidGains>) {
        self.options = LawOptions {
            // Not live: the buffer and the clamp were sized for these.
            period_ns: self.options.period_ns,
            torque_limit_nm: self.options.torque_limit_nm,
            predictor: self.options.predictor,
            max_measurement_age_ns: self.options.max_measurement_age_ns,
            ..options
        };
        if let (Some(pid), Some(gains)) = (self.pid.as_mut(), pid_gains) {
            pid.set_gains(gains);
        }
    }

    /// The delay the predictor bridges now, ns: the design's, or the measured estimate.
    pub fn delay_ns(&self) -> TimeNs {
        self.delay_ns
    }

    /// The measured delay's estimate, ns (`None` with the design's delay or before a report).
    pub fn delay_estimate_ns(&self) -> Option<TimeNs> {
        self.measured.as_ref().and_then(|m| m.estimator.estimate_ns())
    }

    /// Designs swapped in by [`Controller::install_design`] so far.
    pub fn designs_installed(&self) -> u64 {
        self.measured.as_ref().map_or(0, |m| m.installs)
    }

    /// The measured-delay options, when the delay is measured.
    pub fn measured_delay(&self) -> Option<&MeasuredDelayOptions> {
        self.measured.as_ref().map(|m| &m.options)
    }

    /// The design this controller runs.
    pub fn design(&self) -> &Design {
        &self.design
    }

    /// The options this controller runs with.
    pub fn options(&self) -> &LawOptions {
        &self.options
    }

    /// One control step at `now_ns` from the newest `measurement` (eq. 20).
    ///
    /// The command acts at `now_ns + τ` (design delay); the predictor bridges the measurement's
    /// age plus τ. The command is recorded in the predictor buffer before it is returned.
    pub fn step(&mut self, measurement: &Measurement, now_ns: TimeNs) -> ControlOutput {
        let acts_at_ns = now_ns.saturating_add(self.delay_ns);
        let mut out = ControlOutput {
            issued_ns: now_ns,
            acts_at_ns,
            u0: 0.0,
            u1: 0.0,
            torque_nm: 0.0,
            saturated: false,
            slew_limited: false,
            s: 0.0,
            error_used: [0.0; 4],
            horizon_ns: 0,
            status: StepStatus::Ok,
        };
        if now_ns < self.start_ns {
            out.status = StepStatus::BeforeStart;
            return self.issue(out);
        }
        if !measurement.state.iter().all(|v| v.is_finite()) {
            out.status = StepStatus::NonFiniteMeasurement;
            return self.issue(out);
        }
        let measured = Vector4::from(measurement.state);
        if self.pid.is_some() {
            let sampled_s = self.target_time_s(measurement.sampled_ns);
            let target = self.target.eval(sampled_s);
            let [phi, _, x, _] = measurement.state;
            if let Some(pid) = self.pid.as_mut() {
                out.u0 = pid.step(phi, x, target[2], sampled_s).torque_nm;
            }
            out.error_used = (measured - target).into();
            return self.command(out, now_ns);
        }
        let t_s = self.target_time_s(now_ns);
        let error = if self.options.predictor {
            let prediction = self.predictor.predict(&measured, measurement.sampled_ns, acts_at_ns);
            out.horizon_ns = prediction.horizon_ns;
            if !prediction.history_covered {
                out.status = StepStatus::MeasurementTooOld;
            }
            prediction.state - self.target.eval(self.target_time_s(acts_at_ns))
        } else {
            measured - self.target.eval(self.target_time_s(measurement.sampled_ns))
        };
        out.error_used = error.into();

        // Z(t) = e^(−Aτ) Ȳ(t + τ) (eq. 11); u0 of eq. (14). The feed-forward and the exogenous
        // part of eq. (17) share b_z's rate, so one exponential serves both.
        let z = self.design.exp_neg_a_tau * error;
        let (feedforward, exogenous) = (self.terms.feedforward, self.terms.exogenous);
        let decay = (-feedforward.rate * t_s).exp();
        out.u0 = -(self.design.gain * z)[0] - feedforward.eval_with_decay(t_s, decay);

        // s of eq. (17), its integral by the trapezoidal rule; Z*(0) is the first Z (s starts at 0).
        let exogenous_now = if exogenous.rate == feedforward.rate {
            exogenous.eval_with_decay(t_s, decay)
        } else {
            exogenous.eval(t_s)
        };
        let integrand = (self.terms.g_closed_loop * z)[0] + exogenous_now;
        let sliding = match self.sliding {
            None => SlidingState {
                z_star0: z,
                integral: 0.0,
                last_t_s: t_s,
                last_integrand: integrand,
            },
            Some(prev) => SlidingState {
                integral: prev.integral + 0.5 * (t_s - prev.last_t_s) * (prev.last_integrand + integrand),
                last_t_s: t_s,
                last_integrand: integrand,
                ..prev
            },
        };
        self.sliding = Some(sliding);
        out.s = (self.terms.g * (z - sliding.z_star0))[0] - sliding.integral;

        // u1 of eq. (19), or its boundary layer.
        if self.options.switching {
            out.u1 = -self.design.switching_gain * self.options.switching_law.factor(out.s);
        }
        self.command(out, now_ns)
    }

    /// The command of `out`'s u0 + u1: clamped to the torque limit, slew-limited, issued.
    fn command(&mut self, mut out: ControlOutput, now_ns: TimeNs) -> ControlOutput {
        let total = out.u0 + out.u1;
        let limit = self.options.torque_limit_nm;
        let clamped = total.clamp(-limit, limit);
        out.saturated = clamped != total;
        out.torque_nm = self.slew_limited(clamped, now_ns);
        out.slew_limited = out.torque_nm != clamped;
        self.issue(out)
    }

    /// `torque` moved at most `torque_slew_limit_nm_per_s` × elapsed from the previous command
    /// (one control period before the first, whose predecessor is zero).
    fn slew_limited(&self, torque: f64, now_ns: TimeNs) -> f64 {
        let rate = self.options.torque_slew_limit_nm_per_s;
        if rate <= 0.0 {
            return torque;
        }
        let (previous, elapsed_ns) = match self.last_issued {
            Some(c) => (c.torque_nm, now_ns.saturating_sub(c.issued_ns)),
            None => (0.0, self.options.period_ns),
        };
        let step = rate * ns_to_seconds(elapsed_ns);
        torque.clamp(previous - step, previous + step)
    }

    /// The predictor buffer (it records commands only while the predictor is on).
    pub fn predictor(&self) -> &Predictor {
        &self.predictor
    }

    fn issue(&mut self, out: ControlOutput) -> ControlOutput {
        self.last_issued = Some(IssuedCommand {
            issued_ns: out.issued_ns,
            torque_nm: out.torque_nm,
        });
        if self.options.predictor {
            self.predictor.record(IssuedCommand {
                issued_ns: out.issued_ns,
                torque_nm: out.torque_nm,
            });
        }
        out
    }

    /// Seconds since the motion start (negative before it).
    fn target_time_s(&self, t_ns: TimeNs) -> f64 {
        if t_ns >= self.start_ns {
            ns_to_seconds(t_ns - self.start_ns)
        } else {
            -ns_to_seconds(self.start_ns - t_ns)
        }
    }
}

/// sgn with sgn(0) = 0, as in eq. (19).
fn signum_or_zero(s: f64) -> f64 {
    if s > 0.0 {
        1.0
    } else if s < 0.0 {
        -1.0
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::design::DesignParams;

    fn options() -> LawOptions {
        LawOptions {
            switching: true,
            switching_law: SwitchingLaw::Sign,
            torque_slew_limit_nm_per_s: 0.0,
            predictor: true,
            torque_limit_nm: 1000.0,
            period_ns: 1_000_000,
            max_measurement_age_ns: 5_000_000,
        }
    }

    fn controller(options: LawOptions) -> Controller {
        match Design::new(DesignParams::paper()) {
            Ok(d) => Controller::new(d, options, 0),
            Err(e) => panic!("{e}"),
        }
    }

    #[test]
    fn first_step_from_rest_is_the_feedforward_and_starts_on_the_manifold() {
        let mut c = controller(options());
        let out = c.step(
            &Measurement {
                sampled_ns: 0,
                state: [0.0; 4],
            },
            0,
        );
        assert_eq!(out.s, 0.0);
        assert_eq!(out.u1, 0.0);
        // From rest with no commands, Ȳ(τ) = −X̄(τ): u0 = K e^(−Aτ) X̄(τ) − R⁻¹ B0ᵀ b_z(0).
        let d = c.design().clone();
        let xbar = d.params.target.state().eval(0.01);
        let expected = (d.gain * d.exp_neg_a_tau * xbar)[0] - d.b0.dot(&d.bz.eval(0.0));
        assert!((out.u0 - expected).abs() < 1e-9 * expected.abs().max(1.0));
        assert_eq!(out.horizon_ns, 10_000_000);
    }

    #[test]
    fn non_finite_measurement_gives_zero_torque() {
        let mut c = controller(options());
        let out = c.step(
            &Measurement {
                sampled_ns: 0,
                state: [f64::NAN, 0.0, 0.0, 0.0],
            },
            0,
        );
        assert_eq!(out.torque_nm, 0.0);
        assert_eq!(out.status, StepStatus::NonFiniteMeasurement);
    }

    #[test]
    fn torque_is_clamped_to_the_limit() {
        let mut c = controller(LawOptions {
            torque_limit_nm: 0.5,
            ..options()
        });
        let out = c.step(
            &Measurement {
                sampled_ns: 0,
                state: [0.2, 0.0, 0.0, 0.0],
            },
            0,
        );
        assert_eq!(out.torque_nm.abs(), 0.5);
        assert!(out.saturated);
    }

    #[test]
    fn switching_off_gives_pure_optimal_tracking() {
        let mut on = controller(options());
        let mut off = controller(LawOptions {
            switching: false,
            ..options()
        });
        let m = Measurement {
            sampled_ns: 0,
            state: [0.0; 4],
        };
        let _ = (on.step(&m, 0), off.step(&m, 0));
        let m = Measurement {
            sampled_ns: 1_000_000,
            state: [0.01, 0.0, 0.0, 0.0],
        };
        let (a, b) = (on.step(&m, 1_000_000), off.step(&m, 1_000_000));
        assert_eq!(b.u1, 0.0);
        assert_ne!(a.u1, 0.0);
        assert_eq!(a.u0, b.u0);
        assert_eq!(a.s, b.s);
    }

    #[test]
    fn predictor_off_uses_the_raw_measurement() {
        let mut c = controller(LawOptions {
            predictor: false,
            ..options()
        });
        let out = c.step(
            &Measurement {
                sampled_ns: 0,
                state: [0.1, 0.0, 0.0, 0.0],
            },
            0,
        );
        // Y = X − X̄(0) with X̄(0) = [0, 0, 0, a] (dx̄/dt = a at t = 0).
        assert_eq!(out.error_used, [0.1, 0.0, 0.0, -20.0]);
        assert_eq!(out.horizon_ns, 0);
    }

    #[test]
    fn steps_before_start_issue_zero() {
        let d = match Design::new(DesignParams::paper()) {
            Ok(d) => d,
            Err(e) => panic!("{e}"),
        };
        let mut c = Controller::new(d, options(), 5_000_000);
        let out = c.step(
            &Measurement {
                sampled_ns: 0,
                state: [0.0; 4],
            },
            1_000_000,
        );
        assert_eq!(out.status, StepStatus::BeforeStart);
        assert_eq!(out.torque_nm, 0.0);
    }

    /// Runs `steps` 1 ms steps from a tilted rest, each on the measurement φ = 0.05 cos(k/7);
    /// returns the outputs.
    fn run(options: LawOptions, steps: u64) -> Vec<ControlOutput> {
        let mut c = controller(options);
        (0..steps)
            .map(|k| {
                let state = [0.05 * (k as f64 / 7.0).cos(), 0.01, 0.0, 0.0];
                c.step(
                    &Measurement {
                        sampled_ns: k * 1_000_000,
                        state,
                    },
                    k * 1_000_000,
                )
            })
            .collect()
    }

    #[test]
    fn saturation_approaches_the_sign_law_as_the_width_shrinks() {
        let sign = run(options(), 200);
        let rho = controller(options()).design().switching_gain;
        let mut gaps = Vec::new();
        for width in [1e-2, 1e-4, 1e-9] {
            let law = SwitchingLaw::Saturation { width };
            let smooth = run(
                LawOptions {
                    switching_law: law,
                    ..options()
                },
                200,
            );
            // u1 is −ρ sat(s/width) of the step's own s.
            for out in &smooth {
                assert!((out.u1 + rho * (out.s / width).clamp(-1.0, 1.0)).abs() <= 1e-12 * rho);
            }
            let gap = sign
                .iter()
                .zip(&smooth)
                .map(|(a, b)| (a.torque_nm - b.torque_nm).abs())
                .fold(0.0, f64::max);
            gaps.push(gap);
        }
        // A wide layer changes the torques; one far below every |s| of the run gives the sign
        // law's torques.
        assert!(gaps[0] > 0.1 * rho, "gaps {gaps:?}");
        assert!(gaps[2] < 1e-9 * rho, "gaps {gaps:?}");
        assert!(sign.iter().any(|o| o.u1 != 0.0));
    }

    #[test]
    fn slew_limit_bounds_the_change_per_period() {
        let rate = 2_000.0; // N·m/s: 2 N·m per 1 ms period
        let limited = run(
            LawOptions {
                torque_slew_limit_nm_per_s: rate,
                ..options()
            },
            300,
        );
        let mut previous = 0.0;
        for out in &limited {
            assert!(
                (out.torque_nm - previous).abs() <= 2.0 + 1e-12,
                "{} → {}",
                previous,
                out.torque_nm
            );
            previous = out.torque_nm;
        }
        assert!(limited.iter().any(|o| o.slew_limited));
        // The unlimited law jumps by far more than that (the paper's ±ρ switching).
        let free = run(options(), 300);
        let largest = free
            .windows(2)
            .map(|w| (w[1].torque_nm - w[0].torque_nm).abs())
            .fold(0.0, f64::max);
        assert!(largest > 4.0, "largest change {largest}");
        assert!(free.iter().all(|o| !o.slew_limited));
    }
}
