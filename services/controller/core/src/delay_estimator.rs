//! An online estimate of the actual input delay from when commands really acted.
//!
//! The plant reports, with its state samples, the newest command that started acting: its
//! stamp and its acting instant. Each new report is one observation d = acting − issued of the
//! delay τ that the predictor of Theorem 1 must bridge. [`DelayEstimator`] keeps the last `N`
//! observations and estimates τ by their **median**.
//!
//! Why the median of a window:
//! - *outliers*: a latency spike, a command that acted late because its frame was late, or a
//!   stale report move a mean by spike / N each, but a median not at all as long as fewer than
//!   half of the window are outliers (breakdown point 50 %). With k < N/2 outliers the median
//!   stays between the clean observations' order statistics of rank ⌈N/2⌉ − k and ⌈N/2⌉ + k
//!   (tested below);
//! - *jitter*: for N independent draws around τ the median's standard error is about
//!   1.2533 σ/√N for a normal jitter of σ and w/(2√N) for a uniform one of width w: 0.13 σ at
//!   the default N = 101;
//! - *a constant delay* is returned exactly (every observation is the same integer);
//! - *a lost sample* removes one observation; duplicates (the same newest command reported by
//!   several samples) and reports older than the last one are ignored;
//! - *drift*: for a delay that ramps at r s/s, the window of one command per period P is
//!   monotone, so its median is exactly the delay of the command issued (N − 1)/2 commands
//!   before the newest reported one: a lag of r (N − 1) P / 2 behind the newest report, and
//!   r (τ + reporting latency) more behind the delay of a command issued now;
//! - it costs O(N) per observation without allocating (a ring and a sorted copy, both sized
//!   once).
//!
//! An EWMA of the median would smooth the sliding median's rank steps further but add its own
//! lag; the window alone keeps the drift lag stated and testable.

use twip_shared_types::TimeNs;

/// The windowed median of the last observed delays.
#[derive(Clone, Debug)]
pub struct DelayEstimator {
    /// N.
    window: usize,
    /// The last observations in arrival order (a ring of N).
    ring: Vec<TimeNs>,
    /// The same observations, sorted.
    sorted: Vec<TimeNs>,
    /// Where the next observation goes in the ring.
    head: usize,
    /// The stamp of the newest accepted report.
    last_issued_ns: Option<TimeNs>,
    accepted: u64,
    ignored: u64,
}

impl DelayEstimator {
    /// An estimator over the last `window` observations (at least 1).
    pub fn new(window: usize) -> Self {
        let window = window.max(1);
        Self {
            window,
            ring: Vec::with_capacity(window),
            sorted: Vec::with_capacity(window),
            head: 0,
            last_issued_ns: None,
            accepted: 0,
            ignored: 0,
        }
    }

    /// The window's length N.
    pub fn window(&self) -> usize {
        self.window
    }

    /// Notes that the command stamped `issued_ns` started acting at `acting_ns`. Returns true
    /// when it is a new observation (a newer command than the last one noted, acting at or after
    /// its stamp). Never allocates.
    pub fn observe(&mut self, issued_ns: TimeNs, acting_ns: TimeNs) -> bool {
        if acting_ns < issued_ns || self.last_issued_ns.is_some_and(|last| issued_ns <= last) {
            self.ignored += 1;
            return false;
        }
        self.last_issued_ns = Some(issued_ns);
        self.accepted += 1;
        let delay = acting_ns - issued_ns;
        if self.ring.len() < self.window {
            self.ring.push(delay);
        } else {
            let oldest = std::mem::replace(&mut self.ring[self.head], delay);
            // The oldest value is in the sorted copy: remove one instance of it.
            if let Ok(at) = self.sorted.binary_search(&oldest) {
                self.sorted.remove(at);
            }
        }
        self.head = (self.head + 1) % self.window;
        let at = self.sorted.partition_point(|&d| d < delay);
        self.sorted.insert(at, delay);
        true
    }

    /// The median of the window, ns (the mean of the two middle values for an even count);
    /// `None` before the first observation.
    pub fn estimate_ns(&self) -> Option<TimeNs> {
        let n = self.sorted.len();
        if n == 0 {
            return None;
        }
        let upper = self.sorted[n / 2];
        if n % 2 == 1 {
            Some(upper)
        } else {
            let lower = self.sorted[n / 2 - 1];
            Some(lower + (upper - lower) / 2)
        }
    }

    /// Observations held now (up to the window's length).
    pub fn len(&self) -> usize {
        self.sorted.len()
    }

    /// True before the first observation.
    pub fn is_empty(&self) -> bool {
        self.sorted.is_empty()
    }

    /// Observations accepted so far.
    pub fn accepted(&self) -> u64 {
        self.accepted
    }

