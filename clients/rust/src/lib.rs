//! A TWIP controller of your own in the rig: the client side of the external-controller ABI
//! (`controller.law = "external"`, docs/external-controller.md).
//!
//! The rig starts your program with three environment variables ([`ENV_ICEORYX2_CONFIG`],
//! [`ENV_RIG_NAME`], [`ENV_TOKEN`]); [`Client::from_env`] joins the rig with them, and
//! [`run_controller`] runs your law on every state until the rig says the run is over:
//!
//! ```no_run
//! // u = −K (X − X̄): the state and the target come in every ExternalState.
//! let k = [-120.0, -35.0, -2.2, -4.1];
//! twip_client::run_controller(|s| {
//!     -(0..4).map(|i| k[i] * (s.state[i] - s.target[i])).sum::<f64>()
//! })
//! .expect("the rig ran the controller");
//! ```
//!
//! The rig checks every command (finite, within the limit, echoing the state, in time) and
//! counts the rest; a command it rejects never reaches the plant. The delay is real: a command
//! acts `τ` after [`ExternalState::issued_ns`]. [`Predictor`] is the rig's own predictor of
//! Theorem 1, for a law that wants to act on the state at the acting instant.

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use std::time::{Duration, Instant};

pub use twip_controller::LinearModel;
pub use twip_controller::predictor::{IssuedCommand, Prediction, Predictor};
pub use twip_shared_types::ModelParams;
pub use twip_shared_types::external::{
    ENV_ICEORYX2_CONFIG, ENV_RIG_NAME, ENV_TOKEN, EXTERNAL_ABI_VERSION, EXTERNAL_LAST, ExternalCommand,
    ExternalServices, ExternalState,
};

/// Why the client stopped.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// An environment variable the rig sets is missing or malformed.
    #[error("environment variable {name}: {problem} (the rig sets it when it starts the controller)")]
    Environment {
        /// The variable.
        name: &'static str,
        /// What is wrong with it.
        problem: String,
    },
    /// iceoryx2 refused something; the message says what.
    #[error("iceoryx2: {0}")]
    Iceoryx2(String),
    /// No state came for this long.
    #[error("no state from the rig for {0:.1} s: the rig is gone")]
    RigSilent(f64),
    /// The rig speaks another ABI version.
    #[error("the rig speaks external-controller ABI version {got}, this client {EXTERNAL_ABI_VERSION}")]
    AbiVersion {
        /// The rig's.
        got: u32,
    },
}

fn iox(what: &str, e: impl std::fmt::Debug) -> ClientError {
    ClientError::Iceoryx2(format!("{what}: {e:?}"))
}

/// A connection to the rig's external-controller services.
pub struct Client {
    state_sub: Subscriber<ipc::Service, ExternalState, ()>,
    state_ready: Listener<ipc::Service>,
    command_pub: Publisher<ipc::Service, ExternalCommand, ()>,
    command_ready: Notifier<ipc::Service>,
    token: u64,
    /// Kept as long as the ports.
    _node: Node<ipc::Service>,
}

