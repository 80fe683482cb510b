//! The rig's side of an external controller (`controller.law = "external"`): the session that
//! lets the user's process open the rig's iceoryx2 resources, the process itself, and the ports
//! the state goes out and the commands come in on (ABI: `twip_shared_types::external`).
//!
//! The rig's controller process (and `twip-rig sim` in lockstep) starts the client and keeps the
//! controller role: a command is read only from a publisher of the client's process or one of its
//! descendants (by the pid iceoryx2 records for the publisher's node), and carries the session's
//! token, which only the client's environment holds.

use crate::transport::{
    PubSubFactory, RigNode, Sub, connect_now, drain_with_origin, notify, rig_config, wait_notified,
};
use anyhow::{Context, anyhow};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
use std::io::Write;
use std::os::unix::fs::OpenOptionsExt;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};
use twip_shared_types::external::{
    ENV_ICEORYX2_CONFIG, ENV_RIG_NAME, ENV_TOKEN, ExternalCommand, ExternalServices, ExternalState,
};

/// What a client needs to join the rig: the iceoryx2 configuration file of the rig's private
/// place, and the session token its commands carry.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Session {
    /// The rig's name.
    pub rig_name: String,
    /// An iceoryx2 configuration file (TOML) with the rig's root path and file prefix (0600).
    pub config_path: PathBuf,
    /// The token, random per session.
    pub token: u64,
}

impl Session {
    /// A new session of the rig `rig_name`: its iceoryx2 configuration written into the rig's
    /// private directory and a fresh token.
    pub fn create(rig_name: &str) -> anyhow::Result<Self> {
        let mut config = rig_config(rig_name)?;
        // A client that opens or creates the services asks for the rig's QoS.
        crate::transport::set_rig_qos_defaults(&mut config);
        let dir = crate::transport::private_dir(rig_name, true)
            .ok_or_else(|| anyhow!("rig {rig_name:?}: no private directory for the external controller's files"))?;
        let config_path = dir.join("external-iceoryx2.toml");
        let text = toml::to_string(&config).context("cannot write the rig's iceoryx2 configuration as TOML")?;
        write_private(&config_path, text.as_bytes())?;
        Ok(Self {
            rig_name: rig_name.to_owned(),
            config_path,
            token: random_token()?,
        })
    }

    /// The environment the client gets.
    pub fn env(&self) -> [(&'static str, String); 3] {
        [
            (ENV_ICEORYX2_CONFIG, self.config_path.display().to_string()),
            (ENV_RIG_NAME, self.rig_name.clone()),
            (ENV_TOKEN, self.token.to_string()),
        ]
    }

    /// The environment as shell lines, for a client started by hand.
    pub fn env_lines(&self) -> String {
        self.env().iter().map(|(k, v)| format!("export {k}={v}\n")).collect()
    }
}

/// Writes `bytes` to `path`, readable by this user only (replacing what was there).
fn write_private(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    let _ = std::fs::remove_file(path);
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)
        .with_context(|| format!("cannot create {}", path.display()))?;
    file.write_all(bytes)
        .with_context(|| format!("cannot write {}", path.display()))
}

fn random_token() -> anyhow::Result<u64> {
    let bytes = crate::shm::random_bytes::<8>().context("for the external controller's token")?;
    // Zero is what a zeroed command carries: never a token.
    Ok(u64::from_le_bytes(bytes).max(1))
}

/// The user's controller process, started from `controller.external.command`.
#[derive(Debug)]
pub struct ExternalProcess {
    child: Child,
    /// The command as one line, for messages.
    pub command: String,
    status: Option<ExitStatus>,
}

