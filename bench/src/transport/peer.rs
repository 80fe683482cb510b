//! The peer's side of the benchmark's control: its command line (`twip-rig bench-peer ARGS`),
//! the line protocol on its stdin and stdout (see the [group's documentation](super)), the
//! scheduling each side asks for, and [`Peer`], the peer process as ping holds it.

use super::{Payload, Transport};
use anyhow::{Context, anyhow, bail};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::Duration;
use twip_runtime::{RtRequest, rt_setup};

/// How long the ping side waits for a line from the peer.
pub(super) const CONTROL_TIMEOUT: Duration = Duration::from_secs(15);

/// How long the peer gets to exit after `quit`.
pub(super) const EXIT_TIMEOUT: Duration = Duration::from_secs(5);

/// The peer's arguments: `--run-id ID --scratch DIR [--cpu N|none] [--fifo P|none]`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(super) struct PeerArgs {
    /// [`BenchOptions::run_id`].
    pub(super) run_id: String,
    /// [`BenchOptions::scratch`].
    pub(super) scratch: PathBuf,
    /// The CPU to pin to.
    pub(super) cpu: Option<usize>,
    /// The SCHED_FIFO priority to run at (only when pinned).
    pub(super) fifo: Option<u8>,
}

impl PeerArgs {
    pub(super) fn to_args(&self) -> anyhow::Result<Vec<String>> {
        let scratch = self
            .scratch
            .to_str()
            .ok_or_else(|| anyhow!("the scratch folder {} is not UTF-8", self.scratch.display()))?;
        let or_none = |v: Option<String>| v.unwrap_or_else(|| "none".to_owned());
        Ok(vec![
            "--run-id".into(),
            self.run_id.clone(),
            "--scratch".into(),
            scratch.into(),
            "--cpu".into(),
            or_none(self.cpu.map(|c| c.to_string())),
            "--fifo".into(),
            or_none(self.fifo.map(|p| p.to_string())),
        ])
    }

    pub(super) fn parse(args: &[String]) -> anyhow::Result<Self> {
        fn optional<T: std::str::FromStr>(flag: &str, value: &str) -> anyhow::Result<Option<T>> {
            if value == "none" {
                Ok(None)
            } else {
                value
                    .parse()
                    .map(Some)
                    .map_err(|_| anyhow!("{flag} {value:?} is neither a number in range nor \"none\""))
            }
        }
        let (mut run_id, mut scratch, mut cpu, mut fifo) = (None, None, None, None);
        let mut it = args.iter();
        while let Some(flag) = it.next() {
            let value = it.next().ok_or_else(|| anyhow!("{flag} needs a value"))?;
            match flag.as_str() {
                "--run-id" => run_id = Some(value.clone()),
                "--scratch" => scratch = Some(PathBuf::from(value)),
                "--cpu" => cpu = optional::<usize>(flag, value)?,
                "--fifo" => fifo = optional::<u8>(flag, value)?,
                other => bail!("unknown bench-peer argument {other:?}"),
            }
        }
        let run_id = run_id.ok_or_else(|| anyhow!("bench-peer needs --run-id"))?;
        if run_id.is_empty() {
            bail!("--run-id is empty");
        }
        let scratch = scratch.ok_or_else(|| anyhow!("bench-peer needs --scratch"))?;
        Ok(Self {
            run_id,
            scratch,
            cpu,
            fifo,
        })
    }
}

/// One session of the peer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) struct Session {
    pub(super) transport: Transport,
    pub(super) payload: Payload,
    /// UDP: the port ping listens on.
    pub(super) ping_port: Option<u16>,
}

/// A line from ping to the peer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum PeerCommand {
    /// `session <transport> <payload> [<port>]`.
    Session(Session),
    /// `quit`.
    Quit,
}

impl PeerCommand {
    pub(super) fn line(&self) -> String {
        match self {
            PeerCommand::Quit => "quit".to_owned(),
            PeerCommand::Session(s) => {
                let mut line = format!("session {} {}", s.transport.name(), s.payload.token());
                if let Some(port) = s.ping_port {
                    line.push_str(&format!(" {port}"));
                }
                line
            }
        }
    }

    pub(super) fn parse(line: &str) -> anyhow::Result<Self> {
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["quit"] => Ok(PeerCommand::Quit),
            ["session", transport, payload, rest @ ..] => {
                let transport =
                    Transport::parse(transport).ok_or_else(|| anyhow!("unknown transport {transport:?}"))?;
                let payload = Payload::parse_token(payload)?;
                let ping_port = match (transport, rest) {
                    (Transport::Udp, [port]) => Some(
                        port.parse()
                            .map_err(|_| anyhow!("UDP port {port:?} is not a port number"))?,
                    ),
                    (Transport::Udp, _) => bail!("a udp session needs exactly one port: {line:?}"),
                    (_, []) => None,
                    (_, _) => bail!("trailing words in {line:?}"),
                };
                Ok(PeerCommand::Session(Session {
                    transport,
                    payload,
                    ping_port,
                }))
            }
            _ => bail!("unknown command {line:?}"),
        }
    }
}

