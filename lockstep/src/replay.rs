//! Replay: a recorded run's state samples fed through the controller step again, and the
//! commands it computes compared with the recorded ones ([`replay`]); and the counterfactual,
//! the lockstep simulation of the run's scenario with changes beside the recording
//! ([`resimulate`]).
//!
//! Replay is open loop: it feeds the *recorded* states, so with another controller the
//! difference it shows is what that controller would have commanded from the same states, not
//! what would have happened; [`resimulate`] answers that.

use crate::sim::{self, SimRow};
use serde::Serialize;
use std::collections::HashMap;
use twip_config::hardware::PlantBackend;
use twip_config::{LawName, Scenario};
use twip_controller::{Design, DesignError, Measurement};
use twip_monitor::playback::{Playback, RecordedState};
use twip_shared_types::{TimeNs, ns_to_seconds};

/// Replay cannot run.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The law's commands came from another process.
    #[error(
        "controller.law = \"external\": its commands came from the user's process, which replay does not run; \
         replay a built-in law against them with --set controller.law=paper (or lqr, pid)"
    )]
    ExternalLaw,
    /// Nothing after the motion start.
    #[error("{0}")]
    Empty(String),
    /// The design does not solve.
    #[error("the controller's design: {0}")]
    Design(#[from] DesignError),
}

/// One replayed command beside the recorded one.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ReplayRow {
    /// The command's sequence number.
    pub seq: u64,
    /// Its stamp since the motion start, s.
    pub t_s: f64,
    /// The recorded command, N·m.
    pub recorded_nm: f64,
    /// The command replay computed, N·m.
    pub replayed_nm: f64,
}

/// The first command that differs.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Divergence {
    /// The command's sequence number.
    pub seq: u64,
    /// Its stamp since the motion start, s.
    pub t_s: f64,
    /// The state sample it was computed from.
    pub state_seq: u64,
    /// Recorded, N·m.
    pub recorded_nm: f64,
    /// Replayed, N·m.
    pub replayed_nm: f64,
}

/// What a replay found.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Replay {
    /// Commands compared.
    pub compared: u64,
    /// Every compared command.
    #[serde(skip)]
    pub rows: Vec<ReplayRow>,
    /// The first that differs (bit for bit; NaN equals NaN); `None`: all match exactly.
    pub first_divergence: Option<Divergence>,
    /// RMS of replayed − recorded over the compared commands, N·m.
    pub rms_diff_nm: f64,
    /// The largest |replayed − recorded|, N·m.
    pub max_abs_diff_nm: f64,
    /// Its instant since the motion start, s.
    pub t_max_diff_s: f64,
    /// What made the replay less than exact (gaps in the recording, a measured delay).
    pub notes: Vec<String>,
}

impl Replay {
    /// Every compared command matched the recording exactly.
    pub fn exact(&self) -> bool {
        self.first_divergence.is_none()
    }
}

/// The motion's start as the recorded states name it.
pub fn motion_start_ns(playback: &Playback) -> Option<TimeNs> {
    playback.states.iter().map(|s| s.motion_start_ns).find(|&t| t != 0)
}

