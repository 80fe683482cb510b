//! moteus (mjbots r4.x, n1, c1): the register protocol over CAN-FD. `codec`: ids, the multiplex
//! subframes, the registers' mappings, modes and faults; `driver`: the host driver for two wheels
//! ([`MoteusMotors`], the moteus state machine in the [`CanDriver`](super::drive::CanDriver)
//! skeleton); `emulator`: an emulated controller ([`EmulatedMoteus`]).
//!
//! Sources (mjbots/moteus at db1a7623, cited by file): `docs/protocol/can.md` (ids, subframes,
//! the example frame and reply), `docs/protocol/registers.md` (mappings, registers 0x000..0x02b,
//! modes, fault codes), `docs/reference/configuration.md` (`servo.default_timeout_s`,
//! `servo.timeout_mode`), `docs/guides/control-modes.md` (pure torque: position NaN, kp, kd and
//! ilimit scales 0, a feed-forward torque), `lib/cpp/mjbots/moteus/moteus_multiplex.h` (integer
//! encoding: truncated, saturated at ±max, the most negative reserved for NaN) and its tests,
//! `lib/python/moteus/moteus.py` (the default query), `lib/rust/moteus-protocol/src/fdcanusb.rs`
//! (the fdcanusb lines).
//!
//! Our own codec, not mjbots' `moteus` crate (0.5.x, Apache-2.0): the crate is not in this
//! machine's cargo registry (offline for new crates); its default `serialport` feature builds
//! serialport with libudev, which this build must not need; and the part we would use,
//! `moteus-protocol`, pulls in a proc-macro crate (`moteus-derive`, with syn) and `num_enum` into
//! a core that depends on nothing but the rig's own crates and embedded-can. What the rig needs
//! — two frames to send, one reply to read, the fdcanusb lines — is small, and it must check every
//! value before use in the rig's own way, which a client library does not do.
//!
//! The host commands each controller every control period with one CAN-FD frame (extended id
//! 0x80NN: from source 0, reply asked) carrying the torque command and the query; the controller
//! answers with one frame (standard id 0xNN00) of mode, position, velocity, torque, voltage,
//! temperature and fault. A controller not commanded for its watchdog timeout (register 0x027,
//! written in every command; 0 falls back to `servo.default_timeout_s`) latches the position
//! timeout mode (11) and applies `servo.timeout_mode`'s behaviour until a stop (mode 0) arrives.

mod codec;
mod driver;
mod emulator;

pub use codec::*;
pub use driver::{Moteus, MoteusConfig, MoteusFault, MoteusMotors};
pub use emulator::{EmulatedMoteus, EmulatedMoteusConfig};
