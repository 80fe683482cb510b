//! The operator services of a running rig (`twip_shared_types::operate`): the rig's ports that
//! take requests ([`RequestPort`]) and the operator's side, [`ask`], which sends one request
//! and waits for its reply.
//!
//! Only this user's processes can reach a rig's services (its iceoryx2 files live in the user's
//! private directory, `shm`), so another user can neither change nor stop it. Every request is
//! decoded fallibly: an unknown kind or corrupt text is answered as invalid, never trusted.

use crate::roles::{OriginCheck, RoleOrigins};
use crate::shm;
use crate::transport::{Peers, Pub, RigNode, Sub, drain_with_origin, publish};
use anyhow::bail;
use std::time::{Duration, Instant};
use twip_runtime::monotonic_now_ns;
use twip_shared_types::operate::{
    FixedText, OperatorReply, OperatorRequest, OperatorServices, ReplyStatus, RequestKind,
};
use twip_shared_types::payload::Role;

/// Requests taken from one service per cycle at most: a flood cannot hold a loop.
pub const MAX_REQUESTS_PER_POLL: usize = 4;

/// The stream name of a [`RequestPort`]'s replies in its holder's role claim: a reply counts
/// only from the publisher of the role it names as its `source`.
pub const REPLY_STREAM: &str = "operator-reply";

/// A process's port for operator requests on one service, and its replies.
pub struct RequestPort {
    requests: Sub<OperatorRequest>,
    replies: Pub<OperatorReply>,
    role: Role,
    /// The e-stop service, for the plant's and the bridge's port ([`Self::open_stops`]).
    estops: Option<Sub<OperatorRequest>>,
}

impl RequestPort {
    /// The port on `service` (one of [`OperatorServices`]) for the process of `role`.
    pub fn open(node: &RigNode, service: &str, role: Role) -> anyhow::Result<Self> {
        let names = OperatorServices::for_rig(node.rig_name());
        Ok(Self {
            requests: node.subscriber::<OperatorRequest>(service, 16)?,
            replies: node.publisher::<OperatorReply>(&names.reply)?,
            role,
            estops: None,
        })
    }

    /// The plant's or the bridge's port: the stop service and the e-stop service, on which
    /// anything is an emergency stop ([`OperatorServices::estop_request`]).
    pub fn open_stops(node: &RigNode, role: Role) -> anyhow::Result<Self> {
        let names = OperatorServices::for_rig(node.rig_name());
        let mut port = Self::open(node, &names.stop_request, role)?;
        port.estops = Some(node.subscriber::<OperatorRequest>(&names.estop_request, 16)?);
        Ok(port)
    }

    /// The requests waiting, at most [`MAX_REQUESTS_PER_POLL`], oldest first, without waiting
    /// (the rest stay for the next poll). Never allocates.
    pub fn poll(&self, mut each: impl FnMut(OperatorRequest)) {
        for _ in 0..MAX_REQUESTS_PER_POLL {
            match self.requests.receive() {
                Ok(Some(sample)) => each(*sample),
                Ok(None) => return,
                Err(e) => {
                    tracing::debug!("operator request receive failed: {e:?}");
                    return;
                }
            }
        }
    }

    /// The stop or emergency stop waiting, if one is (one on the e-stop service first, then an
    /// e-stop among the stop service's requests); every other request is answered as invalid
    /// with `others`. For the plant and the bridge, once a cycle.
    pub fn poll_stop(&self, others: &str) -> Option<(RequestKind, OperatorRequest)> {
        // A sample on the e-stop service is an e-stop whatever its kind says: a flood of
        // requests on the stop service cannot push it out of a queue.
        if let Some(estops) = &self.estops
            && let Ok(Some(sample)) = estops.receive()
        {
            let mut request = *sample;
            request.kind = RequestKind::EmergencyStop as u32;
            return Some((RequestKind::EmergencyStop, request));
        }
        let mut asked: Option<(RequestKind, OperatorRequest)> = None;
        self.poll(|r| match RequestKind::from_code(r.kind) {
            Some(kind @ (RequestKind::Stop | RequestKind::EmergencyStop)) => {
                if asked.is_none_or(|(k, _)| k != RequestKind::EmergencyStop) {
                    asked = Some((kind, r));
                }
            }
            _ => self.reply(&r, ReplyStatus::Invalid, 0, others),
        });
        asked
    }

    /// Answers `request`.
    pub fn reply(&self, request: &OperatorRequest, status: ReplyStatus, effective_ns: u64, text: &str) {
        publish(
            &self.replies,
            OperatorReply {
                id: request.id,
                effective_ns,
                status: status as u32,
                source: self.role as u32,
                text: FixedText::new(text),
            },
        );
    }

    /// Answers with a prepared reply.
    pub fn send(&self, reply: OperatorReply) {
        publish(&self.replies, reply);
    }

    /// The iceoryx2 id of the replies' publisher, announced as [`REPLY_STREAM`].
    pub fn reply_publisher_id(&self) -> u128 {
        self.replies.id().value()
    }
}

/// Reads `replies`: `each` gets those sent by the holder of the role they name as `source`;
/// the others (a local process answering a request it saw, "done" for a stop that never
/// happened) are dropped. Returns how many were dropped.
pub fn drain_replies(
    replies: &Sub<OperatorReply>,
    origins: &mut RoleOrigins,
    mut each: impl FnMut(OperatorReply),
) -> u64 {
    let mut forged = 0;
    drain_with_origin(replies, |r: OperatorReply, publisher| {
        match origins.check(r.source, publisher) {
            OriginCheck::Accepted => each(r),
            OriginCheck::Foreign { .. } => forged += 1,
        }
    });
    forged
}

