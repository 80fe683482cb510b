//! `twip-rig hw probe`: who is on the other end of a serial port, how fast it sends, and its live
//! values, without ever arming it; with `--can`, which nodes are on a CAN bus, their state and
//! errors ([`run_can`]).

use crate::serial::{open, read_some, write_all};
use anyhow::Context;
use twip_config::Scenario;

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use twip_bridge::host::{Control, HostLink, LinkEvent};
use twip_bridge::message::{
    CAP_ACCEL, CAP_ENCODER_VELOCITY, CAP_ENCODERS, CAP_FUSED_PITCH, CAP_GYRO, CAP_WATCHDOG, FAULT_NAMES,
};
use twip_bridge::motors::SerialMotors;
use twip_runtime::{monotonic_now_ns, sleep_until_ns};

/// What the probe saw.
#[derive(Clone, Debug, Default)]
pub struct ProbeReport {
    /// The device's Hello.
    pub hello: Option<twip_bridge::message::Hello>,
    /// State estimates per second.
    pub state_rate_hz: f64,
    /// Good frames per second.
    pub frame_rate_hz: f64,
    /// Bad frames.
    pub bad_frames: u64,
    /// The device clock's drift against the host's, ppm (positive: the device runs fast).
    pub drift_ppm: Option<f64>,
    /// The last state.
    pub state: Option<[f64; 4]>,
}

/// Probes `port` for `seconds`, printing live values; `port`/`baud` override the configuration.
pub fn run(
    scenario: &Scenario,
    port: Option<&Path>,
    baud: Option<u32>,
    seconds: f64,
    stop: &AtomicBool,
) -> anyhow::Result<ProbeReport> {
    let hw = &scenario.hardware;
    let port = port.unwrap_or(&hw.port);
    let baud = baud.unwrap_or(hw.bridge.link.baud);
    let mut tty = open(port, baud)?;
    let mut config = hw.bridge.link;
    config.arming.enabled = false; // a probe never arms
    config.baud = baud;
    let start = monotonic_now_ns();
    let mut link = HostLink::new(config, SerialMotors::new(config.estimator.wheels), start);
    let end = start + (seconds.max(0.1) * 1e9) as u64;
    let mut buf = [0u8; 4096];
    let mut states = 0u64;
    let mut next_print = start + 250_000_000;
    let mut report = ProbeReport::default();
    let mut printed_hello = false;
    let mut out = Vec::with_capacity(256);
    let mut rejections = 0u32;
    let gone = || format!("{}: the device is gone (unplugged, or its end closed)", port.display());
    while monotonic_now_ns() < end && !stop.load(Ordering::Relaxed) {
        let now = monotonic_now_ns();
        let n = read_some(&mut tty, &mut buf).with_context(|| format!("reading {}", gone()))?;
        link.receive(now, &buf[..n], |e| match e {
            LinkEvent::Rejected(v) => {
                rejections += 1;
                if rejections <= 10 {
                    println!("bad sample, not used: {v}");
                }
            }
            LinkEvent::State(_) => states += 1,
            LinkEvent::Status(s) if s.faults != 0 => {
                let names: Vec<&str> = (0..8)
                    .filter(|b| s.faults & (1 << b) != 0)
                    .map(|b| FAULT_NAMES[b])
                    .collect();
                println!("status: state {} faults {}", s.state, names.join(","));
            }
            _ => {}
        });
        if let (Some(h), false) = (link.hello(), printed_hello) {
            printed_hello = true;
            let caps: Vec<&str> = [
                (CAP_GYRO, "gyro"),
                (CAP_ACCEL, "accel"),
                (CAP_FUSED_PITCH, "fused-pitch"),
                (CAP_ENCODERS, "encoders"),
                (CAP_ENCODER_VELOCITY, "encoder-velocity"),
                (CAP_WATCHDOG, "watchdog"),
            ]
            .iter()
            .filter(|(bit, _)| h.capabilities & bit != 0)
            .map(|(_, n)| *n)
            .collect();
            println!(
                "device {:#010x} firmware {} protocol {} ({}): IMU {} Hz, wheels {} Hz, {} counts/rev, max torque {} N·m, watchdog up to {} ms, [{}]",
                h.device_id,
                h.firmware_version,
                h.protocol_version,
                if h.protocol_version == twip_bridge::message::PROTOCOL_VERSION {
                    "compatible"
                } else {
                    "INCOMPATIBLE"
                },
                h.imu_rate_hz,
                h.wheel_rate_hz,
                h.encoder_counts_per_rev,
                h.max_torque_nm,
                h.max_watchdog_ms,
                caps.join(" ")
            );
            if let Some((reason, detail)) = link.hello_refusal() {
                println!("the bridge would refuse this device ({}): {detail}", reason.name());
            }
        }
        out.clear();
        link.poll(now, &Control::idle(false), |b| out.extend_from_slice(b));
        write_all(&mut tty, &out).with_context(|| format!("writing {}", gone()))?;
        if now >= next_print {
            next_print = now + 250_000_000;
            if let Some(x) = link.state() {
                println!(
                    "φ = {:+.4} rad  φ̇ = {:+.4} rad/s  x = {:+.4} m  ẋ = {:+.4} m/s",
                    x[0], x[1], x[2], x[3]
                );
            }
        }
        sleep_until_ns(now + 1_000_000);
    }
    let elapsed = (monotonic_now_ns() - start) as f64 * 1e-9;
    let c = link.counters();
    report.hello = link.hello();
    report.state_rate_hz = states as f64 / elapsed;
    report.frame_rate_hz = c.frames as f64 / elapsed;
    report.bad_frames = c.bad_frames;
    report.drift_ppm = link.clock().rate_ns_per_us().map(|r| (1000.0 / r - 1.0) * 1e6);
    report.state = link.state();
    println!(
        "{:.0} state samples/s, {:.0} frames/s, {} bad frames, {} lost by sequence, {} bad samples ({}), clock drift {}",
        report.state_rate_hz,
        report.frame_rate_hz,
        c.bad_frames,
        c.seq_gaps,
        link.bad_samples().total(),
        link.bad_samples().summary(),
        report.drift_ppm.map_or("unknown".into(), |d| format!("{d:+.1} ppm"))
    );
    if let Some((reason, detail)) = link.cause().filter(|c| Some(*c) != link.hello_refusal()) {
        println!("the bridge would refuse this device ({}): {detail}", reason.name());
    }
    if report.hello.is_none() {
        anyhow::bail!(
            "no Hello from {} within {seconds} s: check the port, the baud rate ({baud}) and the firmware \
             (docs/serial-protocol.md)",
            port.display()
        );
    }
    Ok(report)
}

