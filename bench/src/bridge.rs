//! What the hardware bridge costs per state sample, beside the wire-time floor of its link.
//!
//! The bridge core and the emulated device run together on a simulated clock (as in
//! `twip_bridge::loopback`); per sample period the device's bytes (an IMU and a wheel frame, and
//! now and then a status, heartbeat or pong) are handed to the bridge, and the time from there
//! to a published-ready `StateSample` and the outgoing frames (decode, CRC, estimate, clock
//! mapping, safety checks, arming, torque mapping, encode) is measured per sample. The baseline
//! is the time the sample's two frames take on the wire at the configured baud: the bridge's own
//! cost should be a small fraction of it (target: under 5 µs at p99).
//!
//! Then the full rig runs with the bridge against `twip-rig emulate` on a pseudo-terminal:
//! sensor-to-actuation beyond τ through the emulated link (the bridge measures it from the
//! instant the IMU sampled, on the mapped device clock, to the instant the torque frame is
//! through the wire), beside the link's own floor: a sample's two frames plus a torque frame on
//! the wire.
//!
//! Last, the CAN profile: the full rig with its motors on the emulated 1 Mbit/s bus (two
//! ODrives behind an SLCAN adapter on a PTY; two moteus on CAN-FD behind an fdcanusb),
//! sensor-to-actuation beyond τ beside the floor per control period: the IMU's frame on its
//! serial link plus the bus's frames back to back.
//!
//! Both full-rig measurements run twice, once per `controller.trigger`: on the controller's own
//! 1 kHz deadlines (series `…/hardware-…`, `…/can-…`, `…/moteus-…`) and paced by the device's
//! samples, the controller asleep on the bridge's state event (`…/hardware-sample-…`,
//! `…/can-sample-…`, `…/moteus-sample-…`), each against the same floor, with each run's CPU per
//! second of run.

use super::{BenchOptions, Series};
use anyhow::Context;
use std::hint::black_box;
use std::time::Instant;
use twip_bridge::core::{BridgeCore, Inputs};
use twip_bridge::emulator::Emulator;
use twip_bridge::host::{LinkEvent, wire_time_ns};
use twip_bridge::motors::SerialMotors;
use twip_shared_types::payload::{LatencySummary, StateSample};

use twip_config::Scenario;

/// Bytes on the wire per state sample: an ImuSample (38) and a WheelSample (26) frame.
const SAMPLE_WIRE_BYTES: usize = 38 + 26;

/// Bytes on the wire per torque command frame.
const TORQUE_WIRE_BYTES: usize = 14;

/// Runs both measurements, then the CAN profile's.
pub fn run(scenario: &Scenario, opts: &BenchOptions) -> anyhow::Result<Vec<Series>> {
    let mut series = per_sample(scenario, opts.quick)?;
    // The full rig on a loaded machine can fail (a stall trips a watchdog); the per-sample
    // figures stand on their own, so that is a warning, not the end of the benchmark.
    match through_the_emulator(scenario, opts) {
        Ok(rows) => series.extend(rows),
        Err(e) => tracing::warn!("bench: the rig against the emulator failed, its series are missing: {e:#}"),
    }
    match on_the_simulated_bus(scenario, opts.quick) {
        Ok(rows) => series.extend(rows),
        Err(e) => tracing::warn!("bench: the CAN loopback failed, its series are missing: {e:#}"),
    }
    match through_the_can_bus(scenario, opts) {
        Ok(rows) => series.extend(rows),
        Err(e) => tracing::warn!("bench: the rig on the emulated CAN bus failed, its series are missing: {e:#}"),
    }
    Ok(series)
}

