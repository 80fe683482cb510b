//! The lockstep simulation: controller and plant cores stepped in turn on one simulated clock.
//!
//! Each control period the plant's state is measured, [`Controller::step`] computes the
//! command, the plant queues it in its delay line and integrates for one period. The same
//! step functions run in the real-time processes; here nothing waits, so a run is fast and
//! bit-for-bit repeatable.

use serde::Serialize;
use twip_config::Scenario;
use twip_config::faults::SensorFaults;
use twip_controller::exp_poly::GridSampler;
use twip_controller::{ControlOutput, Controller, Design, DesignError, DesignParams, Measurement, StepStatus};
use twip_plant::Plant;
use twip_shared_types::{TimeNs, ns_to_seconds};

/// Solves and installs the design `controller` asks for, if it asks (`controller.delay =
/// "measured"`: the core estimates the delay from the plant's reports and asks for a design at
/// the estimate beyond `controller.redesign_tolerance_s`). Lockstep solves it at once, at the
/// cycle boundary after the step that asked, so a run repeats bit for bit; the real-time
/// controller solves it on a worker thread instead ([`twip_controller_service::redesign`]). A delay without a design keeps the design in use; the controller does not
/// ask again until its estimate moves on by the tolerance.
pub fn redesign_in_lockstep(controller: &mut Controller, base: &DesignParams) {
    if let Some(delay_s) = controller.redesign_wanted()
        && let Ok(design) = Design::new(DesignParams { delay_s, ..*base })
    {
        drop(controller.install_design(Box::new(design)));
    }
}

/// What the lockstep simulation steps: the rig's own [`Controller`], or a controller of the
/// user's in another process behind a transport (`controller.law = "external"`, stepped by the
/// `twip-rig sim` shell). One trait, so both run the same loop, plant, faults and metrics.
pub trait LockstepLaw {
    /// The command at `now_ns` from the newest `measurement` (the rig's [`Controller::step`]).
    fn step(&mut self, measurement: &Measurement, now_ns: TimeNs) -> ControlOutput;
    /// The plant's report that the command stamped `issued_ns` started acting at `acting_ns`.
    fn observe_acting(&mut self, issued_ns: TimeNs, acting_ns: TimeNs);
    /// Between two steps: a design the law asks for, solved at once (see
    /// [`redesign_in_lockstep`]).
    fn at_cycle_boundary(&mut self, base: &DesignParams);
    /// The law can go on no longer (an external controller went silent): the run ends here.
    fn halted(&self) -> bool {
        false
    }
}

impl LockstepLaw for Controller {
    fn step(&mut self, measurement: &Measurement, now_ns: TimeNs) -> ControlOutput {
        Controller::step(self, measurement, now_ns)
    }

    fn observe_acting(&mut self, issued_ns: TimeNs, acting_ns: TimeNs) {
        Controller::observe_acting(self, issued_ns, acting_ns);
    }

    fn at_cycle_boundary(&mut self, base: &DesignParams) {
        redesign_in_lockstep(self, base);
    }
}

/// One control step's record.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SimRow {
    /// Time since the motion start, s.
    pub t_s: f64,
    /// X = [φ, φ̇, x, ẋ] measured at this step.
    pub state: [f64; 4],
    /// The target position x̄(t), m.
    pub x_target_m: f64,
    /// u0 of eq. (14), N·m.
    pub u0: f64,
    /// u1 of eq. (19), N·m.
    pub u1: f64,
    /// The command sent, N·m.
    pub u: f64,
    /// The sliding functional s of eq. (17).
    pub s: f64,
    /// J(t) of eq. (21) so far.
    pub cost_j: f64,
}

/// Column names of [`SimRow`] in CSV order.
pub const CSV_COLUMNS: [&str; 11] = [
    "t_s",
    "phi_rad",
    "phi_dot_rad_s",
    "x_m",
    "x_dot_m_s",
    "x_target_m",
    "u0_nm",
    "u1_nm",
    "u_nm",
    "s",
    "cost_j",
];

impl SimRow {
    /// The row as CSV values, in [`CSV_COLUMNS`] order.
    pub fn values(&self) -> [f64; 11] {
        let [phi, phi_dot, x, x_dot] = self.state;
        [
            self.t_s,
            phi,
            phi_dot,
            x,
            x_dot,
            self.x_target_m,
            self.u0,
            self.u1,
            self.u,
            self.s,
            self.cost_j,
        ]
    }
}

