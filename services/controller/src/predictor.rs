//! The predictor state Ȳ of Theorem 1, computed exactly for commands held over each period.
//!
//! Ȳ(t) = e^(Aτ) Y(t − τ) + ∫ e^(A(t−s)) [B u(s − τ) + σ(s)] ds (Theorem 1). Since σ = A X̄ − dX̄/dt,
//! predicting the tracking error Y is the same as predicting the state X with Ẋ = A X + B u(t − τ)
//! and subtracting X̄ at the end, which is what [`Predictor::predict`] does: no quadrature of σ.
//! Commands are zero-order held, so each interval on which one command acts contributes
//! e^(Aδ) x + Γ(δ) u exactly, with Γ(δ) = ∫₀^δ e^(As) ds B.
//!
//! The horizon runs from the measurement's timestamp to the instant the command being computed
//! will act, so a late measurement, or a delay that is not a whole number of periods, is still
//! predicted exactly.

use nalgebra::{Matrix4, SMatrix, Vector4};
use twip_shared_types::TimeNs;

/// A command as issued: its time stamp and torque.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IssuedCommand {
    /// When the command was issued (it acts from `issued_ns + τ`).
    pub issued_ns: TimeNs,
    /// Torque, N·m.
    pub torque_nm: f64,
}

/// The predictor buffer: a fixed-capacity ring of the last issued commands, oldest first.
#[derive(Clone, Debug)]
pub struct CommandHistory {
    slots: Vec<IssuedCommand>,
    start: usize,
    len: usize,
    dropped_any: bool,
}

impl CommandHistory {
    /// An empty history holding at most `capacity` commands (at least 1).
    pub fn with_capacity(capacity: usize) -> Self {
        let capacity = capacity.max(1);
        Self {
            slots: vec![
                IssuedCommand {
                    issued_ns: 0,
                    torque_nm: 0.0
                };
                capacity
            ],
            start: 0,
            len: 0,
            dropped_any: false,
        }
    }

    /// Appends a command, dropping the oldest when full. Does not allocate.
    pub fn push(&mut self, command: IssuedCommand) {
        let capacity = self.slots.len();
        if self.len == capacity {
            self.slots[self.start] = command;
            self.start = (self.start + 1) % capacity;
            self.dropped_any = true;
        } else {
            self.slots[(self.start + self.len) % capacity] = command;
            self.len += 1;
        }
    }

    /// The commands, oldest first.
    pub fn iter(&self) -> impl Iterator<Item = &IssuedCommand> {
        let capacity = self.slots.len();
        (0..self.len).map(move |i| &self.slots[(self.start + i) % capacity])
    }

    /// Number of commands held.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when no command was issued yet.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// True once a command had to be dropped to make room.
    pub fn has_dropped(&self) -> bool {
        self.dropped_any
    }
}

/// The result of one prediction.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Prediction {
    /// The predicted state X at the acting instant.
    pub state: Vector4<f64>,
    /// Length of the prediction, ns.
    pub horizon_ns: TimeNs,
    /// False when the history no longer holds the command acting at the measurement instant,
    /// so the prediction assumed the oldest one held (the measurement was too old).
    pub history_covered: bool,
}

const CACHE_SLOTS: usize = 8;

/// e^(Aδ) and Γ(δ) for one interval length δ.
#[derive(Clone, Copy, Debug)]
struct IntervalMap {
    length_ns: TimeNs,
    last_used: u64,
    transition: Matrix4<f64>,
    input: Vector4<f64>,
}

/// Exact ZOH predictor over a [`CommandHistory`], with a small cache of interval exponentials.
#[derive(Clone, Debug)]
pub struct Predictor {
    a: Matrix4<f64>,
    b: Vector4<f64>,
    delay_ns: TimeNs,
    history: CommandHistory,
    cache: [Option<IntervalMap>; CACHE_SLOTS],
    uses: u64,
}

impl Predictor {
    /// A predictor for Ẋ = A X + B u(t − delay), remembering `capacity` commands.
    pub fn new(a: Matrix4<f64>, b: Vector4<f64>, delay_ns: TimeNs, capacity: usize) -> Self {
        Self {
            a,
            b,
            delay_ns,
            history: CommandHistory::with_capacity(capacity),
            cache: [None; CACHE_SLOTS],
            uses: 0,
        }
    }

    /// Records an issued command; it acts from `issued_ns + delay`.
    pub fn record(&mut self, command: IssuedCommand) {
        self.history.push(command);
    }

    /// The predictor buffer.
    pub fn history(&self) -> &CommandHistory {
        &self.history
    }