impl ExternalProcess {
    /// Starts `argv` (no shell) with the session's environment, in its own process group (a
    /// terminal's Ctrl-C reaches the rig, which ends the client itself) and with SIGTERM when
    /// this process dies.
    #[allow(unsafe_code)]
    pub fn spawn(argv: &[String], session: &Session) -> anyhow::Result<Self> {
        let command = argv.join(" ");
        let Some((program, args)) = argv.split_first() else {
            anyhow::bail!("controller.external.command is empty: nothing to start");
        };
        let mut builder = Command::new(program);
        builder.args(args).stdin(Stdio::null()).envs(session.env());
        // SAFETY: between fork and exec only async-signal-safe calls: setpgid and prctl.
        unsafe {
            builder.pre_exec(|| {
                if libc::setpgid(0, 0) != 0 || libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM as libc::c_ulong) != 0
                {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
        let child = builder
            .spawn()
            .with_context(|| format!("cannot start the external controller `{command}`"))?;
        tracing::info!("external controller `{command}` started (pid {})", child.id());
        Ok(Self {
            child,
            command,
            status: None,
        })
    }

    /// Its process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// How it exited, once it has.
    pub fn exited(&mut self) -> Option<ExitStatus> {
        if self.status.is_none()
            && let Ok(Some(status)) = self.child.try_wait()
        {
            self.status = Some(status);
        }
        self.status
    }

    /// Ends it: `grace` to exit on its own (it was sent the last state), then SIGTERM, then
    /// SIGKILL a second later. Returns how it exited.
    #[allow(unsafe_code)]
    pub fn finish(&mut self, grace: Duration) -> Option<ExitStatus> {
        for (wait, signal) in [
            (grace, Some(libc::SIGTERM)),
            (Duration::from_secs(1), Some(libc::SIGKILL)),
            (Duration::from_secs(1), None),
        ] {
            let until = Instant::now() + wait;
            while Instant::now() < until {
                if let Some(status) = self.exited() {
                    return Some(status);
                }
                std::thread::sleep(Duration::from_millis(5));
            }
            if let Some(signal) = signal {
                // SAFETY: kill(2) on our own child, which has not been reaped (no status yet).
                unsafe { libc::kill(self.child.id() as libc::pid_t, signal) };
            }
        }
        self.exited()
    }
}

impl Drop for ExternalProcess {
    fn drop(&mut self) {
        if self.exited().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Whether `pid` is `ancestor` or one of its descendants (by /proc's parent links).
pub fn is_descendant(pid: u32, ancestor: u32) -> bool {
    let mut current = pid;
    for _ in 0..32 {
        if current == ancestor {
            return true;
        }
        match parent_pid(current) {
            Some(parent) if parent > 1 => current = parent,
            _ => return false,
        }
    }
    false
}

fn parent_pid(pid: u32) -> Option<u32> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // pid (comm) state ppid ...: comm may hold spaces and parentheses; the last ')' ends it.
    let rest = &stat[stat.rfind(')')? + 1..];
    rest.split_whitespace().nth(1)?.parse().ok()
}

/// The rig's ports to the external controller, and the check of who sends commands.
pub struct ExternalPorts {
    state_pub: crate::transport::Pub<ExternalState>,
    state_ready: Notifier<ipc::Service>,
    command_sub: Sub<ExternalCommand>,
    command_ready: Listener<ipc::Service>,
    state_service: PubSubFactory<ExternalState>,
    origin: CommandOrigin,
}

/// Who may send commands: the client's process tree, armed with its first publisher.
struct CommandOrigin {
    command_service: PubSubFactory<ExternalCommand>,
    /// The client's pid when the rig started it (`None`: started by hand, any local process of
    /// this user may answer, the token decides).
    client_pid: Option<u32>,
    armed: Option<u128>,
    last_foreign: Option<u128>,
    /// Commands from a publisher that is not the client's.
    foreign: u64,
}

impl ExternalPorts {
    /// Opens the external services of `node`'s rig; commands are taken only from `client_pid`
    /// and its descendants when given.
    pub fn open(node: &RigNode, client_pid: Option<u32>) -> anyhow::Result<Self> {
        let names = ExternalServices::for_rig(node.rig_name());
        let command_service = node.service::<ExternalCommand>(&names.command)?;
        let command_sub = command_service
            .subscriber_builder()
            .buffer_size(16)
            .create()
            .map_err(|e| anyhow!("cannot create a subscriber on {:?}: {e:?}", names.command))?;
        let state_service = node.service::<ExternalState>(&names.state)?;
        let state_pub = state_service
            .publisher_builder()
            .create()
            .map_err(|e| anyhow!("cannot create a publisher on {:?}: {e:?}", names.state))?;
        Ok(Self {
            state_pub,
            state_service,
            state_ready: node.notifier(&names.state_ready)?,
            command_sub,
            command_ready: node.listener(&names.command_ready)?,
            origin: CommandOrigin {
                command_service,
                client_pid,
                armed: None,
                last_foreign: None,
                foreign: 0,
            },
        })
    }

    /// Takes commands only from `pid` and its descendants from now on (the client the rig started).
    pub fn set_client_pid(&mut self, pid: u32) {
        self.origin.client_pid = Some(pid);
    }

    /// Commands from a publisher that is not the client's so far (rejected, never used).
    pub fn foreign(&self) -> u64 {
        self.origin.foreign
    }

    /// True once the client has a subscriber on the state and a publisher on the commands.
    pub fn client_connected(&self) -> bool {
        let mut publisher = false;
        let origin = &self.origin;
        origin.command_service.dynamic_config().list_publishers(|d| {
            publisher |= origin.is_client(d.node_id.pid::<ipc::Service>().ok().map(|p| p.value() as u32));
            CallbackProgression::Continue
        });
        // The rig holds no subscriber on the state: any subscriber there is a client's.
        publisher && self.state_service.dynamic_config().number_of_subscribers() > 0
    }

    /// Connects the state publisher and notifier before the first state.
    pub fn connect(&self) {
        connect_now(&self.state_pub);
    }

    /// Sends `state` and wakes the client.
    pub fn send(&self, state: ExternalState) -> bool {
        let sent = crate::transport::publish(&self.state_pub, state);
        notify(&self.state_ready);
        sent
    }

    /// Every command received so far from the client: `each` gets it, `foreign(first)` counts
    /// one from any other publisher (never used).
    pub fn drain(&mut self, mut each: impl FnMut(ExternalCommand), mut foreign: impl FnMut(bool)) -> usize {
        let origin = &mut self.origin;
        drain_with_origin(&self.command_sub, |command, publisher| {
            if origin.accepts(publisher) {
                each(command);
            } else {
                origin.foreign += 1;
                let first = origin.last_foreign != Some(publisher);
                origin.last_foreign = Some(publisher);
                foreign(first);
            }
        })
    }

    /// Sleeps until the client says a command is out, at most `timeout_ns`; false at once when
    /// the wait failed (the caller then polls).
    pub fn wait(&self, timeout_ns: u64) -> bool {
        wait_notified(&self.command_ready, timeout_ns)
    }
}

impl CommandOrigin {
    fn is_client(&self, pid: Option<u32>) -> bool {
        match (self.client_pid, pid) {
            (None, _) => true,
            (Some(client), Some(pid)) => is_descendant(pid, client),
            (Some(_), None) => false,
        }
    }

    /// Arms with the first publisher of the client's process tree and accepts only it after.
    fn accepts(&mut self, publisher: u128) -> bool {
        if let Some(armed) = self.armed {
            return armed == publisher;
        }
        if self.last_foreign == Some(publisher) {
            return false;
        }
        let mut pid = None;
        self.command_service.dynamic_config().list_publishers(|d| {
            if d.publisher_id.value() == publisher {
                pid = d.node_id.pid::<ipc::Service>().ok().map(|p| p.value() as u32);
                return CallbackProgression::Stop;
            }
            CallbackProgression::Continue
        });
        // A publisher gone before it could be looked up is not the client's to arm with.
        let ok = pid.is_some() && self.is_client(pid);
        if ok {
            self.armed = Some(publisher);
        } else {
            tracing::error!(
                "rig: rejected an external command from publisher {publisher:#x} of pid {}, which is not the \
                 external controller's{}",
                pid.map_or("?".into(), |p| p.to_string()),
                self.client_pid.map_or(String::new(), |c| format!(" (pid {c})"))
            );
        }
        ok
    }
}
