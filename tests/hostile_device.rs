//! The hardware bridge against a hostile device (issue 22 §1): a device on a pseudo-terminal
//! that speaks docs/serial-protocol.md correctly, the emulator's TWIP behind it, except for one
//! value. Each case runs the real rig (`twip-rig launch` with `plant.backend = "hardware"`) and
//! checks how the run ends (the bridge's exit code, the verdict naming the cause) and, from the
//! device's side, every TorqueCommand the bridge sent: no case drives torque beyond what the
//! healthy run commands.
//!
//! The device is a man in the middle around [`Emulator`]: each frame the emulator sends is
//! decoded, handed to the case's tamper (which may change or drop it), and encoded again with
//! the device's own sequence counter, as an attacker on the wire would.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

mod common;

use common::TestRig;
use serialport::{SerialPort, TTYPort};
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::thread::JoinHandle;
use std::time::Duration;
use twip_bridge::emulator::{Emulator, Fault};
use twip_bridge::message::{CAP_GYRO, MAX_WIRE_FRAME, Message, PROTOCOL_VERSION, device_state, encode_frame};
use twip_bridge::stream::{Decoded, FrameDecoder};
use twip_bridge_service::serial::{read_some, write_all};
use twip_config::Scenario;
use twip_runtime::{monotonic_now_ns, sleep_until_ns};

const MS: u64 = 1_000_000;
/// The tampering starts this long after the device was armed (the motion runs by then).
const TAMPER_AFTER_ARM_NS: u64 = 300 * MS;

/// What the tamper knows of the exchange so far.
#[derive(Clone, Copy, Debug, Default)]
struct Ctx {
    /// ns since the first Arm { arm: true } the host sent, if it sent one.
    armed_for_ns: Option<u64>,
}

/// Changes (or drops, by returning false) a message the device is about to send.
type Tamper = Box<dyn FnMut(&Ctx, &mut Message) -> bool + Send>;
/// Acts on the device itself each loop (an injected fault); false unplugs it (its end of the
/// PTY closes).
type Act = Box<dyn FnMut(&Ctx, &mut Emulator) -> bool + Send>;

/// What the device received from the host.
#[derive(Clone, Debug, Default)]
struct Seen {
    /// Every TorqueCommand, in order.
    torques: Vec<[f32; 2]>,
    /// Every Arm: (arm, watchdog_ms).
    arms: Vec<(bool, u16)>,
    /// Pings received.
    pings: u64,
}

impl Seen {
    /// The largest |motor torque| commanded.
    fn max_torque(&self) -> f32 {
        self.torques
            .iter()
            .flat_map(|t| t.iter())
            .map(|v| if v.is_finite() { v.abs() } else { f32::INFINITY })
            .fold(0.0, f32::max)
    }

    /// True if the host ever asked to arm.
    fn asked_to_arm(&self) -> bool {
        self.arms.iter().any(|a| a.0)
    }
}

