//! The controller's iceoryx2 ports, made and announced before arming, connected before the start.

use twip_common::roles::Origin;
use twip_common::service::EventLog;
use twip_common::transport::{Beacon, Pub, RigNode, Sub, connect_now, wait_notified};
use twip_config::{RealTime, WakeName};
use twip_shared_types::payload::{RigEvent, Role, StateSample, TimingStats, TorqueSample};

/// Every port of the controller process, and the check of who may send it states. Fields are
/// declared in the order they are dropped: the node last. `W` waits for the plant's event.
pub(crate) struct Ports<W: Fn(u64) -> bool> {
    /// Accepts state samples from the plant role's holder only.
    pub(crate) state_origin: Origin,
    /// controller.wake = "event": sleeps until the plant says a state sample is out, at most the
    /// given ns; false at once when polling or on a failed wait. Anyone may notify: a wake-up
    /// only leads to a drain, which checks each sample's origin.
    pub(crate) state_ready: W,
    pub(crate) beacon: Beacon,
    pub(crate) events: EventLog,
    pub(crate) stats_pub: Pub<TimingStats>,
    pub(crate) torque_pub: Pub<TorqueSample>,
    pub(crate) state_sub: Sub<StateSample>,
    /// The node the ports live on, kept as long as they are.
    pub(crate) node: RigNode,
}

/// Creates the controller's node and ports and announces its publishers in the role claim, with
/// the `extra` ones of its worker threads (the live parameters' changes).
pub(crate) fn open(rt: &RealTime, extra: &[(&str, u128)]) -> anyhow::Result<Ports<impl Fn(u64) -> bool>> {
    let mut node = RigNode::create(&rt.rig_name, Role::Controller)?;
    let state_sub = node.subscriber::<StateSample>(&node.names.state, 16)?;
    let torque_pub = node.publisher::<TorqueSample>(&node.names.torque)?;
    let stats_pub = node.publisher::<TimingStats>(&node.names.stats)?;
    let events = EventLog::new(node.publisher::<RigEvent>(&node.names.events)?, Role::Controller);
    let beacon = Beacon::new(&node, Role::Controller)?;
    let state_ready = match rt.wake {
        WakeName::Event => Some(node.listener(&node.names.state_ready)?),
        WakeName::Poll => None,
    };
    let mut publishers = vec![
        ("torque", torque_pub.id().value()),
        ("stats", stats_pub.id().value()),
        ("events", events.publisher_id()),
        ("heartbeat", beacon.publisher_id()),
    ];
    publishers.extend_from_slice(extra);
    node.announce(&publishers)?;
    Ok(Ports {
        state_origin: Origin::new(&rt.rig_name, Role::Plant, "state"),
        state_ready: move |timeout_ns| state_ready.as_ref().is_some_and(|l| wait_notified(l, timeout_ns)),
        beacon,
        events,
        stats_pub,
        torque_pub,
        state_sub,
        node,
    })
}

impl<W: Fn(u64) -> bool> Ports<W> {
    /// Connects the publishers before the start, so that the first command and report do not
    /// pay for it.
    pub(crate) fn connect(&self) {
        connect_now(&self.torque_pub);
        connect_now(&self.stats_pub);
        self.events.connect();
    }
}
