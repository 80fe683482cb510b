//! The input delay T(t) = u(t − τ) of eq. (4): a command stamped at t acts from t + τ(t).
//!
//! τ is the constant `input_delay_ns` unless a [`DelayVariation`] adds a per-command random
//! jitter (seeded, so a run repeats bit for bit) and a slow linear drift. Commands act in the
//! order issued: an acting instant never precedes the previous command's, nor its own stamp.

use std::collections::VecDeque;
use twip_shared_types::TimeNs;

/// The random part of τ drawn per command, zero-mean so the configured τ stays the mean.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Jitter {
    /// No jitter: τ exactly (the paper's constant delay).
    #[default]
    None,
    /// Uniform on [−w/2, w/2] for a width w (std w/√12).
    Uniform,
    /// Normal with standard deviation σ (Box–Muller).
    Normal,
    /// Exponential of mean μ, shifted by −μ: a long tail of late commands around the mean.
    Exponential,
}

/// How τ varies over a run: τ_k = τ0 + drift · t_k + jitter_k, clamped ≥ 0.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DelayVariation {
    /// The distribution of the per-command random part.
    pub jitter: Jitter,
    /// Its width (uniform), standard deviation (normal) or mean (exponential), ns.
    pub jitter_ns: f64,
    /// The generator's seed: the same seed gives the same delays.
    pub seed: u64,
    /// The drift of τ, ns of delay per second since the plant's start (s/s).
    pub drift_s_per_s: f64,
}

impl DelayVariation {
    /// True when τ is the constant configured delay (no jitter, no drift).
    pub fn is_constant(&self) -> bool {
        (self.jitter == Jitter::None || self.jitter_ns == 0.0) && self.drift_s_per_s == 0.0
    }

    /// The largest delay above τ0 a run will plausibly see from jitter alone (for sizing), ns.
    pub fn jitter_headroom_ns(&self) -> f64 {
        match self.jitter {
            Jitter::None => 0.0,
            Jitter::Uniform => 0.5 * self.jitter_ns,
            Jitter::Normal | Jitter::Exponential => 8.0 * self.jitter_ns,
        }
    }
}

/// A small seeded generator (SplitMix64) with Box–Muller normals: reproducible jitter (and the
/// fault schedule's sensor noise) without a dependency and without allocating.
#[derive(Clone, Debug)]
pub struct SplitMix64(pub u64);

impl SplitMix64 {
    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in (0, 1].
    pub fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 1.0) / (1u64 << 53) as f64
    }

    /// A standard normal draw (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let (u1, u2) = (self.uniform(), self.uniform());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// One zero-mean draw of `jitter` with scale `scale`.
    fn jitter(&mut self, jitter: Jitter, scale: f64) -> f64 {
        match jitter {
            Jitter::None => 0.0,
            Jitter::Uniform => scale * (self.uniform() - 0.5),
            Jitter::Normal => scale * self.normal(),
            Jitter::Exponential => scale * (-self.uniform().ln() - 1.0),
        }
    }
}

/// A FIFO of commands waiting for their acting instant, and the one acting now.
#[derive(Clone, Debug)]
pub struct DelayLine {
    delay_ns: TimeNs,
    variation: DelayVariation,
    /// The instant drift counts from (the plant's start), ns.
    origin_ns: TimeNs,
    rng: SplitMix64,
    /// (acts at, torque, issued at), in acting order.
    pending: VecDeque<(TimeNs, f64, TimeNs)>,
    /// (issued at, acts at) of the last command queued: the order the next one must keep.
    last_queued: Option<(TimeNs, TimeNs)>,
    acting_nm: f64,
    acting_issued_ns: Option<TimeNs>,
    acting_since_ns: Option<TimeNs>,
    /// (issued at, acting since) of each command that started acting, oldest first, for a shell
    /// to record every achieved delay (two commands may start within one plant step); the
    /// oldest is overwritten when nobody drains it, so it never allocates.
    started: VecDeque<(TimeNs, TimeNs)>,
}

/// How many started commands [`DelayLine::pop_started`] keeps undrained.
const STARTED_KEPT: usize = 64;

impl DelayLine {
    /// A delay line of `delay_ns`, with room for `capacity` pending commands before it allocates.
    pub fn new(delay_ns: TimeNs, capacity: usize) -> Self {
        Self::varying(delay_ns, DelayVariation::default(), 0, capacity)
    }

