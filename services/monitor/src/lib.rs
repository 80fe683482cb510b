//! The monitor process: records a real-time run, shows it live and reports on it.
//!
//! The monitor subscribes to all five services of the rig (`state`, `torque`, `stats`, `events`,
//! `heartbeat`), polls them every [`POLL_PERIOD_NS`] on an absolute grid and hands each sample,
//! with its receive time, to an [`Intake`]: checked into the run's
//! [`Recording`](twip_monitor::ingest::Recording) and written, as it arrives, into the run folder
//! ([`Recorder`]: a CSV per stream and `run.mcap`). The files are flushed at least every
//! [`FLUSH_PERIOD_NS`] and closed on every exit path, so a crash loses at most a second and the
//! MCAP file is always finished. When the [`Lifecycle`] says the run is over, `report` writes
//! `summary.json` ([`summary`]), `report.md` and `run.png`.
//!
//! Samples are accepted only from the holders of the roles that send them (the rest are counted
//! as foreign and not recorded). A recording that cannot be written, or a disk about to fill up,
//! stops the rig at once: the monitor publishes a `RecordingFailed` event (the plant latches zero
//! torque and ends the run), frees its [`Reserve`] so the files can still be closed, and writes
//! a summary that names the error and the file.
//!
//! A monitor of a rig on another host ([`run_remote`], `twip-rig monitor --remote`, behind a
//! `twip-rig tunnel --remote`) records the same way but holds no role and publishes nothing: it
//! neither contends with the rig's own monitor nor sends anything back through the tunnel, and
//! accepts each stream from the tunnel, which holds the rig's roles on that host.
//!
//! The pure parts are in `twip-monitor` (`intake`, `ingest`, `record`, `live`, `tui`); this file
//! is the shell: ports, the poll loop, heartbeats; `live` owns the terminal.

pub mod foxglove;
pub mod preflight;
mod report;
mod view;

use anyhow::{Context, anyhow};
use std::io::IsTerminal;
use std::sync::atomic::{AtomicBool, Ordering};
use twip_common::exit::RigExit;
use twip_common::operate::{REPLY_STREAM, drain_replies};
use twip_common::roles::{Origin, OriginCheck, RoleOrigins};
use twip_common::service::EventLog;
use twip_common::transport::{self, Pub, RigNode, SUBSCRIBER_BUFFER, Sub, drain_with_origin};
use twip_config::Scenario;
use twip_config::provenance::{self, Provenance};
use twip_lockstep::summary::{MotionTracker, SummaryParams};
use twip_monitor::ingest::{Lifecycle, Verdict, event_name};
use twip_monitor::intake::Intake;
use twip_monitor::live::{ParamEdit, ParamsPage};
use twip_monitor::record::Recorder;
use twip_runtime::clock::{monotonic_now_ns, sleep_until_ns};
use twip_runtime::cpu::CpuClock;
use twip_shared_types::operate::{
    FixedText, OperatorReply, OperatorRequest, OperatorServices, ParamChange, RequestKind, Requester,
};
use twip_shared_types::payload::{
    EventKind, HEARTBEAT_PERIOD_NS, Heartbeat, Phase, RigEvent, Role, StateSample, TimingStats, TorqueSample,
};
use twip_shared_types::{TimeNs, ns_to_seconds};
use view::LiveView;

pub use twip_monitor::ingest::MonitorOutcome;

/// The monitor process's exit code for how its run ended.
pub fn exit_of(outcome: MonitorOutcome) -> RigExit {
    match outcome {
        MonitorOutcome::Completed => RigExit::Finished,
        MonitorOutcome::Interrupted => RigExit::Stopped,
        MonitorOutcome::PlantLost => RigExit::ServiceFailed,
        MonitorOutcome::RecordingFailed => RigExit::RecordingFailed,
    }
}

/// How often the monitor polls its subscribers, ns (an absolute grid).
pub const POLL_PERIOD_NS: u64 = 1_000_000;
/// The CSV files and the MCAP recording are flushed at least this often, ns.
pub const FLUSH_PERIOD_NS: u64 = 1_000_000_000;

