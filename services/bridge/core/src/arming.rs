//! When the motors may be driven, and why they were stopped.
//!
//! The bridge arms only when the controller is alive, the link is ready, and the pendulum has
//! stayed near upright (|φ| < `arm_angle_rad`) for `arm_hold_s`. Once armed, any
//! [`DisarmReason`] trips it for good: the run ends with that reason as its outcome, and zero
//! torque is sent; a reason can also trip it before it armed (a refused Hello, implausible
//! data), which ends the run the same way. Two modes never drive: in a dry run everything runs
//! (the hold, the fall angle, the commands), but the device is never armed and the torque sent
//! is zero; with `armed = false` (no-drive) the motion starts as soon as the link is ready,
//! without the hold and without the fall angle, and no Arm and no torque command is sent at all:
//! the bridge only publishes the state.

use twip_shared_types::TimeNs;

/// Why the bridge disarmed; each ends the run with its own outcome.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DisarmReason {
    /// The run's duration is over (the normal end).
    Finished = 1,
    /// No torque command from the controller within its timeout.
    ControllerSilence = 2,
    /// |φ| beyond the fall angle.
    FallAngle = 3,
    /// The device reported a latched fault, refused to arm, or disarmed on its own.
    DeviceFault = 4,
    /// No valid frame from the device within its timeout.
    DeviceSilence = 5,
    /// Too many bad frames in a short window.
    BadFrameBurst = 6,
    /// One sensor stream (IMU or wheels) stopped while the link lives.
    StaleSensor = 7,
    /// Ctrl-C, SIGTERM or another stop request.
    StopRequested = 8,
    /// The launcher went away.
    LauncherLost = 9,
    /// An error of the bridge process itself (I/O, protocol, configuration).
    Error = 10,
    /// The CAN controller left the bus (bus-off): no frame reaches the drives.
    BusOff = 11,
    /// More implausible values from the device than allowed in a short window.
    ImplausibleData = 12,
    /// The device's Hello does not fit the configuration (refused to arm).
    HelloMismatch = 13,
    /// The device speaks another protocol version (refused at once).
    ProtocolVersion = 14,
    /// No usable Pong within a second of the Hello: the device clock cannot be mapped.
    NoClockSync = 15,
    /// The device broke the protocol (a Status claiming ARMED before any Arm).
    ProtocolViolation = 16,
    /// Status or Pong stopped while armed (the samples still flowing).
    StaleLink = 17,
    /// Not armed within `rig.connect_timeout_s`.
    NotArmed = 18,
}

impl DisarmReason {
    /// Every reason, in code order.
    pub const ALL: [Self; 18] = [
        Self::Finished,
        Self::ControllerSilence,
        Self::FallAngle,
        Self::DeviceFault,
        Self::DeviceSilence,
        Self::BadFrameBurst,
        Self::StaleSensor,
        Self::StopRequested,
        Self::LauncherLost,
        Self::Error,
        Self::BusOff,
        Self::ImplausibleData,
        Self::HelloMismatch,
        Self::ProtocolVersion,
        Self::NoClockSync,
        Self::ProtocolViolation,
        Self::StaleLink,
        Self::NotArmed,
    ];

    /// Decodes a code.
    pub fn from_code(code: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|r| *r as u32 == code)
    }

    /// snake_case name, for logs and events.
    pub fn name(self) -> &'static str {
        match self {
            Self::Finished => "finished",
            Self::ControllerSilence => "controller_silence",
            Self::FallAngle => "fall_angle",
            Self::DeviceFault => "device_fault",
            Self::DeviceSilence => "device_silence",
            Self::BadFrameBurst => "bad_frame_burst",
            Self::StaleSensor => "stale_sensor",
            Self::StopRequested => "stop_requested",
            Self::LauncherLost => "launcher_lost",
            Self::Error => "error",
            Self::BusOff => "bus_off",
            Self::ImplausibleData => "implausible_data",
            Self::HelloMismatch => "hello_mismatch",
            Self::ProtocolVersion => "protocol_version",
            Self::NoClockSync => "no_clock_sync",
            Self::ProtocolViolation => "protocol_violation",
            Self::StaleLink => "stale_link",
            Self::NotArmed => "not_armed",
        }
    }
}

