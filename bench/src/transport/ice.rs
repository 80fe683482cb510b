//! The iceoryx2 transports' two ends: publish–subscribe of the rig's typed samples or of `[u8]`
//! messages, received by busy polling or woken by an event service, in a group of its own (prefix
//! and root path from the run id, in the scratch folder).

use super::peer::{Session, Watch};
use super::sides::{PingSide, PongSide};
use super::wire::{Header, STATE_STOP, Times, WireError, ping_state, pong_torque};
use super::{Payload, RECEIVE_TIMEOUT_NS, Transport, WAIT_SLICE, sanitize};
use anyhow::{anyhow, bail};
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{
    Config, FileName, Node, NodeBuilder, NodeName, Path as IcePath, SemanticString, ServiceName, SignalHandlingMode,
    ZeroCopySend, ipc,
};
use iceoryx2::service::port_factory::{event as event_factory, publish_subscribe as pubsub_factory};
use std::fmt::Debug;
use std::path::{Path, PathBuf};
use std::time::Duration;
use twip_runtime::monotonic_now_ns;
use twip_shared_types::payload::{StateSample, TorqueSample};

/// The iceoryx2 prefix of this group's resources: `/dev/shm/<prefix>*`.
pub(super) fn ice_prefix(run_id: &str) -> String {
    format!("{}_transport_", sanitize(run_id))
}

/// The iceoryx2 root path of this group: in the scratch folder, this user's own (never the
/// shared `/tmp/iceoryx2`, where another user could have made the directory first).
pub(super) fn ice_root(scratch: &Path, run_id: &str) -> PathBuf {
    scratch.join(format!("{}_iceoryx2", sanitize(run_id)))
}

/// The iceoryx2 service of one direction (`ping`, `pong`, `ping-wake`, `pong-wake`) of a session.
pub(super) fn service_name(run_id: &str, transport: Transport, payload: Payload, direction: &str) -> String {
    format!(
        "twip-bench/{}/{}/{}/{direction}",
        sanitize(run_id),
        transport.name(),
        payload.label()
    )
}

/// The iceoryx2 configuration of this group: its own prefix and root path.
pub(super) fn ice_config(scratch: &Path, run_id: &str) -> anyhow::Result<Config> {
    let mut config = Config::default();
    let prefix = ice_prefix(run_id);
    config.global.prefix =
        FileName::new(prefix.as_bytes()).map_err(|e| anyhow!("run id {run_id:?} gives no valid prefix: {e:?}"))?;
    let root = ice_root(scratch, run_id);
    let root = format!("{}/", root.display());
    let root = IcePath::new(root.as_bytes()).map_err(|e| anyhow!("{root:?} is no valid iceoryx2 root path: {e:?}"))?;
    config.global.set_root_path(&root);
    Ok(config)
}

/// One side's iceoryx2 node.
pub(super) struct Ice {
    pub(super) node: Node<ipc::Service>,
    pub(super) run_id: String,
}

