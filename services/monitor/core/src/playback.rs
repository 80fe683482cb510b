//! Reading a run back from its `run.mcap`: the state samples, the torque commands, the events and
//! the metadata records (the run's configuration), for replay and identification.
//!
//! The messages are the JSON objects [`crate::record`] writes (floats read back bit-exact; `null`
//! is a non-finite value). Everything is checked as it is read: a message of a recorded topic that
//! lacks a field or has one of the wrong type fails naming the file, the topic and the message; a
//! file that ends in the middle of a record (a killed run) is read up to there and says so.

use serde::Deserialize;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// The file a run folder records into.
pub const MCAP_FILE: &str = "run.mcap";

/// A recorded state sample (the `/state` topic).
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
pub struct RecordedState {
    /// Sequence number.
    pub seq: u64,
    /// When it was sampled, ns.
    pub sampled_ns: u64,
    /// The motion's t = 0, ns (0 before the start).
    pub motion_start_ns: u64,
    /// φ, rad.
    #[serde(deserialize_with = "real")]
    pub phi_rad: f64,
    /// φ̇, rad/s.
    #[serde(deserialize_with = "real")]
    pub phi_dot_rad_s: f64,
    /// x, m.
    #[serde(deserialize_with = "real")]
    pub x_m: f64,
    /// ẋ, m/s.
    #[serde(deserialize_with = "real")]
    pub x_dot_m_s: f64,
    /// The torque acting at the sample, N·m.
    #[serde(deserialize_with = "real")]
    pub applied_torque_nm: f64,
    /// The stamp of a command that started acting (0: none yet).
    pub acting_issued_ns: u64,
    /// When it started acting (0: none yet).
    pub acting_since_ns: u64,
    /// `STATE_*` flags.
    pub flags: u64,
    /// 1 when the monitor accepted it (from the plant role's holder, in order, finite).
    pub accepted: u64,
}

impl RecordedState {
    /// X = [φ, φ̇, x, ẋ].
    pub fn state(&self) -> [f64; 4] {
        [self.phi_rad, self.phi_dot_rad_s, self.x_m, self.x_dot_m_s]
    }
}

/// A recorded torque command (the `/torque` topic).
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
pub struct RecordedCommand {
    /// Sequence number.
    pub seq: u64,
    /// Its stamp, ns.
    pub issued_ns: u64,
    /// When the controller expected it to act, ns.
    pub acts_at_ns: u64,
    /// The state sample it was computed from.
    pub state_seq: u64,
    /// That sample's `sampled_ns`.
    pub state_sampled_ns: u64,
    /// The command, N·m.
    #[serde(deserialize_with = "real")]
    pub torque_nm: f64,
    /// Its optimal part u0, N·m.
    #[serde(deserialize_with = "real")]
    pub u0_nm: f64,
    /// Its switched part u1, N·m.
    #[serde(deserialize_with = "real")]
    pub u1_nm: f64,
    /// The sliding functional s.
    #[serde(deserialize_with = "real")]
    pub s: f64,
    /// The controller core's step status code.
    pub status: u64,
    /// 1 when the monitor accepted it.
    pub accepted: u64,
}

/// A recorded event (the `/events` topic).
#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct RecordedEvent {
    /// When it happened, ns.
    pub t_ns: u64,
    /// Its `EventKind` code.
    pub kind: u64,
    /// Its name.
    pub kind_name: String,
    /// Its value.
    #[serde(deserialize_with = "real")]
    pub value: f64,
    /// 1 when the monitor accepted it.
    pub accepted: u64,
}

/// A JSON number, `null` read as NaN (the recorder writes a non-finite value as `null`).
fn real<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// A run read back.
#[derive(Clone, Debug, Default)]
pub struct Playback {
    /// The file read.
    pub path: PathBuf,
    /// Its metadata records by name.
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// The accepted state samples, in recorded order.
    pub states: Vec<RecordedState>,
    /// The accepted torque commands, in recorded order.
    pub commands: Vec<RecordedCommand>,
    /// The accepted events, in recorded order.
    pub events: Vec<RecordedEvent>,
    /// Samples of the three topics the monitor had rejected (foreign, out of order), not kept.
    pub rejected: u64,
    /// Why the file ended early (a killed run: truncated, no summary), `None` when complete.
    pub damage: Option<String>,
}

