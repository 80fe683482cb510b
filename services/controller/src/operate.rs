//! Live parameters (`twip-rig param get|set`): requests taken, validated exactly as launch.toml
//! is ([`twip_config::live`]) and the design solved on a worker thread of the controller
//! process, with its own iceoryx2 node; the control loop installs a ready change between two
//! steps ([`LiveParams::at_cycle_boundary`]: a try-lock and a pointer swap, never a wait or an
//! allocation), and the worker then answers the requester and publishes the [`ParamChange`].
//!
//! The worker is started before the loop's real-time scheduling (per thread), so it runs at the
//! default policy. A change is refused as a whole when invalid, and when `monitor.control =
//! "off"`; a change the loop has not installed within [`INSTALL_WAIT`] (the motion has not
//! started) is answered as pending and still installed in order.

use crate::redesign::SwapSlot;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, mpsc};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use twip_common::operate::{REPLY_STREAM, RequestPort};
use twip_common::transport::{Pub, RigNode, publish};
use twip_config::{ControlPolicyName, Scenario, live};
use twip_controller::{ControlLaw, Controller, Design, LawOptions, PidGains};
use twip_shared_types::operate::{
    FixedText, OperatorRequest, OperatorServices, ParamChange, ReplyStatus, RequestKind, Requester,
};
use twip_shared_types::payload::Role;

/// How long the worker waits for the loop to install a change before it answers.
pub const INSTALL_WAIT: Duration = Duration::from_millis(500);

/// How often the worker looks for requests.
const POLL: Duration = Duration::from_millis(2);

/// A change ready to install: the new design (for a weight, gain or target; `None` keeps the
/// design in use), the options and, for the PID, its gains.
pub(crate) struct Retune {
    design: Option<Box<Design>>,
    options: LawOptions,
    pid_gains: Option<PidGains>,
    seq: u64,
}

struct Shared {
    slot: SwapSlot<Retune>,
    /// The `seq` of the last change installed, +1 (0: none yet).
    installed: AtomicU64,
    /// When it was installed, ns.
    installed_ns: AtomicU64,
    stop: AtomicBool,
}

/// The worker and the loop's side of it.
pub(crate) struct LiveParams {
    shared: Arc<Shared>,
    worker: Option<JoinHandle<()>>,
    /// A replaced change the slot could not take back yet.
    retiring: Option<Box<Retune>>,
}

impl LiveParams {
    /// Starts the worker for the rig of `scenario`; returns it with its publishers for the role
    /// claim: of changes (the monitor accepts changes from the controller only) and of replies
    /// (an operator accepts an answer from the controller only).
    pub(crate) fn spawn(scenario: &Scenario) -> anyhow::Result<(Self, [(&'static str, u128); 2])> {
        let shared = Arc::new(Shared {
            slot: SwapSlot::new(),
            installed: AtomicU64::new(0),
            installed_ns: AtomicU64::new(0),
            stop: AtomicBool::new(false),
        });
        let theirs = Arc::clone(&shared);
        let scenario = scenario.clone();
        let (ready_tx, ready_rx) = mpsc::channel();
        let worker =
            std::thread::Builder::new()
                .name("live-params".into())
                .spawn(move || match Worker::open(&scenario) {
                    Ok(worker) => {
                        let _ = ready_tx.send(Ok([
                            ("params", worker.changes.id().value()),
                            (REPLY_STREAM, worker.requests.reply_publisher_id()),
                        ]));
                        worker.run(&theirs, scenario);
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                    }
                })?;
        let id = ready_rx
            .recv()
            .map_err(|_| anyhow::anyhow!("the live-parameter worker ended before it started"))??;
        Ok((
            Self {
                shared,
                worker: Some(worker),
                retiring: None,
            },
            id,
        ))
    }

    /// On the control thread, between two steps, at `now_ns`: installs a change that is ready
    /// and hands the replaced design back; the change's `seq` when one was installed. Never
    /// blocks, never allocates.
    pub(crate) fn at_cycle_boundary(&mut self, controller: &mut Controller, now_ns: u64) -> Option<u64> {
        if let Some(old) = self.retiring.take() {
            self.retiring = self.shared.slot.try_retire(old).err();
        }
        let mut change = self.shared.slot.try_take()?;
        match change.design.take() {
            Some(design) => change.design = Some(controller.retune(design, change.options, change.pid_gains)),
            None => controller.retune_law(change.options, change.pid_gains),
        }
        let seq = change.seq;
        self.shared.installed_ns.store(now_ns, Ordering::Release);
        self.shared.installed.store(seq + 1, Ordering::Release);
        match self.retiring {
            None => self.retiring = self.shared.slot.try_retire(change).err(),
            Some(_) => drop(change),
        }
        Some(seq)
    }
}

impl Drop for LiveParams {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        if let Some(worker) = self.worker.take() {
            let _ = worker.join();
        }
    }
}

/// The worker's ports and state.
struct Worker {
    requests: RequestPort,
    changes: Pub<ParamChange>,
    /// Kept as long as the ports.
    _node: RigNode,
}

impl Worker {
    fn open(scenario: &Scenario) -> anyhow::Result<Self> {
        let rig = &scenario.realtime.rig_name;
        let node = RigNode::observer(rig, "controller-params")?;
        let names = OperatorServices::for_rig(rig);
        Ok(Self {
            requests: RequestPort::open(&node, &names.param_request, Role::Controller)?,
            changes: node.publisher::<ParamChange>(&names.changes)?,
            _node: node,
        })
    }