/// Runs the monitor of `scenario` until the run ends, `stop` is set or the plant is lost; then
/// writes `summary.json`, `report.md` and `run.png` beside the recordings in `scenario.out_dir`.
///
/// Errors: the iceoryx2 node or ports cannot be created, the run folder or a recording cannot be
/// written, or the plant never appeared within `rig.connect_timeout_s`. The recordings are closed
/// (CSV flushed, MCAP finished) on every path.
pub fn run(scenario: &Scenario, stop: &AtomicBool) -> anyhow::Result<MonitorOutcome> {
    let node = RigNode::create(&scenario.realtime.rig_name, Role::Monitor)?;
    let mut ports = Ports::open(node, true)?;
    let announced: Vec<(&str, u128)> = [
        ports.heartbeat_pub.as_ref().map(|p| ("heartbeat", p.id().value())),
        ports.events_pub.as_ref().map(|e| ("events", e.publisher_id())),
    ]
    .into_iter()
    .flatten()
    .collect();
    ports.node.announce(&announced)?;
    record_run(scenario, stop, ports)
}

/// Runs a monitor of the rig of `scenario` that runs on another host and reaches this one
/// through `twip-rig tunnel --remote`: like [`run`], but it holds no role and publishes nothing
/// (no heartbeat, no events), so the rig never waits for it and a recording failure here ends
/// this recording only.
pub fn run_remote(scenario: &Scenario, stop: &AtomicBool) -> anyhow::Result<MonitorOutcome> {
    let node = RigNode::observer(&scenario.realtime.rig_name, "remote-monitor")?;
    let ports = Ports::open(node, false)?;
    record_run(scenario, stop, ports)
}