/// Listens on the CAN bus at `interface` for `seconds` and lists the nodes heard with their
/// state and errors. MIT motors speak only when spoken to: the configured MIT ids (or 1..=8) get
/// an exit-motor-mode frame (their safe state, no motion) every 100 ms; on a CAN-FD interface
/// (fdcanusb, or `protocol = "moteus"`) the moteus ids (configured, or 1..=8) get a query that
/// writes nothing. Nothing is armed.
pub fn run_can(
    scenario: &Scenario,
    interface: &str,
    bit_rate: Option<u32>,
    seconds: f64,
    stop: &AtomicBool,
) -> anyhow::Result<Vec<twip_bridge::can::probe::NodeSummary>> {
    use crate::can::{CanInterface, TransportError};
    use twip_bridge::can::mit::MitRanges;
    use twip_bridge::can::odrive::OdriveGeneration;
    use twip_bridge::can::probe::{Heard, mit_wake_frames, moteus_query_frames};
    use twip_config::hardware::CanMotors;
    let section = &scenario.file.plant.hardware.can;
    let interface = CanInterface::parse(interface).map_err(|e| anyhow::anyhow!("--can: {e}"))?;
    let bit_rate = bit_rate.unwrap_or(section.bit_rate);
    let profile = scenario.hardware.can.as_ref();
    let dialect = profile.map_or(twip_bridge::can::slcan::Dialect::Canable, |c| c.dialect);
    let fd = matches!(interface, CanInterface::Fdcanusb(_)) || profile.is_some_and(|c| c.motors.needs_fd());
    let (generation, ranges, mit_ids): (Option<OdriveGeneration>, Option<MitRanges>, Vec<u8>) =
        match profile.map(|c| c.motors) {
            Some(CanMotors::Odrive(c, _)) => (Some(c.generation), None, Vec::new()),
            Some(CanMotors::Mit(c, _)) => (None, Some(c.ranges[0]), c.motor_ids.to_vec()),
            Some(CanMotors::Moteus(..)) => (None, None, Vec::new()),
            None if fd => (None, None, Vec::new()),
            None => (None, None, (1..=8).collect()),
        };
    let moteus_ids: Vec<u8> = match profile.map(|c| c.motors) {
        Some(CanMotors::Moteus(c, _)) => c.ids.to_vec(),
        _ if fd => (1..=8).collect(),
        _ => Vec::new(),
    };
    let data_rate = profile.map_or(section.data_bit_rate, |c| c.data_bit_rate);
    let mut port = crate::can::open(
        &interface,
        bit_rate,
        dialect,
        section.slcan_baud,
        fd.then_some(data_rate),
    )?;
    println!("listening on {interface} at {bit_rate} bit/s for {seconds} s");
    let mut heard = Heard::new(generation, ranges);
    let start = monotonic_now_ns();
    let end = start + (seconds.max(0.1) * 1e9) as u64;
    let mut next_wake = start;
    let mut bus_off = false;
    while monotonic_now_ns() < end && !stop.load(Ordering::Relaxed) {
        let now = monotonic_now_ns();
        if now >= next_wake && !(mit_ids.is_empty() && moteus_ids.is_empty()) {
            next_wake = now + 100_000_000;
            let wake = mit_wake_frames(mit_ids.iter().copied());
            for f in wake.iter().chain(&moteus_query_frames(moteus_ids.iter().copied())) {
                match port.transmit(f) {
                    Ok(_) | Err(nb::Error::WouldBlock) => {}
                    Err(nb::Error::Other(TransportError::BusOff)) => bus_off = true,
                    Err(nb::Error::Other(e)) => return Err(e.into()),
                }
            }
        }
        loop {
            match port.receive() {
                Ok(f) => heard.push(monotonic_now_ns(), &f),
                Err(nb::Error::WouldBlock) => break,
                Err(nb::Error::Other(TransportError::BusOff)) => {
                    bus_off = true;
                    break;
                }
                Err(nb::Error::Other(e)) => return Err(e.into()),
            }
        }
        sleep_until_ns(now + 1_000_000);
    }
    let nodes = heard.nodes();
    for n in &nodes {
        println!("{n}");
    }
    println!(
        "{} nodes, {} frames heard; {}",
        nodes.len(),
        heard.frames(),
        port.describe()
    );
    if bus_off {
        anyhow::bail!(
            "{interface}: the CAN controller is bus-off (wrong bit rate, no termination, or no other node acknowledging)"
        );
    }
    if nodes.is_empty() {
        anyhow::bail!(
            "no node heard on {interface} within {seconds} s: check the bit rate ({bit_rate}), the wiring \
             (CAN_H, CAN_L, GND, 120 Ω at both ends) and that the drives send heartbeats"
        );
    }
    Ok(nodes)
}