/// Feeds each recorded command's state sample, at the command's own stamp, through the controller
/// `scenario` builds (eq. 20, [`twip_controller::Controller::step`]), in recorded order, as the
/// controller process did (the acting reports first, for a measured delay), and compares.
pub fn replay(scenario: &Scenario, playback: &Playback) -> Result<Replay, ReplayError> {
    if scenario.law_name == LawName::External {
        return Err(ReplayError::ExternalLaw);
    }
    let start = motion_start_ns(playback).ok_or_else(|| {
        ReplayError::Empty(format!(
            "{}: no state sample after the motion started: nothing to replay",
            playback.path.display()
        ))
    })?;
    if playback.commands.is_empty() {
        return Err(ReplayError::Empty(format!(
            "{}: no torque command recorded",
            playback.path.display()
        )));
    }
    let states: HashMap<u64, &RecordedState> = playback.states.iter().map(|s| (s.seq, s)).collect();
    let mut controller = scenario.controller(Design::new(scenario.design)?, start);
    let mut notes = Vec::new();
    if scenario.measured_delay.is_some() {
        notes.push(
            "controller.delay = \"measured\": the rig installs a re-solved design when its worker finishes, replay \
             at the next step; commands may differ from the first re-design on"
                .to_owned(),
        );
    }
    let (mut missing_states, mut seq_gaps) = (0_u64, 0_u64);
    let mut last_seq: Option<u64> = None;
    let mut rows = Vec::with_capacity(playback.commands.len());
    let mut first_divergence = None;
    for c in &playback.commands {
        if last_seq.is_some_and(|l| c.seq != l + 1) {
            seq_gaps += 1;
        }
        last_seq = Some(c.seq);
        let Some(sample) = states.get(&c.state_seq) else {
            missing_states += 1;
            continue;
        };
        if sample.acting_issued_ns != 0 {
            controller.observe_acting(sample.acting_issued_ns, sample.acting_since_ns);
        }
        sim::redesign_in_lockstep(&mut controller, &scenario.design);
        let out = controller.step(
            &Measurement {
                sampled_ns: sample.sampled_ns,
                state: sample.state(),
            },
            c.issued_ns,
        );
        let since_start = c.issued_ns.saturating_sub(start);
        let (_, nan_torque) = twip_config::faults::controller_faults(&scenario.faults, since_start);
        let replayed = if nan_torque { f64::NAN } else { out.torque_nm };
        let row = ReplayRow {
            seq: c.seq,
            t_s: signed_seconds(c.issued_ns, start),
            recorded_nm: c.torque_nm,
            replayed_nm: replayed,
        };
        let same = replayed.to_bits() == c.torque_nm.to_bits() || (replayed.is_nan() && c.torque_nm.is_nan());
        if !same && first_divergence.is_none() {
            first_divergence = Some(Divergence {
                seq: c.seq,
                t_s: row.t_s,
                state_seq: c.state_seq,
                recorded_nm: c.torque_nm,
                replayed_nm: replayed,
            });
        }
        rows.push(row);
    }
    if missing_states > 0 {
        notes.push(format!(
            "{missing_states} commands name a state sample the recording lacks: not replayed (the controller's \
             history differs from there on)"
        ));
    }
    if seq_gaps > 0 {
        notes.push(format!(
            "the recorded commands have {seq_gaps} gaps in their sequence (the monitor missed some): the \
             controller's history differs from the first gap on"
        ));
    }
    if rows.is_empty() {
        return Err(ReplayError::Empty(format!(
            "{}: no recorded command's state sample is in the recording",
            playback.path.display()
        )));
    }
    let (rms_diff_nm, max_abs_diff_nm, t_max_diff_s) = diff_stats(&rows);
    Ok(Replay {
        compared: rows.len() as u64,
        rows,
        first_divergence,
        rms_diff_nm,
        max_abs_diff_nm,
        t_max_diff_s,
        notes,
    })
}

/// RMS and max of the finite differences, and the max's instant.
fn diff_stats(rows: &[ReplayRow]) -> (f64, f64, f64) {
    let (mut sum, mut n, mut max, mut t_max) = (0.0, 0_u64, 0.0_f64, 0.0);
    for r in rows {
        let d = r.replayed_nm - r.recorded_nm;
        if d.is_finite() {
            sum += d * d;
            n += 1;
            if d.abs() > max {
                (max, t_max) = (d.abs(), r.t_s);
            }
        }
    }
    ((sum / n.max(1) as f64).sqrt(), max, t_max)
}

/// `t − origin` in seconds, negative before it.
fn signed_seconds(t: TimeNs, origin: TimeNs) -> f64 {
    if t >= origin {
        ns_to_seconds(t - origin)
    } else {
        -ns_to_seconds(origin - t)
    }
}