fn record_run(scenario: &Scenario, stop: &AtomicBool, ports: Ports) -> anyhow::Result<MonitorOutcome> {
    let rig = &scenario.realtime.rig_name;
    let dir = &scenario.out_dir;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create the run folder {}", dir.display()))?;
    let reserve = Reserve::create(dir)?;
    let mut recorder = Recorder::create(dir)?;
    // What replay needs to read the run back: the effective configuration and the build.
    let provenance = Provenance::of(scenario)?;
    let config_path = dir.join(provenance::CONFIG_FILE);
    std::fs::write(&config_path, provenance.config_file_text())
        .with_context(|| format!("cannot write {}", config_path.display()))?;
    recorder.write_metadata(provenance::METADATA_NAME, &provenance.metadata())?;
    // Live in Foxglove: the recorder hands each message to the server's queue as well. The
    // rig's own monitor offers parameters and stops through a control link; a remote one does
    // not (it publishes nothing).
    let control = match (scenario.monitor.foxglove, &ports.estop_pub) {
        (Some(_), Some(_)) => Some(foxglove::ControlSetup {
            access: foxglove::Access::from_env(scenario.monitor.foxglove_control).map_err(|e| anyhow!(e))?,
            values: twip_config::live::values(scenario),
        }),
        _ => None,
    };
    let mut link = None;
    let foxglove = match scenario.monitor.foxglove {
        Some(addr) => {
            let (channels, limits) = (recorder.channels(), foxglove::Limits::default());
            let origins = foxglove::OriginPolicy::with_extra(&scenario.monitor.foxglove_origins);
            let started = match control {
                Some(setup) => foxglove::FoxgloveServer::start_operable(addr, &channels, limits, origins, setup).map(
                    |(server, l)| {
                        link = Some(l);
                        server
                    },
                ),
                None => foxglove::FoxgloveServer::start_with(addr, &channels, limits, origins),
            };
            match started {
                Ok(server) => {
                    tracing::info!(
                        "monitor: Foxglove live at ws://{} (open a connection to it in Foxglove; parameter changes: \
                         monitor.foxglove_control = {:?})",
                        server.addr(),
                        scenario.monitor.foxglove_control
                    );
                    if let Some(sink) = server.sink() {
                        recorder.set_live(sink);
                    }
                    Some(server)
                }
                Err(e) => {
                    tracing::warn!("monitor: no Foxglove live view: {e:#}");
                    None
                }
            }
        }
        None => None,
    };
    let life = Lifecycle::new(monotonic_now_ns(), scenario.realtime.connect_timeout_ns);
    let mut session = Session {
        scenario,
        intake: Intake::new(recorder, life),
        motion: MotionTracker::new(SummaryParams::from_scenario(scenario)),
        live: LiveView::new(scenario, std::io::stdout().is_terminal()),
        heartbeat_seq: 0,
        origins: Origins::new(rig),
        reserve: Some(reserve),
        recording_error: None,
        cpu: None,
        link,
    };
    tracing::info!(
        "monitor of rig {rig:?} recording into {} (waiting up to {:.1} s for the plant)",
        dir.display(),
        ns_to_seconds(scenario.realtime.connect_timeout_ns)
    );
    let result = session.record(&ports, stop);
    // The monitor's CPU over the run, before the closing and the report add their own.
    let monitor_cpu = session.cpu.map(|c| c.elapsed());
    session.final_frame();

    // Close the recordings on every path before anything else can fail.
    let phase = if result.is_ok() {
        Phase::Finished
    } else {
        Phase::Faulted
    };
    session.send_heartbeat(&ports, phase, monotonic_now_ns());
    let closed = session.intake.finish();
    let outcome = match result {
        Ok(outcome) => outcome,
        Err(e) => {
            if let Err(close) = closed {
                tracing::error!("{close:#}");
            }
            return Err(e);
        }
    };
    let mut written = match closed {
        Ok(paths) => paths,
        Err(e) if outcome == MonitorOutcome::RecordingFailed => {
            tracing::error!("closing the recordings after the failure: {e:#}");
            Vec::new()
        }
        Err(e) => return Err(e.into()),
    };
    if outcome == MonitorOutcome::PlantLost {
        ports.node.cleanup_dead_nodes();
    }
    tracing::info!(
        "monitor: run {} ({} state samples)",
        outcome.name(),
        session.intake.rec.state_counts.received
    );
    session.intake.rec.foreign_samples = session.origins.foreign();
    session.motion.finish(&session.intake.rec);
    written.extend(report::write_outputs(
        scenario,
        &session.intake.rec,
        &session.motion,
        outcome,
        session.recording_error.as_deref(),
        monitor_cpu,
    )?);
    for path in &written {
        tracing::info!("wrote {}", path.display());
    }
    // Only with the summary and report written is the live server stopped, and waited for a
    // bounded time (on the other paths, its drop does the same).
    if let Some(server) = foxglove {
        stop_live(server);
    }
    Ok(outcome)
}

/// How long the end of a run waits for the live server's thread.
const LIVE_STOP_DEADLINE: std::time::Duration = std::time::Duration::from_secs(2);

/// Stops the live server within [`LIVE_STOP_DEADLINE`], then logs what it did.
fn stop_live(server: foxglove::FoxgloveServer) {
    use foxglove::FoxgloveCounts as C;
    let counts = std::sync::Arc::clone(server.counts_arc());
    let stopped = server.stop(LIVE_STOP_DEADLINE);
    tracing::info!(
        "monitor: Foxglove served {} client(s) {} messages, dropped {} (a full queue or a client's full share), \
         refused {} connection(s), closed {} client(s){}",
        C::get(&counts.clients),
        C::get(&counts.sent),
        C::get(&counts.dropped),
        C::get(&counts.refused),
        C::get(&counts.closed),
        match stopped {
            foxglove::Stopped::Ended => "",
            foxglove::Stopped::Detached => "; its thread did not end in time and was left behind",
        }
    );
}

