//! Real hardware: the serial port, the emulator process and the probe.
//!
//! The protocol, estimation, safety and the emulated device are the pure `twip-bridge` crate;
//! this module holds their I/O shells: [`serial`] opens a port (and warns about a USB-serial
//! latency timer), [`emulate`] runs the emulator in real time on a pseudo-terminal, [`probe`]
//! asks a device who it is and shows live values. The bridge process itself, which replaces the
//! plant in the rig, is `crate::rig::bridge`.

pub mod can;
pub mod config;
pub mod emulate;
pub mod probe;
pub mod serial;