/// What a run achieved, as `sim --json` prints it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SimSummary {
    /// max |φ| over the run, rad.
    pub phi_max_rad: f64,
    /// max x over the run: the distance travelled forward, m.
    pub x_peak_m: f64,
    /// When x peaked, s.
    pub t_x_peak_s: f64,
    /// x at the end, m.
    pub x_final_m: f64,
    /// J at the end (eq. 21).
    pub cost_j: f64,
    /// True when |φ| crossed the fall angle.
    pub fell: bool,
    /// When it fell, s.
    pub fell_at_s: Option<f64>,
    /// Simulated time, s.
    pub duration_s: f64,
    /// Control steps taken.
    pub steps: u64,
    /// Plant integrator steps taken.
    pub plant_steps: u64,
    /// Control steps whose command hit the torque limit.
    pub saturated_steps: u64,
    /// max |u| commanded, N·m.
    pub u_max_abs_nm: f64,
    /// Chattering of φ̇: RMS of φ̇ minus its centred ±25 ms moving average, rad/s.
    pub chatter_phi_dot_rad_s: f64,
    /// Chattering of ẋ, the same high-pass RMS, m/s.
    pub chatter_x_dot_m_s: f64,
    /// Steps whose measurement was rejected as non-finite.
    pub rejected_measurements: u64,
}

/// A finished lockstep run.
#[derive(Clone, Debug)]
pub struct SimRun {
    /// The design the controller ran.
    pub design: Design,
    /// One row per control step, and one at the end.
    pub rows: Vec<SimRow>,
    /// The summary.
    pub summary: SimSummary,
}

/// Runs `scenario` in lockstep from t = 0 to its duration or a fall, keeping every row.
pub fn run(scenario: &Scenario) -> Result<SimRun, DesignError> {
    let design = Design::new(scenario.design)?;
    let mut rows = Vec::with_capacity((scenario.duration_ns / scenario.period_ns) as usize + 1);
    let mut controller = scenario.controller(design.clone(), 0);
    let summary = lockstep(scenario, &mut controller, |row, _| rows.push(*row));
    Ok(SimRun { design, rows, summary })
}

/// Runs `scenario` in lockstep like [`run`] with `law` computing the commands (an external
/// controller), keeping every row; the run ends early when the law halts.
pub fn run_with<L: LockstepLaw>(scenario: &Scenario, law: &mut L) -> Result<SimRun, DesignError> {
    let design = Design::new(scenario.design)?;
    let mut rows = Vec::with_capacity((scenario.duration_ns / scenario.period_ns) as usize + 1);
    let summary = lockstep(scenario, law, |row, _| rows.push(*row));
    Ok(SimRun { design, rows, summary })
}

/// Runs `scenario` like [`run_metrics`], showing `observe` every row with the controller that
/// computed it (its measured delay, the design in use).
pub fn run_observed(scenario: &Scenario, observe: impl FnMut(&SimRow, &Controller)) -> Result<SimSummary, DesignError> {
    let design = Design::new(scenario.design)?;
    Ok(lockstep(scenario, &mut scenario.controller(design, 0), observe))
}

/// [`run`] by the plain computation: the plant by [`Plant::advance_plain`] (library sin and cos
/// at every RK4 stage) and X̄ of the cost by [`ExpPoly::eval`](twip_controller::exp_poly::ExpPoly::eval)
/// at every plant step. The reference [`run`] is tested against (to 1e-12 relative: the fast
/// path rounds differently, never more than a few ulp per step) and the bench's baseline.
pub fn run_plain(scenario: &Scenario) -> Result<SimRun, DesignError> {
    let design = Design::new(scenario.design)?;
    let mut rows = Vec::with_capacity((scenario.duration_ns / scenario.period_ns) as usize + 1);
    let mut controller = scenario.controller(design.clone(), 0);
    let summary = lockstep_by(scenario, &mut controller, |row, _| rows.push(*row), Computation::Plain);
    Ok(SimRun { design, rows, summary })
}

/// How [`lockstep_by`] computes the plant and the cost: the fast path or the plain reference.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Computation {
    Fast,
    Plain,
}

/// Runs `scenario` in lockstep like [`run`] and returns only its summary: nothing is written
/// and nothing allocated per step (the metrics are accumulated as the run goes), so a sweep can
/// run many points. The summary is the one [`run`] reports, bit for bit.
pub fn run_metrics(scenario: &Scenario) -> Result<SimSummary, DesignError> {
    let design = Design::new(scenario.design)?;
    Ok(lockstep(scenario, &mut scenario.controller(design, 0), |_, _| {}))
}

