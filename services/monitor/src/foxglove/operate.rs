//! The server's side of the control link (the module above): the live parameters of the
//! Parameters capability, the changes sent to the controller's worker and answered when it
//! replies or at [`SET_DEADLINE`], and the stop services. The monitor's side is [`ControlLink`],
//! which its loop pumps every poll; neither side ever waits on the other.

use super::*;
use params::ParamTable;
use std::sync::Mutex;
use twip_shared_types::operate::{FixedText, OperatorReply, OperatorRequest, ReplyStatus, RequestKind, Requester};

/// The server's end of a new control link, and the monitor's.
pub(super) fn link(setup: ControlSetup) -> (Operate, ControlLink) {
    let (requests, requests_rx) = std::sync::mpsc::sync_channel(LINK_DEPTH);
    let (replies_tx, replies) = std::sync::mpsc::sync_channel(LINK_DEPTH);
    let stop = Arc::new(Mutex::new(None));
    // Request ids: random, so that they do not meet another requester's.
    let next_id = twip_common::shm::random_bytes::<8>()
        .map(u64::from_le_bytes)
        .unwrap_or_else(|_| twip_runtime::clock::monotonic_now_ns() ^ u64::from(std::process::id()) << 40);
    let operate = Operate {
        access: setup.access,
        table: ParamTable::new(&setup.values),
        requests,
        stop: Arc::clone(&stop),
        replies,
        in_flight: Vec::new(),
        next_id,
    };
    let link = ControlLink {
        requests: requests_rx,
        stop,
        replies: replies_tx,
    };
    (operate, link)
}

/// What a server with a control link starts from: who may change parameters, and the live
/// parameters' values at the start of the run (`twip_config::live::values`).
#[derive(Debug)]
pub struct ControlSetup {
    /// Who may change parameters.
    pub access: Access,
    /// Each live key and its value, TOML.
    pub values: Vec<(&'static str, String)>,
}

/// The monitor's end of the control link: the requests the server's clients made, to publish,
/// and the replies of the rig, to hand back. Neither side ever waits on it.
pub struct ControlLink {
    requests: Receiver<OperatorRequest>,
    stop: Arc<Mutex<Option<OperatorRequest>>>,
    replies: SyncSender<OperatorReply>,
}

impl ControlLink {
    /// The stop or e-stop a client asked for since the last call, if any (an e-stop wins).
    pub fn take_stop(&self) -> Option<OperatorRequest> {
        match self.stop.lock() {
            Ok(mut slot) => slot.take(),
            Err(poisoned) => poisoned.into_inner().take(),
        }
    }

    /// The parameter requests waiting, oldest first.
    pub fn take_requests(&self, mut each: impl FnMut(OperatorRequest)) {
        for _ in 0..LINK_DEPTH {
            match self.requests.try_recv() {
                Ok(r) => each(r),
                Err(_) => return,
            }
        }
    }

    /// Hands a reply of the rig to the server (dropped if its queue is full: the request's
    /// deadline then answers the client).
    pub fn reply(&self, reply: OperatorReply) {
        let _ = self.replies.try_send(reply);
    }
}

/// The stop slot: puts `r` unless an e-stop is waiting already (an e-stop is never replaced).
fn put_stop(slot: &Mutex<Option<OperatorRequest>>, r: OperatorRequest) {
    let mut slot = match slot.lock() {
        Ok(s) => s,
        Err(poisoned) => poisoned.into_inner(),
    };
    let waiting_estop = slot.is_some_and(|w| w.kind == RequestKind::EmergencyStop as u32);
    if !waiting_estop {
        *slot = Some(r);
    }
}

/// What the server thread holds of the control link.
pub(super) struct Operate {
    pub(super) access: Access,
    table: ParamTable,
    requests: SyncSender<OperatorRequest>,
    stop: Arc<Mutex<Option<OperatorRequest>>>,
    replies: Receiver<OperatorReply>,
    in_flight: Vec<InFlight>,
    next_id: u64,
}

/// A change sent to the controller and not answered yet.
struct InFlight {
    id: u64,
    client: u64,
    name: String,
    text: String,
    reply_to: Option<String>,
    deadline: Instant,
}

impl Operate {
    /// A parameter operation of client `c`; returns the statuses to send (the values are queued
    /// here).
    pub(super) fn parameters(
        &mut self,
        c: &mut Client,
        op: ClientOp,
        share: usize,
        now: Instant,
        log: &mut Log,
        counts: &FoxgloveCounts,
    ) -> Vec<Status> {
        match op {
            ClientOp::GetParameters(names, id) => {
                c.queue_text(
                    share,
                    &protocol::parameter_values(self.table.values(&names), id.as_deref()),
                );
                Vec::new()
            }
            ClientOp::SubscribeParameters(names) => {
                let all = self.table.values(&[]);
                let names: Vec<String> = match names.is_empty() {
                    true => all
                        .iter()
                        .filter_map(|p| p["name"].as_str().map(str::to_owned))
                        .collect(),
                    false => names,
                };
                let mut unknown = Vec::new();
                for n in names {
                    if !self.table.has(&n) {
                        unknown.push(n.chars().take(80).collect::<String>());
                    } else if !c.param_subs.contains(&n) {
                        c.param_subs.push(n);
                    }
                }
                match unknown.first() {
                    None => Vec::new(),
                    Some(first) => vec![Status {
                        level: protocol::Level::Warning,
                        message: format!(
                            "subscribeParameterUpdates of `{first}`{} refused: not a live parameter of this rig",
                            match unknown.len() {
                                1 => String::new(),
                                n => format!(" (and {} more)", n - 1),
                            }
                        ),
                    }],
                }
            }
            ClientOp::UnsubscribeParameters(names) => {
                match names.is_empty() {
                    true => c.param_subs.clear(),
                    false => c.param_subs.retain(|n| !names.contains(n)),
                }
                Vec::new()
            }
            ClientOp::SetParameters(list, id) => {
                let names: Vec<String> = list.iter().map(|(n, _, _)| n.clone()).collect();
                match self.set(c, list, id.clone(), now) {
                    Ok(()) => {
                        FoxgloveCounts::add(&counts.changes_sent, 1);
                        Vec::new()
                    }
                    Err(why) => {
                        log.line(true, format_args!("client {}: {why}", c.peer));
                        // The refusal, then the values in force, as the spec asks of a set with an id.
                        let sent = c.queue_text(share, &Status::error(why).to_json());
                        FoxgloveCounts::add(&counts.statuses, u64::from(sent));
                        if id.is_some() {
                            c.queue_text(
                                share,
                                &protocol::parameter_values(self.table.values(&names), id.as_deref()),
                            );
                        }
                        Vec::new()
                    }
                }
            }
            _ => Vec::new(),
        }
    }

