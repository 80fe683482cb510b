//! The device side of docs/serial-protocol.md, driving the `twip-plant` model: what
//! `twip-rig emulate` runs behind a pseudo-terminal, and what the tests run in-process.
//!
//! Modelled: a device clock with an offset and a drift; IMU and wheel sample rates; encoder
//! quantization (motor-shaft counts through the gear); gyro noise and bias, accelerometer noise
//! (seeded, repeatable); the wire time of every byte at the baud in both directions (a PTY has
//! none of its own); the device watchdog (torque stops and latches a fault when commands stop);
//! refusal of torque while disarmed; and faults on request: the link dropped, corrupted bytes, a
//! driver fault. The plant runs with no input delay and no disturbance of its own: the bridge
//! injects both, as it does on real motors.

use crate::estimator::ImuMounting;
use crate::message::{
    CAP_ACCEL, CAP_ENCODER_VELOCITY, CAP_ENCODERS, CAP_FAULT_INJECTION, CAP_FUSED_PITCH, CAP_GYRO, CAP_WATCHDOG,
    FAULT_ARM_REFUSED, FAULT_DRIVER, FAULT_HOST_SILENT, FAULT_TORQUE_CLAMPED, FAULT_TORQUE_REFUSED, FAULT_WATCHDOG,
    FAULTS_LATCHED, Hello, ImuSample, MAX_WIRE_FRAME, Message, PROTOCOL_VERSION, Status, WheelSample, device_state,
    encode_frame,
};
use crate::stream::{Decoded, FrameDecoder};
use std::collections::VecDeque;
use twip_plant::{Disturbance, Plant, PlantConfig};
use twip_shared_types::{StateVector, TimeNs};

/// No valid frame from the host for this long while armed latches `HOST_SILENT`.
pub const HOST_SILENCE_NS: TimeNs = 500_000_000;
/// A transmit queue longer than this drops new samples (an overrun).
const MAX_TX_BACKLOG_NS: TimeNs = 50_000_000;

/// The emulated device.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EmulatorConfig {
    /// The plant (its input delay and disturbances are replaced by none).
    pub plant: PlantConfig,
    /// IMU samples per second.
    pub imu_rate_hz: u32,
    /// Wheel samples per second.
    pub wheel_rate_hz: u32,
    /// Encoder counts per motor revolution.
    pub counts_per_rev: u32,
    /// Motor revolutions per wheel revolution.
    pub gear_ratio: f64,
    /// +1 or −1 per wheel.
    pub direction: [f64; 2],
    /// How the IMU is mounted (the host must be configured the same).
    pub imu: ImuMounting,
    /// Gyro white noise, rad/s (standard deviation per sample).
    pub gyro_noise_rad_s: f64,
    /// Gyro bias on the pitch axis, rad/s.
    pub gyro_bias_rad_s: f64,
    /// Accelerometer white noise, m/s².
    pub accel_noise_m_s2: f64,
    /// Add the wheel axis's linear acceleration to the accelerometer (physical, but it disturbs
    /// the host's complementary filter by up to atan(ẍ/g), low-passed).
    pub linear_acceleration: bool,
    /// Send a fused pitch (the truth plus gyro noise) instead of NaN.
    pub send_fused_pitch: bool,
    /// Send encoder velocities instead of NaN.
    pub send_encoder_velocity: bool,
    /// Seed of the noise.
    pub seed: u64,
    /// The device clock at the emulator's start, µs.
    pub clock_offset_us: u32,
    /// How fast the device clock runs against the host's, ppm.
    pub clock_drift_ppm: f64,
    /// The link's baud (8N1).
    pub baud: u32,
    /// Largest accepted motor torque, N·m.
    pub max_torque_nm: f32,
    /// Longest watchdog accepted, ms.
    pub max_watchdog_ms: u16,
    /// Status messages per second (and one on every change).
    pub status_rate_hz: u32,
    /// The CAN profile: the device is the IMU only (no wheel samples, no motors of its own);
    /// the wheel torques come from the emulated drives ([`Emulator::set_motor_torques_nm`])
    /// and the wheels' truth goes to them ([`Emulator::shaft_truth`]).
    pub imu_only: bool,
}

