//! iceoryx2 plumbing shared by the three processes: one node per process, isolated per rig.
//!
//! Every process of a rig builds the same [`Config`] (prefix and root path from the rig name), so
//! two rigs or two tests on one machine never see each other, and opens every service with the
//! same QoS (iceoryx2 treats QoS on open as minimum requirements). Signal handling is left to
//! `ctrlc`. Dead nodes of earlier runs are cleaned up when a node is created.

use crate::roles::{OriginCheck, RoleClaim, RoleOrigins};
use crate::shm;
use anyhow::{Context, anyhow};
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use std::fmt::Debug;
use twip_shared_types::payload::{HEARTBEAT_PERIOD_NS, Heartbeat, Phase, Role, ServiceNames};

/// A publish-subscribe service's factory, as every rig service is opened.
pub type PubSubFactory<T> = iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>;

/// Opens (or creates) the rig service `name` with the rig's QoS: safe overflow (a publisher never
/// waits for a slow subscriber), no history, the rig's port and buffer limits.
pub fn open_service<T: ZeroCopySend + Debug + Copy + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
) -> anyhow::Result<PubSubFactory<T>> {
    let service_name = ServiceName::new(name).map_err(|e| anyhow!("service name {name:?}: {e:?}"))?;
    node.service_builder(&service_name)
        .publish_subscribe::<T>()
        .max_publishers(MAX_PUBLISHERS)
        .max_subscribers(MAX_SUBSCRIBERS)
        .max_nodes(MAX_NODES)
        .history_size(0)
        .subscriber_max_buffer_size(SUBSCRIBER_BUFFER)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| anyhow!("cannot open or create service {name:?}: {e:?}"))
}

/// iceoryx2 publisher of `T` between processes.
pub type Pub<T> = Publisher<ipc::Service, T, ()>;
/// iceoryx2 subscriber of `T` between processes.
pub type Sub<T> = Subscriber<ipc::Service, T, ()>;
/// A notifier of the rig's event services (`state-ready`).
pub type Notify = Notifier<ipc::Service>;

/// Samples a subscriber may hold before the oldest is dropped (safe overflow). It is also the
/// buffer of the subscriber `twip-rig tunnel` holds on each service (iceoryx2 gives a subscriber
/// the service's maximum unless asked otherwise): 256 ms of a 1 kHz stream between two polls.
pub const SUBSCRIBER_BUFFER: usize = 256;
/// Publishers per service: the four roles on `heartbeat` and `events`, a `twip-rig tunnel`, and
/// room for a foreign publisher to be seen and rejected rather than refused by iceoryx2.
pub const MAX_PUBLISHERS: usize = 8;
/// Subscribers per service (the four roles, a tunnel, observers).
pub const MAX_SUBSCRIBERS: usize = 8;
/// Nodes per service.
pub const MAX_NODES: usize = 16;

/// Makes the rig's QoS `config`'s defaults for publish–subscribe services, so that a service
/// created by a party that does not name QoS (the link tunnel's mirrors of another host's
/// services) can still be opened by the rig's processes, which require it.
pub fn set_rig_qos_defaults(config: &mut Config) {
    let ps = &mut config.defaults.publish_subscribe;
    ps.max_publishers = MAX_PUBLISHERS;
    ps.max_subscribers = MAX_SUBSCRIBERS;
    ps.max_nodes = MAX_NODES;
    ps.publisher_history_size = 0;
    ps.subscriber_max_buffer_size = SUBSCRIBER_BUFFER;
    // A full subscriber loses its oldest sample; a publisher never waits for a reader.
    ps.enable_safe_overflow = true;
}

/// The iceoryx2 configuration of the rig called `rig_name`: this user's private root path and
/// prefix for it, made ready and checked by [`shm::prepare`].
pub fn rig_config(rig_name: &str) -> anyhow::Result<Config> {
    let (_, config) = shm::prepare(rig_name).with_context(|| format!("rig {rig_name:?}: iceoryx2 resources"))?;
    Ok(config)
}

