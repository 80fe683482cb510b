//! The hardware bridge's pure core: everything between the serial bytes of a microcontroller and
//! the rig's state samples and torque commands, with no I/O (the bridge process,
//! `twip-bridge-service`, does the reading, writing and sleeping).
//!
//! - [`cobs`], [`crc`], [`message`], [`stream`]: the protocol of docs/serial-protocol.md.
//! - [`estimator`]: X = [φ, φ̇, x, ẋ] from the IMU and the wheel encoders.
//! - [`clock`]: device clock → host clock from ping/pong exchanges.
//! - [`torque`]: the total wheel torque u → two motor torques.
//! - [`plausibility`]: every value the device sends checked before anything uses it.
//! - [`arming`]: when the motors may be driven and why they were stopped; [`cause`]: the detail
//!   of a stop, as the verdict names it.
//! - [`host`]: all of the above as the host's link to one device ([`host::HostLink`]).
//! - [`motors`]: the motor interface CAN drivers plug into.
//! - [`can`]: CAN frames, their wire time, and the seams of the CAN motor protocols.
//! - [`emulator`]: the device side, driving the `twip-plant` model behind the same bytes.
//!
//! ```
//! use twip_bridge::message::{Message, MAX_WIRE_FRAME, encode_frame};
//! use twip_bridge::stream::{Decoded, FrameDecoder};
//! let mut wire = [0u8; MAX_WIRE_FRAME];
//! let n = encode_frame(0, &Message::Heartbeat { uptime_ms: 7 }, &mut wire);
//! assert_eq!(&wire[..n], &[0x02, 0x50, 0x02, 0x07, 0x01, 0x01, 0x03, 0xA9, 0x2F, 0x00]);
//! let mut decoder = FrameDecoder::new();
//! decoder.push(&wire[..n], |d| assert_eq!(d, Decoded::Frame(Message::Heartbeat { uptime_ms: 7 })));
//! ```

pub mod arming;
pub mod can;
pub mod cause;
pub mod clock;
pub mod cobs;
pub mod core;
pub mod crc;
pub mod emulator;
pub mod estimator;
pub mod host;
pub mod loopback;
pub mod matched;
pub mod message;
pub mod motors;
pub mod plausibility;
pub mod stream;
pub mod torque;
