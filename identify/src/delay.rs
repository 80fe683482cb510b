//! Where the fit starts τ: two searches from the data alone, each a cost over a grid of delays.
//!
//! - **Equation error** ([`equation_error`]): the recorded velocities differenced over each
//!   sample interval give the mean accelerations; eq. (2) is linear in m11 = M l² + I_B,
//!   m12 = M l, m22 = M_w + M + I_w/r² and the bias once the torque acting over the interval is
//!   known, and that torque is the mean of the commands delayed by τ. So for each τ a 4-unknown
//!   least-squares fit gives a residual; its least is the estimate. No simulation, and the model
//!   parameters are fitted along, so a wrong launch.toml does not pull τ away (the shooting cost
//!   at the run's parameters can have its least elsewhere).
//! - **Shooting** ([`shooting_grid`]): the shooting cost at the run's parameters.
//!
//! The fit runs from both starts and keeps the better end.

use crate::shooting::{Shooting, par_map};
use crate::trace::{TracedCommand, TracedState};
use nalgebra::{Matrix4, Vector4};
use twip_plant::{PlantConfig, PlantMode};
use twip_shared_types::TimeNs;

/// The integral of the (undelayed, clamped) command signal, piecewise linear between stamps.
struct CommandIntegral<'a> {
    commands: &'a [TracedCommand],
    /// ∫ u up to each command's stamp.
    prefix: Vec<f64>,
    limit: f64,
}

impl<'a> CommandIntegral<'a> {
    fn new(commands: &'a [TracedCommand], limit: f64) -> Self {
        let mut prefix = Vec::with_capacity(commands.len());
        let mut sum = 0.0;
        for (i, c) in commands.iter().enumerate() {
            if i > 0 {
                let prev = &commands[i - 1];
                sum += prev.torque_nm.clamp(-limit, limit) * (c.issued_ns - prev.issued_ns) as f64 * 1e-9;
            }
            prefix.push(sum);
        }
        Self {
            commands,
            prefix,
            limit,
        }
    }

    /// ∫ u up to `t_ns` (zero before the first command), N·m·s.
    fn at(&self, t_ns: f64) -> f64 {
        let i = self.commands.partition_point(|c| (c.issued_ns as f64) <= t_ns);
        if i == 0 {
            return 0.0;
        }
        let c = &self.commands[i - 1];
        self.prefix[i - 1] + c.torque_nm.clamp(-self.limit, self.limit) * (t_ns - c.issued_ns as f64) * 1e-9
    }
}

/// One sample interval of the equation error, all but the delayed torque.
struct Interval {
    from_ns: f64,
    to_ns: f64,
    /// 1 / its length, 1/s.
    inv_dt: f64,
    /// The two rows' regressors of (m11, m12, m22, bias).
    rows: [Vector4<f64>; 2],
    /// The push on the body, N·m.
    push_nm: f64,
}