/// Arming rules.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArmConfig {
    /// `armed = true`: the bridge may arm the device; false: no-drive (publish the state, send no
    /// Arm and no torque).
    pub enabled: bool,
    /// Run everything but never arm the device; send zero torque.
    pub dry_run: bool,
    /// |φ| below this is "near upright", rad.
    pub arm_angle_rad: f64,
    /// How long φ must stay near upright, ns.
    pub arm_hold_ns: TimeNs,
    /// |φ| beyond this while armed trips [`DisarmReason::FallAngle`], rad.
    pub fall_angle_rad: f64,
}

/// The arming state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ArmState {
    /// Not (yet) allowed to arm.
    Waiting,
    /// Near upright with the controller alive since `since_ns`.
    Holding {
        /// Start of the hold.
        since_ns: TimeNs,
    },
    /// Armed (in dry run: would be armed) since `since_ns`.
    Armed {
        /// When it armed.
        since_ns: TimeNs,
    },
    /// Disarmed for good.
    Disarmed {
        /// Why.
        reason: DisarmReason,
        /// When.
        at_ns: TimeNs,
    },
}

/// A change of the arming state.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Transition {
    /// It armed now.
    Armed,
    /// It disarmed now, for this reason.
    Disarmed(DisarmReason),
}

/// The arming state machine.
#[derive(Clone, Debug)]
pub struct Arming {
    config: ArmConfig,
    state: ArmState,
}

impl Arming {
    /// Waiting to arm.
    pub fn new(config: ArmConfig) -> Self {
        Self {
            config,
            state: ArmState::Waiting,
        }
    }

    /// The rules.
    pub fn config(&self) -> &ArmConfig {
        &self.config
    }

    /// The state now.
    pub fn state(&self) -> ArmState {
        self.state
    }

    /// True while armed (or, in dry run and no-drive, as if armed).
    pub fn is_armed(&self) -> bool {
        matches!(self.state, ArmState::Armed { .. })
    }

    /// True when the device is to be armed at all: arming enabled and not a dry run.
    pub fn arms_device(&self) -> bool {
        self.config.enabled && !self.config.dry_run
    }

    /// True once disarmed for good.
    pub fn is_disarmed(&self) -> bool {
        matches!(self.state, ArmState::Disarmed { .. })
    }

    /// True when torque may reach the motors: armed, arming enabled and not a dry run.
    pub fn drives_motors(&self) -> bool {
        self.is_armed() && self.arms_device()
    }

    /// One update: `ready` says the controller is alive and everything else the arming needs
    /// (link up, clock synced); `phi_rad` is the newest pitch (None: no estimate).
    pub fn update(&mut self, now_ns: TimeNs, ready: bool, phi_rad: Option<f64>) -> Option<Transition> {
        let upright = phi_rad.is_some_and(|p| p.abs() < self.config.arm_angle_rad);
        if !self.config.enabled {
            // No-drive: the motion starts once the link is ready; nothing is driven, so no hold
            // and no fall angle.
            return match self.state {
                ArmState::Waiting | ArmState::Holding { .. } if ready && phi_rad.is_some() => {
                    self.state = ArmState::Armed { since_ns: now_ns };
                    Some(Transition::Armed)
                }
                _ => None,
            };
        }
        match self.state {
            ArmState::Waiting | ArmState::Holding { .. } if !ready || !upright => {
                self.state = ArmState::Waiting;
                None
            }
            ArmState::Waiting => {
                self.state = ArmState::Holding { since_ns: now_ns };
                self.hold_done(now_ns, now_ns)
            }
            ArmState::Holding { since_ns } => self.hold_done(now_ns, since_ns),
            ArmState::Armed { .. } => match phi_rad {
                Some(p) if p.abs() <= self.config.fall_angle_rad => None,
                _ => self.trip(now_ns, DisarmReason::FallAngle),
            },
            ArmState::Disarmed { .. } => None,
        }
    }

    fn hold_done(&mut self, now_ns: TimeNs, since_ns: TimeNs) -> Option<Transition> {
        if now_ns.saturating_sub(since_ns) >= self.config.arm_hold_ns {
            self.state = ArmState::Armed { since_ns: now_ns };
            Some(Transition::Armed)
        } else {
            None
        }
    }