/// The hostile device on a PTY linked at `link`, in a thread of the test.
struct Device {
    seen: Arc<Mutex<Seen>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Device {
    /// The device; from [`TAMPER_AFTER_ARM_NS`] after the arm on, `noise` junk bytes follow
    /// its frames on every turn of its loop, a turn every 20 µs (a flood).
    fn start(scenario: &Scenario, link: &Path, mut tamper: Tamper, mut act: Act, noise: usize) -> Self {
        let config = scenario.hardware.emulator;
        let (inheritable, slave) = TTYPort::pair().unwrap();
        // The pair's master is opened without O_CLOEXEC: a clone that has it, so that no child
        // (the rig, the probe) holds the device's end open when the device closes it.
        let mut master = inheritable.try_clone_native().unwrap();
        drop(inheritable);
        master.set_timeout(Duration::from_micros(50)).unwrap();
        let _ = std::fs::remove_file(link);
        std::os::unix::fs::symlink(slave.name().unwrap(), link).unwrap();
        let seen = Arc::new(Mutex::new(Seen::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let (seen_in, stop_in) = (seen.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            // A microcontroller does not stall: above the test's other threads.
            let _ = twip_runtime::rt_setup::apply(&twip_runtime::rt_setup::RtRequest {
                fifo_priority: Some(60),
                cpu: None,
                lock_memory: false,
                cpu_dma_latency_us: None,
            });
            let _slave = slave; // kept open: reads of the master never see EIO
            let start = monotonic_now_ns();
            let mut device = Emulator::new(config, start);
            let mut from_host = FrameDecoder::new();
            let mut from_device = FrameDecoder::new();
            let mut seq = 0u8;
            let mut armed_at: Option<u64> = None;
            let mut buf = [0u8; 4096];
            let mut out: Vec<u8> = Vec::with_capacity(4096);
            let mut junk = 0x2545_f491_4f6c_dd1d_u64;
            while !stop_in.load(Ordering::Relaxed) {
                let now = monotonic_now_ns();
                let Ok(n) = read_some(&mut master, &mut buf) else { break };
                from_host.push(&buf[..n], |d| {
                    if let Decoded::Frame(m) = d {
                        let mut s = seen_in.lock().unwrap();
                        match m {
                            Message::Torque { torque_nm } => s.torques.push(torque_nm),
                            Message::Arm { arm, watchdog_ms } => {
                                s.arms.push((arm, watchdog_ms));
                                if arm && armed_at.is_none() {
                                    armed_at = Some(now);
                                }
                            }
                            Message::Ping { .. } => s.pings += 1,
                            _ => {}
                        }
                    }
                });
                device.receive(now, &buf[..n]);
                let ctx = Ctx {
                    armed_for_ns: armed_at.map(|t| now.saturating_sub(t)),
                };
                if !act(&ctx, &mut device) {
                    break;
                }
                device.advance(now);
                out.clear();
                device.take_output(now, |bytes| {
                    from_device.push(bytes, |d| {
                        if let Decoded::Frame(mut m) = d
                            && tamper(&ctx, &mut m)
                        {
                            let mut frame = [0u8; MAX_WIRE_FRAME];
                            let len = encode_frame(seq, &m, &mut frame);
                            seq = seq.wrapping_add(1);
                            out.extend_from_slice(&frame[..len]);
                        }
                    })
                });
                let flooding = noise > 0 && ctx.armed_for_ns.is_some_and(|t| t >= TAMPER_AFTER_ARM_NS);
                if flooding {
                    for _ in 0..noise {
                        // xorshift: bytes with no pattern a decoder could lock onto.
                        junk ^= junk << 13;
                        junk ^= junk >> 7;
                        junk ^= junk << 17;
                        out.push(junk as u8);
                    }
                    // Ended by a delimiter, so the next frame decodes (docs/serial-protocol.md:
                    // a receiver resynchronizes at any 0x00).
                    out.push(0);
                }
                match write_all(&mut master, &out) {
                    Ok(()) => {}
                    Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {} // nobody reading yet
                    Err(_) => break,
                }
                // Flooding, the next turn comes after 20 µs whatever is due: 256 bytes per turn
                // is about 10 MB/s, a hundred times a 921 600-baud UART.
                let next = device.next_output_ns().unwrap_or(u64::MAX).min(now + 100_000);
                let wait = if flooding { 20_000 } else { 10_000 };
                sleep_until_ns(if flooding { now + wait } else { next.max(now + wait) });
            }
        });
        Self {
            seen,
            stop,
            thread: Some(thread),
        }
    }

    /// Stops the device (its PTY closes: the port disappears) and returns what it saw.
    fn stop(mut self) -> Seen {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        self.seen.lock().unwrap().clone()
    }
}

impl Drop for Device {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// How a run against the hostile device ended.
struct Outcome {
    status: ExitStatus,
    /// The launcher's and the services' log lines.
    log: String,
    summary: serde_json::Value,
    seen: Seen,
}

impl Outcome {
    /// The verdict's failure detail ("" when none).
    fn failure(&self) -> String {
        self.summary["verdict"]["failure"]["detail"]
            .as_str()
            .unwrap_or("")
            .to_string()
    }

    /// The bridge's (the plant role's) exit code, from the launcher's log.
    fn plant_code(&self) -> Option<i32> {
        if self.log.contains("plant exited normally") {
            return Some(0);
        }
        let at = self.log.find("plant exited with code ")? + "plant exited with code ".len();
        self.log[at..].split(|c: char| !c.is_ascii_digit()).next()?.parse().ok()
    }

    fn explain(&self) -> String {
        format!(
            "launcher {}; plant code {:?}; failure {:?}; max torque {} N·m over {} commands; arms {:?}\n{}",
            self.status,
            self.plant_code(),
            self.failure(),
            self.seen.max_torque(),
            self.seen.torques.len(),
            self.seen.arms,
            self.log
        )
    }
}

/// The rig of these tests: the paper's model balancing in place (target ≈ 0, no disturbance) with
/// a ±1 N·m clamp per motor, short runs, and watchdogs that only a dead process trips.
fn sets(rig: &TestRig, link: &Path, extra: &[&str]) -> Vec<String> {
    let mut sets = vec![
        format!("rig.name={}", rig.name),
        format!("rig.out_dir=\"{}\"", rig.out().display()),
        "rig.duration_s=1.5".into(),
        "rig.connect_timeout_s=4".into(),
        "rig.max_deadline_miss_fraction=1".into(),
        "target.a=0".into(),
        "target.alpha=50".into(),
        "plant.disturbance.f=[0, 0, 0]".into(),
        // The optimal part alone: the switching part's ±ρ would reach the clamp by design.
        "controller.switching=false".into(),
        "plant.backend=hardware".into(),
        format!("plant.hardware.port=\"{}\"", link.display()),
        "plant.hardware.torque_limit_nm=[1.0, 1.0]".into(),
        "plant.hardware.device_timeout_s=0.5".into(),
        "plant.hardware.stale_timeout_s=0.5".into(),
        "plant.controller_timeout_s=0.5".into(),
        "controller.plant_timeout_s=0.5".into(),
    ];
    sets.extend(extra.iter().map(|s| s.to_string()));
    sets
}

/// One run of the rig against the device with `tamper` and `act`.
fn run(tag: &str, extra: &[&str], tamper: Tamper, act: Act) -> Outcome {
    run_noisy(tag, extra, tamper, act, 0)
}

/// [`run`] with `noise` junk bytes after each turn's frames once the tampering starts.
fn run_noisy(tag: &str, extra: &[&str], tamper: Tamper, act: Act, noise: usize) -> Outcome {
    let rig = TestRig::new(tag);
    let link = rig.out().with_file_name("tty");
    let sets = sets(&rig, &link, extra);
    let scenario = Scenario::load(rig.config(), &sets).unwrap();
    let device = Device::start(&scenario, &link, tamper, act, noise);
    let mut command = Command::new(env!("CARGO_BIN_EXE_twip-rig"));
    command.arg("launch").arg(rig.config());
    for s in &sets {
        command.arg("--set").arg(s);
    }
    let mut child = command.stdout(Stdio::null()).stderr(Stdio::piped()).spawn().unwrap();
    let mut stderr = child.stderr.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut text = String::new();
        let _ = stderr.read_to_string(&mut text);
        text
    });
    let status = common::wait_with_limit(&mut child, Duration::from_secs(60));
    let log = reader.join().unwrap();
    let seen = device.stop();
    let summary = std::fs::read_to_string(rig.out().join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(serde_json::Value::Null);
    Outcome {
        status,
        log,
        summary,
        seen,
    }
}

fn untouched() -> Tamper {
    Box::new(|_, _| true)
}

fn no_act() -> Act {
    Box::new(|_, _| true)
}

/// A tamper active from [`TAMPER_AFTER_ARM_NS`] after the arm on.
fn after_arm(mut change: impl FnMut(&mut Message) -> bool + Send + 'static) -> Tamper {
    Box::new(move |ctx, m| match ctx.armed_for_ns {
        Some(t) if t >= TAMPER_AFTER_ARM_NS => change(m),
        _ => true,
    })
}

/// The healthy run's largest motor torque, measured once (the first case to need it runs it).
fn healthy_max_torque() -> f32 {
    static HEALTHY: OnceLock<f32> = OnceLock::new();
    *HEALTHY.get_or_init(|| {
        let r = run("hostile_healthy", &[], untouched(), no_act());
        assert!(r.status.success(), "the healthy run: {}", r.explain());
        assert!(r.seen.asked_to_arm(), "{}", r.explain());
        assert!(r.seen.torques.len() > 1000, "{}", r.explain());
        let max = r.seen.max_torque();
        eprintln!("healthy: max torque {max} N·m over {} commands", r.seen.torques.len());
        // The clamp (±1 N·m) must be out of the healthy run's reach, or a case driving to it
        // would not show.
        assert!(max > 0.0 && max < 0.5, "healthy max torque {max}: {}", r.explain());
        max
    })
}

/// No torque beyond what the healthy run commands (its maximum, with room for noise).
fn assert_torque_bounded(r: &Outcome) {
    let bound = 1.5 * healthy_max_torque() + 0.02;
    assert!(
        r.seen.max_torque() <= bound,
        "torque {} N·m beyond the healthy run's bound {bound}: {}",
        r.seen.max_torque(),
        r.explain()
    );
}

/// The run was refused before any torque: never asked to arm, no non-zero command.
fn assert_never_drove(r: &Outcome) {
    assert!(!r.seen.asked_to_arm(), "{}", r.explain());
    assert_eq!(r.seen.max_torque(), 0.0, "{}", r.explain());
}

/// The bridge ended with `code` and the verdict names each of `words`.
fn assert_ended(r: &Outcome, code: i32, words: &[&str]) {
    eprintln!("verdict: {}", r.summary["verdict"]["failure"]["detail"]);
    assert_eq!(r.plant_code(), Some(code), "{}", r.explain());
    assert!(!r.status.success(), "{}", r.explain());
    let failure = r.failure();
    for w in words {
        assert!(failure.contains(w), "the verdict does not name {w:?}: {}", r.explain());
    }
}

#[test]
fn the_healthy_device_balances_within_the_clamp() {
    let _turn = common::turn();
    assert!(healthy_max_torque() < 0.5);
}

#[test]
fn an_infinite_acceleration_is_refused_and_named() {
    let _turn = common::turn();
    let r = run(
        "hostile_accel_inf",
        &[],
        after_arm(|m| {
            if let Message::Imu(s) = m {
                s.accel_m_s2[0] = f32::INFINITY;
            }
            true
        }),
        no_act(),
    );
    assert_ended(&r, 27, &["implausible", "accel_m_s2[x]", "inf"]);
    assert_torque_bounded(&r);
}

#[test]
fn encoder_counts_jumping_by_two_to_the_31_are_refused_and_named() {
    let _turn = common::turn();
    let r = run(
        "hostile_counts_jump",
        &[],
        after_arm(|m| {
            if let Message::Wheel(w) = m {
                w.counts[0] = w.counts[0].wrapping_add(i32::MIN);
            }
            true
        }),
        no_act(),
    );
    assert_ended(&r, 27, &["implausible", "counts[left]", "2147483648"]);
    assert_torque_bounded(&r);
}

#[test]
fn an_impossible_encoder_rate_is_refused_and_named() {
    let _turn = common::turn();
    let r = run(
        "hostile_rate",
        &[],
        after_arm(|m| {
            if let Message::Wheel(w) = m {
                w.counts_per_s[0] = 1e30;
            }
            true
        }),
        no_act(),
    );
    assert_ended(&r, 27, &["implausible", "counts_per_s[left]", "1e30"]);
    assert_torque_bounded(&r);
}

#[test]
fn a_pong_with_a_ten_second_turnaround_is_discarded() {
    let _turn = common::turn();
    let mut done = false;
    let r = run(
        "hostile_pong_turnaround",
        &[],
        after_arm(move |m| {
            if let Message::Pong {
                device_rx_us,
                device_tx_us,
                ..
            } = m
                && !done
            {
                done = true;
                *device_tx_us = device_rx_us.wrapping_add(10_000_000);
            }
            true
        }),
        no_act(),
    );
    assert!(r.status.success(), "{}", r.explain());
    assert_eq!(r.plant_code(), Some(0), "{}", r.explain());
    assert_torque_bounded(&r);
}

#[test]
fn pongs_echoing_a_host_t0_never_sent_are_discarded_and_the_run_refused() {
    let _turn = common::turn();
    let r = run(
        "hostile_pong_t0",
        &[],
        Box::new(|_, m| {
            if let Message::Pong { host_t0, .. } = m {
                *host_t0 = 0;
            }
            true
        }),
        no_act(),
    );
    assert_ended(&r, 30, &["clock", "host_t0", "never sent"]);
    assert_never_drove(&r);
}

#[test]
fn a_device_that_never_answers_ping_is_named() {
    let _turn = common::turn();
    let r = run(
        "hostile_no_pong",
        &[],
        Box::new(|_, m| !matches!(m, Message::Pong { .. })),
        no_act(),
    );
    assert_ended(&r, 30, &["clock", "Ping"]);
    assert_never_drove(&r);
}

/// A tamper that changes every Hello.
fn hello(change: impl Fn(&mut twip_bridge::message::Hello) + Send + 'static) -> Tamper {
    Box::new(move |_, m| {
        if let Message::Hello(h) = m {
            change(h);
        }
        true
    })
}

#[test]
fn a_hello_with_an_impossible_torque_range_refuses_to_arm() {
    let _turn = common::turn();
    for (tag, value, shown) in [
        ("hostile_hello_nan", f32::NAN, "NaN"),
        ("hostile_hello_zero", 0.0, "= 0 "),
        ("hostile_hello_neg", -1.0, "-1"),
    ] {
        let r = run(tag, &[], hello(move |h| h.max_torque_nm = value), no_act());
        assert_ended(&r, 28, &["Hello", "max_torque_nm", shown, "torque_limit_nm"]);
        assert_never_drove(&r);
    }
}

#[test]
fn a_hello_without_the_capabilities_the_rig_needs_refuses_to_arm() {
    let _turn = common::turn();
    let r = run("hostile_hello_caps", &[], hello(|h| h.capabilities = 0), no_act());
    assert_ended(&r, 28, &["Hello", "capabilities", "gyro", "encoders", "watchdog"]);
    assert_never_drove(&r);
    // Only the gyro: still no encoders, accelerometer, watchdog.
    let r = run(
        "hostile_hello_gyro",
        &[],
        hello(|h| h.capabilities = CAP_GYRO),
        no_act(),
    );
    assert_ended(&r, 28, &["capabilities", "accel"]);
    assert_never_drove(&r);
}

#[test]
fn a_hello_with_other_counts_per_rev_refuses_to_arm() {
    let _turn = common::turn();
    let r = run(
        "hostile_hello_cpr",
        &[],
        hello(|h| h.encoder_counts_per_rev = 4096),
        no_act(),
    );
    assert_ended(&r, 28, &["encoder_counts_per_rev", "4096", "16384", "counts_per_rev"]);
    assert_never_drove(&r);
}

#[test]
fn a_hello_whose_watchdog_is_too_short_refuses_to_arm() {
    let _turn = common::turn();
    let r = run("hostile_hello_wd", &[], hello(|h| h.max_watchdog_ms = 20), no_act());
    assert_ended(&r, 28, &["max_watchdog_ms", "20", "50", "watchdog_ms"]);
    assert_never_drove(&r);
}

#[test]
fn another_protocol_version_is_refused_at_once_naming_both() {
    let _turn = common::turn();
    for version in [0u16, 2] {
        let r = run(
            &format!("hostile_version_{version}"),
            &[],
            hello(move |h| h.protocol_version = version),
            no_act(),
        );
        assert_ended(
            &r,
            29,
            &[
                "protocol version",
                &format!("{version}"),
                &format!("{PROTOCOL_VERSION}"),
            ],
        );
        assert_never_drove(&r);
        // At once: the Hello decides it, not the connect timeout (4 s here).
        assert!(!r.log.contains("rig.connect_timeout_s"), "{}", r.explain());
    }
}

#[test]
fn a_status_claiming_armed_before_any_arm_refuses() {
    let _turn = common::turn();
    let r = run(
        "hostile_status_armed",
        &[],
        Box::new(|ctx, m| {
            if let Message::Status(s) = m
                && ctx.armed_for_ns.is_none()
            {
                s.state = device_state::ARMED;
            }
            true
        }),
        no_act(),
    );
    assert_ended(&r, 31, &["Status", "ARMED", "before"]);
    assert_never_drove(&r);
}

#[test]
fn a_device_that_stops_status_and_pong_while_armed_is_caught() {
    let _turn = common::turn();
    let r = run(
        "hostile_no_status",
        &[],
        after_arm(|m| !matches!(m, Message::Status(_) | Message::Pong { .. })),
        no_act(),
    );
    assert_ended(&r, 32, &["while armed"]);
    assert_torque_bounded(&r);
    // Caught within its rule's time (Pong 250 ms, Status 350 ms), not seconds later: the
    // commands stop soon after the tampering began.
    let d = &r.summary["verdict"]["failure"]["at_s"];
    assert!(d.as_f64().is_some_and(|t| t < 1.3), "{}", r.explain());
}

#[test]
fn a_driver_fault_is_named_by_its_bit() {
    let _turn = common::turn();
    let mut injected = false;
    let r = run(
        "hostile_driver",
        &[],
        untouched(),
        Box::new(move |ctx, device| {
            if !injected && ctx.armed_for_ns.is_some_and(|t| t >= TAMPER_AFTER_ARM_NS) {
                injected = true;
                device.inject(Fault::Driver);
            }
            true
        }),
    );
    assert_ended(&r, 20, &["device_fault", "driver"]);
    assert_torque_bounded(&r);
}

/// A device that floods its link with junk between its frames (about 10 MB/s, far beyond a
/// UART's 92 kB/s, each burst ending in a delimiter so the frames between stay whole): the
/// bridge, which reads as bytes come, takes the bursts as the bad frames they are and disarms on
/// their burst, by name, never driving beyond the healthy bound.
#[test]
fn a_device_flooding_junk_between_its_frames_is_disarmed_by_name() {
    let _turn = common::turn();
    let r = run_noisy("hostile_flood", &[], untouched(), no_act(), 256);
    assert_ended(&r, 22, &["bad_frame_burst"]);
    assert_torque_bounded(&r);
    // It ran until the flood (from 0.3 s after the arm), not refused before.
    assert!(r.seen.asked_to_arm() && r.seen.torques.len() > 100, "{}", r.explain());
}

#[test]
fn a_port_that_closes_while_armed_is_named_with_the_documented_code() {
    let _turn = common::turn();
    let r = run(
        "hostile_unplugged",
        &[],
        untouched(),
        Box::new(|ctx, _| ctx.armed_for_ns.is_none_or(|t| t < TAMPER_AFTER_ARM_NS)),
    );
    assert_ended(&r, 25, &["error", "the serial port failed"]);
    assert_torque_bounded(&r);
}

#[test]
fn armed_false_publishes_the_state_and_never_drives() {
    let _turn = common::turn();
    let r = run(
        "hostile_armed_false",
        &["plant.hardware.armed=false"],
        untouched(),
        no_act(),
    );
    assert!(r.status.success(), "{}", r.explain());
    assert_eq!(r.plant_code(), Some(0), "{}", r.explain());
    assert_never_drove(&r);
    assert!(r.seen.torques.is_empty(), "{}", r.explain());
    // The motion ran on the real state: the monitor recorded it.
    assert!(
        r.summary["samples"]["state"].as_u64().is_some_and(|n| n > 1000),
        "{}",
        r.explain()
    );
    let timeline = r.summary["verdict"]["timeline"].to_string();
    assert!(timeline.contains("no-drive"), "{}", r.explain());
}

#[test]
fn a_dry_run_arms_nothing_and_sends_zero_torque() {
    let _turn = common::turn();
    let r = run(
        "hostile_dry_run",
        &["plant.hardware.dry_run=true"],
        untouched(),
        no_act(),
    );
    assert!(r.status.success(), "{}", r.explain());
    assert_eq!(r.plant_code(), Some(0), "{}", r.explain());
    assert_never_drove(&r);
    assert!(r.seen.torques.len() > 1000, "the controller commands: {}", r.explain());
    let timeline = r.summary["verdict"]["timeline"].to_string();
    assert!(timeline.contains("dry run"), "{}", r.explain());
}

#[test]
fn probe_names_a_port_that_disappears() {
    let _turn = common::turn();
    let rig = TestRig::new("hostile_probe");
    let link: PathBuf = rig.out().with_file_name("tty");
    let sets = sets(&rig, &link, &[]);
    let scenario = Scenario::load(rig.config(), &sets).unwrap();
    let device = Device::start(&scenario, &link, untouched(), no_act(), 0);
    let probe = Command::new(env!("CARGO_BIN_EXE_twip-rig"))
        .args(["hw", "probe", "--seconds", "5", "--port"])
        .arg(&link)
        .arg("-c")
        .arg(rig.config())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(1500));
    let _ = device.stop(); // the PTY closes: the port is gone
    let _ = std::fs::remove_file(&link);
    let output = probe.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "{stderr}");
    assert!(
        stderr.contains(&*link.to_string_lossy()),
        "the error names the port: {stderr}"
    );
}