    /// A delay line of mean `delay_ns` varied by `variation`, drift counted from `origin_ns`.
    pub fn varying(delay_ns: TimeNs, variation: DelayVariation, origin_ns: TimeNs, capacity: usize) -> Self {
        Self {
            delay_ns,
            variation,
            origin_ns,
            rng: SplitMix64(variation.seed),
            pending: VecDeque::with_capacity(capacity.max(1)),
            last_queued: None,
            acting_nm: 0.0,
            acting_issued_ns: None,
            acting_since_ns: None,
            started: VecDeque::with_capacity(STARTED_KEPT),
        }
    }

    /// The mean injected delay τ0, ns.
    pub fn delay_ns(&self) -> TimeNs {
        self.delay_ns
    }

    /// The delay variation in force.
    pub fn variation(&self) -> &DelayVariation {
        &self.variation
    }

    /// The delay a command issued at `issued_ns` gets: τ0 + drift · t + jitter, ≥ 0, ns.
    fn draw_delay_ns(&mut self, issued_ns: TimeNs) -> TimeNs {
        let v = self.variation;
        if v.is_constant() {
            return self.delay_ns;
        }
        let since_s = issued_ns.saturating_sub(self.origin_ns) as f64 * 1e-9;
        let drift_ns = v.drift_s_per_s * since_s * 1e9;
        let jitter_ns = self.rng.jitter(v.jitter, v.jitter_ns);
        let delay = (self.delay_ns as f64 + drift_ns + jitter_ns).round();
        if delay.is_finite() && delay > 0.0 {
            delay as TimeNs
        } else {
            0
        }
    }

    /// Queues `torque_nm` issued at `issued_ns`; it acts from `issued_ns + τ` (τ drawn for it).
    ///
    /// Commands must arrive in issue order; one issued earlier than the last queued one replaces
    /// nothing and is dropped (returns false), as a real delay line would not reorder. A later
    /// command whose drawn instant would precede the previous one's acts 1 ns after it instead.
    pub fn push(&mut self, issued_ns: TimeNs, torque_nm: f64) -> bool {
        if self.last_queued.is_some_and(|(issued, _)| issued_ns < issued) {
            return false;
        }
        let mut acts_at = issued_ns.saturating_add(self.draw_delay_ns(issued_ns));
        if let Some((issued, last_acts)) = self.last_queued
            && issued_ns > issued
            && acts_at <= last_acts
        {
            acts_at = last_acts.saturating_add(1);
        }
        self.last_queued = Some((issued_ns, acts_at));
        self.pending.push_back((acts_at, torque_nm, issued_ns));
        true
    }

    /// The torque acting at `t_ns`: the newest command whose acting instant has come.
    ///
    /// Inlined: the plant asks every step and a command starts on few of them.
    #[inline]
    pub fn acting_at(&mut self, t_ns: TimeNs) -> f64 {
        match self.pending.front() {
            Some(&(acts_at, _, _)) if acts_at <= t_ns => self.start_due(t_ns),
            _ => self.acting_nm,
        }
    }

    /// Starts the commands due at `t_ns` ([`Self::acting_at`]'s rarer half).
    fn start_due(&mut self, t_ns: TimeNs) -> f64 {
        while let Some(&(acts_at, torque, issued)) = self.pending.front() {
            if acts_at > t_ns {
                break;
            }
            self.acting_nm = torque;
            self.acting_issued_ns = Some(issued);
            self.acting_since_ns = Some(t_ns);
            self.pending.pop_front();
            if self.started.len() == STARTED_KEPT {
                self.started.pop_front();
            }
            self.started.push_back((issued, t_ns));
        }
        self.acting_nm
    }

    /// The torque that acts at `t_ns` under the commands queued so far, starting none (a query;
    /// [`Self::acting_at`] starts them).
    pub fn torque_at(&self, t_ns: TimeNs) -> f64 {
        self.pending
            .iter()
            .take_while(|&&(acts_at, _, _)| acts_at <= t_ns)
            .last()
            .map_or(self.acting_nm, |&(_, torque, _)| torque)
    }

    /// When the next queued command starts acting, if any is queued.
    pub fn next_acting_ns(&self) -> Option<TimeNs> {
        self.pending.front().map(|&(acts_at, _, _)| acts_at)
    }

