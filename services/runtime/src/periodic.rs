//! A drift-free periodic loop on absolute deadlines.
//!
//! Deadline number `k` is `first + k·period` on `CLOCK_MONOTONIC`, fixed when the loop is made:
//! the time the caller spends between two [`PeriodicLoop::wait_next`] calls, and how late each
//! wake-up is, never move the grid. When a wake-up is so late that later deadlines have passed
//! too, the tick is still reported for the deadline that was waited for (with its full lateness),
//! the passed deadlines after it are skipped and counted, and the next wait is for the first
//! deadline on the grid after the wake-up.
//!
//! The grid arithmetic is the pure function [`grid_position`], testable without sleeping.

use std::num::NonZeroU64;

use crate::clock::{monotonic_now_ns, sleep_until_ns};

/// One wake-up of a [`PeriodicLoop`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Tick {
    /// The deadline's number on the original grid (`deadline_ns = first + index·period`).
    pub index: u64,
    /// The absolute deadline that was waited for, `CLOCK_MONOTONIC` ns.
    pub deadline_ns: u64,
    /// When the loop woke up, `CLOCK_MONOTONIC` ns.
    pub woke_ns: u64,
    /// `woke_ns − deadline_ns` (0 if the wake-up was not after the deadline).
    pub lateness_ns: u64,
    /// Whole periods missed: deadlines after this one that had already passed at the wake-up and
    /// get no tick of their own. The next tick's index is `index + 1 + skipped`.
    pub skipped: u64,
}

/// Where a wake-up falls on the grid; the result of [`grid_position`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GridPosition {
    /// The deadline that was waited for, `first + index·period`.
    pub deadline_ns: u64,
    /// How long after that deadline the wake-up came (0 if not after it).
    pub lateness_ns: u64,
    /// Deadlines after it that had already passed at the wake-up (`deadline ≤ woke`).
    pub skipped: u64,
    /// The number of the next deadline to wait for: the first one strictly after the wake-up.
    pub next_index: u64,
}

/// The absolute time of deadline `index` on the grid `first_ns + index·period_ns`.
///
/// Saturates at `u64::MAX` ns (about 584 years of uptime) instead of wrapping.
pub fn grid_deadline_ns(first_ns: u64, period_ns: NonZeroU64, index: u64) -> u64 {
    first_ns.saturating_add(index.saturating_mul(period_ns.get()))
}

/// The grid arithmetic of [`PeriodicLoop`]: a loop waited for deadline `index` of the grid
/// `first_ns + k·period_ns` and woke at `woke_ns`; which deadlines did it miss and which one
/// comes next?
///
/// The deadlines `index + 1 ..= index + skipped` had passed too (a deadline equal to `woke_ns`
/// counts as passed), so the next deadline is `index + 1 + skipped`, the first one strictly after
/// the wake-up. A wake-up before the deadline (which an absolute sleep never gives) is treated as
/// on time.
pub fn grid_position(first_ns: u64, period_ns: NonZeroU64, index: u64, woke_ns: u64) -> GridPosition {
    let deadline_ns = grid_deadline_ns(first_ns, period_ns, index);
    let lateness_ns = woke_ns.saturating_sub(deadline_ns);
    let skipped = lateness_ns / period_ns;
    GridPosition {
        deadline_ns,
        lateness_ns,
        skipped,
        next_index: index.saturating_add(1).saturating_add(skipped),
    }
}

/// The error of [`PeriodicLoop::new`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[error("the period of a periodic loop must be at least 1 ns")]
pub struct ZeroPeriodError;

/// A periodic loop on the fixed grid `first_deadline + k·period` of `CLOCK_MONOTONIC`.
///
/// ```no_run
/// use twip_runtime::{PeriodicLoop, monotonic_now_ns};
/// let period_ns = 1_000_000;
/// let mut timer = PeriodicLoop::new(period_ns, monotonic_now_ns() + period_ns)?;
/// loop {
///     let tick = timer.wait_next();
///     // ... one control step for deadline `tick.index` ...
///     # break;
/// }
/// # Ok::<(), twip_runtime::ZeroPeriodError>(())
/// ```
#[derive(Clone, Debug)]
pub struct PeriodicLoop {
    period_ns: NonZeroU64,
    first_deadline_ns: u64,
    next_index: u64,
}

impl PeriodicLoop {
    /// A loop whose deadline number `k` is `first_deadline_ns + k·period_ns`.
    ///
    /// A first deadline in the past is handled like any late wake-up: the first tick is deadline
    /// 0 with its full lateness, and the deadlines that passed since are skipped. To start on
    /// time, pass `monotonic_now_ns() + period_ns` (or later).
    pub fn new(period_ns: u64, first_deadline_ns: u64) -> Result<Self, ZeroPeriodError> {
        let period_ns = NonZeroU64::new(period_ns).ok_or(ZeroPeriodError)?;
        Ok(PeriodicLoop {
            period_ns,
            first_deadline_ns,
            next_index: 0,
        })
    }

    /// The period, ns.
    pub fn period_ns(&self) -> u64 {
        self.period_ns.get()
    }

    /// The first deadline of the grid (deadline number 0), `CLOCK_MONOTONIC` ns.
    pub fn first_deadline_ns(&self) -> u64 {
        self.first_deadline_ns
    }

    /// The deadline the next [`wait_next`](Self::wait_next) will wait for, `CLOCK_MONOTONIC` ns.
    pub fn next_deadline_ns(&self) -> u64 {
        grid_deadline_ns(self.first_deadline_ns, self.period_ns, self.next_index)
    }

