//! MCAP recordings of a run, for Foxglove and PlotJuggler.
//!
//! An [`McapRecorder`] writes an [MCAP](https://mcap.dev) file in which every
//! channel carries JSON messages (message encoding `json`) described by a
//! JSON Schema (schema encoding `jsonschema`): both tools plot any numeric
//! field of such a channel without a plugin. [`json_schema_for`] derives the
//! schema of a flat object from its field names and [`JsonType`]s, and
//! [`json_bytes`] / [`McapRecorder::write_serialize`] turn a serde value into
//! the message bytes.
//!
//! # Time
//!
//! Every time stamp is integer nanoseconds. In the real rig they are
//! `CLOCK_MONOTONIC` readings of the rig computer, so Foxglove (which reads
//! log times as nanoseconds since the Unix epoch) shows them as a date early
//! in 1970 — the offset from it is the time since boot; its relative time
//! display and PlotJuggler's "time since start" read naturally. The lockstep
//! simulation stamps with its simulated clock, starting at 0.
//!
//! # File layout and crash safety
//!
//! Messages are collected in uncompressed chunks of about 1 MiB held in
//! memory (the `mcap` crate is built without its zstd and lz4 features, which
//! are C libraries); a full chunk is written whole, followed by its message
//! indexes. [`McapRecorder::flush`] writes the open chunk out early and hands
//! everything to the operating system, so after a crash of the process the
//! file holds every message up to the last flush as complete records; what
//! it lacks is the summary and footer, which `mcap recover` (the MCAP CLI)
//! rebuilds, and linear readers read the messages as they are.
//!
//! [`McapRecorder::finish`] writes the summary section (schemas, channels,
//! statistics with per-channel message counts, chunk indexes) and the footer
//! and syncs the file to disk; the file is then complete and indexed.
//! Dropping a recorder without calling `finish` (a `?` on an error path, an
//! unwinding panic, a Ctrl-C handler that returns from `main`) does the same
//! best-effort and reports a failure on stderr.
//!
//! ```
//! use twip_monitor::mcap::{JsonType, McapRecorder, json_schema_for};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let dir = tempfile::tempdir()?;
//! let mut rec = McapRecorder::create(&dir.path().join("run.mcap"))?;
//! let schema = json_schema_for("State", &[("t_ns", JsonType::Integer), ("phi_rad", JsonType::Number)]);
//! let state = rec.add_json_channel("/state", "twip.State", &schema)?;
//! for k in 0..100_u32 {
//!     let t_ns = u64::from(k) * 2_000_000;
//!     let msg = format!(r#"{{"t_ns":{t_ns},"phi_rad":{}}}"#, 0.1 * f64::from(k));
//!     rec.write_json(state, k, t_ns, t_ns, msg.as_bytes())?;
//! }
//! assert_eq!(rec.messages_written(), 100);
//! let path = rec.finish()?;
//! assert!(path.exists());
//! # Ok(()) }
//! ```

use std::collections::BTreeMap;
use std::fmt;
use std::fs::File;
use std::io::{self, BufWriter, Write as _};
use std::path::{Path, PathBuf};

use serde::Serialize;

/// The MCAP writer this module drives: a buffered file underneath.
type Writer = mcap::Writer<BufWriter<File>>;

/// Message encoding of every channel this module writes.
pub const MESSAGE_ENCODING: &str = "json";
/// Schema encoding of every schema this module writes.
pub const SCHEMA_ENCODING: &str = "jsonschema";