/// Sends `request` to the rig `rig_name` on `service` and waits up to `timeout` for its reply,
/// after checking that `answerer` (the process that answers this kind) is running.
pub fn ask(
    rig_name: &str,
    service: &str,
    answerer: Role,
    request: OperatorRequest,
    timeout: Duration,
) -> anyhow::Result<OperatorReply> {
    ask_timed(rig_name, service, answerer, request, timeout).map(|(reply, _)| reply)
}

/// [`ask`], with the instant the request was sent (its `sent_ns`): what the bench measures a
/// stop from.
pub fn ask_timed(
    rig_name: &str,
    service: &str,
    answerer: Role,
    mut request: OperatorRequest,
    timeout: Duration,
) -> anyhow::Result<(OperatorReply, u64)> {
    if !shm::is_running(rig_name) {
        bail!(
            "no rig named {rig_name:?} of this user is running on this machine (rig.name names it; another \
             user's rigs are out of reach)"
        );
    }
    let node = RigNode::observer(rig_name, &format!("operator-{}", std::process::id()))?;
    let names = OperatorServices::for_rig(rig_name);
    let mut peers = Peers::new(&node)?;
    // Room for the replies to others' requests (a flood of them: up to four per cycle of each
    // answerer) that arrive between two looks, so this one's is not pushed out.
    let replies: Sub<OperatorReply> = node.subscriber(&names.reply, crate::transport::SUBSCRIBER_BUFFER)?;
    let requests: Pub<OperatorRequest> = node.publisher(service)?;
    let mut origins = RoleOrigins::new(rig_name, REPLY_STREAM);
    // A running rig's processes send a heartbeat every 100 ms; the wait ends at the first one
    // (2 s: this process may be slow to start its node on a loaded machine).
    let heard_by = Instant::now() + Duration::from_secs(2);
    loop {
        let now = monotonic_now_ns();
        peers.update(now);
        if peers.is_up(answerer, now, 300_000_000) {
            break;
        }
        if Instant::now() > heard_by {
            bail!(
                "rig {rig_name:?} is not running: no heartbeat of its {} within 2 s",
                answerer.name()
            );
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    // Armed while the answerer lives: a plant that stops on this request exits soon after its
    // reply, and its claim (which vouches for the reply) goes with it.
    let armed = origins.arm(answerer);
    request.id = u64::from_le_bytes(shm::random_bytes::<8>()?);
    request.sent_ns = monotonic_now_ns();
    request.requester_pid = std::process::id();
    let deadline = Instant::now() + timeout;
    if !publish(&requests, request) {
        bail!("cannot send the request to rig {rig_name:?}");
    }
    if !armed {
        // The request went out (a stop is never held back); only its answer cannot be trusted.
        bail!(
            "rig {rig_name:?}: the request was sent, but its {} announced no publisher of replies \
             ({REPLY_STREAM} in its role claim), so its answer cannot be told from a forged one",
            answerer.name()
        );
    }
    loop {
        let mut answer = None;
        drain_replies(&replies, &mut origins, |r| {
            if r.id == request.id && r.source == answerer as u32 {
                answer = Some(r);
            }
        });
        if let Some(r) = answer {
            return Ok((r, request.sent_ns));
        }
        if Instant::now() > deadline {
            bail!(
                "rig {rig_name:?}: its {} did not answer within {:.1} s",
                answerer.name(),
                timeout.as_secs_f64()
            );
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    /// A reply counts only from the publisher the role it names announced: a forger's, in the
    /// same role's name and with the request's id, is dropped and counted.
    #[test]
    fn a_reply_from_another_publisher_than_the_named_roles_is_dropped() {
        let rig = format!("opreply{}", std::process::id());
        let names = OperatorServices::for_rig(&rig);
        let mut controller = RigNode::create(&rig, Role::Controller).unwrap();
        let port = RequestPort::open(&controller, &names.param_request, Role::Controller).unwrap();
        controller
            .announce(&[(REPLY_STREAM, port.reply_publisher_id())])
            .unwrap();
        let operator = RigNode::observer(&rig, "operator").unwrap();
        let forger = RigNode::observer(&rig, "forger").unwrap();
        let replies: Sub<OperatorReply> = operator.subscriber(&names.reply, 16).unwrap();
        let forged: Pub<OperatorReply> = forger.publisher(&names.reply).unwrap();
        let request = OperatorRequest {
            id: 7,
            ..OperatorRequest::default()
        };
        publish(
            &forged,
            OperatorReply {
                id: 7,
                status: ReplyStatus::Done as u32,
                source: Role::Controller as u32,
                ..OperatorReply::default()
            },
        );
        port.reply(&request, ReplyStatus::Refused, 0, "controller.r = -1: must be > 0");
        let mut origins = RoleOrigins::new(&rig, REPLY_STREAM);
        let mut taken = Vec::new();
        let dropped = drain_replies(&replies, &mut origins, |r| taken.push(r));
        assert_eq!(dropped, 1);
        assert_eq!(taken.len(), 1);
        assert_eq!(ReplyStatus::from_code(taken[0].status), Some(ReplyStatus::Refused));
        // A reply naming a role nobody announced it for is dropped too.
        port.send(OperatorReply {
            id: 8,
            source: Role::Plant as u32,
            ..OperatorReply::default()
        });
        assert_eq!(drain_replies(&replies, &mut origins, |_| panic!("taken")), 1);
    }
}
