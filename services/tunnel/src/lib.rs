//! `twip-rig tunnel`: a rig's services joined to another host's iceoryx2 through iceoryx2's link
//! (`iceoryx2-link` with its tunnel backend and Zenoh carrier), so that a monitor on a laptop
//! sees the robot's rig. Built with the `remote` feature only.
//!
//! One tunnel runs on each host, in the rig's iceoryx2 domain there (the rig name picks the
//! prefix and root path, [`transport::rig_config`]); the link bridges every publish–subscribe
//! service named `twip/<rig>/*`, sample bytes as they are (both sides run the same payload
//! types). What this module adds to the library:
//! - No sample lost at 1 kHz. The tunnel's subscriber on each rig service takes the service's
//!   buffer ([`transport::SUBSCRIBER_BUFFER`], not iceoryx2's default of 2), the loop propagates
//!   every [`TunnelOptions::poll_ns`] (1 ms, not the CLI's 100 ms) and at once when the carrier
//!   wakes it on an arrival, and the carrier's inbox holds 4096 frames per service, not 64
//!   (vendor/iceoryx2-integrations-zenoh-link-carrier/PATCHES.md). Discovery, which lists the
//!   domain's services from the file system, runs only every [`TunnelOptions::discovery_ns`].
//! - The control loop never waits for it: the rig's services overflow safely (a full
//!   subscriber loses its oldest sample, a publisher never blocks), so a slow tunnel or network
//!   only costs the tunnel's own samples.
//! - On the remote host (`--remote`) the tunnel holds the rig's four roles
//!   ([`twip_common::roles`]) and announces its own publishers for them, since every sample it
//!   brings in comes from its publisher there. A `twip-rig monitor --remote` accepts them as it
//!   accepts the roles' samples at home; a plant, controller or ordinary monitor started there
//!   is refused its role instead of contending with the robot's. The remote monitor publishes
//!   nothing, so nothing flows back into the rig; a sample that did would still be rejected by
//!   the rig's receivers as foreign (the tunnel's publisher holds no role on the robot).
//! - The services the tunnel mirrors are made with the rig's QoS
//!   ([`transport::set_rig_qos_defaults`]), so the rig's processes can open them in any order.
//!
//! Both sides trust each other and the network (the link checks frames for shape, not
//! content); the link calls itself a prototype.

use anyhow::{Context, anyhow};
use iceoryx2::identifiers::UniqueNodeId;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::PortFactory;
use iceoryx2_integrations_zenoh_link_carrier::ZenohCarrier;
use iceoryx2_link::Link;
use iceoryx2_link_tunnel::Tunnel;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;
use twip_common::roles::RoleClaim;
use twip_common::transport::{self, PubSubFactory, SUBSCRIBER_BUFFER, open_service};
use twip_runtime::clock::monotonic_now_ns;
use twip_shared_types::payload::{Heartbeat, RigEvent, Role, ServiceNames, StateSample, TimingStats, TorqueSample};

/// The link over Zenoh between this domain's services and the peers'.
type ZenohLink = Link<ipc::Service, Tunnel<ZenohCarrier>>;

/// Default period of the propagation loop, ns: well under the 256 ms a subscriber buffers.
pub const DEFAULT_POLL_NS: u64 = 1_000_000;
/// Default period of discovery (listing the domain's services and the peers' offers), ns.
pub const DEFAULT_DISCOVERY_NS: u64 = 100_000_000;
/// The shortest poll period accepted, ns.
pub const MIN_POLL_NS: u64 = 100_000;
/// The longest poll period accepted, ns: a subscriber buffers [`SUBSCRIBER_BUFFER`] samples,
/// 256 ms at 1 kHz; half of that leaves room for a late wake-up.
pub const MAX_POLL_NS: u64 = 100_000_000;

/// The roles a remote tunnel holds for the rig it brings in.
const RELAYED_ROLES: [Role; 4] = [Role::Plant, Role::Controller, Role::Monitor, Role::Launcher];

/// How the tunnel reaches its peers and how often it works.
#[derive(Clone, Debug, PartialEq)]
pub struct TunnelOptions {
    /// Zenoh endpoints to listen on (`tcp/0.0.0.0:7447`).
    pub listen: Vec<String>,
    /// Zenoh endpoints to connect to (`tcp/robot:7447`).
    pub connect: Vec<String>,
    /// Zenoh multicast scouting; `None`: on only when no endpoint and no config file is given.
    pub multicast_scouting: Option<bool>,
    /// A Zenoh configuration file (JSON5) the flags are applied on top of.
    pub zenoh_config: Option<PathBuf>,
    /// This host is the remote end: hold the rig's roles for the samples brought in.
    pub remote: bool,
    /// Propagation period, ns.
    pub poll_ns: u64,
    /// Discovery period, ns.
    pub discovery_ns: u64,
}

