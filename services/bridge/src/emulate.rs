//! `twip-rig emulate`: the emulated microcontroller, in real time, on a pseudo-terminal.
//!
//! Creates a PTY pair (`serialport::TTYPort::pair`, openpt/grantpt/unlockpt underneath), links
//! the slave side at `emulator.link` (so `plant.hardware.port` can name a fixed path), prints
//! the slave's path, and runs [`twip_bridge::emulator::Emulator`] on CLOCK_MONOTONIC: bytes from
//! the bridge are fed in as they arrive, the model advances in its RK4 steps, and each frame is
//! written to the PTY when its last byte would have left the wire at the configured baud.
//!
//! In the CAN profile (`plant.hardware.profile = "can"`) the device is the IMU only and a second
//! PTY, linked at `<link>.can`, is an SLCAN adapter with two emulated ODrives or MIT motors on
//! its bus, or an fdcanusb with two emulated moteus ([`CanEmulator`]): the same plant, driven by
//! the drives' torques.

use crate::serial::{pollfd, read_some, sleep_or_readable, write_all};
use anyhow::Context;
use serialport::{SerialPort, TTYPort};
use std::io::Write;
use std::os::fd::AsRawFd;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;
use twip_bridge::can::bus::CanEmulator;
use twip_bridge::emulator::Emulator;
use twip_config::Scenario;
pub use twip_config::hardware::can_link;
use twip_config::hardware::{CanMotors, CanProfile};
use twip_runtime::{monotonic_now_ns, sleep_until_ns};

/// How often the emulator loop runs at most, ns (the plant's RK4 step by default).
const POLL_NS: u64 = 100_000;

/// A PTY pair whose slave is linked at `link`: the master (non-blocking reads), the slave
/// (kept open so reads never see EIO while the peer is away) and its path.
fn linked_pty(link: &Path) -> anyhow::Result<(TTYPort, TTYPort, String)> {
    let (mut master, slave) = TTYPort::pair().context("cannot create a pseudo-terminal for the emulator")?;
    // Reads and writes never wait: the loop sleeps in `sleep_or_readable` until bytes come or
    // the next frame is due, so a frame leaves on time.
    master
        .set_timeout(Duration::ZERO)
        .context("cannot set the PTY timeout")?;
    let slave_path = slave.name().context("the pseudo-terminal has no name")?;
    if std::fs::symlink_metadata(link).is_ok_and(|m| m.file_type().is_symlink()) {
        std::fs::remove_file(link).with_context(|| format!("cannot replace {} (emulator.link)", link.display()))?;
    }
    std::os::unix::fs::symlink(&slave_path, link)
        .with_context(|| format!("cannot link {} to {slave_path} (emulator.link)", link.display()))?;
    Ok((master, slave, slave_path))
}

/// Writes `bytes` to a PTY master; a full PTY with no reader loses them (counted), as a UART
/// with nobody listening.
fn write_or_drop(master: &mut TTYPort, bytes: &[u8], dropped: &mut u64) -> std::io::Result<()> {
    match write_all(master, bytes) {
        Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {
            *dropped += bytes.len() as u64;
            Ok(())
        }
        r => r,
    }
}

