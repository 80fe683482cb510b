//! Operating a running rig: an operator's request (read or change a live parameter, stop, e-stop)
//! and its reply, and the record of each applied parameter change.
//!
//! Requests come from any process of the rig's user (`twip-rig param`, `twip-rig stop`, the
//! monitor for its terminal view): parameter requests on `twip/<rig>/operator/param` to the
//! controller, stops on `twip/<rig>/operator/stop` to the plant (or the hardware bridge), each
//! answered on `twip/<rig>/operator/reply` naming the request's `id`. Every applied change is a
//! [`ParamChange`] on `twip/<rig>/params`. Text travels in fixed arrays with a length, decoded
//! fallibly ([`FixedText::text`]): a peer's bytes never make a receiver panic.

#[cfg(feature = "ipc")]
use iceoryx2::prelude::ZeroCopySend;

/// The longest key, bytes.
pub const KEY_BYTES: usize = 64;
/// The longest value, bytes.
pub const VALUE_BYTES: usize = 192;
/// The longest reply text, bytes.
pub const REPLY_BYTES: usize = 1024;

/// The operator services of one rig, all under `twip/<rig name>/`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct OperatorServices {
    /// Operator → controller: [`OperatorRequest`]s to read or change live parameters.
    pub param_request: String,
    /// Operator → plant or bridge: [`OperatorRequest`]s to stop (or e-stop).
    pub stop_request: String,
    /// Operator → plant or bridge: every sample an emergency stop, whatever it holds, so that a
    /// flood of requests can hide no e-stop: a flood here stops the rig.
    pub estop_request: String,
    /// Controller, plant, bridge → operator: [`OperatorReply`]s.
    pub reply: String,
    /// Controller → monitor: each applied [`ParamChange`].
    pub changes: String,
}

impl OperatorServices {
    /// The operator services of the rig called `rig_name`.
    pub fn for_rig(rig_name: &str) -> Self {
        let name = |s: &str| format!("twip/{rig_name}/{s}");
        Self {
            param_request: name("operator/param"),
            stop_request: name("operator/stop"),
            estop_request: name("operator/estop"),
            reply: name("operator/reply"),
            changes: name("params"),
        }
    }
}

/// Text in a fixed array: at most `N` bytes of UTF-8 and its length.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
pub struct FixedText<const N: usize> {
    len: u32,
    bytes: [u8; N],
}

impl<const N: usize> Default for FixedText<N> {
    fn default() -> Self {
        Self { len: 0, bytes: [0; N] }
    }
}

impl<const N: usize> FixedText<N> {
    /// `text`, cut at a character boundary to fit.
    pub fn new(text: &str) -> Self {
        let mut end = text.len().min(N);
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        let mut bytes = [0; N];
        bytes[..end].copy_from_slice(&text.as_bytes()[..end]);
        Self { len: end as u32, bytes }
    }

    /// Any length and bytes, as a corrupt or hostile peer may send them (its tests).
    pub fn raw(len: u32, bytes: [u8; N]) -> Self {
        Self { len, bytes }
    }

    /// The text; `None` when the length is out of range or the bytes are not UTF-8 (a corrupt
    /// or hostile peer).
    pub fn text(&self) -> Option<&str> {
        let bytes = self.bytes.get(..usize::try_from(self.len).ok()?)?;
        std::str::from_utf8(bytes).ok()
    }
}

/// What a request asks.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RequestKind {
    /// The value of a live parameter (`key`), or every live parameter (`key` empty).
    Get = 1,
    /// Change a live parameter: `key` = `value` (TOML, as `--set` takes it).
    Set = 2,
    /// End the run now (the plant's resting end: zero torque, the run's own outcome).
    Stop = 3,
    /// Emergency stop: zero torque at once (the bridge disarms), the run ends as e-stopped.
    EmergencyStop = 4,
}

impl RequestKind {
    /// Decodes a wire code.
    pub fn from_code(code: u32) -> Option<Self> {
        [Self::Get, Self::Set, Self::Stop, Self::EmergencyStop]
            .into_iter()
            .find(|k| *k as u32 == code)
    }
}

/// Who asks.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Requester {
    /// `twip-rig param` / `twip-rig stop`.
    Cli = 1,
    /// The monitor's terminal view.
    Tui = 2,
    /// A Foxglove client of the monitor's server.
    Foxglove = 3,
}