/// What can go wrong creating or writing an MCAP recording.
///
/// Every variant names the file; the `Display` text says which file and what
/// went wrong.
#[derive(Debug, thiserror::Error)]
pub enum McapError {
    /// The file could not be created (missing directory, permissions, ...).
    #[error("cannot create MCAP file {}: {source}", path.display())]
    Create {
        /// The file that was to be created.
        path: PathBuf,
        /// The underlying I/O error.
        source: io::Error,
    },
    /// Writing, flushing or syncing the file failed (disk full, ...).
    #[error("cannot {action} MCAP file {}: {source}", path.display())]
    Io {
        /// The file being written.
        path: PathBuf,
        /// What was being done: "write to", "flush", "finish", ...
        action: &'static str,
        /// The underlying I/O error.
        source: io::Error,
    },
    /// The `mcap` crate refused a record (for instance a write after an
    /// earlier write failed, or more than 65 535 channels).
    #[error("cannot {action} MCAP file {}: {source}", path.display())]
    Mcap {
        /// The file being written.
        path: PathBuf,
        /// What was being done: "write to", "add a channel to", ...
        action: &'static str,
        /// The error of the `mcap` crate.
        source: mcap::McapError,
    },
    /// A channel with this topic was already added to the recording.
    #[error("MCAP file {}: topic {topic:?} already has a channel", path.display())]
    DuplicateTopic {
        /// The file being written.
        path: PathBuf,
        /// The topic that was added twice.
        topic: String,
    },
    /// The JSON Schema given for a channel is not valid JSON.
    #[error("MCAP file {}: the JSON Schema of topic {topic:?} is not valid JSON: {source}", path.display())]
    InvalidSchema {
        /// The file being written.
        path: PathBuf,
        /// The topic whose schema was rejected.
        topic: String,
        /// Where the schema text fails to parse.
        source: serde_json::Error,
    },
    /// A message was written to a channel id that this recorder did not hand
    /// out (an id of another recorder).
    #[error("MCAP file {}: channel {channel} was not added to this recording", path.display())]
    UnknownChannel {
        /// The file being written.
        path: PathBuf,
        /// The channel id that is not known.
        channel: u16,
    },
    /// A value given to [`McapRecorder::write_serialize`] could not be
    /// serialized to JSON (a map with non-string keys, a failing `Serialize`
    /// impl).
    #[error("MCAP file {}: cannot serialize a message of topic {topic:?} to JSON: {source}", path.display())]
    Serialize {
        /// The file being written.
        path: PathBuf,
        /// The topic of the message.
        topic: String,
        /// The serializer's error.
        source: serde_json::Error,
    },
}

impl McapError {
    /// Wraps an error of the `mcap` crate, taking its I/O errors out so that
    /// their text (which the `mcap` crate's own `Display` leaves out) shows.
    fn from_mcap(path: &Path, action: &'static str, source: mcap::McapError) -> Self {
        match source {
            mcap::McapError::Io(source) => Self::Io {
                path: path.to_path_buf(),
                action,
                source,
            },
            source => Self::Mcap {
                path: path.to_path_buf(),
                action,
                source,
            },
        }
    }
}

/// A channel of an [`McapRecorder`], as returned by
/// [`McapRecorder::add_json_channel`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ChannelId(u16);

impl ChannelId {
    /// The channel id as written in the file.
    pub fn get(self) -> u16 {
        self.0
    }
}

/// Writes one MCAP file of JSON channels; see the [module docs](self).
pub struct McapRecorder {
    path: PathBuf,
    /// `Some` until [`finish`](Self::finish) or `drop` take it, both of which
    /// consume the recorder: every `&mut self` method sees `Some`.
    writer: Option<Writer>,
    /// Topic of each channel, by channel id.
    topics: BTreeMap<u16, String>,
    messages_written: u64,
    /// Reused by [`write_serialize`](Self::write_serialize).
    scratch: Vec<u8>,
}

impl fmt::Debug for McapRecorder {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("McapRecorder")
            .field("path", &self.path)
            .field("topics", &self.topics)
            .field("messages_written", &self.messages_written)
            .field("finished", &self.writer.is_none())
            .finish()
    }
}

/// The writer of a recorder that has not been finished (see the invariant on
/// [`McapRecorder::writer`]).
fn live(writer: &mut Option<Writer>) -> &mut Writer {
    match writer {
        Some(w) => w,
        None => unreachable!("only finish() and drop() take the writer, and both consume the recorder"),
    }
}

