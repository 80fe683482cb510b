//! What the service shells share beyond the transport: numbered events, the stall rule, the
//! timing report's period and the linger that lets readers drain the last samples.

use crate::transport::{Beacon, Pub, connect_now, publish};
use std::sync::atomic::{AtomicBool, Ordering};
use twip_runtime::{monotonic_now_ns, sleep_until_ns};
use twip_shared_types::payload::{EventKind, Phase, RigEvent, Role, STALL_MIN_NS, STALL_MIN_PERIODS};

/// How often a loop publishes its timing statistics, ns (and once more at the end).
pub const STATS_PERIOD_NS: u64 = 250_000_000;

/// After the end, a service keeps its node alive this long so the peers read the last samples.
pub const LINGER_NS: u64 = 300_000_000;

/// True when a wake-up `lateness_ns` late on a loop of `period_ns` is a stall worth an
/// [`EventKind::Stalled`] event.
pub fn is_stall(lateness_ns: u64, period_ns: u64) -> bool {
    lateness_ns >= STALL_MIN_NS.max(STALL_MIN_PERIODS * period_ns)
}

/// Keeps the node alive for [`LINGER_NS`] so that readers drain what was sent.
pub fn linger(beacon: &mut Beacon, phase: Phase, stop: &AtomicBool) {
    let until = monotonic_now_ns() + LINGER_NS;
    while monotonic_now_ns() < until && !stop.load(Ordering::Relaxed) {
        beacon.poll(monotonic_now_ns(), phase);
        sleep_until_ns(monotonic_now_ns() + 10_000_000);
    }
}

/// Publishes one service's numbered events.
pub struct EventLog {
    publisher: Pub<RigEvent>,
    source: Role,
    seq: std::cell::Cell<u64>,
}

impl EventLog {
    /// Events of `source` on `publisher`.
    pub fn new(publisher: Pub<RigEvent>, source: Role) -> Self {
        Self {
            publisher,
            source,
            seq: std::cell::Cell::new(0),
        }
    }

    /// The iceoryx2 id of the events publisher (for the role claim).
    pub fn publisher_id(&self) -> u128 {
        self.publisher.id().value()
    }

    /// Connects the publisher to the subscribers there are now ([`connect_now`]).
    pub fn connect(&self) {
        connect_now(&self.publisher);
    }

    /// Publishes an event of `kind` that happened at `t_ns`.
    pub fn send(&self, t_ns: u64, kind: EventKind, value: f64) {
        let event = RigEvent {
            seq: self.seq.get(),
            t_ns,
            kind: kind as u32,
            source: self.source as u32,
            value,
        };
        self.seq.set(self.seq.get() + 1);
        publish(&self.publisher, event);
    }

    /// Publishes a fault of the schedule that began or ended at `t_ns`: `(kind, index)` as
    /// the schedule gives it (`FaultEdge::event`), logged too.
    pub fn fault(&self, t_ns: u64, (kind, index): (EventKind, usize)) {
        tracing::warn!("fault {index}: {}", kind.name());
        self.send(t_ns, kind, index as f64);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stall_is_five_ms_and_five_periods_late() {
        assert!(is_stall(5_000_000, 1_000_000) && !is_stall(4_999_999, 1_000_000));
        assert!(!is_stall(9_000_000, 2_000_000), "at least five periods");
    }
}