    /// Predicts X at `acts_at_ns` from `measured` taken at `sampled_ns`, under the recorded
    /// commands (zero before the first). A measurement at or after `acts_at_ns` is returned as is.
    pub fn predict(&mut self, measured: &Vector4<f64>, sampled_ns: TimeNs, acts_at_ns: TimeNs) -> Prediction {
        if acts_at_ns <= sampled_ns {
            return Prediction {
                state: *measured,
                horizon_ns: 0,
                history_covered: true,
            };
        }
        let delay = self.delay_ns;
        let mut history_covered = true;
        let mut state = *measured;
        let mut t = sampled_ns;
        let mut torque = 0.0;
        let mut first = true;
        for i in 0..self.history.len() {
            let command = self.nth_command(i);
            let acts = command.issued_ns.saturating_add(delay);
            if first && acts > sampled_ns && self.history.has_dropped() {
                history_covered = false;
                torque = command.torque_nm;
            }
            first = false;
            if acts <= t {
                torque = command.torque_nm;
                continue;
            }
            if acts >= acts_at_ns {
                break;
            }
            state = self.propagate(&state, acts - t, torque);
            t = acts;
            torque = command.torque_nm;
        }
        state = self.propagate(&state, acts_at_ns - t, torque);
        Prediction {
            state,
            horizon_ns: acts_at_ns - sampled_ns,
            history_covered,
        }
    }

    fn nth_command(&self, i: usize) -> IssuedCommand {
        let h = &self.history;
        h.slots[(h.start + i) % h.slots.len()]
    }

    /// x ↦ e^(Aδ) x + Γ(δ) u.
    fn propagate(&mut self, state: &Vector4<f64>, length_ns: TimeNs, torque: f64) -> Vector4<f64> {
        if length_ns == 0 {
            return *state;
        }
        let map = self.interval_map(length_ns);
        map.transition * state + map.input * torque
    }

    fn interval_map(&mut self, length_ns: TimeNs) -> IntervalMap {
        self.uses += 1;
        let uses = self.uses;
        if let Some(hit) = self.cache.iter_mut().flatten().find(|m| m.length_ns == length_ns) {
            hit.last_used = uses;
            return *hit;
        }
        let map = interval_exponential(&self.a, &self.b, length_ns, uses);
        let slot = self
            .cache
            .iter()
            .enumerate()
            .min_by_key(|(_, m)| m.map_or(0, |m| m.last_used))
            .map_or(0, |(i, _)| i);
        self.cache[slot] = Some(map);
        map
    }
}

/// e^(Aδ) and Γ(δ) from one exponential of the augmented matrix M = [[A, B], [0, 0]] δ.
///
/// Scaling and squaring on a Taylor series: M / 2^k has norm ≤ 1/4, where 14 terms are exact to
/// double precision (the remainder is below (1/4)^15 / 15! ≈ 1e-21). A few hundred flops, so an
/// interval of any length (a measurement stamped off the grid, a delay off the period) costs
/// well under a microsecond even when it misses the cache.
fn interval_exponential(a: &Matrix4<f64>, b: &Vector4<f64>, length_ns: TimeNs, uses: u64) -> IntervalMap {
    let delta = twip_shared_types::ns_to_seconds(length_ns);
    let mut m = SMatrix::<f64, 5, 5>::zeros();
    m.fixed_view_mut::<4, 4>(0, 0).copy_from(&(a * delta));
    m.fixed_view_mut::<4, 1>(0, 4).copy_from(&(b * delta));
    let e = exp_taylor(&m);
    IntervalMap {
        length_ns,
        last_used: uses,
        transition: e.fixed_view::<4, 4>(0, 0).into_owned(),
        input: e.fixed_view::<4, 1>(0, 4).into_owned(),
    }
}