/// The lockstep loop: one [`SimRow`] per control step and one at the end go to `on_row` and
/// into the summary.
fn lockstep<L: LockstepLaw>(scenario: &Scenario, law: &mut L, on_row: impl FnMut(&SimRow, &L)) -> SimSummary {
    lockstep_by(scenario, law, on_row, Computation::Fast)
}

/// [`lockstep`] by `computation`.
fn lockstep_by<L: LockstepLaw>(
    scenario: &Scenario,
    controller: &mut L,
    mut on_row: impl FnMut(&SimRow, &L),
    computation: Computation,
) -> SimSummary {
    let plain = computation == Computation::Plain;
    let mut plant = Plant::new(scenario.plant, 0);
    let target = scenario.design.target;
    let target_state = target.state();
    let q = scenario.design.q_diag;
    let r = scenario.design.r;
    // X̄ on the plant's step grid, one exp per block of steps (GridSampler).
    let mut target_samples = GridSampler::new(target_state, scenario.plant.step_ns);
    let mut weighted_error = |x: &[f64; 4], t_ns: TimeNs| {
        let xbar = if plain {
            target_state.eval(ns_to_seconds(t_ns))
        } else {
            target_samples.at(t_ns)
        };
        (0..4).map(|i| q[i] * (x[i] - xbar[i]).powi(2)).sum::<f64>()
    };

    let period_ns = scenario.period_ns;
    let steps_per_period = period_ns / scenario.plant.step_ns;
    let h = ns_to_seconds(scenario.plant.step_ns);
    let control_steps = scenario.duration_ns / period_ns;
    let chatter_half_window = (CHATTER_HALF_WINDOW_NS / period_ns).max(1) as usize;
    let mut metrics = Metrics::new(chatter_half_window);
    let mut cost = 0.0;
    let mut saturated_steps = 0;
    let mut rejected = 0;
    let mut plant_steps = 0;
    let mut last_weighted = weighted_error(&plant.state(), 0);
    let mut last = None;
    // The fault schedule, where it applies in lockstep: sensor faults on the measurement,
    // dropped and delayed commands, controller stalls, non-finite torques (kills do not apply).
    let faults = &scenario.faults;
    let mut sensor_faults = SensorFaults::new();
    let mut measurement = Measurement {
        sampled_ns: 0,
        state: plant.state(),
    };
    let mut last_queued_ns = 0;

    for k in 0..control_steps {
        let now = k * period_ns;
        let state = plant.state();
        let out = if faults.faults.is_empty() {
            let out = controller.step(&Measurement { sampled_ns: now, state }, now);
            plant.command(out.issued_ns, out.torque_nm);
            out
        } else {
            if let Some(sensed) = sensor_faults.apply(faults, now, state) {
                measurement = Measurement {
                    sampled_ns: now,
                    state: sensed,
                };
            }
            let (stalled, nan_torque) = twip_config::faults::controller_faults(faults, now);
            match (stalled, last) {
                (Some(_), Some(previous)) => previous, // no compute, nothing sent
                _ => {
                    let out = controller.step(&measurement, now);
                    let torque = if nan_torque { f64::NAN } else { out.torque_nm };
                    if let Some(stamp) = twip_config::faults::command_stamp(faults, now, out.issued_ns, last_queued_ns)
                        && plant.command(stamp, torque)
                    {
                        last_queued_ns = stamp;
                    }
                    out
                }
            }
        };
        saturated_steps += u64::from(out.saturated);
        rejected += u64::from(out.status == StepStatus::NonFiniteMeasurement);
        let row = SimRow {
            t_s: ns_to_seconds(now),
            state,
            x_target_m: target.position_m(ns_to_seconds(now)),
            u0: out.u0,
            u1: out.u1,
            u: out.torque_nm,
            s: out.s,
            cost_j: cost,
        };
        metrics.add(&row);
        on_row(&row, controller);
        last = Some(out);
        // J of eq. (21): trapezoid on YᵀQY, exact on R u(t − τ)² (held over the step).
        let mut add_cost = |state: &[f64; 4], t_ns: TimeNs, motor_torque_nm: f64| {
            let weighted = weighted_error(state, t_ns);
            cost += 0.5 * h * (0.5 * (last_weighted + weighted) + r * motor_torque_nm.powi(2));
            last_weighted = weighted;
        };
        if plain {
            for _ in 0..steps_per_period {
                let report = plant.advance_plain();
                add_cost(&plant.state(), plant.time_ns(), report.motor_torque_nm);
            }
        } else {
            plant.advance_steps(steps_per_period, add_cost);
        }
        plant_steps += steps_per_period;
        // Every command that started acting, as the state samples report them, for the next
        // step (a measured delay learns from them; the design's ignores them).
        while let Some((issued, since)) = plant.pop_started() {
            controller.observe_acting(issued, since);
        }
        if plant.fall().is_some() || controller.halted() {
            break;
        }
        // At the cycle boundary: a design the measured delay asks for, solved at once.
        controller.at_cycle_boundary(&scenario.design);
    }
    let end = plant.time_ns();
    let final_out = last.map(|o| (o.u0, o.u1, o.torque_nm, o.s)).unwrap_or_default();
    let row = SimRow {
        t_s: ns_to_seconds(end),
        state: plant.state(),
        x_target_m: target.position_m(ns_to_seconds(end)),
        u0: final_out.0,
        u1: final_out.1,
        u: final_out.2,
        s: final_out.3,
        cost_j: cost,
    };
    metrics.add(&row);
    on_row(&row, controller);
    metrics.summary(&plant, plant_steps, saturated_steps, rejected)
}