impl Ice {
    pub(super) fn create(scratch: &Path, run_id: &str, side: &str) -> anyhow::Result<Self> {
        let config = ice_config(scratch, run_id)?;
        let name = format!("twip-bench-{}-{side}", sanitize(run_id));
        let name = NodeName::new(&name).map_err(|e| anyhow!("node name {name:?}: {e:?}"))?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| anyhow!("cannot create the iceoryx2 node of the {side} side: {e:?}"))?;
        Ok(Self {
            node,
            run_id: run_id.to_owned(),
        })
    }

    pub(super) fn name(&self, session: &Session, direction: &str) -> anyhow::Result<ServiceName> {
        let name = service_name(&self.run_id, session.transport, session.payload, direction);
        ServiceName::new(&name).map_err(|e| anyhow!("service name {name:?}: {e:?}"))
    }

    /// A typed publish–subscribe service; both sides ask for the same QoS.
    pub(super) fn typed<T: ZeroCopySend + Debug + Copy + 'static>(
        &self,
        session: &Session,
        direction: &str,
    ) -> anyhow::Result<pubsub_factory::PortFactory<ipc::Service, T, ()>> {
        let name = self.name(session, direction)?;
        self.node
            .service_builder(&name)
            .publish_subscribe::<T>()
            .max_publishers(1)
            .max_subscribers(1)
            .max_nodes(2)
            .history_size(0)
            .subscriber_max_buffer_size(4)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| anyhow!("cannot open or create service {name:?}: {e:?}"))
    }

    /// A `[u8]` publish–subscribe service; both sides ask for the same QoS.
    pub(super) fn bytes(
        &self,
        session: &Session,
        direction: &str,
    ) -> anyhow::Result<pubsub_factory::PortFactory<ipc::Service, [u8], ()>> {
        let name = self.name(session, direction)?;
        self.node
            .service_builder(&name)
            .publish_subscribe::<[u8]>()
            .max_publishers(1)
            .max_subscribers(1)
            .max_nodes(2)
            .history_size(0)
            .subscriber_max_buffer_size(4)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| anyhow!("cannot open or create service {name:?}: {e:?}"))
    }

    pub(super) fn event(
        &self,
        session: &Session,
        direction: &str,
    ) -> anyhow::Result<event_factory::PortFactory<ipc::Service>> {
        let name = self.name(session, direction)?;
        self.node
            .service_builder(&name)
            .event()
            .max_notifiers(1)
            .max_listeners(1)
            .max_nodes(2)
            .open_or_create()
            .map_err(|e| anyhow!("cannot open or create event service {name:?}: {e:?}"))
    }

    /// How the receiver of `session` waits: busy polling, or a listener on `wait_on` with a
    /// notifier on `notify_on`.
    pub(super) fn wake(&self, session: &Session, notify_on: &str, wait_on: &str) -> anyhow::Result<Wake> {
        if session.transport == Transport::IceoryxPoll {
            return Ok(Wake::Poll);
        }
        let notifier = self
            .event(session, notify_on)?
            .notifier_builder()
            .create()
            .map_err(|e| anyhow!("cannot create a notifier: {e:?}"))?;
        let listener = self
            .event(session, wait_on)?
            .listener_builder()
            .create()
            .map_err(|e| anyhow!("cannot create a listener: {e:?}"))?;
        Ok(Wake::Event(Box::new(EventPorts { notifier, listener })))
    }
}

/// How an iceoryx2 receiver learns that a sample is there.
pub(super) enum Wake {
    /// Busy-polling `receive()`.
    Poll,
    /// Blocking on the peer's notification (boxed: the ports are large).
    Event(Box<EventPorts>),
}

/// The event ports of one side: it notifies on one service and listens on the other.
pub(super) struct EventPorts {
    pub(super) notifier: Notifier<ipc::Service>,
    pub(super) listener: Listener<ipc::Service>,
}

impl Wake {
    /// Tells the peer that a sample was sent.
    pub(super) fn notify(&self) -> anyhow::Result<()> {
        if let Wake::Event(ports) = self {
            ports.notifier.notify().map_err(|e| anyhow!("notify failed: {e:?}"))?;
        }
        Ok(())
    }

    /// Calls `attempt` until it gives something, waiting between calls, until `deadline_ns`.
    pub(super) fn wait_for<R>(
        &self,
        deadline_ns: u64,
        watch: Watch,
        mut attempt: impl FnMut() -> anyhow::Result<Option<R>>,
    ) -> anyhow::Result<R> {
        let expired = || anyhow!("nothing received for {} s", RECEIVE_TIMEOUT_NS / 1_000_000_000);
        match self {
            Wake::Poll => {
                let mut spins: u32 = 0;
                loop {
                    if let Some(r) = attempt()? {
                        return Ok(r);
                    }
                    spins = spins.wrapping_add(1);
                    if spins.is_multiple_of(4096) {
                        if monotonic_now_ns() >= deadline_ns {
                            return Err(expired());
                        }
                        watch.check()?;
                    }
                    std::hint::spin_loop();
                }
            }
            Wake::Event(ports) => loop {
                if let Some(r) = attempt()? {
                    return Ok(r);
                }
                let now = monotonic_now_ns();
                if now >= deadline_ns {
                    return Err(expired());
                }
                watch.check()?;
                let slice = Duration::from_nanos(deadline_ns - now).min(WAIT_SLICE);
                match ports.listener.timed_wait(|_| {}, slice) {
                    Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
                    Err(e) => bail!("listener wait failed: {e:?}"),
                }
            },
        }
    }
}

