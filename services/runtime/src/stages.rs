//! Per-stage timing of a loop's cycles, and a bounded trace of the first cycles' stages.
//!
//! A cycle runs from one wake-up to the next. The loop marks the end of each stage with an
//! instant it read anyway (or one read at the boundary); whatever lies between the last mark and
//! the next wake-up is the last stage, the idle time. So the stages of every cycle add up to it
//! exactly: the durations telescope ([`StageTimer::begin`] closes the previous cycle at the new
//! wake-up). Each stage has its own [`LatencyStats`], recorded once per cycle (0 for a stage the
//! cycle did not reach), so every stage's count is the number of closed cycles.
//!
//! I/O-free: every instant comes in as an argument. Nothing allocates after [`StageTimer::new`].

use crate::stats::LatencyStats;
use twip_shared_types::payload::{LatencySummary, MAX_STAGES, StageSet};

/// The most cycles a trace holds, whatever `rig.trace_s` and the period ask for: 1 000 000
/// cycles of 40 bytes (40 MB; 60 s of a 1 kHz loop take 2.4 MB).
pub const MAX_TRACE_CYCLES: usize = 1_000_000;

/// One traced cycle: its wake-up and its stages' durations (ns, clamped to `u32::MAX`: 4.3 s).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TracedCycle {
    /// The wake-up, CLOCK_MONOTONIC ns.
    pub woke_ns: u64,
    /// Each stage's duration in [`StageSet::names`] order; stage `i` starts where `i − 1` ended.
    pub durations_ns: [u32; MAX_STAGES],
}

/// The stages of the cycles in progress, their statistics and the trace.
#[derive(Clone, Debug)]
pub struct StageTimer {
    set: StageSet,
    count: usize,
    /// The open cycle's wake-up and the last boundary marked in it; `None` before the first.
    open: Option<(u64, u64)>,
    current: [u64; MAX_STAGES],
    stats: Vec<LatencyStats>,
    trace: Vec<TracedCycle>,
    /// Cycles woken before this instant are traced (set at the first wake-up).
    trace_until_ns: u64,
    trace_ns: u64,
}

impl StageTimer {
    /// The stages of `set`'s loop, tracing the cycles of the first `trace_ns` after the first
    /// wake-up (0: none), at most `trace_ns / period_ns` + 16 of them and [`MAX_TRACE_CYCLES`].
    /// Allocates everything it will ever use.
    pub fn new(set: StageSet, trace_ns: u64, period_ns: u64) -> Self {
        let count = set.names().len().min(MAX_STAGES);
        let capacity = match trace_ns {
            0 => 0,
            _ => usize::try_from(trace_ns / period_ns.max(1))
                .unwrap_or(MAX_TRACE_CYCLES)
                .saturating_add(16)
                .min(MAX_TRACE_CYCLES),
        };
        // Written once here, so its pages are resident (and locked with the rest) before the
        // loop first touches them: no page fault in a traced cycle.
        let mut trace = vec![TracedCycle::default(); capacity];
        trace.clear();
        Self {
            set,
            count,
            open: None,
            current: [0; MAX_STAGES],
            stats: (0..count).map(|_| LatencyStats::new()).collect(),
            trace,
            trace_until_ns: 0,
            trace_ns,
        }
    }

    /// Which loop's stages these are.
    pub fn set(&self) -> StageSet {
        self.set
    }

    /// A wake-up at `woke_ns`: the previous cycle (if any) ends here, its rest idle time.
    pub fn begin(&mut self, woke_ns: u64) {
        self.close(woke_ns);
        if self.trace_until_ns == 0 {
            self.trace_until_ns = woke_ns.saturating_add(self.trace_ns);
        }
        self.open = Some((woke_ns, woke_ns));
    }

    /// Stage `stage` of the open cycle ended at `now_ns` (what lay between the previous mark and
    /// now is booked to it). Ignored outside a cycle and for a stage beyond the set's; an instant
    /// before the previous mark books nothing.
    pub fn mark(&mut self, stage: usize, now_ns: u64) {
        let Some((_, last)) = self.open.as_mut() else {
            return;
        };
        if stage >= self.count {
            return;
        }
        self.current[stage] = self.current[stage].saturating_add(now_ns.saturating_sub(*last));
        *last = (*last).max(now_ns);
    }

    /// The run ends at `end_ns`: the open cycle closes there (as the next wake-up would).
    pub fn finish(&mut self, end_ns: u64) {
        self.close(end_ns);
    }

    /// Books the open cycle, ended at `end_ns`: the time since its last mark to the idle stage,
    /// every stage's duration into its statistics and (while tracing) the trace.
    fn close(&mut self, end_ns: u64) {
        let Some((woke_ns, last)) = self.open.take() else {
            return;
        };
        let idle = self.count - 1;
        self.current[idle] = self.current[idle].saturating_add(end_ns.saturating_sub(last));
        let mut traced = TracedCycle {
            woke_ns,
            ..TracedCycle::default()
        };
        for (i, (stats, d)) in self.stats.iter_mut().zip(self.current.iter_mut()).enumerate() {
            stats.record(*d);
            traced.durations_ns[i] = u32::try_from(*d).unwrap_or(u32::MAX);
            *d = 0;
        }
        if woke_ns < self.trace_until_ns && self.trace.len() < self.trace.capacity() {
            self.trace.push(traced);
        }
    }

