//! The scenario's fault schedule (`[[faults]]` in launch.toml): reproducible faults that test
//! the rig's safety behaviour.
//!
//! Pure: each service asks the schedule what is active at its time since the motion started
//! and applies it where the fault lives: the plant to the state samples it publishes (dropped,
//! frozen, biased, noisy, non-finite) and to the commands it receives (dropped, delayed), the
//! controller to its own loop (a stall, non-finite torque), the launcher to a process (a
//! signal). Noise is a seeded generator, so a scenario repeats exactly.

use serde::Serialize;
use twip_plant::SplitMix64;
use twip_shared_types::TimeNs;
use twip_shared_types::payload::{EventKind, Role};

/// One fault: what, from when, for how long (times since the motion started).
#[derive(Clone, Debug, PartialEq)]
pub struct Fault {
    /// Start, ns since the motion started.
    pub at_ns: TimeNs,
    /// Duration, ns (0 for a one-shot fault such as a kill).
    pub for_ns: TimeNs,
    /// What happens.
    pub kind: FaultKind,
}

/// The kinds of fault.
#[derive(Clone, Debug, PartialEq)]
pub enum FaultKind {
    /// The plant publishes no state samples.
    DropState,
    /// The plant ignores the torque commands it receives (lost in transit).
    DropCommands,
    /// Commands act this much later than τ (in the order issued).
    LatencySpike {
        /// Extra delay, ns.
        extra_ns: TimeNs,
    },
    /// The plant repeats the last state it published before the fault.
    FrozenSensor,
    /// A constant offset on the published state [φ, φ̇, x, ẋ].
    SensorBias([f64; 4]),
    /// Gaussian noise of these standard deviations on the published state, seeded.
    SensorNoise {
        /// Standard deviation per state component.
        std: [f64; 4],
        /// Seed of the generator.
        seed: u64,
    },
    /// The plant publishes NaN states.
    NonFiniteState,
    /// The controller publishes NaN torques.
    NonFiniteTorque,
    /// The controller computes nothing (its loop is blocked).
    ControllerStall,
    /// The launcher sends `signal` to `service`.
    Kill {
        /// The service.
        service: Role,
        /// The signal number.
        signal: i32,
    },
}

impl FaultKind {
    /// The name used in launch.toml and the reports.
    pub fn name(&self) -> &'static str {
        match self {
            Self::DropState => "drop_state",
            Self::DropCommands => "drop_commands",
            Self::LatencySpike { .. } => "latency_spike",
            Self::FrozenSensor => "frozen_sensor",
            Self::SensorBias(_) => "sensor_bias",
            Self::SensorNoise { .. } => "sensor_noise",
            Self::NonFiniteState => "non_finite_state",
            Self::NonFiniteTorque => "non_finite_torque",
            Self::ControllerStall => "controller_stall",
            Self::Kill { .. } => "kill",
        }
    }

    /// The names launch.toml accepts for `kind`.
    pub const NAMES: &'static str = "drop_state, drop_commands, latency_spike, frozen_sensor, sensor_bias, \
                                     sensor_noise, non_finite_state, non_finite_torque, controller_stall, kill";

    /// The service that injects it.
    pub fn injector(&self) -> Role {
        match self {
            Self::NonFiniteTorque | Self::ControllerStall => Role::Controller,
            Self::Kill { .. } => Role::Launcher,
            _ => Role::Plant,
        }
    }
}

impl Fault {
    /// True when active at `t_ns` since the motion started.
    pub fn active_at(&self, t_ns: TimeNs) -> bool {
        t_ns >= self.at_ns && t_ns < self.at_ns.saturating_add(self.for_ns)
    }
}

/// A fault as a row of the run report.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FaultRow {
    /// Index in `[[faults]]`.
    pub index: usize,
    /// Its kind's name.
    pub kind: &'static str,
    /// The service that injects it.
    pub injected_by: &'static str,
}

/// The scenario's faults.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FaultSchedule {
    /// In the order of `[[faults]]`.
    pub faults: Vec<Fault>,
}

impl FaultSchedule {
    /// The faults one `role` injects, with their indices.
    pub fn injected_by(&self, role: Role) -> impl Iterator<Item = (usize, &Fault)> {
        self.faults
            .iter()
            .enumerate()
            .filter(move |(_, f)| f.kind.injector() == role)
    }

    /// The report rows.
    pub fn rows(&self) -> Vec<FaultRow> {
        self.faults
            .iter()
            .enumerate()
            .map(|(index, f)| FaultRow {
                index,
                kind: f.kind.name(),
                injected_by: f.kind.injector().name(),
            })
            .collect()
    }
}