/// A line from the peer to ping.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(super) enum PeerReply {
    /// `hello <conditions>`: started, with its scheduling.
    Hello(String),
    /// `ready [<port>]`: the session's endpoint is up (UDP: on this port).
    Ready(Option<u16>),
    /// `done <n>`: the session ended after echoing n messages.
    Done(u64),
    /// `error <why>`.
    Error(String),
}

impl PeerReply {
    pub(super) fn line(&self) -> String {
        let one_line = |s: &str| s.replace(['\n', '\r'], " ");
        match self {
            PeerReply::Hello(label) => format!("hello {}", one_line(label)),
            PeerReply::Ready(None) => "ready".to_owned(),
            PeerReply::Ready(Some(port)) => format!("ready {port}"),
            PeerReply::Done(n) => format!("done {n}"),
            PeerReply::Error(why) => format!("error {}", one_line(why)),
        }
    }

    pub(super) fn parse(line: &str) -> anyhow::Result<Self> {
        let (word, rest) = line.trim_end().split_once(' ').unwrap_or((line.trim_end(), ""));
        match word {
            "hello" => Ok(PeerReply::Hello(rest.to_owned())),
            "ready" if rest.is_empty() => Ok(PeerReply::Ready(None)),
            "ready" => Ok(PeerReply::Ready(Some(
                rest.parse().map_err(|_| anyhow!("bad port in {line:?}"))?,
            ))),
            "done" => Ok(PeerReply::Done(
                rest.parse().map_err(|_| anyhow!("bad count in {line:?}"))?,
            )),
            "error" => Ok(PeerReply::Error(rest.to_owned())),
            _ => bail!("not a peer reply: {line:?}"),
        }
    }
}

/// `fifo80 cpu1`, `other cpu1`, `other`: what a side was granted.
pub(super) fn rt_label(fifo: Option<u8>, cpu: Option<usize>) -> String {
    let policy = fifo.map_or_else(|| "other".to_owned(), |p| format!("fifo{p}"));
    match cpu {
        Some(cpu) => format!("{policy} cpu{cpu}"),
        None => policy,
    }
}

/// Pins the calling thread to `cpu` (and asks for `/dev/cpu_dma_latency` 0), then, only if that
/// was granted, raises it to SCHED_FIFO `fifo`: a busy-polling real-time thread that may share a
/// CPU with its peer could starve it. Returns the [`rt_label`] of what was granted, and whether
/// the PM QoS request is held (system-wide: it keeps every CPU out of deep idle states, which
/// decides the cost of every blocking wake-up: about 6 µs with it on this VM, 35 µs without).
pub(super) fn apply_rt(cpu: Option<usize>, fifo: Option<u8>) -> (String, bool) {
    let pinning = rt_setup::apply(&RtRequest {
        fifo_priority: None,
        cpu,
        lock_memory: false,
        cpu_dma_latency_us: Some(0),
    });
    let pinned = cpu.filter(|_| pinning.affinity.is_granted());
    let fifo = match (fifo, pinned) {
        (Some(priority), Some(_)) => rt_setup::apply(&RtRequest {
            fifo_priority: Some(priority),
            ..RtRequest::NONE
        })
        .fifo
        .is_granted()
        .then_some(priority),
        (Some(_), None) => {
            tracing::warn!(
                "not pinned to a CPU, so staying at SCHED_OTHER (a busy-polling SCHED_FIFO thread could starve its peer)"
            );
            None
        }
        (None, _) => None,
    };
    (rt_label(fifo, pinned), pinning.cpu_dma_latency.is_granted())
}

/// The conditions every series of a run shares.
pub(super) fn shared_conditions(ping: &str, pong: &str, pm_qos: bool, rounds: u64) -> String {
    let pm_qos = if pm_qos {
        "cpu_dma_latency 0 µs held"
    } else {
        "cpu_dma_latency not held (deep idle allowed)"
    };
    format!("{ping}↔{pong}; {pm_qos}; {rounds} interleaved rounds")
}

/// The peer's parent, checked while waiting: the peer exits soon after the benchmark dies.
#[derive(Clone, Copy, Debug)]
pub(super) struct Watch {
    pub(super) parent: Option<u32>,
}

impl Watch {
    pub(super) const NONE: Watch = Watch { parent: None };

