//! The exit codes of every rig process, in one table.
//!
//! The plant, the bridge (in the plant's role), the controller, the monitor and the launcher all
//! end with one of these codes, and the launcher's verdict reads its services' codes back by name
//! ([`RigExit::from_code`]). A code means the same in every process that can return it; README's
//! "Exit codes" table is [`RigExit::markdown_table`] (a test holds them equal).

/// How a rig process ended: its exit code.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum RigExit {
    /// The run's duration passed (launcher: every service finished normally).
    Finished = 0,
    /// An error before or outside the run (a bad launch.toml, a missing file, a failed set-up):
    /// the message names it.
    Error = 1,
    /// The pendulum fell: |φ| passed `plant.fall_angle_rad` (launcher: with every service healthy).
    Fell = 2,
    /// A peer failed. Plant and bridge: the controller went silent and zero torque was latched;
    /// controller and monitor: the plant went silent; launcher: a service died, stalled, went
    /// silent or could not record (the verdict says which, how and when).
    ServiceFailed = 3,
    /// More control periods without a fresh command than `rig.max_deadline_miss_fraction`.
    DeadlineBudgetExceeded = 4,
    /// A process that holds no role published into the rig (rejected, never applied).
    ForeignPublisher = 5,
    /// The monitor could not record; the rig was stopped with zero torque.
    RecordingFailed = 6,
    /// The launcher died; the service reached its safe state and stopped.
    LauncherLost = 7,
    /// The state stayed bit-for-bit the same at non-zero velocity: a frozen sensor; the
    /// controller stopped commanding.
    SensorFrozen = 8,
    /// Bridge: the device reported a fault or refused to arm.
    DeviceFault = 20,
    /// Bridge: the device went silent for `plant.hardware.device_timeout_s`.
    DeviceSilent = 21,
    /// Bridge: more than `plant.hardware.max_bad_frames` bad frames in 0.1 s.
    BadFrames = 22,
    /// Bridge: the IMU or the wheel stream stopped.
    StaleSensor = 23,
    /// Bridge: an I/O or protocol error of its own (the verdict names the port).
    BridgeError = 25,
    /// Bridge: the CAN controller went bus-off.
    BusOff = 26,
    /// Bridge: more than `plant.hardware.max_bad_samples` implausible device values in 0.1 s.
    ImplausibleData = 27,
    /// Bridge: the device's Hello does not fit the configuration; never armed.
    HelloMismatch = 28,
    /// Bridge: the device speaks another protocol version; never armed.
    ProtocolVersion = 29,
    /// Bridge: no usable Pong within a second of the Hello: the device clock could not be mapped.
    NoClockSync = 30,
    /// Bridge: the device broke the protocol (e.g. a Status claiming ARMED before any Arm).
    ProtocolViolation = 31,
    /// Bridge: Status or Pong stopped while armed.
    StaleLink = 32,
    /// Bridge: not armed within `rig.connect_timeout_s` (no Hello, no controller, not upright).
    NotArmed = 33,
    /// Controller: the external controller could not start, exited, or never connected.
    ExternalFailed = 34,
    /// Controller: no accepted command from the external controller for
    /// `controller.external.timeout_s`; zero torque, the run ended.
    ExternalSilent = 35,
    /// Controller: more late or rejected external commands than
    /// `controller.external.max_bad_fraction` of the run's periods.
    ExternalRejected = 36,
    /// Plant, bridge, launcher: an operator stopped the run (`twip-rig stop`, the terminal
    /// view, Foxglove); zero torque, the run folder is complete.
    OperatorStop = 37,
    /// Plant, bridge, launcher: an operator's emergency stop; zero torque at once (the bridge
    /// disarmed), the run ended.
    EmergencyStop = 38,
    /// Stopped on request (SIGINT or SIGTERM; Ctrl-C); the run folder is complete to that point.
    Stopped = 130,
}

