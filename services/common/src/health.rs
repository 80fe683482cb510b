//! Silence of a peer: the watchdogs (sequence order and finiteness are `twip_shared_types::check`).

use twip_shared_types::TimeNs;
pub use twip_shared_types::check::{SequenceTracker, all_finite};

/// Fires when nothing was heard for longer than a timeout.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Watchdog {
    timeout_ns: TimeNs,
    last_heard_ns: TimeNs,
}

impl Watchdog {
    /// A watchdog of `timeout_ns`, armed at `now_ns`.
    pub fn new(timeout_ns: TimeNs, now_ns: TimeNs) -> Self {
        Self {
            timeout_ns,
            last_heard_ns: now_ns,
        }
    }

    /// Something was heard at `now_ns`.
    pub fn feed(&mut self, now_ns: TimeNs) {
        self.last_heard_ns = self.last_heard_ns.max(now_ns);
    }

    /// How long it has been silent at `now_ns`.
    pub fn silence_ns(&self, now_ns: TimeNs) -> TimeNs {
        now_ns.saturating_sub(self.last_heard_ns)
    }

    /// True when the silence at `now_ns` exceeds the timeout.
    pub fn expired(&self, now_ns: TimeNs) -> bool {
        self.silence_ns(now_ns) > self.timeout_ns
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn watchdog_expires_only_after_the_timeout() {
        let mut w = Watchdog::new(50, 1_000);
        assert!(!w.expired(1_050));
        assert!(w.expired(1_051));
        w.feed(1_040);
        assert!(!w.expired(1_090));
        w.feed(10); // an old stamp does not rewind it
        assert_eq!(w.silence_ns(1_100), 60);
    }
}