impl Requester {
    /// Decodes a wire code.
    pub fn from_code(code: u32) -> Option<Self> {
        [Self::Cli, Self::Tui, Self::Foxglove]
            .into_iter()
            .find(|k| *k as u32 == code)
    }

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Cli => "cli",
            Self::Tui => "tui",
            Self::Foxglove => "foxglove",
        }
    }
}

/// An operator's request.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend), type_name("twip::OperatorRequest"))]
pub struct OperatorRequest {
    /// Chosen by the requester (random); the reply names it.
    pub id: u64,
    /// When it was sent, ns.
    pub sent_ns: u64,
    /// [`RequestKind`] code.
    pub kind: u32,
    /// [`Requester`] code.
    pub requester: u32,
    /// The requester's process id.
    pub requester_pid: u32,
    /// Padding, zero.
    pub reserved: u32,
    /// The parameter's dotted key (`controller.q`).
    pub key: FixedText<KEY_BYTES>,
    /// Its new value, TOML (`[500, 10, 10, 10]`).
    pub value: FixedText<VALUE_BYTES>,
    /// Where the requester is (`cli pid 4242`, a Foxglove client's address).
    pub origin: FixedText<KEY_BYTES>,
}

/// How a request went.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ReplyStatus {
    /// Done: the value read, the change applied (at `effective_ns`), the stop under way.
    Done = 1,
    /// Refused as a whole: the text names the key, the value and the rule.
    Invalid = 2,
    /// Refused: control is off for this requester (`[monitor] control`).
    Refused = 3,
}

impl ReplyStatus {
    /// Decodes a wire code.
    pub fn from_code(code: u32) -> Option<Self> {
        [Self::Done, Self::Invalid, Self::Refused]
            .into_iter()
            .find(|k| *k as u32 == code)
    }
}

/// The answer to one request.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend), type_name("twip::OperatorReply"))]
pub struct OperatorReply {
    /// The request's id.
    pub id: u64,
    /// A change: the instant it took effect (a period boundary), ns; 0 otherwise.
    pub effective_ns: u64,
    /// [`ReplyStatus`] code.
    pub status: u32,
    /// [`crate::payload::Role`] code of the answering process.
    pub source: u32,
    /// The value, or why not.
    pub text: FixedText<REPLY_BYTES>,
}

/// One applied change of a live parameter.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend), type_name("twip::ParamChange"))]
pub struct ParamChange {
    /// Sequence number, from 0.
    pub seq: u64,
    /// The period boundary from which the new value acts, ns.
    pub effective_ns: u64,
    /// When it was asked for, ns.
    pub requested_ns: u64,
    /// [`Requester`] code.
    pub requester: u32,
    /// The requester's process id.
    pub requester_pid: u32,
    /// The key.
    pub key: FixedText<KEY_BYTES>,
    /// The value before, TOML.
    pub old: FixedText<VALUE_BYTES>,
    /// The value after, TOML.
    pub new: FixedText<VALUE_BYTES>,
    /// Where the requester is.
    pub origin: FixedText<KEY_BYTES>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixed_text_cuts_at_a_character_and_refuses_corrupt_bytes() {
        assert_eq!(FixedText::<8>::new("q = [1]").text(), Some("q = [1]"));
        // "φφφφφ" is 10 bytes: 4 characters fit in 8.
        assert_eq!(FixedText::<8>::new("φφφφφ").text(), Some("φφφφ"));
        let mut hostile = FixedText::<8>::new("abc");
        hostile.len = 9;
        assert_eq!(hostile.text(), None);
        hostile.len = 2;
        hostile.bytes[0] = 0xff;
        assert_eq!(hostile.text(), None);
    }

    #[test]
    fn codes_decode_fallibly() {
        assert_eq!(RequestKind::from_code(4), Some(RequestKind::EmergencyStop));
        assert_eq!(RequestKind::from_code(0), None);
        assert_eq!(Requester::from_code(3), Some(Requester::Foxglove));
        assert_eq!(Requester::from_code(9), None);
        assert_eq!(ReplyStatus::from_code(2), Some(ReplyStatus::Invalid));
        assert_eq!(ReplyStatus::from_code(u32::MAX), None);
    }
}
