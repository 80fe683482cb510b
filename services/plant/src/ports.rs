//! The plant's iceoryx2 ports, made and announced before arming, connected before the start.

use std::collections::VecDeque;
use twip_common::operate::{REPLY_STREAM, RequestPort};
use twip_common::roles::Origin;
use twip_common::service::EventLog;
use twip_common::transport::{Beacon, Peers, Pub, RigNode, Sub, connect_now, notify, publish};
use twip_config::{RealTime, WakeName};
use twip_runtime::monotonic_now_ns;
use twip_shared_types::payload::{RigEvent, Role, StateSample, TimingStats, TorqueSample};

/// Every port of the plant process, and the checks of who may send to it. Fields are declared
/// in the order they are dropped: the node last.
pub(crate) struct Ports {
    pub(crate) events: EventLog,
    /// Accepts the monitor's events (a recording failure) from its role's holder only.
    pub(crate) monitor_events: Origin,
    /// Accepts torque commands from the controller role's holder only.
    pub(crate) torque_origin: Origin,
    pub(crate) states: StateOut,
    pub(crate) peers: Peers,
    pub(crate) beacon: Beacon,
    pub(crate) event_sub: Sub<RigEvent>,
    pub(crate) torque_sub: Sub<TorqueSample>,
    pub(crate) stats_pub: Pub<TimingStats>,
    /// Operators' stop and e-stop requests (`twip-rig stop`), and the replies.
    pub(crate) stops: RequestPort,
    /// The node the ports live on, kept as long as they are.
    _node: RigNode,
}

impl Ports {
    /// Creates the plant's node and ports and announces its publishers in the role claim.
    pub(crate) fn open(rt: &RealTime) -> anyhow::Result<Self> {
        let mut node = RigNode::create(&rt.rig_name, Role::Plant)?;
        let state_pub = node.publisher::<StateSample>(&node.names.state)?;
        let event_pub = node.publisher::<RigEvent>(&node.names.events)?;
        let stats_pub = node.publisher::<TimingStats>(&node.names.stats)?;
        let torque_sub = node.subscriber::<TorqueSample>(&node.names.torque, 64)?;
        let event_sub = node.subscriber::<RigEvent>(&node.names.events, 64)?;
        let beacon = Beacon::new(&node, Role::Plant)?;
        let peers = Peers::new(&node)?;
        // controller.wake = "event": the controller sleeps until told a state sample is out.
        let state_ready = match rt.wake {
            WakeName::Event => Some(node.notifier(&node.names.state_ready)?),
            WakeName::Poll => None,
        };
        let states = StateOut::new(state_pub, state_ready);
        let events = EventLog::new(event_pub, Role::Plant);
        let stops = RequestPort::open_stops(&node, Role::Plant)?;
        node.announce(&[
            ("state", states.publisher.id().value()),
            ("events", events.publisher_id()),
            ("stats", stats_pub.id().value()),
            ("heartbeat", beacon.publisher_id()),
            (REPLY_STREAM, stops.reply_publisher_id()),
        ])?;
        Ok(Self {
            events,
            monitor_events: Origin::new(&rt.rig_name, Role::Monitor, "events"),
            torque_origin: Origin::new(&rt.rig_name, Role::Controller, "torque"),
            states,
            peers,
            beacon,
            event_sub,
            torque_sub,
            stats_pub,
            stops,
            _node: node,
        })
    }

    /// The motion's set-up, before the start instant: every port connected and every peer's
    /// claim read now, or the first event (the motion start), the first report and the first
    /// command would each cost the loop a few hundred µs then.
    pub(crate) fn connect(&mut self) {
        self.events.connect();
        connect_now(&self.stats_pub);
        self.torque_origin.arm();
        self.monitor_events.arm();
    }
}

/// The state samples going out: numbered, each carrying a command that started acting (the
/// oldest not yet reported: the controller measures its delay from them, every command in
/// turn, so jitter does not bias the estimate), an event-woken controller told of each.
pub(crate) struct StateOut {
    publisher: Pub<StateSample>,
    ready: Option<iceoryx2::port::notifier::Notifier<iceoryx2::service::ipc::Service>>,
    seq: u64,
    /// The start instant every sample names (0 until it is known).
    pub(crate) motion_start_ns: u64,
    /// (own stamp, acting since) of the commands that started acting, not yet reported.
    started: VecDeque<(u64, u64)>,
    last_reported: (u64, u64),
}

impl StateOut {
    fn new(
        publisher: Pub<StateSample>,
        ready: Option<iceoryx2::port::notifier::Notifier<iceoryx2::service::ipc::Service>>,
    ) -> Self {
        Self {
            publisher,
            ready,
            seq: 0,
            motion_start_ns: 0,
            started: VecDeque::with_capacity(64),
            last_reported: (0, 0),
        }
    }

    /// Notes a command (its own stamp) that started acting at `since_ns`.
    pub(crate) fn started(&mut self, issued_ns: u64, since_ns: u64) {
        if self.started.len() == self.started.capacity() {
            self.started.pop_front();
        }
        self.started.push_back((issued_ns, since_ns));
    }

    /// Publishes the state sampled at `sampled_ns` under the motor torque `torque_nm`.
    pub(crate) fn send(&mut self, sampled_ns: u64, state: [f64; 4], torque_nm: f64, flags: u32) {
        self.last_reported = self.started.pop_front().unwrap_or(self.last_reported);
        let (acting_issued_ns, acting_since_ns) = self.last_reported;
        self.seq += 1;
        publish(
            &self.publisher,
            StateSample {
                seq: self.seq - 1,
                sampled_ns,
                sent_ns: monotonic_now_ns(),
                motion_start_ns: self.motion_start_ns,
                state,
                applied_torque_nm: torque_nm,
                acting_issued_ns,
                acting_since_ns,
                flags,
                reserved: 0,
            },
        );
        if let Some(notifier) = &self.ready {
            notify(notifier);
        }
    }
}