impl RigExit {
    /// Every code, in ascending order.
    pub const ALL: [Self; 28] = [
        Self::Finished,
        Self::Error,
        Self::Fell,
        Self::ServiceFailed,
        Self::DeadlineBudgetExceeded,
        Self::ForeignPublisher,
        Self::RecordingFailed,
        Self::LauncherLost,
        Self::SensorFrozen,
        Self::DeviceFault,
        Self::DeviceSilent,
        Self::BadFrames,
        Self::StaleSensor,
        Self::BridgeError,
        Self::BusOff,
        Self::ImplausibleData,
        Self::HelloMismatch,
        Self::ProtocolVersion,
        Self::NoClockSync,
        Self::ProtocolViolation,
        Self::StaleLink,
        Self::NotArmed,
        Self::ExternalFailed,
        Self::ExternalSilent,
        Self::ExternalRejected,
        Self::OperatorStop,
        Self::EmergencyStop,
        Self::Stopped,
    ];

    /// The process exit code.
    pub fn code(self) -> u8 {
        self as u8
    }

    /// The code's variant; `None` for a code no rig process returns (a crash, a foreign exit).
    pub fn from_code(code: i32) -> Option<Self> {
        Self::ALL.into_iter().find(|e| i32::from(e.code()) == code)
    }

    /// Snake-case name, as in the verdict and `summary.json`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Finished => "finished",
            Self::Error => "error",
            Self::Fell => "fell",
            Self::ServiceFailed => "service_failed",
            Self::DeadlineBudgetExceeded => "deadline_budget_exceeded",
            Self::ForeignPublisher => "foreign_publisher",
            Self::RecordingFailed => "recording_failed",
            Self::LauncherLost => "launcher_lost",
            Self::SensorFrozen => "sensor_frozen",
            Self::DeviceFault => "device_fault",
            Self::DeviceSilent => "device_silent",
            Self::BadFrames => "bad_frames",
            Self::StaleSensor => "stale_sensor",
            Self::BridgeError => "bridge_error",
            Self::BusOff => "bus_off",
            Self::ImplausibleData => "implausible_data",
            Self::HelloMismatch => "hello_mismatch",
            Self::ProtocolVersion => "protocol_version",
            Self::NoClockSync => "no_clock_sync",
            Self::ProtocolViolation => "protocol_violation",
            Self::StaleLink => "stale_link",
            Self::NotArmed => "not_armed",
            Self::ExternalFailed => "external_failed",
            Self::ExternalSilent => "external_silent",
            Self::ExternalRejected => "external_rejected",
            Self::OperatorStop => "operator_stop",
            Self::EmergencyStop => "emergency_stop",
            Self::Stopped => "stopped",
        }
    }

    /// Which processes return it.
    pub fn returned_by(self) -> &'static str {
        match self {
            Self::Finished | Self::Error | Self::ServiceFailed | Self::Stopped => "all",
            Self::Fell => "plant, bridge, launcher",
            Self::DeadlineBudgetExceeded => "controller, launcher",
            Self::ForeignPublisher => "plant, controller, launcher",
            Self::RecordingFailed => "plant, monitor",
            Self::LauncherLost => "plant, bridge, controller",
            Self::OperatorStop | Self::EmergencyStop => "plant, bridge, launcher",
            Self::SensorFrozen | Self::ExternalFailed | Self::ExternalSilent | Self::ExternalRejected => {
                "controller, sim"
            }
            _ => "bridge",
        }
    }

    /// One line of what it means.
    pub fn meaning(self) -> &'static str {
        match self {
            Self::Finished => "the run's duration passed; launcher: every service finished normally",
            Self::Error => {
                "an error before or outside the run (bad configuration, missing file, failed set-up); the message names it"
            }
            Self::Fell => "the pendulum fell (launcher: with every service healthy)",
            Self::ServiceFailed => {
                "a peer failed: the controller went silent (plant, bridge), the plant went silent \
                 (controller, monitor); launcher: a service died, stalled, went silent or could not record"
            }
            Self::DeadlineBudgetExceeded => {
                "more control periods without a fresh command than `rig.max_deadline_miss_fraction`"
            }
            Self::ForeignPublisher => "a process that holds no role published into the rig (rejected, never applied)",
            Self::RecordingFailed => "the monitor could not record; zero torque, the run stopped",
            Self::LauncherLost => "the launcher died; safe state, then the service stopped",
            Self::SensorFrozen => "the same state sample after sample (a frozen sensor); commanding stopped",
            Self::DeviceFault => "the device reported a fault or refused to arm",
            Self::DeviceSilent => "device silence for `device_timeout_s`",
            Self::BadFrames => "more than `max_bad_frames` bad frames in 0.1 s",
            Self::StaleSensor => "a stale IMU or wheel stream",
            Self::BridgeError => "an error of the bridge (I/O, protocol); the verdict names the port",
            Self::BusOff => "the CAN controller went bus-off",
            Self::ImplausibleData => "more than `max_bad_samples` implausible device values in 0.1 s",
            Self::HelloMismatch => "a Hello that does not fit the configuration; never armed",
            Self::ProtocolVersion => "another protocol version; never armed",
            Self::NoClockSync => "no usable Pong within a second of the Hello",
            Self::ProtocolViolation => "a protocol violation, e.g. a Status claiming ARMED before any Arm",
            Self::StaleLink => "Status or Pong stopped while armed",
            Self::NotArmed => "not armed within `rig.connect_timeout_s`: no Hello, no controller, or not held upright",
            Self::ExternalFailed => {
                "the external controller (`controller.external.command`) could not start, exited, or never connected"
            }
            Self::ExternalSilent => {
                "no accepted command from the external controller for `controller.external.timeout_s`; zero torque"
            }
            Self::ExternalRejected => {
                "more late or rejected external commands than `controller.external.max_bad_fraction` of the periods"
            }
            Self::OperatorStop => {
                "an operator stopped the run (`twip-rig stop`); zero torque, the run folder is complete"
            }
            Self::EmergencyStop => {
                "an operator's emergency stop (`twip-rig stop --estop`); zero torque at once, the bridge disarmed"
            }
            Self::Stopped => "stopped on request (Ctrl-C, SIGINT or SIGTERM); the run folder is complete",
        }
    }

    /// README's table of every code.
    pub fn markdown_table() -> String {
        let mut table = String::from("| code | name | returned by | meaning |\n|---|---|---|---|\n");
        for e in Self::ALL {
            table.push_str(&format!(
                "| {} | `{}` | {} | {} |\n",
                e.code(),
                e.name(),
                e.returned_by(),
                e.meaning()
            ));
        }
        table
    }
}

