//! The Foxglove WebSocket protocol's messages (foxglove/ws-protocol `docs/spec.md`), pure: the
//! client's messages decoded and applied to one client's [`Subscriptions`], the server's
//! messages encoded.
//!
//! Of the client's messages, `subscribe` and `unsubscribe` are always accepted; the parameter
//! operations (`getParameters`, `setParameters`, `subscribeParameterUpdates`,
//! `unsubscribeParameterUpdates`) and service calls (binary opcode 2) only by a server with a
//! control link (the rig's own monitor: capabilities `parameters`, `parametersSubscribe`,
//! `services`), and refused with a `status` error by a view-only one; everything else (client
//! publish, `advertise`) is refused. A subscription must name an advertised channel, use an id
//! not in use and a channel not already subscribed; an unsubscribe must name a subscription of
//! this client. One client holds at most one subscription per advertised channel, and each
//! operation is a map lookup.

use serde::Deserialize;
use std::collections::HashMap;
use std::collections::hash_map::Entry;
use twip_shared_types::TimeNs;

/// `status` levels (spec: `status`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Level {
    /// 1 (0 is info, which this server does not send).
    Warning = 1,
    /// 2.
    Error = 2,
}

/// A `status` message for one client.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Status {
    /// How bad.
    pub level: Level,
    /// What happened and what was refused.
    pub message: String,
}

impl Status {
    /// An error.
    pub fn error(message: String) -> Self {
        Self {
            level: Level::Error,
            message,
        }
    }

    /// The JSON text of the message.
    pub fn to_json(&self) -> String {
        serde_json::json!({ "op": "status", "level": self.level as u8, "message": self.message }).to_string()
    }
}

/// What a text message from the client asks for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ClientOp {
    /// `subscribe`: (subscription id, channel id) pairs.
    Subscribe(Vec<(u32, u32)>),
    /// `unsubscribe`: subscription ids.
    Unsubscribe(Vec<u32>),
    /// `getParameters`: the names (empty: all) and the request's id.
    GetParameters(Vec<String>, Option<String>),
    /// `setParameters`: (name, value, type) of each and the request's id.
    SetParameters(Vec<(String, serde_json::Value, Option<String>)>, Option<String>),
    /// `subscribeParameterUpdates`: the names (empty: all).
    SubscribeParameters(Vec<String>),
    /// `unsubscribeParameterUpdates`: the names (empty: all).
    UnsubscribeParameters(Vec<String>),
    /// An operation this server does not offer (named).
    Unsupported(String),
}

#[derive(Deserialize)]
struct RawOp {
    op: String,
}

#[derive(Deserialize)]
struct RawSubscribe {
    subscriptions: Vec<RawSubscription>,
}

#[derive(Deserialize)]
struct RawSubscription {
    id: u32,
    #[serde(rename = "channelId")]
    channel_id: u32,
}

#[derive(Deserialize)]
struct RawUnsubscribe {
    #[serde(rename = "subscriptionIds")]
    subscription_ids: Vec<u32>,
}

#[derive(Deserialize)]
struct RawGet {
    #[serde(rename = "parameterNames")]
    parameter_names: Vec<String>,
    id: Option<String>,
}

#[derive(Deserialize)]
struct RawParameter {
    name: String,
    #[serde(default)]
    value: serde_json::Value,
    #[serde(rename = "type")]
    kind: Option<String>,
}

#[derive(Deserialize)]
struct RawSet {
    parameters: Vec<RawParameter>,
    id: Option<String>,
}

#[derive(Deserialize)]
struct RawNames {
    #[serde(rename = "parameterNames")]
    parameter_names: Vec<String>,
}

/// The longest request `id` echoed back, bytes.
pub const MAX_ID: usize = 256;

fn checked_id(op: &str, id: Option<String>) -> Result<Option<String>, String> {
    match id {
        Some(id) if id.len() > MAX_ID => Err(format!("{op}: the id has {} bytes (at most {MAX_ID})", id.len())),
        id => Ok(id),
    }
}