impl EmulatorConfig {
    /// A device around `plant`, with the defaults of the `[emulator]` section.
    pub fn new(plant: PlantConfig) -> Self {
        Self {
            plant,
            imu_rate_hz: 1000,
            wheel_rate_hz: 1000,
            counts_per_rev: 16_384,
            gear_ratio: 1.0,
            direction: [1.0, 1.0],
            imu: ImuMounting::default(),
            gyro_noise_rad_s: 0.002,
            gyro_bias_rad_s: 0.001,
            accel_noise_m_s2: 0.02,
            linear_acceleration: false,
            send_fused_pitch: false,
            send_encoder_velocity: true,
            seed: 1,
            clock_offset_us: 123_456_789,
            clock_drift_ppm: 40.0,
            baud: 921_600,
            max_torque_nm: 60.0,
            max_watchdog_ms: 500,
            status_rate_hz: 10,
            imu_only: false,
        }
    }
}

/// A fault to inject.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fault {
    /// The cable is pulled: nothing is sent or received until [`Fault::Restore`].
    LinkDrop,
    /// The next `frames` frames in each direction get one byte flipped.
    Corrupt {
        /// How many.
        frames: u32,
    },
    /// A motor driver faults (over-current): torque off, latched until the cause is gone.
    Driver,
    /// The link is back and the driver fault's cause is gone.
    Restore,
}

impl Fault {
    /// Parses a fault name: "link-drop", "corrupt", "driver", "restore".
    pub fn parse(name: &str) -> Option<Self> {
        match name {
            "link-drop" => Some(Self::LinkDrop),
            "corrupt" => Some(Self::Corrupt { frames: 20 }),
            "driver" => Some(Self::Driver),
            "restore" => Some(Self::Restore),
            _ => None,
        }
    }
}

/// Counters of the device.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct EmulatorCounters {
    /// Frames sent.
    pub tx_frames: u64,
    /// Frames dropped because the transmit queue was full.
    pub tx_overruns: u64,
    /// Good frames received.
    pub rx_frames: u64,
    /// Bad frames received (never applied).
    pub rx_bad_frames: u64,
    /// Torque commands applied.
    pub torque_applied: u64,
    /// Torque commands refused (disarmed).
    pub torque_refused: u64,
    /// Watchdog expiries.
    pub watchdog_trips: u64,
}

/// The emulated device.
#[derive(Clone, Debug)]
pub struct Emulator {
    config: EmulatorConfig,
    plant: Plant,
    start_ns: TimeNs,
    byte_ns: TimeNs,
    decoder: FrameDecoder,
    rx: VecDeque<(TimeNs, u8)>,
    rx_busy_ns: TimeNs,
    tx: VecDeque<(TimeNs, usize, [u8; MAX_WIRE_FRAME])>,
    tx_busy_ns: TimeNs,
    tx_seq: u8,
    armed: bool,
    faults: u16,
    driver_fault: bool,
    link_dropped: bool,
    corrupt_tx: u32,
    corrupt_rx: u32,
    watchdog_ns: TimeNs,
    last_command_ns: TimeNs,
    last_host_ns: TimeNs,
    torque_nm: [f64; 2],
    next_imu_ns: TimeNs,
    next_wheel_ns: TimeNs,
    next_status_ns: TimeNs,
    next_heartbeat_ns: TimeNs,
    status_dirty: bool,
    prev_x_dot: f64,
    rng: u64,
    counters: EmulatorCounters,
    rx_bad_wire: u16,
    rx_frame_pos: usize,
}