impl McapRecorder {
    /// Creates (or truncates) the file at `path` and writes the MCAP header.
    pub fn create(path: &Path) -> Result<Self, McapError> {
        let file = File::create(path).map_err(|source| McapError::Create {
            path: path.to_path_buf(),
            source,
        })?;
        let options = mcap::WriteOptions::new()
            // Explicit, so that another crate enabling the `mcap` default
            // features (zstd) does not change what this writes.
            .compression(None)
            .library(format!(
                "twip-monitor/{}; {}",
                env!("CARGO_PKG_VERSION"),
                mcap::LIBRARY_IDENTIFIER
            ))
            // Build each chunk in memory and write it whole: the file on disk
            // never holds a half-written chunk (see the module docs).
            .disable_seeking(true);
        let writer = options
            .create(BufWriter::new(file))
            .map_err(|e| McapError::from_mcap(path, "write the header of", e))?;
        Ok(Self {
            path: path.to_path_buf(),
            writer: Some(writer),
            topics: BTreeMap::new(),
            messages_written: 0,
            scratch: Vec::new(),
        })
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// A channel carrying JSON messages described by a JSON Schema (message
    /// encoding "json", schema encoding "jsonschema").
    ///
    /// `schema_name` is the name readers show for the message type (e.g.
    /// `twip.State`); channels may share a schema. `json_schema` must be
    /// valid JSON (see [`json_schema_for`]); it is checked here. Each topic
    /// can be added once.
    pub fn add_json_channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        json_schema: &str,
    ) -> Result<ChannelId, McapError> {
        if self.topics.values().any(|t| t == topic) {
            return Err(McapError::DuplicateTopic {
                path: self.path.clone(),
                topic: topic.to_owned(),
            });
        }
        if let Err(source) = serde_json::from_str::<serde::de::IgnoredAny>(json_schema) {
            return Err(McapError::InvalidSchema {
                path: self.path.clone(),
                topic: topic.to_owned(),
                source,
            });
        }
        let writer = live(&mut self.writer);
        let schema_id = writer
            .add_schema(schema_name, SCHEMA_ENCODING, json_schema.as_bytes())
            .map_err(|e| McapError::from_mcap(&self.path, "add a schema to", e))?;
        let id = writer
            .add_channel(schema_id, topic, MESSAGE_ENCODING, &BTreeMap::new())
            .map_err(|e| McapError::from_mcap(&self.path, "add a channel to", e))?;
        self.topics.insert(id, topic.to_owned());
        Ok(ChannelId(id))
    }

    /// Writes one message: `message` is the UTF-8 text of one JSON value
    /// (normally an object matching the channel's schema; it is not checked).
    ///
    /// `sequence` is the publisher's message counter, `log_time_ns` when the
    /// monitor received the sample and `publish_time_ns` when its producer
    /// stamped it (both nanoseconds, see the [module docs](self#time)). The
    /// message goes into the open chunk in memory; it is on disk after the
    /// chunk fills, or after [`flush`](Self::flush) or
    /// [`finish`](Self::finish).
    pub fn write_json(
        &mut self,
        channel: ChannelId,
        sequence: u32,
        log_time_ns: u64,
        publish_time_ns: u64,
        message: &[u8],
    ) -> Result<(), McapError> {
        if !self.topics.contains_key(&channel.0) {
            return Err(McapError::UnknownChannel {
                path: self.path.clone(),
                channel: channel.0,
            });
        }
        let header = mcap::records::MessageHeader {
            channel_id: channel.0,
            sequence,
            log_time: log_time_ns,
            publish_time: publish_time_ns,
        };
        live(&mut self.writer)
            .write_to_known_channel(&header, message)
            .map_err(|e| McapError::from_mcap(&self.path, "write to", e))?;
        self.messages_written += 1;
        Ok(())
    }

    /// Writes a metadata record `name` (string pairs: the run's configuration and build). It
    /// closes the open chunk first and is written at once, so a killed run keeps it.
    pub fn write_metadata(&mut self, name: &str, entries: &BTreeMap<String, String>) -> Result<(), McapError> {
        let metadata = mcap::records::Metadata {
            name: name.to_owned(),
            metadata: entries.clone(),
        };
        let writer = live(&mut self.writer);
        writer
            .write_metadata(&metadata)
            .and_then(|()| writer.flush())
            .map_err(|e| McapError::from_mcap(&self.path, "write metadata to", e))
    }

    /// Serializes `value` to JSON (into a buffer the recorder reuses, so this
    /// does not allocate once the buffer has grown) and writes it as
    /// [`write_json`](Self::write_json) does.
    ///
    /// Non-finite floats serialize as `null`, as `serde_json` does.
    pub fn write_serialize<T: Serialize + ?Sized>(
        &mut self,
        channel: ChannelId,
        sequence: u32,
        log_time_ns: u64,
        publish_time_ns: u64,
        value: &T,
    ) -> Result<(), McapError> {
        let mut buf = std::mem::take(&mut self.scratch);
        buf.clear();
        let result = match serde_json::to_writer(&mut buf, value) {
            Ok(()) => self.write_json(channel, sequence, log_time_ns, publish_time_ns, &buf),
            Err(source) => Err(McapError::Serialize {
                path: self.path.clone(),
                topic: self.topics.get(&channel.0).cloned().unwrap_or_default(),
                source,
            }),
        };
        self.scratch = buf;
        result
    }