/// e^M for a small square matrix by scaling and squaring a 14-term Taylor series.
fn exp_taylor(m: &SMatrix<f64, 5, 5>) -> SMatrix<f64, 5, 5> {
    let norm = m.column_iter().map(|c| c.lp_norm(1)).fold(0.0, f64::max);
    if !norm.is_finite() {
        return SMatrix::from_element(f64::NAN);
    }
    let squarings = if norm > 0.25 {
        (norm / 0.25).log2().ceil() as i32
    } else {
        0
    };
    let scaled = m / 2f64.powi(squarings);
    let mut result = SMatrix::<f64, 5, 5>::identity();
    let mut term = SMatrix::<f64, 5, 5>::identity();
    for k in 1..=14 {
        term = term * scaled / f64::from(k);
        result += term;
    }
    for _ in 0..squarings {
        result = result * result;
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A double integrator pair (x, v) twice over, so predictions have closed forms.
    fn double_integrator() -> (Matrix4<f64>, Vector4<f64>) {
        let mut a = Matrix4::zeros();
        a[(0, 1)] = 1.0;
        a[(2, 3)] = 1.0;
        (a, Vector4::new(0.0, 1.0, 0.0, 2.0))
    }

    /// Closed-form double-integrator response to piecewise-constant accelerations.
    fn closed_form(x0: f64, v0: f64, pieces: &[(f64, f64)]) -> (f64, f64) {
        let (mut x, mut v) = (x0, v0);
        for &(duration, acc) in pieces {
            x += v * duration + 0.5 * acc * duration * duration;
            v += acc * duration;
        }
        (x, v)
    }

    #[test]
    fn ring_keeps_the_newest_commands_in_order() {
        let mut h = CommandHistory::with_capacity(3);
        for k in 0..5u64 {
            h.push(IssuedCommand {
                issued_ns: k,
                torque_nm: k as f64,
            });
        }
        let got: Vec<u64> = h.iter().map(|c| c.issued_ns).collect();
        assert_eq!(got, vec![2, 3, 4]);
        assert!(h.has_dropped());
    }

    #[test]
    fn prediction_over_held_commands_is_exact() {
        // Delay 2.5 ms (not a whole number of 1 ms periods), measurement 0.3 ms old.
        let (a, b) = double_integrator();
        let delay = 2_500_000;
        let mut p = Predictor::new(a, b, delay, 16);
        for (k, u) in [(0u64, 1.0), (1, -2.0), (2, 0.5), (3, 3.0)] {
            p.record(IssuedCommand {
                issued_ns: k * 1_000_000,
                torque_nm: u,
            });
        }
        let sampled = 3_700_000;
        let acts_at = 4_000_000 + delay; // the command issued at 4 ms acts at 6.5 ms
        let x0 = Vector4::new(0.1, -0.2, 0.3, 0.4);
        let pred = p.predict(&x0, sampled, acts_at);
        // Acting intervals: cmd0 [2.5,3.5), cmd1 [3.5,4.5), cmd2 [4.5,5.5), cmd3 [5.5,6.5).
        let pieces = [(0.8e-3, -2.0), (1e-3, 0.5), (1e-3, 3.0)];
        let (x1, v1) = closed_form(0.1, -0.2, &pieces);
        let pieces2: Vec<(f64, f64)> = pieces.iter().map(|&(d, u)| (d, 2.0 * u)).collect();
        let (x3, v3) = closed_form(0.3, 0.4, &pieces2);
        let expected = Vector4::new(x1, v1, x3, v3);
        assert!(
            (pred.state - expected).norm() < 1e-14,
            "{:?} vs {:?}",
            pred.state,
            expected
        );
        assert_eq!(pred.horizon_ns, acts_at - sampled);
        assert!(pred.history_covered);
    }

    #[test]
    fn no_commands_means_free_motion() {
        let (a, b) = double_integrator();
        let mut p = Predictor::new(a, b, 10_000_000, 4);
        let pred = p.predict(&Vector4::new(1.0, 2.0, 0.0, -1.0), 0, 10_000_000);
        let expected = Vector4::new(1.02, 2.0, -0.01, -1.0);
        assert!((pred.state - expected).norm() < 1e-14);
    }

    #[test]
    fn a_too_old_measurement_is_flagged() {
        let (a, b) = double_integrator();
        let mut p = Predictor::new(a, b, 2_000_000, 2);
        for k in 0..6u64 {
            p.record(IssuedCommand {
                issued_ns: k * 1_000_000,
                torque_nm: 1.0,
            });
        }
        let pred = p.predict(&Vector4::zeros(), 1_000_000, 8_000_000);
        assert!(!pred.history_covered);
        let fresh = p.predict(&Vector4::zeros(), 6_500_000, 8_000_000);
        assert!(fresh.history_covered);
    }

    #[test]
    fn taylor_exponential_matches_pade_over_many_scales() {
        // nalgebra's Padé exponential as the independent reference, on the paper's (A, B).
        #[rustfmt::skip]
        let a = Matrix4::new(
            0.0, 1.0, 0.0, 0.0,
            140.0 / 27.0, 0.0, 0.0, 0.0,
            0.0, 0.0, 0.0, 1.0,
            -80.0 / 27.0, 0.0, 0.0, 0.0,
        );
        let b = Vector4::new(0.0, -23.0 / 108.0, 0.0, 11.0 / 27.0);
        for length_ns in [1, 777, 100_000, 1_000_000, 10_000_000, 123_456_789, 2_000_000_000] {
            let delta = twip_shared_types::ns_to_seconds(length_ns);
            let mut m = SMatrix::<f64, 5, 5>::zeros();
            m.fixed_view_mut::<4, 4>(0, 0).copy_from(&(a * delta));
            m.fixed_view_mut::<4, 1>(0, 4).copy_from(&(b * delta));
            let reference = m.exp();
            let got = exp_taylor(&m);
            let error = (got - reference).norm() / reference.norm();
            assert!(error < 1e-13, "δ = {length_ns} ns: relative error {error:e}");
        }
    }

    #[test]
    fn cache_reuse_gives_identical_results() {
        let (a, b) = double_integrator();
        let mut p = Predictor::new(a, b, 0, 4);
        let x = Vector4::new(0.5, 0.5, 0.5, 0.5);
        let first = p.predict(&x, 0, 1_000_000);
        for k in 0..20u64 {
            let _ = p.predict(&x, 0, 1_000 + k * 7_777);
        }
        assert_eq!(p.predict(&x, 0, 1_000_000).state, first.state);
    }
}