impl Emulator {
    /// A device powered on at host instant `now_ns`, sending its Hello.
    pub fn new(config: EmulatorConfig, now_ns: TimeNs) -> Self {
        let plant_config = PlantConfig {
            input_delay_ns: 0,
            delay: Default::default(),
            disturbance: Disturbance::none(),
            ..config.plant
        };
        let mut e = Self {
            plant: Plant::new(plant_config, now_ns),
            start_ns: now_ns,
            byte_ns: 10_000_000_000 / u64::from(config.baud.max(1)),
            decoder: FrameDecoder::new(),
            rx: VecDeque::with_capacity(4096),
            rx_busy_ns: now_ns,
            tx: VecDeque::with_capacity(256),
            tx_busy_ns: now_ns,
            tx_seq: 0,
            armed: false,
            faults: 0,
            driver_fault: false,
            link_dropped: false,
            corrupt_tx: 0,
            corrupt_rx: 0,
            watchdog_ns: 0,
            last_command_ns: now_ns,
            last_host_ns: now_ns,
            torque_nm: [0.0; 2],
            next_imu_ns: now_ns,
            next_wheel_ns: now_ns,
            next_status_ns: now_ns,
            next_heartbeat_ns: now_ns,
            status_dirty: false,
            prev_x_dot: 0.0,
            rng: config.seed ^ 0x9E37_79B9_7F4A_7C15,
            counters: EmulatorCounters::default(),
            rx_bad_wire: 0,
            rx_frame_pos: 0,
            config,
        };
        e.send(now_ns, Message::Hello(e.hello()));
        e
    }

    /// The configuration.
    pub fn config(&self) -> &EmulatorConfig {
        &self.config
    }

    /// The plant's true state.
    pub fn state(&self) -> StateVector {
        self.plant.state()
    }

    /// The plant (its fall, its clock).
    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// The motor torques applied now, N·m.
    pub fn applied_nm(&self) -> [f64; 2] {
        self.torque_nm
    }

    /// The motor torques of the emulated CAN drives, N·m at the shafts (left, right): what the
    /// plant is driven with from now on in the CAN profile (ignored otherwise).
    pub fn set_motor_torques_nm(&mut self, torque_nm: [f64; 2]) {
        if self.config.imu_only {
            self.torque_nm = torque_nm.map(|v| if v.is_finite() { v } else { 0.0 });
        }
    }

    /// The motor shafts as the plant has them now (left, right): the wheel's angle relative to
    /// the body, θ_w − φ with θ_w = x / r, through the gear and the mounting direction.
    pub fn shaft_truth(&self) -> [crate::can::ShaftTruth; 2] {
        let c = &self.config;
        let [phi, phi_dot, x, x_dot] = self.plant.state();
        let r = c.plant.params.wheel_radius_m;
        let (rel, rel_rate) = (x / r - phi, x_dot / r - phi_dot);
        [0, 1].map(|k| crate::can::ShaftTruth {
            angle_rad: c.direction[k] * c.gear_ratio * rel,
            rate_rad_s: c.direction[k] * c.gear_ratio * rel_rate,
        })
    }

    /// True while armed.
    pub fn is_armed(&self) -> bool {
        self.armed
    }

    /// The `FAULT_*` bits now.
    pub fn faults(&self) -> u16 {
        self.faults
    }

    /// The counters.
    pub fn counters(&self) -> EmulatorCounters {
        self.counters
    }

    /// The device clock at host instant `host_ns`, µs (wrapping).
    pub fn device_us(&self, host_ns: TimeNs) -> u32 {
        let elapsed = host_ns.saturating_sub(self.start_ns) as f64 * (1.0 + self.config.clock_drift_ppm * 1e-6);
        self.config
            .clock_offset_us
            .wrapping_add((elapsed / 1000.0) as u64 as u32)
    }