/// Decodes a text message; the error says which field is wrong and why.
pub fn decode(text: &str) -> Result<ClientOp, String> {
    let head: RawOp = serde_json::from_str(text).map_err(|e| {
        let hint = match text.contains("NaN") || text.contains("Infinity") {
            true => " (NaN and Infinity are not JSON numbers: a parameter takes finite numbers)",
            false => "",
        };
        format!("not a Foxglove client message: {e}{hint}")
    })?;
    match head.op.as_str() {
        "subscribe" => serde_json::from_str::<RawSubscribe>(text)
            .map(|s| ClientOp::Subscribe(s.subscriptions.into_iter().map(|s| (s.id, s.channel_id)).collect()))
            .map_err(|e| format!("subscribe: expected subscriptions [{{id, channelId}}] of u32: {e}")),
        "unsubscribe" => serde_json::from_str::<RawUnsubscribe>(text)
            .map(|u| ClientOp::Unsubscribe(u.subscription_ids))
            .map_err(|e| format!("unsubscribe: expected subscriptionIds [u32]: {e}")),
        "getParameters" => {
            let g = serde_json::from_str::<RawGet>(text).map_err(|e| {
                format!("getParameters: expected parameterNames [string] and an optional id string: {e}")
            })?;
            Ok(ClientOp::GetParameters(
                g.parameter_names,
                checked_id("getParameters", g.id)?,
            ))
        }
        "setParameters" => {
            let s = serde_json::from_str::<RawSet>(text).map_err(|e| {
                format!("setParameters: expected parameters [{{name, value, type?}}] and an optional id string: {e}")
            })?;
            let list = s.parameters.into_iter().map(|p| (p.name, p.value, p.kind)).collect();
            Ok(ClientOp::SetParameters(list, checked_id("setParameters", s.id)?))
        }
        "subscribeParameterUpdates" => serde_json::from_str::<RawNames>(text)
            .map(|n| ClientOp::SubscribeParameters(n.parameter_names))
            .map_err(|e| format!("subscribeParameterUpdates: expected parameterNames [string]: {e}")),
        "unsubscribeParameterUpdates" => serde_json::from_str::<RawNames>(text)
            .map(|n| ClientOp::UnsubscribeParameters(n.parameter_names))
            .map_err(|e| format!("unsubscribeParameterUpdates: expected parameterNames [string]: {e}")),
        other => Ok(ClientOp::Unsupported(other.chars().take(64).collect())),
    }
}

/// One client's subscriptions: by channel and by id, never more than one per channel.
#[derive(Debug, Default)]
pub struct Subscriptions {
    by_channel: HashMap<u32, u32>,
    by_id: HashMap<u32, u32>,
}

/// Refusals of one kind in one message: the count and the first value, so a message of many
/// refusals answers with one status line each kind.
#[derive(Default)]
struct Tally {
    count: usize,
    first: Option<u32>,
}

impl Tally {
    fn add(&mut self, value: u32) {
        self.count += 1;
        self.first.get_or_insert(value);
    }

    fn status(&self, level: Level, what: &str, hint: &str) -> Option<Status> {
        let first = self.first?;
        let more = match self.count {
            1 => String::new(),
            n => format!(" (and {} more)", n - 1),
        };
        Some(Status {
            level,
            message: format!("{what} {first}{more} refused: {hint}"),
        })
    }
}

impl Subscriptions {
    /// The subscription id of `channel`, if this client subscribed it.
    pub fn id_of(&self, channel: u32) -> Option<u32> {
        self.by_channel.get(&channel).copied()
    }

    /// How many subscriptions.
    pub fn count(&self) -> usize {
        self.by_channel.len()
    }