impl Default for TunnelOptions {
    fn default() -> Self {
        Self {
            listen: Vec::new(),
            connect: Vec::new(),
            multicast_scouting: None,
            zenoh_config: None,
            remote: false,
            poll_ns: DEFAULT_POLL_NS,
            discovery_ns: DEFAULT_DISCOVERY_NS,
        }
    }
}

impl TunnelOptions {
    /// Checks the periods and endpoints; errors name the flag, the value and the allowed range.
    pub fn validate(&self) -> anyhow::Result<()> {
        if !(MIN_POLL_NS..=MAX_POLL_NS).contains(&self.poll_ns) {
            anyhow::bail!(
                "--poll-us {}: allowed {}..={} µs (the rig's subscribers buffer {SUBSCRIBER_BUFFER} samples, \
                 {SUBSCRIBER_BUFFER} ms at 1 kHz)",
                self.poll_ns / 1000,
                MIN_POLL_NS / 1000,
                MAX_POLL_NS / 1000
            );
        }
        if !(self.poll_ns..=10_000_000_000).contains(&self.discovery_ns) {
            anyhow::bail!(
                "--discovery-ms {}: allowed from the poll period ({} µs) to 10000 ms",
                self.discovery_ns / 1_000_000,
                self.poll_ns / 1000
            );
        }
        for (flag, endpoint) in self
            .listen
            .iter()
            .map(|e| ("--listen", e))
            .chain(self.connect.iter().map(|e| ("--connect", e)))
        {
            let well_formed = endpoint
                .split_once('/')
                .is_some_and(|(proto, addr)| !proto.is_empty() && !addr.is_empty());
            if !well_formed {
                anyhow::bail!(
                    "{flag} {endpoint:?}: a Zenoh endpoint is <protocol>/<address>, e.g. tcp/192.168.1.20:7447"
                );
            }
            if !endpoint.starts_with("tcp/") {
                anyhow::bail!("{flag} {endpoint:?}: this build of twip-rig speaks Zenoh over tcp/ only");
            }
        }
        Ok(())
    }

    /// The Zenoh configuration: the file (or Zenoh's defaults), peer mode, the endpoints, and
    /// multicast scouting off unless asked for or nothing else says where the peers are.
    pub fn zenoh_config(&self) -> anyhow::Result<zenoh::Config> {
        let mut config = match &self.zenoh_config {
            Some(path) => zenoh::Config::from_file(path)
                .map_err(|e| anyhow!("cannot read the Zenoh config {}: {e}", path.display()))?,
            None => zenoh::Config::default(),
        };
        let json_list = |items: &[String]| serde_json::to_string(items).unwrap_or_else(|_| "[]".into());
        let mut set = |key: &str, value: &str| {
            config
                .insert_json5(key, value)
                .map_err(|e| anyhow!("Zenoh config {key} = {value}: {e}"))
        };
        if !self.listen.is_empty() {
            set("listen/endpoints", &json_list(&self.listen))?;
        }
        if !self.connect.is_empty() {
            set("connect/endpoints", &json_list(&self.connect))?;
        }
        let explicit = !self.listen.is_empty() || !self.connect.is_empty();
        match self.multicast_scouting {
            Some(on) => set("scouting/multicast/enabled", if on { "true" } else { "false" })?,
            None if explicit => set("scouting/multicast/enabled", "false")?,
            None => {}
        }
        Ok(config)
    }
}

/// What a tunnel did, for its last log line.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TunnelReport {
    /// Rig services the tunnel held a bridge on at the end (it holds a publisher on each).
    pub bridged_services: usize,
    /// Propagation passes.
    pub passes: u64,
    /// Passes in which propagation failed on some bridge.
    pub failed_passes: u64,
}

/// The rig's five services, held open with the rig's QoS by the tunnel's second node; their
/// publisher lists tell the link's own publishers.
struct RigServices {
    names: ServiceNames,
    state: PubSubFactory<StateSample>,
    torque: PubSubFactory<TorqueSample>,
    stats: PubSubFactory<TimingStats>,
    events: PubSubFactory<RigEvent>,
    heartbeat: PubSubFactory<Heartbeat>,
}

