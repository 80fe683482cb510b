//! The predictor state Ȳ of Theorem 1, computed exactly for commands held over each period.
//!
//! Ȳ(t) = e^(Aτ) Y(t − τ) + ∫ e^(A(t−s)) [B u(s − τ) + σ(s)] ds (Theorem 1). Since σ = A X̄ − dX̄/dt,
//! predicting the tracking error Y is the same as predicting the state X with Ẋ = A X + B u(t − τ)
//! and subtracting X̄ at the end, which is what [`Predictor::predict`] does: no quadrature of σ.
//! Commands are zero-order held, so each interval on which one command acts contributes
//! x ↦ e^(Aδ) x + Γ(δ) u exactly, with Γ(δ) = ∫₀^δ e^(As) ds B.
//!
//! The horizon runs from the measurement's timestamp to the instant the command being computed
//! will act, so a late measurement, or a delay that is not a whole number of periods, is still
//! predicted exactly.
//!
//! The cost does not grow with τ / period. Interval maps are affine and compose, so the buffer
//! keeps them in chunks of consecutive intervals: each closed chunk holds its composition, and
//! each interval the composition from it to its chunk's end (built two per command after the
//! chunk closes); the open chunk holds the composition so far. A prediction applies the partial
//! first interval, the suffix of its chunk, the later chunks' compositions, the open chunk and
//! the partial last interval: two interval exponentials (cached when lengths repeat, as on the
//! grid) and a few 4 × 4 products, for any horizon. It applies the same interval maps as the
//! per-interval recursion ([`Predictor::predict_per_interval`], kept as the reference), only
//! grouped differently, so the two agree to rounding.

use nalgebra::{Matrix4, Vector4};
use twip_shared_types::TimeNs;

/// A command as issued: its time stamp and torque.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct IssuedCommand {
    /// When the command was issued (it acts from `issued_ns + τ`).
    pub issued_ns: TimeNs,
    /// Torque, N·m.
    pub torque_nm: f64,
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

/// An affine map x ↦ T x + o: one interval of held torque, or consecutive ones composed.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Affine {
    transition: Matrix4<f64>,
    offset: Vector4<f64>,
}

impl Affine {
    fn identity() -> Self {
        Self {
            transition: Matrix4::identity(),
            offset: Vector4::zeros(),
        }
    }

    fn apply(&self, x: &Vector4<f64>) -> Vector4<f64> {
        self.transition * x + self.offset
    }

    /// `self`, then `next`.
    fn then(&self, next: &Affine) -> Affine {
        Affine {
            transition: next.transition * self.transition,
            offset: next.transition * self.offset + next.offset,
        }
    }
}

/// One command of the buffer and what is derived from it.
#[derive(Clone, Copy, Debug)]
struct Slot {
    command: IssuedCommand,
    /// When it acts: issued + τ, never before the command recorded before it.
    acts_ns: TimeNs,
    /// Its interval [acts, next command's acts): valid once the next command is recorded.
    interval: Affine,
    /// This interval, then the rest of its chunk: valid once built.
    to_chunk_end: Affine,
}

/// A closed chunk of consecutive intervals.
#[derive(Clone, Copy, Debug)]
struct Chunk {
    index: u64,
    /// Its intervals composed.
    total: Affine,
    /// The lowest interval whose `to_chunk_end` is built (the chunk's end while none is).
    built_from: u64,
}

const CACHE_SLOTS: usize = 8;
/// Suffix compositions built per recorded command: twice the rate chunks close at.
const BUILDS_PER_RECORD: usize = 2;

/// e^(Aδ) and Γ(δ) for one interval length δ.
#[derive(Clone, Copy, Debug)]
struct IntervalMap {
    length_ns: TimeNs,
    last_used: u64,
    transition: Matrix4<f64>,
    input: Vector4<f64>,
}

/// Exact ZOH predictor over a ring of the last issued commands, with a small cache of interval
/// exponentials.
///
/// Commands are expected in the order issued (stamps non-decreasing); one stamped before its
/// predecessor acts from its predecessor's acting instant on.
#[derive(Clone, Debug)]
pub struct Predictor {
    a: Matrix4<f64>,
    b: Vector4<f64>,
    delay_ns: TimeNs,
    /// A ring of a power of two slots (indexed by a mask, not a division), at least `capacity`.
    slots: Vec<Slot>,
    /// How many commands are held: the newest `capacity` recorded.
    capacity: u64,
    /// Commands recorded so far; command k sits in slot k mod capacity.
    recorded: u64,
    chunk_len: u64,
    /// A ring of a power of two chunks.
    chunks: Vec<Chunk>,
    /// The open chunk's intervals composed.
    open: Affine,
    /// The oldest chunk that may still have suffixes to build.
    building: u64,
    cache: [Option<IntervalMap>; CACHE_SLOTS],
    uses: u64,
}