/// The CAN profile in process on a simulated clock (two emulated ODrives 0.6 at 1 Mbit/s, the
/// SLCAN codec both ways): from the instant a command acts to the end of its last torque frame
/// on the wire, beside the two torque frames' own wire time. What the bus adds by itself
/// (arbitration behind the drives' cyclic frames), without the machine's scheduling.
fn on_the_simulated_bus(scenario: &Scenario, quick: bool) -> anyhow::Result<Vec<Series>> {
    use twip_bridge::can::loopback::{self, CanLoopbackConfig};
    use twip_bridge::can::odrive::OdriveMotors;
    use twip_bridge::can::{CanFrame, frame_time_ns};
    let s = scenario.with_overrides(&[
        "plant.hardware.profile=\"can\"".to_string(),
        "plant.hardware.can.protocol=\"odrive-0.6\"".to_string(),
        "plant.hardware.can.bit_rate=1000000".to_string(),
    ])?;
    let hw = &s.hardware;
    let can = hw.can.as_ref().context("the CAN profile")?;
    let twip_config::hardware::CanMotors::Odrive(driver, _) = can.motors else {
        anyhow::bail!("ODrive expected");
    };
    let config = CanLoopbackConfig {
        bridge: hw.bridge,
        robot: can.emulator_config(hw.emulator),
        control_period_ns: s.period_ns,
        duration_ns: if quick { 2_000_000_000 } else { 20_000_000_000 },
        start_margin_ns: 50_000_000,
        controller_timeout_ns: 50_000_000,
        faults: Vec::new(),
        arm_timeout_ns: 5_000_000_000,
    };
    let motors = OdriveMotors::new(driver).map_err(|e| anyhow::anyhow!(e))?;
    // A plain state feedback holds the paper's TWIP upright (B₂ < 0): the bus's timing is
    // what is measured, not the control.
    let mut r = loopback::run(&config, motors, can.emulated_drives(), |_, x, _| {
        Some(200.0 * x[0] + 60.0 * x[1] + 2.0 * x[2] + 4.0 * x[3])
    });
    anyhow::ensure!(!r.command_on_wire_ns.is_empty(), "no command reached the bus");
    let torque = CanFrame::standard(0x00E, &[0; 4]).context("a torque frame")?;
    let floor_ns = 2 * frame_time_ns(&torque, 1_000_000);
    let mut floor = Series::from_summary(
        "bridge/can-torque-frames/1Mbit",
        "bridge",
        "wire-time",
        &constant(floor_ns),
    );
    floor.conditions = "two Set_Input_Torque frames back to back, worst-case stuffing".into();
    let on_wire = summary(&mut r.command_on_wire_ns);
    let mut row =
        Series::from_summary("bridge/can-command-on-wire/1Mbit", "bridge", "wire-time", &on_wire).against(&floor);
    row.conditions = format!(
        "acting → last torque frame through the emulated bus (simulated clock; bus {:.1} % busy)",
        r.bus_load * 100.0
    );
    Ok(vec![floor, row])
}

/// The controller's pacings compared on the hardware paths, each a run of its own: its own
/// deadlines (`controller.trigger = "clock"`, the default, busy-polling for the sample) and each
/// device sample as it arrives (`"sample"`, asleep on the bridge's state event). The prefix of
/// each run's series, and its overrides.
const TRIGGERS: [(&str, &[&str]); 2] = [
    ("", &[]),
    ("sample-", &["controller.trigger=sample", "controller.wake=event"]),
];

/// One rig run of `variant` with `extra` overrides against a fresh `twip-rig emulate` (with
/// `emulator_sets`) on a pseudo-terminal at `link`.
fn on_the_emulator(
    scenario: &Scenario,
    opts: &BenchOptions,
    emulator_sets: &[String],
    link: &std::path::Path,
    variant: &str,
    extra: &[String],
) -> anyhow::Result<Vec<Series>> {
    let mut emulator = twip_bridge_service::emulate::spawn(&opts.exe, &scenario.source, emulator_sets, link)
        .context("the bridge benchmarks need twip-rig emulate")?;
    let result = super::end_to_end::run_variant(scenario, opts, variant, extra);
    let _ = emulator.kill();
    let _ = emulator.wait();
    result
}

/// Each trigger's run of `prefix` (`hardware-`, `can-`) on the emulator, its sensor-to-actuation
/// rows against `floor`, which leads the rows.
fn each_trigger(
    scenario: &Scenario,
    opts: &BenchOptions,
    emulator_sets: &[String],
    link: &std::path::Path,
    prefix: &str,
    extra: &[String],
    floor: Series,
) -> anyhow::Result<Vec<Series>> {
    let mut rows = Vec::new();
    for (tag, sets) in TRIGGERS {
        let mut extra = extra.to_vec();
        extra.extend(sets.iter().map(|s| s.to_string()));
        rows.extend(on_the_emulator(
            scenario,
            opts,
            emulator_sets,
            link,
            &format!("{prefix}{tag}"),
            &extra,
        )?);
    }
    for row in rows.iter_mut().filter(|r| r.name.contains("sensor-to-actuation")) {
        *row = row.clone().against(&floor);
    }
    rows.insert(0, floor);
    Ok(rows)
}