/// The CAN profile's robot: the IMU on the serial PTY at `link`, an SLCAN adapter (fdcanusb for
/// moteus) with the two emulated drives on its bus on a second PTY at `<link>.can`, one plant.
fn run_can(scenario: &Scenario, can: &CanProfile, stop: &AtomicBool, link: &Path) -> anyhow::Result<()> {
    let hw = &scenario.hardware;
    let slcan_link = can_link(link);
    // The CAN link first: whoever waits for `link` finds both.
    let (mut can_master, _can_slave, can_path) = linked_pty(&slcan_link)?;
    let (mut master, _slave, slave_path) = linked_pty(link)?;
    println!("{slave_path}");
    println!("{can_path}");
    let _ = std::io::stdout().flush();
    let drives = match can.motors {
        CanMotors::Odrive(c, _) => format!("two ODrives ({}, nodes {:?})", c.generation, c.node_ids),
        CanMotors::Mit(c, _) => format!("two MIT motors (ids {:?})", c.motor_ids),
        CanMotors::Moteus(c, _) => format!("two moteus (ids {:?})", c.ids),
    };
    let adapter = if can.motors.needs_fd() {
        format!("an fdcanusb (data phase {} bit/s)", can.data_bit_rate)
    } else {
        format!("an SLCAN adapter ({:?} replies)", can.reply_style)
    };
    tracing::info!(
        "emulator: a TWIP with its IMU behind {slave_path} (linked at {}) and {drives} on a {} bit/s bus behind {adapter} at {can_path} (linked at {})",
        link.display(),
        can.bit_rate,
        slcan_link.display()
    );
    let rt = twip_runtime::rt_setup::RtRequest {
        fifo_priority: Some(60),
        cpu: None,
        lock_memory: true,
        cpu_dma_latency_us: None,
    };
    tracing::info!("emulator scheduling: {}", twip_runtime::rt_setup::apply(&rt));
    let start = monotonic_now_ns();
    let mut robot = CanEmulator::new(can.emulator_config(hw.emulator), can.emulated_drives(), start);
    let mut fault = hw.can_fault;
    let mut serial_fault = hw.fault;
    let mut buf = [0u8; 4096];
    let mut dropped = 0u64;
    let mut pending: Vec<u8> = Vec::with_capacity(4096);
    let result: anyhow::Result<()> = loop {
        if stop.load(Ordering::Relaxed) {
            break Ok(());
        }
        let now = monotonic_now_ns();
        match read_some(&mut master, &mut buf) {
            Ok(n) => robot.serial_mut().receive(now, &buf[..n]),
            Err(e) => break Err(anyhow::Error::new(e).context("emulator: reading the pseudo-terminal failed")),
        }
        match read_some(&mut can_master, &mut buf) {
            Ok(n) => robot.receive_adapter(now, &buf[..n]),
            Err(e) => {
                break Err(anyhow::Error::new(e).context("emulator: reading the CAN adapter's pseudo-terminal failed"));
            }
        }
        if let Some((at, f)) = fault
            && now >= start + at
        {
            tracing::warn!("emulator: injecting {f:?}");
            robot.inject(f);
            fault = None;
        }
        if let Some((at, f)) = serial_fault
            && now >= start + at
        {
            tracing::warn!("emulator: injecting {f:?}");
            robot.serial_mut().inject(f);
            serial_fault = None;
        }
        robot.advance(now);
        pending.clear();
        robot.serial_mut().take_output(now, |b| pending.extend_from_slice(b));
        if let Err(e) = write_or_drop(&mut master, &pending, &mut dropped) {
            break Err(anyhow::Error::new(e).context("emulator: writing the pseudo-terminal failed"));
        }
        pending.clear();
        robot.take_adapter(now, |b| pending.extend_from_slice(b));
        if let Err(e) = write_or_drop(&mut can_master, &pending, &mut dropped) {
            break Err(anyhow::Error::new(e).context("emulator: writing the CAN adapter's pseudo-terminal failed"));
        }
        let next = robot
            .serial()
            .next_output_ns()
            .into_iter()
            .chain(robot.next_adapter_ns())
            .min()
            .unwrap_or(u64::MAX)
            .min(now + POLL_NS);
        // Woken at once by the bridge's bytes, as a UART's receive interrupt would.
        let mut fds = [pollfd(master.as_raw_fd()), pollfd(can_master.as_raw_fd())];
        sleep_or_readable(&mut fds, next.max(now + 10_000));
    };
    let b = robot.bus().counters();
    tracing::info!(
        "emulator: bus {} frames from the host, {} from the drives, {} refused; {:.1} % busy; {dropped} bytes without a reader",
        b.from_host,
        b.from_drives,
        b.refused,
        b.busy_ns as f64 / (monotonic_now_ns() - start).max(1) as f64 * 100.0
    );
    let _ = std::fs::remove_file(link);
    let _ = std::fs::remove_file(&slcan_link);
    result
}