impl Predictor {
    /// A predictor for Ẋ = A X + B u(t − delay), remembering `capacity` commands (at least 2).
    ///
    /// Chunks hold an eighth of the capacity; [`Predictor::with_chunk_len`] sets them to the
    /// horizon's scale.
    pub fn new(a: Matrix4<f64>, b: Vector4<f64>, delay_ns: TimeNs, capacity: usize) -> Self {
        let capacity = capacity.max(2);
        let empty = Slot {
            command: IssuedCommand::default(),
            acts_ns: 0,
            interval: Affine::identity(),
            to_chunk_end: Affine::identity(),
        };
        Self {
            a,
            b,
            delay_ns,
            slots: vec![empty; capacity.next_power_of_two()],
            capacity: capacity as u64,
            recorded: 0,
            chunk_len: 0,
            chunks: Vec::new(),
            open: Affine::identity(),
            building: 0,
            cache: [None; CACHE_SLOTS],
            uses: 0,
        }
        .with_chunk_len(capacity / 8)
    }

    /// Sets the intervals per chunk (at least 1) and forgets the recorded commands.
    ///
    /// A prediction costs one composition per chunk it spans, and a horizon shorter than a
    /// chunk falls back to one step per interval, so a quarter of the shortest horizon in
    /// intervals (τ / period) keeps it at about six compositions whatever τ is.
    pub fn with_chunk_len(mut self, chunk_len: usize) -> Self {
        let chunk_len = chunk_len.max(1);
        self.chunk_len = chunk_len as u64;
        let empty = Chunk {
            index: u64::MAX,
            total: Affine::identity(),
            built_from: 0,
        };
        self.chunks = vec![empty; (self.capacity as usize / chunk_len + 3).next_power_of_two()];
        self.recorded = 0;
        self.open = Affine::identity();
        self.building = 0;
        self
    }

    /// The delay later commands are recorded with, ns.
    pub fn delay_ns(&self) -> TimeNs {
        self.delay_ns
    }

    /// Sets the delay of the commands recorded from now on (a measured delay that moved);
    /// those already recorded keep their acting instants, and acting instants stay in order.
    pub fn set_delay_ns(&mut self, delay_ns: TimeNs) {
        self.delay_ns = delay_ns;
    }

    /// Records an issued command; it acts from `issued_ns + delay`. Does not allocate.
    pub fn record(&mut self, command: IssuedCommand) {
        let mut acts_ns = command.issued_ns.saturating_add(self.delay_ns);
        if let Some(newest) = self.recorded.checked_sub(1) {
            let previous = *self.slot(newest);
            acts_ns = acts_ns.max(previous.acts_ns);
            let interval = self.held(acts_ns - previous.acts_ns, previous.command.torque_nm);
            self.slot_mut(newest).interval = interval;
            self.close_interval(newest, &interval);
        }
        let k = self.recorded;
        let slot = self.slot_mut(k);
        slot.command = command;
        slot.acts_ns = acts_ns;
        self.recorded += 1;
        self.build(BUILDS_PER_RECORD);
    }

    /// Number of commands held.
    pub fn len(&self) -> usize {
        (self.recorded - self.oldest()) as usize
    }

    /// True when no command was recorded yet.
    pub fn is_empty(&self) -> bool {
        self.recorded == 0
    }

    /// True once a command had to be dropped to make room.
    pub fn has_dropped(&self) -> bool {
        self.oldest() > 0
    }

