//! `controller.trigger = "sample"`: the arithmetic of a loop paced by the state samples, pure.
//!
//! Each cycle is one sample's arrival. Its [`Tick`] is that of a deadline loop whose deadline is
//! the instant the sample was published: the lateness is the controller's reaction (transport
//! and wake-up), the period the time between samples as they reached it (their jitter), the
//! skipped cycles the samples that were superseded before a step used them (the controller
//! did not keep up: a miss, as a skipped deadline is); the sample periods that passed without
//! any sample are the plant's (or the device's), counted apart.

use twip_runtime::Tick;

/// The tick of a cycle woken at `woke_ns` by a sample published at `published_ns` (`None`:
/// woken without one, by a stop or the watchdog), after `accepted` new samples arrived.
pub(crate) fn sample_tick(index: u64, published_ns: Option<u64>, woke_ns: u64, accepted: u64) -> Tick {
    let deadline_ns = published_ns.map_or(woke_ns, |p| p.min(woke_ns));
    Tick {
        index,
        deadline_ns,
        woke_ns,
        lateness_ns: woke_ns - deadline_ns,
        skipped: accepted.saturating_sub(1),
    }
}

/// Whole sample periods of `nominal_ns` that passed between two consecutive samples taken at
/// `previous_ns` and `sampled_ns` without a sample of their own (a gap of 1.5 periods or more
/// misses one). Jitter within half a period misses none.
pub(crate) fn missed_periods(previous_ns: u64, sampled_ns: u64, nominal_ns: u64) -> u64 {
    if nominal_ns == 0 {
        return 0;
    }
    let gap = sampled_ns.saturating_sub(previous_ns);
    (gap.saturating_add(nominal_ns / 2) / nominal_ns).saturating_sub(1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sample_tick_is_late_by_the_reaction_and_skips_the_superseded_samples() {
        let t = sample_tick(7, Some(1_000_000), 1_030_000, 1);
        assert_eq!(
            (t.index, t.deadline_ns, t.lateness_ns, t.skipped),
            (7, 1_000_000, 30_000, 0)
        );
        // Three arrived while the controller was busy: two were never stepped on.
        assert_eq!(sample_tick(8, Some(2_000_000), 2_500_000, 3).skipped, 2);
        // A stamp after the wake-up (another clock's) is not a negative lateness.
        assert_eq!(sample_tick(9, Some(5_000), 4_000, 1).lateness_ns, 0);
        // Woken without a sample (a stop, the watchdog): on time, nothing skipped.
        let idle = sample_tick(10, None, 9_000, 0);
        assert_eq!((idle.deadline_ns, idle.lateness_ns, idle.skipped), (9_000, 0, 0));
    }

    #[test]
    fn only_whole_sample_periods_without_a_sample_are_missed() {
        let p = 1_000_000;
        assert_eq!(missed_periods(0, p, p), 0);
        assert_eq!(missed_periods(0, p + p / 3, p), 0, "jitter is not a miss");
        assert_eq!(missed_periods(0, p / 2, p), 0, "an early sample misses none");
        assert_eq!(missed_periods(0, 3 * p / 2, p), 1);
        assert_eq!(missed_periods(0, 5 * p, p), 4);
        assert_eq!(missed_periods(5 * p, p, p), 0, "out of order: none");
        assert_eq!(missed_periods(0, u64::MAX, 0), 0);
    }
}