/// Removes what iceoryx2 leaves of a rig once all its processes are gone ([`shm::remove`]): this
/// user's shared-memory files of the rig (a 16-byte node-id file stays even after a clean exit)
/// and the rig's root path. Never call it while a process of the rig runs.
pub fn remove_rig_files(rig_name: &str) {
    shm::remove(rig_name);
}

/// The rig's directory in this user's private place, for files beside iceoryx2's (the role
/// claims); made when `create`. `None` when this user has no private directory.
pub fn private_dir(rig_name: &str, create: bool) -> Option<std::path::PathBuf> {
    shm::rig_dir(rig_name, create)
}

/// Removes what dead processes of this rig left behind; returns how many nodes were cleaned.
pub fn remove_dead_nodes(config: &Config) -> usize {
    let mut cleaned = 0;
    let listed = Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Dead(view) = state {
            match view.try_remove_stale_resources() {
                Ok(_) => cleaned += 1,
                Err(e) => tracing::warn!("could not remove the resources of a dead node: {e:?}"),
            }
        }
        CallbackProgression::Continue
    });
    if let Err(e) = listed {
        tracing::debug!("cannot list iceoryx2 nodes: {e:?}");
    }
    cleaned
}

/// A process's iceoryx2 node, its claim on its role, and the rig's service names.
pub struct RigNode {
    node: Node<ipc::Service>,
    /// `None` for an observer, which holds no role.
    claim: Option<RoleClaim>,
    rig_name: String,
    /// The rig's service names.
    pub names: ServiceNames,
}

impl RigNode {
    /// Takes `role` in the rig `rig_name` (refused when another process holds it) and creates
    /// its node, after cleaning up dead nodes.
    pub fn create(rig_name: &str, role: Role) -> anyhow::Result<Self> {
        let claim = RoleClaim::take(rig_name, role)?;
        Self::with_claim(rig_name, Some(claim), role.name())
    }

    /// A node in the rig `rig_name` that holds no role (a remote monitor): it may read every
    /// service but none of its samples counts for a role, so it must publish nothing.
    pub fn observer(rig_name: &str, what: &str) -> anyhow::Result<Self> {
        Self::with_claim(rig_name, None, what)
    }

