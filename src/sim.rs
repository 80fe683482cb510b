//! The lockstep simulation: controller and plant cores stepped in turn on one simulated clock.
//!
//! Each control period the plant's state is measured, [`Controller::step`] computes the
//! command, the plant queues it in its delay line and integrates for one period. The same
//! step functions run in the real-time processes; here nothing waits, so a run is fast and
//! bit-for-bit repeatable.

use crate::config::Scenario;
use serde::Serialize;
use twip_controller::{Controller, Design, DesignError, Measurement, StepStatus};
use twip_plant::Plant;
use twip_shared_types::{TimeNs, ns_to_seconds};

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

/// Runs `scenario` in lockstep from t = 0 to its duration or a fall.
pub fn run(scenario: &Scenario) -> Result<SimRun, DesignError> {
    let design = Design::new(scenario.design)?;
    let mut controller = Controller::new(design.clone(), scenario.law, 0);
    let mut plant = Plant::new(scenario.plant, 0);
    let target = scenario.design.target;
    let target_state = target.state();
    let q = scenario.design.q_diag;
    let r = scenario.design.r;
    let weighted_error = |x: &[f64; 4], t_ns: TimeNs| {
        let xbar = target_state.eval(ns_to_seconds(t_ns));
        (0..4).map(|i| q[i] * (x[i] - xbar[i]).powi(2)).sum::<f64>()
    };

    let period_ns = scenario.period_ns;
    let steps_per_period = period_ns / scenario.plant.step_ns;
    let h = ns_to_seconds(scenario.plant.step_ns);
    let control_steps = scenario.duration_ns / period_ns;
    let mut rows = Vec::with_capacity(control_steps as usize + 1);
    let mut cost = 0.0;
    let mut saturated_steps = 0;
    let mut rejected = 0;
    let mut plant_steps = 0;
    let mut last_weighted = weighted_error(&plant.state(), 0);
    let mut last = None;

    for k in 0..control_steps {
        let now = k * period_ns;
        let state = plant.state();
        let out = controller.step(&Measurement { sampled_ns: now, state }, now);
        saturated_steps += u64::from(out.saturated);
        rejected += u64::from(out.status == StepStatus::NonFiniteMeasurement);
        plant.command(out.issued_ns, out.torque_nm);
        rows.push(SimRow {
            t_s: ns_to_seconds(now),
            state,
            x_target_m: target.position_m(ns_to_seconds(now)),
            u0: out.u0,
            u1: out.u1,
            u: out.torque_nm,
            s: out.s,
            cost_j: cost,
        });
        last = Some(out);
        for _ in 0..steps_per_period {
            let report = plant.advance();
            plant_steps += 1;
            // J of eq. (21): trapezoid on YᵀQY, exact on R u(t − τ)² (held over the step).
            let weighted = weighted_error(&plant.state(), plant.time_ns());
            cost += 0.5 * h * (0.5 * (last_weighted + weighted) + r * report.motor_torque_nm.powi(2));
            last_weighted = weighted;
        }
        if plant.fall().is_some() {
            break;
        }
    }
    let end = plant.time_ns();
    let final_out = last.map(|o| (o.u0, o.u1, o.torque_nm, o.s)).unwrap_or_default();
    rows.push(SimRow {
        t_s: ns_to_seconds(end),
        state: plant.state(),
        x_target_m: target.position_m(ns_to_seconds(end)),
        u0: final_out.0,
        u1: final_out.1,
        u: final_out.2,
        s: final_out.3,
        cost_j: cost,
    });

    let chatter_half_window = (CHATTER_HALF_WINDOW_NS / period_ns).max(1) as usize;
    let summary = summarize(
        &rows,
        &plant,
        plant_steps,
        saturated_steps,
        rejected,
        chatter_half_window,
    );
    Ok(SimRun { design, rows, summary })
}

/// Half-width of the moving average the chattering indices subtract: ±25 ms, so motion slower
/// than about 20 Hz (the whole back-and-forth manoeuvre) does not count as chattering.
pub const CHATTER_HALF_WINDOW_NS: TimeNs = 25_000_000;

fn summarize(
    rows: &[SimRow],
    plant: &Plant,
    plant_steps: u64,
    saturated_steps: u64,
    rejected: u64,
    half_window: usize,
) -> SimSummary {
    let phi_max_rad = rows.iter().map(|r| r.state[0].abs()).fold(0.0, f64::max);
    let (t_x_peak_s, x_peak_m) = rows
        .iter()
        .map(|r| (r.t_s, r.state[2]))
        .fold((0.0, f64::NEG_INFINITY), |best, p| if p.1 > best.1 { p } else { best });
    let last = rows.last().copied();
    SimSummary {
        phi_max_rad,
        x_peak_m,
        t_x_peak_s,
        x_final_m: last.map_or(0.0, |r| r.state[2]),
        cost_j: last.map_or(0.0, |r| r.cost_j),
        fell: plant.fall().is_some(),
        fell_at_s: plant.fall().map(|f| ns_to_seconds(f.at_ns)),
        duration_s: last.map_or(0.0, |r| r.t_s),
        steps: rows.len().saturating_sub(1) as u64,
        plant_steps,
        saturated_steps,
        u_max_abs_nm: rows.iter().map(|r| r.u.abs()).fold(0.0, f64::max),
        chatter_phi_dot_rad_s: chatter_index(&rows.iter().map(|r| r.state[1]).collect::<Vec<_>>(), half_window),
        chatter_x_dot_m_s: chatter_index(&rows.iter().map(|r| r.state[3]).collect::<Vec<_>>(), half_window),
        rejected_measurements: rejected,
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
}