    /// The commands held, oldest first.
    pub fn commands(&self) -> impl Iterator<Item = IssuedCommand> + '_ {
        (self.oldest()..self.recorded).map(|k| self.slot(k).command)
    }

    /// Predicts X at `acts_at_ns` from `measured` taken at `sampled_ns`, under the recorded
    /// commands (zero before the first). A measurement at or after `acts_at_ns` is returned as is.
    ///
    /// At most two interval exponentials and a number of 4 × 4 products bounded by the chunks
    /// the horizon spans. A horizon that ends before the newest command acts (not the
    /// controller's case) steps once per interval.
    pub fn predict(&mut self, measured: &Vector4<f64>, sampled_ns: TimeNs, acts_at_ns: TimeNs) -> Prediction {
        if acts_at_ns <= sampled_ns {
            return Prediction {
                state: *measured,
                horizon_ns: 0,
                history_covered: true,
            };
        }
        let (start, held_at_start, history_covered) = self.start_of(sampled_ns);
        // Commands [start, end) act inside the horizon.
        let end = self.first_acting(|acts| acts < acts_at_ns);
        let state = if start >= end {
            self.held(acts_at_ns - sampled_ns, held_at_start).apply(measured)
        } else {
            let first = *self.slot(start);
            let x = self.held(first.acts_ns - sampled_ns, held_at_start).apply(measured);
            let last = end - 1;
            let x = if end == self.recorded {
                self.through_newest(x, start)
            } else {
                self.step_through(x, start, last)
            };
            let last = *self.slot(last);
            self.held(acts_at_ns - last.acts_ns, last.command.torque_nm).apply(&x)
        };
        Prediction {
            state,
            horizon_ns: acts_at_ns - sampled_ns,
            history_covered,
        }
    }

    /// The same prediction by one interval map per buffered command: the recursion the chunks
    /// regroup, O(τ / period). The reference for tests and the bench's baseline.
    pub fn predict_per_interval(
        &mut self,
        measured: &Vector4<f64>,
        sampled_ns: TimeNs,
        acts_at_ns: TimeNs,
    ) -> Prediction {
        if acts_at_ns <= sampled_ns {
            return Prediction {
                state: *measured,
                horizon_ns: 0,
                history_covered: true,
            };
        }
        let mut history_covered = true;
        let mut state = *measured;
        let mut t = sampled_ns;
        let mut torque = 0.0;
        let mut first = true;
        for k in self.oldest()..self.recorded {
            let Slot { command, acts_ns, .. } = *self.slot(k);
            if first && acts_ns > sampled_ns && self.has_dropped() {
                history_covered = false;
                torque = command.torque_nm;
            }
            first = false;
            if acts_ns <= t {
                torque = command.torque_nm;
                continue;
            }
            if acts_ns >= acts_at_ns {
                break;
            }
            state = self.held(acts_ns - t, torque).apply(&state);
            t = acts_ns;
            torque = command.torque_nm;
        }
        state = self.held(acts_at_ns - t, torque).apply(&state);
        Prediction {
            state,
            horizon_ns: acts_at_ns - sampled_ns,
            history_covered,
        }
    }

    /// The first command acting after `sampled_ns`, the torque held at `sampled_ns`, and
    /// whether the buffer still holds the command that set it.
    fn start_of(&self, sampled_ns: TimeNs) -> (u64, f64, bool) {
        let start = self.first_acting(|acts| acts <= sampled_ns);
        if start > self.oldest() {
            (start, self.slot(start - 1).command.torque_nm, true)
        } else if self.has_dropped() {
            (start, self.slot(start).command.torque_nm, false)
        } else {
            (start, 0.0, true)
        }
    }

    /// The first held command whose acting instant fails `before` (acting instants ascend).
    fn first_acting(&self, before: impl Fn(TimeNs) -> bool) -> u64 {
        let (mut lo, mut hi) = (self.oldest(), self.recorded);
        while lo < hi {
            let mid = lo + (hi - lo) / 2;
            if before(self.slot(mid).acts_ns) {
                lo = mid + 1;
            } else {
                hi = mid;
            }
        }
        lo
    }

    fn oldest(&self) -> u64 {
        self.recorded.saturating_sub(self.capacity)
    }

    /// Intervals complete so far: interval k needs command k + 1.
    fn intervals(&self) -> u64 {
        self.recorded.saturating_sub(1)
    }

    fn slot(&self, k: u64) -> &Slot {
        &self.slots[(k & (self.slots.len() as u64 - 1)) as usize]
    }

    fn slot_mut(&mut self, k: u64) -> &mut Slot {
        let mask = self.slots.len() as u64 - 1;
        &mut self.slots[(k & mask) as usize]
    }

    fn chunk(&self, c: u64) -> &Chunk {
        &self.chunks[(c & (self.chunks.len() as u64 - 1)) as usize]
    }

    fn chunk_mut(&mut self, c: u64) -> &mut Chunk {
        let mask = self.chunks.len() as u64 - 1;
        &mut self.chunks[(c & mask) as usize]
    }

    /// Adds interval `k` to the open chunk, closing it when full.
    fn close_interval(&mut self, k: u64, interval: &Affine) {
        self.open = self.open.then(interval);
        if (k + 1).is_multiple_of(self.chunk_len) {
            let c = k / self.chunk_len;
            *self.chunk_mut(c) = Chunk {
                index: c,
                total: self.open,
                built_from: k + 1,
            };
            self.open = Affine::identity();
        }
    }

    /// Builds up to `budget` suffix compositions of the closed chunks, oldest chunk first.
    fn build(&mut self, mut budget: usize) {
        let open_chunk = self.intervals() / self.chunk_len;
        while budget > 0 && self.building < open_chunk {
            let c = self.building;
            let lowest = (c * self.chunk_len).max(self.oldest());
            let chunk = *self.chunk(c);
            if chunk.index != c || chunk.built_from <= lowest {
                self.building += 1;
                continue;
            }
            self.build_one(c);
            budget -= 1;
        }
    }

    /// Builds the next suffix composition of closed chunk `c`, downwards from its end.
    fn build_one(&mut self, c: u64) {
        let k = self.chunk(c).built_from - 1;
        let interval = self.slot(k).interval;
        let to_end = if (k + 1).is_multiple_of(self.chunk_len) {
            interval
        } else {
            interval.then(&self.slot(k + 1).to_chunk_end)
        };
        self.slot_mut(k).to_chunk_end = to_end;
        self.chunk_mut(c).built_from = k;
    }

    /// `x` carried through intervals `from..` up to the newest complete one.
    fn through_newest(&mut self, x: Vector4<f64>, from: u64) -> Vector4<f64> {
        let end = self.intervals();
        if from >= end {
            return x;
        }
        let len = self.chunk_len;
        let open_start = end / len * len;
        if from >= open_start {
            return if from == open_start {
                self.open.apply(&x)
            } else {
                self.step_through(x, from, end)
            };
        }
        let c = from / len;
        if self.chunk(c).index != c {
            return self.step_through(x, from, end);
        }
        while self.chunk(c).built_from > from {
            self.build_one(c); // only when the horizon shrank faster than the chunks were built
        }
        let mut x = self.slot(from).to_chunk_end.apply(&x);
        for later in c + 1..end / len {
            x = self.chunk(later).total.apply(&x);
        }
        if open_start < end {
            x = self.open.apply(&x);
        }
        x
    }

    /// `x` carried through intervals `from..to` one at a time.
    fn step_through(&self, mut x: Vector4<f64>, from: u64, to: u64) -> Vector4<f64> {
        for k in from..to {
            x = self.slot(k).interval.apply(&x);
        }
        x
    }

    /// The map of an interval of `length_ns` holding `torque`.
    fn held(&mut self, length_ns: TimeNs, torque: f64) -> Affine {
        if length_ns == 0 {
            return Affine::identity();
        }
        let map = self.interval_map(length_ns);
        Affine {
            transition: map.transition,
            offset: map.input * torque,
        }
    }

    fn interval_map(&mut self, length_ns: TimeNs) -> IntervalMap {
        self.uses += 1;
        let uses = self.uses;
        if let Some(hit) = self.cache.iter_mut().flatten().find(|m| m.length_ns == length_ns) {
            hit.last_used = uses;
            return *hit;
        }
        let (transition, input) = interval_exponential(&self.a, &self.b, length_ns);
        let map = IntervalMap {
            length_ns,
            last_used: uses,
            transition,
            input,
        };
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

/// e^(Aδ) and Γ(δ): the exponential of M = [[A, B], [0, 0]] δ, in its 4 × 4 and 4 × 1 blocks.
///
/// Scaling and squaring on a Taylor series: M / 2^k has norm θ ≤ 1/4, and the series stops at
/// the first order K whose first neglected term, θ^K / (K+1)! relative to Γ, is below 2⁻⁵⁶
/// (12 terms at θ = 1/4, 6 at a 1 ms period of the paper's plant). The block form ([[E, g], [0, 1]] squares to [[E², E g + g], [0, 1]])
/// costs one 4 × 4 product and one matrix-vector product per term.
fn interval_exponential(a: &Matrix4<f64>, b: &Vector4<f64>, length_ns: TimeNs) -> (Matrix4<f64>, Vector4<f64>) {
    let delta = twip_shared_types::ns_to_seconds(length_ns);
    let (x, y) = (a * delta, b * delta);
    let norm = x.column_iter().map(|c| c.lp_norm(1)).fold(y.lp_norm(1), f64::max);
    if !norm.is_finite() {
        return (Matrix4::from_element(f64::NAN), Vector4::from_element(f64::NAN));
    }
    let squarings = if norm > 0.25 {
        (norm / 0.25).log2().ceil() as i32
    } else {
        0
    };
    let scale = 2f64.powi(-squarings);
    let (x, y, theta) = (x * scale, y * scale, norm * scale);
    // The first neglected term of g relative to g: θ^K / (K+1)!.
    let mut terms = 0;
    let mut bound = 1.0;
    while terms < 14 && bound >= f64::EPSILON / 16.0 {
        terms += 1;
        bound *= theta / f64::from(terms + 1);
    }
    // E = Σ Xᵏ/k!, g = Σ Xᵏ⁻¹ y / k!, term by term.
    let mut e = Matrix4::identity();
    let mut g = y;
    let mut term = Matrix4::identity();
    for k in 1..=terms {
        term = term * x / f64::from(k);
        e += term;
        if k < terms {
            g += term * y / f64::from(k + 1);
        }
    }
    for _ in 0..squarings {
        g += e * g;
        e *= e;
    }
    (e, g)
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

    /// The paper's A and B (eq. 4 with Table 1).
    fn paper_model() -> (Matrix4<f64>, Vector4<f64>) {
        #[rustfmt::skip]
        let a = Matrix4::new(
            0.0, 1.0, 0.0, 0.0,
            140.0 / 27.0, 0.0, 0.0, 0.0,
            0.0, 0.0, 0.0, 1.0,
            -80.0 / 27.0, 0.0, 0.0, 0.0,
        );
        (a, Vector4::new(0.0, -23.0 / 108.0, 0.0, 11.0 / 27.0))
    }

    /// A repeatable uniform number in [0, 1).
    struct Lcg(u64);

    impl Lcg {
        fn unit(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    /// Runs a controller-like stream of predictions and commands through the chunked predictor
    /// and through the per-interval recursion; returns the largest relative difference.
    ///
    /// With `jitter`, commands are issued 0–45 % of a period after their grid instant and the
    /// measurement is up to half a period old; now and then it is not renewed for a few steps or
    /// is three periods old. The ring wraps twice.
    fn largest_difference(delay_ns: TimeNs, period_ns: TimeNs, jitter: bool, chunk_len: Option<usize>) -> f64 {
        let (a, b) = paper_model();
        let age_ns = 3 * period_ns;
        let capacity = ((delay_ns + age_ns) / period_ns) as usize + 4;
        let window = (delay_ns / period_ns) as usize;
        let mut p = Predictor::new(a, b, delay_ns, capacity).with_chunk_len(chunk_len.unwrap_or(window / 4));
        let mut rng = Lcg(delay_ns ^ period_ns.rotate_left(17) ^ u64::from(jitter));
        let stride = if window > 1_000 { window / 4 } else { 1 };
        let mut sampled_ns = 0;
        let mut worst: f64 = 0.0;
        for k in 0..(2 * capacity + 100) as u64 {
            let grid = k * period_ns + age_ns;
            let now = if jitter {
                grid + (0.45 * rng.unit() * period_ns as f64) as u64
            } else {
                grid
            };
            let renew = !jitter || rng.unit() > 0.05;
            if renew {
                sampled_ns = if !jitter {
                    grid
                } else if rng.unit() < 0.02 {
                    grid - age_ns
                } else {
                    grid - (0.5 * rng.unit() * period_ns as f64) as u64
                };
            }
            let phase = 0.01 * k as f64;
            let x = Vector4::new(0.1 * phase.sin(), 0.5 * phase.cos(), 2.0 * phase.sin(), -1.0);
            let acts_at = now + delay_ns;
            let got = p.predict(&x, sampled_ns, acts_at);
            if (k as usize).is_multiple_of(stride) || k as usize + 1 == 2 * capacity + 100 {
                let want = p.predict_per_interval(&x, sampled_ns, acts_at);
                assert_eq!(got.horizon_ns, want.horizon_ns);
                assert_eq!(got.history_covered, want.history_covered);
                let error = (got.state - want.state).amax() / want.state.amax();
                worst = worst.max(error);
            }
            let torque = if rng.unit() < 0.5 { 7.0 } else { -7.0 } + 2.0 * phase.sin();
            p.record(IssuedCommand {
                issued_ns: now,
                torque_nm: torque,
            });
        }
        worst
    }

    #[test]
    fn chunked_prediction_equals_the_per_interval_recursion() {
        // τ from 0 to 1 s (one off the period), periods 0.1 ms to 10 ms, on and off the grid.
        for delay_ns in [0, 350_000, 10_000_000, 100_000_000, 1_000_000_000] {
            for period_ns in [100_000, 1_000_000, 10_000_000] {
                for jitter in [false, true] {
                    if delay_ns == 1_000_000_000 && period_ns == 100_000 && !jitter {
                        continue; // the jittered case below covers this horizon; debug builds are slow
                    }
                    let worst = largest_difference(delay_ns, period_ns, jitter, None);
                    assert!(
                        worst < 1e-12,
                        "τ = {delay_ns} ns, period {period_ns} ns, jitter {jitter}: relative difference {worst:e}"
                    );
                }
            }
        }
    }

    /// X at `to_ns` from `x` at `from_ns` under Ẋ = A X + B u, u the torque of the newest of
    /// `acting` (acting instant, torque) that acts by then (0 before the first): RK4 in steps of
    /// at most 10 µs, split at every acting instant. Independent of the predictor's algebra.
    fn fine_integration(
        a: &Matrix4<f64>,
        b: &Vector4<f64>,
        acting: &[(TimeNs, f64)],
        x: Vector4<f64>,
        from_ns: TimeNs,
        to_ns: TimeNs,
    ) -> Vector4<f64> {
        let held = |t: TimeNs| acting.iter().rev().find(|(at, _)| *at <= t).map_or(0.0, |(_, u)| *u);
        let f = |x: &Vector4<f64>, u: f64| a * x + b * u;
        let (mut x, mut t) = (x, from_ns);
        while t < to_ns {
            let next_switch = acting.iter().map(|(at, _)| *at).find(|at| *at > t).unwrap_or(to_ns);
            let end = next_switch.min(to_ns);
            let u = held(t);
            let steps = (end - t).div_ceil(10_000).max(1);
            let h = twip_shared_types::ns_to_seconds(end - t) / steps as f64;
            for _ in 0..steps {
                let k1 = f(&x, u);
                let k2 = f(&(x + k1 * (h / 2.0)), u);
                let k3 = f(&(x + k2 * (h / 2.0)), u);
                let k4 = f(&(x + k3 * h), u);
                x += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
            }
            t = end;
        }
        x
    }

    #[test]
    fn samples_arriving_with_jitter_are_predicted_exactly() {
        // `controller.trigger = "sample"`: a step per sample as it arrives. Samples 0.6–1.4 ms
        // apart (a 1 ms nominal rate), now and then one lost (a 2–3 ms gap), each step issued
        // 20–400 µs after its sample: the prediction from the sample's own instant to the
        // command's acting instant equals a fine integration of the model under the commands
        // held, whatever the spacing.
        let (a, b) = paper_model();
        for delay_ns in [0, 2_500_000, 30_000_000] {
            let mut p = Predictor::new(a, b, delay_ns, (delay_ns / 600_000) as usize + 64).with_chunk_len(4);
            let mut rng = Lcg(delay_ns ^ 0x5eed);
            let mut acting: Vec<(TimeNs, f64)> = Vec::new();
            let mut sampled_ns: TimeNs = 1_000_000_000;
            let mut worst: f64 = 0.0;
            for k in 0..240u64 {
                let gap = if rng.unit() < 0.03 {
                    2.0 + rng.unit()
                } else {
                    0.6 + 0.8 * rng.unit()
                };
                sampled_ns += (gap * 1e6) as u64;
                let issued_ns = sampled_ns + 20_000 + (380_000.0 * rng.unit()) as u64;
                let acts_at = issued_ns + delay_ns;
                let phase = 0.013 * k as f64;
                let x = Vector4::new(0.1 * phase.sin(), 0.4 * phase.cos(), 1.5 * phase.sin(), -0.7);
                let got = p.predict(&x, sampled_ns, acts_at);
                assert!(got.history_covered);
                assert_eq!(got.horizon_ns, acts_at - sampled_ns);
                if k % 3 == 0 {
                    let want = fine_integration(&a, &b, &acting, x, sampled_ns, acts_at);
                    worst = worst.max((got.state - want).amax() / want.amax());
                }
                let torque = if rng.unit() < 0.5 { 6.0 } else { -6.0 } + phase.cos();
                p.record(IssuedCommand {
                    issued_ns,
                    torque_nm: torque,
                });
                acting.push((acts_at, torque));
            }
            assert!(
                worst < 1e-10,
                "τ = {delay_ns} ns: relative difference {worst:e} from the fine integration"
            );
        }
    }

    #[test]
    fn every_chunk_length_gives_the_same_prediction() {
        // 1 (no grouping), uneven ones, and longer than the horizon (one step per interval).
        for chunk_len in [1, 2, 7, 10, 40, 200] {
            let worst = largest_difference(40_000_000, 1_000_000, true, Some(chunk_len));
            assert!(worst < 1e-12, "chunks of {chunk_len}: relative difference {worst:e}");
        }
    }

    #[test]
    fn ring_keeps_the_newest_commands_in_order() {
        let (a, b) = double_integrator();
        let mut p = Predictor::new(a, b, 0, 3);
        for k in 0..5u64 {
            p.record(IssuedCommand {
                issued_ns: k,
                torque_nm: k as f64,
            });
        }
        let got: Vec<u64> = p.commands().map(|c| c.issued_ns).collect();
        assert_eq!(got, vec![2, 3, 4]);
        assert_eq!(p.len(), 3);
        assert!(p.has_dropped());
    }

    #[test]
    fn prediction_over_held_commands_is_exact() {
        // Delay 2.5 ms (not a whole number of 1 ms periods), measurement 0.3 ms old.
        let (a, b) = double_integrator();
        let delay = 2_500_000;
        for chunk_len in [1, 2, 3, 16] {
            let mut p = Predictor::new(a, b, delay, 16).with_chunk_len(chunk_len);
            for (k, u) in [(0u64, 1.0), (1, -2.0), (2, 0.5), (3, 3.0)] {
                p.record(IssuedCommand {
                    issued_ns: k * 1_000_000,
                    torque_nm: u,
                });
            }
            let sampled = 3_700_000;
            let acts_at = 4_000_000 + delay; // the command issued at 4 ms acts at 6.5 ms
            let x0 = Vector4::new(0.1, -0.2, 0.3, 0.4);
            for pred in [
                p.predict(&x0, sampled, acts_at),
                p.predict_per_interval(&x0, sampled, acts_at),
            ] {
                check_exact(&pred, acts_at - sampled);
            }
        }
    }

    fn check_exact(pred: &Prediction, horizon_ns: TimeNs) {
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
        assert_eq!(pred.horizon_ns, horizon_ns);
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
    fn interval_exponential_matches_pade_over_many_scales() {
        // nalgebra's Padé exponential of the 5 × 5 augmented matrix as the independent reference.
        let (a, b) = paper_model();
        for length_ns in [1, 777, 100_000, 1_000_000, 10_000_000, 123_456_789, 2_000_000_000] {
            let delta = twip_shared_types::ns_to_seconds(length_ns);
            let mut m = nalgebra::SMatrix::<f64, 5, 5>::zeros();
            m.fixed_view_mut::<4, 4>(0, 0).copy_from(&(a * delta));
            m.fixed_view_mut::<4, 1>(0, 4).copy_from(&(b * delta));
            let reference = m.exp();
            let (e, g) = interval_exponential(&a, &b, length_ns);
            let e_ref = reference.fixed_view::<4, 4>(0, 0).into_owned();
            let g_ref = reference.fixed_view::<4, 1>(0, 4).into_owned();
            let e_error = (e - e_ref).norm() / e_ref.norm();
            let g_error = (g - g_ref).norm() / g_ref.norm();
            assert!(e_error < 1e-13, "δ = {length_ns} ns: e^(Aδ) relative error {e_error:e}");
            assert!(g_error < 1e-13, "δ = {length_ns} ns: Γ(δ) relative error {g_error:e}");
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
