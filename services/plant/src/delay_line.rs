//! The input delay T(t) = u(t − τ) of eq. (4): a command stamped at t acts from t + τ.

use std::collections::VecDeque;
use twip_shared_types::TimeNs;

/// A FIFO of commands waiting for their acting instant, and the one acting now.
#[derive(Clone, Debug)]
pub struct DelayLine {
    delay_ns: TimeNs,
    /// (acts at, torque, issued at), in acting order.
    pending: VecDeque<(TimeNs, f64, TimeNs)>,
    acting_nm: f64,
    acting_issued_ns: Option<TimeNs>,
    acting_since_ns: Option<TimeNs>,
}

impl DelayLine {
    /// A delay line of `delay_ns`, with room for `capacity` pending commands before it allocates.
    pub fn new(delay_ns: TimeNs, capacity: usize) -> Self {
        Self {
            delay_ns,
            pending: VecDeque::with_capacity(capacity.max(1)),
            acting_nm: 0.0,
            acting_issued_ns: None,
            acting_since_ns: None,
        }
    }

    /// The injected delay, ns.
    pub fn delay_ns(&self) -> TimeNs {
        self.delay_ns
    }

    /// Queues `torque_nm` issued at `issued_ns`; it acts from `issued_ns + τ`.
    ///
    /// Commands must arrive in issue order; one issued earlier than the last queued one replaces
    /// nothing and is dropped (returns false), as a real delay line would not reorder.
    pub fn push(&mut self, issued_ns: TimeNs, torque_nm: f64) -> bool {
        let acts_at = issued_ns.saturating_add(self.delay_ns);
        if self.pending.back().is_some_and(|&(last, _, _)| acts_at < last) {
            return false;
        }
        self.pending.push_back((acts_at, torque_nm, issued_ns));
        true
    }

    /// The torque acting at `t_ns`: the newest command whose acting instant has come.
    pub fn acting_at(&mut self, t_ns: TimeNs) -> f64 {
        while let Some(&(acts_at, torque, issued)) = self.pending.front() {
            if acts_at > t_ns {
                break;
            }
            self.acting_nm = torque;
            self.acting_issued_ns = Some(issued);
            self.acting_since_ns = Some(t_ns);
            self.pending.pop_front();
        }
        self.acting_nm
    }

    /// When the next queued command starts acting, if any is queued.
    pub fn next_acting_ns(&self) -> Option<TimeNs> {
        self.pending.front().map(|&(acts_at, _, _)| acts_at)
    }

    /// Since when the acting command acts: the instant [`Self::acting_at`] first returned it.
    pub fn acting_since_ns(&self) -> Option<TimeNs> {
        self.acting_since_ns
    }

    /// The stamp of the command acting since the last [`Self::acting_at`], if any.
    pub fn acting_issued_ns(&self) -> Option<TimeNs> {
        self.acting_issued_ns
    }

    /// Drops every pending command and acts with zero torque from now on (a safe state).
    pub fn clear(&mut self) {
        self.pending.clear();
        self.acting_nm = 0.0;
        self.acting_issued_ns = None;
        self.acting_since_ns = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_command_acts_exactly_tau_later() {
        let mut line = DelayLine::new(10, 4);
        assert!(line.push(0, 1.0));
        assert!(line.push(5, 2.0));
        assert_eq!(line.acting_at(9), 0.0);
        assert_eq!(line.acting_issued_ns(), None);
        assert_eq!(line.acting_at(10), 1.0);
        assert_eq!(line.acting_issued_ns(), Some(0));
        assert_eq!(line.acting_at(14), 1.0);
        assert_eq!(line.acting_at(15), 2.0);
        assert_eq!(line.acting_at(1_000), 2.0);
    }

    #[test]
    fn out_of_order_commands_are_refused_and_clear_is_safe() {
        let mut line = DelayLine::new(10, 4);
        assert!(line.push(5, 1.0));
        assert!(!line.push(4, 9.0));
        assert_eq!(line.acting_at(20), 1.0);
        line.clear();
        assert_eq!(line.acting_at(30), 0.0);
    }
}