    /// Flushes buffered messages to disk without finishing the file (so a
    /// crash loses at most what came after).
    ///
    /// This closes the open chunk (the next message starts a new one) and
    /// hands the bytes to the operating system; it does not `fsync`, so it
    /// guards against the process dying, not against a power cut. Flushing
    /// more often than about once a second makes more, smaller chunks.
    pub fn flush(&mut self) -> Result<(), McapError> {
        live(&mut self.writer)
            .flush()
            .map_err(|e| McapError::from_mcap(&self.path, "flush", e))
    }

    /// Number of messages written so far, over all channels.
    pub fn messages_written(&self) -> u64 {
        self.messages_written
    }

    /// Writes the summary section and footer and syncs the file to disk; the
    /// file is then complete and indexed. Returns its path.
    pub fn finish(mut self) -> Result<PathBuf, McapError> {
        self.finish_in_place()?;
        Ok(self.path.clone())
    }

    /// The work of [`finish`](Self::finish), shared with `drop`. Takes the
    /// writer; a second call does nothing.
    fn finish_in_place(&mut self) -> Result<(), McapError> {
        let Some(mut writer) = self.writer.take() else {
            return Ok(());
        };
        let path = &self.path;
        writer.finish().map_err(|e| McapError::from_mcap(path, "finish", e))?;
        let io_err = |source| McapError::Io {
            path: path.clone(),
            action: "finish",
            source,
        };
        let file = writer.into_inner().into_inner().map_err(|e| io_err(e.into_error()))?;
        file.sync_all().map_err(io_err)
    }
}

impl Drop for McapRecorder {
    /// Finishes the file best-effort if [`finish`](McapRecorder::finish) was
    /// not called, so that it is readable and indexed afterwards.
    fn drop(&mut self) {
        if let Err(e) = self.finish_in_place() {
            // Drop cannot return the error, and losing it silently would hide
            // a truncated recording.
            let mut stderr = io::stderr().lock();
            let _ = writeln!(stderr, "twip-monitor: {e}");
        }
    }
}

/// Serializes `value` into the JSON bytes of one message (see
/// [`McapRecorder::write_json`]). Non-finite floats become `null`.
pub fn json_bytes<T: Serialize + ?Sized>(value: &T) -> Result<Vec<u8>, serde_json::Error> {
    serde_json::to_vec(value)
}

/// The JSON type of one field of a flat message object, for
/// [`json_schema_for`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum JsonType {
    /// A whole number (nanosecond time stamps, counters, ids).
    Integer,
    /// Any number (angles, rates, torques).
    Number,
    /// `true` or `false`.
    Boolean,
    /// Text (event kinds, mode names).
    String,
}

impl JsonType {
    /// The JSON Schema `type` keyword for this type.
    pub fn keyword(self) -> &'static str {
        match self {
            Self::Integer => "integer",
            Self::Number => "number",
            Self::Boolean => "boolean",
            Self::String => "string",
        }
    }
}

/// A minimal JSON Schema (draft 2020-12) for an object with the given
/// fields, in the given order, all required.
///
/// Field names must be distinct; a repeated name keeps its first type.
/// Names and title are JSON-escaped, so any text is allowed. A field that
/// `serde_json` writes as `null` (a NaN) does not match its `number` type;
/// Foxglove and PlotJuggler do not validate messages and show a gap.
///
/// ```
/// use twip_monitor::mcap::{JsonType, json_schema_for};
///
/// let schema = json_schema_for("State", &[("t_ns", JsonType::Integer), ("phi_rad", JsonType::Number)]);
/// assert_eq!(
///     schema,
///     concat!(
///         r#"{"$schema":"https://json-schema.org/draft/2020-12/schema","title":"State","type":"object","#,
///         r#""properties":{"t_ns":{"type":"integer"},"phi_rad":{"type":"number"}},"#,
///         r#""required":["t_ns","phi_rad"]}"#
///     )
/// );
/// ```
pub fn json_schema_for(title: &str, fields: &[(&str, JsonType)]) -> String {
    let mut distinct: Vec<(&str, JsonType)> = Vec::with_capacity(fields.len());
    for &(name, ty) in fields {
        if !distinct.iter().any(|(n, _)| *n == name) {
            distinct.push((name, ty));
        }
    }
    let schema = ObjectSchema {
        schema: "https://json-schema.org/draft/2020-12/schema",
        title,
        kind: "object",
        properties: Properties(&distinct),
        required: distinct.iter().map(|(n, _)| *n).collect(),
    };
    // Serializing strings and maps of strings cannot fail; the fallback is never taken.
    serde_json::to_string(&schema).unwrap_or_default()
}