    /// Since when the acting command acts: the instant [`Self::acting_at`] first returned it.
    pub fn acting_since_ns(&self) -> Option<TimeNs> {
        self.acting_since_ns
    }

    /// The stamp of the command acting since the last [`Self::acting_at`], if any.
    pub fn acting_issued_ns(&self) -> Option<TimeNs> {
        self.acting_issued_ns
    }

    /// The oldest undrained (issued at, acting since) of the commands that started acting: every
    /// command once, even one overtaken within a step (the last [`STARTED_KEPT`] are kept).
    pub fn pop_started(&mut self) -> Option<(TimeNs, TimeNs)> {
        self.started.pop_front()
    }

    /// Drops every pending command and acts with zero torque from now on (a safe state).
    pub fn clear(&mut self) {
        self.pending.clear();
        self.acting_nm = 0.0;
        self.acting_issued_ns = None;
        self.acting_since_ns = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_command_acts_exactly_tau_later() {
        let mut line = DelayLine::new(10, 4);
        assert!(line.push(0, 1.0));
        assert!(line.push(5, 2.0));
        assert_eq!(line.acting_at(9), 0.0);
        assert_eq!(line.acting_issued_ns(), None);
        assert_eq!(line.acting_at(10), 1.0);
        assert_eq!(line.acting_issued_ns(), Some(0));
        assert_eq!(line.acting_at(14), 1.0);
        assert_eq!(line.acting_at(15), 2.0);
        assert_eq!(line.acting_at(1_000), 2.0);
    }

    #[test]
    fn torque_at_looks_ahead_without_starting_anything() {
        let mut line = DelayLine::new(10, 4);
        assert!(line.push(0, 1.0));
        assert!(line.push(5, 2.0));
        assert_eq!(
            (line.torque_at(9), line.torque_at(10), line.torque_at(99)),
            (0.0, 1.0, 2.0)
        );
        // Nothing started: the first acting_at still starts the first command at its instant.
        assert_eq!(line.pop_started(), None);
        assert_eq!(line.acting_at(12), 1.0);
        assert_eq!(line.pop_started(), Some((0, 12)));
        assert_eq!(line.torque_at(12), 1.0);
        line.clear();
        assert_eq!(line.torque_at(99), 0.0);
    }

    #[test]
    fn out_of_order_commands_are_refused_and_clear_is_safe() {
        let mut line = DelayLine::new(10, 4);
        assert!(line.push(5, 1.0));
        assert!(!line.push(4, 9.0));
        assert_eq!(line.acting_at(20), 1.0);
        line.clear();
        assert_eq!(line.acting_at(30), 0.0);
    }

    fn jittered(jitter: Jitter, jitter_ns: f64, seed: u64) -> DelayLine {
        let variation = DelayVariation {
            jitter,
            jitter_ns,
            seed,
            drift_s_per_s: 0.0,
        };
        DelayLine::varying(10_000_000, variation, 0, 64)
    }

    /// The acting instants of `n` commands issued every 1 ms, drained as they come due.
    fn acting_instants(line: &mut DelayLine, n: u64) -> Vec<(TimeNs, TimeNs)> {
        let mut out = Vec::with_capacity(n as usize);
        for k in 0..n {
            assert!(line.push(k * 1_000_000, k as f64));
            while let Some(acts) = line.next_acting_ns() {
                if acts > k * 1_000_000 {
                    break;
                }
                line.acting_at(acts);
                out.push((line.acting_issued_ns().unwrap_or(0), acts));
            }
        }
        while let Some(acts) = line.next_acting_ns() {
            line.acting_at(acts);
            out.push((line.acting_issued_ns().unwrap_or(0), acts));
        }
        out
    }

    #[test]
    fn jitter_repeats_for_a_seed_and_differs_between_seeds() {
        let a = acting_instants(&mut jittered(Jitter::Normal, 2e6, 7), 500);
        let b = acting_instants(&mut jittered(Jitter::Normal, 2e6, 7), 500);
        let c = acting_instants(&mut jittered(Jitter::Normal, 2e6, 8), 500);
        assert_eq!(a, b);
        assert_ne!(a, c);
    }

    /// Mean and standard deviation of the delays of 20 000 commands every 1 ms with jitter
    /// ≪ the period (so the order clamp never binds): the sample mean is within 4 standard
    /// errors (4 σ/√n) of τ0 and the sample std within 5 % of the distribution's.
    #[test]
    fn achieved_delays_have_the_configured_mean_and_spread() {
        const N: u64 = 20_000;
        // (jitter, scale, the distribution's std): uniform width w → w/√12; exp. mean μ → μ.
        let cases = [
            (Jitter::Uniform, 0.4e6, 0.4e6 / 12f64.sqrt()),
            (Jitter::Normal, 0.1e6, 0.1e6),
            (Jitter::Exponential, 0.1e6, 0.1e6),
        ];
        for (jitter, scale, std) in cases {
            let instants = acting_instants(&mut jittered(jitter, scale, 42), N);
            assert_eq!(instants.len(), N as usize, "{jitter:?}: every command acts");
            let delays: Vec<f64> = instants.iter().map(|&(i, a)| (a - i) as f64).collect();
            let mean = delays.iter().sum::<f64>() / N as f64;
            let var = delays.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / (N - 1) as f64;
            let bound = 4.0 * std / (N as f64).sqrt();
            assert!((mean - 1e7).abs() < bound, "{jitter:?}: mean {mean} ns, bound {bound}");
            assert!((var.sqrt() / std - 1.0).abs() < 0.05, "{jitter:?}: std {}", var.sqrt());
        }
    }

    /// Jitter as wide as τ and the period: draws below zero clamp to the stamp, draws that
    /// would overtake clamp behind the previous command; order and stamps hold throughout.
    #[test]
    fn wide_jitter_never_acts_before_the_stamp_nor_out_of_order() {
        for jitter in [Jitter::Uniform, Jitter::Normal, Jitter::Exponential] {
            let instants = acting_instants(&mut jittered(jitter, 3e7, 3), 5_000);
            assert_eq!(instants.len(), 5_000, "{jitter:?}");
            let mut clamped = 0;
            for (k, w) in instants.windows(2).enumerate() {
                assert_eq!(w[0].0, k as TimeNs * 1_000_000, "{jitter:?}: issue order");
                assert!(w[1].1 > w[0].1, "{jitter:?}: acting order at {k}");
                clamped += usize::from(w[1].1 == w[0].1 + 1);
            }
            assert!(instants.iter().all(|&(i, a)| a >= i), "{jitter:?}: before its stamp");
            assert!(clamped > 0, "{jitter:?}: the order clamp should bind at this width");
            // Every start is kept for a shell to record, overtaken ones too (the last 64).
            let mut line = jittered(jitter, 3e7, 3);
            for k in 0..40 {
                line.push(k * 1_000_000, 0.0);
            }
            line.acting_at(TimeNs::MAX);
            let started: Vec<_> = std::iter::from_fn(|| line.pop_started()).collect();
            assert_eq!(started.len(), 40, "{jitter:?}");
            assert!(started.windows(2).all(|w| w[1].0 > w[0].0), "{jitter:?}");
        }
    }

    #[test]
    fn drift_moves_the_delay_linearly() {
        // τ(t) = 10 ms + 0.002 · t: at t = 1, 2, 3 s the delay is 12, 14, 16 ms to the ns.
        let variation = DelayVariation {
            drift_s_per_s: 0.002,
            ..DelayVariation::default()
        };
        let mut line = DelayLine::varying(10_000_000, variation, 5_000, 4);
        for (t_s, tau_ns) in [(0, 10_000_000), (1, 12_000_000), (2, 14_000_000), (3, 16_000_000)] {
            let issued = 5_000 + t_s * 1_000_000_000;
            assert!(line.push(issued, 1.0));
            assert_eq!(line.next_acting_ns(), Some(issued + tau_ns));
            line.acting_at(issued + tau_ns);
        }
        // A negative drift clamps at zero delay: from 5 s on τ0 − 0.002 · t < 0.
        let variation = DelayVariation {
            drift_s_per_s: -0.002,
            ..DelayVariation::default()
        };
        let mut line = DelayLine::varying(10_000_000, variation, 0, 4);
        assert!(line.push(6_000_000_000, 1.0));
        assert_eq!(line.next_acting_ns(), Some(6_000_000_000));
    }
}