    /// Reports ignored so far (repeats of the newest command, older reports, acting before
    /// the stamp).
    pub fn ignored(&self) -> u64 {
        self.ignored
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: TimeNs = 1_000_000;

    /// A small seeded generator (SplitMix64), independent of the plant's.
    struct Draws(u64);

    impl Draws {
        fn unit(&mut self) -> f64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        }

        fn normal(&mut self) -> f64 {
            let (u1, u2) = (1.0 - self.unit(), self.unit());
            (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
        }
    }

    #[test]
    fn a_constant_delay_is_estimated_exactly_from_the_first_report() {
        let mut e = DelayEstimator::new(101);
        assert_eq!(e.estimate_ns(), None);
        for k in 0..500 {
            assert!(e.observe(k * MS, k * MS + 20 * MS));
            assert_eq!(e.estimate_ns(), Some(20 * MS));
        }
        assert_eq!(e.len(), 101);
    }

    #[test]
    fn repeats_older_reports_and_acausal_ones_are_ignored() {
        let mut e = DelayEstimator::new(5);
        assert!(e.observe(10 * MS, 20 * MS));
        assert!(!e.observe(10 * MS, 20 * MS), "the same command reported again");
        assert!(!e.observe(9 * MS, 30 * MS), "an older command");
        assert!(!e.observe(12 * MS, 11 * MS), "acting before its stamp");
        // A lost report (13 ms never arrives) is just one observation fewer.
        assert!(e.observe(14 * MS, 24 * MS));
        assert_eq!((e.accepted(), e.ignored(), e.estimate_ns()), (2, 3, Some(10 * MS)));
    }

    #[test]
    fn the_median_ignores_fewer_than_half_outliers_and_stays_within_the_rank_bound() {
        // 21 observations of 20 ms, then spikes of +50 ms among them: up to 10 in a window of 21
        // leave the median at 20 ms exactly; 11 move it.
        for spikes in 0..=11usize {
            let mut e = DelayEstimator::new(21);
            for k in 0..21u64 {
                let spike = (k as usize) < spikes;
                let d = if spike { 70 * MS } else { 20 * MS };
                e.observe(k * MS, k * MS + d);
            }
            let got = e.estimate_ns();
            if spikes <= 10 {
                assert_eq!(got, Some(20 * MS), "{spikes} spikes");
            } else {
                assert_eq!(got, Some(70 * MS), "{spikes} spikes: past the breakdown point");
            }
        }
        // Jittered clean values with k outliers: the median lies between the clean values' order
        // statistics of rank m − k and m + k (m the middle rank, 0-based (N − 1)/2).
        let n = 101usize;
        let mut draws = Draws(11);
        for k in [0usize, 5, 20, 50] {
            let mut e = DelayEstimator::new(n);
            let mut clean = Vec::new();
            for i in 0..n as u64 {
                let d = (20e6 + draws.normal() * 1e6).round() as TimeNs;
                if (i as usize) < k {
                    e.observe(i * MS, i * MS + d + 200 * MS);
                } else {
                    clean.push(d);
                    e.observe(i * MS, i * MS + d);
                }
            }
            clean.sort_unstable();
            let got = e.estimate_ns().unwrap_or(0);
            // Among N with k high outliers the median is the clean rank m of N − k values' list:
            // within [clean[m − k], clean[min(m, len−1)]] ⊂ the stated band.
            let m = (n - 1) / 2;
            let lo = clean[m.saturating_sub(k)];
            let hi = clean[(m + k).min(clean.len() - 1)];
            assert!(lo <= got && got <= hi, "{k} outliers: {got} not in [{lo}, {hi}]");
        }
    }

    #[test]
    fn jitter_is_averaged_to_the_median_standard_error() {
        // Normal σ = 1 ms: the median of 101 has a standard error of 1.2533 σ/√101 = 0.125 ms;
        // uniform width 2 ms: w/(2√101) = 0.0995 ms. Every estimate after the window fills is
        // within 4.5 standard errors of τ over 5 000 commands (the sliding windows overlap, so
        // far fewer than 5 000 independent chances).
        let n = 101;
        type Draw = fn(&mut Draws) -> f64;
        let cases: [(&str, f64, Draw); 2] = [
            ("normal", 1.2533 * 1e6 / (n as f64).sqrt(), |d| d.normal() * 1e6),
            ("uniform", 2e6 / (2.0 * (n as f64).sqrt()), |d| (d.unit() - 0.5) * 2e6),
        ];
        for (name, standard_error, draw) in cases {
            let mut draws = Draws(3);
            let mut e = DelayEstimator::new(n);
            let mut worst: f64 = 0.0;
            for k in 0..5_000u64 {
                let d = (20e6 + draw(&mut draws)).round() as TimeNs;
                e.observe(k * MS, k * MS + d);
                if k >= n as u64 {
                    let err = (e.estimate_ns().unwrap_or(0) as f64 - 20e6).abs();
                    worst = worst.max(err);
                }
            }
            assert!(
                worst < 4.5 * standard_error,
                "{name}: worst error {worst} ns against 4.5 × {standard_error} ns"
            );
            // ...and it does average: a single draw is off by σ-sized amounts far more often.
            assert!(worst > 0.0, "{name}");
        }
    }

    #[test]
    fn a_drifting_delay_is_tracked_with_half_a_window_of_lag() {
        // τ = 10 ms + 0.002 · t (ramp of 2 µs per 1 ms command): the median of the window is the
        // delay of the command (N − 1)/2 = 50 before the newest, 100 µs below the newest delay.
        let mut e = DelayEstimator::new(101);
        for k in 0..1_000u64 {
            let delay = 10 * MS + 2_000 * k;
            e.observe(k * MS, k * MS + delay);
            if k >= 100 {
                assert_eq!(e.estimate_ns(), Some(10 * MS + 2_000 * (k - 50)), "k = {k}");
                let lag = 10 * MS + 2_000 * k - e.estimate_ns().unwrap_or(0);
                assert_eq!(lag, 100_000, "r (N − 1) P / 2 = 0.002 × 50 ms");
            }
        }
    }
}
