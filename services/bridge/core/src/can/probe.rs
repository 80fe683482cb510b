//! What `twip-rig hw probe --can` shows: the nodes heard on a bus, with a protocol guess, their
//! state and their errors by name. Pure: the shell listens and pushes frames into [`Heard`].
//!
//! ODrive axes announce themselves (a heartbeat, command 0x01, every 100 ms by default). MIT
//! motors speak only when spoken to: [`mit_wake_frames`] gives frames that make them reply
//! without moving (exit motor mode, which is also their safe state). moteus controllers too:
//! [`moteus_query_frames`] asks them for mode, fault, voltage and the rest without writing a
//! register (no mode change, so never an arm).

use super::mit::{EXIT_MOTOR_MODE, MitRanges, MitReply, MitReplyExtra, cubemars_error_name};
use super::moteus::{self, Status, Writer};
use super::odrive::{
    self, AXIS_ERRORS_05, FlagNames, Heartbeat, ODRIVE_ERRORS_06, OdriveGeneration, PROCEDURE_RESULTS_06,
    axis_state_name,
};
use super::{CanFrame, Frame};
use std::collections::BTreeMap;
use std::fmt;
use twip_shared_types::TimeNs;

/// The protocol a node seems to speak.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Protocol {
    /// ODrive CANSimple (heartbeats on `node << 5 | 0x01`).
    OdriveCanSimple,
    /// MIT mode (replies to the master id carrying the motor id in byte 0).
    Mit,
    /// moteus (CAN-FD replies from `id << 8` to the host).
    Moteus,
    /// Frames on an identifier neither protocol explains.
    Unknown,
}

#[derive(Clone, Copy, Debug, Default)]
struct Seen {
    frames: u64,
    first_ns: TimeNs,
    last_ns: TimeNs,
    heartbeats: u64,
    first_heartbeat_ns: TimeNs,
    last_heartbeat_ns: TimeNs,
    heartbeat: Option<[u8; 8]>,
    encoder: Option<(f32, f32)>,
    encoder_frames: u64,
    mit_reply: Option<([u8; 8], usize)>,
    moteus: Option<Status>,
}

/// Frames heard on a bus, grouped by node.
#[derive(Clone, Debug, Default)]
pub struct Heard {
    generation: Option<OdriveGeneration>,
    mit_ranges: Option<MitRanges>,
    nodes: BTreeMap<(Protocol, u16), Seen>,
    frames: u64,
}

/// One node heard.
#[derive(Clone, Debug, PartialEq)]
pub struct NodeSummary {
    /// The protocol guess.
    pub protocol: Protocol,
    /// ODrive node id, MIT motor id, or the raw identifier (unknown).
    pub node: u16,
    /// Frames heard from it.
    pub frames: u64,
    /// Heartbeats per second (ODrive), if two or more were heard.
    pub heartbeat_hz: Option<f64>,
    /// Encoder estimates per second (ODrive), if two or more were heard.
    pub encoder_hz: Option<f64>,
    /// The state, in words.
    pub state: String,
    /// The errors, by name ("NONE" when none).
    pub errors: String,
}

impl fmt::Display for NodeSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.protocol {
            Protocol::OdriveCanSimple => write!(f, "ODrive node {}", self.node)?,
            Protocol::Mit => write!(f, "MIT motor id {}", self.node)?,
            Protocol::Moteus => write!(f, "moteus id {}", self.node)?,
            Protocol::Unknown => write!(f, "unknown id 0x{:03X}", self.node)?,
        }
        write!(f, ": {} frames", self.frames)?;
        if let Some(hz) = self.heartbeat_hz {
            write!(f, ", heartbeat {hz:.1} Hz")?;
        }
        if let Some(hz) = self.encoder_hz {
            write!(f, ", encoder estimates {hz:.0} Hz")?;
        }
        if !self.state.is_empty() {
            write!(f, ", {}", self.state)?;
        }
        if !self.errors.is_empty() {
            write!(f, ", errors {}", self.errors)?;
        }
        Ok(())
    }
}

/// Frames that make MIT motors `ids` reply without moving: exit motor mode.
pub fn mit_wake_frames(ids: impl IntoIterator<Item = u8>) -> Vec<CanFrame> {
    ids.into_iter()
        .filter_map(|id| CanFrame::standard(u16::from(id), &EXIT_MOTOR_MODE))
        .collect()
}

/// Frames that ask moteus controllers `ids` (from host id 0) for their mode, position, velocity,
/// torque, voltage, temperature and fault, writing nothing.
pub fn moteus_query_frames(ids: impl IntoIterator<Item = u8>) -> Vec<CanFrame> {
    let mut w = Writer::new();
    let query = moteus::query(&mut w).map(|w| *w);
    ids.into_iter()
        .filter_map(|id| query?.frame(moteus::frame_id(0, id, true)))
        .collect()
}