/// Tracks which of a service's faults are active, to announce the changes.
#[derive(Clone, Debug, Default)]
pub struct FaultClock {
    active: Vec<bool>,
}

/// A fault that began or ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FaultEdge {
    /// The fault of this index began.
    Began(usize),
    /// The fault of this index ended.
    Ended(usize),
}

impl FaultEdge {
    /// The event that announces it: (kind, the fault's index in `[[faults]]`).
    pub fn event(self) -> (EventKind, usize) {
        match self {
            Self::Began(i) => (EventKind::FaultInjected, i),
            Self::Ended(i) => (EventKind::FaultCleared, i),
        }
    }
}

impl FaultClock {
    /// Calls `edge` for each of `role`'s faults that began or ended by `t_ns`.
    pub fn update(&mut self, schedule: &FaultSchedule, role: Role, t_ns: TimeNs, mut edge: impl FnMut(FaultEdge)) {
        if self.active.len() != schedule.faults.len() {
            self.active = vec![false; schedule.faults.len()];
        }
        for (i, f) in schedule.injected_by(role) {
            let now = f.active_at(t_ns) || (f.for_ns == 0 && t_ns >= f.at_ns && !self.active[i]);
            if now != self.active[i] {
                if now {
                    edge(FaultEdge::Began(i));
                } else if f.for_ns > 0 {
                    edge(FaultEdge::Ended(i));
                }
                // A one-shot fault stays "active" once fired, so it fires once.
                self.active[i] = now || f.for_ns == 0;
            }
        }
    }
}

/// What the plant does to the state it is about to publish.
#[derive(Clone, Debug)]
pub struct SensorFaults {
    frozen: Option<[f64; 4]>,
    last_published: [f64; 4],
    rng: SplitMix64,
}

impl SensorFaults {
    /// Sensor faults with no history yet.
    pub fn new() -> Self {
        Self {
            frozen: None,
            last_published: [0.0; 4],
            rng: SplitMix64(0),
        }
    }

    /// The state to publish at `t_ns` for the true `state`; `None` to publish nothing.
    pub fn apply(&mut self, schedule: &FaultSchedule, t_ns: TimeNs, state: [f64; 4]) -> Option<[f64; 4]> {
        let mut out = state;
        let mut frozen_now = false;
        for f in schedule.faults.iter().filter(|f| f.active_at(t_ns)) {
            match &f.kind {
                FaultKind::DropState => return None,
                FaultKind::FrozenSensor => frozen_now = true,
                FaultKind::SensorBias(bias) => {
                    for (o, b) in out.iter_mut().zip(bias) {
                        *o += b;
                    }
                }
                FaultKind::SensorNoise { std, seed } => {
                    if self.rng.0 == 0 {
                        self.rng = SplitMix64(seed.wrapping_add(0x9E37_79B9_7F4A_7C15));
                    }
                    for (o, s) in out.iter_mut().zip(std) {
                        *o += s * self.rng.normal();
                    }
                }
                FaultKind::NonFiniteState => out = [f64::NAN; 4],
                _ => {}
            }
        }
        if frozen_now {
            out = *self.frozen.get_or_insert(self.last_published);
        } else {
            self.frozen = None;
        }
        self.last_published = out;
        Some(out)
    }
}

impl Default for SensorFaults {
    fn default() -> Self {
        Self::new()
    }
}

/// What the plant does to a command it received at `t_ns`: `None` drops it, else the stamp
/// under which it is queued (later by a latency spike, never before the previous one).
pub fn command_stamp(
    schedule: &FaultSchedule,
    t_ns: TimeNs,
    issued_ns: TimeNs,
    last_queued_ns: TimeNs,
) -> Option<TimeNs> {
    let mut extra = 0;
    for f in schedule.faults.iter().filter(|f| f.active_at(t_ns)) {
        match f.kind {
            FaultKind::DropCommands => return None,
            FaultKind::LatencySpike { extra_ns } => extra = extra.max(extra_ns),
            _ => {}
        }
    }
    // A link delivers in order: a command cannot overtake one delayed before it.
    Some((issued_ns + extra).max(last_queued_ns.saturating_add(1)))
}