/// The id of the publisher `node` holds on the service of `factory`, if any.
fn own_publisher<T: ZeroCopySend + std::fmt::Debug + Copy + 'static>(
    factory: &PubSubFactory<T>,
    node: &UniqueNodeId,
) -> Option<u128> {
    let mut id = None;
    factory.dynamic_config().list_publishers(|details| {
        if details.node_id == *node {
            id = Some(details.publisher_id.value());
        }
        CallbackProgression::Continue
    });
    id
}

impl RigServices {
    fn open(node: &Node<ipc::Service>, rig_name: &str) -> anyhow::Result<Self> {
        let names = ServiceNames::for_rig(rig_name);
        Ok(Self {
            state: open_service(node, &names.state)?,
            torque: open_service(node, &names.torque)?,
            stats: open_service(node, &names.stats)?,
            events: open_service(node, &names.events)?,
            heartbeat: open_service(node, &names.heartbeat)?,
            names,
        })
    }

    /// (stream, the publisher id `node` holds on it) for each stream it holds one on.
    fn own_publishers(&self, node: &UniqueNodeId) -> Vec<(&'static str, u128)> {
        [
            ("state", own_publisher(&self.state, node)),
            ("torque", own_publisher(&self.torque, node)),
            ("stats", own_publisher(&self.stats, node)),
            ("events", own_publisher(&self.events, node)),
            ("heartbeat", own_publisher(&self.heartbeat, node)),
        ]
        .into_iter()
        .filter_map(|(stream, id)| id.map(|id| (stream, id)))
        .collect()
    }

    /// True when `name` is one of the rig's services.
    fn admits(names: &ServiceNames, name: &str) -> bool {
        [
            &names.state,
            &names.torque,
            &names.stats,
            &names.events,
            &names.heartbeat,
        ]
        .iter()
        .any(|n| n.as_str() == name)
    }
}