/// The monitor's iceoryx2 ports.
struct Ports {
    state: Sub<StateSample>,
    torque: Sub<TorqueSample>,
    stats: Sub<TimingStats>,
    events: Sub<RigEvent>,
    heartbeat: Sub<Heartbeat>,
    /// The controller's live parameter changes.
    params: Sub<ParamChange>,
    /// `None` for a remote monitor, which publishes nothing.
    heartbeat_pub: Option<Pub<Heartbeat>>,
    /// `None` for a remote monitor.
    events_pub: Option<EventLog>,
    /// The terminal view's and Foxglove's stops to the plant (`None` for a remote monitor).
    estop_pub: Option<Pub<OperatorRequest>>,
    /// Orderly stops from Foxglove to the plant (`None` for a remote monitor); e-stops go on
    /// `estop_pub`'s own service.
    stop_pub: Option<Pub<OperatorRequest>>,
    /// The parameters page's and Foxglove's requests to the controller (`None` for a remote
    /// monitor).
    param_pub: Option<Pub<OperatorRequest>>,
    /// The rig's replies to operator requests, read once a poll for the page and for Foxglove
    /// (`None` for a remote monitor).
    replies: Option<Sub<OperatorReply>>,
    /// Last, so that the ports are dropped before the node.
    node: RigNode,
}

impl Ports {
    /// The subscribers, and the publishers when `publishing` (a monitor holding its role).
    fn open(node: RigNode, publishing: bool) -> anyhow::Result<Self> {
        let n = node.names.clone();
        Ok(Self {
            state: node.subscriber(&n.state, SUBSCRIBER_BUFFER)?,
            torque: node.subscriber(&n.torque, SUBSCRIBER_BUFFER)?,
            stats: node.subscriber(&n.stats, SUBSCRIBER_BUFFER)?,
            events: node.subscriber(&n.events, SUBSCRIBER_BUFFER)?,
            heartbeat: node.subscriber(&n.heartbeat, SUBSCRIBER_BUFFER)?,
            params: node.subscriber(&OperatorServices::for_rig(node.rig_name()).changes, 64)?,
            heartbeat_pub: if publishing {
                Some(node.publisher(&n.heartbeat)?)
            } else {
                None
            },
            events_pub: if publishing {
                Some(EventLog::new(node.publisher(&n.events)?, Role::Monitor))
            } else {
                None
            },
            estop_pub: if publishing {
                Some(node.publisher(&OperatorServices::for_rig(node.rig_name()).estop_request)?)
            } else {
                None
            },
            stop_pub: if publishing {
                Some(node.publisher(&OperatorServices::for_rig(node.rig_name()).stop_request)?)
            } else {
                None
            },
            param_pub: if publishing {
                Some(node.publisher(&OperatorServices::for_rig(node.rig_name()).param_request)?)
            } else {
                None
            },
            replies: if publishing {
                Some(node.subscriber(&OperatorServices::for_rig(node.rig_name()).reply, SUBSCRIBER_BUFFER)?)
            } else {
                None
            },
            node,
        })
    }
}

/// The state of one monitor run.
struct Session<'a> {
    scenario: &'a Scenario,
    intake: Intake,
    /// The motion's summary and plot, computed as the samples arrive.
    motion: MotionTracker,
    live: LiveView,
    heartbeat_seq: u64,
    origins: Origins,
    /// Released when a recording fails.
    reserve: Option<Reserve>,
    /// The recording failure, in words (file and OS error), for the summary.
    recording_error: Option<String>,
    /// The monitor's own CPU use, from the first poll at or after the motion start.
    cpu: Option<CpuClock>,
    /// The Foxglove server's requests and the rig's replies (None: no Foxglove control).
    link: Option<foxglove::ControlLink>,
}