    /// The device's Hello: what it is and what it sends.
    pub fn hello(&self) -> Hello {
        let c = &self.config;
        let mut caps = CAP_GYRO | CAP_ACCEL | CAP_FAULT_INJECTION;
        if !c.imu_only {
            caps |= CAP_ENCODERS | CAP_WATCHDOG;
        }
        if c.send_fused_pitch {
            caps |= CAP_FUSED_PITCH;
        }
        if c.send_encoder_velocity && !c.imu_only {
            caps |= CAP_ENCODER_VELOCITY;
        }
        Hello {
            protocol_version: PROTOCOL_VERSION,
            capabilities: caps,
            imu_rate_hz: c.imu_rate_hz as u16,
            wheel_rate_hz: if c.imu_only { 0 } else { c.wheel_rate_hz as u16 },
            encoder_counts_per_rev: c.counts_per_rev,
            max_torque_nm: c.max_torque_nm,
            device_id: 0x0E_4D_00_01,
            firmware_version: 1,
            max_watchdog_ms: c.max_watchdog_ms,
        }
    }

    /// Injects a fault now.
    pub fn inject(&mut self, fault: Fault) {
        match fault {
            Fault::LinkDrop => self.link_dropped = true,
            Fault::Corrupt { frames } => {
                self.corrupt_tx += frames;
                self.corrupt_rx += frames;
            }
            Fault::Driver => {
                self.driver_fault = true;
                self.latch(FAULT_DRIVER);
            }
            Fault::Restore => {
                self.link_dropped = false;
                self.driver_fault = false;
            }
        }
    }

    fn latch(&mut self, bit: u16) {
        self.faults |= bit;
        self.armed = false;
        self.torque_nm = [0.0; 2];
        self.status_dirty = true;
    }

    /// Bytes from the host, written at `now_ns`; each arrives after its wire time.
    pub fn receive(&mut self, now_ns: TimeNs, bytes: &[u8]) {
        if self.link_dropped {
            return;
        }
        let mut t = self.rx_busy_ns.max(now_ns);
        for &b in bytes {
            let mut b = b;
            // One byte flipped in each of the next `corrupt_rx` frames (the second byte, so the
            // frame's start is still recognized).
            if b == 0 {
                self.rx_frame_pos = 0;
            } else {
                self.rx_frame_pos += 1;
                if self.rx_frame_pos == 2 && self.corrupt_rx > 0 && b != 0xA5 {
                    b ^= 0xA5;
                    self.corrupt_rx -= 1;
                }
            }
            t += self.byte_ns;
            self.rx.push_back((t, b));
        }
        self.rx_busy_ns = t;
    }

    /// When the next frame for the host completes on the wire, if one is queued.
    pub fn next_output_ns(&self) -> Option<TimeNs> {
        self.tx.front().map(|f| f.0)
    }

    /// Hands every frame whose last byte has arrived by `now_ns` to `out`.
    pub fn take_output(&mut self, now_ns: TimeNs, mut out: impl FnMut(&[u8])) {
        while let Some(&(at, len, ref bytes)) = self.tx.front() {
            if at > now_ns {
                break;
            }
            out(&bytes[..len]);
            self.tx.pop_front();
        }
    }

    /// Queues a frame to the host at `t_ns`; returns false if dropped.
    fn send(&mut self, t_ns: TimeNs, message: Message) -> bool {
        if self.link_dropped {
            return false;
        }
        let start = self.tx_busy_ns.max(t_ns);
        if start > t_ns + MAX_TX_BACKLOG_NS {
            self.counters.tx_overruns += 1;
            return false;
        }
        // A pong carries the instant its transmission starts.
        let message = match message {
            Message::Pong {
                host_t0, device_rx_us, ..
            } => Message::Pong {
                host_t0,
                device_rx_us,
                device_tx_us: self.device_us(start),
            },
            m => m,
        };
        let mut buf = [0u8; MAX_WIRE_FRAME];
        let len = encode_frame(self.tx_seq, &message, &mut buf);
        self.tx_seq = self.tx_seq.wrapping_add(1);
        if self.corrupt_tx > 0 && len > 3 {
            let at = len / 2;
            buf[at] = if buf[at] == 0xA5 { 0x5A } else { buf[at] ^ 0xA5 };
            self.corrupt_tx -= 1;
        }
        let done = start + len as u64 * self.byte_ns;
        self.tx_busy_ns = done;
        self.tx.push_back((done, len, buf));
        self.counters.tx_frames += 1;
        true
    }