/// Reading a run failed.
#[derive(Debug, thiserror::Error)]
pub enum PlaybackError {
    /// Neither the file nor a folder holding `run.mcap` exists.
    #[error("{path}: no such run (give a run folder or its {MCAP_FILE})")]
    NotFound {
        /// The path given.
        path: PathBuf,
    },
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// It is not an MCAP file, or it is damaged before its first message.
    #[error("{path} is not a readable MCAP recording: {reason}")]
    NotMcap {
        /// The file.
        path: PathBuf,
        /// What the reader said.
        reason: String,
    },
    /// A message of a recorded topic does not have the rig's fields.
    #[error("{path}: message {index} of {topic} is not a twip-rig sample: {reason}")]
    Message {
        /// The file.
        path: PathBuf,
        /// Its topic.
        topic: String,
        /// Its index within the topic, from 0.
        index: u64,
        /// The decoder's message (the field and what was wrong).
        reason: String,
    },
}

/// Which path to read for `run`: the file itself, or `run.mcap` inside a folder.
pub fn mcap_path(run: &Path) -> Result<PathBuf, PlaybackError> {
    let path = if run.is_dir() {
        run.join(MCAP_FILE)
    } else {
        run.to_owned()
    };
    if path.is_file() {
        Ok(path)
    } else {
        Err(PlaybackError::NotFound { path: run.to_owned() })
    }
}

/// Reads the run at `run` (a run folder or its `run.mcap`).
pub fn open(run: &Path) -> Result<Playback, PlaybackError> {
    let path = mcap_path(run)?;
    let bytes = std::fs::read(&path).map_err(|source| PlaybackError::Read {
        path: path.clone(),
        source,
    })?;
    read(&path, &bytes)
}

/// Reads the MCAP bytes `bytes` (named `path` in messages).
pub fn read(path: &Path, bytes: &[u8]) -> Result<Playback, PlaybackError> {
    let not_mcap = |reason: String| PlaybackError::NotMcap {
        path: path.to_owned(),
        reason,
    };
    let records = mcap::read::ChunkFlattener::new_with_options(bytes, mcap::read::Options::IgnoreEndMagic.into())
        .map_err(|e| not_mcap(e.to_string()))?;
    let mut out = Playback {
        path: path.to_owned(),
        ..Playback::default()
    };
    let mut topics: HashMap<u16, String> = HashMap::new();
    let mut counts: HashMap<String, u64> = HashMap::new();
    let mut footer = false;
    let mut messages = 0_u64;
    for record in records {
        let record = match record {
            Ok(r) => r,
            Err(e) if messages == 0 && out.metadata.is_empty() => return Err(not_mcap(e.to_string())),
            Err(e) => {
                out.damage = Some(format!(
                    "it ends in a damaged or cut-off record after {messages} messages ({e}): the run was \
                     probably killed; what precedes is read"
                ));
                break;
            }
        };
        match record {
            mcap::records::Record::Channel(c) => {
                topics.insert(c.id, c.topic);
            }
            mcap::records::Record::Metadata(m) => {
                out.metadata.insert(m.name, m.metadata);
            }
            mcap::records::Record::Message { header, data } => {
                messages += 1;
                let Some(topic) = topics.get(&header.channel_id) else {
                    continue;
                };
                let index = counts.entry(topic.clone()).or_default();
                out.take(topic, *index, &data)?;
                *index += 1;
            }
            mcap::records::Record::Footer(_) => footer = true,
            _ => {}
        }
    }
    if out.damage.is_none() && !footer {
        out.damage = Some(format!(
            "it has no summary and footer after {messages} messages: the run was probably killed (the \
             messages of its last, unwritten chunk are lost)"
        ));
    }
    Ok(out)
}

impl Playback {
    /// Decodes one message of `topic` (the `index`-th) into its list; other topics are skipped.
    fn take(&mut self, topic: &str, index: u64, data: &[u8]) -> Result<(), PlaybackError> {
        let bad = |e: serde_json::Error| PlaybackError::Message {
            path: self.path.clone(),
            topic: topic.to_owned(),
            index,
            reason: e.to_string(),
        };
        match topic {
            "/state" => {
                let s: RecordedState = serde_json::from_slice(data).map_err(bad)?;
                self.keep(s.accepted, s, |p| &mut p.states);
            }
            "/torque" => {
                let c: RecordedCommand = serde_json::from_slice(data).map_err(bad)?;
                self.keep(c.accepted, c, |p| &mut p.commands);
            }
            "/events" => {
                let e: RecordedEvent = serde_json::from_slice(data).map_err(bad)?;
                self.keep(e.accepted, e, |p| &mut p.events);
            }
            _ => {}
        }
        Ok(())
    }

    fn keep<T>(&mut self, accepted: u64, value: T, list: impl FnOnce(&mut Self) -> &mut Vec<T>) {
        if accepted == 1 {
            list(self).push(value);
        } else {
            self.rejected += 1;
        }
    }