/// The equation-error residual of eq. (2) over the sample intervals at each delay of `grid_s`.
fn equation_costs(
    states: &[TracedState],
    commands: &[TracedCommand],
    motion_start_ns: TimeNs,
    plant: &PlantConfig,
    grid_s: Vec<f64>,
) -> Vec<f64> {
    let integral = CommandIntegral::new(commands, plant.torque_limit_nm);
    let p = &plant.params;
    let (g, inv_r) = (p.gravity_m_s2, 1.0 / p.wheel_radius_m);
    let d = &plant.disturbance;
    // Everything but the delayed torque, once per interval.
    let intervals: Vec<Interval> = states
        .windows(2)
        .map(|w| {
            let (a, b) = (&w[0], &w[1]);
            let dt = (b.sampled_ns - a.sampled_ns) as f64 * 1e-9;
            let x: [f64; 4] = std::array::from_fn(|i| 0.5 * (a.state[i] + b.state[i]));
            let since_ns = (a.sampled_ns + b.sampled_ns) / 2 - motion_start_ns.min(a.sampled_ns);
            let omega = d.state_rate(since_ns as f64 * 1e-9, &x);
            let a1 = (b.state[1] - a.state[1]) / dt - omega[1];
            let a2 = (b.state[3] - a.state[3]) / dt - omega[3];
            let (sin, cos, centripetal) = match plant.mode {
                PlantMode::Nonlinear => (x[0].sin(), x[0].cos(), x[1] * x[1] * x[0].sin()),
                PlantMode::Linear => (x[0], 1.0, 0.0),
            };
            let rows = [
                Vector4::new(a1, cos * a2 - g * sin, 0.0, 1.0),
                Vector4::new(0.0, cos * a1 - centripetal, a2, -inv_r),
            ];
            Interval {
                from_ns: a.sampled_ns as f64,
                to_ns: b.sampled_ns as f64,
                inv_dt: 1.0 / dt,
                rows,
                push_nm: d.body_torque_nm(since_ns),
            }
        })
        .collect();
    par_map(grid_s, |tau_s| {
        let tau_ns = tau_s * 1e9;
        let mut normal = Matrix4::zeros();
        let mut rhs = Vector4::zeros();
        let mut yy = 0.0;
        for i in &intervals {
            let u = (integral.at(i.to_ns - tau_ns) - integral.at(i.from_ns - tau_ns)) * i.inv_dt;
            for (f, y) in [(&i.rows[0], i.push_nm - u), (&i.rows[1], u * inv_r)] {
                normal += f * f.transpose();
                rhs += f * y;
                yy += y * y;
            }
        }
        match normal.cholesky() {
            Some(ch) => yy - rhs.dot(&ch.solve(&rhs)),
            None => f64::INFINITY,
        }
    })
}

/// The delay of least equation error, s: a 1 ms grid over [0, `max_delay_s`], refined to
/// 0.1 ms around its best.
pub(crate) fn equation_error(
    states: &[TracedState],
    commands: &[TracedCommand],
    motion_start_ns: TimeNs,
    plant: &PlantConfig,
    max_delay_s: f64,
) -> f64 {
    let best = |grid: Vec<f64>| {
        let costs = equation_costs(states, commands, motion_start_ns, plant, grid.clone());
        least(grid, costs)
    };
    let coarse = best(grid(0.0, max_delay_s, 1e-3));
    best(grid((coarse - 1e-3).max(0.0), coarse + 1e-3, 0.1e-3))
}

/// `from`, `from + step`, … up to `to`.
fn grid(from: f64, to: f64, step: f64) -> Vec<f64> {
    let n = ((to - from) / step).floor().max(0.0) as usize + 1;
    (0..n).map(|k| from + k as f64 * step).collect()
}

/// The grid point of least finite cost (the first point when none is finite).
fn least(grid: Vec<f64>, costs: Vec<f64>) -> f64 {
    let first = grid.first().copied().unwrap_or(0.0);
    grid.into_iter()
        .zip(costs)
        .filter(|(_, c)| c.is_finite())
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map_or(first, |(t, _)| t)
}

/// The delay of least shooting cost at the run's parameters (initial states as recorded), s:
/// a grid 2 ms apart (at most 101 points) over [0, `max_delay_s`], refined to a quarter of it,
/// on at most [`GRID_SEGMENTS`] of the segments.
pub(crate) fn shooting_grid(shooting: &mut Shooting, max_delay_s: f64) -> f64 {
    // At most GRID_SEGMENTS segments spread over the run: a start needs no more.
    let all = std::mem::take(&mut shooting.segments);
    let stride = all.len().div_ceil(GRID_SEGMENTS).max(1);
    shooting.segments = all.iter().step_by(stride).cloned().collect();
    let tau = shooting_grid_on(shooting, max_delay_s);
    shooting.segments = all;
    tau
}

/// The segments [`shooting_grid`] uses at most.
const GRID_SEGMENTS: usize = 8;

fn shooting_grid_on(shooting: &mut Shooting, max_delay_s: f64) -> f64 {
    shooting.free = vec![crate::ParamKey::InputDelay];
    let locals = vec![[0.0; 4]; shooting.segments.len()];
    let step = (max_delay_s / 100.0).max(2e-3);
    let best = |grid: Vec<f64>| {
        let costs = par_map(grid.clone(), |t| shooting.cost_at(&[t * 1e3], &locals));
        least(grid, costs)
    };
    let coarse = best(grid(0.0, max_delay_s, step));
    best(grid((coarse - step).max(0.0), coarse + step, step / 4.0))
}
