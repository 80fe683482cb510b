//! The run's recording files, written as samples arrive: one CSV per stream (`state.csv`,
//! `torque.csv`, `events.csv`, `stats.csv`) and `run.mcap` with one JSON channel per service.
//!
//! Each stream has one field list ([`state_fields`], [`torque_fields`], ...) from which its CSV
//! columns, its MCAP message and its JSON Schema all come, so the three cannot disagree.

use crate::ingest::{event_name, phase_name, since_s};
use crate::{ChannelId, CsvWriter, JsonType, McapError, McapRecorder, RecordError, json_schema_for};
use serde::Serialize;
use serde::ser::SerializeMap;
use std::path::{Path, PathBuf};
use twip_shared_types::operate::{ParamChange, Requester};
use twip_shared_types::payload::{
    EventKind, Heartbeat, LatencySummary, MAX_STAGES, Phase, RigEvent, Role, STATE_FELL, STATE_ZERO_TORQUE, StageSet,
    StateSample, TimingStats, TorqueSample,
};
use twip_shared_types::{TimeNs, state as sx};

/// Writing a recording file failed.
#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    /// A CSV file could not be created or written.
    #[error(transparent)]
    Csv(#[from] RecordError),
    /// The MCAP file could not be created or written.
    #[error(transparent)]
    Mcap(#[from] McapError),
}

/// One field value of a recorded sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Val {
    /// An integer (ns, counters, codes): a JSON integer, a CSV number.
    U(u64),
    /// A real number: a JSON number (null when non-finite), a CSV number.
    F(f64),
    /// A name: in the MCAP message only (CSV files hold numbers).
    S(&'static str),
}

impl Val {
    /// The JSON type of this field in the MCAP schema.
    pub fn json_type(self) -> JsonType {
        match self {
            Val::U(_) => JsonType::Integer,
            Val::F(_) => JsonType::Number,
            Val::S(_) => JsonType::String,
        }
    }

    /// The CSV value (names are in the MCAP message only).
    pub fn csv(self) -> Option<f64> {
        match self {
            Val::U(u) => Some(u as f64),
            Val::F(f) => Some(f),
            Val::S(_) => None,
        }
    }
}

/// The field list of one sample.
pub type Fields<const N: usize> = [(&'static str, Val); N];

fn t_since(t_ns: TimeNs, start: Option<TimeNs>) -> Val {
    Val::F(start.map_or(f64::NAN, |s| since_s(t_ns, s)))
}

/// The fields of a state sample received at `recv_ns`.
pub fn state_fields(s: &StateSample, recv_ns: TimeNs, accepted: bool) -> Fields<18> {
    let start = (s.motion_start_ns != 0).then_some(s.motion_start_ns);
    [
        ("recv_ns", Val::U(recv_ns)),
        ("t_s", t_since(s.sampled_ns, start)),
        ("seq", Val::U(s.seq)),
        ("sampled_ns", Val::U(s.sampled_ns)),
        ("sent_ns", Val::U(s.sent_ns)),
        ("motion_start_ns", Val::U(s.motion_start_ns)),
        ("phi_rad", Val::F(s.state[sx::PHI])),
        ("phi_dot_rad_s", Val::F(s.state[sx::PHI_DOT])),
        ("x_m", Val::F(s.state[sx::X])),
        ("x_dot_m_s", Val::F(s.state[sx::X_DOT])),
        ("applied_torque_nm", Val::F(s.applied_torque_nm)),
        // A command that started acting: its stamp and since when (0 before the first), the
        // observations a measured delay (`controller.delay = "measured"`) learns from.
        ("acting_issued_ns", Val::U(s.acting_issued_ns)),
        ("acting_since_ns", Val::U(s.acting_since_ns)),
        ("flags", Val::U(u64::from(s.flags))),
        ("fell", Val::U(u64::from(s.flags & STATE_FELL != 0))),
        ("zero_torque", Val::U(u64::from(s.flags & STATE_ZERO_TORQUE != 0))),
        ("recv_age_ns", Val::U(recv_ns.saturating_sub(s.sampled_ns))),
        ("accepted", Val::U(u64::from(accepted))),
    ]
}

/// The fields of a torque command received at `recv_ns` (t_s from the motion start `start`).
pub fn torque_fields(t: &TorqueSample, recv_ns: TimeNs, start: Option<TimeNs>, accepted: bool) -> Fields<16> {
    [
        ("recv_ns", Val::U(recv_ns)),
        ("t_s", t_since(t.issued_ns, start)),
        ("seq", Val::U(t.seq)),
        ("issued_ns", Val::U(t.issued_ns)),
        ("acts_at_ns", Val::U(t.acts_at_ns)),
        ("sent_ns", Val::U(t.sent_ns)),
        ("state_seq", Val::U(t.state_seq)),
        ("state_sampled_ns", Val::U(t.state_sampled_ns)),
        ("torque_nm", Val::F(t.torque_nm)),
        ("u0_nm", Val::F(t.u0_nm)),
        ("u1_nm", Val::F(t.u1_nm)),
        ("s", Val::F(t.s)),
        ("status", Val::U(u64::from(t.status))),
        (
            "state_age_at_issue_ns",
            Val::U(t.issued_ns.saturating_sub(t.state_sampled_ns)),
        ),
        ("recv_age_ns", Val::U(recv_ns.saturating_sub(t.state_sampled_ns))),
        ("accepted", Val::U(u64::from(accepted))),
    ]
}

/// The fields of a plant event received at `recv_ns`.
pub fn event_fields(e: &RigEvent, recv_ns: TimeNs, start: Option<TimeNs>, accepted: bool) -> Fields<9> {
    [
        ("recv_ns", Val::U(recv_ns)),
        ("t_s", t_since(e.t_ns, start)),
        ("seq", Val::U(e.seq)),
        ("t_ns", Val::U(e.t_ns)),
        ("kind", Val::U(u64::from(e.kind))),
        (
            "kind_name",
            Val::S(EventKind::from_code(e.kind).map_or("unknown", event_name)),
        ),
        ("value", Val::F(e.value)),
        ("accepted", Val::U(u64::from(accepted))),
        ("source", Val::U(u64::from(e.source))),
    ]
}

/// The schema's fields of a live parameter change (its texts are strings).
fn param_schema_fields() -> Fields<11> {
    [
        ("recv_ns", Val::U(0)),
        ("t_s", Val::F(0.0)),
        ("seq", Val::U(0)),
        ("effective_ns", Val::U(0)),
        ("requested_ns", Val::U(0)),
        ("requester", Val::S("")),
        ("requester_pid", Val::U(0)),
        ("key", Val::S("")),
        ("old", Val::S("")),
        ("new", Val::S("")),
        ("origin", Val::S("")),
    ]
}

/// A live parameter change received at `recv_ns` as its `/params` message (t_s of its effect from
/// the motion start `start`); its texts as the controller sent them (`?` when not UTF-8).
pub fn param_json(c: &ParamChange, recv_ns: TimeNs, start: Option<TimeNs>) -> Vec<u8> {
    let text = |t: Option<&str>| t.unwrap_or("?").to_owned();
    let t_s = start.map(|s| since_s(c.effective_ns, s)).filter(|t| t.is_finite());
    let value = serde_json::json!({
        "recv_ns": recv_ns,
        "t_s": t_s,
        "seq": c.seq,
        "effective_ns": c.effective_ns,
        "requested_ns": c.requested_ns,
        "requester": Requester::from_code(c.requester).map_or("unknown", Requester::name),
        "requester_pid": c.requester_pid,
        "key": text(c.key.text()),
        "old": text(c.old.text()),
        "new": text(c.new.text()),
        "origin": text(c.origin.text()),
    });
    value.to_string().into_bytes()
}

/// The fields of a heartbeat received at `recv_ns`.
pub fn heartbeat_fields(h: &Heartbeat, recv_ns: TimeNs, accepted: bool) -> Fields<10> {
    [
        ("recv_ns", Val::U(recv_ns)),
        ("seq", Val::U(h.seq)),
        ("sent_ns", Val::U(h.sent_ns)),
        ("role", Val::U(u64::from(h.role))),
        (
            "role_name",
            Val::S(Role::from_code(h.role).map_or("unknown", Role::name)),
        ),
        ("pid", Val::U(u64::from(h.pid))),
        ("phase", Val::U(u64::from(h.phase))),
        (
            "phase_name",
            Val::S(Phase::from_code(h.phase).map_or("unknown", phase_name)),
        ),
        ("recv_age_ns", Val::U(recv_ns.saturating_sub(h.sent_ns))),
        ("accepted", Val::U(u64::from(accepted))),
    ]
}

macro_rules! latency_names {
    ($p:literal) => {
        [
            concat!($p, "_count"),
            concat!($p, "_min_ns"),
            concat!($p, "_p50_ns"),
            concat!($p, "_p90_ns"),
            concat!($p, "_p99_ns"),
            concat!($p, "_p999_ns"),
            concat!($p, "_max_ns"),
            concat!($p, "_mean_ns"),
            concat!($p, "_stddev_ns"),
        ]
    };
}

/// Column names of the seven latency summaries in `stats.csv`, in [`LATENCY_LABELS`] order.
pub const LATENCY_COLUMNS: [[&str; 9]; 7] = [
    latency_names!("wake_lateness"),
    latency_names!("period"),
    latency_names!("compute"),
    latency_names!("sample_age"),
    latency_names!("sensor_to_actuation"),
    latency_names!("achieved_delay"),
    latency_names!("external_latency"),
];

macro_rules! stage_names {
    ($($i:literal),*) => {
        [$([
            concat!("stage", $i, "_name"),
            concat!("stage", $i, "_count"),
            concat!("stage", $i, "_p50_ns"),
            concat!("stage", $i, "_p99_ns"),
            concat!("stage", $i, "_max_ns"),
            concat!("stage", $i, "_mean_ns"),
        ]),*]
    };
}

/// Column names of a report's stages in `stats.csv` and `/stats`, slot by slot (the slot's
/// stage named in `stage<i>_name`, empty where the process's loop has fewer stages).
pub const STAGE_COLUMNS: [[&str; 6]; MAX_STAGES] = stage_names!(0, 1, 2, 3, 4, 5, 6, 7);

/// The seven latency summaries of a report, in [`LATENCY_COLUMNS`] order.
pub fn latencies(st: &TimingStats) -> [&LatencySummary; 7] {
    [
        &st.wake_lateness,
        &st.period,
        &st.compute,
        &st.sample_age,
        &st.sensor_to_actuation,
        &st.achieved_delay,
        &st.external_latency,
    ]
}

/// Human names of the seven latency summaries.
pub const LATENCY_LABELS: [&str; 7] = [
    "wake-up lateness",
    "period",
    "compute",
    "sample age",
    "sensor-to-actuation",
    "achieved delay",
    "external controller",
];

/// The fields of a timing report received at `recv_ns`: 24 scalars (five of them the process's
/// CPU use since the motion start, four the external controller's commands), 7 latency
/// summaries, and the stage set and its stages ([`STAGE_COLUMNS`]).
pub fn stats_fields(
    st: &TimingStats,
    recv_ns: TimeNs,
    start: Option<TimeNs>,
    accepted: bool,
) -> Vec<(&'static str, Val)> {
    let mut f = vec![
        ("recv_ns", Val::U(recv_ns)),
        ("t_s", t_since(st.sent_ns, start)),
        ("seq", Val::U(st.seq)),
        ("sent_ns", Val::U(st.sent_ns)),
        ("role", Val::U(u64::from(st.role))),
        (
            "role_name",
            Val::S(Role::from_code(st.role).map_or("unknown", Role::name)),
        ),
        ("is_final", Val::U(u64::from(st.is_final))),
        ("cycles", Val::U(st.cycles)),
        ("deadline_misses", Val::U(st.deadline_misses)),
        ("skipped_cycles", Val::U(st.skipped_cycles)),
        ("rejected_samples", Val::U(st.rejected_samples)),
        ("sequence_gaps", Val::U(st.sequence_gaps)),
        ("reordered_samples", Val::U(st.reordered_samples)),
        ("stale_cycles", Val::U(st.stale_cycles)),
        ("accepted", Val::U(u64::from(accepted))),
        ("cpu_user_ns", Val::U(st.cpu_user_ns)),
        ("cpu_system_ns", Val::U(st.cpu_system_ns)),
        ("cpu_wall_ns", Val::U(st.cpu_wall_ns)),
        ("voluntary_switches", Val::U(st.voluntary_switches)),
        ("involuntary_switches", Val::U(st.involuntary_switches)),
        ("external_accepted", Val::U(st.external_accepted)),
        ("external_late", Val::U(st.external_late)),
        ("external_rejected", Val::U(st.external_rejected)),
        ("external_missed", Val::U(st.external_missed)),
    ];
    for (names, l) in LATENCY_COLUMNS.iter().zip(latencies(st)) {
        let values = [
            Val::U(l.count),
            Val::U(l.min_ns),
            Val::U(l.p50_ns),
            Val::U(l.p90_ns),
            Val::U(l.p99_ns),
            Val::U(l.p999_ns),
            Val::U(l.max_ns),
            Val::F(l.mean_ns),
            Val::F(l.stddev_ns),
        ];
        f.extend(names.iter().copied().zip(values));
    }
    let set = StageSet::from_code(st.stage_set);
    f.push(("stage_set", Val::U(u64::from(st.stage_set))));
    f.push(("stage_process", Val::S(set.map_or("", StageSet::process))));
    let names = set.map_or(&[][..], StageSet::names);
    for (i, (columns, l)) in STAGE_COLUMNS.iter().zip(&st.stages).enumerate() {
        let values = [
            Val::S(names.get(i).copied().unwrap_or("")),
            Val::U(l.count),
            Val::U(l.p50_ns),
            Val::U(l.p99_ns),
            Val::U(l.max_ns),
            Val::F(l.mean_ns),
        ];
        f.extend(columns.iter().copied().zip(values));
    }
    f
}

/// Writes `fields` as one flat JSON object into `buf` (cleared first), in their order; a
/// non-finite number becomes `null`.
pub fn json_object(buf: &mut Vec<u8>, fields: &[(&'static str, Val)]) {
    buf.clear();
    // Writing numbers and strings into a Vec cannot fail.
    let _ = serde_json::to_writer(buf, &FieldObject(fields));
}

/// A field list serialized as one JSON object.
struct FieldObject<'a>(&'a [(&'static str, Val)]);

impl Serialize for FieldObject<'_> {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let mut map = serializer.serialize_map(Some(self.0.len()))?;
        for (name, value) in self.0 {
            map.serialize_entry(name, value)?;
        }
        map.end()
    }
}

impl Serialize for Val {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        match *self {
            Val::U(u) => serializer.serialize_u64(u),
            Val::F(f) if f.is_finite() => serializer.serialize_f64(f),
            Val::F(_) => serializer.serialize_none(),
            Val::S(s) => serializer.serialize_str(s),
        }
    }
}

/// The recorded streams.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stream {
    /// `/state`, `state.csv`.
    State,
    /// `/torque`, `torque.csv`.
    Torque,
    /// `/stats`, `stats.csv`.
    Stats,
    /// `/events`, `events.csv`.
    Events,
    /// `/heartbeat` (MCAP only).
    Heartbeat,
    /// `/params`: live parameter changes (MCAP only: their values are text).
    Params,
}

/// One stream's files: its CSV (if any) and MCAP channel.
struct Channel {
    csv: Option<CsvWriter>,
    id: ChannelId,
    row: Vec<f64>,
    json: Vec<u8>,
    info: ChannelInfo,
}

/// A recorded channel as the MCAP file declares it: what a live viewer is to be told too.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ChannelInfo {
    /// The stream.
    pub stream: Stream,
    /// Topic, e.g. `/state`.
    pub topic: String,
    /// Schema name, e.g. `twip.StateSample`.
    pub schema_name: String,
    /// The JSON Schema of the messages.
    pub schema: String,
}

/// Receives every recorded message as it is written: the stream, its log time (the receive
/// time, ns) and its JSON (the MCAP message's bytes).
pub type LiveSink = Box<dyn FnMut(Stream, TimeNs, &[u8]) + Send>;

impl Channel {
    fn open(
        mcap: &mut McapRecorder,
        stream: Stream,
        csv_path: Option<PathBuf>,
        topic: &str,
        schema_name: &str,
        example: &[(&'static str, Val)],
    ) -> Result<Self, RecorderError> {
        let typed: Vec<(&str, JsonType)> = example.iter().map(|(n, v)| (*n, v.json_type())).collect();
        let schema = json_schema_for(schema_name, &typed);
        let id = mcap.add_json_channel(topic, schema_name, &schema)?;
        let csv = match csv_path {
            Some(path) => {
                let columns: Vec<&str> = example
                    .iter()
                    .filter(|(_, v)| v.csv().is_some())
                    .map(|(n, _)| *n)
                    .collect();
                Some(CsvWriter::create(&path, &columns)?)
            }
            None => None,
        };
        Ok(Self {
            csv,
            id,
            row: Vec::with_capacity(example.len()),
            json: Vec::with_capacity(512),
            info: ChannelInfo {
                stream,
                topic: topic.to_owned(),
                schema_name: schema_name.to_owned(),
                schema,
            },
        })
    }
}

/// The run's recording files: four CSVs and `run.mcap`.
pub struct Recorder {
    mcap: McapRecorder,
    state: Channel,
    torque: Channel,
    stats: Channel,
    events: Channel,
    heartbeat: Channel,
    params: Channel,
    live: Option<LiveSink>,
}

impl Recorder {
    /// Every channel, in stream order (as `run.mcap` declares them).
    pub fn channels(&self) -> Vec<ChannelInfo> {
        [
            &self.state,
            &self.torque,
            &self.stats,
            &self.events,
            &self.heartbeat,
            &self.params,
        ]
        .iter()
        .map(|c| c.info.clone())
        .collect()
    }

    /// Hands every message written from now on to `sink` as well (a live viewer).
    pub fn set_live(&mut self, sink: LiveSink) {
        self.live = Some(sink);
    }

    /// Creates the four CSV files and `run.mcap` in `dir`, with every channel and schema.
    pub fn create(dir: &Path) -> Result<Self, RecorderError> {
        let mut mcap = McapRecorder::create(&dir.join("run.mcap"))?;
        let state = Channel::open(
            &mut mcap,
            Stream::State,
            Some(dir.join("state.csv")),
            "/state",
            "twip.StateSample",
            &state_fields(&StateSample::default(), 0, true),
        )?;
        let torque = Channel::open(
            &mut mcap,
            Stream::Torque,
            Some(dir.join("torque.csv")),
            "/torque",
            "twip.TorqueSample",
            &torque_fields(&TorqueSample::default(), 0, None, true),
        )?;
        let stats = Channel::open(
            &mut mcap,
            Stream::Stats,
            Some(dir.join("stats.csv")),
            "/stats",
            "twip.TimingStats",
            &stats_fields(&TimingStats::default(), 0, None, true),
        )?;
        let events = Channel::open(
            &mut mcap,
            Stream::Events,
            Some(dir.join("events.csv")),
            "/events",
            "twip.RigEvent",
            &event_fields(&RigEvent::default(), 0, None, true),
        )?;
        let heartbeat = Channel::open(
            &mut mcap,
            Stream::Heartbeat,
            None,
            "/heartbeat",
            "twip.Heartbeat",
            &heartbeat_fields(&Heartbeat::default(), 0, true),
        )?;
        let params = Channel::open(
            &mut mcap,
            Stream::Params,
            None,
            "/params",
            "twip.ParamChange",
            &param_schema_fields(),
        )?;
        Ok(Self {
            mcap,
            state,
            torque,
            stats,
            events,
            heartbeat,
            params,
            live: None,
        })
    }

    fn channel(&mut self, stream: Stream) -> (&mut McapRecorder, &mut Channel, Option<&mut LiveSink>) {
        let ch = match stream {
            Stream::State => &mut self.state,
            Stream::Torque => &mut self.torque,
            Stream::Stats => &mut self.stats,
            Stream::Events => &mut self.events,
            Stream::Heartbeat => &mut self.heartbeat,
            Stream::Params => &mut self.params,
        };
        (&mut self.mcap, ch, self.live.as_mut())
    }

    /// Records one sample: a CSV row and an MCAP message (log time = receive time).
    pub fn write(
        &mut self,
        stream: Stream,
        seq: u64,
        recv_ns: TimeNs,
        publish_ns: TimeNs,
        fields: &[(&'static str, Val)],
    ) -> Result<(), RecorderError> {
        let (mcap, ch, live) = self.channel(stream);
        if let Some(csv) = ch.csv.as_mut() {
            ch.row.clear();
            ch.row.extend(fields.iter().filter_map(|(_, v)| v.csv()));
            csv.write_row(&ch.row)?;
        }
        json_object(&mut ch.json, fields);
        if let Some(live) = live {
            live(stream, recv_ns, &ch.json);
        }
        // MCAP sequence numbers are 32-bit: the low half of the sample's.
        mcap.write_json(ch.id, seq as u32, recv_ns, publish_ns, &ch.json)?;
        Ok(())
    }

    /// Writes a metadata record into `run.mcap` (see [`McapRecorder::write_metadata`]).
    pub fn write_metadata(
        &mut self,
        name: &str,
        entries: &std::collections::BTreeMap<String, String>,
    ) -> Result<(), RecorderError> {
        Ok(self.mcap.write_metadata(name, entries)?)
    }

    /// Records one live parameter change (MCAP `/params`, log time = receive time).
    pub fn write_param_change(
        &mut self,
        c: &ParamChange,
        recv_ns: TimeNs,
        start: Option<TimeNs>,
    ) -> Result<(), RecorderError> {
        let json = param_json(c, recv_ns, start);
        if let Some(live) = self.live.as_mut() {
            live(Stream::Params, recv_ns, &json);
        }
        self.mcap
            .write_json(self.params.id, c.seq as u32, recv_ns, c.effective_ns, &json)?;
        Ok(())
    }

    /// Flushes every file (a crash then loses only what came after).
    pub fn flush(&mut self) -> Result<(), RecorderError> {
        for ch in [&mut self.state, &mut self.torque, &mut self.stats, &mut self.events] {
            if let Some(csv) = ch.csv.as_mut() {
                csv.flush()?;
            }
        }
        self.mcap.flush()?;
        Ok(())
    }

    /// Closes every file (all are attempted); returns their paths, or the first failure.
    pub fn finish(self) -> Result<Vec<PathBuf>, RecorderError> {
        let mut paths = Vec::new();
        let mut first_error: Option<RecorderError> = None;
        for ch in [
            self.state,
            self.torque,
            self.events,
            self.stats,
            self.heartbeat,
            self.params,
        ] {
            if let Some(csv) = ch.csv {
                match csv.finish() {
                    Ok(p) => paths.push(p),
                    Err(e) => {
                        first_error.get_or_insert(e.into());
                    }
                }
            }
        }
        match self.mcap.finish() {
            Ok(p) => paths.push(p),
            Err(e) => {
                first_error.get_or_insert(e.into());
            }
        }
        match first_error {
            Some(e) => Err(e),
            None => Ok(paths),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixtures::{MS, START, state, stats, torque};

    #[test]
    fn csv_columns_and_json_match_the_schemas() {
        let checks: Vec<Vec<(&'static str, Val)>> = vec![
            state_fields(
                &state(3, MS, [0.1, f64::NAN, 0.3, 0.4], 1.0, STATE_FELL),
                START + 2 * MS,
                false,
            )
            .to_vec(),
            torque_fields(&torque(1, 1, MS, 2.0), START + 2 * MS, Some(START), true).to_vec(),
            stats_fields(&stats(Role::Controller, 1, true), START, None, true),
            event_fields(&RigEvent::default(), START, Some(START), false).to_vec(),
            heartbeat_fields(&Heartbeat::default(), START, false).to_vec(),
        ];
        for fields in &checks {
            let names: Vec<&str> = fields.iter().map(|(n, _)| *n).collect();
            let mut unique = names.clone();
            unique.sort_unstable();
            unique.dedup();
            assert_eq!(unique.len(), names.len(), "duplicate names in {names:?}");
            assert!(
                names
                    .iter()
                    .all(|n| n.chars().all(|c| c.is_ascii_alphanumeric() || c == '_'))
            );
            let mut buf = Vec::new();
            json_object(&mut buf, fields);
            let v: serde_json::Value = match serde_json::from_slice(&buf) {
                Ok(v) => v,
                Err(e) => panic!("{e}: {}", String::from_utf8_lossy(&buf)),
            };
            let object = v.as_object().map(|o| o.len());
            assert_eq!(object, Some(names.len()));
            for (name, val) in fields {
                match *val {
                    Val::U(u) => assert_eq!(v[*name].as_u64(), Some(u), "{name}"),
                    Val::F(f) if f.is_finite() => assert_eq!(v[*name].as_f64(), Some(f), "{name}"),
                    Val::F(_) => assert!(v[*name].is_null(), "{name}"),
                    Val::S(s) => assert_eq!(v[*name].as_str(), Some(s), "{name}"),
                }
            }
        }
        // 24 scalars and 7 latency summaries of 9 values, one of them (role_name) not in the CSV;
        // the stage set, its process (not in the CSV) and 8 stage slots of a name (not in the
        // CSV) and 5 values.
        assert_eq!(checks[2].len(), 24 + 63 + 2 + 8 * 6);
        assert_eq!(
            checks[2].iter().filter(|(_, v)| v.csv().is_some()).count(),
            23 + 63 + 1 + 8 * 5
        );
        assert!(checks[2].contains(&("cpu_wall_ns", Val::U(2000 * MS))));
        let s = &checks[0];
        assert!(s.contains(&("recv_age_ns", Val::U(MS))));
        assert!(s.contains(&("fell", Val::U(1))));
        assert!(s.contains(&("t_s", Val::F(0.001))));
    }

    #[test]
    fn recordings_read_back_and_the_mcap_file_is_finished() {
        let dir = match tempfile::tempdir() {
            Ok(d) => d,
            Err(e) => panic!("{e}"),
        };
        let mut r = match Recorder::create(dir.path()) {
            Ok(r) => r,
            Err(e) => panic!("{e:#}"),
        };
        let mut writes = || -> Result<(), RecorderError> {
            for k in 0..20 {
                let s = state(k, k * MS, [0.001 * k as f64, 0.0, 0.0, 0.0], 1.0, 0);
                r.write(
                    Stream::State,
                    k,
                    s.sampled_ns + 100,
                    s.sent_ns,
                    &state_fields(&s, s.sampled_ns + 100, true),
                )?;
            }
            let st = crate::fixtures::stats_with_stages(Role::Plant, 0, true);
            r.write(
                Stream::Stats,
                0,
                START,
                st.sent_ns,
                &stats_fields(&st, START, Some(START), true),
            )?;
            r.flush()?;
            Ok(())
        };
        if let Err(e) = writes() {
            panic!("{e:#}");
        }
        let files = match r.finish() {
            Ok(f) => f,
            Err(e) => panic!("{e:#}"),
        };
        assert_eq!(files.len(), 5);
        let (columns, rows) = match crate::read_csv(&dir.path().join("state.csv")) {
            Ok(x) => x,
            Err(e) => panic!("{e}"),
        };
        assert_eq!(columns[0], "recv_ns");
        assert_eq!(rows.len(), 20);
        let phi = columns.iter().position(|c| c == "phi_rad").unwrap_or(usize::MAX);
        assert_eq!(rows[7][phi], 0.007);
        let (stats_columns, stats_rows) = match crate::read_csv(&dir.path().join("stats.csv")) {
            Ok(x) => x,
            Err(e) => panic!("{e}"),
        };
        assert_eq!(stats_rows.len(), 1);
        let p99 = stats_columns
            .iter()
            .position(|c| c == "sensor_to_actuation_p99_ns")
            .unwrap_or(usize::MAX);
        assert_eq!(stats_rows[0][p99], 10_050_000.0);
        // The stages: the fixture's stage 1 (integrate) at 20 µs p50, every cycle counted.
        let column = |name: &str| stats_columns.iter().position(|c| c == name).unwrap_or(usize::MAX);
        assert_eq!(stats_rows[0][column("stage1_p50_ns")], 20_000.0);
        assert_eq!(stats_rows[0][column("stage5_count")], 1_000.0);
        let bytes = std::fs::read(dir.path().join("run.mcap")).unwrap_or_default();
        // A finished MCAP file ends with the magic bytes after its footer.
        assert!(bytes.ends_with(b"\x89MCAP0\r\n"), "{} bytes", bytes.len());
    }
}