/// Runs the emulator until `stop`; `link` overrides `emulator.link`.
pub fn run(scenario: &Scenario, stop: &AtomicBool, link: Option<&Path>) -> anyhow::Result<()> {
    let hw = &scenario.hardware;
    if let Some(can) = &hw.can {
        return run_can(scenario, can, stop, link.unwrap_or(&hw.emulator_link));
    }
    // The slave stays open here (unlocked), so reads of the master never see EIO while the
    // bridge is away; the bridge opens it by its path.
    let (mut master, slave) = TTYPort::pair().context("cannot create a pseudo-terminal for the emulator")?;
    // Reads and writes never wait: the loop sleeps in `sleep_or_readable` until bytes come or
    // the next frame is due, so a frame leaves on time.
    master
        .set_timeout(Duration::ZERO)
        .context("cannot set the PTY timeout")?;
    let slave_path = slave.name().context("the pseudo-terminal has no name")?;
    let link = link.unwrap_or(&hw.emulator_link);
    if std::fs::symlink_metadata(link).is_ok_and(|m| m.file_type().is_symlink()) {
        std::fs::remove_file(link).with_context(|| format!("cannot replace {} (emulator.link)", link.display()))?;
    }
    std::os::unix::fs::symlink(&slave_path, link)
        .with_context(|| format!("cannot link {} to {slave_path} (emulator.link)", link.display()))?;
    println!("{slave_path}");
    let _ = std::io::stdout().flush();
    tracing::info!(
        "emulator: a TWIP behind {slave_path} (linked at {}), {} baud, IMU {} Hz, wheels {} Hz, clock drift {} ppm",
        link.display(),
        hw.emulator.baud,
        hw.emulator.imu_rate_hz,
        hw.emulator.wheel_rate_hz,
        hw.emulator.clock_drift_ppm
    );

    // A microcontroller does not stall: below the rig's processes (plant 70, controller 80) but
    // above everything else, so a loaded machine does not look like a silent device.
    let rt = twip_runtime::rt_setup::RtRequest {
        fifo_priority: Some(60),
        cpu: None,
        lock_memory: true,
        cpu_dma_latency_us: None,
    };
    tracing::info!("emulator scheduling: {}", twip_runtime::rt_setup::apply(&rt));
    let start = monotonic_now_ns();
    let mut device = Emulator::new(hw.emulator, start);
    let mut fault = hw.fault;
    let mut buf = [0u8; 4096];
    let mut dropped_bytes = 0u64;
    let result = loop {
        if stop.load(Ordering::Relaxed) {
            break Ok(());
        }
        let now = monotonic_now_ns();
        match read_some(&mut master, &mut buf) {
            Ok(n) => device.receive(now, &buf[..n]),
            Err(e) => break Err(anyhow::Error::new(e).context("emulator: reading the pseudo-terminal failed")),
        }
        if let Some((at, f)) = fault
            && now >= start + at
        {
            tracing::warn!("emulator: injecting {f:?}");
            device.inject(f);
            fault = None;
        }
        device.advance(now);
        let mut write_error = None;
        device.take_output(now, |frame| {
            if write_error.is_none()
                && let Err(e) = write_all(&mut master, frame)
            {
                // No reader draining the PTY (the bridge is not connected): the bytes are lost,
                // as on a real UART with nobody listening.
                if e.kind() == std::io::ErrorKind::TimedOut {
                    dropped_bytes += frame.len() as u64;
                } else {
                    write_error = Some(e);
                }
            }
        });
        if let Some(e) = write_error {
            break Err(anyhow::Error::new(e).context("emulator: writing the pseudo-terminal failed"));
        }
        let next = device.next_output_ns().unwrap_or(u64::MAX).min(now + POLL_NS);
        sleep_or_readable(&mut [pollfd(master.as_raw_fd())], next.max(now + 10_000));
    };
    let c = device.counters();
    tracing::info!(
        "emulator: sent {} frames ({} overruns, {dropped_bytes} bytes without a reader), received {} good and {} bad, \
         applied {} torque commands, refused {}, {} watchdog trips",
        c.tx_frames,
        c.tx_overruns,
        c.rx_frames,
        c.rx_bad_frames,
        c.torque_applied,
        c.torque_refused,
        c.watchdog_trips
    );
    let _ = std::fs::remove_file(link);
    result
}

/// Starts `exe emulate -c config [--set …] --link link` as a child process and waits until its
/// link exists: what the launcher does with `emulator.enabled = true`, before it starts the
/// plant role (which then opens `plant.hardware.port` = `emulator.link`). The caller stops the
/// child (SIGINT or kill) when the rig is done.
pub fn spawn(exe: &Path, config: &Path, overrides: &[String], link: &Path) -> anyhow::Result<std::process::Child> {
    let _ = std::fs::remove_file(link);
    let mut command = std::process::Command::new(exe);
    command
        .arg("emulate")
        .arg("-c")
        .arg(config)
        .arg("--link")
        .arg(link)
        .env(
            twip_common::supervision::LAUNCHER_PID_ENV,
            std::process::id().to_string(),
        );
    for s in overrides {
        command.arg("--set").arg(s);
    }
    let mut child = command
        .stdout(std::process::Stdio::null())
        .spawn()
        .with_context(|| format!("cannot start {} emulate", exe.display()))?;
    let deadline = monotonic_now_ns() + 10_000_000_000;
    while !link.exists() {
        if let Ok(Some(status)) = child.try_wait() {
            anyhow::bail!("the emulator exited before it linked {} ({status})", link.display());
        }
        if monotonic_now_ns() > deadline {
            let _ = child.kill();
            anyhow::bail!(
                "the emulator did not link {} (emulator.link) within 10 s",
                link.display()
            );
        }
        sleep_until_ns(monotonic_now_ns() + 10_000_000);
    }
    Ok(child)
}
