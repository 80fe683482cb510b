//! The monotonic clock in integer nanoseconds, and absolute sleeps on it.
//!
//! Every process of the rig reads the same `CLOCK_MONOTONIC`, so a time stamp taken in the plant
//! process can be compared with one taken in the controller process on the same machine. Absolute
//! deadlines (`TIMER_ABSTIME`) are what keeps a periodic loop free of drift: the time spent
//! between two sleeps never shifts the next deadline.
#![allow(unsafe_code)]

const NS_PER_S: u64 = 1_000_000_000;

/// Now on `CLOCK_MONOTONIC`, in nanoseconds since an unspecified origin (boot, on Linux).
///
/// Never decreases, is not affected by wall-clock changes, and is shared by every process on the
/// machine.
pub fn monotonic_now_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid, writable `timespec` that outlives the call; CLOCK_MONOTONIC is a
    // clock id every Linux kernel supports, so the call only writes `ts`.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    debug_assert_eq!(rc, 0, "clock_gettime(CLOCK_MONOTONIC) cannot fail with a valid pointer");
    timespec_to_ns(&ts)
}

/// Sleep until `CLOCK_MONOTONIC` reads at least `deadline_ns`.
///
/// Uses `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`, restarted on `EINTR` with the same
/// absolute deadline (so a signal never shortens or lengthens the sleep). Returns at once if the
/// deadline has already passed. The wake-up comes after the deadline, never before; how long
/// after depends on the scheduler (see [`crate::rt_setup`]).
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = ns_to_timespec(deadline_ns);
    loop {
        // SAFETY: `ts` is a valid `timespec` that outlives the call, with 0 <= tv_nsec < 1e9; the
        // remaining-time pointer may be null for an absolute sleep (it is never written then).
        let rc =
            unsafe { libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &ts, std::ptr::null_mut()) };
        // clock_nanosleep returns the error number itself, not -1 with errno.
        if rc != libc::EINTR {
            debug_assert_eq!(rc, 0, "clock_nanosleep failed with error {rc}");
            return;
        }
    }
}

fn timespec_to_ns(ts: &libc::timespec) -> u64 {
    // The monotonic clock never reads negative; clamp defensively instead of wrapping.
    let secs = u64::try_from(ts.tv_sec).unwrap_or(0);
    let nanos = u64::try_from(ts.tv_nsec).unwrap_or(0);
    secs.saturating_mul(NS_PER_S).saturating_add(nanos)
}

fn ns_to_timespec(ns: u64) -> libc::timespec {
    // u64::MAX ns is about 1.8e10 s, which fits a 64-bit time_t; saturate where time_t is narrower.
    let tv_sec = libc::time_t::try_from(ns / NS_PER_S).unwrap_or(libc::time_t::MAX);
    // Always below 1e9, which fits every c_long.
    let tv_nsec = libc::c_long::try_from(ns % NS_PER_S).unwrap_or(0);
    libc::timespec { tv_sec, tv_nsec }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timespec_conversion_round_trips() {
        for ns in [0, 1, 999_999_999, 1_000_000_000, 1_234_567_890_123, u64::MAX / 2] {
            let ts = ns_to_timespec(ns);
            assert!((0..1_000_000_000).contains(&ts.tv_nsec));
            assert_eq!(timespec_to_ns(&ts), ns);
        }
    }

    #[test]
    fn monotonic_clock_never_goes_back() {
        let mut previous = monotonic_now_ns();
        assert!(previous > 0);
        for _ in 0..10_000 {
            let now = monotonic_now_ns();
            assert!(now >= previous);
            previous = now;
        }
    }

    #[test]
    fn sleeping_until_a_past_deadline_returns() {
        let now = monotonic_now_ns();
        sleep_until_ns(now.saturating_sub(1_000_000));
        sleep_until_ns(0);
        // Returning is the claim; the clock kept running meanwhile.
        assert!(monotonic_now_ns() >= now);
    }

    #[test]
    fn sleeping_until_a_future_deadline_does_not_wake_early() {
        let deadline = monotonic_now_ns() + 2_000_000;
        sleep_until_ns(deadline);
        assert!(monotonic_now_ns() >= deadline);
    }

    static SIGNALS_SEEN: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

    extern "C" fn count_signal(_signal: libc::c_int) {
        SIGNALS_SEEN.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
    }

    #[test]
    fn a_signal_during_the_sleep_does_not_cut_it_short() {
        use std::os::unix::thread::JoinHandleExt;
        use std::sync::Arc;
        use std::sync::atomic::{AtomicBool, Ordering};

        // A no-op SIGUSR1 handler without SA_RESTART: clock_nanosleep then returns EINTR.
        // SAFETY: `action` is fully initialised (zeroed, then handler and empty mask set); the
        // handler only touches an atomic, which is async-signal-safe. No other test uses SIGUSR1.
        unsafe {
            let mut action: libc::sigaction = std::mem::zeroed();
            action.sa_sigaction = count_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
            action.sa_flags = 0;
            libc::sigemptyset(&mut action.sa_mask);
            assert_eq!(libc::sigaction(libc::SIGUSR1, &action, std::ptr::null_mut()), 0);
        }

        let ready = Arc::new(AtomicBool::new(false));
        let sleeper = {
            let ready = Arc::clone(&ready);
            std::thread::spawn(move || {
                let deadline = monotonic_now_ns() + 200_000_000;
                ready.store(true, Ordering::SeqCst);
                sleep_until_ns(deadline);
                (deadline, monotonic_now_ns())
            })
        };
        while !ready.load(Ordering::SeqCst) {
            std::thread::yield_now();
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
        // SAFETY: the thread is still joinable (not yet joined), so its pthread_t is valid.
        let rc = unsafe { libc::pthread_kill(sleeper.as_pthread_t(), libc::SIGUSR1) };
        assert_eq!(rc, 0);
        let (deadline, woke) = sleeper.join().unwrap();
        assert!(SIGNALS_SEEN.load(Ordering::SeqCst) >= 1, "the signal was delivered");
        assert!(woke >= deadline, "woke {woke} before deadline {deadline}");
    }
}