    /// Sleep until the next deadline on the grid and report the wake-up.
    ///
    /// Returns at once if that deadline has already passed (the caller overran). Deadlines that
    /// passed after it are skipped ([`Tick::skipped`]) and the following wait realigns to the grid.
    pub fn wait_next(&mut self) -> Tick {
        let index = self.next_index;
        sleep_until_ns(self.next_deadline_ns());
        let woke_ns = monotonic_now_ns();
        let position = grid_position(self.first_deadline_ns, self.period_ns, index, woke_ns);
        self.next_index = position.next_index;
        Tick {
            index,
            deadline_ns: position.deadline_ns,
            woke_ns,
            lateness_ns: position.lateness_ns,
            skipped: position.skipped,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn period(ns: u64) -> NonZeroU64 {
        NonZeroU64::new(ns).unwrap()
    }

    #[test]
    fn on_time_wake_up_goes_to_the_next_deadline() {
        let first = 5 * MS;
        let p = grid_position(first, period(MS), 7, first + 7 * MS);
        assert_eq!(
            p,
            GridPosition {
                deadline_ns: 12 * MS,
                lateness_ns: 0,
                skipped: 0,
                next_index: 8
            }
        );
    }

    #[test]
    fn late_by_less_than_a_period_skips_nothing() {
        let first = 5 * MS;
        let p = grid_position(first, period(MS), 7, first + 7 * MS + 999_999);
        assert_eq!(
            p,
            GridPosition {
                deadline_ns: 12 * MS,
                lateness_ns: 999_999,
                skipped: 0,
                next_index: 8
            }
        );
    }

    #[test]
    fn late_by_three_and_a_half_periods_skips_three_and_realigns() {
        let first = 123_456;
        let woke = first + 10 * MS + 3 * MS + MS / 2;
        let p = grid_position(first, period(MS), 10, woke);
        assert_eq!(p.deadline_ns, first + 10 * MS);
        assert_eq!(p.lateness_ns, 3 * MS + MS / 2);
        assert_eq!(p.skipped, 3);
        assert_eq!(p.next_index, 14);
        // The next deadline is on the original grid and is the first one after the wake-up.
        let next = grid_deadline_ns(first, period(MS), p.next_index);
        assert_eq!(next, first + 14 * MS);
        assert!(next > woke && next - MS <= woke);
    }

    #[test]
    fn a_deadline_equal_to_the_wake_up_counts_as_passed() {
        let p = grid_position(0, period(MS), 0, 2 * MS);
        assert_eq!((p.lateness_ns, p.skipped, p.next_index), (2 * MS, 2, 3));
    }

    #[test]
    fn a_first_deadline_in_the_past_is_a_late_first_tick() {
        // The loop was made with first = 1 ms, the first wait happens at 4.3 ms.
        let p = grid_position(MS, period(MS), 0, 4 * MS + 300_000);
        assert_eq!(
            p,
            GridPosition {
                deadline_ns: MS,
                lateness_ns: 3 * MS + 300_000,
                skipped: 3,
                next_index: 4
            }
        );
    }

    #[test]
    fn an_early_wake_up_is_treated_as_on_time() {
        let p = grid_position(10 * MS, period(MS), 2, 11 * MS);
        assert_eq!(
            p,
            GridPosition {
                deadline_ns: 12 * MS,
                lateness_ns: 0,
                skipped: 0,
                next_index: 3
            }
        );
    }

    #[test]
    fn the_grid_saturates_instead_of_wrapping() {
        assert_eq!(grid_deadline_ns(u64::MAX - 5, period(MS), 1), u64::MAX);
        assert_eq!(grid_deadline_ns(1, period(u64::MAX), u64::MAX), u64::MAX);
        let p = grid_position(0, period(u64::MAX), u64::MAX, u64::MAX);
        assert_eq!(p.next_index, u64::MAX);
    }

    #[test]
    fn a_zero_period_is_rejected() {
        assert_eq!(PeriodicLoop::new(0, 0).unwrap_err(), ZeroPeriodError);
    }

    #[test]
    fn a_first_deadline_in_the_past_returns_at_once_and_realigns() {
        let now = monotonic_now_ns();
        let first = now - 50 * MS;
        let mut timer = PeriodicLoop::new(MS, first).unwrap();
        let tick = timer.wait_next();
        assert_eq!(tick.index, 0);
        assert_eq!(tick.deadline_ns, first);
        assert!(tick.skipped >= 50);
        assert_eq!(tick.lateness_ns, tick.woke_ns - tick.deadline_ns);
        assert_eq!(timer.next_deadline_ns(), first + (1 + tick.skipped) * MS);
        assert!(timer.next_deadline_ns() > tick.woke_ns);
    }

    #[test]
    fn a_real_run_stays_on_the_grid() {
        let first = monotonic_now_ns() + MS;
        let mut timer = PeriodicLoop::new(MS, first).unwrap();
        assert_eq!(timer.period_ns(), MS);
        assert_eq!(timer.first_deadline_ns(), first);
        let mut previous: Option<Tick> = None;
        for _ in 0..20 {
            let expected_deadline = timer.next_deadline_ns();
            let tick = timer.wait_next();
            assert_eq!(tick.deadline_ns, expected_deadline);
            assert_eq!(tick.deadline_ns, first + tick.index * MS, "deadline on the grid");
            assert!(tick.woke_ns >= tick.deadline_ns);
            assert_eq!(tick.lateness_ns, tick.woke_ns - tick.deadline_ns);
            assert_eq!(tick.skipped, tick.lateness_ns / MS);
            if let Some(previous) = previous {
                assert!(tick.index > previous.index);
                assert_eq!(tick.index, previous.index + 1 + previous.skipped);
            }
            previous = Some(tick);
        }
    }
}