impl Client {
    /// Joins the rig the environment names ([`ENV_ICEORYX2_CONFIG`], [`ENV_RIG_NAME`],
    /// [`ENV_TOKEN`]).
    pub fn from_env() -> Result<Self, ClientError> {
        let var = |name: &'static str| {
            std::env::var(name).map_err(|e| ClientError::Environment {
                name,
                problem: e.to_string(),
            })
        };
        let config_path = var(ENV_ICEORYX2_CONFIG)?;
        let rig_name = var(ENV_RIG_NAME)?;
        let token = var(ENV_TOKEN)?.parse::<u64>().map_err(|e| ClientError::Environment {
            name: ENV_TOKEN,
            problem: format!("not a decimal u64: {e}"),
        })?;
        Self::connect_with_file(&config_path, &rig_name, token)
    }

    /// Joins the rig `rig_name` with the iceoryx2 configuration file at `config_path` and the
    /// session `token` (what [`Client::from_env`] reads from the environment).
    pub fn connect_with_file(config_path: &str, rig_name: &str, token: u64) -> Result<Self, ClientError> {
        let path = FilePath::new(config_path.as_bytes()).map_err(|e| iox("the configuration path", e))?;
        let config = Config::from_file(&path).map_err(|e| iox(&format!("reading {config_path}"), e))?;
        Self::connect(&config, rig_name, token)
    }

    /// Joins the rig `rig_name` with an iceoryx2 `config` and the session `token`.
    pub fn connect(config: &Config, rig_name: &str, token: u64) -> Result<Self, ClientError> {
        let node = NodeBuilder::new()
            .config(config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| iox("creating a node", e))?;
        let names = ExternalServices::for_rig(rig_name);
        let name = |s: &str| ServiceName::new(s).map_err(|e| iox(s, e));
        let state_sub = node
            .service_builder(&name(&names.state)?)
            .publish_subscribe::<ExternalState>()
            .open_or_create()
            .map_err(|e| iox(&names.state, e))?
            .subscriber_builder()
            .create()
            .map_err(|e| iox("a state subscriber", e))?;
        let command_pub = node
            .service_builder(&name(&names.command)?)
            .publish_subscribe::<ExternalCommand>()
            .open_or_create()
            .map_err(|e| iox(&names.command, e))?
            .publisher_builder()
            .create()
            .map_err(|e| iox("a command publisher", e))?;
        let event = |s: &str| {
            node.service_builder(&name(s)?)
                .event()
                .open_or_create()
                .map_err(|e| iox(s, e))
        };
        let state_ready = event(&names.state_ready)?
            .listener_builder()
            .create()
            .map_err(|e| iox("a state listener", e))?;
        let command_ready = event(&names.command_ready)?
            .notifier_builder()
            .create()
            .map_err(|e| iox("a command notifier", e))?;
        Ok(Self {
            state_sub,
            state_ready,
            command_pub,
            command_ready,
            token,
            _node: node,
        })
    }

    /// The newest state sent since the last call (older ones are skipped: only the newest may
    /// be answered), waiting up to `timeout` for one; `None` when none came.
    pub fn next_state(&mut self, timeout: Duration) -> Result<Option<ExternalState>, ClientError> {
        let until = Instant::now() + timeout;
        loop {
            let mut newest = None;
            while let Some(sample) = self.state_sub.receive().map_err(|e| iox("receiving a state", e))? {
                newest = Some(*sample);
            }
            if let Some(state) = newest {
                if state.abi_version != EXTERNAL_ABI_VERSION {
                    return Err(ClientError::AbiVersion { got: state.abi_version });
                }
                return Ok(Some(state));
            }
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            // A failed wait falls back to polling every 50 µs.
            if self.state_ready.timed_wait(|_| {}, left).is_err() {
                std::thread::sleep(Duration::from_micros(50).min(left));
            }
        }
    }

    /// Answers `state` with `torque_nm` (and `client_value`, recorded by the rig, free for you).
    pub fn reply(&self, state: &ExternalState, torque_nm: f64, client_value: u64) -> Result<(), ClientError> {
        self.command_pub
            .send_copy(ExternalCommand {
                abi_version: EXTERNAL_ABI_VERSION,
                reserved: 0,
                state_seq: state.seq,
                issued_ns: state.issued_ns,
                token: self.token,
                torque_nm,
                client_value,
            })
            .map_err(|e| iox("sending a command", e))?;
        // Only a quicker wake-up for the rig: a lost notification costs it at most 50 µs.
        let _ = self.command_ready.notify();
        Ok(())
    }
}

/// What a run of [`run_controller`] did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RunSummary {
    /// States answered.
    pub answered: u64,
}

/// How long [`run_controller`] waits for a state before it takes the rig for gone.
pub const RIG_SILENCE: Duration = Duration::from_secs(10);

/// Joins the rig from the environment and answers every state with `law(state)` until the rig
/// sends the last one ([`EXTERNAL_LAST`]).
pub fn run_controller(mut law: impl FnMut(&ExternalState) -> f64) -> Result<RunSummary, ClientError> {
    let mut client = Client::from_env()?;
    let mut summary = RunSummary::default();
    loop {
        let Some(state) = client.next_state(RIG_SILENCE)? else {
            return Err(ClientError::RigSilent(RIG_SILENCE.as_secs_f64()));
        };
        if state.flags & EXTERNAL_LAST != 0 {
            return Ok(summary);
        }
        let started = Instant::now();
        let torque_nm = law(&state);
        client.reply(&state, torque_nm, started.elapsed().as_nanos() as u64)?;
        summary.answered += 1;
    }
}