    /// Sends client `c`'s change to the controller; Err: why not (nothing was sent).
    fn set(
        &mut self,
        c: &mut Client,
        list: Vec<(String, serde_json::Value, Option<String>)>,
        reply_to: Option<String>,
        now: Instant,
    ) -> Result<(), String> {
        if let Right::Refused(why) = &c.right {
            return Err(format!("setParameters refused: {why}"));
        }
        let [(name, value, kind)] = <[_; 1]>::try_from(list).map_err(|list: Vec<_>| {
            format!(
                "setParameters of {} parameters refused: the rig changes one parameter per request (each validated \
                 as launch.toml is, refused as a whole); send them one at a time",
                list.len()
            )
        })?;
        let text = self
            .table
            .request_text(&name, &value, kind.as_deref())
            .map_err(|e| format!("setParameters refused: {e}"))?;
        if let Some(waiting) = self.in_flight.iter().find(|f| f.client == c.key) {
            return Err(format!(
                "setParameters of `{name}` refused: one change at a time, and this client's change of `{}` is still \
                 waiting for the controller's answer",
                waiting.name
            ));
        }
        if c.sets.available(now) < 1 {
            return Err(format!(
                "setParameters of `{name}` refused: at most {SETS_PER_S} changes a second per client; nothing changed"
            ));
        }
        if self.in_flight.len() >= MAX_IN_FLIGHT {
            return Err(format!(
                "setParameters of `{name}` refused: {MAX_IN_FLIGHT} changes are waiting for the controller already; \
                 try again in a moment"
            ));
        }
        self.next_id = self.next_id.wrapping_add(1);
        let request = OperatorRequest {
            id: self.next_id,
            sent_ns: twip_runtime::clock::monotonic_now_ns(),
            kind: RequestKind::Set as u32,
            requester: Requester::Foxglove as u32,
            requester_pid: std::process::id(),
            reserved: 0,
            key: FixedText::new(&name),
            value: FixedText::new(&text),
            origin: FixedText::new(&origin_of(c.peer)),
        };
        match self.requests.try_send(request) {
            Ok(()) => {}
            Err(_) => {
                return Err(format!(
                    "setParameters of `{name}` refused: the monitor's queue of requests is full; try again in a moment"
                ));
            }
        }
        c.sets.take(1);
        self.in_flight.push(InFlight {
            id: request.id,
            client: c.key,
            name,
            text,
            reply_to,
            deadline: now + SET_DEADLINE,
        });
        Ok(())
    }