    fn gaussian(&mut self) -> f64 {
        // splitmix64 → two uniforms → Box–Muller.
        let mut next = || {
            self.rng = self.rng.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.rng;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        };
        let (u1, u2) = (next().max(1e-300), next());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// Runs the device up to host instant `now_ns`: the plant in its RK4 steps, the frames that
    /// arrived, the watchdog, and the samples due.
    pub fn advance(&mut self, now_ns: TimeNs) {
        let step = self.plant.config().step_ns;
        while self.plant.time_ns() + step <= now_ns {
            let t = self.plant.time_ns();
            self.device_step(t);
            let total = self.total_torque_nm();
            self.plant.command(t, total);
            self.plant.advance();
        }
    }

    /// The wheel torque the motors produce together, N·m.
    fn total_torque_nm(&self) -> f64 {
        let c = &self.config;
        (c.direction[0] * self.torque_nm[0] + c.direction[1] * self.torque_nm[1]) * c.gear_ratio
    }

    fn device_step(&mut self, t: TimeNs) {
        while let Some(&(at, b)) = self.rx.front() {
            if at > t {
                break;
            }
            self.rx.pop_front();
            let mut got: Option<Decoded> = None;
            self.decoder.push(&[b], |d| got = Some(d));
            match got {
                Some(Decoded::Frame(m)) => {
                    self.counters.rx_frames += 1;
                    self.last_host_ns = at;
                    self.on_message(at, m);
                }
                Some(Decoded::Bad(_)) => {
                    self.counters.rx_bad_frames += 1;
                    self.rx_bad_wire = self.rx_bad_wire.wrapping_add(1);
                }
                None => {}
            }
        }
        if self.armed && t.saturating_sub(self.last_command_ns) > self.watchdog_ns {
            self.counters.watchdog_trips += 1;
            self.latch(FAULT_WATCHDOG);
        }
        if self.armed && t.saturating_sub(self.last_host_ns) > HOST_SILENCE_NS {
            self.latch(FAULT_HOST_SILENT);
        }
        let c = self.config;
        if t >= self.next_imu_ns {
            self.next_imu_ns += 1_000_000_000 / u64::from(c.imu_rate_hz.max(1));
            let imu = self.imu_sample(t);
            self.send(t, Message::Imu(imu));
        }
        if t >= self.next_wheel_ns && !c.imu_only {
            self.next_wheel_ns += 1_000_000_000 / u64::from(c.wheel_rate_hz.max(1));
            let wheel = self.wheel_sample(t);
            self.send(t, Message::Wheel(wheel));
        }
        if t >= self.next_status_ns || self.status_dirty {
            self.next_status_ns = t + 1_000_000_000 / u64::from(c.status_rate_hz.max(1));
            self.status_dirty = false;
            let status = self.status(t);
            self.send(t, status);
        }
        if t >= self.next_heartbeat_ns {
            self.next_heartbeat_ns = t + 100_000_000;
            let uptime_ms = ((t - self.start_ns) / 1_000_000) as u32;
            self.send(t, Message::Heartbeat { uptime_ms });
        }
    }

    fn status(&self, t: TimeNs) -> Message {
        Message::Status(Status {
            t_us: self.device_us(t),
            state: if self.armed {
                device_state::ARMED
            } else if self.faults & FAULTS_LATCHED != 0 {
                device_state::FAULT
            } else {
                device_state::DISARMED
            },
            faults: self.faults,
            rx_bad_frames: self.rx_bad_wire,
            applied_torque_nm: self.torque_nm.map(|v| v as f32),
        })
    }

    fn on_message(&mut self, at: TimeNs, message: Message) {
        match message {
            Message::HelloRequest { .. } => {
                let hello = Message::Hello(self.hello());
                self.send(at, hello);
            }
            Message::Ping { host_t0 } => {
                let rx = self.device_us(at);
                self.send(
                    at,
                    Message::Pong {
                        host_t0,
                        device_rx_us: rx,
                        device_tx_us: rx,
                    },
                );
            }
            Message::Torque { torque_nm } => {
                if !self.armed || self.config.imu_only {
                    self.counters.torque_refused += 1;
                    if self.faults & FAULT_TORQUE_REFUSED == 0 {
                        self.faults |= FAULT_TORQUE_REFUSED;
                        self.status_dirty = true;
                    }
                    return;
                }
                let max = f64::from(self.config.max_torque_nm);
                let mut clamped = false;
                for (k, &v) in torque_nm.iter().enumerate() {
                    let v = f64::from(v);
                    let applied = if v.is_finite() { v.clamp(-max, max) } else { 0.0 };
                    clamped |= applied != v;
                    self.torque_nm[k] = applied;
                }
                if clamped != (self.faults & FAULT_TORQUE_CLAMPED != 0) {
                    self.faults ^= FAULT_TORQUE_CLAMPED;
                    self.status_dirty = true;
                }
                self.last_command_ns = at;
                self.counters.torque_applied += 1;
            }
            Message::Arm { arm: true, watchdog_ms } => {
                // An IMU-only device has no motors to arm.
                let refused = self.config.imu_only
                    || self.faults & FAULTS_LATCHED != 0
                    || watchdog_ms == 0
                    || watchdog_ms > self.config.max_watchdog_ms;
                if refused {
                    self.faults |= FAULT_ARM_REFUSED;
                } else {
                    self.faults &= !(FAULT_ARM_REFUSED | FAULT_TORQUE_REFUSED);
                    self.armed = true;
                    self.watchdog_ns = u64::from(watchdog_ms) * 1_000_000;
                    self.last_command_ns = at;
                }
                self.status_dirty = true;
            }
            Message::Arm { arm: false, .. } => {
                self.armed = false;
                if !self.config.imu_only {
                    self.torque_nm = [0.0; 2];
                }
                self.faults &= !(FAULTS_LATCHED | FAULT_ARM_REFUSED);
                if self.driver_fault {
                    self.faults |= FAULT_DRIVER;
                }
                self.status_dirty = true;
            }
            _ => {}
        }
    }

    fn imu_sample(&mut self, t: TimeNs) -> ImuSample {
        let c = self.config;
        let [phi, phi_dot, _, x_dot] = self.plant.state();
        let dt = 1.0 / f64::from(c.imu_rate_hz.max(1));
        let x_ddot = (x_dot - self.prev_x_dot) / dt;
        self.prev_x_dot = x_dot;
        let m = c.imu;
        let g = c.plant.params.gravity_m_s2;
        // The IMU's own pitch: φ = sign·θ − offset ⇔ θ = sign·(φ + offset).
        let theta = m.sign * (phi + m.pitch_offset_rad);
        let (s, co) = theta.sin_cos();
        let a_lin = if c.linear_acceleration { m.sign * x_ddot } else { 0.0 };
        let mut gyro = [0.0f64; 3];
        let mut accel = [0.0f64; 3];
        for v in gyro.iter_mut() {
            *v = c.gyro_noise_rad_s * self.gaussian();
        }
        for v in accel.iter_mut() {
            *v = c.accel_noise_m_s2 * self.gaussian();
        }
        gyro[m.gyro_axis.min(2)] += m.sign * phi_dot + c.gyro_bias_rad_s;
        accel[m.forward_axis.min(2)] += g * s + a_lin * co;
        accel[m.up_axis.min(2)] += g * co - a_lin * s;
        let fused = if c.send_fused_pitch {
            (theta + c.gyro_noise_rad_s * 1e-3 * self.gaussian()) as f32
        } else {
            f32::NAN
        };
        ImuSample {
            t_us: self.device_us(t),
            gyro_rad_s: gyro.map(|v| v as f32),
            accel_m_s2: accel.map(|v| v as f32),
            fused_pitch_rad: fused,
        }
    }

    fn wheel_sample(&self, t: TimeNs) -> WheelSample {
        let c = &self.config;
        let [phi, phi_dot, x, x_dot] = self.plant.state();
        let r = c.plant.params.wheel_radius_m;
        let per_rad = f64::from(c.counts_per_rev) * c.gear_ratio / std::f64::consts::TAU;
        // The encoder turns with the wheel relative to the body: θ_w − φ, θ_w = x / r.
        let rel = x / r - phi;
        let rel_rate = x_dot / r - phi_dot;
        let counts = |k: usize| ((c.direction[k] * rel * per_rad).floor() as i64 + 1000) as i32;
        let rate = |k: usize| {
            if c.send_encoder_velocity {
                (c.direction[k] * rel_rate * per_rad) as f32
            } else {
                f32::NAN
            }
        };
        WheelSample {
            t_us: self.device_us(t),
            counts: [counts(0), counts(1)],
            counts_per_s: [rate(0), rate(1)],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn frames(e: &mut Emulator, now: TimeNs) -> Vec<Message> {
        let mut bytes = Vec::new();
        e.take_output(now, |b| bytes.extend_from_slice(b));
        let mut d = FrameDecoder::new();
        let mut out = Vec::new();
        d.push(&bytes, |x| {
            if let Decoded::Frame(m) = x {
                out.push(m);
            }
        });
        out
    }

    fn wire(seq: u8, m: Message) -> Vec<u8> {
        let mut buf = [0u8; MAX_WIRE_FRAME];
        let n = encode_frame(seq, &m, &mut buf);
        buf[..n].to_vec()
    }

    fn device() -> Emulator {
        Emulator::new(EmulatorConfig::new(PlantConfig::paper()), 0)
    }

    /// A device armed at 0 with a 100 ms watchdog, advanced to 1 ms.
    fn armed_device() -> Emulator {
        let mut e = device();
        let arm = Message::Arm {
            arm: true,
            watchdog_ms: 100,
        };
        e.receive(0, &wire(0, arm));
        e.advance(MS);
        e
    }

    #[test]
    fn sends_hello_then_samples_at_their_rates_after_their_wire_time() {
        let mut e = device();
        e.advance(10 * MS);
        let got = frames(&mut e, 10 * MS);
        assert!(matches!(got[0], Message::Hello(h) if h.protocol_version == 1));
        let imu = got.iter().filter(|m| matches!(m, Message::Imu(_))).count();
        let wheel = got.iter().filter(|m| matches!(m, Message::Wheel(_))).count();
        // Samples at 0, 1, …, 9 ms (the step ending at 10 ms ran at 9.9 ms); the last ones may
        // still be on the wire.
        assert!((9..=10).contains(&imu) && (9..=10).contains(&wheel), "{imu} {wheel}");
        // The first IMU frame completes after hello (28 B) + status + heartbeat + itself on the
        // wire, not at once: 0 ms output is only what finished by then, nothing.
        let mut e = device();
        e.advance(MS);
        assert!(frames(&mut e, 0).is_empty());
    }

    #[test]
    fn refuses_torque_disarmed_and_its_watchdog_stops_the_motors() {
        let mut e = device();
        e.receive(0, &wire(0, Message::Torque { torque_nm: [5.0, 5.0] }));
        e.advance(5 * MS);
        assert_eq!(e.applied_nm(), [0.0, 0.0]);
        assert_eq!(e.counters().torque_refused, 1);
        assert!(e.faults() & FAULT_TORQUE_REFUSED != 0);
        e.receive(
            5 * MS,
            &wire(
                1,
                Message::Arm {
                    arm: true,
                    watchdog_ms: 20,
                },
            ),
        );
        e.receive(5 * MS, &wire(2, Message::Torque { torque_nm: [1.0, 1.0] }));
        e.advance(6 * MS);
        assert!(e.is_armed());
        assert_eq!(e.applied_nm(), [1.0, 1.0]);
        // No more commands: 20 ms later the watchdog latches zero torque.
        e.advance(30 * MS);
        assert!(!e.is_armed());
        assert_eq!(e.applied_nm(), [0.0, 0.0]);
        assert!(e.faults() & FAULT_WATCHDOG != 0);
        // Re-arming is refused until a disarm clears the latch.
        e.receive(
            30 * MS,
            &wire(
                3,
                Message::Arm {
                    arm: true,
                    watchdog_ms: 20,
                },
            ),
        );
        e.advance(31 * MS);
        assert!(!e.is_armed() && e.faults() & FAULT_ARM_REFUSED != 0);
        e.receive(
            31 * MS,
            &wire(
                4,
                Message::Arm {
                    arm: false,
                    watchdog_ms: 0,
                },
            ),
        );
        e.receive(
            31 * MS,
            &wire(
                5,
                Message::Arm {
                    arm: true,
                    watchdog_ms: 20,
                },
            ),
        );
        e.advance(32 * MS);
        assert!(e.is_armed());
    }

    #[test]
    fn ping_is_answered_with_device_stamps_and_wire_time_counts() {
        let mut e = device();
        e.advance(50 * MS);
        let _ = frames(&mut e, 50 * MS);
        let ping = wire(0, Message::Ping { host_t0: 42 });
        e.receive(50 * MS, &ping);
        e.advance(52 * MS);
        let got = frames(&mut e, 52 * MS);
        let pong = got.iter().find_map(|m| match *m {
            Message::Pong {
                host_t0,
                device_rx_us,
                device_tx_us,
            } => Some((host_t0, device_rx_us, device_tx_us)),
            _ => None,
        });
        let (t0, rx, tx) = pong.unwrap();
        assert_eq!(t0, 42);
        // Received after the ping's 14 bytes at 921 600 baud (152 µs), handled on the next 0.1 ms
        // step; device clock = offset + elapsed · (1 + 40 ppm).
        let expected_rx = e.device_us(50 * MS + ping.len() as u64 * 10_850);
        assert!(rx.wrapping_sub(expected_rx) < 100, "{rx} vs {expected_rx}");
        assert!(tx.wrapping_sub(rx) < 1000);
    }

    #[test]
    fn a_driver_fault_and_a_dropped_link() {
        let mut e = armed_device();
        assert!(e.is_armed());
        e.inject(Fault::Driver);
        assert!(!e.is_armed() && e.faults() & FAULT_DRIVER != 0);
        e.advance(2 * MS);
        let got = frames(&mut e, 3 * MS);
        assert!(
            got.iter()
                .any(|m| matches!(m, Message::Status(s) if s.state == device_state::FAULT))
        );
        // The link drops: nothing more comes out.
        e.inject(Fault::LinkDrop);
        e.advance(20 * MS);
        let _ = frames(&mut e, 20 * MS); // what was already on the wire
        e.advance(40 * MS);
        assert!(frames(&mut e, 40 * MS).is_empty());
    }

    #[test]
    fn corrupted_frames_are_counted_and_not_applied() {
        let mut e = armed_device();
        e.inject(Fault::Corrupt { frames: 1 });
        e.receive(MS, &wire(1, Message::Torque { torque_nm: [3.0, 3.0] }));
        e.advance(2 * MS);
        assert_eq!(e.applied_nm(), [0.0, 0.0]);
        assert_eq!(e.counters().rx_bad_frames, 1);
        e.receive(2 * MS, &wire(2, Message::Torque { torque_nm: [3.0, 3.0] }));
        e.advance(3 * MS);
        assert_eq!(e.applied_nm(), [3.0, 3.0]);
    }
}