/// The controller's faults at `t_ns`: (stalled, non-finite torque).
pub fn controller_faults(schedule: &FaultSchedule, t_ns: TimeNs) -> (Option<TimeNs>, bool) {
    let mut stall_until = None;
    let mut nan = false;
    for f in schedule.faults.iter().filter(|f| f.active_at(t_ns)) {
        match f.kind {
            FaultKind::ControllerStall => stall_until = Some(f.at_ns + f.for_ns),
            FaultKind::NonFiniteTorque => nan = true,
            _ => {}
        }
    }
    (stall_until, nan)
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn schedule(faults: Vec<(u64, u64, FaultKind)>) -> FaultSchedule {
        FaultSchedule {
            faults: faults
                .into_iter()
                .map(|(at, dur, kind)| Fault {
                    at_ns: at * MS,
                    for_ns: dur * MS,
                    kind,
                })
                .collect(),
        }
    }

    #[test]
    fn sensor_faults_drop_freeze_bias_and_poison() {
        let s = schedule(vec![
            (10, 5, FaultKind::DropState),
            (20, 5, FaultKind::FrozenSensor),
            (30, 5, FaultKind::SensorBias([0.1, 0.0, -1.0, 0.0])),
            (40, 5, FaultKind::NonFiniteState),
        ]);
        let mut f = SensorFaults::new();
        let x = |t: u64| [t as f64, 1.0, 2.0, 3.0];
        assert_eq!(f.apply(&s, 9 * MS, x(9)), Some(x(9)));
        assert_eq!(f.apply(&s, 10 * MS, x(10)), None);
        assert_eq!(f.apply(&s, 19 * MS, x(19)), Some(x(19)));
        // Frozen at the last published value for the whole window, then live again.
        assert_eq!(f.apply(&s, 20 * MS, x(20)), Some(x(19)));
        assert_eq!(f.apply(&s, 24 * MS, x(24)), Some(x(19)));
        assert_eq!(f.apply(&s, 25 * MS, x(25)), Some(x(25)));
        assert_eq!(f.apply(&s, 30 * MS, x(30)), Some([30.1, 1.0, 1.0, 3.0]));
        let poisoned = f.apply(&s, 40 * MS, x(40)).unwrap_or([0.0; 4]);
        assert!(poisoned.iter().all(|v| v.is_nan()));
    }

    #[test]
    fn noise_is_seeded_and_has_the_configured_spread() {
        let s = schedule(vec![(
            0,
            1_000_000,
            FaultKind::SensorNoise {
                std: [0.5, 0.0, 0.0, 0.0],
                seed: 7,
            },
        )]);
        let draw = || {
            let mut f = SensorFaults::new();
            (0..20_000u64)
                .map(|i| f.apply(&s, i * MS, [0.0; 4]).map_or(f64::NAN, |v| v[0]))
                .collect::<Vec<_>>()
        };
        let a = draw();
        assert_eq!(a, draw(), "the same seed gives the same noise");
        let n = a.len() as f64;
        let mean = a.iter().sum::<f64>() / n;
        let sd = (a.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
        // 20 000 draws: the sample sd is within 3 % of 0.5 and the mean within 0.02.
        assert!((sd - 0.5).abs() < 0.015, "sd {sd}");
        assert!(mean.abs() < 0.02, "mean {mean}");
    }

    #[test]
    fn commands_are_dropped_or_delayed_in_order() {
        let s = schedule(vec![
            (10, 5, FaultKind::DropCommands),
            (20, 5, FaultKind::LatencySpike { extra_ns: 3 * MS }),
        ]);
        assert_eq!(command_stamp(&s, 9 * MS, 9 * MS, 0), Some(9 * MS));
        assert_eq!(command_stamp(&s, 12 * MS, 12 * MS, 9 * MS), None);
        assert_eq!(command_stamp(&s, 24 * MS, 24 * MS, 0), Some(27 * MS));
        // After the spike a command may not overtake the last delayed one.
        assert_eq!(command_stamp(&s, 25 * MS, 25 * MS, 27 * MS), Some(27 * MS + 1));
    }

    #[test]
    fn the_clock_announces_each_fault_once_per_edge() {
        let s = schedule(vec![
            (10, 5, FaultKind::ControllerStall),
            (
                12,
                0,
                FaultKind::Kill {
                    service: Role::Plant,
                    signal: 9,
                },
            ),
        ]);
        let mut clock = FaultClock::default();
        let mut edges = Vec::new();
        for t in 0..30 {
            clock.update(&s, Role::Controller, t * MS, |e| edges.push((t, e)));
        }
        assert_eq!(edges, vec![(10, FaultEdge::Began(0)), (15, FaultEdge::Ended(0))]);
        let mut kills = Vec::new();
        for t in 0..30 {
            clock.update(&s, Role::Launcher, t * MS, |e| kills.push((t, e)));
        }
        assert_eq!(kills, vec![(12, FaultEdge::Began(1))]);
        assert_eq!(controller_faults(&s, 11 * MS).0, Some(15 * MS));
        assert_eq!(controller_faults(&s, 15 * MS).0, None);
    }
}