    /// A service call of client `c`: a stop or an e-stop, never refused; answered at once.
    pub(super) fn service_call(
        &mut self,
        c: &mut Client,
        b: &[u8],
        share: usize,
        log: &mut Log,
        counts: &FoxgloveCounts,
    ) -> Vec<Status> {
        let call = match protocol::decode_service_call(b) {
            Ok(call) => call,
            Err(e) => {
                log.line(true, format_args!("client {}: {e}", c.peer));
                return vec![Status::error(format!("service call refused: {e}"))];
            }
        };
        let kind = match call.service {
            1 => RequestKind::EmergencyStop,
            2 => RequestKind::Stop,
            other => {
                c.queue_text(
                    share,
                    &protocol::service_failure(
                        other,
                        call.call,
                        &format!("no service of id {other} (advertised: 1 /twip/estop, 2 /twip/stop)"),
                    ),
                );
                return Vec::new();
            }
        };
        // The request's payload is not read: a stop takes no argument and is never refused.
        let origin = origin_of(c.peer);
        put_stop(
            &self.stop,
            OperatorRequest {
                id: self.next_id.wrapping_add(1 << 63),
                sent_ns: twip_runtime::clock::monotonic_now_ns(),
                kind: kind as u32,
                requester: Requester::Foxglove as u32,
                requester_pid: std::process::id(),
                reserved: 0,
                key: FixedText::default(),
                value: FixedText::default(),
                origin: FixedText::new(&origin),
            },
        );
        self.next_id = self.next_id.wrapping_add(1);
        FoxgloveCounts::add(&counts.stops, 1);
        let message = match kind {
            RequestKind::EmergencyStop => format!(
                "EMERGENCY STOP requested by {origin}: the plant (or the hardware bridge, disarming) applies zero torque \
                 at once and the run ends as emergency_stop"
            ),
            _ => format!("stop requested by {origin}: the run ends now with zero torque"),
        };
        let json = serde_json::json!({ "ok": true, "message": message }).to_string();
        let frame = protocol::service_response(call.service, call.call, &json);
        c.queue(share, ws::encoded_len(frame.len()), |out| {
            ws::encode(Kind::Binary, &frame, out)
        });
        Vec::new()
    }
}

/// The origin of a request from the client at `peer`, as the events and records show it.
fn origin_of(peer: SocketAddr) -> String {
    format!("foxglove client {peer}")
}

impl Server {
    /// Answers the changes the controller replied to, and those past their deadline; true if
    /// any was.
    pub(super) fn answer_changes(&mut self, now: Instant) -> bool {
        let share = self.share();
        let Some(o) = self.operate.as_mut() else {
            return false;
        };
        let mut answered = Vec::new();
        for _ in 0..LINK_DEPTH {
            let Ok(reply) = o.replies.try_recv() else {
                break;
            };
            if let Some(i) = o.in_flight.iter().position(|f| f.id == reply.id) {
                answered.push((o.in_flight.swap_remove(i), Some(reply)));
            }
        }
        let mut i = 0;
        while i < o.in_flight.len() {
            if now >= o.in_flight[i].deadline {
                answered.push((o.in_flight.swap_remove(i), None));
            } else {
                i += 1;
            }
        }
        let progress = !answered.is_empty();
        for (f, reply) in answered {
            let status = match reply.map(|r| (ReplyStatus::from_code(r.status), r.text)) {
                Some((Some(ReplyStatus::Done), _)) => {
                    o.table.set(&f.name, &f.text);
                    None
                }
                Some((_, text)) => Some(Status::error(format!(
                    "setParameters of `{}` refused by the rig's controller: {}",
                    f.name,
                    text.text().unwrap_or("(a reply that is not text)")
                ))),
                None => Some(Status {
                    level: protocol::Level::Warning,
                    message: format!(
                        "setParameters of `{}`: no answer from the rig's controller within {SET_DEADLINE:?}; the change \
                         may still take effect (watch /params)",
                        f.name
                    ),
                }),
            };
            let Some(c) = self.clients.iter_mut().find(|c| c.key == f.client) else {
                continue;
            };
            if let Some(s) = &status {
                self.log.line(true, format_args!("client {}: {}", c.peer, s.message));
                FoxgloveCounts::add(&self.counts.statuses, u64::from(c.queue_text(share, &s.to_json())));
            }
            let values = o.table.values(std::slice::from_ref(&f.name));
            c.queue_text(share, &protocol::parameter_values(values, f.reply_to.as_deref()));
        }
        progress
    }
}

/// A recorded `/params` change (`json`, as the recorder wrote it): the table takes the new
/// value and each client subscribed to the key gets a `parameterValues` of it.
pub(super) fn param_recorded(o: &mut Operate, clients: &mut [Client], json: &[u8], share: usize) {
    let Ok(v) = serde_json::from_slice::<serde_json::Value>(json) else {
        return;
    };
    let (Some(key), Some(new)) = (v["key"].as_str(), v["new"].as_str()) else {
        return;
    };
    if !o.table.set(key, new) {
        return;
    }
    let text = protocol::parameter_values(o.table.values(&[key.to_owned()]), None);
    for c in clients.iter_mut().filter(|c| c.param_subs.iter().any(|n| n == key)) {
        c.queue_text(share, &text);
    }
}