/// A latency measurement, not a safety test: on a loaded machine the emulator or the bridge may
/// stall for tens of ms, which must not end the run.
pub(crate) fn patient_hardware(link: &std::path::Path) -> Vec<String> {
    vec![
        "plant.backend=hardware".to_string(),
        format!("plant.hardware.port=\"{}\"", link.display()),
        "plant.hardware.device_timeout_s=0.5".to_string(),
        "plant.hardware.stale_timeout_s=0.5".to_string(),
        "plant.controller_timeout_s=0.5".to_string(),
        "controller.plant_timeout_s=0.5".to_string(),
    ]
}

/// The CAN profile's motor protocols the full rig runs on: its name in the series, its
/// `plant.hardware.can.protocol`, and the adapter the emulator gives it (SLCAN for classic CAN,
/// an fdcanusb for CAN-FD).
const CAN_PROTOCOLS: [(&str, &str, &str); 2] = [("can-", "odrive-0.6", "slcan"), ("moteus-", "moteus", "fdcanusb")];

/// Bytes on the wire per IMU sample (an ImuSample frame): the CAN profile's IMU stays on its
/// serial link.
const IMU_WIRE_BYTES: usize = 38;

/// The CAN profile at 1 Mbit/s, with two emulated ODrives (0.6, behind an SLCAN adapter) and
/// with two emulated moteus (CAN-FD, data phase at `plant.hardware.can.data_bit_rate`, behind an
/// fdcanusb): the full rig's sensor-to-actuation beyond τ, for each trigger, beside the floor
/// per control period: the IMU sample's frame on its serial link, then the bus's frames back to
/// back (ODrive: 2 Set_Input_Torque + 2 encoder estimates; moteus: per controller the command
/// with its query and the reply, at their CAN-FD lengths).
fn through_the_can_bus(scenario: &Scenario, opts: &BenchOptions) -> anyhow::Result<Vec<Series>> {
    let mut rows = Vec::new();
    for (prefix, protocol, adapter) in CAN_PROTOCOLS {
        match on_the_can_bus(scenario, opts, prefix, protocol, adapter) {
            Ok(r) => rows.extend(r),
            Err(e) => tracing::warn!("bench: the rig on the emulated CAN bus ({protocol}) failed: {e:#}"),
        }
    }
    Ok(rows)
}

/// One protocol's rows of [`through_the_can_bus`].
fn on_the_can_bus(
    scenario: &Scenario,
    opts: &BenchOptions,
    prefix: &str,
    protocol: &str,
    adapter: &str,
) -> anyhow::Result<Vec<Series>> {
    const BIT_RATE: u32 = 1_000_000;
    let can_sets = vec![
        "plant.hardware.profile=\"can\"".to_string(),
        format!("plant.hardware.can.protocol=\"{protocol}\""),
        format!("plant.hardware.can.bit_rate={BIT_RATE}"),
    ];
    std::fs::create_dir_all(&opts.scratch)?;
    let link = opts.scratch.join(format!("emulator-{prefix}tty"));
    let mut extra = can_sets.clone();
    extra.extend(patient_hardware(&link));
    extra.push(format!(
        "plant.hardware.can.interface=\"{adapter}:{}\"",
        twip_bridge_service::emulate::can_link(&link).display()
    ));
    let floor = can_floor(&scenario.with_overrides(&extra)?)?.series();
    each_trigger(scenario, opts, &can_sets, &link, prefix, &extra, floor)
}

/// The CAN profile's floor of sensor-to-actuation: the IMU frame on its serial link (the
/// sample's instant is the IMU's), then the period's command frames on the bus, one per wheel,
/// back to back (the command acts when its last frame has crossed). The drives' replies carry
/// the wheel readings of a later sample: they load the bus but are not on this path.
#[derive(Debug)]
struct CanFloor {
    /// The IMU frame's wire time, ns.
    imu_ns: u64,
    /// The command frames, ns.
    bus_ns: u64,
    name: String,
    /// What is on the bus.
    bus: String,
    baud: u32,
}