    /// Applies a client message; `advertised` says whether a channel id exists. Returns the
    /// status messages to send back (none when all was accepted).
    pub fn apply(&mut self, op: ClientOp, advertised: impl Fn(u32) -> bool) -> Vec<Status> {
        match op {
            ClientOp::Subscribe(list) => {
                let (mut unknown, mut taken_id, mut again) = (Tally::default(), Tally::default(), Tally::default());
                for (id, channel) in list {
                    if !advertised(channel) {
                        unknown.add(channel);
                    } else if self.by_id.contains_key(&id) {
                        taken_id.add(id);
                    } else if let Entry::Vacant(slot) = self.by_channel.entry(channel) {
                        slot.insert(id);
                        self.by_id.insert(id, channel);
                    } else {
                        again.add(channel);
                    }
                }
                [
                    unknown.status(
                        Level::Error,
                        "subscription to channel",
                        "no such channel was advertised",
                    ),
                    taken_id.status(
                        Level::Error,
                        "subscription id",
                        "the id is in use; unsubscribe it first or choose another",
                    ),
                    again.status(
                        Level::Warning,
                        "second subscription to channel",
                        "it is subscribed already",
                    ),
                ]
                .into_iter()
                .flatten()
                .collect()
            }
            ClientOp::Unsubscribe(ids) => {
                let mut unknown = Tally::default();
                for id in ids {
                    match self.by_id.remove(&id) {
                        Some(channel) => {
                            self.by_channel.remove(&channel);
                        }
                        None => unknown.add(id),
                    }
                }
                unknown
                    .status(Level::Warning, "unsubscribe of id", "no such subscription")
                    .into_iter()
                    .collect()
            }
            ClientOp::GetParameters(..)
            | ClientOp::SetParameters(..)
            | ClientOp::SubscribeParameters(_)
            | ClientOp::UnsubscribeParameters(_) => vec![Status::error(
                "parameter operations refused: this server is view-only (a monitor of a remote rig, or a test's: \
                 no parameters capability)"
                    .into(),
            )],
            ClientOp::Unsupported(op) => vec![Status::error(format!(
                "operation {op:?} refused: this server does not offer it (no client publish; it takes subscribe, \
                 unsubscribe and, with the parameters capability, the parameter operations)"
            ))],
        }
    }
}

/// The answer to a message the client may not send: a binary message (client publish, service
/// call) or one that does not decode.
pub fn refused(what: &str) -> Status {
    Status::error(format!(
        "{what} refused: this server is view-only and takes subscribe and unsubscribe only"
    ))
}

/// A `messageData` payload (spec, binary messages): opcode 1, subscription id (u32 LE), log time
/// (u64 LE ns), the message.
pub fn message_data(subscription: u32, log_time_ns: TimeNs, message: &[u8], out: &mut Vec<u8>) {
    out.push(1);
    out.extend_from_slice(&subscription.to_le_bytes());
    out.extend_from_slice(&log_time_ns.to_le_bytes());
    out.extend_from_slice(message);
}

/// Bytes of `messageData` before the message.
pub const MESSAGE_DATA_HEADER: usize = 13;

/// The `parameterValues` message of `parameters` (Foxglove JSON), answering request `id`.
pub fn parameter_values(parameters: Vec<serde_json::Value>, id: Option<&str>) -> String {
    let mut m = serde_json::json!({ "op": "parameterValues", "parameters": parameters });
    if let Some(id) = id {
        m["id"] = serde_json::Value::from(id);
    }
    m.to_string()
}

/// A service call from the client (spec, client binary opcode 2).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceCall {
    /// The advertised service's id.
    pub service: u32,
    /// The client's id of the call, echoed in the response.
    pub call: u32,
    /// The request's encoding (`json`).
    pub encoding: String,
    /// The request's bytes.
    pub payload: Vec<u8>,
}

/// The longest encoding name of a service call, bytes.
const MAX_ENCODING: usize = 64;

/// Decodes a binary message of opcode 2: service id, call id, encoding length (u32 LE each),
/// the encoding (UTF-8), the payload. Err says what is wrong.
pub fn decode_service_call(b: &[u8]) -> Result<ServiceCall, String> {
    let word = |at: usize| -> Result<u32, String> {
        b.get(at..at + 4)
            .and_then(|w| w.try_into().ok())
            .map(u32::from_le_bytes)
            .ok_or_else(|| format!("a service call of {} bytes: its header needs 13", b.len()))
    };
    if b.first() != Some(&2) {
        return Err("not a service call (binary opcode 2)".into());
    }
    let (service, call, len) = (word(1)?, word(5)?, word(9)?);
    let len = usize::try_from(len).unwrap_or(usize::MAX);
    if len > MAX_ENCODING {
        return Err(format!(
            "a service call whose encoding name has {len} bytes (at most {MAX_ENCODING})"
        ));
    }
    let encoding = b
        .get(13..13 + len)
        .ok_or_else(|| format!("a service call of {} bytes whose encoding name needs {len}", b.len()))?;
    let encoding = std::str::from_utf8(encoding)
        .map_err(|_| "a service call whose encoding name is not UTF-8".to_owned())?
        .to_owned();
    Ok(ServiceCall {
        service,
        call,
        encoding,
        payload: b[13 + len..].to_vec(),
    })
}