impl Session<'_> {
    /// The poll loop: drains, records, shows, and decides when the run is over.
    fn record(&mut self, ports: &Ports, stop: &AtomicBool) -> anyhow::Result<MonitorOutcome> {
        let t0 = monotonic_now_ns();
        let mut next_poll = t0;
        let mut next_heartbeat = t0;
        let mut next_flush = t0 + FLUSH_PERIOD_NS;
        let mut next_space_check = t0;
        loop {
            self.drain(ports);
            let now = monotonic_now_ns();
            if self.cpu.is_none() && self.intake.rec.motion_start_ns.is_some_and(|start| now >= start) {
                self.cpu = Some(CpuClock::start());
            }
            let mut failure: Option<anyhow::Error> = self.intake.take_error().map(Into::into);
            if now >= next_flush {
                if let Err(e) = self.intake.flush() {
                    failure.get_or_insert(e.into());
                }
                next_flush = advance_grid(next_flush, FLUSH_PERIOD_NS, now);
            }
            // Stop while the files can still be closed cleanly, before a write fails.
            if now >= next_space_check {
                next_space_check = now + SPACE_CHECK_PERIOD_NS;
                if let Ok(free) = crate::preflight::free_space(&self.scenario.out_dir)
                    && free < LOW_SPACE_BYTES
                {
                    failure.get_or_insert(anyhow!(
                        "the disk of {} is nearly full: {} bytes free (the monitor stops below {LOW_SPACE_BYTES}, \
                         keeping room to close its files)",
                        self.scenario.out_dir.display(),
                        free
                    ));
                }
            }
            if let Some(e) = failure {
                return Ok(self.recording_failed(ports, e, now));
            }
            if now >= next_heartbeat {
                self.send_heartbeat(ports, self.intake.phase, now);
                next_heartbeat = advance_grid(next_heartbeat, HEARTBEAT_PERIOD_NS, now);
            }
            self.live.tick(&self.intake.rec, self.intake.phase, now);
            if self.live.take_estop()
                && let Some(publisher) = &ports.estop_pub
            {
                tracing::warn!("monitor: EMERGENCY STOP from the terminal view");
                transport::publish(
                    publisher,
                    OperatorRequest {
                        id: now,
                        sent_ns: now,
                        kind: RequestKind::EmergencyStop as u32,
                        requester: Requester::Tui as u32,
                        requester_pid: std::process::id(),
                        origin: FixedText::new(TUI_ORIGIN),
                        ..OperatorRequest::default()
                    },
                );
            }
            self.operator_exchange(ports, now);
            match self.intake.life.check(now, stop.load(Ordering::Relaxed)) {
                Verdict::Continue => {}
                Verdict::Done(outcome) => {
                    // What a peer sent before the report that ended the run (its last events)
                    // may sit in a stream this pass drained earlier: one more pass.
                    self.drain(ports);
                    return Ok(outcome);
                }
                Verdict::PlantNeverAppeared => {
                    return Err(anyhow!(
                        "the plant never appeared: nothing from the plant of rig {:?} (no state sample, heartbeat, \
                         event or timing report) within rig.connect_timeout_s = {} s; is the plant process running \
                         with the same rig.name?",
                        self.scenario.realtime.rig_name,
                        ns_to_seconds(self.scenario.realtime.connect_timeout_ns)
                    ));
                }
            }
            next_poll = advance_grid(next_poll, POLL_PERIOD_NS, monotonic_now_ns());
            sleep_until_ns(next_poll);
        }
    }

    /// The operators' exchange with the rig, once a poll and never waiting: the replies read
    /// once and handed to the parameters page ([`serve_params`]) and to Foxglove
    /// ([`Self::pump_control`]), each taking its own.
    fn operator_exchange(&mut self, ports: &Ports, now: TimeNs) {
        let Some(replies) = &ports.replies else {
            return;
        };
        let mut arrived = Vec::new();
        drain_replies(replies, &mut self.origins.replies, |r| arrived.push(r));
        self.pump_control(ports, &arrived);
        let start = self.intake.rec.motion_start_ns;
        if let (Some(requests), Some(page)) = (&ports.param_pub, self.live.params()) {
            serve_params(page, requests, &arrived, now, start);
        }
    }

    /// A recording could not be written: tell the rig to stop (the plant latches zero torque),
    /// free the reserve so the files can be closed and the summary written.
    fn recording_failed(&mut self, ports: &Ports, error: anyhow::Error, now: TimeNs) -> MonitorOutcome {
        let os_error = error
            .chain()
            .find_map(|c| c.downcast_ref::<std::io::Error>())
            .and_then(std::io::Error::raw_os_error);
        if let Some(events) = &ports.events_pub {
            events.send(now, EventKind::RecordingFailed, f64::from(os_error.unwrap_or(0)));
        }
        self.reserve = None;
        let message = format!("{error}");
        if ports.events_pub.is_some() {
            tracing::error!("monitor: {message}; the rig stops");
        } else {
            tracing::error!("remote monitor: {message}; this recording ends (the rig goes on)");
        }
        self.recording_error = Some(message);
        MonitorOutcome::RecordingFailed
    }

    /// Drains every subscriber once, each sample with its receive time; samples from a publisher
    /// that does not hold the sending role are counted and dropped.
    fn drain(&mut self, ports: &Ports) {
        self.origins.arm_pending(monotonic_now_ns());
        let (intake, motion, o, live) = (&mut self.intake, &mut self.motion, &mut self.origins, &mut self.live);
        drain_with_origin(&ports.state, |s: StateSample, p| {
            if o.state.check(p) == OriginCheck::Accepted && intake.state(&s, monotonic_now_ns()).accepted {
                motion.state(&s, &intake.rec);
            }
        });
        drain_with_origin(&ports.torque, |t: TorqueSample, p| {
            if o.torque.check(p) == OriginCheck::Accepted && intake.torque(&t, monotonic_now_ns()).accepted {
                motion.torque(&t, &intake.rec);
            }
        });
        drain_with_origin(&ports.events, |e: RigEvent, p| {
            if o.events.check(e.source, p) != OriginCheck::Accepted {
                return;
            }
            if let (Some(kind), Some(source)) = (EventKind::from_code(e.kind), Role::from_code(e.source)) {
                tracing::info!("{} event: {} (value {})", source.name(), event_name(kind), e.value);
            }
            intake.event(&e, monotonic_now_ns());
        });
        drain_with_origin(&ports.stats, |st: TimingStats, p| {
            if o.stats.check(st.role, p) == OriginCheck::Accepted {
                intake.stats(&st, monotonic_now_ns());
            }
        });
        drain_with_origin(&ports.heartbeat, |h: Heartbeat, p| {
            if o.heartbeat.check(h.role, p) == OriginCheck::Accepted {
                intake.heartbeat(&h, monotonic_now_ns());
            }
        });
        drain_with_origin(&ports.params, |c: ParamChange, p| {
            if o.params.check(p) == OriginCheck::Accepted {
                live.on_change(&c);
                intake.param_change(&c, monotonic_now_ns());
            }
        });
    }

    /// Publishes the Foxglove clients' stop and parameter requests and hands the rig's replies
    /// back to the server; never waits.
    fn pump_control(&self, ports: &Ports, replies: &[OperatorReply]) {
        let (Some(link), Some(estops), Some(stops), Some(params)) =
            (&self.link, &ports.estop_pub, &ports.stop_pub, &ports.param_pub)
        else {
            return;
        };
        if let Some(r) = link.take_stop() {
            // Anything on the e-stop service is an e-stop: an orderly stop takes the other.
            let (what, service) = match RequestKind::from_code(r.kind) {
                Some(RequestKind::EmergencyStop) => ("EMERGENCY STOP", estops),
                _ => ("stop", stops),
            };
            tracing::warn!(
                "monitor: {what} from {}",
                r.origin.text().unwrap_or("a Foxglove client")
            );
            transport::publish(service, r);
        }
        link.take_requests(|r| {
            transport::publish(params, r);
        });
        for r in replies {
            link.reply(*r);
        }
    }

    /// Leaves the terminal view and shows the state at the end once more.
    fn final_frame(&mut self) {
        self.live.finish(&self.intake.rec);
    }

    fn send_heartbeat(&mut self, ports: &Ports, phase: Phase, now: TimeNs) {
        let Some(publisher) = &ports.heartbeat_pub else {
            return;
        };
        let beat = Heartbeat {
            seq: self.heartbeat_seq,
            sent_ns: now,
            role: Role::Monitor as u32,
            pid: std::process::id(),
            phase: phase as u32,
            reserved: 0,
        };
        self.heartbeat_seq += 1;
        transport::publish(publisher, beat);
    }
}

