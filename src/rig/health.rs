//! Checks on what arrives from another process: sequence order and silence.

use twip_shared_types::TimeNs;

/// Counts gaps and reordering in a stream of sequence numbers.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SequenceTracker {
    last: Option<u64>,
    /// Sequence numbers skipped.
    pub gaps: u64,
    /// Samples older than one already seen (dropped by [`Self::accept`]).
    pub reordered: u64,
}

impl SequenceTracker {
    /// Notes `seq`; false when it is not newer than the last accepted one (reordered or repeated).
    pub fn accept(&mut self, seq: u64) -> bool {
        match self.last {
            Some(last) if seq <= last => {
                self.reordered += 1;
                false
            }
            Some(last) => {
                self.gaps += seq - last - 1;
                self.last = Some(seq);
                true
            }
            None => {
                self.last = Some(seq);
                true
            }
        }
    }
}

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

/// True when every value is finite: what may cross from another process into a core.
pub fn all_finite(values: &[f64]) -> bool {
    values.iter().all(|v| v.is_finite())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_and_reordering_are_counted() {
        let mut t = SequenceTracker::default();
        assert!(t.accept(5));
        assert!(t.accept(6));
        assert!(t.accept(9));
        assert!(!t.accept(8));
        assert!(!t.accept(9));
        assert!(t.accept(10));
        assert_eq!((t.gaps, t.reordered), (2, 2));
    }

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

    #[test]
    fn non_finite_values_are_caught() {
        assert!(all_finite(&[0.0, -1.0, 1e300]));
        assert!(!all_finite(&[0.0, f64::NAN]));
        assert!(!all_finite(&[f64::INFINITY]));
    }
}