/// Half-width of the moving average the chattering indices subtract: ±25 ms, so motion slower
/// than about 20 Hz (the whole back-and-forth manoeuvre) does not count as chattering.
pub const CHATTER_HALF_WINDOW_NS: TimeNs = 25_000_000;

/// The summary's row statistics, accumulated one row at a time (no row is kept).
struct Metrics {
    rows: u64,
    phi_max_rad: f64,
    x_peak: (f64, f64),
    u_max_abs_nm: f64,
    last: Option<SimRow>,
    chatter_phi_dot: Chatter,
    chatter_x_dot: Chatter,
}

impl Metrics {
    fn new(half_window: usize) -> Self {
        Self {
            rows: 0,
            phi_max_rad: 0.0,
            x_peak: (0.0, f64::NEG_INFINITY),
            u_max_abs_nm: 0.0,
            last: None,
            chatter_phi_dot: Chatter::new(half_window),
            chatter_x_dot: Chatter::new(half_window),
        }
    }

    fn add(&mut self, row: &SimRow) {
        self.rows += 1;
        self.phi_max_rad = self.phi_max_rad.max(row.state[0].abs());
        if row.state[2] > self.x_peak.1 {
            self.x_peak = (row.t_s, row.state[2]);
        }
        self.u_max_abs_nm = self.u_max_abs_nm.max(row.u.abs());
        self.last = Some(*row);
        self.chatter_phi_dot.push(row.state[1]);
        self.chatter_x_dot.push(row.state[3]);
    }

    fn summary(&self, plant: &Plant, plant_steps: u64, saturated_steps: u64, rejected: u64) -> SimSummary {
        let last = self.last;
        SimSummary {
            phi_max_rad: self.phi_max_rad,
            x_peak_m: self.x_peak.1,
            t_x_peak_s: self.x_peak.0,
            x_final_m: last.map_or(0.0, |r| r.state[2]),
            cost_j: last.map_or(0.0, |r| r.cost_j),
            fell: plant.fall().is_some(),
            fell_at_s: plant.fall().map(|f| ns_to_seconds(f.at_ns)),
            duration_s: last.map_or(0.0, |r| r.t_s),
            steps: self.rows.saturating_sub(1),
            plant_steps,
            saturated_steps,
            u_max_abs_nm: self.u_max_abs_nm,
            chatter_phi_dot_rad_s: self.chatter_phi_dot.index(),
            chatter_x_dot_m_s: self.chatter_x_dot.index(),
            rejected_measurements: rejected,
        }
    }
}

/// [`chatter_index`] computed as the samples arrive, in its exact order of operations: the
/// running prefix sums and the newest samples live in two rings sized by the window, allocated
/// once per run.
#[derive(Clone, Debug)]
pub(crate) struct Chatter {
    half_window: usize,
    /// The prefix sums v[0] + … + v[i − 1] of the last width + 1 indices i.
    prefix: Vec<f64>,
    /// The last width samples.
    values: Vec<f64>,
    /// Where prefix[n] (n = samples so far) and v[n] go in their rings.
    prefix_head: usize,
    value_head: usize,
    pushed: usize,
    sum: f64,
}