/// The parameters page's exchange with the controller, once a poll and never waiting: sends
/// the change the page asks for, hands it the replies that arrived (it takes its own), and
/// gives up on a request past its deadline.
fn serve_params(
    page: &mut ParamsPage,
    requests: &Pub<OperatorRequest>,
    replies: &[OperatorReply],
    now: TimeNs,
    motion_start_ns: Option<TimeNs>,
) {
    if let Some(edit) = page.take_request() {
        let id = request_id(now);
        tracing::info!("monitor: the terminal view asks {} = {}", edit.key, edit.value);
        if transport::publish(requests, param_request(id, now, &edit)) {
            page.sent(id, edit, now);
        } else {
            tracing::warn!(
                "monitor: cannot send the parameter request {} = {}",
                edit.key,
                edit.value
            );
        }
    }
    for r in replies {
        page.on_reply(r, motion_start_ns);
    }
    page.tick(now);
}

/// A request id no other requester picks: random, or (without randomness) the send instant.
fn request_id(now: TimeNs) -> u64 {
    twip_common::shm::random_bytes::<8>().map_or(now, u64::from_le_bytes)
}

/// The terminal view's parameter request for `edit`: a set, from the TUI, sent at `now`.
fn param_request(id: u64, now: TimeNs, edit: &ParamEdit) -> OperatorRequest {
    OperatorRequest {
        id,
        sent_ns: now,
        kind: RequestKind::Set as u32,
        requester: Requester::Tui as u32,
        requester_pid: std::process::id(),
        key: FixedText::new(&edit.key),
        value: FixedText::new(&edit.value),
        origin: FixedText::new(TUI_ORIGIN),
        ..OperatorRequest::default()
    }
}