/// The recording on the simulation's instants: each row's state linearly interpolated between
/// the two recorded samples around it (`None` outside the recording).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Resimulation {
    /// The lockstep run of the changed scenario.
    #[serde(skip)]
    pub rows: Vec<SimRow>,
    /// The recording at the same instants (t_s, X).
    #[serde(skip)]
    pub recorded: Vec<(f64, [f64; 4])>,
    /// RMS of simulated − recorded for φ, φ̇, x, ẋ over the common span.
    pub rms_diff: [f64; 4],
    /// The largest |simulated − recorded| of φ, φ̇, x, ẋ.
    pub max_abs_diff: [f64; 4],
    /// The simulation's summary.
    pub summary: sim::SimSummary,
    /// The span compared, s.
    pub compared_s: f64,
}

/// Runs the lockstep simulation of `scenario` (the run's configuration with the changes, e.g.
/// another τ or controller, and the plant identified or given) from the run's initial state (the
/// configured one for the simulated plant, the first recorded one for hardware) and compares it
/// with the recorded states. The disturbances are the configuration's: ω(t), bias, push, faults.
pub fn resimulate(scenario: &Scenario, playback: &Playback) -> Result<Resimulation, ReplayError> {
    let start = motion_start_ns(playback).ok_or_else(|| {
        ReplayError::Empty(format!(
            "{}: no state sample after the motion started",
            playback.path.display()
        ))
    })?;
    let mut from_recording = scenario.clone();
    let moving: Vec<&RecordedState> = playback.states.iter().filter(|s| s.sampled_ns >= start).collect();
    // The simulated plant starts exactly at its configured state; a robot wherever it stood,
    // which its first sample of the motion tells (an estimate).
    if scenario.hardware.backend == PlantBackend::Hardware
        && let Some(first) = moving.first()
    {
        from_recording.plant.initial_state = first.state();
    }
    let run = sim::run(&from_recording)?;
    let mut recorded = Vec::new();
    let (mut sum, mut max, mut n) = ([0.0_f64; 4], [0.0_f64; 4], 0_u64);
    let mut j = 0;
    for row in &run.rows {
        let t_ns = start + (row.t_s * 1e9).round() as TimeNs;
        while j + 1 < moving.len() && moving[j + 1].sampled_ns <= t_ns {
            j += 1;
        }
        let Some(x) = interpolate(&moving, j, t_ns) else {
            continue;
        };
        for i in 0..4 {
            let d = row.state[i] - x[i];
            if d.is_finite() {
                sum[i] += d * d;
                max[i] = max[i].max(d.abs());
            }
        }
        n += 1;
        recorded.push((row.t_s, x));
    }
    if n == 0 {
        return Err(ReplayError::Empty(format!(
            "{}: the recording and the simulation share no instant",
            playback.path.display()
        )));
    }
    let compared_s = recorded.last().map_or(0.0, |r| r.0) - recorded.first().map_or(0.0, |r| r.0);
    Ok(Resimulation {
        summary: run.summary.clone(),
        rows: run.rows,
        recorded,
        rms_diff: sum.map(|s| (s / n as f64).sqrt()),
        max_abs_diff: max,
        compared_s,
    })
}

/// The recorded state at `t_ns` between samples `j` and `j + 1`.
fn interpolate(states: &[&RecordedState], j: usize, t_ns: TimeNs) -> Option<[f64; 4]> {
    let a = states.get(j)?;
    if t_ns < a.sampled_ns {
        return None;
    }
    if t_ns == a.sampled_ns {
        return Some(a.state());
    }
    let b = states.get(j + 1)?;
    let w = (t_ns - a.sampled_ns) as f64 / (b.sampled_ns - a.sampled_ns).max(1) as f64;
    let (xa, xb) = (a.state(), b.state());
    Some(std::array::from_fn(|i| xa[i] + w * (xb[i] - xa[i])))
}