/// The floor of the CAN profile of `s` (its motors' protocol, bit rates and the IMU's baud).
fn can_floor(s: &Scenario) -> anyhow::Result<CanFloor> {
    use twip_bridge::can::{CanFrame, frame_time_fd_ns, frame_time_ns};
    use twip_config::hardware::CanMotors;
    let can = s.hardware.can.as_ref().context("the CAN profile")?;
    let baud = s.hardware.bridge.link.baud;
    let mbit = |b: u32| format!("{}Mbit", f64::from(b) / 1e6);
    let (bus_ns, name, bus) = match can.motors {
        CanMotors::Moteus(c, _) => {
            let [command, _reply] = c.frames();
            (
                2 * frame_time_fd_ns(&command, can.bit_rate, can.data_bit_rate),
                format!("bridge/moteus-floor/{}-{}", mbit(can.bit_rate), mbit(can.data_bit_rate)),
                format!(
                    "2 commands with query at CAN-FD length, data phase {} bit/s",
                    can.data_bit_rate
                ),
            )
        }
        CanMotors::Mit(..) => {
            let command = CanFrame::standard(0x001, &[0; 8]).context("an MIT command frame")?;
            (
                2 * frame_time_ns(&command, can.bit_rate),
                format!("bridge/can-floor/{}", mbit(can.bit_rate)),
                "2 MIT commands".to_string(),
            )
        }
        CanMotors::Odrive(..) => {
            let torque = CanFrame::standard(0x00E, &[0; 4]).context("a torque frame")?;
            (
                2 * frame_time_ns(&torque, can.bit_rate),
                format!("bridge/can-floor/{}", mbit(can.bit_rate)),
                "2 Set_Input_Torque".to_string(),
            )
        }
    };
    Ok(CanFloor {
        imu_ns: wire_time_ns(IMU_WIRE_BYTES, baud),
        bus_ns,
        name,
        bus,
        baud,
    })
}

impl CanFloor {
    fn series(&self) -> Series {
        let mut floor = Series::from_summary(
            self.name.clone(),
            "bridge",
            "wire-time",
            &constant(self.imu_ns + self.bus_ns),
        );
        floor.conditions = format!(
            "the IMU frame on its serial link ({IMU_WIRE_BYTES} B at {} baud, {:.1} µs) + on the bus {}, back to \
             back, worst-case stuffing ({:.1} µs; the drives' replies are not on the path)",
            self.baud,
            self.imu_ns as f64 / 1e3,
            self.bus,
            self.bus_ns as f64 / 1e3
        );
        floor
    }
}

/// The full rig with the bridge against the emulator, for each trigger.
fn through_the_emulator(scenario: &Scenario, opts: &BenchOptions) -> anyhow::Result<Vec<Series>> {
    std::fs::create_dir_all(&opts.scratch)?;
    let link = opts.scratch.join("emulator-tty");
    let baud = scenario.hardware.bridge.link.baud;
    let floor_ns = wire_time_ns(SAMPLE_WIRE_BYTES + TORQUE_WIRE_BYTES, baud);
    let mut floor = Series::from_summary(
        format!("bridge/link-floor/{baud}baud"),
        "bridge",
        "wire-time",
        &constant(floor_ns),
    );
    floor.payload_bytes = (SAMPLE_WIRE_BYTES + TORQUE_WIRE_BYTES) as u64;
    floor.conditions = "a sample's two frames and a torque frame on the wire".into();
    each_trigger(scenario, opts, &[], &link, "hardware-", &patient_hardware(&link), floor)
}

fn constant(ns: u64) -> LatencySummary {
    LatencySummary {
        count: 1,
        min_ns: ns,
        p50_ns: ns,
        p90_ns: ns,
        p99_ns: ns,
        p999_ns: ns,
        max_ns: ns,
        mean_ns: ns as f64,
        stddev_ns: 0.0,
    }
}

/// The bridge core per sample on a simulated clock; `quick` takes 2 simulated seconds, else 20.
fn per_sample(scenario: &Scenario, quick: bool) -> anyhow::Result<Vec<Series>> {
    let hw = &scenario.hardware;
    let samples: u64 = if quick { 2_000 } else { 20_000 };
    let t0 = 1_000_000_000u64;
    let mut device = Emulator::new(hw.emulator, t0);
    let mut bridge = BridgeCore::new(hw.bridge, SerialMotors::new(hw.bridge.link.estimator.wheels), t0);
    let period = 1_000_000_000 / u64::from(hw.emulator.imu_rate_hz.max(1));
    let mut from_device = Vec::with_capacity(1024);
    let mut to_device = Vec::with_capacity(1024);
    let mut costs = Vec::with_capacity(samples as usize);
    let mut seq = 0u64;
    let mut now = t0;
    for k in 0..samples + 500 {
        now += period;
        device.advance(now);
        from_device.clear();
        device.take_output(now, |b| from_device.extend_from_slice(b));
        to_device.clear();
        let started = Instant::now();
        let mut published = None;
        bridge.receive(now, &from_device, |e| {
            if let LinkEvent::State(s) = e {
                published = Some(StateSample {
                    seq,
                    sampled_ns: s.measured_ns,
                    sent_ns: now,
                    motion_start_ns: 0,
                    state: s.state,
                    applied_torque_nm: 0.0,
                    acting_issued_ns: 0,
                    acting_since_ns: 0,
                    flags: 0,
                    reserved: 0,
                });
                seq += 1;
            }
        });
        bridge.tick(now, &Inputs::nominal(true), |b| to_device.extend_from_slice(b));
        let elapsed = started.elapsed().as_nanos() as u64;
        black_box(published);
        device.receive(now, &to_device);
        if k >= 500 {
            costs.push(elapsed); // after the warm-up (the first Hello, the first pongs)
        }
    }
    let cost = summary(&mut costs);
    let floor_ns = wire_time_ns(SAMPLE_WIRE_BYTES, hw.bridge.link.baud);
    let floor = constant(floor_ns);
    let baud = hw.bridge.link.baud;
    let mut floor = Series::from_summary(format!("bridge/wire-floor/{baud}baud"), "bridge", "wire-time", &floor);
    floor.payload_bytes = SAMPLE_WIRE_BYTES as u64;
    floor.conditions = format!("{SAMPLE_WIRE_BYTES} B per sample at {baud} baud 8N1");
    let mut per_sample = Series::from_summary("bridge/core/per-sample", "bridge", "step", &cost).against(&floor);
    per_sample.rate_hz = f64::from(hw.emulator.imu_rate_hz);
    per_sample.conditions = "decode + estimate + state sample + tick (simulated clock)".into();
    Ok(vec![floor, per_sample])
}