    /// The entries of the metadata record `name`.
    pub fn metadata(&self, name: &str) -> Option<&BTreeMap<String, String>> {
        self.metadata.get(name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::record::{Recorder, Stream, state_fields, torque_fields};
    use twip_shared_types::payload::{StateSample, TorqueSample};

    fn state(k: u64) -> StateSample {
        StateSample {
            seq: k,
            sampled_ns: 1_000_000 * k + 7,
            motion_start_ns: 5,
            state: [
                0.1 / (k as f64 + 3.0),
                -1e-300,
                std::f64::consts::PI * k as f64,
                1.0 / 3.0,
            ],
            applied_torque_nm: if k == 2 { f64::NAN } else { 0.25 },
            ..StateSample::default()
        }
    }

    fn command(k: u64) -> TorqueSample {
        TorqueSample {
            seq: k,
            issued_ns: 1_000_000 * k + 9,
            state_seq: k,
            torque_nm: (k as f64).sqrt() * 1.1,
            u0_nm: 2.0 / 7.0,
            ..TorqueSample::default()
        }
    }

    /// A recording of `n` samples per stream; `metadata` first; finished or only flushed.
    fn recording(dir: &Path, n: u64, finish: bool) -> PathBuf {
        let mut r = Recorder::create(dir).unwrap();
        r.write_metadata("twip.run", &BTreeMap::from([("config_toml".into(), "[rig]\n".into())]))
            .unwrap();
        for k in 0..n {
            let accepted = k != 3;
            r.write(Stream::State, k, k, k, &state_fields(&state(k), k, accepted))
                .unwrap();
            r.write(Stream::Torque, k, k, k, &torque_fields(&command(k), k, Some(5), true))
                .unwrap();
        }
        if finish {
            r.finish().unwrap();
        } else {
            r.flush().unwrap();
            std::mem::forget(r);
        }
        dir.join(MCAP_FILE)
    }

    #[test]
    fn a_recording_reads_back_bit_exact_without_its_rejected_samples() {
        let dir = tempfile::tempdir().unwrap();
        recording(dir.path(), 6, true);
        let p = open(dir.path()).unwrap();
        assert!(p.damage.is_none(), "{:?}", p.damage);
        assert_eq!(p.metadata("twip.run").unwrap()["config_toml"], "[rig]\n");
        assert_eq!(p.states.len(), 5);
        assert_eq!(p.rejected, 1);
        assert!(p.states.iter().all(|s| s.seq != 3));
        for s in &p.states {
            let sent = state(s.seq);
            assert_eq!(s.state().map(f64::to_bits), sent.state.map(f64::to_bits));
            assert_eq!(s.sampled_ns, sent.sampled_ns);
        }
        assert!(p.states[2].applied_torque_nm.is_nan());
        for c in &p.commands {
            assert_eq!(c.torque_nm.to_bits(), command(c.seq).torque_nm.to_bits());
            assert_eq!(c.issued_ns, command(c.seq).issued_ns);
        }
    }

    #[test]
    fn a_killed_run_is_read_up_to_its_damage_and_says_so() {
        let dir = tempfile::tempdir().unwrap();
        let path = recording(dir.path(), 40, false);
        let p = open(&path).unwrap();
        assert!(p.damage.as_deref().unwrap().contains("no summary"), "{:?}", p.damage);
        assert_eq!(p.commands.len(), 40);
        // Cut in the middle of the last chunk: the metadata and what came before survive.
        let bytes = std::fs::read(&path).unwrap();
        let cut = &bytes[..bytes.len() - 100];
        let p = read(&path, cut).unwrap();
        assert!(
            p.damage.as_deref().unwrap().contains("damaged or cut-off"),
            "{:?}",
            p.damage
        );
        assert!(p.metadata("twip.run").is_some());
    }

    #[test]
    fn errors_name_the_file_and_what_is_wrong() {
        let dir = tempfile::tempdir().unwrap();
        let missing = open(&dir.path().join("nothing")).unwrap_err().to_string();
        assert!(missing.contains("no such run"), "{missing}");
        let junk = dir.path().join("junk.mcap");
        std::fs::write(&junk, b"not an mcap file at all").unwrap();
        let e = open(&junk).unwrap_err().to_string();
        assert!(e.contains("junk.mcap") && e.contains("not a readable MCAP"), "{e}");
        // A well-formed MCAP whose /torque messages lack the rig's fields.
        let path = dir.path().join("alien.mcap");
        let mut rec = crate::McapRecorder::create(&path).unwrap();
        let ch = rec.add_json_channel("/torque", "x", r#"{"type":"object"}"#).unwrap();
        rec.write_json(ch, 0, 1, 1, br#"{"seq":0,"torque_nm":"lots"}"#).unwrap();
        rec.finish().unwrap();
        let e = open(&path).unwrap_err().to_string();
        assert!(e.contains("alien.mcap") && e.contains("message 0 of /torque"), "{e}");
    }
}