pub(super) type BytesPub = Publisher<ipc::Service, [u8], ()>;

pub(super) type BytesSub = Subscriber<ipc::Service, [u8], ()>;

/// Sends `message` as one `[u8]` sample of its length.
pub(super) fn publish_bytes(publisher: &BytesPub, message: &[u8]) -> anyhow::Result<()> {
    let sample = publisher
        .loan_slice_uninit(message.len())
        .map_err(|e| anyhow!("loan failed: {e:?}"))?
        .write_from_slice(message);
    sample.send().map_err(|e| anyhow!("send failed: {e:?}"))?;
    Ok(())
}

pub(super) fn receive_err(e: impl Debug) -> anyhow::Error {
    anyhow!("receive failed: {e:?}")
}

/// Ping over iceoryx2 with the rig's samples.
pub(super) struct IceRigPing {
    pub(super) publisher: Publisher<ipc::Service, StateSample, ()>,
    pub(super) subscriber: Subscriber<ipc::Service, TorqueSample, ()>,
    pub(super) wake: Wake,
}

impl PingSide for IceRigPing {
    fn exchange(&mut self, seq: u64) -> anyhow::Result<Times> {
        let ping_sent_ns = monotonic_now_ns();
        self.publisher
            .send_copy(ping_state(seq, ping_sent_ns, false))
            .map_err(|e| anyhow!("send failed: {e:?}"))?;
        self.wake.notify()?;
        let deadline = ping_sent_ns + RECEIVE_TIMEOUT_NS;
        loop {
            let torque = self.wake.wait_for(deadline, Watch::NONE, || {
                self.subscriber.receive().map(|s| s.map(|s| *s)).map_err(receive_err)
            })?;
            let ping_recv_ns = monotonic_now_ns();
            if let Some(times) = Times::of_torque(seq, ping_sent_ns, &torque, ping_recv_ns) {
                return Ok(times);
            }
        }
    }

    fn stop(&mut self) -> anyhow::Result<()> {
        self.publisher
            .send_copy(ping_state(u64::MAX, monotonic_now_ns(), true))
            .map_err(|e| anyhow!("send failed: {e:?}"))?;
        self.wake.notify()
    }
}

/// Ping over iceoryx2 with byte messages.
pub(super) struct IceBytesPing {
    pub(super) publisher: BytesPub,
    pub(super) subscriber: BytesSub,
    pub(super) wake: Wake,
    pub(super) out: Vec<u8>,
}

impl PingSide for IceBytesPing {
    fn exchange(&mut self, seq: u64) -> anyhow::Result<Times> {
        let ping_sent_ns = monotonic_now_ns();
        Header::ping(seq, ping_sent_ns).write_to(&mut self.out)?;
        publish_bytes(&self.publisher, &self.out)?;
        self.wake.notify()?;
        let deadline = ping_sent_ns + RECEIVE_TIMEOUT_NS;
        loop {
            let sample = self
                .wake
                .wait_for(deadline, Watch::NONE, || self.subscriber.receive().map_err(receive_err))?;
            let ping_recv_ns = monotonic_now_ns();
            let message = sample.payload();
            if message.len() != self.out.len() {
                return Err(WireError::Length {
                    got: message.len(),
                    want: self.out.len(),
                }
                .into());
            }
            let echo = Header::read_from(message)?;
            if let Some(times) = Times::of_echo(seq, ping_sent_ns, &echo, ping_recv_ns) {
                return Ok(times);
            }
        }
    }

    fn stop(&mut self) -> anyhow::Result<()> {
        Header::stop().write_to(&mut self.out)?;
        publish_bytes(&self.publisher, &self.out)?;
        self.wake.notify()
    }
}