/// Percentiles of `values`, ns.
pub(crate) fn summary(values: &mut [u64]) -> LatencySummary {
    values.sort_unstable();
    let n = values.len();
    let at = |q: f64| {
        values
            .get(((n as f64 - 1.0) * q).round() as usize)
            .copied()
            .unwrap_or(0)
    };
    let mean = values.iter().sum::<u64>() as f64 / n.max(1) as f64;
    let var = values.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n.max(1) as f64;
    LatencySummary {
        count: n as u64,
        min_ns: at(0.0),
        p50_ns: at(0.5),
        p90_ns: at(0.9),
        p99_ns: at(0.99),
        p999_ns: at(0.999),
        max_ns: at(1.0),
        mean_ns: mean,
        stddev_ns: var.sqrt(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn can(protocol: &str, interface: &str) -> Scenario {
        Scenario::paper()
            .with_overrides(&[
                "plant.hardware.profile=\"can\"".to_string(),
                format!("plant.hardware.can.protocol=\"{protocol}\""),
                "plant.hardware.can.bit_rate=1000000".to_string(),
                format!("plant.hardware.can.interface=\"{interface}\""),
            ])
            .unwrap()
    }

    #[test]
    fn the_can_floors_count_the_imu_on_its_serial_link_and_the_command_frames() {
        for s in [
            can("odrive-0.6", "slcan:/dev/ttyACM0"),
            can("moteus", "fdcanusb:/dev/ttyACM0"),
        ] {
            let f = can_floor(&s).unwrap();
            let baud = s.hardware.bridge.link.baud;
            // 38 bytes of 10 bits (8N1) each.
            assert_eq!(f.imu_ns, (380 * 1_000_000_000u64).div_ceil(u64::from(baud)), "{f:?}");
            let row = f.series();
            assert_eq!(row.p50_ns, (f.imu_ns + f.bus_ns) as f64);
            assert!(
                row.conditions.contains("IMU frame on its serial link"),
                "{}",
                row.conditions
            );
        }
        // Set_Input_Torque, ISO 11898-1 classic base frame with 4 data bytes: SOF 1, id 11,
        // RTR 1, IDE 1, r0 1, DLC 4, data 32, CRC 15 (66 bits that stuff: at most 16 stuff bits),
        // CRC delimiter 1, ACK 2, EOF 7, IFS 3: 95 bits, 95 µs at 1 Mbit/s; two wheels.
        let o = can_floor(&can("odrive-0.6", "slcan:/dev/ttyACM0")).unwrap();
        assert_eq!(o.bus_ns, 2 * 95_000, "{o:?}");
        // moteus at 1 kHz fills 43.4 % of the 1 / 5 Mbit/s bus with two command-and-reply pairs
        // (tests/can.rs, from the ISO 11898-1:2015 lengths): the commands alone are less.
        let m = can_floor(&can("moteus", "fdcanusb:/dev/ttyACM0")).unwrap();
        assert!(m.bus_ns > 100_000 && m.bus_ns < 434_000 - 100_000, "{m:?}");
        assert_eq!(m.name, "bridge/moteus-floor/1Mbit-5Mbit");
    }
}