impl Chatter {
    pub(crate) fn new(half_window: usize) -> Self {
        let width = 2 * half_window + 1;
        Self {
            half_window,
            prefix: vec![0.0; width + 1],
            values: vec![0.0; width],
            prefix_head: 0,
            value_head: 0,
            pushed: 0,
            sum: 0.0,
        }
    }

    pub(crate) fn push(&mut self, v: f64) {
        let width = self.values.len();
        let wrap = |i: usize, len: usize| if i >= len { i - len } else { i };
        let next = wrap(self.prefix_head + 1, width + 1);
        self.prefix[next] = self.prefix[self.prefix_head] + v;
        self.values[self.value_head] = v;
        self.pushed += 1;
        if self.pushed >= width {
            // Centre k = n − h of the newest n: its window v[k − h ..= k + h] = v[n + 1 − width ..= n]
            // sums to prefix[n + 1] − prefix[n + 1 − width], the ring slot after `next`.
            let oldest = wrap(next + 1, width + 1);
            let mean = (self.prefix[next] - self.prefix[oldest]) / width as f64;
            let centre = wrap(self.value_head + width - self.half_window, width);
            self.sum += (self.values[centre] - mean).powi(2);
        }
        self.prefix_head = next;
        self.value_head = wrap(self.value_head + 1, width);
    }

    pub(crate) fn index(&self) -> f64 {
        let width = self.values.len();
        if self.pushed < width {
            return 0.0;
        }
        (self.sum / (self.pushed + 1 - width) as f64).sqrt()
    }
}