impl From<RigExit> for std::process::ExitCode {
    fn from(e: RigExit) -> Self {
        Self::from(e.code())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_are_unique_sorted_and_round_trip() {
        let codes: Vec<u8> = RigExit::ALL.iter().map(|e| e.code()).collect();
        assert!(
            codes.windows(2).all(|w| w[0] < w[1]),
            "ALL strictly ascending: {codes:?}"
        );
        for e in RigExit::ALL {
            assert_eq!(RigExit::from_code(i32::from(e.code())), Some(e));
        }
        assert_eq!(
            RigExit::from_code(24),
            None,
            "24 is no longer used (the bridge's launcher loss is 7)"
        );
        assert_eq!(RigExit::from_code(-1), None);
    }

    #[test]
    fn names_are_unique() {
        let mut names: Vec<&str> = RigExit::ALL.iter().map(|e| e.name()).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), RigExit::ALL.len());
    }

    /// README's "Exit codes" table is this module's: a code changed here or there fails.
    #[test]
    fn readme_table_matches() {
        let readme = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../README.md")).unwrap();
        let start = readme
            .find("| code | name | returned by | meaning |")
            .expect("README has the exit-code table");
        let table: String = readme[start..]
            .lines()
            .take_while(|l| l.starts_with('|'))
            .map(|l| format!("{l}\n"))
            .collect();
        let expected = RigExit::markdown_table();
        assert!(
            table == expected,
            "README's exit-code table is stale; it should read:\n{expected}"
        );
    }
}