/// The JSON Schema of a flat object, in the key order [`json_schema_for`] documents.
#[derive(Serialize)]
struct ObjectSchema<'a> {
    #[serde(rename = "$schema")]
    schema: &'static str,
    title: &'a str,
    #[serde(rename = "type")]
    kind: &'static str,
    properties: Properties<'a>,
    required: Vec<&'a str>,
}

/// `"properties"`: one `{"type": ...}` per field, in the fields' order.
struct Properties<'a>(&'a [(&'a str, JsonType)]);

impl Serialize for Properties<'_> {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let mut map = serializer.serialize_map(Some(self.0.len()))?;
        for (name, ty) in self.0 {
            map.serialize_entry(name, &TypeKeyword(*ty))?;
        }
        map.end()
    }
}

/// `{"type": "<keyword>"}`.
#[derive(Serialize)]
struct TypeKeyword(#[serde(serialize_with = "keyword")] JsonType);

fn keyword<S: serde::Serializer>(ty: &JsonType, serializer: S) -> Result<S::Ok, S::Error> {
    use serde::ser::SerializeMap;
    let mut map = serializer.serialize_map(Some(1))?;
    map.serialize_entry("type", ty.keyword())?;
    map.end()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;
    use std::process::Command;

    #[derive(Debug, Serialize, serde::Deserialize, PartialEq)]
    struct State {
        t_ns: u64,
        phi_rad: f64,
        phi_dot_rad_s: f64,
        x_m: f64,
        x_dot_m_s: f64,
    }

    const STATE_FIELDS: &[(&str, JsonType)] = &[
        ("t_ns", JsonType::Integer),
        ("phi_rad", JsonType::Number),
        ("phi_dot_rad_s", JsonType::Number),
        ("x_m", JsonType::Number),
        ("x_dot_m_s", JsonType::Number),
    ];

    /// A state sample at step `k` of a 2 ms period, with values that use
    /// the full precision of an f64.
    fn state(k: u32) -> State {
        let t = f64::from(k) * 0.002;
        State {
            t_ns: u64::from(k) * 2_000_000,
            phi_rad: 0.1 * (-t).exp() * (7.0 * t).cos(),
            phi_dot_rad_s: -0.7 * (-t).exp() * (7.0 * t).sin(),
            x_m: 0.05 * t * t,
            x_dot_m_s: 0.1 * t,
        }
    }

    /// Per topic: (schema name, schema encoding, message encoding, count,
    /// first log time, last log time), read with the `mcap` crate's
    /// linear message stream.
    type Seen = HashMap<String, (String, String, String, u64, u64, u64)>;

    fn stream(bytes: &[u8]) -> (Seen, Vec<mcap::Message<'static>>, Option<mcap::McapError>) {
        let mut seen = Seen::new();
        let mut messages = Vec::new();
        let mut error = None;
        for item in mcap::MessageStream::new(bytes).unwrap() {
            match item {
                Ok(m) => {
                    let schema = m.channel.schema.as_ref().unwrap();
                    let e = seen.entry(m.channel.topic.clone()).or_insert_with(|| {
                        (
                            schema.name.clone(),
                            schema.encoding.clone(),
                            m.channel.message_encoding.clone(),
                            0,
                            m.log_time,
                            m.log_time,
                        )
                    });
                    e.3 += 1;
                    e.4 = e.4.min(m.log_time);
                    e.5 = e.5.max(m.log_time);
                    messages.push(m);
                }
                Err(e) => {
                    error = Some(e);
                    break;
                }
            }
        }
        (seen, messages, error)
    }

    /// Runs .ci/mcap_check.py on `path` when the Python `mcap` package is
    /// there; `None` (with a note) when it is not.
    fn python_check(path: &Path) -> Option<(i32, serde_json::Value, String)> {
        let have = Command::new("python3")
            .args(["-c", "import mcap"])
            .output()
            .is_ok_and(|o| o.status.success());
        if !have {
            println!("note: python3 with the `mcap` package not found; skipping the independent Python reader");
            return None;
        }
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../.ci/mcap_check.py");
        let out = Command::new("python3").arg(script).arg(path).output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
        let json = if out.status.success() {
            serde_json::from_slice(&out.stdout).unwrap()
        } else {
            serde_json::Value::Null
        };
        Some((out.status.code().unwrap_or(-1), json, stderr))
    }

    /// Writes `/state` (1000), `/torque` (10) and `/event` (1) messages.
    fn write_three_channels(rec: &mut McapRecorder) -> [ChannelId; 3] {
        let state_schema = json_schema_for("State", STATE_FIELDS);
        let torque_schema = json_schema_for("Torque", &[("t_ns", JsonType::Integer), ("u_nm", JsonType::Number)]);
        let event_schema = json_schema_for("Event", &[("kind", JsonType::String), ("fallen", JsonType::Boolean)]);
        let st = rec.add_json_channel("/state", "twip.State", &state_schema).unwrap();
        let tq = rec.add_json_channel("/torque", "twip.Torque", &torque_schema).unwrap();
        let ev = rec.add_json_channel("/event", "twip.Event", &event_schema).unwrap();
        for k in 0..1000_u32 {
            let s = state(k);
            rec.write_serialize(st, k, s.t_ns + 1_000, s.t_ns, &s).unwrap();
            if k % 100 == 0 {
                let msg = format!(r#"{{"t_ns":{},"u_nm":{}}}"#, s.t_ns, -0.25 * f64::from(k));
                rec.write_json(tq, k / 100, s.t_ns + 2_000, s.t_ns, msg.as_bytes())
                    .unwrap();
            }
        }
        let event = serde_json::json!({"kind": "fall", "fallen": true});
        rec.write_json(ev, 0, 1_500_000_000, 1_500_000_000, &json_bytes(&event).unwrap())
            .unwrap();
        [st, tq, ev]
    }

    #[test]
    fn three_channels_read_back_with_topics_schemas_counts_and_times() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.mcap");
        let mut rec = McapRecorder::create(&path).unwrap();
        let [st, tq, ev] = write_three_channels(&mut rec);
        assert_eq!(rec.messages_written(), 1011);
        assert_eq!(rec.finish().unwrap(), path);

        let bytes = std::fs::read(&path).unwrap();
        let summary = mcap::Summary::read(&bytes)
            .unwrap()
            .expect("a finished file has a summary");
        let stats = summary.stats.as_ref().unwrap();
        assert_eq!(stats.message_count, 1011);
        assert_eq!(stats.channel_count, 3);
        assert_eq!(stats.schema_count, 3);
        assert_eq!(stats.message_start_time, 1_000);
        assert_eq!(stats.message_end_time, 1_998_001_000);
        let counts: Vec<(u16, u64)> = stats.channel_message_counts.iter().map(|(&k, &v)| (k, v)).collect();
        assert_eq!(counts, [(st.get(), 1000), (tq.get(), 10), (ev.get(), 1)]);
        assert!(!summary.chunk_indexes.is_empty());
        for chunk in &summary.chunk_indexes {
            assert_eq!(chunk.compression, "", "chunks are uncompressed");
        }
        for (id, topic, schema_name) in [
            (st, "/state", "twip.State"),
            (tq, "/torque", "twip.Torque"),
            (ev, "/event", "twip.Event"),
        ] {
            let ch = &summary.channels[&id.get()];
            assert_eq!(ch.topic, topic);
            assert_eq!(ch.message_encoding, "json");
            let schema = ch.schema.as_ref().unwrap();
            assert_eq!(schema.name, schema_name);
            assert_eq!(schema.encoding, "jsonschema");
            let parsed: serde_json::Value = serde_json::from_slice(&schema.data).unwrap();
            assert_eq!(parsed["type"], "object");
        }

        let (seen, messages, error) = stream(&bytes);
        assert!(error.is_none(), "{error:?}");
        let j = |s: &str| s.to_owned();
        assert_eq!(
            seen["/state"],
            (j("twip.State"), j("jsonschema"), j("json"), 1000, 1_000, 1_998_001_000)
        );
        assert_eq!(
            seen["/torque"],
            (j("twip.Torque"), j("jsonschema"), j("json"), 10, 2_000, 1_800_002_000)
        );
        assert_eq!(
            seen["/event"],
            (
                j("twip.Event"),
                j("jsonschema"),
                j("json"),
                1,
                1_500_000_000,
                1_500_000_000
            )
        );

        // Message 637 of /state round-trips through JSON bit-exact.
        let m = messages
            .iter()
            .find(|m| m.channel.topic == "/state" && m.sequence == 637)
            .unwrap();
        assert_eq!(m.publish_time, 637 * 2_000_000);
        let back: State = serde_json::from_slice(&m.data).unwrap();
        assert_eq!(back, state(637));
        let m = messages
            .iter()
            .find(|m| m.channel.topic == "/torque" && m.sequence == 3)
            .unwrap();
        let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        // Rust's `{}` writes -75.0 as `-75`: a JSON integer, still the number written.
        assert_eq!(v, serde_json::json!({"t_ns": 600_000_000_u64, "u_nm": -75}));
        let m = messages.iter().find(|m| m.channel.topic == "/event").unwrap();
        let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        assert_eq!(v, serde_json::json!({"kind": "fall", "fallen": true}));

        if let Some((code, out, stderr)) = python_check(&path) {
            assert_eq!(code, 0, "{stderr}");
            assert_eq!(out["messages"], 1011);
            let expect = [
                ("/state", "twip.State", 1000, 1_000_u64, 1_998_001_000_u64),
                ("/torque", "twip.Torque", 10, 2_000, 1_800_002_000),
                ("/event", "twip.Event", 1, 1_500_000_000, 1_500_000_000),
            ];
            for (topic, schema, count, first, last) in expect {
                let c = &out["channels"][topic];
                assert_eq!(c["schema"], schema, "{out}");
                assert_eq!(c["encoding"], "json", "{out}");
                assert_eq!(c["count"], count, "{out}");
                assert_eq!(c["first_log_time"], first, "{out}");
                assert_eq!(c["last_log_time"], last, "{out}");
            }
            assert_eq!(out["channels"].as_object().unwrap().len(), 3);
        }
    }

    #[test]
    fn flushed_messages_survive_a_crash_and_drop_finishes_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("dropped.mcap");
        let mut rec = McapRecorder::create(&path).unwrap();
        let st = rec
            .add_json_channel("/state", "twip.State", &json_schema_for("State", STATE_FIELDS))
            .unwrap();
        for k in 0..300 {
            let s = state(k);
            rec.write_serialize(st, k, s.t_ns, s.t_ns, &s).unwrap();
        }
        rec.flush().unwrap();
        for k in 300..320 {
            let s = state(k);
            rec.write_serialize(st, k, s.t_ns, s.t_ns, &s).unwrap();
        }

        // What a crash right now would leave: the 300 flushed messages as
        // complete records, no summary, no footer.
        let crashed = std::fs::read(&path).unwrap();
        assert!(mcap::Summary::read(&crashed).is_err());
        let (seen, messages, error) = stream(&crashed);
        assert_eq!(messages.len(), 300);
        assert_eq!(seen["/state"].3, 300);
        assert_eq!(messages[299].log_time, 299 * 2_000_000);
        assert!(matches!(error, Some(mcap::McapError::UnexpectedEof)), "{error:?}");
        let crashed_path = dir.path().join("crashed.mcap");
        std::fs::write(&crashed_path, &crashed).unwrap();
        if let Some((code, _, stderr)) = python_check(&crashed_path) {
            assert_eq!(code, 2, "a file without footer is reported: {stderr}");
            assert!(stderr.contains("crashed.mcap"), "{stderr}");
        }

        drop(rec);

        let bytes = std::fs::read(&path).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().expect("drop wrote a summary");
        assert_eq!(summary.stats.as_ref().unwrap().message_count, 320);
        assert_eq!(summary.channels[&st.get()].topic, "/state");
        let (seen, messages, error) = stream(&bytes);
        assert!(error.is_none(), "{error:?}");
        assert_eq!(seen["/state"].3, 320);
        assert_eq!(
            serde_json::from_slice::<State>(&messages[319].data).unwrap(),
            state(319)
        );
        if let Some((code, out, stderr)) = python_check(&path) {
            assert_eq!(code, 0, "{stderr}");
            assert_eq!(out["messages"], 320);
            assert_eq!(out["channels"]["/state"]["count"], 320);
            assert_eq!(out["channels"]["/state"]["last_log_time"], 319 * 2_000_000_u64);
        }
    }

    #[test]
    fn an_empty_recording_is_a_valid_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("empty.mcap");
        let mut rec = McapRecorder::create(&path).unwrap();
        rec.add_json_channel("/idle", "twip.Idle", &json_schema_for("Idle", &[]))
            .unwrap();
        rec.finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        assert_eq!(summary.stats.unwrap().message_count, 0);
        assert_eq!(summary.channels.len(), 1);
        if let Some((code, out, stderr)) = python_check(&path) {
            assert_eq!(code, 0, "{stderr}");
            assert_eq!(out["messages"], 0);
            assert_eq!(out["channels"]["/idle"]["count"], 0);
            assert!(out["channels"]["/idle"]["first_log_time"].is_null());
        }
    }

    #[test]
    fn errors_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("no-such-dir").join("run.mcap");
        let err = McapRecorder::create(&missing).unwrap_err();
        assert!(matches!(err, McapError::Create { .. }));
        let text = err.to_string();
        assert!(text.contains(&missing.display().to_string()), "{text}");
        assert!(text.contains("No such file"), "{text}");

        let path = dir.path().join("run.mcap");
        let mut rec = McapRecorder::create(&path).unwrap();
        let shown = path.display().to_string();
        let a = rec.add_json_channel("/a", "A", "{}").unwrap();

        let err = rec.add_json_channel("/a", "A2", "{}").unwrap_err();
        assert!(matches!(err, McapError::DuplicateTopic { .. }));
        assert!(
            err.to_string().contains(&shown) && err.to_string().contains("\"/a\""),
            "{err}"
        );

        let err = rec.add_json_channel("/b", "B", "{not json").unwrap_err();
        assert!(matches!(err, McapError::InvalidSchema { .. }));
        assert!(
            err.to_string().contains(&shown) && err.to_string().contains("\"/b\""),
            "{err}"
        );

        let err = rec.write_json(ChannelId(a.get() + 7), 0, 0, 0, b"{}").unwrap_err();
        assert!(matches!(err, McapError::UnknownChannel { .. }));
        assert!(err.to_string().contains(&shown), "{err}");

        let bad: HashMap<(u8, u8), u8> = HashMap::from([((1, 2), 3)]);
        let err = rec.write_serialize(a, 0, 0, 0, &bad).unwrap_err();
        assert!(matches!(err, McapError::Serialize { .. }));
        assert!(
            err.to_string().contains(&shown) && err.to_string().contains("\"/a\""),
            "{err}"
        );

        // The refused writes left the recording usable.
        rec.write_json(a, 0, 5, 5, b"{}").unwrap();
        assert_eq!(rec.messages_written(), 1);
        rec.finish().unwrap();
    }

    #[test]
    fn schema_lists_fields_in_order_with_their_types() {
        let schema = json_schema_for(
            "Mixed \"quoted\"",
            &[
                ("n", JsonType::Integer),
                ("x", JsonType::Number),
                ("ok", JsonType::Boolean),
                ("kind", JsonType::String),
                ("x", JsonType::String),
                ("we\"ird\n", JsonType::Number),
            ],
        );
        let v: serde_json::Value = serde_json::from_str(&schema).unwrap();
        assert_eq!(v["title"], "Mixed \"quoted\"");
        assert_eq!(v["type"], "object");
        assert_eq!(v["properties"]["n"]["type"], "integer");
        assert_eq!(
            v["properties"]["x"]["type"], "number",
            "the first type of a repeated name is kept"
        );
        assert_eq!(v["properties"]["ok"]["type"], "boolean");
        assert_eq!(v["properties"]["kind"]["type"], "string");
        assert_eq!(v["properties"]["we\"ird\n"]["type"], "number");
        assert_eq!(v["required"], serde_json::json!(["n", "x", "ok", "kind", "we\"ird\n"]));
        assert_eq!(v["properties"].as_object().unwrap().len(), 5);
        // Written in the given order (serde_json's map would sort them).
        assert!(schema.find("\"n\"").unwrap() < schema.find("\"kind\"").unwrap());

        let empty: serde_json::Value = serde_json::from_str(&json_schema_for("E", &[])).unwrap();
        assert_eq!(empty["properties"], serde_json::json!({}));
        assert_eq!(empty["required"], serde_json::json!([]));
    }

    #[test]
    fn twenty_five_thousand_state_messages_stay_small() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("state.mcap");
        let mut rec = McapRecorder::create(&path).unwrap();
        let st = rec
            .add_json_channel("/state", "twip.State", &json_schema_for("State", STATE_FIELDS))
            .unwrap();
        let mut payload = 0;
        for k in 0..25_000 {
            let s = state(k);
            payload += json_bytes(&s).unwrap().len();
            rec.write_serialize(st, k, s.t_ns, s.t_ns, &s).unwrap();
        }
        rec.finish().unwrap();
        let size = std::fs::metadata(&path).unwrap().len();
        println!(
            "25 000 state messages: {size} bytes ({:.1} per message, {:.1} of them JSON)",
            size as f64 / 25_000.0,
            payload as f64 / 25_000.0
        );
        // Per message: the JSON, a 31-byte message record header and a
        // 16-byte message index entry.
        let overhead = size - payload as u64;
        assert!(overhead < 25_000 * 50 + 4096, "{overhead} bytes of overhead");
    }
}