/// A service call response (spec, binary opcode 3) in JSON: the same layout as the call.
pub fn service_response(service: u32, call: u32, json: &str) -> Vec<u8> {
    let mut out = vec![3];
    for w in [service, call, 4] {
        out.extend_from_slice(&w.to_le_bytes());
    }
    out.extend_from_slice(b"json");
    out.extend_from_slice(json.as_bytes());
    out
}

/// The `serviceCallFailure` message.
pub fn service_failure(service: u32, call: u32, message: &str) -> String {
    serde_json::json!({ "op": "serviceCallFailure", "serviceId": service, "callId": call, "message": message })
        .to_string()
}

/// The `advertiseServices` message of (id, name, type, description) in JSON with JSON Schemas:
/// `request`/`response` as the SDK's subprotocol has them, `requestSchema`/`responseSchema` as
/// the older one does, so both kinds of client show them in the Call Service panel.
pub fn advertise_services(services: &[(u32, &str, &str, &str)]) -> String {
    let list: Vec<serde_json::Value> = services
        .iter()
        .map(|&(id, name, kind, description)| {
            let request = serde_json::json!({
                "type": "object", "description": description, "properties": {}
            })
            .to_string();
            let response = serde_json::json!({
                "type": "object",
                "properties": { "ok": { "type": "boolean" }, "message": { "type": "string" } }
            })
            .to_string();
            let def = |schema_name: String, schema: &str| {
                serde_json::json!({
                    "encoding": "json", "schemaName": schema_name, "schemaEncoding": "jsonschema", "schema": schema
                })
            };
            serde_json::json!({
                "id": id,
                "name": name,
                "type": kind,
                "request": def(format!("{kind}_Request"), &request),
                "response": def(format!("{kind}_Response"), &response),
                "requestSchema": request,
                "responseSchema": response,
            })
        })
        .collect();
    serde_json::json!({ "op": "advertiseServices", "services": list }).to_string()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn advertised(c: u32) -> bool {
        (1..=5).contains(&c)
    }

    #[test]
    fn decode_reads_the_spec_examples_and_names_what_is_wrong() {
        // spec.md, subscribe and unsubscribe examples.
        assert_eq!(
            decode(r#"{"op":"subscribe","subscriptions":[{"id":0,"channelId":3},{"id":1,"channelId":5}]}"#),
            Ok(ClientOp::Subscribe(vec![(0, 3), (1, 5)]))
        );
        assert_eq!(
            decode(r#"{"op":"unsubscribe","subscriptionIds":[0,1]}"#),
            Ok(ClientOp::Unsubscribe(vec![0, 1]))
        );
        assert_eq!(
            decode(r#"{"op":"advertise","channels":[]}"#),
            Ok(ClientOp::Unsupported("advertise".into()))
        );
        for bad in [
            r#"{"op":"subscribe","subscriptions":[{"id":-1,"channelId":3}]}"#,
            r#"{"op":"subscribe","subscriptions":[{"id":4294967296,"channelId":3}]}"#,
            r#"{"op":"subscribe","subscriptions":[{"id":1.5,"channelId":3}]}"#,
            r#"{"op":"unsubscribe","subscriptionIds":"1"}"#,
            r#"{"subscriptions":[]}"#,
            "[1,2",
        ] {
            assert!(decode(bad).is_err(), "{bad}");
        }
        let e = decode(r#"{"op":"subscribe","subscriptions":[{"id":1}]}"#)
            .err()
            .unwrap_or_default();
        assert!(e.contains("channelId"), "{e}");
    }

    #[test]
    fn a_repeated_id_an_unknown_channel_and_a_second_subscription_are_refused() {
        let mut s = Subscriptions::default();
        assert!(s.apply(ClientOp::Subscribe(vec![(7, 1)]), advertised).is_empty());
        let status = s.apply(ClientOp::Subscribe(vec![(7, 2), (8, 9), (9, 10), (10, 1)]), advertised);
        let levels: Vec<Level> = status.iter().map(|s| s.level).collect();
        assert_eq!(levels, [Level::Error, Level::Error, Level::Warning]);
        assert!(status[0].message.contains("channel 9 (and 1 more)"), "{:?}", status[0]);
        assert!(status[1].message.contains("subscription id 7 "), "{:?}", status[1]);
        assert_eq!((s.id_of(1), s.id_of(2), s.count()), (Some(7), None, 1));
        let status = s.apply(ClientOp::Unsubscribe(vec![7, 7]), advertised);
        assert_eq!(status.len(), 1, "the second 7 is no longer a subscription");
        assert_eq!(s.count(), 0);
        assert_eq!(
            s.apply(ClientOp::Unsupported("setParameters".into()), advertised)[0].level,
            Level::Error
        );
        let json: serde_json::Value = serde_json::from_str(&refused("x").to_json()).unwrap_or_default();
        assert_eq!((json["op"].as_str(), json["level"].as_u64()), (Some("status"), Some(2)));
    }

    #[test]
    fn decode_reads_the_parameter_operations_of_the_spec() {
        // spec.md, the examples of getParameters, setParameters and the subscriptions.
        assert_eq!(
            decode(r#"{"op":"getParameters","parameterNames":["/int_param","/float_param"],"id":"request-123"}"#),
            Ok(ClientOp::GetParameters(
                vec!["/int_param".into(), "/float_param".into()],
                Some("request-123".into())
            ))
        );
        assert_eq!(
            decode(
                r#"{"op":"setParameters","parameters":[{"name":"/int_param","value":3},{"name":"/float_param","value":4.1,"type":"float64"}],"id":"r"}"#
            ),
            Ok(ClientOp::SetParameters(
                vec![
                    ("/int_param".into(), serde_json::json!(3), None),
                    ("/float_param".into(), serde_json::json!(4.1), Some("float64".into()))
                ],
                Some("r".into())
            ))
        );
        assert_eq!(
            decode(r#"{"op":"subscribeParameterUpdates","parameterNames":["/a"]}"#),
            Ok(ClientOp::SubscribeParameters(vec!["/a".into()]))
        );
        assert_eq!(
            decode(r#"{"op":"unsubscribeParameterUpdates","parameterNames":[]}"#),
            Ok(ClientOp::UnsubscribeParameters(vec![]))
        );
        // A value left out is an unset (null), refused later by the table; NaN is not JSON.
        assert_eq!(
            decode(r#"{"op":"setParameters","parameters":[{"name":"a"}]}"#),
            Ok(ClientOp::SetParameters(
                vec![("a".into(), serde_json::Value::Null, None)],
                None
            ))
        );
        for (bad, says) in [
            (
                r#"{"op":"setParameters","parameters":[{"name":"a","value":NaN}]}"#,
                "finite numbers",
            ),
            (
                r#"{"op":"setParameters","parameters":[{"name":"a","value":-Infinity}]}"#,
                "finite numbers",
            ),
            (
                r#"{"op":"setParameters","parameters":[{"name":"a","value":1e999}]}"#,
                "out of range",
            ),
            (r#"{"op":"setParameters","parameters":{"name":"a"}}"#, "parameters"),
            (
                r#"{"op":"setParameters","parameters":[{"name":1,"value":1}]}"#,
                "setParameters",
            ),
            (r#"{"op":"getParameters","parameterNames":["a"],"id":7}"#, "id"),
            (r#"{"op":"getParameters"}"#, "parameterNames"),
            (
                r#"{"op":"subscribeParameterUpdates","parameterNames":"a"}"#,
                "parameterNames",
            ),
        ] {
            let e = decode(bad).err().unwrap_or_default();
            assert!(e.contains(says), "{bad}: {e}");
        }
        let long = format!(
            r#"{{"op":"getParameters","parameterNames":[],"id":"{}"}}"#,
            "x".repeat(MAX_ID + 1)
        );
        assert!(decode(&long).is_err());
    }

    #[test]
    fn service_calls_decode_and_responses_encode_as_the_spec_lays_them_out() {
        let mut call = vec![2];
        for w in [1u32, 7, 4] {
            call.extend_from_slice(&w.to_le_bytes());
        }
        call.extend_from_slice(b"json{}");
        assert_eq!(
            decode_service_call(&call),
            Ok(ServiceCall {
                service: 1,
                call: 7,
                encoding: "json".into(),
                payload: b"{}".to_vec()
            })
        );
        assert!(decode_service_call(&call[..12]).unwrap_err().contains("13"));
        assert!(decode_service_call(&call[..15]).unwrap_err().contains("needs 4"));
        let mut huge = call.clone();
        huge[9..13].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(decode_service_call(&huge).unwrap_err().contains("at most"));
        let r = service_response(1, 7, "{}");
        assert_eq!(r[0], 3);
        assert_eq!(r[1..13], call[1..13]);
        assert_eq!(&r[13..], b"json{}");
        let ads: serde_json::Value =
            serde_json::from_str(&advertise_services(&[(1, "/twip/estop", "twip.EmergencyStop", "x")]))
                .unwrap_or_default();
        let s = &ads["services"][0];
        assert_eq!(
            (s["name"].as_str(), s["request"]["encoding"].as_str()),
            (Some("/twip/estop"), Some("json"))
        );
        assert!(
            s["requestSchema"].is_string() && s["response"]["schema"].is_string(),
            "{ads}"
        );
    }

    proptest! {
        #[test]
        fn any_bytes_decode_as_a_service_call_without_panic(b in proptest::collection::vec(any::<u8>(), 0..40)) {
            let _ = decode_service_call(&b);
        }
    }

    fn arb_op() -> impl Strategy<Value = String> {
        let id = prop_oneof![0u64..12, Just(u64::from(u32::MAX)), Just(1u64 << 32)];
        let sub = (id.clone(), 0u64..8).prop_map(|(i, c)| format!(r#"{{"id":{i},"channelId":{c}}}"#));
        prop_oneof![
            proptest::collection::vec(sub, 0..6)
                .prop_map(|v| format!(r#"{{"op":"subscribe","subscriptions":[{}]}}"#, v.join(","))),
            proptest::collection::vec(id, 0..6).prop_map(|v| format!(
                r#"{{"op":"unsubscribe","subscriptionIds":[{}]}}"#,
                v.iter().map(|i| i.to_string()).collect::<Vec<_>>().join(",")
            )),
            "[a-zA-Z]{0,12}".prop_map(|op| format!(r#"{{"op":"{op}"}}"#)),
            "\\PC{0,40}",
        ]
    }

    proptest! {
        /// Any text: no panic. A sequence of generated messages, well-formed and not: the table
        /// never holds an unadvertised channel, two subscriptions of one channel or one id twice,
        /// and what it holds is exactly what was accepted and not unsubscribed.
        #[test]
        fn any_client_messages_keep_the_subscriptions_valid(ops in proptest::collection::vec(arb_op(), 0..20)) {
            let mut s = Subscriptions::default();
            let mut model: HashMap<u32, u32> = HashMap::new(); // id -> channel
            for text in ops {
                let Ok(op) = decode(&text) else { continue };
                match &op {
                    ClientOp::Subscribe(list) => for &(id, c) in list {
                        if advertised(c) && !model.contains_key(&id) && !model.values().any(|&m| m == c) {
                            model.insert(id, c);
                        }
                    },
                    ClientOp::Unsubscribe(ids) => for id in ids { model.remove(id); },
                    _ => {}
                }
                let may_be_silent = matches!(&op, ClientOp::Subscribe(_) | ClientOp::Unsubscribe(_));
                let status = s.apply(op, advertised);
                prop_assert!(may_be_silent || !status.is_empty(), "a refusal without a status");
                prop_assert!(status.len() <= 3);
                prop_assert!(s.count() <= 5);
                prop_assert_eq!(s.by_id.len(), s.by_channel.len());
                for (&id, &c) in &model {
                    prop_assert_eq!(s.id_of(c), Some(id));
                }
                prop_assert_eq!(s.count(), model.len());
            }
        }

        #[test]
        fn any_text_decodes_without_panic(text in "\\PC{0,200}") {
            let _ = decode(&text);
        }
    }
}