/// Pong over iceoryx2 with the rig's samples.
pub(super) struct IceRigPong {
    pub(super) subscriber: Subscriber<ipc::Service, StateSample, ()>,
    pub(super) publisher: Publisher<ipc::Service, TorqueSample, ()>,
    pub(super) wake: Wake,
}

impl PongSide for IceRigPong {
    fn echo(&mut self, watch: Watch) -> anyhow::Result<bool> {
        let deadline = monotonic_now_ns() + RECEIVE_TIMEOUT_NS;
        let state = self.wake.wait_for(deadline, watch, || {
            self.subscriber.receive().map(|s| s.map(|s| *s)).map_err(receive_err)
        })?;
        let recv_ns = monotonic_now_ns();
        if state.flags & STATE_STOP != 0 {
            return Ok(false);
        }
        let torque = pong_torque(&state, recv_ns, monotonic_now_ns());
        self.publisher
            .send_copy(torque)
            .map_err(|e| anyhow!("send failed: {e:?}"))?;
        self.wake.notify()?;
        Ok(true)
    }
}

/// Pong over iceoryx2 with byte messages.
pub(super) struct IceBytesPong {
    pub(super) subscriber: BytesSub,
    pub(super) publisher: BytesPub,
    pub(super) wake: Wake,
    pub(super) size: usize,
}

impl PongSide for IceBytesPong {
    fn echo(&mut self, watch: Watch) -> anyhow::Result<bool> {
        let deadline = monotonic_now_ns() + RECEIVE_TIMEOUT_NS;
        let sample = self
            .wake
            .wait_for(deadline, watch, || self.subscriber.receive().map_err(receive_err))?;
        let recv_ns = monotonic_now_ns();
        let message = sample.payload();
        if message.len() != self.size {
            return Err(WireError::Length {
                got: message.len(),
                want: self.size,
            }
            .into());
        }
        let header = Header::read_from(message)?;
        if header.is_stop() {
            return Ok(false);
        }
        let echo = header.echo(recv_ns, monotonic_now_ns());
        let mut reply = self
            .publisher
            .loan_slice_uninit(message.len())
            .map_err(|e| anyhow!("loan failed: {e:?}"))?
            .write_from_slice(message);
        echo.write_to(reply.payload_mut())?;
        drop(sample);
        reply.send().map_err(|e| anyhow!("send failed: {e:?}"))?;
        self.wake.notify()?;
        Ok(true)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iceoryx2_names_are_valid_and_scoped_by_the_run() {
        assert_eq!(sanitize("bench 1/2.x"), "bench_1_2_x");
        for run_id in ["bench12345", "odd id/with.dots"] {
            let scratch = Path::new("/work/out/bench/scratch");
            assert!(ice_config(scratch, run_id).is_ok(), "{run_id}");
            let prefix = ice_prefix(run_id);
            assert!(FileName::new(prefix.as_bytes()).is_ok());
            // In the scratch folder, never the shared default root.
            assert!(ice_root(scratch, run_id).starts_with(scratch));
            assert!(!ice_root(scratch, run_id).starts_with("/tmp/iceoryx2"));
            for transport in [Transport::IceoryxPoll, Transport::IceoryxEvent] {
                for direction in ["ping", "pong", "ping-wake", "pong-wake"] {
                    let name = service_name(run_id, transport, Payload::Bytes(65536), direction);
                    assert!(ServiceName::new(&name).is_ok(), "{name}");
                    assert!(name.contains(&sanitize(run_id)));
                }
            }
        }
        assert_ne!(ice_prefix("bench1"), ice_prefix("bench2"));
        // Every service of a run is distinct.
        let a = service_name("r", Transport::IceoryxPoll, Payload::Rig, "ping");
        assert_ne!(a, service_name("r", Transport::IceoryxEvent, Payload::Rig, "ping"));
        assert_ne!(a, service_name("r", Transport::IceoryxPoll, Payload::Bytes(80), "ping"));
        assert_ne!(a, service_name("r", Transport::IceoryxPoll, Payload::Rig, "pong"));
    }
}
