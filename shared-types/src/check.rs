//! Checks on what arrives from another process, shared by every process shell and the monitor:
//! sequence order ([`SequenceTracker`]) and finiteness ([`all_finite`]).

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
    fn non_finite_values_are_caught() {
        assert!(all_finite(&[0.0, -1.0, 1e300]));
        assert!(!all_finite(&[0.0, f64::NAN]));
        assert!(!all_finite(&[f64::INFINITY]));
    }
}