/// A moteus reply's state and errors, in words.
fn moteus_state(s: &Status) -> (String, String) {
    let mut state = match s.mode_u8() {
        Some(m) => format!("mode {m} ({})", moteus::mode_name(m)),
        None => "mode ?".into(),
    };
    if let Some(v) = s.voltage {
        state.push_str(&format!(", {v:.1} V"));
    }
    if let Some(t) = s.temperature {
        state.push_str(&format!(", {t:.0} °C"));
    }
    if let (Some(p), Some(v)) = (s.position, s.velocity) {
        state.push_str(&format!(", at {p:.4} rev, {v:.3} Hz"));
    }
    let errors = match s.fault_u8() {
        Some(0) => "NONE".into(),
        Some(f) => format!("fault {f} ({})", moteus::fault_name(f)),
        None => String::new(),
    };
    (state, errors)
}

fn rate_hz(count: u64, first_ns: TimeNs, last_ns: TimeNs) -> Option<f64> {
    (count >= 2 && last_ns > first_ns).then(|| (count - 1) as f64 * 1e9 / (last_ns - first_ns) as f64)
}

impl Heard {
    /// Nothing heard; ODrive heartbeats decoded both ways unless a generation is given, MIT
    /// replies decoded with `mit_ranges` if given (else raw).
    pub fn new(generation: Option<OdriveGeneration>, mit_ranges: Option<MitRanges>) -> Self {
        Self {
            generation,
            mit_ranges,
            ..Self::default()
        }
    }

