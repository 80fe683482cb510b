//! The validated hardware bridge: what the bridge, the emulator and the CAN drivers are given.
//! The schema of its sections is re-exported here too, so `twip_config::hardware::*` has both.

pub use crate::schema::{
    AxisName, CanSection, DialectName, EmulatorSection, FaultName, HardwareProfile, HardwareSection, ImuSection,
    MitFirmwareName, MitRangesSection, PlantBackend, ProtocolName, ReplyStyleName,
};
use std::path::{Path, PathBuf};
use twip_bridge::can::EmulatedDrive;
use twip_bridge::can::bus::{AdapterKind, CanEmulatorConfig, CanFault};
use twip_bridge::can::mit::{EmulatedMit, EmulatedMitConfig, MitConfig};
use twip_bridge::can::moteus::{EmulatedMoteus, EmulatedMoteusConfig, MoteusConfig};
use twip_bridge::can::odrive::{EmulatedOdrive, EmulatedOdriveConfig, OdriveConfig};
use twip_bridge::can::slcan::{Dialect, ReplyStyle};
use twip_bridge::core::BridgeConfig;
use twip_bridge::emulator::{EmulatorConfig, Fault};
use twip_shared_types::TimeNs;

/// Where the CAN bus is: the `interface` string of `[plant.hardware.can]`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum CanInterface {
    /// An SLCAN adapter on this serial port.
    Slcan(PathBuf),
    /// A Linux CAN network interface (can0).
    SocketCan(String),
    /// An mjbots fdcanusb (CAN-FD) on this serial port.
    Fdcanusb(PathBuf),
}

impl CanInterface {
    /// Parses `slcan:/dev/ttyACM0`, `socketcan:can0` or `fdcanusb:/dev/ttyACM0`.
    pub fn parse(text: &str) -> Result<Self, String> {
        match text.split_once(':') {
            Some(("slcan", path)) if !path.is_empty() => Ok(Self::Slcan(PathBuf::from(path))),
            Some(("fdcanusb", path)) if !path.is_empty() => Ok(Self::Fdcanusb(PathBuf::from(path))),
            Some(("socketcan", name)) if !name.is_empty() && name.len() < 16 && !name.contains('/') => {
                Ok(Self::SocketCan(name.to_owned()))
            }
            _ => Err(format!(
                "\"{text}\" is not a CAN interface: \"slcan:<serial port>\" (e.g. slcan:/dev/ttyACM0), \
                 \"socketcan:<interface>\" (e.g. socketcan:can0, at most 15 characters) or \
                 \"fdcanusb:<serial port>\" (e.g. fdcanusb:/dev/ttyACM0)"
            )),
        }
    }
}

impl std::fmt::Display for CanInterface {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Slcan(p) => write!(f, "slcan:{}", p.display()),
            Self::SocketCan(n) => write!(f, "socketcan:{n}"),
            Self::Fdcanusb(p) => write!(f, "fdcanusb:{}", p.display()),
        }
    }
}

/// Where the CAN profile's emulated adapter (SLCAN or fdcanusb) is linked: beside the serial
/// link, `<link>.can`.
pub fn can_link(link: &Path) -> PathBuf {
    let mut name = link.as_os_str().to_owned();
    name.push(".can");
    PathBuf::from(name)
}

/// The validated hardware configuration.
#[derive(Clone, Debug, PartialEq)]
pub struct Hardware {
    /// What plays the plant.
    pub backend: PlantBackend,
    /// The port the bridge opens (the emulator's link when the emulator is enabled).
    pub port: PathBuf,
    /// The bridge core's configuration.
    pub bridge: BridgeConfig,
    /// The emulator's.
    pub emulator: EmulatorConfig,
    /// The launcher starts the emulator.
    pub emulator_enabled: bool,
    /// Where the emulator links its pseudo-terminal.
    pub emulator_link: PathBuf,
    /// A fault for the emulator, and when (ns after its start).
    pub fault: Option<(TimeNs, Fault)>,
    /// The CAN profile, when `plant.hardware.profile = "can"`.
    pub can: Option<CanProfile>,
    /// A fault for the emulated CAN robot, and when (ns after its start).
    pub can_fault: Option<(TimeNs, CanFault)>,
}

/// The motors' protocol, configured.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CanMotors {
    /// ODrive CANSimple: the host driver's and the two emulated drives' settings.
    Odrive(OdriveConfig, [EmulatedOdriveConfig; 2]),
    /// MIT mode.
    Mit(MitConfig, [EmulatedMitConfig; 2]),
    /// moteus over CAN-FD.
    Moteus(MoteusConfig, [EmulatedMoteusConfig; 2]),
}

impl CanMotors {
    /// CAN-FD frames: the adapter must be an FD one (fdcanusb, SocketCAN with FD).
    pub fn needs_fd(&self) -> bool {
        matches!(self, Self::Moteus(..))
    }
}

/// The validated CAN profile.
#[derive(Clone, Debug, PartialEq)]
pub struct CanProfile {
    /// Where the bus is.
    pub interface: CanInterface,
    /// Bit/s (CAN-FD: the nominal rate).
    pub bit_rate: u32,
    /// CAN-FD's data phase, bit/s.
    pub data_bit_rate: u32,
    /// The SLCAN dialect.
    pub dialect: Dialect,
    /// The SLCAN port's baud.
    pub slcan_baud: u32,
    /// The protocol and its drivers.
    pub motors: CanMotors,
    /// The emulated adapter's reply style.
    pub reply_style: ReplyStyle,
    /// The configured cyclic messages' share of the bus, 0..1.
    pub bus_load: f64,
}

impl CanProfile {
    /// The emulated drives of this configuration (left, right).
    pub fn emulated_drives(&self) -> Vec<Box<dyn EmulatedDrive + Send>> {
        match self.motors {
            CanMotors::Odrive(_, d) => d
                .iter()
                .map(|c| Box::new(EmulatedOdrive::new(*c)) as Box<dyn EmulatedDrive + Send>)
                .collect(),
            CanMotors::Mit(_, d) => d
                .iter()
                .map(|c| Box::new(EmulatedMit::new(*c)) as Box<dyn EmulatedDrive + Send>)
                .collect(),
            CanMotors::Moteus(_, d) => d
                .iter()
                .map(|c| Box::new(EmulatedMoteus::new(*c)) as Box<dyn EmulatedDrive + Send>)
                .collect(),
        }
    }

    /// The robot behind the emulated adapter, around the serial `device`.
    pub fn emulator_config(&self, device: EmulatorConfig) -> CanEmulatorConfig {
        CanEmulatorConfig {
            device,
            bit_rate: self.bit_rate,
            reply_style: self.reply_style,
            dialect: self.dialect,
            usb_latency_ns: 0,
            // The emulator gives an FD protocol an fdcanusb, the others an SLCAN adapter.
            adapter: if self.motors.needs_fd() {
                AdapterKind::Fdcanusb
            } else {
                AdapterKind::Slcan
            },
            data_bit_rate: self.data_bit_rate,
        }
    }
}