    fn run(self, shared: &Shared, mut current: Scenario) {
        let mut seq = 0;
        // Changes answered as pending, published once the loop installed them (in order).
        let mut pending: Vec<ParamChange> = Vec::new();
        while !shared.stop.load(Ordering::Relaxed) {
            drop(shared.slot.take_retired());
            let installed = shared.installed.load(Ordering::Acquire);
            if pending.first().is_some_and(|c| c.seq < installed) {
                let mut change = pending.remove(0);
                change.effective_ns = shared.installed_ns.load(Ordering::Acquire);
                publish(&self.changes, change);
            }
            let mut asked = Vec::new();
            self.requests.poll(|r| asked.push(r));
            for request in asked {
                if let Some(next) = self.answer(shared, &current, &request, seq, &mut pending) {
                    current = next;
                    seq += 1;
                }
            }
            std::thread::sleep(POLL);
        }
    }

    /// Answers one request; the changed scenario when a change was made.
    fn answer(
        &self,
        shared: &Shared,
        current: &Scenario,
        r: &OperatorRequest,
        seq: u64,
        pending: &mut Vec<ParamChange>,
    ) -> Option<Scenario> {
        let invalid = |why: &str| {
            self.requests.reply(r, ReplyStatus::Invalid, 0, why);
            None
        };
        let (Some(key), Some(value)) = (r.key.text(), r.value.text()) else {
            return invalid("the request's key or value is not text (UTF-8 within its length)");
        };
        let kind = RequestKind::from_code(r.kind);
        if current.control_law.is_none() && matches!(kind, Some(RequestKind::Get | RequestKind::Set)) {
            self.requests.reply(
                r,
                ReplyStatus::Refused,
                0,
                "controller.law = \"external\": the law is the user's own process (controller.external.command), \
                 its parameters are its own; the rig has no live parameters to read or change",
            );
            return None;
        }
        match kind {
            Some(RequestKind::Get) if key.is_empty() => {
                let all: Vec<String> = live::values(current)
                    .iter()
                    .map(|(k, v)| format!("{k} = {v}"))
                    .collect();
                self.requests.reply(r, ReplyStatus::Done, 0, &all.join("\n"));
                None
            }
            Some(RequestKind::Get) => match live::value_of(current, key).filter(|_| live::is_live(key)) {
                Some(v) => {
                    self.requests.reply(r, ReplyStatus::Done, 0, &v);
                    None
                }
                None => invalid(&format!(
                    "`{key}` is not a live parameter; live parameters: {}",
                    live::LIVE_KEYS.join(", ")
                )),
            },
            Some(RequestKind::Set) if current.monitor.control == ControlPolicyName::Off => {
                self.requests.reply(
                    r,
                    ReplyStatus::Refused,
                    0,
                    "control is off for this rig (monitor.control = \"off\"): no parameter changes",
                );
                None
            }
            Some(RequestKind::Set) => self.change(shared, current, r, (key, value), seq, pending),
            Some(RequestKind::Stop | RequestKind::EmergencyStop) => {
                invalid("stops go to the plant: `twip-rig stop [--estop]`")
            }
            None => invalid(&format!("unknown request kind {}", r.kind)),
        }
    }

    /// A change validated, solved, offered to the loop, waited for, answered and published.
    fn change(
        &self,
        shared: &Shared,
        current: &Scenario,
        r: &OperatorRequest,
        (key, value): (&str, &str),
        seq: u64,
        pending: &mut Vec<ParamChange>,
    ) -> Option<Scenario> {
        let refuse = |why: String| {
            self.requests.reply(r, ReplyStatus::Invalid, 0, &why);
            None
        };
        let next = match live::changed(current, key, value) {
            Ok(next) => next,
            Err(e) => return refuse(e.to_string()),
        };
        // Only a weight, gain or target needs a new design; the rest keep the one in use (with a
        // measured delay, the one solved for the estimate).
        let design = match live::is_design_key(key) {
            false => None,
            true => match Design::new(next.design) {
                Ok(d) => Some(Box::new(d)),
                Err(e) => return refuse(format!("{key}={value}: the design does not solve: {e}")),
            },
        };
        let pid_gains = match next.control_law {
            Some(ControlLaw::Pid(gains)) => Some(gains),
            _ => None,
        };
        let old = live::value_of(current, key).unwrap_or_default();
        let new = live::value_of(&next, key).unwrap_or_default();
        drop(shared.slot.offer(Box::new(Retune {
            design,
            options: next.law,
            pid_gains,
            seq,
        })));
        let waited_until = Instant::now() + INSTALL_WAIT;
        while shared.installed.load(Ordering::Acquire) <= seq && Instant::now() < waited_until {
            std::thread::sleep(Duration::from_micros(200));
        }
        let effective_ns = if shared.installed.load(Ordering::Acquire) > seq {
            shared.installed_ns.load(Ordering::Acquire)
        } else {
            0
        };
        let text = match effective_ns {
            0 => format!("{key}: {old} → {new}, pending: it takes effect at the first control period"),
            t => format!("{key}: {old} → {new}, in effect from {t} ns (a control period boundary)"),
        };
        self.requests.reply(r, ReplyStatus::Done, effective_ns, &text);
        let change = ParamChange {
            seq,
            effective_ns,
            requested_ns: r.sent_ns,
            requester: Requester::from_code(r.requester).map_or(0, |q| q as u32),
            requester_pid: r.requester_pid,
            key: FixedText::new(key),
            old: FixedText::new(&old),
            new: FixedText::new(&new),
            origin: r.origin,
        };
        match effective_ns {
            0 => pending.push(change),
            _ => {
                publish(&self.changes, change);
            }
        }
        Some(next)
    }
}
