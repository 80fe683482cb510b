//! `controller.trigger = "sample"`: the arithmetic of a loop paced by the state samples, pure.
//!
//! Each cycle is one sample's arrival. Its [`Tick`] is that of a deadline loop whose deadline is
//! the instant the sample was published: the lateness is the controller's reaction (transport
//! and wake-up), the period the time between samples as they reached it (their jitter), the
//! skipped cycles the samples that were superseded before a step used them (the controller
//! did not keep up: a miss, as a skipped deadline is). A sample that does not come gives stale
//! cycles at the nominal pace, on the newest sample, as the clock's loop has: the plant's (or
//! the device's) lateness, not a miss, and a silent plant is still found by the watchdog.

use twip_runtime::Tick;

/// The tick of a cycle woken at `woke_ns` by a sample published at `published_ns` (`None`:
/// woken without one: a late sample, a stop), after `accepted` new samples arrived.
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

/// When a cycle at `now_ns` gives up waiting for the next sample of a `nominal_ns` rate and
/// runs on the newest one instead: half a period of jitter after the period when it had a
/// fresh sample, a period after a stale cycle (the clock's pace while the samples are late).
pub(crate) fn next_due_ns(now_ns: u64, nominal_ns: u64, fresh: bool) -> u64 {
    let wait = if fresh { nominal_ns + nominal_ns / 2 } else { nominal_ns };
    now_ns.saturating_add(wait)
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
        // Woken without a sample (a late one, a stop): on time, nothing skipped.
        let idle = sample_tick(10, None, 9_000, 0);
        assert_eq!((idle.deadline_ns, idle.lateness_ns, idle.skipped), (9_000, 0, 0));
    }

    #[test]
    fn late_samples_give_stale_cycles_at_the_nominal_pace() {
        let p = 1_000_000;
        // After a fresh sample the next may be up to half a period late (jitter)…
        assert_eq!(next_due_ns(10 * p, p, true), 11 * p + p / 2);
        // …after that, one stale cycle per period: a gap of five periods gives four.
        let mut due = next_due_ns(0, p, true);
        let mut stale = 0;
        while due < 5 * p {
            stale += 1;
            due = next_due_ns(due, p, false);
        }
        assert_eq!(stale, 4);
        assert_eq!(next_due_ns(u64::MAX - 1, p, true), u64::MAX);
    }
}