/// Where the terminal view's requests come from (their `origin`).
const TUI_ORIGIN: &str = "the monitor's terminal view";

/// Disk space held back for the end of a run: freed when a recording fails, so that the MCAP
/// index, `summary.json` and `report.md` can still be written on a full disk.
struct Reserve {
    path: std::path::PathBuf,
}

/// The size of the [`Reserve`]: the summary, the report and the MCAP index with room to spare.
const RESERVE_BYTES: usize = 4 << 20;
/// Below this much free space the monitor stops the rig (a recording failure) while its files
/// can still be closed: about two seconds of recording at 1 kHz.
const LOW_SPACE_BYTES: u64 = 3 << 20;
/// How often the free space is checked, ns.
const SPACE_CHECK_PERIOD_NS: u64 = 50_000_000;

impl Reserve {
    fn create(dir: &std::path::Path) -> anyhow::Result<Self> {
        let path = dir.join(".twip-reserve");
        std::fs::write(&path, vec![0u8; RESERVE_BYTES])
            .with_context(|| format!("cannot set aside {} MiB in {}", RESERVE_BYTES >> 20, path.display()))?;
        Ok(Self { path })
    }
}

impl Drop for Reserve {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// Who may send what: each stream is accepted only from its role's holder.
struct Origins {
    state: Origin,
    torque: Origin,
    stats: RoleOrigins,
    events: RoleOrigins,
    heartbeat: RoleOrigins,
    params: Origin,
    /// Operators' answers: from the role they name only (a forged "done" is dropped).
    replies: RoleOrigins,
}

impl Origins {
    fn new(rig: &str) -> Self {
        Self {
            state: Origin::new(rig, Role::Plant, "state"),
            torque: Origin::new(rig, Role::Controller, "torque"),
            stats: RoleOrigins::new(rig, "stats"),
            events: RoleOrigins::new(rig, "events"),
            heartbeat: RoleOrigins::new(rig, "heartbeat"),
            params: Origin::new(rig, Role::Controller, "params"),
            replies: RoleOrigins::new(rig, REPLY_STREAM),
        }
    }