    fn with_claim(rig_name: &str, claim: Option<RoleClaim>, what: &str) -> anyhow::Result<Self> {
        let config = rig_config(rig_name)?;
        let cleaned = remove_dead_nodes(&config);
        if cleaned > 0 {
            tracing::info!("removed the stale resources of {cleaned} dead iceoryx2 node(s) of rig {rig_name:?}");
        }
        let name = NodeName::new(&format!("twip-{rig_name}-{what}")).map_err(|e| anyhow!("node name: {e:?}"))?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| anyhow!("cannot create the iceoryx2 node of the {what}: {e:?}"))?;
        Ok(Self {
            node,
            claim,
            rig_name: rig_name.to_owned(),
            names: ServiceNames::for_rig(rig_name),
        })
    }

    /// The rig's name.
    pub fn rig_name(&self) -> &str {
        &self.rig_name
    }

    /// Announces this process's publishers (stream name, publisher id) in its role claim, once,
    /// before the first send: receivers accept each stream only from them.
    pub fn announce(&mut self, publishers: &[(&str, u128)]) -> anyhow::Result<()> {
        let Some(claim) = self.claim.as_mut() else {
            anyhow::bail!(
                "rig {:?}: an observer holds no role and announces no publisher",
                self.rig_name
            );
        };
        claim
            .announce(publishers)
            .with_context(|| format!("cannot write the role claim of rig {:?}", self.rig_name))
    }

    pub(crate) fn service<T: ZeroCopySend + Debug + Copy + 'static>(
        &self,
        name: &str,
    ) -> anyhow::Result<PubSubFactory<T>> {
        open_service(&self.node, name)
    }

    /// A publisher on `service`.
    pub fn publisher<T: ZeroCopySend + Debug + Copy + 'static>(&self, service: &str) -> anyhow::Result<Pub<T>> {
        self.service::<T>(service)?
            .publisher_builder()
            .create()
            .map_err(|e| anyhow!("cannot create a publisher on {service:?}: {e:?}"))
    }

    /// A subscriber on `service` that keeps up to `buffer` unread samples.
    pub fn subscriber<T: ZeroCopySend + Debug + Copy + 'static>(
        &self,
        service: &str,
        buffer: usize,
    ) -> anyhow::Result<Sub<T>> {
        self.service::<T>(service)?
            .subscriber_builder()
            .buffer_size(buffer.min(SUBSCRIBER_BUFFER))
            .create()
            .map_err(|e| anyhow!("cannot create a subscriber on {service:?}: {e:?}"))
    }

    fn event_service(
        &self,
        name: &str,
    ) -> anyhow::Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>> {
        let service_name = ServiceName::new(name).map_err(|e| anyhow!("service name {name:?}: {e:?}"))?;
        self.node
            .service_builder(&service_name)
            .event()
            .max_notifiers(4)
            .max_listeners(4)
            .max_nodes(16)
            .open_or_create()
            .map_err(|e| anyhow!("cannot open or create event service {name:?}: {e:?}"))
    }

    /// A notifier on the event service `service`.
    pub fn notifier(&self, service: &str) -> anyhow::Result<Notifier<ipc::Service>> {
        self.event_service(service)?
            .notifier_builder()
            .create()
            .map_err(|e| anyhow!("cannot create a notifier on {service:?}: {e:?}"))
    }

    /// A listener on the event service `service`; a rig name too long for its socket's path is
    /// named as such ([`shm::event_socket_problem`]).
    pub fn listener(&self, service: &str) -> anyhow::Result<Listener<ipc::Service>> {
        if let Some(problem) = shm::event_socket_problem(&self.rig_name) {
            anyhow::bail!("cannot create a listener on {service:?}: {problem}");
        }
        self.event_service(service)?
            .listener_builder()
            .create()
            .map_err(|e| anyhow!("cannot create a listener on {service:?}: {e:?}"))
    }

    /// Cleans up dead nodes now (a peer was found silent).
    pub fn cleanup_dead_nodes(&self) {
        let _ = self.node.try_cleanup_dead_nodes();
    }
}

/// Publishes one value by copy; a failure is logged, never fatal (the peer may be gone).
pub fn publish<T: ZeroCopySend + Debug + Copy + 'static>(publisher: &Pub<T>, value: T) -> bool {
    match publisher.send_copy(value) {
        Ok(_) => true,
        Err(e) => {
            tracing::debug!("send failed: {e:?}");
            false
        }
    }
}

/// Connects `port` (a publisher or notifier) to the subscribers or listeners there are now, as
/// its first send would: opening their connections and mapping segments takes a few hundred µs,
/// which a loop must not spend on its first send after the start. A failure is logged (the
/// first send then tries again).
pub fn connect_now(port: &impl UpdateConnections) {
    if let Err(e) = port.update_connections() {
        tracing::debug!("cannot connect a port before its first send: {e:?}");
    }
}

/// Tells a listener that something was sent; a failure is logged, never fatal (as [`publish`]).
pub fn notify(notifier: &Notifier<ipc::Service>) {
    if let Err(e) = notifier.notify() {
        tracing::debug!("notify failed: {e:?}");
    }
}

/// Sleeps on `listener` until a notification or `timeout_ns`, consuming what arrived; false on a
/// failed wait (the caller falls back to polling).
pub fn wait_notified(listener: &Listener<ipc::Service>, timeout_ns: u64) -> bool {
    match listener.timed_wait(|_| {}, std::time::Duration::from_nanos(timeout_ns)) {
        Ok(_) | Err(ListenerWaitError::InterruptSignal) => true,
        Err(e) => {
            tracing::debug!("listener wait failed: {e:?}");
            false
        }
    }
}

/// Drains `subscriber`, calling `each` for every sample in arrival order; returns how many.
pub fn drain<T: ZeroCopySend + Debug + Copy + 'static>(subscriber: &Sub<T>, mut each: impl FnMut(T)) -> usize {
    drain_with_origin(subscriber, |sample, _| each(sample))
}

