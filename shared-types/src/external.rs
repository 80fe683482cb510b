//! The external-controller ABI, version [`EXTERNAL_ABI_VERSION`]: what a controller of the user's
//! own, in any language, exchanges with the rig (`controller.law = "external"`).
//!
//! Each control period the rig publishes one [`ExternalState`] on `twip/<rig>/external/state`
//! and notifies `twip/<rig>/external/state-ready`; the external controller answers with one
//! [`ExternalCommand`] on `twip/<rig>/external/command` echoing its `seq` and `issued_ns` (and
//! may notify `twip/<rig>/external/command-ready` to be read sooner). The rig's controller
//! process, which keeps the controller role, checks every command before the plant sees it.
//! Both types are plain old data with no padding; `docs/external-controller.md` gives every
//! offset, and a test holds the two equal.

#[cfg(feature = "ipc")]
use iceoryx2::prelude::ZeroCopySend;

/// The ABI version: [`ExternalState::abi_version`] carries it, [`ExternalCommand::abi_version`]
/// must echo it.
pub const EXTERNAL_ABI_VERSION: u32 = 1;

/// Flag in [`ExternalState::flags`]: the last state of the run; no command is expected for it,
/// the client may exit.
pub const EXTERNAL_LAST: u32 = 1;

/// The rig → the external controller: one state to compute a command for.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend), type_name("twip::ExternalState"))]
pub struct ExternalState {
    /// [`EXTERNAL_ABI_VERSION`].
    pub abi_version: u32,
    /// `EXTERNAL_*` flags.
    pub flags: u32,
    /// Request number, from 0, +1 per state; the command echoes it.
    pub seq: u64,
    /// When the state was sampled, ns (the rig's clock: CLOCK_MONOTONIC in a real-time run, the
    /// simulated clock in lockstep; never compare it with the client's own clock).
    pub sampled_ns: u64,
    /// When the state was sent, ns; the command echoes it. The rig stamps the command when it
    /// passes it on (at or after this instant, by the deadline) and the plant applies it the real
    /// delay after that stamp, so the client's own time adds to the delay, as on a robot. In
    /// lockstep the clock stands still: the stamp is this instant.
    pub issued_ns: u64,
    /// The command must reach the rig before this instant, ns (the rig's clock); a later one is
    /// rejected as late. In lockstep the rig waits for it instead (bounded).
    pub deadline_ns: u64,
    /// The motion's t = 0, ns: the target's time is `issued_ns − motion_start_ns`.
    pub motion_start_ns: u64,
    /// X = [φ rad, φ̇ rad/s, x m, ẋ m/s] as measured.
    pub state: [f64; 4],
    /// The tracking target X̄ at `sampled_ns` (same units).
    pub target: [f64; 4],
    /// The torque acting at `sampled_ns`, N·m (the plant's report).
    pub applied_torque_nm: f64,
    /// The stamp (`issued_ns`) of the newest command that started acting; 0 while none has.
    pub acting_issued_ns: u64,
    /// When it started acting, ns; 0 while none has. `acting_since_ns − acting_issued_ns` is
    /// the delay the plant really has.
    pub acting_since_ns: u64,
    /// Commands beyond ±this are rejected, N·m.
    pub torque_limit_nm: f64,
    /// The control period, ns.
    pub period_ns: u64,
    /// The input delay τ the rig's configuration assumes (`controller.design_delay_s`), ns: what
    /// a predictor of the client's own bridges.
    pub design_delay_ns: u64,
}

/// The external controller → the rig: the command for one [`ExternalState`].
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend), type_name("twip::ExternalCommand"))]
pub struct ExternalCommand {
    /// [`EXTERNAL_ABI_VERSION`], echoed.
    pub abi_version: u32,
    /// Zero.
    pub reserved: u32,
    /// The [`ExternalState::seq`] it answers.
    pub state_seq: u64,
    /// That state's [`ExternalState::issued_ns`], echoed.
    pub issued_ns: u64,
    /// The session token the rig handed the client (environment `TWIP_EXTERNAL_TOKEN`, decimal).
    pub token: u64,
    /// The torque, N·m: finite, within ±[`ExternalState::torque_limit_nm`].
    pub torque_nm: f64,
    /// Free for the client (e.g. its own compute time, ns); recorded, never used.
    pub client_value: u64,
}

/// The environment the rig gives an external controller: the iceoryx2 configuration file that
/// opens the rig's resources (its private root path and file prefix).
pub const ENV_ICEORYX2_CONFIG: &str = "TWIP_ICEORYX2_CONFIG";
/// The environment variable naming the rig (`rig.name`): services are under `twip/<rig>/`.
pub const ENV_RIG_NAME: &str = "TWIP_RIG_NAME";
/// The environment variable with the session token, decimal, to put in every command.
pub const ENV_TOKEN: &str = "TWIP_EXTERNAL_TOKEN";

/// The external controller's services of one rig.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ExternalServices {
    /// Rig → client: [`ExternalState`].
    pub state: String,
    /// Rig → client: an event after each state.
    pub state_ready: String,
    /// Client → rig: [`ExternalCommand`].
    pub command: String,
    /// Client → rig: an event after each command (optional).
    pub command_ready: String,
}

impl ExternalServices {
    /// The services of the rig called `rig_name`.
    pub fn for_rig(rig_name: &str) -> Self {
        let name = |s: &str| format!("twip/{rig_name}/external/{s}");
        Self {
            state: name("state"),
            state_ready: name("state-ready"),
            command: name("command"),
            command_ready: name("command-ready"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{align_of, offset_of, size_of};

    /// The offsets docs/external-controller.md prints, field by field.
    #[test]
    fn layouts_are_the_documented_ones() {
        assert_eq!(size_of::<ExternalState>(), 160);
        assert_eq!(align_of::<ExternalState>(), 8);
        let state = [
            (offset_of!(ExternalState, abi_version), 0),
            (offset_of!(ExternalState, flags), 4),
            (offset_of!(ExternalState, seq), 8),
            (offset_of!(ExternalState, sampled_ns), 16),
            (offset_of!(ExternalState, issued_ns), 24),
            (offset_of!(ExternalState, deadline_ns), 32),
            (offset_of!(ExternalState, motion_start_ns), 40),
            (offset_of!(ExternalState, state), 48),
            (offset_of!(ExternalState, target), 80),
            (offset_of!(ExternalState, applied_torque_nm), 112),
            (offset_of!(ExternalState, acting_issued_ns), 120),
            (offset_of!(ExternalState, acting_since_ns), 128),
            (offset_of!(ExternalState, torque_limit_nm), 136),
            (offset_of!(ExternalState, period_ns), 144),
            (offset_of!(ExternalState, design_delay_ns), 152),
        ];
        for (got, want) in state {
            assert_eq!(got, want);
        }
        assert_eq!(size_of::<ExternalCommand>(), 48);
        let command = [
            (offset_of!(ExternalCommand, abi_version), 0),
            (offset_of!(ExternalCommand, reserved), 4),
            (offset_of!(ExternalCommand, state_seq), 8),
            (offset_of!(ExternalCommand, issued_ns), 16),
            (offset_of!(ExternalCommand, token), 24),
            (offset_of!(ExternalCommand, torque_nm), 32),
            (offset_of!(ExternalCommand, client_value), 40),
        ];
        for (got, want) in command {
            assert_eq!(got, want);
        }
    }
}