    /// Disarms for `reason` (the first reason wins; later ones change nothing).
    pub fn trip(&mut self, now_ns: TimeNs, reason: DisarmReason) -> Option<Transition> {
        if self.is_disarmed() {
            return None;
        }
        self.state = ArmState::Disarmed { reason, at_ns: now_ns };
        Some(Transition::Disarmed(reason))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn rules() -> ArmConfig {
        ArmConfig {
            enabled: true,
            dry_run: false,
            arm_angle_rad: 0.05,
            arm_hold_ns: 500 * MS,
            fall_angle_rad: 0.5,
        }
    }

    #[test]
    fn arms_only_after_the_hold_with_the_controller_alive() {
        let mut a = Arming::new(rules());
        assert_eq!(a.update(0, true, Some(0.01)), None);
        assert_eq!(a.update(300 * MS, true, Some(0.01)), None);
        // Leaving the cone restarts the hold.
        assert_eq!(a.update(400 * MS, true, Some(0.06)), None);
        assert_eq!(a.state(), ArmState::Waiting);
        assert_eq!(a.update(500 * MS, true, Some(0.0)), None);
        assert_eq!(a.update(900 * MS, true, Some(0.0)), None);
        // A controller drop-out restarts it too.
        assert_eq!(a.update(950 * MS, false, Some(0.0)), None);
        assert_eq!(a.update(1000 * MS, true, Some(0.0)), None);
        assert_eq!(a.update(1500 * MS, true, Some(-0.04)), Some(Transition::Armed));
        assert!(a.drives_motors());
    }

    #[test]
    fn never_arms_without_an_estimate() {
        let mut b = Arming::new(rules());
        for k in 0..10 {
            assert_eq!(b.update(k * 1000 * MS, true, None), None);
        }
        assert!(!b.is_armed());
    }

    #[test]
    fn no_drive_starts_once_ready_and_never_drives_or_trips_on_a_fall() {
        let mut a = Arming::new(ArmConfig {
            enabled: false,
            ..rules()
        });
        assert_eq!(a.update(0, false, Some(0.3)), None);
        assert_eq!(a.update(0, true, None), None);
        // No hold, any tilt: the state is only published.
        assert_eq!(a.update(MS, true, Some(0.3)), Some(Transition::Armed));
        assert!(a.is_armed() && !a.drives_motors() && !a.arms_device());
        assert_eq!(a.update(2 * MS, true, Some(1.2)), None);
        assert!(a.is_armed());
    }

    #[test]
    fn trips_on_fall_and_the_first_reason_wins() {
        let mut a = Arming::new(ArmConfig {
            arm_hold_ns: 0,
            ..rules()
        });
        assert_eq!(a.update(0, true, Some(0.0)), Some(Transition::Armed));
        assert_eq!(a.update(MS, true, Some(0.4)), None);
        assert_eq!(
            a.update(2 * MS, true, Some(-0.51)),
            Some(Transition::Disarmed(DisarmReason::FallAngle))
        );
        assert_eq!(a.trip(3 * MS, DisarmReason::DeviceFault), None);
        assert_eq!(
            a.state(),
            ArmState::Disarmed {
                reason: DisarmReason::FallAngle,
                at_ns: 2 * MS
            }
        );
        assert!(!a.drives_motors());
    }

    #[test]
    fn dry_run_arms_logically_but_drives_nothing() {
        let mut a = Arming::new(ArmConfig {
            dry_run: true,
            arm_hold_ns: 0,
            ..rules()
        });
        assert_eq!(a.update(0, true, Some(0.0)), Some(Transition::Armed));
        assert!(a.is_armed() && !a.drives_motors());
    }

    #[test]
    fn reason_codes_round_trip() {
        for r in DisarmReason::ALL {
            assert_eq!(DisarmReason::from_code(r as u32), Some(r));
        }
        assert_eq!(DisarmReason::from_code(0), None);
        let names: std::collections::HashSet<_> = DisarmReason::ALL.iter().map(|r| r.name()).collect();
        assert_eq!(names.len(), DisarmReason::ALL.len());
    }
}
