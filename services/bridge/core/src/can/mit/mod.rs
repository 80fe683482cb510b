//! "MIT mode": the CAN protocol of the mini-cheetah motor controller firmware, spoken by CubeMars
//! AK actuators and many clones. `codec`: the frames and the firmware's fixed-point packing;
//! `driver`: the host driver for two wheels ([`MitMotors`], the MIT state machine in the
//! [`CanDriver`](super::drive::CanDriver) skeleton); `emulator`: an emulated motor ([`EmulatedMit`]).
//!
//! Sources (cited below by short name):
//! - `bgkatz`: bgkatz/motorcontrol (the reference firmware), Core/Src/can.c (`pack_reply`,
//!   `unpack_cmd`), Core/Src/math_ops.c (`float_to_uint`, `uint_to_float`), Core/Src/
//!   stm32f4xx_it.c (`CAN1_RX0_IRQHandler`: one reply per frame received, packed before the
//!   frame is handled; the special frames), Core/Src/fsm.c (the command timeout), Core/Src/main.c
//!   (defaults: CAN_TIMEOUT 1000 loop cycles, P ±12.5, V ±65, KP 0..500, KD 0..5, I_MAX 40),
//!   Core/Inc/hw_config.h (DT = 25 µs: 1000 cycles = 25 ms).
//! - `tmotor`: neurobionics/TMotorCANControl src/TMotorCANControl/mit_can.py (the CubeMars AK
//!   ranges per model from the CubeMars datasheets, the error codes of the 8-byte reply, and the
//!   note that the motor's position wraps at the ends of its range).
//!
//! A command is 8 bytes to the motor's id: position 16 bit, velocity 12, kp 12, kd 12, feed-
//! forward torque 12, MSB first; each value maps linearly on its range:
//! `u = (int)((x − min)·(2^bits − 1)/(max − min))` (truncated, in f32, no clamp in the firmware:
//! the host clamps). The reply goes to the master id: motor id, position 16, velocity 12,
//! torque 12, then (bgkatz) the bus voltage on 8 bits over 0..40 V, or (CubeMars) temperature and
//! an error code. The position wraps (its 16 bits are the low bits of a larger integer), so the
//! host unwraps it from reply to reply.

mod codec;
mod driver;
mod emulator;

pub use codec::*;
pub use driver::{Kind, Mit, MitConfig, MitFault, MitMotors};
pub use emulator::{EmulatedMit, EmulatedMitConfig};