/// RMS of v minus its centred moving average over ±`half_window` samples: the fast part of a
/// signal, where sliding-mode chattering lives; smooth motion contributes almost nothing.
pub fn chatter_index(v: &[f64], half_window: usize) -> f64 {
    let width = 2 * half_window + 1;
    if v.len() < width {
        return 0.0;
    }
    let mut prefix = Vec::with_capacity(v.len() + 1);
    prefix.push(0.0);
    for x in v {
        prefix.push(prefix[prefix.len() - 1] + x);
    }
    let centres = half_window..v.len() - half_window;
    let count = centres.len() as f64;
    let sum: f64 = centres
        .map(|k| {
            let mean = (prefix[k + half_window + 1] - prefix[k - half_window]) / width as f64;
            (v[k] - mean).powi(2)
        })
        .sum();
    (sum / count).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chatter_index_sees_alternation_not_smooth_motion() {
        // 1 kHz samples of a 0.2 Hz motion vs a ±1 square wave at 100 Hz on top of it.
        let slow: Vec<f64> = (0..5000)
            .map(|k| (k as f64 * 1e-3 * 0.4 * std::f64::consts::PI).sin())
            .collect();
        let square: Vec<f64> = slow
            .iter()
            .enumerate()
            .map(|(k, s)| s + if (k / 5) % 2 == 0 { 1.0 } else { -1.0 })
            .collect();
        let smooth = chatter_index(&slow, 25);
        let chattering = chatter_index(&square, 25);
        assert!(smooth < 1e-3, "{smooth}");
        assert!((chattering - 1.0).abs() < 0.05, "{chattering}");
    }

    #[test]
    fn streaming_chatter_equals_the_batch_index_bit_for_bit() {
        // A deterministic irregular signal; lengths below, at and past the window.
        let signal: Vec<f64> = (0..400u32)
            .map(|k| (f64::from(k) * 0.37).sin() * 3.0 + f64::from(k % 7) * 0.01 - 1e-3 * f64::from(k))
            .collect();
        for half in [1, 3, 25] {
            for len in [0, 1, 2 * half, 2 * half + 1, 2 * half + 2, 101, 400] {
                let mut online = Chatter::new(half);
                for &v in &signal[..len] {
                    online.push(v);
                }
                let batch = chatter_index(&signal[..len], half);
                assert_eq!(online.index().to_bits(), batch.to_bits(), "half {half}, len {len}");
            }
        }
    }

    #[test]
    fn the_fault_schedule_applies_in_lockstep_and_repeats_exactly() {
        let with = |faults: &str| {
            let text = format!("[rig]\nduration_s = 3.0\n{faults}");
            let scenario =
                Scenario::from_toml(&text, std::path::Path::new("t.toml"), &[]).unwrap_or_else(|e| panic!("{e}"));
            run_metrics(&scenario).unwrap_or_else(|e| panic!("{e}"))
        };
        let nominal = with("");
        let noise =
            "[[faults]]\nkind = \"sensor_noise\"\nat_s = 0.5\nfor_s = 1.0\nstd = [0.01, 0.1, 0.01, 0.1]\nseed = 9\n";
        let (a, b) = (with(noise), with(noise));
        assert_eq!(a, b, "a seeded schedule repeats bit for bit");
        assert_ne!(a.x_final_m, nominal.x_final_m, "the noise acted");
        // 0.3 s without commands: the plant holds the last one, the pendulum drifts off.
        let dropped = with("[[faults]]\nkind = \"drop_commands\"\nat_s = 1.0\nfor_s = 0.3\n");
        assert!(
            dropped.fell || (dropped.x_final_m - nominal.x_final_m).abs() > 1e-3,
            "{dropped:?} vs {nominal:?}"
        );
        // A controller stall is the same as no commands: the same run as dropping them.
        let stalled = with("[[faults]]\nkind = \"controller_stall\"\nat_s = 1.0\nfor_s = 0.3\n");
        assert_eq!(stalled.fell, dropped.fell);
    }

    #[test]
    fn the_fast_lockstep_agrees_with_the_plain_computation_to_1e_12() {
        // The paper's 25 s scenario: every value of every row within 1e-12 of its column's
        // largest magnitude (u and the state cross zero), and the summary likewise. The sliding
        // variable s of eq. (17) is g(z − z₀) minus an integral, terms some 10³ times s itself,
        // so it carries their rounding: 1e-10 of its own scale; its sign, u1, is the same.
        let scenario = Scenario::paper();
        let (fast, plain) = match (run(&scenario), run_plain(&scenario)) {
            (Ok(f), Ok(p)) => (f, p),
            _ => panic!("the paper's design exists"),
        };
        assert_eq!(fast.rows.len(), plain.rows.len());
        assert_eq!(fast.rows.len(), 25_001);
        for (column, name) in CSV_COLUMNS.iter().enumerate() {
            let tolerance = if *name == "s" { 1e-10 } else { 1e-12 };
            let scale = plain.rows.iter().map(|r| r.values()[column].abs()).fold(0.0, f64::max);
            for (a, b) in fast.rows.iter().zip(&plain.rows) {
                let t_s = b.t_s;
                let (a, b) = (a.values()[column], b.values()[column]);
                assert!((a - b).abs() <= tolerance * scale, "{name} at t = {t_s} s: {a} vs {b}");
            }
        }
        let (f, p) = (&fast.summary, &plain.summary);
        for (name, a, b) in [
            ("cost_j", f.cost_j, p.cost_j),
            ("x_peak_m", f.x_peak_m, p.x_peak_m),
            ("phi_max_rad", f.phi_max_rad, p.phi_max_rad),
            ("chatter_phi_dot", f.chatter_phi_dot_rad_s, p.chatter_phi_dot_rad_s),
            ("chatter_x_dot", f.chatter_x_dot_m_s, p.chatter_x_dot_m_s),
        ] {
            assert!((a - b).abs() <= 1e-12 * b.abs(), "{name}: {a} vs {b}");
        }
        assert_eq!(
            (f.steps, f.saturated_steps, f.fell),
            (p.steps, p.saturated_steps, p.fell)
        );
        assert!(fast.rows.iter().zip(&plain.rows).all(|(a, b)| a.u1 == b.u1));
    }

    #[test]
    fn run_metrics_is_the_summary_of_run() {
        let scenario = match Scenario::paper().with_overrides(&["rig.duration_s=1.5".into()]) {
            Ok(s) => s,
            Err(e) => panic!("{e}"),
        };
        let (full, metrics) = match (run(&scenario), run_metrics(&scenario)) {
            (Ok(f), Ok(m)) => (f, m),
            _ => panic!("the paper's design exists"),
        };
        assert_eq!(full.summary, metrics);
        // The streamed statistics against the rows, computed in batch.
        let column = |i: usize| full.rows.iter().map(|r| r.state[i]).collect::<Vec<_>>();
        assert_eq!(metrics.chatter_phi_dot_rad_s, chatter_index(&column(1), 25));
        assert_eq!(metrics.chatter_x_dot_m_s, chatter_index(&column(3), 25));
        let phi_max = full.rows.iter().map(|r| r.state[0].abs()).fold(0.0, f64::max);
        assert_eq!(metrics.phi_max_rad, phi_max);
        assert_eq!(metrics.steps, 1500);
    }
}
