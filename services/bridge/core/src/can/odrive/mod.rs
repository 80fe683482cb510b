//! ODrive CANSimple: the protocol of ODrive v3 firmware 0.5.x and of ODrive Pro/S1/Micro firmware
//! 0.6.x. `codec`: identifiers, enums, frames and messages; `driver`: the host driver for two
//! wheels ([`OdriveMotors`], the CANSimple state machine in the [`CanDriver`](super::drive::CanDriver)
//! skeleton); `emulator`: an emulated axis ([`EmulatedOdrive`]).
//!
//! Sources (cited below by short name):
//! - `can_simple 0.5.6`: odriverobotics/ODrive tag fw-v0.5.6, Firmware/communication/can/
//!   can_simple.{hpp,cpp} (command ids, payloads, heartbeat layout, the watchdog fed by every frame).
//! - `enums 0.5.6`: same tag, tools/odrive/enums.py (generated from Firmware/odrive-interface.yaml).
//! - `controller 0.5.6`: same tag, Firmware/MotorControl/controller.{hpp,cpp} (the velocity limit
//!   in torque mode, its defaults).
//! - `axis 0.5.6`: same tag, Firmware/MotorControl/axis.{hpp,cpp} (state machine, watchdog,
//!   CAN message rate defaults).
//! - `arduino 0.6`: odriverobotics/ODriveArduino src/can_simple_messages.hpp and src/ODriveEnums.h
//!   (the 0.6 messages and enums).
//!
//! One node is one axis: the 11-bit identifier is `node_id << 5 | cmd_id`, payloads are
//! little-endian, floats IEEE-754 f32; positions in turns, velocities in turns/s, torques in N·m.
//! CANSimple carries no timestamps: a reading is stamped with the instant it was heard.
//!
//! The device watchdog (`axis.config.enable_watchdog`, `axis.config.watchdog_timeout`) cannot be
//! read or written over CANSimple: 0.5.6 has no message for it (can_simple.hpp's command list),
//! and 0.6 reaches configuration only through the endpoint-access messages whose endpoint ids
//! are specific to each firmware build (its flat_endpoints.json). So the driver cannot check it:
//! it warns at every arm with the settings to make, and relies on the command stream feeding it
//! (0.5.6: every frame addressed to the axis feeds it, can_simple.cpp `do_command`).

mod codec;
mod driver;
mod emulator;

pub use codec::*;
pub use driver::{Odrive, OdriveConfig, OdriveFault, OdriveLimits, OdriveMotors};
pub use emulator::{EmulatedOdrive, EmulatedOdriveConfig};