    /// Frames heard in all.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    fn seen(&mut self, key: (Protocol, u16), now_ns: TimeNs) -> &mut Seen {
        let s = self.nodes.entry(key).or_default();
        if s.frames == 0 {
            s.first_ns = now_ns;
        }
        s.frames += 1;
        s.last_ns = now_ns;
        s
    }

    /// A frame heard at `now_ns`.
    pub fn push(&mut self, now_ns: TimeNs, frame: &CanFrame) {
        self.frames += 1;
        let data = frame.data();
        if frame.is_fd() {
            let status = Status::decode(data).ok().filter(|s| s.mode.is_some());
            match (moteus::split_id(frame.raw_id()), status) {
                (Some((source, 0, false)), Some(st)) => {
                    self.seen((Protocol::Moteus, u16::from(source)), now_ns).moteus = Some(st);
                }
                _ => {
                    self.seen((Protocol::Unknown, (frame.raw_id() & 0xFFFF) as u16), now_ns);
                }
            }
            return;
        }
        if frame.is_extended() {
            self.seen((Protocol::Unknown, 0x7FF), now_ns);
            return;
        }
        let id = frame.raw_id() as u16;
        let (node, cmd) = odrive::split_id(id);
        let odrive_known = self.nodes.contains_key(&(Protocol::OdriveCanSimple, u16::from(node)));
        if !frame.is_remote_frame() && cmd == odrive::cmd::HEARTBEAT && data.len() == 8 {
            let s = self.seen((Protocol::OdriveCanSimple, u16::from(node)), now_ns);
            if s.heartbeats == 0 {
                s.first_heartbeat_ns = now_ns;
            }
            s.heartbeats += 1;
            s.last_heartbeat_ns = now_ns;
            let mut b = [0u8; 8];
            b.copy_from_slice(data);
            s.heartbeat = Some(b);
        } else if odrive_known
            && !frame.is_remote_frame()
            && cmd == odrive::cmd::GET_ENCODER_ESTIMATES
            && data.len() == 8
        {
            let s = self.seen((Protocol::OdriveCanSimple, u16::from(node)), now_ns);
            let f = |at: usize| f32::from_le_bytes([data[at], data[at + 1], data[at + 2], data[at + 3]]);
            s.encoder = Some((f(0), f(4)));
            s.encoder_frames += 1;
        } else if odrive_known {
            self.seen((Protocol::OdriveCanSimple, u16::from(node)), now_ns);
        } else if !frame.is_remote_frame() && (6..=8).contains(&data.len()) && data[0] != 0 && u16::from(data[0]) != id
        {
            let s = self.seen((Protocol::Mit, u16::from(data[0])), now_ns);
            let mut b = [0u8; 8];
            b[..data.len()].copy_from_slice(data);
            s.mit_reply = Some((b, data.len()));
        } else {
            self.seen((Protocol::Unknown, id), now_ns);
        }
    }

    fn odrive_state(&self, hb: &[u8; 8]) -> (String, String) {
        let generations: &[OdriveGeneration] = match self.generation {
            Some(ref g) => std::slice::from_ref(g),
            None => &[OdriveGeneration::Odrive05, OdriveGeneration::Odrive06],
        };
        let mut state = String::new();
        let mut errors = String::new();
        for (i, &g) in generations.iter().enumerate() {
            let Some(h) = Heartbeat::decode(g, hb) else { continue };
            if i == 0 {
                state = format!("state {}", axis_state_name(h.axis_state));
                if let odrive::HeartbeatDetail::V06 { procedure_result, .. } = h.detail
                    && self.generation.is_some()
                {
                    let name = PROCEDURE_RESULTS_06.get(usize::from(procedure_result)).unwrap_or(&"?");
                    state.push_str(&format!(", last procedure {name}"));
                }
            }
            let table = match g {
                OdriveGeneration::Odrive05 => AXIS_ERRORS_05,
                OdriveGeneration::Odrive06 => ODRIVE_ERRORS_06,
            };
            let names = FlagNames::new(u64::from(h.axis_error), table).to_string();
            if !errors.is_empty() {
                errors.push_str(" / ");
            }
            if generations.len() > 1 && h.axis_error != 0 {
                errors.push_str(&format!("{names} (if {g})"));
            } else if i == 0 || h.axis_error != 0 {
                errors.push_str(&names);
            }
        }
        (state, errors)
    }

    /// The nodes heard, ODrive axes first, then MIT motors, moteus, then unknown identifiers.
    pub fn nodes(&self) -> Vec<NodeSummary> {
        self.nodes
            .iter()
            .map(|(&(protocol, node), s)| {
                let (state, errors) = match protocol {
                    Protocol::OdriveCanSimple => {
                        let (mut state, errors) = s.heartbeat.map(|hb| self.odrive_state(&hb)).unwrap_or_default();
                        if let Some((p, v)) = s.encoder {
                            state.push_str(&format!(", at {p:.3} turns, {v:.3} turns/s"));
                        }
                        (state, errors)
                    }
                    Protocol::Mit => match (s.mit_reply, self.mit_ranges) {
                        (Some((b, n)), Some(r)) => match MitReply::decode(&b[..n], &r) {
                            Some(reply) => {
                                let errors = match reply.extra {
                                    MitReplyExtra::TemperatureError { error, .. } => {
                                        format!("{error} ({})", cubemars_error_name(error))
                                    }
                                    _ => String::new(),
                                };
                                (
                                    format!(
                                        "at {:.3} rad, {:.2} rad/s, {:.3} N·m ({n}-byte replies)",
                                        reply.position, reply.velocity, reply.torque
                                    ),
                                    errors,
                                )
                            }
                            None => (String::new(), String::new()),
                        },
                        (Some((b, n)), None) => (
                            format!("{n}-byte replies"),
                            if n == 8 {
                                format!("{} ({})", b[7], cubemars_error_name(b[7]))
                            } else {
                                String::new()
                            },
                        ),
                        _ => (String::new(), String::new()),
                    },
                    Protocol::Moteus => s.moteus.as_ref().map(moteus_state).unwrap_or_default(),
                    Protocol::Unknown => (String::new(), String::new()),
                };
                NodeSummary {
                    protocol,
                    node,
                    frames: s.frames,
                    heartbeat_hz: rate_hz(s.heartbeats, s.first_heartbeat_ns, s.last_heartbeat_ns),
                    encoder_hz: rate_hz(s.encoder_frames, s.first_ns, s.last_ns).filter(|_| s.encoder_frames >= 2),
                    state,
                    errors,
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::mit::{EmulatedMit, EmulatedMitConfig, MitFirmware};
    use crate::can::odrive::{EmulatedOdrive, EmulatedOdriveConfig};
    use crate::can::{DriveFault, EmulatedDrive, ShaftTruth};

    #[test]
    fn lists_odrive_axes_with_state_rates_and_named_errors() {
        let g = OdriveGeneration::Odrive05;
        let mut drives = [0u8, 5].map(|n| {
            let mut c = EmulatedOdriveConfig::for_rig(g, n, 1.0, 50);
            c.heartbeat_period_ns = 100_000_000; // the firmware's defaults
            c.watchdog_timeout_ns = None;
            EmulatedOdrive::new(c)
        });
        drives[1].inject(DriveFault::MotorError);
        let mut heard = Heard::new(Some(g), None);
        for ms in 0..=1000u64 {
            for d in &mut drives {
                d.poll(ms * 1_000_000, ShaftTruth::default(), &mut |f| {
                    heard.push(ms * 1_000_000, &f)
                });
            }
        }
        let nodes = heard.nodes();
        assert_eq!(nodes.len(), 2, "{nodes:?}");
        assert_eq!((nodes[0].protocol, nodes[0].node), (Protocol::OdriveCanSimple, 0));
        // Heartbeats every 100 ms over 1 s: 11 heard, 10 Hz; encoder estimates every ms.
        assert!((nodes[0].heartbeat_hz.unwrap() - 10.0).abs() < 1e-9);
        assert!((nodes[0].encoder_hz.unwrap() - 1000.0).abs() < 1.0);
        assert_eq!(nodes[1].errors, "MOTOR_FAILED");
        assert_eq!(
            nodes[1].to_string(),
            "ODrive node 5: 1012 frames, heartbeat 10.0 Hz, encoder estimates 1000 Hz, state IDLE, at 0.000 turns, \
             0.000 turns/s, errors MOTOR_FAILED"
        );
        // Without the generation, an error word is shown both ways.
        let mut heard = Heard::new(None, None);
        drives[1].poll(2_000_000_000, ShaftTruth::default(), &mut |f| heard.push(0, &f));
        assert_eq!(
            heard.nodes()[0].errors,
            "MOTOR_FAILED (if odrive-0.5) / MISSING_INPUT (if odrive-0.6)"
        );
    }

    #[test]
    fn lists_mit_motors_woken_by_exit_frames() {
        let r = MitRanges::AK80_9;
        let mut motor = EmulatedMit::new(EmulatedMitConfig::new(MitFirmware::CubeMars, 3, r));
        let wake = mit_wake_frames([3]);
        assert_eq!(wake[0].data(), &EXIT_MOTOR_MODE);
        let mut heard = Heard::new(None, Some(r));
        motor.poll(0, ShaftTruth::default(), &mut |_| {});
        motor.on_frame(0, &wake[0]);
        motor.poll(1, ShaftTruth::default(), &mut |f| heard.push(1, &f));
        let nodes = heard.nodes();
        assert_eq!((nodes.len(), nodes[0].protocol, nodes[0].node), (1, Protocol::Mit, 3));
        assert_eq!(nodes[0].errors, "0 (no error)");
        // Zero quantized: 32767·25/65535 − 12.5, 2047·100/4095 − 50, 2047·36/4095 − 18.
        assert_eq!(
            nodes[0].to_string(),
            "MIT motor id 3: 1 frames, at -0.000 rad, -0.01 rad/s, -0.004 N·m (8-byte replies), errors 0 (no error)"
        );
        // Anything else is listed by identifier.
        heard.push(2, &CanFrame::standard(0x123, &[1, 2]).unwrap());
        assert_eq!(heard.nodes()[1].to_string(), "unknown id 0x123: 1 frames");
        assert_eq!(heard.frames(), 2);
    }

    #[test]
    fn lists_moteus_with_mode_fault_and_voltage_and_never_arms() {
        use crate::can::moteus::{EmulatedMoteus, EmulatedMoteusConfig, mode};
        let mut drives = [1u8, 2].map(|id| EmulatedMoteus::new(EmulatedMoteusConfig::new(id)));
        drives[1].inject(DriveFault::MotorError);
        let query = moteus_query_frames([1, 2, 3]);
        // "11 00 1f 01 13 0d": reads only (the client libraries' query), 6 bytes.
        assert_eq!(query[0].data()[..6], [0x11, 0x00, 0x1f, 0x01, 0x13, 0x0d]);
        assert_eq!(query[0].raw_id(), 0x8001);
        let mut heard = Heard::new(None, None);
        for f in &query {
            for d in &mut drives {
                d.on_frame(0, f);
            }
        }
        for d in &mut drives {
            d.poll(0, ShaftTruth::default(), &mut |f| heard.push(0, &f));
        }
        let nodes = heard.nodes();
        assert_eq!(nodes.len(), 2, "{nodes:?}");
        assert_eq!(
            nodes[0].to_string(),
            "moteus id 1: 1 frames, mode 0 (stopped), 24.0 V, 30 °C, at 0.0000 rev, 0.000 Hz, errors NONE"
        );
        assert_eq!(nodes[1].errors, "fault 33 (motor driver fault)");
        assert!(nodes[1].state.starts_with("mode 1 (fault)"));
        // The query changed nothing.
        assert_eq!(drives[0].mode(), mode::STOPPED);
        // An FD frame that is not a moteus reply is listed by identifier.
        heard.push(1, &CanFrame::fd_auto(0x123, &[0x40; 12], true).unwrap());
        assert_eq!(heard.nodes()[2].to_string(), "unknown id 0x123: 1 frames");
    }
}