    /// Each stage's summary, in order, the unused slots empty.
    pub fn summaries(&self) -> [LatencySummary; MAX_STAGES] {
        let mut out = [LatencySummary::default(); MAX_STAGES];
        for (slot, stats) in out.iter_mut().zip(&self.stats) {
            *slot = stats.summary();
        }
        out
    }

    /// The stages in use.
    pub fn count(&self) -> usize {
        self.count
    }

    /// Stage `i`'s statistics.
    pub fn stats(&self, i: usize) -> Option<&LatencyStats> {
        self.stats.get(i)
    }

    /// The traced cycles, oldest first.
    pub fn trace(&self) -> &[TracedCycle] {
        &self.trace
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn the_stages_of_a_cycle_add_up_to_it_and_the_rest_is_idle() {
        let mut t = StageTimer::new(StageSet::Controller, 10 * MS, MS);
        t.begin(100);
        t.mark(0, 130); // wait 30
        t.mark(1, 180); // compute 50
        t.mark(2, 185); // publish 5
        t.mark(3, 190); // book 5
        t.begin(1_100); // idle 910
        let cycle = t.trace()[0];
        assert_eq!(cycle.woke_ns, 100);
        assert_eq!(&cycle.durations_ns[..5], &[30, 50, 5, 5, 910]);
        assert_eq!(
            cycle.durations_ns[..5].iter().map(|d| u64::from(*d)).sum::<u64>(),
            1_000
        );
        // An unreached stage is a 0 of its own: every stage counts every closed cycle.
        t.mark(1, 1_400);
        t.finish(2_100);
        let s = t.summaries();
        assert_eq!(&t.trace()[1].durations_ns[..5], &[0, 300, 0, 0, 700]);
        assert!(s[..5].iter().all(|l| l.count == 2));
        assert_eq!((s[1].min_ns, s[1].max_ns), (50, 300));
        assert_eq!(s[5], LatencySummary::default());
    }

    #[test]
    fn marks_outside_a_cycle_or_beyond_the_set_book_nothing() {
        let mut t = StageTimer::new(StageSet::Controller, 0, MS);
        t.mark(0, 50);
        t.begin(100);
        t.mark(7, 150);
        t.mark(0, 90); // before the wake-up: nothing
        t.finish(200);
        let s = t.summaries();
        assert_eq!((s[0].max_ns, s[4].max_ns), (0, 100));
        assert!(t.trace().is_empty(), "no trace asked for");
        t.finish(300); // nothing open: nothing booked
        assert_eq!(t.summaries()[4].count, 1);
    }

    #[test]
    fn the_trace_is_bounded_by_its_time_and_its_capacity() {
        let mut t = StageTimer::new(StageSet::Plant, 5 * MS, MS);
        for k in 0..100 {
            t.begin(k * MS);
        }
        // Woken before 5 ms after the first wake-up: cycles 0..=4.
        assert_eq!(t.trace().len(), 5);
        let capacity = t.trace.capacity();
        assert!(capacity <= 5 + 16);
        let mut dense = StageTimer::new(StageSet::Plant, 5 * MS, MS);
        for k in 0..1_000 {
            dense.begin(k * 1_000);
        }
        assert_eq!(dense.trace().len(), capacity, "never beyond what was allocated");
        assert_eq!(
            StageTimer::new(StageSet::Plant, u64::MAX, 1).trace.capacity(),
            MAX_TRACE_CYCLES
        );
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(
            std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(512)
        ))]

        /// Any cycles, any marks in any order, non-decreasing instants: each cycle's stages add
        /// up to the time from its wake-up to the next, and every stage counts every cycle.
        #[test]
        fn the_stages_always_add_up_to_the_cycle(
            cycles in proptest::collection::vec(
                (0u64..5_000_000, proptest::collection::vec((0usize..10, 0u64..2_000_000), 0..12)),
                1..40,
            )
        ) {
            let mut t = StageTimer::new(StageSet::Bridge, u64::MAX / 4, 1);
            let mut now = 1u64;
            let mut wakes = Vec::new();
            for (gap, marks) in &cycles {
                t.begin(now);
                wakes.push(now);
                let mut at = now;
                for (stage, step) in marks {
                    at += step;
                    t.mark(*stage, at);
                }
                now = at + gap;
            }
            t.finish(now);
            wakes.push(now);
            prop_assert_eq!(t.trace().len(), cycles.len());
            for (cycle, span) in t.trace().iter().zip(wakes.windows(2)) {
                let sum: u64 = cycle.durations_ns.iter().map(|d| u64::from(*d)).sum();
                prop_assert_eq!(cycle.woke_ns, span[0]);
                prop_assert_eq!(sum, span[1] - span[0]);
            }
            let s = t.summaries();
            for l in &s[..t.count()] {
                prop_assert_eq!(l.count, cycles.len() as u64);
            }
        }
    }
}