    /// Arms every origin whose role's holder has announced, while the holders live.
    fn arm_pending(&mut self, now_ns: u64) {
        self.state.arm_pending(now_ns);
        self.torque.arm_pending(now_ns);
        self.stats.arm_pending(now_ns);
        self.events.arm_pending(now_ns);
        self.heartbeat.arm_pending(now_ns);
        self.params.arm_pending(now_ns);
        self.replies.arm_pending(now_ns);
    }

    fn foreign(&self) -> u64 {
        self.state.foreign
            + self.torque.foreign
            + self.stats.foreign()
            + self.events.foreign()
            + self.heartbeat.foreign()
            + self.params.foreign
            + self.replies.foreign()
    }
}

/// The next point of the grid `previous + k·period` after `now` (missed points are skipped).
fn advance_grid(previous: TimeNs, period: TimeNs, now: TimeNs) -> TimeNs {
    let next = previous.saturating_add(period);
    if next > now {
        next
    } else {
        let missed = (now - next) / period + 1;
        next.saturating_add(missed.saturating_mul(period))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use twip_common::operate::RequestPort;
    use twip_monitor::live::{ParamAnswer, ParamKey};
    use twip_shared_types::operate::ReplyStatus;

    /// The monitor's request path over iceoryx2: the page's change reaches a controller-side
    /// port as a TUI set with its key and value, and the reply comes back to the page, without
    /// the loop ever waiting.
    #[test]
    fn the_parameters_page_sends_a_tui_set_and_takes_its_reply() {
        let rig = format!("tuiparam{}", std::process::id());
        let names = OperatorServices::for_rig(&rig);
        let monitor = RigNode::observer(&rig, "test-monitor").unwrap();
        let controller = RigNode::observer(&rig, "test-controller").unwrap();
        let port = RequestPort::open(&controller, &names.param_request, Role::Controller).unwrap();
        let requests: Pub<OperatorRequest> = monitor.publisher(&names.param_request).unwrap();
        let replies: Sub<OperatorReply> = monitor.subscriber(&names.reply, 16).unwrap();
        let mut page = ParamsPage::new([("controller.r".to_string(), "1.0".to_string())], true);
        page.on_key(ParamKey::Increase);
        page.on_key(ParamKey::Send);
        let t0 = monotonic_now_ns();
        let arrived = |replies: &Sub<OperatorReply>| {
            let mut all = Vec::new();
            transport::drain(replies, |r: OperatorReply| all.push(r));
            all
        };
        serve_params(&mut page, &requests, &arrived(&replies), t0, Some(t0));
        assert!(page.waiting());
        let mut asked = Vec::new();
        port.poll(|r| asked.push(r));
        assert_eq!(asked.len(), 1);
        let r = asked[0];
        assert_eq!(RequestKind::from_code(r.kind), Some(RequestKind::Set));
        assert_eq!(Requester::from_code(r.requester), Some(Requester::Tui));
        assert_eq!((r.key.text(), r.value.text()), (Some("controller.r"), Some("1.1")));
        assert_eq!(r.requester_pid, std::process::id());
        // Nothing answered yet: the page goes on waiting, the call returns at once.
        serve_params(&mut page, &requests, &arrived(&replies), t0 + 1, Some(t0));
        assert!(page.waiting());
        port.reply(&r, ReplyStatus::Done, t0 + 2_000_000_000, "controller.r: 1.0 → 1.1");
        serve_params(&mut page, &requests, &arrived(&replies), t0 + 2, Some(t0));
        assert!(!page.waiting());
        assert!(
            matches!(&page.answer, Some(ParamAnswer::Applied { at_s: Some(t), .. }) if (t - 2.0).abs() < 1e-9),
            "{:?}",
            page.answer
        );
    }

    #[test]
    fn grid_skips_missed_points() {
        assert_eq!(advance_grid(100, 10, 105), 110);
        assert_eq!(advance_grid(100, 10, 110), 120);
        assert_eq!(advance_grid(100, 10, 137), 140);
    }
}
