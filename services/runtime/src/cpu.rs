//! The CPU time and context switches of the calling process, from `getrusage(RUSAGE_SELF)`.
//!
//! The rig reports what each process costs the machine: CPU time (user and system, all threads)
//! per second of run, and how often it gave up the CPU (voluntary context switches: sleeps,
//! blocking calls) or was preempted (involuntary ones). A [`CpuClock`] started at the motion
//! start gives the [`CpuSpan`] since then. A reading is one system call: take it when a report is
//! built, not per loop cycle. The kernel accounts CPU time in microseconds here.
#![allow(unsafe_code)]

use crate::clock::monotonic_now_ns;

/// Cumulative CPU use of the process: CPU time and context switches.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CpuUsage {
    /// CPU time in user mode, ns.
    pub user_ns: u64,
    /// CPU time in the kernel on the process's behalf, ns.
    pub system_ns: u64,
    /// Voluntary context switches (the process blocked or slept).
    pub voluntary_switches: u64,
    /// Involuntary context switches (the process was preempted).
    pub involuntary_switches: u64,
}

impl CpuUsage {
    /// The calling process's use since it started (all its threads), `getrusage(RUSAGE_SELF)`.
    pub fn now() -> Self {
        // SAFETY: `rusage` is a plain C struct of integers, for which all-zero bytes are valid.
        let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
        // SAFETY: `usage` is a valid, writable `rusage` that outlives the call and RUSAGE_SELF is
        // a valid `who`, so the call only writes `usage` (it fails only on EFAULT or EINVAL).
        let rc = unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut usage) };
        if rc != 0 {
            return Self::default();
        }
        let count = |c: libc::c_long| u64::try_from(c).unwrap_or(0);
        Self {
            user_ns: timeval_to_ns(&usage.ru_utime),
            system_ns: timeval_to_ns(&usage.ru_stime),
            voluntary_switches: count(usage.ru_nvcsw),
            involuntary_switches: count(usage.ru_nivcsw),
        }
    }

    /// The use between `earlier` and `self` (each counter saturating at 0).
    pub fn since(&self, earlier: &Self) -> Self {
        Self {
            user_ns: self.user_ns.saturating_sub(earlier.user_ns),
            system_ns: self.system_ns.saturating_sub(earlier.system_ns),
            voluntary_switches: self.voluntary_switches.saturating_sub(earlier.voluntary_switches),
            involuntary_switches: self.involuntary_switches.saturating_sub(earlier.involuntary_switches),
        }
    }

    /// User plus system time, ns.
    pub fn total_ns(&self) -> u64 {
        self.user_ns.saturating_add(self.system_ns)
    }
}

/// The process's CPU use over a stretch of wall time.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CpuSpan {
    /// CPU time and switches in the stretch.
    pub usage: CpuUsage,
    /// The stretch's length on CLOCK_MONOTONIC, ns.
    pub wall_ns: u64,
}

impl CpuSpan {
    /// CPU time per second of wall time, (user + system) / wall: 1 is one core busy throughout
    /// (more with several busy threads); `None` for an empty stretch.
    pub fn cpu_per_s(&self) -> Option<f64> {
        (self.wall_ns > 0).then(|| self.usage.total_ns() as f64 / self.wall_ns as f64)
    }
}

/// A start instant and the process's CPU use at that instant.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CpuClock {
    started_ns: u64,
    at_start: CpuUsage,
}

impl CpuClock {
    /// Starts now.
    pub fn start() -> Self {
        Self {
            at_start: CpuUsage::now(),
            started_ns: monotonic_now_ns(),
        }
    }

    /// The CPU use since [`CpuClock::start`], read now.
    pub fn elapsed(&self) -> CpuSpan {
        let usage = CpuUsage::now().since(&self.at_start);
        CpuSpan {
            usage,
            wall_ns: monotonic_now_ns().saturating_sub(self.started_ns),
        }
    }
}

fn timeval_to_ns(tv: &libc::timeval) -> u64 {
    let secs = u64::try_from(tv.tv_sec).unwrap_or(0);
    let micros = u64::try_from(tv.tv_usec).unwrap_or(0);
    secs.saturating_mul(1_000_000_000)
        .saturating_add(micros.saturating_mul(1_000))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Spins for `ns` of wall time; returns something the optimizer cannot drop.
    fn spin(ns: u64) -> u64 {
        let until = monotonic_now_ns() + ns;
        let mut x = 1u64;
        while monotonic_now_ns() < until {
            for _ in 0..1000 {
                x = std::hint::black_box(x.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1));
            }
        }
        x
    }

    #[test]
    fn a_busy_loop_shows_as_cpu_time() {
        let clock = CpuClock::start();
        let before = CpuUsage::now();
        let busy_ns = 200_000_000;
        std::hint::black_box(spin(busy_ns));
        let after = CpuUsage::now();
        let span = clock.elapsed();
        // The spin ran on this thread for its whole wall time, less what preemption took: at
        // least a fifth of it, even on a loaded machine.
        assert!(
            after.user_ns + after.system_ns >= before.user_ns + before.system_ns + busy_ns / 5,
            "{before:?} → {after:?}"
        );
        assert!(after.user_ns >= before.user_ns && after.system_ns >= before.system_ns);
        assert!(span.wall_ns >= busy_ns);
        assert!(span.usage.total_ns() >= busy_ns / 5, "{span:?}");
        assert!(span.cpu_per_s().is_some_and(|c| c > 0.0), "{span:?}");
    }

    #[test]
    fn differences_saturate_and_an_empty_span_has_no_rate() {
        let a = CpuUsage {
            user_ns: 5,
            system_ns: 7,
            voluntary_switches: 3,
            involuntary_switches: 1,
        };
        let b = CpuUsage {
            user_ns: 9,
            system_ns: 6,
            voluntary_switches: 4,
            involuntary_switches: 1,
        };
        assert_eq!(
            b.since(&a),
            CpuUsage {
                user_ns: 4,
                system_ns: 0,
                voluntary_switches: 1,
                involuntary_switches: 0
            }
        );
        assert_eq!(a.total_ns(), 12);
        let span = CpuSpan { usage: a, wall_ns: 24 };
        assert_eq!(span.cpu_per_s(), Some(0.5));
        assert_eq!(CpuSpan { usage: a, wall_ns: 0 }.cpu_per_s(), None);
    }

    #[test]
    fn timevals_convert_to_ns() {
        let tv = libc::timeval {
            tv_sec: 2,
            tv_usec: 500_000,
        };
        assert_eq!(timeval_to_ns(&tv), 2_500_000_000);
    }
}
