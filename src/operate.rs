//! `twip-rig param` and `twip-rig stop`: requests to a running rig by its name, over the rig's
//! operator services (`twip_common::operate`), each answered by the process that acts on it.

use std::time::Duration;
use twip_common::operate::ask;
use twip_shared_types::operate::{
    FixedText, OperatorReply, OperatorRequest, OperatorServices, ReplyStatus, RequestKind, Requester,
};
use twip_shared_types::payload::Role;

/// How long a request waits for its answer (a change waits for the next period boundary).
pub const REPLY_TIMEOUT: Duration = Duration::from_secs(3);

/// What to ask.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Ask {
    /// A live parameter's value (`None`: all of them).
    Get(Option<String>),
    /// A change, `key` = `value`.
    Set(String, String),
    /// End the run; `emergency`: an e-stop.
    Stop {
        /// E-stop instead of an orderly stop.
        emergency: bool,
    },
}

impl Ask {
    /// `KEY=VALUE` of `param set` as a change.
    pub fn set(argument: &str) -> anyhow::Result<Self> {
        match argument.split_once('=') {
            Some((key, value)) if !key.trim().is_empty() && !value.trim().is_empty() => {
                Ok(Self::Set(key.trim().to_owned(), value.trim().to_owned()))
            }
            _ => anyhow::bail!("param set {argument:?}: expected KEY=VALUE, e.g. controller.q=[500, 10, 10, 10]"),
        }
    }
}

/// Sends `what` to the rig `rig_name`; the reply's text when done, an error naming why not.
pub fn run(rig_name: &str, what: &Ask) -> anyhow::Result<OperatorReply> {
    let names = OperatorServices::for_rig(rig_name);
    let (kind, key, value) = match what {
        Ask::Get(key) => (RequestKind::Get, key.clone().unwrap_or_default(), String::new()),
        Ask::Set(key, value) => (RequestKind::Set, key.clone(), value.clone()),
        Ask::Stop { emergency: true } => (RequestKind::EmergencyStop, String::new(), String::new()),
        Ask::Stop { emergency: false } => (RequestKind::Stop, String::new(), String::new()),
    };
    if key.len() > twip_shared_types::operate::KEY_BYTES || value.len() > twip_shared_types::operate::VALUE_BYTES {
        anyhow::bail!(
            "the key or value is too long (at most {} and {} bytes)",
            twip_shared_types::operate::KEY_BYTES,
            twip_shared_types::operate::VALUE_BYTES
        );
    }
    let (service, answerer) = match kind {
        RequestKind::Get | RequestKind::Set => (&names.param_request, Role::Controller),
        RequestKind::Stop => (&names.stop_request, Role::Plant),
        RequestKind::EmergencyStop => (&names.estop_request, Role::Plant),
    };
    let request = OperatorRequest {
        kind: kind as u32,
        requester: Requester::Cli as u32,
        key: FixedText::new(&key),
        value: FixedText::new(&value),
        origin: FixedText::new(&format!("cli pid {}", std::process::id())),
        ..OperatorRequest::default()
    };
    let reply = ask(rig_name, service, answerer, request, REPLY_TIMEOUT)?;
    let text = reply
        .text
        .text()
        .unwrap_or("(the reply's text is not UTF-8)")
        .to_owned();
    match ReplyStatus::from_code(reply.status) {
        Some(ReplyStatus::Done) => Ok(reply),
        Some(ReplyStatus::Invalid) => anyhow::bail!("refused: {text}"),
        Some(ReplyStatus::Refused) => anyhow::bail!("refused: {text}"),
        None => anyhow::bail!("the rig answered with an unknown status {}: {text}", reply.status),
    }
}