    pub(super) fn check(self) -> anyhow::Result<()> {
        match self.parent {
            Some(parent) if std::os::unix::process::parent_id() != parent => {
                bail!("the benchmark process (pid {parent}) is gone")
            }
            _ => Ok(()),
        }
    }
}

/// The peer process, killed and reaped when dropped unless it has exited.
pub(super) struct Peer {
    pub(super) child: Child,
    pub(super) stdin: Option<ChildStdin>,
    pub(super) lines: mpsc::Receiver<String>,
    pub(super) reader: Option<JoinHandle<()>>,
}

impl Peer {
    pub(super) fn spawn(exe: &Path, args: &PeerArgs) -> anyhow::Result<Self> {
        let mut child = Command::new(exe)
            .arg("bench-peer")
            .args(args.to_args()?)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| format!("cannot start the benchmark peer {} bench-peer", exe.display()))?;
        let (stdin, stdout) = (child.stdin.take(), child.stdout.take());
        let (tx, lines) = mpsc::channel();
        let reader = stdout.map(|stdout| {
            std::thread::Builder::new()
                .name("bench-peer-stdout".into())
                .spawn(move || {
                    for line in BufReader::new(stdout).lines() {
                        let Ok(line) = line else { break };
                        if tx.send(line).is_err() {
                            break;
                        }
                    }
                })
        });
        let mut peer = Self {
            child,
            stdin,
            lines,
            reader: None,
        };
        match reader {
            Some(Ok(handle)) => peer.reader = Some(handle),
            Some(Err(e)) => return Err(e).context("cannot start the thread reading the peer"),
            None => bail!("the peer's stdout is not piped"),
        }
        if peer.stdin.is_none() {
            bail!("the peer's stdin is not piped");
        }
        Ok(peer)
    }

    pub(super) fn send(&mut self, command: &PeerCommand) -> anyhow::Result<()> {
        let stdin = self
            .stdin
            .as_mut()
            .ok_or_else(|| anyhow!("the peer's stdin is closed"))?;
        writeln!(stdin, "{}", command.line())
            .and_then(|()| stdin.flush())
            .context("cannot write to the benchmark peer")
    }

    /// The next reply, skipping lines that are not replies.
    pub(super) fn reply(&mut self, timeout: Duration) -> anyhow::Result<PeerReply> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) => match PeerReply::parse(&line) {
                    Ok(reply) => return Ok(reply),
                    Err(e) => tracing::warn!("benchmark peer: {e}"),
                },
                Err(mpsc::RecvTimeoutError::Timeout) => bail!("the benchmark peer did not answer within {timeout:?}"),
                Err(mpsc::RecvTimeoutError::Disconnected) => {
                    let status = self
                        .child
                        .wait()
                        .map(|s| s.to_string())
                        .unwrap_or_else(|e| e.to_string());
                    bail!("the benchmark peer exited ({status})")
                }
            }
        }
    }

    /// Expects `ready` (with a port for UDP).
    pub(super) fn ready(&mut self) -> anyhow::Result<Option<u16>> {
        match self.reply(CONTROL_TIMEOUT)? {
            PeerReply::Ready(port) => Ok(port),
            PeerReply::Error(why) => bail!("the benchmark peer failed: {why}"),
            other => bail!("the benchmark peer said {:?} instead of ready", other.line()),
        }
    }

    /// Asks the peer to quit and reaps it (killing it if it does not exit in time).
    pub(super) fn finish(mut self) -> anyhow::Result<()> {
        self.send(&PeerCommand::Quit)?;
        self.stdin = None;
        let deadline = std::time::Instant::now() + EXIT_TIMEOUT;
        loop {
            if let Some(status) = self.child.try_wait().context("cannot reap the benchmark peer")? {
                if !status.success() {
                    bail!("the benchmark peer exited with {status}");
                }
                return Ok(());
            }
            if std::time::Instant::now() >= deadline {
                bail!("the benchmark peer did not exit within {EXIT_TIMEOUT:?} of quit; killed");
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        self.stdin = None;
        if !matches!(self.child.try_wait(), Ok(Some(_))) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
        if let Some(reader) = self.reader.take() {
            let _ = reader.join();
        }
    }
}

pub(super) fn write_reply(out: &mut impl Write, reply: &PeerReply) -> anyhow::Result<()> {
    writeln!(out, "{}", reply.line())
        .and_then(|()| out.flush())
        .context("cannot write to the benchmark")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn strings(words: &[&str]) -> Vec<String> {
        words.iter().map(|w| (*w).to_owned()).collect()
    }

    #[test]
    fn peer_arguments_round_trip() {
        let args = PeerArgs {
            run_id: "bench123".into(),
            scratch: PathBuf::from("/tmp/x y/scratch"),
            cpu: Some(0),
            fifo: Some(70),
        };
        let words = args.to_args().unwrap();
        assert_eq!(
            words,
            strings(&[
                "--run-id",
                "bench123",
                "--scratch",
                "/tmp/x y/scratch",
                "--cpu",
                "0",
                "--fifo",
                "70"
            ])
        );
        assert_eq!(PeerArgs::parse(&words).unwrap(), args);
        let none = PeerArgs {
            cpu: None,
            fifo: None,
            ..args.clone()
        };
        assert_eq!(PeerArgs::parse(&none.to_args().unwrap()).unwrap(), none);
        // Order does not matter; cpu and fifo may be left out.
        let parsed = PeerArgs::parse(&strings(&["--scratch", "/s", "--run-id", "r"])).unwrap();
        assert_eq!((parsed.run_id.as_str(), parsed.cpu, parsed.fifo), ("r", None, None));
    }

    #[test]
    fn bad_peer_arguments_are_refused() {
        for bad in [
            &["--run-id", "r"][..],
            &["--scratch", "/s"],
            &["--run-id", "", "--scratch", "/s"],
            &["--run-id", "r", "--scratch"],
            &["--run-id", "r", "--scratch", "/s", "--cpu", "one"],
            &["--run-id", "r", "--scratch", "/s", "--fifo", "300"],
            &["--run-id", "r", "--scratch", "/s", "--color", "red"],
            &["r", "/s"],
        ] {
            assert!(PeerArgs::parse(&strings(bad)).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn peer_commands_round_trip() {
        let mut commands = vec![PeerCommand::Quit];
        for transport in Transport::ALL {
            for payload in [Payload::Rig, Payload::Bytes(64), Payload::Bytes(65536)] {
                let ping_port = (transport == Transport::Udp).then_some(40_123);
                commands.push(PeerCommand::Session(Session {
                    transport,
                    payload,
                    ping_port,
                }));
            }
        }
        for command in commands {
            assert_eq!(
                PeerCommand::parse(&command.line()).unwrap(),
                command,
                "{}",
                command.line()
            );
        }
        assert_eq!(
            PeerCommand::parse("session udp rig 9").unwrap(),
            PeerCommand::Session(Session {
                transport: Transport::Udp,
                payload: Payload::Rig,
                ping_port: Some(9)
            })
        );
    }

    #[test]
    fn bad_peer_commands_are_refused() {
        for bad in [
            "",
            "stop",
            "quit now",
            "session",
            "session uds",
            "session tcp 64",
            "session uds 8",
            "session uds 2000000",
            "session uds -5",
            "session uds sixty",
            "session udp 64",
            "session udp 64 70000",
            "session udp 64 1 2",
            "session uds 64 9000",
            "session iceoryx2-poll rig extra",
        ] {
            assert!(PeerCommand::parse(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn peer_replies_round_trip_on_one_line() {
        for reply in [
            PeerReply::Hello("fifo70 cpu0".into()),
            PeerReply::Hello("other".into()),
            PeerReply::Ready(None),
            PeerReply::Ready(Some(5555)),
            PeerReply::Done(21_000),
            PeerReply::Error("nothing received for 5 s".into()),
        ] {
            assert_eq!(PeerReply::parse(&reply.line()).unwrap(), reply);
        }
        let multi = PeerReply::Error("a\nb".into());
        assert!(!multi.line().contains('\n'));
        assert_eq!(PeerReply::parse(&multi.line()).unwrap(), PeerReply::Error("a b".into()));
        for bad in ["", "hi", "ready port", "done", "done -1", "ready 99999"] {
            assert!(PeerReply::parse(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn rt_labels_say_what_was_granted() {
        assert_eq!(rt_label(Some(80), Some(1)), "fifo80 cpu1");
        assert_eq!(rt_label(None, Some(0)), "other cpu0");
        assert_eq!(rt_label(None, None), "other");
        assert_eq!(
            shared_conditions("fifo80 cpu1", "fifo70 cpu0", true, 5),
            "fifo80 cpu1↔fifo70 cpu0; cpu_dma_latency 0 µs held; 5 interleaved rounds"
        );
        assert!(shared_conditions("other", "other", false, 2).starts_with("other↔other; cpu_dma_latency not held"));
    }

    #[test]
    fn a_watch_without_parent_never_fires_and_a_wrong_parent_does() {
        assert!(Watch::NONE.check().is_ok());
        let me = Watch {
            parent: Some(std::os::unix::process::parent_id()),
        };
        assert!(me.check().is_ok());
        let other = Watch {
            parent: Some(std::os::unix::process::parent_id().wrapping_add(1)),
        };
        assert!(other.check().is_err());
    }
}