/// Drains `subscriber`, calling `each` with every sample and its publisher's iceoryx2 id.
pub fn drain_with_origin<T: ZeroCopySend + Debug + Copy + 'static>(
    subscriber: &Sub<T>,
    mut each: impl FnMut(T, u128),
) -> usize {
    let mut n = 0;
    loop {
        match subscriber.receive() {
            Ok(Some(sample)) => {
                each(*sample, sample.header().publisher_id().value());
                n += 1;
            }
            Ok(None) => return n,
            Err(e) => {
                tracing::debug!("receive failed: {e:?}");
                return n;
            }
        }
    }
}

/// Context for errors of a service shell.
pub fn in_role<T>(result: anyhow::Result<T>, role: Role) -> anyhow::Result<T> {
    result.with_context(|| format!("{} process", role.name()))
}

/// Sends this process's [`Heartbeat`] every [`HEARTBEAT_PERIOD_NS`].
pub struct Beacon {
    publisher: Pub<Heartbeat>,
    role: Role,
    seq: u64,
    next_ns: u64,
}

impl Beacon {
    /// A beacon for `role` on the rig's heartbeat service.
    pub fn new(node: &RigNode, role: Role) -> anyhow::Result<Self> {
        Ok(Self {
            publisher: node.publisher::<Heartbeat>(&node.names.heartbeat)?,
            role,
            seq: 0,
            next_ns: 0,
        })
    }

    /// The iceoryx2 id of the heartbeat publisher (for the role claim).
    pub fn publisher_id(&self) -> u128 {
        self.publisher.id().value()
    }

    /// Sends a heartbeat if one is due at `now_ns`.
    pub fn poll(&mut self, now_ns: u64, phase: Phase) {
        if now_ns >= self.next_ns {
            self.send(now_ns, phase);
        }
    }

    /// Sends a heartbeat now.
    pub fn send(&mut self, now_ns: u64, phase: Phase) {
        let beat = Heartbeat {
            seq: self.seq,
            sent_ns: now_ns,
            role: self.role as u32,
            pid: std::process::id(),
            phase: phase as u32,
            reserved: 0,
        };
        publish(&self.publisher, beat);
        self.seq += 1;
        self.next_ns = now_ns + HEARTBEAT_PERIOD_NS;
    }
}

/// The last heartbeat heard from each peer role, from the role's holder only.
pub struct Peers {
    subscriber: Sub<Heartbeat>,
    last: [Option<(u64, Phase)>; 5],
    origins: RoleOrigins,
}

impl Peers {
    /// Listens on the rig's heartbeat service.
    pub fn new(node: &RigNode) -> anyhow::Result<Self> {
        Ok(Self {
            subscriber: node.subscriber::<Heartbeat>(&node.names.heartbeat, 64)?,
            last: [None; 5],
            origins: RoleOrigins::new(node.rig_name(), "heartbeat"),
        })
    }

    /// Reads the heartbeats that arrived, stamping them with `now_ns`. A heartbeat counts only
    /// when it comes from the publisher the holder of the role it names announced.
    pub fn update(&mut self, now_ns: u64) {
        self.origins.arm_pending(now_ns);
        let (last, origins) = (&mut self.last, &mut self.origins);
        drain_with_origin(&self.subscriber, |beat: Heartbeat, publisher| {
            if origins.check(beat.role, publisher) == OriginCheck::Accepted
                && let (Some(role), Some(phase)) = (Role::from_code(beat.role), Phase::from_code(beat.phase))
            {
                last[role as usize] = Some((now_ns, phase));
            }
        });
    }

    /// Heartbeats rejected as foreign.
    pub fn foreign(&self) -> u64 {
        self.origins.foreign()
    }

    /// When `role` was last heard and in which phase.
    pub fn last(&self, role: Role) -> Option<(u64, Phase)> {
        self.last[role as usize]
    }

    /// True when `role` was heard within `within_ns` of `now_ns` and is ready or running.
    pub fn is_up(&self, role: Role, now_ns: u64, within_ns: u64) -> bool {
        matches!(self.last(role), Some((t, Phase::Ready | Phase::Running)) if now_ns.saturating_sub(t) <= within_ns)
    }
}