/// Runs the tunnel of the rig `rig_name` until `stop` is set.
///
/// Errors: bad options, the rig's iceoryx2 domain or the Zenoh session cannot be set up, or
/// (with `remote`) a role of the rig is held by a process on this host.
pub fn run(rig_name: &str, options: &TunnelOptions, stop: &AtomicBool) -> anyhow::Result<TunnelReport> {
    options.validate()?;
    let zenoh_config = options.zenoh_config()?;
    let mut claims = Vec::new();
    if options.remote {
        for role in RELAYED_ROLES {
            let claim = RoleClaim::take(rig_name, role).with_context(|| {
                format!(
                    "a tunnel with --remote holds the rig's roles on this host for the samples it brings in; stop the \
                     {} of rig {rig_name:?} here (a monitor of a remote rig runs as `twip-rig monitor --remote`)",
                    role.name()
                )
            })?;
            claims.push(claim);
        }
    }
    let mut config = transport::rig_config(rig_name)?;
    transport::set_rig_qos_defaults(&mut config);
    let cleaned = transport::remove_dead_nodes(&config);
    if cleaned > 0 {
        tracing::info!("removed the stale resources of {cleaned} dead iceoryx2 node(s) of rig {rig_name:?}");
    }
    let node = |what: &str| {
        let name = NodeName::new(&format!("twip-{rig_name}-{what}")).map_err(|e| anyhow!("node name: {e:?}"))?;
        NodeBuilder::new()
            .name(&name)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| anyhow!("cannot create the iceoryx2 node of the {what}: {e:?}"))
    };
    // The rig's services held by a node other than the link's: the link sees them as local
    // services from the start and exports them, on both hosts, so a bridge is opened once and its
    // publisher (announced in the claims) stays the same when the rig's processes come and go.
    let services_node = node("tunnel-services")?;
    let services = RigServices::open(&services_node, rig_name)?;
    let link_node = node("tunnel")?;
    let carrier = ZenohCarrier::create(zenoh_config).map_err(|e| anyhow!("cannot open the Zenoh session: {e}"))?;
    let names = services.names.clone();
    let mut link: ZenohLink = Link::new(link_node, Tunnel::new(carrier, &config))
        .with_filter(move |name: &ServiceName| RigServices::admits(&names, name.as_str()));
    let wake = link
        .listener()
        .map_err(|e| anyhow!("cannot create the tunnel's wake-up listener: {e:?}"))?;
    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| anyhow!("cannot create the tunnel's wait set: {e:?}"))?;
    let _on_arrival = waitset
        .attach_notification(&wake)
        .map_err(|e| anyhow!("cannot attach the tunnel's wake-up listener: {e:?}"))?;
    let _on_tick = waitset
        .attach_interval(Duration::from_nanos(options.poll_ns))
        .map_err(|e| anyhow!("cannot attach the tunnel's poll interval: {e:?}"))?;
    tracing::info!(
        "tunnel of rig {rig_name:?}{}: listen {:?}, connect {:?}, poll {} µs, discovery {} ms",
        if options.remote {
            " (remote end: holds the rig's roles here)"
        } else {
            ""
        },
        options.listen,
        options.connect,
        options.poll_ns / 1000,
        options.discovery_ns / 1_000_000
    );

    let mut report = TunnelReport::default();
    let mut announced: Vec<(&'static str, u128)> = Vec::new();
    let mut next_discovery = 0;
    let mut failure: Option<anyhow::Error> = None;
    let result = waitset.wait_and_process(|_| {
        if let Err(e) = wake.try_wait(|_| {}) {
            tracing::debug!("draining the tunnel's wake-up: {e:?}");
        }
        let now = monotonic_now_ns();
        if now >= next_discovery {
            next_discovery = now + options.discovery_ns;
            if let Err(e) = link.discover() {
                tracing::warn!("tunnel discovery: {e}");
            }
            // Before anything is propagated through a new bridge, its publisher is vouched for.
            let own = services.own_publishers(link.node().id());
            if own != announced {
                if options.remote {
                    for claim in &mut claims {
                        if let Err(e) = claim.announce(&own) {
                            failure = Some(anyhow!("cannot write a role claim of rig {rig_name:?}: {e}"));
                            return CallbackProgression::Stop;
                        }
                    }
                }
                let streams: Vec<&str> = own.iter().map(|(s, _)| *s).collect();
                tracing::info!("tunnel of rig {rig_name:?}: bridging {streams:?}");
                report.bridged_services = own.len();
                announced = own;
            }
        }
        report.passes += 1;
        if let Err(e) = link.propagate() {
            report.failed_passes += 1;
            tracing::debug!("tunnel propagation: {e}");
        }
        if stop.load(Ordering::Relaxed) {
            CallbackProgression::Stop
        } else {
            CallbackProgression::Continue
        }
    });
    if let Some(e) = failure {
        return Err(e);
    }
    result.map_err(|e| anyhow!("the tunnel's wait set failed: {e:?}"))?;
    tracing::info!(
        "tunnel of rig {rig_name:?} stopped: {} services bridged, {} passes ({} with a failed bridge)",
        report.bridged_services,
        report.passes,
        report.failed_passes
    );
    Ok(report)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn explicit_endpoints_turn_multicast_scouting_off() {
        let options = TunnelOptions {
            connect: vec!["tcp/127.0.0.1:7447".into()],
            ..TunnelOptions::default()
        };
        let config = options.zenoh_config().unwrap();
        assert_eq!(config.get_json("scouting/multicast/enabled").unwrap(), "false");
        assert_eq!(
            config.get_json("connect/endpoints").unwrap().replace(' ', ""),
            r#"["tcp/127.0.0.1:7447"]"#
        );
        let asked = TunnelOptions {
            multicast_scouting: Some(true),
            ..options
        };
        assert_eq!(
            asked
                .zenoh_config()
                .unwrap()
                .get_json("scouting/multicast/enabled")
                .unwrap(),
            "true"
        );
    }

    #[test]
    fn bad_options_name_the_flag_and_the_range() {
        let slow = TunnelOptions {
            poll_ns: 500_000_000,
            ..TunnelOptions::default()
        };
        let message = slow.validate().unwrap_err().to_string();
        assert!(
            message.contains("--poll-us 500000") && message.contains("100..=100000"),
            "{message}"
        );
        let udp = TunnelOptions {
            listen: vec!["udp/0.0.0.0:7447".into()],
            ..TunnelOptions::default()
        };
        assert!(udp.validate().unwrap_err().to_string().contains("tcp/ only"));
        let bare = TunnelOptions {
            connect: vec!["robot:7447".into()],
            ..TunnelOptions::default()
        };
        assert!(
            bare.validate()
                .unwrap_err()
                .to_string()
                .contains("<protocol>/<address>")
        );
        assert!(TunnelOptions::default().validate().is_ok());
    }

    #[test]
    fn only_the_rigs_services_are_bridged() {
        let names = ServiceNames::for_rig("bench");
        assert!(RigServices::admits(&names, "twip/bench/state"));
        assert!(RigServices::admits(&names, "twip/bench/heartbeat"));
        assert!(!RigServices::admits(&names, "twip/other/state"));
        assert!(!RigServices::admits(&names, "twip/bench/state2"));
        assert!(!RigServices::admits(&names, "link/wake/1"));
    }
}
