//! The plausibility layer: every value a device sends is checked against what its sensor can
//! measure and what the robot can do before the estimator, the clock fit or the arming see it
//! (docs/serial-protocol.md §6.1).
//!
//! A value that fails is a **bad sample**: counted per field ([`BadSamples`]), never used; more
//! than `max_bad_samples` within the bad-frame window disarm with
//! [`DisarmReason::ImplausibleData`](crate::arming::DisarmReason::ImplausibleData), naming the
//! field, the value and the bound ([`Violation`]). The bounds:
//!
//! - the sensors' ranges: a MEMS gyro's ±2000 °/s and accelerometer's ±16 g (documented
//!   defaults: the configuration has no sensor ranges); every value finite, NaN only where the
//!   protocol lets it mean "none" (fused pitch, encoder velocity);
//! - the wheels ([`WheelLimits`]): the rate a wheel reaches in [`FREE_SPIN_S`] when it spins free
//!   (the robot lifted) at the configured torque limit, at least [`MIN_WHEEL_RATE_RAD_S`], and
//!   [`ACCEL_MARGIN`] times that free wheel's acceleration: an angle may change per sample by the
//!   rate bound times the elapsed device time, a reported rate may differ from the angle's own by
//!   the acceleration bound over the interval plus a filter's lag;
//! - the stamps: strictly increasing, no faster than the Hello's announced rate allows, never
//!   advancing further than the host's clock did in between, and once the clock is synced, a
//!   sample maps to an instant neither after its arrival nor older than the stale timeout allows;
//! - a Pong must echo a `host_t0` the host sent and has not seen answered, with a turnaround
//!   `tx − rx` ≥ 0 and shorter than the host's round trip, and agree with the clock fit within
//!   the exchanges' own uncertainty;
//! - a Status must carry a known state code and finite applied torques within the Hello's
//!   `max_torque_nm`.
//!
//! The Hello itself is checked against the configuration by [`check_hello`].

use crate::arming::DisarmReason;
use crate::cause::{Detail, HelloField};
use crate::estimator::WheelGeometry;
use crate::message::{
    CAP_ACCEL, CAP_ENCODERS, CAP_FUSED_PITCH, CAP_GYRO, CAP_WATCHDOG, Hello, ImuSample, PROTOCOL_VERSION, Status,
    WheelSample, device_state,
};
use twip_shared_types::{ModelParams, TimeNs};

/// A MEMS gyro's largest range, ±2000 °/s, rad/s.
pub const GYRO_RANGE_RAD_S: f64 = 2000.0 * std::f64::consts::PI / 180.0;
/// A MEMS accelerometer's largest common range, ±16 g, m/s².
pub const ACCEL_RANGE_M_S2: f64 = 16.0 * 9.806_65;
/// The wheel-rate bound is at least this, rad/s at the wheel.
pub const MIN_WHEEL_RATE_RAD_S: f64 = 100.0;
/// The wheel-rate bound: what a free wheel at the torque limit reaches in this long, s.
pub const FREE_SPIN_S: f64 = 2.0;
/// The wheel-acceleration bound: this many times a free wheel's at the torque limit.
pub const ACCEL_MARGIN: f64 = 4.0;
/// A device's velocity estimate may lag its counts by this much (a filter), s.
pub const RATE_LAG_S: f64 = 0.02;
/// A fused pitch may change per sample by the gyro's range over the interval plus this, rad.
pub const FUSED_PITCH_SLACK_RAD: f64 = 0.05;
/// A sample may map this far after its arrival (beyond the clock fit's own uncertainty), ns.
pub const STAMP_LEAD_NS: TimeNs = 2_000_000;
/// A sample may map this much further before its arrival than the stale timeout, ns.
pub const STAMP_AGE_MARGIN_NS: TimeNs = 100_000_000;
/// A device clock may advance this much more than the host's between two samples (the host's
/// arrival jitter), µs, on top of the stale timeout.
pub const STAMP_AHEAD_MARGIN_US: f64 = 50_000.0;
/// A Pong may disagree with the clock fit by its own and the fit's uncertainty plus this, ns.
pub const PONG_FIT_SLACK_NS: f64 = 1_000_000.0;
/// Pings remembered for their Pongs (8 at 20 Hz: 400 ms).
pub const PINGS_REMEMBERED: usize = 8;
/// The fastest sample rate a Hello may announce, Hz (1 kHz of IMU and wheel samples already
/// takes 69 % of 921 600 baud).
pub const MAX_SAMPLE_RATE_HZ: u16 = 10_000;

/// A checked value: a field of a message (or of a CAN drive's reply). Wheels are 0 left, 1 right;
/// IMU axes 0 x, 1 y, 2 z.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Field {
    /// ImuSample `t_us`.
    ImuTime,
    /// ImuSample `gyro_rad_s[axis]`.
    Gyro(u8),
    /// ImuSample `accel_m_s2[axis]`.
    Accel(u8),
    /// ImuSample `fused_pitch_rad`.
    FusedPitch,
    /// WheelSample `t_us`.
    WheelTime,
    /// WheelSample `counts[wheel]`.
    Counts(u8),
    /// WheelSample `counts_per_s[wheel]`.
    CountsPerS(u8),
    /// Status `state`.
    StatusState,
    /// Status `applied_torque_nm[wheel]`.
    StatusTorque(u8),
    /// Pong `host_t0`.
    PongHostT0,
    /// Pong `device_tx_us − device_rx_us`.
    PongTurnaround,
    /// Pong device times against the clock fit.
    PongOffset,
    /// ODrive encoder estimate `pos_estimate` of a wheel's drive, turns.
    OdrivePosition(u8),
    /// ODrive encoder estimate `vel_estimate`, turns/s.
    OdriveVelocity(u8),
    /// ODrive torque setpoint (Get_Torques target, Get_Iq setpoint × the torque constant), N·m.
    OdriveTorque(u8),
    /// MIT reply position, rad (unwrapped).
    MitPosition(u8),
    /// MIT reply velocity, rad/s.
    MitVelocity(u8),
    /// moteus reply position (register 0x001), revolutions of the output shaft.
    MoteusPosition(u8),
    /// moteus reply velocity (0x002), Hz.
    MoteusVelocity(u8),
    /// moteus reply voltage (0x00d), V.
    MoteusVoltage(u8),
    /// moteus reply board temperature (0x00e), °C.
    MoteusTemperature(u8),
    /// moteus reply torque (0x003), N·m.
    MoteusTorque(u8),
    /// A moteus reply whose subframes do not read to their end, or that lacks a register of the
    /// query (the value: the byte where it stopped, or the register).
    MoteusReply(u8),
}

const AXES: [&str; 3] = ["x", "y", "z"];
const WHEELS: [&str; 2] = ["left", "right"];

impl Field {
    /// Every field's code, name and unit: the codes are the event encoding (crate::cause).
    fn table(self) -> (u8, String, &'static str) {
        let axis = |i: u8| AXES.get(usize::from(i)).copied().unwrap_or("?");
        let wheel = |i: u8| WHEELS.get(usize::from(i)).copied().unwrap_or("?");
        match self {
            Self::ImuTime => (1, "ImuSample t_us".into(), "µs"),
            Self::Gyro(i) => (2 + i.min(2), format!("gyro_rad_s[{}]", axis(i)), "rad/s"),
            Self::Accel(i) => (5 + i.min(2), format!("accel_m_s2[{}]", axis(i)), "m/s²"),
            Self::FusedPitch => (8, "fused_pitch_rad".into(), "rad"),
            Self::WheelTime => (9, "WheelSample t_us".into(), "µs"),
            Self::Counts(w) => (10 + w.min(1), format!("counts[{}]", wheel(w)), "counts"),
            Self::CountsPerS(w) => (12 + w.min(1), format!("counts_per_s[{}]", wheel(w)), "counts/s"),
            Self::StatusState => (14, "Status state".into(), ""),
            Self::StatusTorque(w) => (15 + w.min(1), format!("Status applied_torque_nm[{}]", wheel(w)), "N·m"),
            Self::PongHostT0 => (17, "Pong host_t0".into(), "ns"),
            Self::PongTurnaround => (18, "Pong device_tx_us − device_rx_us".into(), "µs"),
            Self::PongOffset => (19, "Pong device_rx_us/device_tx_us".into(), "µs"),
            Self::OdrivePosition(w) => (20 + w.min(1), format!("ODrive pos_estimate[{}]", wheel(w)), "turns"),
            Self::OdriveVelocity(w) => (22 + w.min(1), format!("ODrive vel_estimate[{}]", wheel(w)), "turns/s"),
            Self::OdriveTorque(w) => (24 + w.min(1), format!("ODrive torque setpoint[{}]", wheel(w)), "N·m"),
            Self::MitPosition(w) => (26 + w.min(1), format!("MIT position[{}]", wheel(w)), "rad"),
            Self::MitVelocity(w) => (28 + w.min(1), format!("MIT velocity[{}]", wheel(w)), "rad/s"),
            Self::MoteusPosition(w) => (30 + w.min(1), format!("moteus position[{}]", wheel(w)), "rev"),
            Self::MoteusVelocity(w) => (32 + w.min(1), format!("moteus velocity[{}]", wheel(w)), "Hz"),
            Self::MoteusVoltage(w) => (34 + w.min(1), format!("moteus voltage[{}]", wheel(w)), "V"),
            Self::MoteusTemperature(w) => (36 + w.min(1), format!("moteus temperature[{}]", wheel(w)), "°C"),
            Self::MoteusTorque(w) => (38 + w.min(1), format!("moteus torque[{}]", wheel(w)), "N·m"),
            Self::MoteusReply(w) => (40 + w.min(1), format!("moteus reply[{}]", wheel(w)), ""),
        }
    }

    /// Every field (for decoding and per-field counters).
    pub const ALL: [Self; 41] = [
        Self::ImuTime,
        Self::Gyro(0),
        Self::Gyro(1),
        Self::Gyro(2),
        Self::Accel(0),
        Self::Accel(1),
        Self::Accel(2),
        Self::FusedPitch,
        Self::WheelTime,
        Self::Counts(0),
        Self::Counts(1),
        Self::CountsPerS(0),
        Self::CountsPerS(1),
        Self::StatusState,
        Self::StatusTorque(0),
        Self::StatusTorque(1),
        Self::PongHostT0,
        Self::PongTurnaround,
        Self::PongOffset,
        Self::OdrivePosition(0),
        Self::OdrivePosition(1),
        Self::OdriveVelocity(0),
        Self::OdriveVelocity(1),
        Self::OdriveTorque(0),
        Self::OdriveTorque(1),
        Self::MitPosition(0),
        Self::MitPosition(1),
        Self::MitVelocity(0),
        Self::MitVelocity(1),
        Self::MoteusPosition(0),
        Self::MoteusPosition(1),
        Self::MoteusVelocity(0),
        Self::MoteusVelocity(1),
        Self::MoteusVoltage(0),
        Self::MoteusVoltage(1),
        Self::MoteusTemperature(0),
        Self::MoteusTemperature(1),
        Self::MoteusTorque(0),
        Self::MoteusTorque(1),
        Self::MoteusReply(0),
        Self::MoteusReply(1),
    ];

    /// Its code (1…41).
    pub fn code(self) -> u8 {
        self.table().0
    }

    /// The field of a code.
    pub fn from_code(code: u8) -> Option<Self> {
        Self::ALL.into_iter().find(|f| f.code() == code)
    }

    /// Its name as in docs/serial-protocol.md ("counts[left]", "accel_m_s2[x]").
    pub fn name(self) -> String {
        self.table().1
    }

    /// Its unit ("" for codes).
    pub fn unit(self) -> &'static str {
        self.table().2
    }
}

/// Which rule a value broke.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Check {
    /// Infinite, or NaN where NaN does not mean "none".
    NotFinite = 1,
    /// Beyond the sensor's range or the physical bound.
    Range = 2,
    /// Changed more in one sample than the rate bound allows over the elapsed time.
    Jump = 3,
    /// A reported rate disagrees with the rate of the reported angles.
    RateMismatch = 4,
    /// A stamp not newer than the last accepted one.
    NotNewer = 5,
    /// Stamps closer together than the announced rate allows.
    TooFast = 6,
    /// The device clock advanced further than the host's since the last sample.
    AheadOfHost = 7,
    /// The stamp maps to after the sample's arrival.
    Future = 8,
    /// The stamp maps to further before its arrival than any queueing explains.
    Old = 9,
    /// Not one of the protocol's codes.
    UnknownCode = 10,
    /// A Pong's `host_t0` that no outstanding Ping carried.
    NotSent = 11,
    /// A negative duration.
    Negative = 12,
    /// A Pong's turnaround not shorter than the host's round trip.
    BeyondRoundTrip = 13,
    /// A Pong off the clock fit by more than the exchanges' uncertainty.
    OffFit = 14,
}

impl Check {
    const ALL: [Self; 14] = [
        Self::NotFinite,
        Self::Range,
        Self::Jump,
        Self::RateMismatch,
        Self::NotNewer,
        Self::TooFast,
        Self::AheadOfHost,
        Self::Future,
        Self::Old,
        Self::UnknownCode,
        Self::NotSent,
        Self::Negative,
        Self::BeyondRoundTrip,
        Self::OffFit,
    ];

    /// The check of a code.
    pub fn from_code(code: u8) -> Option<Self> {
        Self::ALL.into_iter().find(|c| *c as u8 == code)
    }
}

/// One rejected value: which field, which rule, the value and the bound it broke (in the
/// field's unit).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Violation {
    /// The field.
    pub field: Field,
    /// The rule.
    pub check: Check,
    /// The offending value (or difference, for [`Check::Jump`] and [`Check::RateMismatch`]).
    pub value: f64,
    /// The bound.
    pub limit: f64,
}

impl Violation {
    /// A violation of `check` by `field`.
    pub fn new(field: Field, check: Check, value: f64, limit: f64) -> Self {
        Self {
            field,
            check,
            value,
            limit,
        }
    }
}

/// A number as a person reads it: integers in full (up to 10¹⁶), large and tiny ones with an
/// exponent (1e30), NaN and ±inf by name.
pub fn fmt_num(v: f64) -> String {
    if v.is_nan() {
        "NaN".into()
    } else if v.is_infinite() {
        if v > 0.0 { "inf".into() } else { "-inf".into() }
    } else if v.fract() == 0.0 && v.abs() < 1e16 {
        format!("{}", v as i64)
    } else if v.abs() >= 1e7 || v.abs() < 1e-3 {
        // A device's value is an f32: its own shortest form (1e30, not 1.0000000150474662e30).
        let single = v as f32;
        let shortest = if f64::from(single) == v {
            format!("{single:e}")
        } else {
            format!("{v:e}")
        };
        if shortest.len() <= 10 {
            shortest
        } else {
            format!("{v:.4e}")
        }
    } else {
        format!("{}", (v * 1e4).round() / 1e4)
    }
}

impl std::fmt::Display for Violation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let name = self.field.name();
        let unit = self.field.unit();
        let u = if unit.is_empty() {
            String::new()
        } else {
            format!(" {unit}")
        };
        let (v, l) = (fmt_num(self.value), fmt_num(self.limit));
        match self.check {
            Check::NotFinite => write!(f, "{name} = {v}: not finite"),
            Check::Range => write!(f, "{name} = {v}{u}: beyond ±{l}{u}"),
            Check::Jump => write!(f, "{name} jumped by {v}{u} in one sample (at most ±{l})"),
            Check::RateMismatch => write!(
                f,
                "{name} differs by {v}{u} from the rate its own readings show (at most {l})"
            ),
            Check::NotNewer => write!(f, "{name} is {v} µs from the last one: not newer"),
            Check::TooFast => write!(
                f,
                "{name} came {v} µs after the last one, faster than the Hello's rate (period {l} µs)"
            ),
            Check::AheadOfHost => write!(
                f,
                "{name} advanced {v} µs more than the host's clock since the last sample (at most {l} µs)"
            ),
            Check::Future => write!(f, "{name} maps to {v} µs after the sample arrived (at most {l} µs)"),
            Check::Old => write!(f, "{name} maps to {v} µs before the sample arrived (at most {l} µs)"),
            Check::UnknownCode => write!(f, "{name} = {v}: not a code of the protocol"),
            Check::NotSent => write!(f, "{name} = {v} was never sent (or was answered already)"),
            Check::Negative => write!(f, "{name} = {v}{u}: negative"),
            Check::BeyondRoundTrip => write!(f, "{name} = {v}{u}: not shorter than the host's round trip of {l}{u}"),
            Check::OffFit => write!(f, "{name}: {v}{u} off the clock fit (at most {l}{u})"),
        }
    }
}

/// The wheels' physical bounds, at the wheel and relative to the body.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WheelLimits {
    /// |rate|, rad/s.
    pub rate_rad_s: f64,
    /// |acceleration|, rad/s².
    pub accel_rad_s2: f64,
}

impl WheelLimits {
    /// The bounds of a rig whose model is `params` and whose motor torque limit, at the wheel
    /// (shaft torque × gear), is `wheel_torque_nm` per wheel: a free wheel (half of I_w) at that
    /// torque accelerates at α = τ / (I_w / 2); the rate bound is α × [`FREE_SPIN_S`] (at least
    /// [`MIN_WHEEL_RATE_RAD_S`]) unless `rate_rad_s` is configured, the acceleration bound
    /// [`ACCEL_MARGIN`] × α.
    pub fn for_rig(params: &ModelParams, wheel_torque_nm: f64, rate_rad_s: Option<f64>) -> Self {
        let inertia = (params.wheel_inertia_kg_m2 / 2.0).max(1e-9);
        let alpha = (wheel_torque_nm.abs() / inertia).max(1.0);
        Self {
            rate_rad_s: rate_rad_s.unwrap_or((alpha * FREE_SPIN_S).max(MIN_WHEEL_RATE_RAD_S)),
            accel_rad_s2: ACCEL_MARGIN * alpha,
        }
    }
}

/// One wheel's last accepted reading, for the bounded-change and rate-consistency checks; the
/// caller's units (`unit_per_rad` of them per wheel radian: counts, turns or motor radians).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct WheelTrack {
    last: Option<(f64, f64)>,
}

/// A wheel reading to check, in the caller's units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WheelReading {
    /// When, s (device or host clock, the caller's).
    pub t_s: f64,
    /// The angle (unwrapped).
    pub angle: f64,
    /// The rate, if reported (NaN already turned into `None`).
    pub rate: Option<f64>,
    /// The elapsed time used for the bounds is at least this, s (a drive's message period, when
    /// arrival stamps bunch).
    pub min_dt_s: f64,
    /// Units per wheel radian (|counts per rad| etc.).
    pub unit_per_rad: f64,
    /// The angle's resolution, in its unit (a count, a float's rounding).
    pub quantum: f64,
    /// Check the rate against the angles' own (false when the stamps are too coarse for it).
    pub rate_consistency: bool,
}

impl WheelTrack {
    /// Checks `r` against `limits` and this wheel's last accepted reading; `fields` name the
    /// angle and the rate.
    pub fn check(&self, r: &WheelReading, fields: (Field, Field), limits: &WheelLimits) -> Result<(), Violation> {
        let (angle_field, rate_field) = fields;
        if !r.angle.is_finite() {
            return Err(Violation::new(angle_field, Check::NotFinite, r.angle, 0.0));
        }
        let rate_max = limits.rate_rad_s * r.unit_per_rad;
        if let Some(rate) = r.rate {
            if !rate.is_finite() {
                return Err(Violation::new(rate_field, Check::NotFinite, rate, 0.0));
            }
            if rate.abs() > rate_max {
                return Err(Violation::new(rate_field, Check::Range, rate, rate_max));
            }
        }
        let Some((t0, a0)) = self.last else {
            return Ok(());
        };
        let dt = (r.t_s - t0).max(r.min_dt_s).max(1e-6);
        let step = r.angle - a0;
        let step_max = rate_max * dt + 2.0 * r.quantum;
        if step.abs() > step_max {
            return Err(Violation::new(
                angle_field,
                Check::Jump,
                step,
                step_max.floor().max(r.quantum),
            ));
        }
        if let Some(rate) = r.rate
            && r.rate_consistency
        {
            let off = rate - step / dt;
            let tolerance = limits.accel_rad_s2 * (dt + RATE_LAG_S) * r.unit_per_rad + 2.0 * r.quantum / dt;
            if off.abs() > tolerance {
                return Err(Violation::new(rate_field, Check::RateMismatch, off, tolerance));
            }
        }
        Ok(())
    }

    /// When the last accepted reading was taken, s.
    pub fn last_t_s(&self) -> Option<f64> {
        self.last.map(|(t, _)| t)
    }

    /// Takes `r` as the last accepted reading.
    pub fn accept(&mut self, r: &WheelReading) {
        self.last = Some((r.t_s, r.angle));
    }

    /// Forgets the last reading (a new stream: the next one is checked on its own).
    pub fn reset(&mut self) {
        self.last = None;
    }
}

/// A CAN driver's side of the checks: the wheels' bounds the link gave it, and its newest
/// rejection for the link to count.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReplyChecks {
    /// The bounds (until the link sets the rig's: infinite, so only finiteness is checked).
    pub limits: WheelLimits,
    rejection: Option<Violation>,
}

impl Default for ReplyChecks {
    fn default() -> Self {
        Self {
            limits: WheelLimits {
                rate_rad_s: f64::INFINITY,
                accel_rad_s2: f64::INFINITY,
            },
            rejection: None,
        }
    }
}

impl ReplyChecks {
    /// Keeps `v` for the link (the newest wins: one per frame, and the link takes it after each).
    pub fn reject(&mut self, v: Violation) {
        self.rejection = Some(v);
    }

    /// The rejection since the last call.
    pub fn take(&mut self) -> Option<Violation> {
        self.rejection.take()
    }
}

/// A device's stream of stamps (wrapping u32 µs): the last accepted and when it arrived.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct StampTrack {
    last: Option<(u32, TimeNs)>,
}

impl StampTrack {
    /// The device time since the last accepted stamp, µs, if `raw` is plausible at `now_ns`:
    /// newer, no faster than `period_us / 2`, and not ahead of the host's clock by more than
    /// `ahead_us` (0 for the first stamp).
    fn check(
        &self,
        field: Field,
        raw: u32,
        now_ns: TimeNs,
        period_us: Option<f64>,
        ahead_us: f64,
    ) -> Result<f64, Violation> {
        let Some((last, arrived_ns)) = self.last else {
            return Ok(0.0);
        };
        let dt = f64::from(raw.wrapping_sub(last) as i32);
        if dt <= 0.0 {
            return Err(Violation::new(field, Check::NotNewer, dt, 0.0));
        }
        if let Some(p) = period_us
            && dt < 0.5 * p
        {
            return Err(Violation::new(field, Check::TooFast, dt, p));
        }
        let host_us = now_ns.saturating_sub(arrived_ns) as f64 / 1e3;
        if dt > host_us + ahead_us {
            return Err(Violation::new(field, Check::AheadOfHost, dt - host_us, ahead_us));
        }
        Ok(dt)
    }

    fn accept(&mut self, raw: u32, now_ns: TimeNs) {
        self.last = Some((raw, now_ns));
    }
}

/// Where an IMU sample's stamp maps on the host's clock, for the age check: the mapped instant,
/// the fit's own uncertainty, and how late the host itself read.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Mapped {
    /// The stamp on the host's clock, ns.
    pub host_ns: f64,
    /// The fit's uncertainty (half the largest round trip in it), ns.
    pub uncertainty_ns: f64,
    /// How long the host went without reading before this read, ns: samples queued meanwhile are
    /// that much older through no fault of the device's.
    pub host_gap_ns: f64,
}

/// Everything checked of the serial device's stream (docs/serial-protocol.md §6.1).
#[derive(Clone, Debug)]
pub struct DeviceChecks {
    limits: Limits,
    rad_per_count: [f64; 2],
    imu_period_us: Option<f64>,
    wheel_period_us: Option<f64>,
    max_torque_nm: Option<f64>,
    imu_stamp: StampTrack,
    wheel_stamp: StampTrack,
    fused: Option<f64>,
    counts: Option<([i32; 2], [i64; 2])>,
    wheels: [WheelTrack; 2],
}

/// The bounds of a device's values.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limits {
    /// |gyro rate| on every axis, rad/s.
    pub gyro_rad_s: f64,
    /// |specific force| on every axis, m/s².
    pub accel_m_s2: f64,
    /// The wheels' rate and acceleration.
    pub wheels: WheelLimits,
    /// How much older than its arrival a sample's mapped stamp may be, ns (the stale timeout
    /// plus [`STAMP_AGE_MARGIN_NS`]).
    pub max_sample_age_ns: TimeNs,
}

impl Limits {
    /// The bounds for `wheels` with the stale timeout `stale_timeout_ns`; the sensor ranges are
    /// the documented defaults.
    pub fn new(wheels: WheelLimits, stale_timeout_ns: TimeNs) -> Self {
        Self {
            gyro_rad_s: GYRO_RANGE_RAD_S,
            accel_m_s2: ACCEL_RANGE_M_S2,
            wheels,
            max_sample_age_ns: stale_timeout_ns + STAMP_AGE_MARGIN_NS,
        }
    }

    /// How much further than the host's clock a device clock may advance between two samples,
    /// µs.
    fn ahead_us(&self) -> f64 {
        (self.max_sample_age_ns as f64) / 1e3 + STAMP_AHEAD_MARGIN_US
    }
}

impl DeviceChecks {
    /// Checks for a device with the wheels of `geometry` under `limits`.
    pub fn new(limits: Limits, geometry: &WheelGeometry) -> Self {
        Self {
            limits,
            rad_per_count: [0, 1].map(|k| geometry.rad_per_count(k).abs().max(1e-12)),
            imu_period_us: None,
            wheel_period_us: None,
            max_torque_nm: None,
            imu_stamp: StampTrack::default(),
            wheel_stamp: StampTrack::default(),
            fused: None,
            counts: None,
            wheels: [WheelTrack::default(); 2],
        }
    }

    /// The bounds.
    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    /// The device's announced rates and torque range (from its Hello).
    pub fn hello(&mut self, h: &Hello) {
        let period = |hz: u16| (hz > 0).then(|| 1e6 / f64::from(hz));
        self.imu_period_us = period(h.imu_rate_hz);
        self.wheel_period_us = period(h.wheel_rate_hz);
        self.max_torque_nm = Some(f64::from(h.max_torque_nm)).filter(|t| t.is_finite() && *t > 0.0);
    }

    /// Checks an IMU sample that arrived at `now_ns` (its stamp `mapped` on the host's clock
    /// once the clock is synced) and takes it as the last accepted one if it passes.
    pub fn imu(&mut self, now_ns: TimeNs, s: &ImuSample, mapped: Option<Mapped>) -> Result<(), Violation> {
        let l = &self.limits;
        let dt_us = self
            .imu_stamp
            .check(Field::ImuTime, s.t_us, now_ns, self.imu_period_us, l.ahead_us())?;
        for (i, &g) in s.gyro_rad_s.iter().enumerate() {
            finite_within(Field::Gyro(i as u8), f64::from(g), l.gyro_rad_s)?;
        }
        for (i, &a) in s.accel_m_s2.iter().enumerate() {
            finite_within(Field::Accel(i as u8), f64::from(a), l.accel_m_s2)?;
        }
        let fused = f64::from(s.fused_pitch_rad);
        if !fused.is_nan() {
            finite_within(Field::FusedPitch, fused, std::f64::consts::PI)?;
            if let Some(last) = self.fused
                && dt_us > 0.0
            {
                let max = l.gyro_rad_s * dt_us * 1e-6 + FUSED_PITCH_SLACK_RAD;
                if (fused - last).abs() > max {
                    return Err(Violation::new(Field::FusedPitch, Check::Jump, fused - last, max));
                }
            }
        }
        if let Some(m) = mapped {
            let lead = m.host_ns - now_ns as f64;
            let lead_max = STAMP_LEAD_NS as f64 + m.uncertainty_ns;
            if lead > lead_max {
                return Err(Violation::new(
                    Field::ImuTime,
                    Check::Future,
                    lead / 1e3,
                    lead_max / 1e3,
                ));
            }
            let age_max = l.max_sample_age_ns as f64 + m.uncertainty_ns + m.host_gap_ns;
            if -lead > age_max {
                return Err(Violation::new(Field::ImuTime, Check::Old, -lead / 1e3, age_max / 1e3));
            }
        }
        self.imu_stamp.accept(s.t_us, now_ns);
        if !fused.is_nan() {
            self.fused = Some(fused);
        }
        Ok(())
    }

    /// Checks a wheel sample that arrived at `now_ns` and takes it as the last accepted one if
    /// it passes.
    pub fn wheel(&mut self, now_ns: TimeNs, w: &WheelSample) -> Result<(), Violation> {
        let dt_us = self.wheel_stamp.check(
            Field::WheelTime,
            w.t_us,
            now_ns,
            self.wheel_period_us,
            self.limits.ahead_us(),
        )?;
        // Counts since boot wrap: unwrapped from the last accepted sample on.
        let (raw, mut total) = self.counts.unwrap_or((w.counts, w.counts.map(i64::from)));
        for k in 0..2 {
            total[k] += i64::from(w.counts[k].wrapping_sub(raw[k]));
        }
        // The track's time is the device's, advanced by the checked interval.
        let t0 = self.wheels[0].last.map_or(0.0, |(t, _)| t);
        let readings = [0, 1].map(|k| {
            let v = f64::from(w.counts_per_s[k]);
            WheelReading {
                t_s: t0 + dt_us * 1e-6,
                angle: total[k] as f64,
                rate: (!v.is_nan()).then_some(v),
                min_dt_s: 0.0,
                unit_per_rad: 1.0 / self.rad_per_count[k],
                quantum: 1.0,
                rate_consistency: true,
            }
        });
        for (k, (track, r)) in self.wheels.iter().zip(&readings).enumerate() {
            let fields = (Field::Counts(k as u8), Field::CountsPerS(k as u8));
            track.check(r, fields, &self.limits.wheels)?;
        }
        for (track, r) in self.wheels.iter_mut().zip(&readings) {
            track.accept(r);
        }
        self.counts = Some((w.counts, total));
        self.wheel_stamp.accept(w.t_us, now_ns);
        Ok(())
    }

    /// Checks a Status: a known state, finite applied torques within the device's range.
    pub fn status(&self, s: &Status) -> Result<(), Violation> {
        if s.state > device_state::FAULT {
            return Err(Violation::new(
                Field::StatusState,
                Check::UnknownCode,
                f64::from(s.state),
                2.0,
            ));
        }
        // The device clamps to its max_torque_nm; a little rounding on the way.
        let max = self.max_torque_nm.map_or(f64::INFINITY, |m| m * 1.001 + 1e-6);
        for (k, &t) in s.applied_torque_nm.iter().enumerate() {
            let t = f64::from(t);
            if !t.is_finite() {
                return Err(Violation::new(Field::StatusTorque(k as u8), Check::NotFinite, t, max));
            }
            if t.abs() > max {
                return Err(Violation::new(Field::StatusTorque(k as u8), Check::Range, t, max));
            }
        }
        Ok(())
    }
}

/// `value` finite and |value| ≤ `max`.
pub fn finite_within(field: Field, value: f64, max: f64) -> Result<(), Violation> {
    if !value.is_finite() {
        Err(Violation::new(field, Check::NotFinite, value, max))
    } else if value.abs() > max {
        Err(Violation::new(field, Check::Range, value, max))
    } else {
        Ok(())
    }
}

/// The host's recent Pings, for matching their Pongs.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PingLog {
    sent: [Option<u64>; PINGS_REMEMBERED],
    next: usize,
}

impl PingLog {
    /// A Ping carrying `host_t0` went out.
    pub fn sent(&mut self, host_t0: u64) {
        self.sent[self.next] = Some(host_t0);
        self.next = (self.next + 1) % PINGS_REMEMBERED;
    }

    /// True if `host_t0` is an outstanding Ping's; it is answered from now on.
    pub fn answer(&mut self, host_t0: u64) -> bool {
        match self.sent.iter_mut().find(|s| **s == Some(host_t0)) {
            Some(slot) => {
                *slot = None;
                true
            }
            None => false,
        }
    }
}

/// Checks a Pong (its Ping left at `host_t0`, it arrived at `now_ns`) whose Ping was
/// outstanding (`sent`), before the clock fit takes it. `fit_error_ns` is how far the exchange's
/// midpoint lies from the fit and the bound for it, once the clock has a fit.
pub fn check_pong(
    sent: bool,
    host_t0: u64,
    now_ns: TimeNs,
    device_rx_us: u32,
    device_tx_us: u32,
    fit_error_ns: Option<(f64, f64)>,
) -> Result<(), Violation> {
    if !sent || host_t0 > now_ns {
        return Err(Violation::new(Field::PongHostT0, Check::NotSent, host_t0 as f64, 0.0));
    }
    let turnaround_us = f64::from(device_tx_us.wrapping_sub(device_rx_us) as i32);
    if turnaround_us < 0.0 {
        return Err(Violation::new(
            Field::PongTurnaround,
            Check::Negative,
            turnaround_us,
            0.0,
        ));
    }
    let round_trip_us = (now_ns - host_t0) as f64 / 1e3;
    if turnaround_us >= round_trip_us {
        return Err(Violation::new(
            Field::PongTurnaround,
            Check::BeyondRoundTrip,
            turnaround_us,
            round_trip_us,
        ));
    }
    if let Some((error_ns, bound_ns)) = fit_error_ns
        && error_ns.abs() > bound_ns
    {
        return Err(Violation::new(
            Field::PongOffset,
            Check::OffFit,
            error_ns / 1e3,
            bound_ns / 1e3,
        ));
    }
    Ok(())
}

/// The bad samples of a link: counted per field; more than `max` within `window_ns` is a burst.
#[derive(Clone, Debug)]
pub struct BadSamples {
    max: u32,
    window_ns: TimeNs,
    window_start_ns: TimeNs,
    in_window: u32,
    first_in_window: Option<Violation>,
    last: Option<Violation>,
    per_field: [u64; Field::ALL.len()],
}

impl BadSamples {
    /// More than `max` within `window_ns` is a burst.
    pub fn new(max: u32, window_ns: TimeNs) -> Self {
        Self {
            max,
            window_ns,
            window_start_ns: 0,
            in_window: 0,
            first_in_window: None,
            last: None,
            per_field: [0; Field::ALL.len()],
        }
    }

    /// Counts `v`, rejected at `now_ns`.
    pub fn note(&mut self, now_ns: TimeNs, v: Violation) {
        if self.in_window == 0 || now_ns.saturating_sub(self.window_start_ns) > self.window_ns {
            self.window_start_ns = now_ns;
            self.in_window = 0;
            self.first_in_window = Some(v);
        }
        self.in_window += 1;
        self.last = Some(v);
        if let Some(i) = Field::ALL.iter().position(|f| *f == v.field) {
            self.per_field[i] += 1;
        }
    }

    /// The burst at `now_ns`, if any: the window's first rejection and how many there were.
    pub fn burst(&self, now_ns: TimeNs) -> Option<(Violation, u32)> {
        if self.in_window > self.max && now_ns.saturating_sub(self.window_start_ns) <= self.window_ns {
            self.first_in_window.map(|v| (v, self.in_window))
        } else {
            None
        }
    }

    /// All bad samples so far.
    pub fn total(&self) -> u64 {
        self.per_field.iter().sum()
    }

    /// Bad samples of `field` so far.
    pub fn of(&self, field: Field) -> u64 {
        Field::ALL
            .iter()
            .position(|f| *f == field)
            .map_or(0, |i| self.per_field[i])
    }

    /// The newest rejection.
    pub fn last(&self) -> Option<Violation> {
        self.last
    }

    /// "3 gyro_rad_s[y], 1 Pong host_t0": the fields rejected so far, with their counts.
    pub fn summary(&self) -> String {
        let parts: Vec<String> = Field::ALL
            .iter()
            .zip(&self.per_field)
            .filter(|(_, n)| **n > 0)
            .map(|(f, n)| format!("{n} {}", f.name()))
            .collect();
        if parts.is_empty() {
            "none".into()
        } else {
            parts.join(", ")
        }
    }
}

/// What a configuration needs of the device's Hello.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HelloNeeds {
    /// The largest per-motor torque limit configured, N·m at the shaft (0: the device drives no
    /// motor, the CAN profile).
    pub torque_limit_nm: f64,
    /// The capability bits the configuration needs.
    pub capabilities: u16,
    /// The configured encoder counts per motor revolution (None: no encoders on this device).
    pub counts_per_rev: Option<u32>,
    /// The configured device watchdog, ms (None: the device arms nothing).
    pub watchdog_ms: Option<u16>,
    /// Samples must come more often than this, ns (the stale timeout).
    pub stale_timeout_ns: TimeNs,
}

impl HelloNeeds {
    /// The needs of the serial profile (the device drives the motors and reads the encoders)
    /// or, `drives = false`, of an IMU-only device (the CAN profile).
    pub fn new(
        drives: bool,
        torque_limit_nm: f64,
        counts_per_rev: u32,
        watchdog_ms: u16,
        use_fused_pitch: bool,
        stale_timeout_ns: TimeNs,
    ) -> Self {
        // The accelerometer corrects the gyro's drift; a device's own fused pitch can replace it.
        let mut capabilities = CAP_GYRO | if use_fused_pitch { 0 } else { CAP_ACCEL };
        if drives {
            capabilities |= CAP_ENCODERS | CAP_WATCHDOG;
        }
        Self {
            torque_limit_nm: if drives { torque_limit_nm } else { 0.0 },
            capabilities,
            counts_per_rev: drives.then_some(counts_per_rev),
            watchdog_ms: drives.then_some(watchdog_ms),
            stale_timeout_ns,
        }
    }
}

/// Checks the device's Hello against what the configuration needs: the protocol version, the
/// torque range, the capabilities, the counts per revolution, the watchdog and the rates. The
/// error is the reason to refuse and the detail naming both sides.
pub fn check_hello(h: &Hello, needs: &HelloNeeds) -> Result<(), (DisarmReason, Detail)> {
    if h.protocol_version != PROTOCOL_VERSION {
        return Err((
            DisarmReason::ProtocolVersion,
            Detail::Version {
                device: h.protocol_version,
                host: PROTOCOL_VERSION,
            },
        ));
    }
    let mismatch = |field, device: u32, configured: u32| {
        Err((
            DisarmReason::HelloMismatch,
            Detail::Hello {
                field,
                device,
                configured,
            },
        ))
    };
    // Without the fused pitch there is nothing to replace the accelerometer.
    let mut caps = needs.capabilities;
    if caps & CAP_ACCEL == 0 && h.capabilities & CAP_FUSED_PITCH == 0 {
        caps |= CAP_ACCEL;
    }
    if h.capabilities & caps != caps {
        return mismatch(HelloField::Capabilities, u32::from(h.capabilities), u32::from(caps));
    }
    if needs.torque_limit_nm > 0.0 {
        let max = f64::from(h.max_torque_nm);
        if !(max.is_finite() && max > 0.0 && max >= needs.torque_limit_nm) {
            return mismatch(
                HelloField::MaxTorque,
                h.max_torque_nm.to_bits(),
                (needs.torque_limit_nm as f32).to_bits(),
            );
        }
    }
    if let Some(cpr) = needs.counts_per_rev
        && h.encoder_counts_per_rev != cpr
    {
        return mismatch(HelloField::CountsPerRev, h.encoder_counts_per_rev, cpr);
    }
    if let Some(wd) = needs.watchdog_ms
        && h.max_watchdog_ms < wd
    {
        return mismatch(HelloField::MaxWatchdog, u32::from(h.max_watchdog_ms), u32::from(wd));
    }
    // A sample at least every stale timeout, or the stale rule would trip at once.
    let stale_ms = (needs.stale_timeout_ns / 1_000_000).max(1) as u32;
    let too_slow = |hz: u16| hz == 0 || hz > MAX_SAMPLE_RATE_HZ || 1e9 / f64::from(hz) >= needs.stale_timeout_ns as f64;
    if too_slow(h.imu_rate_hz) {
        return mismatch(HelloField::ImuRate, u32::from(h.imu_rate_hz), stale_ms);
    }
    if needs.counts_per_rev.is_some() && too_slow(h.wheel_rate_hz) {
        return mismatch(HelloField::WheelRate, u32::from(h.wheel_rate_hz), stale_ms);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn geometry() -> WheelGeometry {
        WheelGeometry {
            wheel_radius_m: 0.25,
            gear_ratio: 1.0,
            counts_per_rev: 16_384,
            direction: [1.0, 1.0],
        }
    }

    fn checks() -> DeviceChecks {
        // The paper's wheels (I_w = 0.125) at 50 N·m a wheel: α = 800 rad/s², 1600 rad/s.
        let wheels = WheelLimits::for_rig(&ModelParams::paper(), 50.0, None);
        let mut c = DeviceChecks::new(Limits::new(wheels, 20 * MS), &geometry());
        c.hello(&Hello {
            protocol_version: 1,
            capabilities: 0x3F,
            imu_rate_hz: 1000,
            wheel_rate_hz: 1000,
            encoder_counts_per_rev: 16_384,
            max_torque_nm: 1.0,
            device_id: 0,
            firmware_version: 0,
            max_watchdog_ms: 500,
        });
        c
    }

    fn imu(t_us: u32) -> ImuSample {
        ImuSample {
            t_us,
            gyro_rad_s: [0.0; 3],
            accel_m_s2: [0.0, 0.0, 9.81],
            fused_pitch_rad: f32::NAN,
        }
    }

    fn wheel(t_us: u32, counts: [i32; 2], rate: [f32; 2]) -> WheelSample {
        WheelSample {
            t_us,
            counts,
            counts_per_s: rate,
        }
    }

    #[test]
    fn the_wheel_bounds_follow_the_free_wheel_at_the_torque_limit() {
        let w = WheelLimits::for_rig(&ModelParams::paper(), 50.0, None);
        // τ / (I_w / 2) = 50 / 0.0625 = 800 rad/s².
        assert!((w.accel_rad_s2 - 4.0 * 800.0).abs() < 1e-9);
        assert!((w.rate_rad_s - 1600.0).abs() < 1e-9);
        // A weak motor still gets the floor; a configured rate wins.
        assert_eq!(
            WheelLimits::for_rig(&ModelParams::paper(), 0.01, None).rate_rad_s,
            100.0
        );
        assert_eq!(
            WheelLimits::for_rig(&ModelParams::paper(), 50.0, Some(30.0)).rate_rad_s,
            30.0
        );
    }

    #[test]
    fn imu_values_beyond_the_sensor_or_not_finite_are_rejected() {
        let mut c = checks();
        assert_eq!(c.imu(MS, &imu(1000), None), Ok(()));
        let mut s = imu(2000);
        s.accel_m_s2[0] = f32::INFINITY;
        let v = c.imu(2 * MS, &s, None).unwrap_err();
        assert_eq!((v.field, v.check), (Field::Accel(0), Check::NotFinite));
        assert_eq!(v.to_string(), "accel_m_s2[x] = inf: not finite");
        let mut s = imu(2000);
        s.gyro_rad_s[1] = 40.0; // 2292 °/s
        let v = c.imu(2 * MS, &s, None).unwrap_err();
        assert_eq!((v.field, v.check), (Field::Gyro(1), Check::Range));
        // A NaN fused pitch is "none"; an infinite one is not.
        let mut s = imu(2000);
        s.fused_pitch_rad = f32::NEG_INFINITY;
        assert_eq!(c.imu(2 * MS, &s, None).unwrap_err().field, Field::FusedPitch);
        // Rejected samples left the stream as it was: the next good one passes.
        assert_eq!(c.imu(2 * MS, &imu(2000), None), Ok(()));
    }

    #[test]
    fn imu_stamps_must_be_newer_at_the_announced_rate_and_not_ahead_of_the_host() {
        let mut c = checks();
        assert_eq!(c.imu(MS, &imu(1000), None), Ok(()));
        assert_eq!(c.imu(2 * MS, &imu(1000), None).unwrap_err().check, Check::NotNewer);
        assert_eq!(c.imu(2 * MS, &imu(900), None).unwrap_err().check, Check::NotNewer);
        // 0.2 ms after the last at 1 kHz: faster than the Hello said.
        assert_eq!(c.imu(2 * MS, &imu(1200), None).unwrap_err().check, Check::TooFast);
        // 5 s of device time within 1 ms of host time.
        assert_eq!(
            c.imu(2 * MS, &imu(5_001_000), None).unwrap_err().check,
            Check::AheadOfHost
        );
        // A pause seen by both clocks is fine.
        assert_eq!(c.imu(3_000 * MS, &imu(2_999_000), None), Ok(()));
    }

    #[test]
    fn a_mapped_stamp_after_arrival_or_far_before_it_is_rejected() {
        let mut c = checks();
        let at = |host_ns: f64| {
            Some(Mapped {
                host_ns,
                uncertainty_ns: 100_000.0,
                host_gap_ns: 250_000.0,
            })
        };
        let now = 1_000 * MS;
        assert_eq!(c.imu(now, &imu(1000), at(now as f64 - 1e6)), Ok(()));
        let v = c.imu(now + MS, &imu(2000), at(now as f64 + 5e6)).unwrap_err();
        assert_eq!(v.check, Check::Future);
        // The stale timeout (20 ms) plus 100 ms: 5 s old is no queueing.
        let v = c.imu(now + MS, &imu(2000), at(now as f64 - 5e9)).unwrap_err();
        assert_eq!(v.check, Check::Old);
        assert_eq!(c.imu(now + MS, &imu(2000), at(now as f64 - 10e6)), Ok(()));
        // After the host itself stalled 300 ms, what queued meanwhile is that much older.
        let late = Some(Mapped {
            host_ns: (now + 301 * MS) as f64 - 290e6,
            uncertainty_ns: 100_000.0,
            host_gap_ns: 300e6,
        });
        assert_eq!(c.imu(now + 301 * MS, &imu(3000), late), Ok(()));
    }

    #[test]
    fn counts_may_move_only_as_fast_as_a_wheel_can() {
        let mut c = checks();
        assert_eq!(c.wheel(MS, &wheel(1000, [5, -5], [0.0, 0.0])), Ok(()));
        // 1600 rad/s × 1 ms = 1.6 rad = 4172 counts at 16384 counts/rev.
        let v = c
            .wheel(2 * MS, &wheel(2000, [5i32.wrapping_add(i32::MIN), -5], [0.0, 0.0]))
            .unwrap_err();
        assert_eq!((v.field, v.check), (Field::Counts(0), Check::Jump));
        assert_eq!(v.value, -2_147_483_648.0);
        assert!(
            v.to_string().starts_with("counts[left] jumped by -2147483648 counts"),
            "{v}"
        );
        // Across the i32 wrap in small steps is motion, not a jump.
        let mut c = checks();
        let near = i32::MAX - 100;
        assert_eq!(c.wheel(MS, &wheel(1000, [near, 0], [f32::NAN; 2])), Ok(()));
        assert_eq!(
            c.wheel(2 * MS, &wheel(2000, [near.wrapping_add(300), 0], [f32::NAN; 2])),
            Ok(())
        );
    }

    #[test]
    fn an_encoder_rate_must_be_finite_possible_and_agree_with_the_counts() {
        let mut c = checks();
        assert_eq!(c.wheel(MS, &wheel(1000, [0, 0], [0.0, 0.0])), Ok(()));
        let v = c.wheel(2 * MS, &wheel(2000, [0, 0], [1e30, 0.0])).unwrap_err();
        assert_eq!((v.field, v.check), (Field::CountsPerS(0), Check::Range));
        assert!(v.to_string().starts_with("counts_per_s[left] = 1e30 counts/s"), "{v}");
        let v = c.wheel(2 * MS, &wheel(2000, [0, 0], [0.0, f32::INFINITY])).unwrap_err();
        assert_eq!((v.field, v.check), (Field::CountsPerS(1), Check::NotFinite));
        // 3 M counts/s (1150 rad/s, possible) while the counts stand still: a mismatch.
        let v = c.wheel(2 * MS, &wheel(2000, [0, 0], [3e6, 0.0])).unwrap_err();
        assert_eq!((v.field, v.check), (Field::CountsPerS(0), Check::RateMismatch));
        // The counts moving at the reported rate pass: 2608 counts in 1 ms = 2.608 M counts/s.
        assert_eq!(c.wheel(2 * MS, &wheel(2000, [2608, 0], [2.6e6, 0.0])), Ok(()));
    }

    #[test]
    fn a_status_needs_a_known_state_and_torques_within_the_device_range() {
        let c = checks();
        let status = |state, torque: f32| Status {
            t_us: 0,
            state,
            faults: 0,
            rx_bad_frames: 0,
            applied_torque_nm: [torque, 0.0],
        };
        assert_eq!(c.status(&status(device_state::ARMED, 0.5)), Ok(()));
        assert_eq!(c.status(&status(7, 0.0)).unwrap_err().check, Check::UnknownCode);
        assert_eq!(c.status(&status(0, f32::NAN)).unwrap_err().check, Check::NotFinite);
        assert_eq!(c.status(&status(0, 1.5)).unwrap_err().check, Check::Range);
    }

    #[test]
    fn a_pong_must_answer_an_outstanding_ping_within_its_round_trip() {
        let mut pings = PingLog::default();
        pings.sent(1_000 * MS);
        assert!(!pings.answer(0));
        assert!(pings.answer(1_000 * MS));
        assert!(!pings.answer(1_000 * MS), "answered once only");
        let now = 1_001 * MS;
        assert_eq!(check_pong(true, 1_000 * MS, now, 500, 510, None), Ok(()));
        let v = check_pong(false, 0, now, 500, 510, None).unwrap_err();
        assert_eq!(
            v.to_string(),
            "Pong host_t0 = 0 was never sent (or was answered already)"
        );
        // tx before rx; a 10 s turnaround within a 1 ms round trip.
        assert_eq!(
            check_pong(true, 1_000 * MS, now, 510, 500, None).unwrap_err().check,
            Check::Negative
        );
        assert_eq!(
            check_pong(true, 1_000 * MS, now, 500, 10_000_500, None)
                .unwrap_err()
                .check,
            Check::BeyondRoundTrip
        );
        assert_eq!(
            check_pong(true, 1_000 * MS, now, 500, 510, Some((5e6, 1e6)))
                .unwrap_err()
                .check,
            Check::OffFit
        );
    }

    #[test]
    fn more_bad_samples_than_allowed_within_the_window_are_a_burst() {
        let mut b = BadSamples::new(3, 100 * MS);
        let v = |value| Violation::new(Field::Counts(0), Check::Jump, value, 1.0);
        for k in 0..3 {
            b.note(k * 10 * MS, v(k as f64));
        }
        assert_eq!(b.burst(30 * MS), None);
        b.note(40 * MS, v(9.0));
        assert_eq!(b.burst(40 * MS), Some((v(0.0), 4)));
        // Spread out, never a burst.
        let mut b = BadSamples::new(3, 100 * MS);
        for k in 0..20 {
            b.note(k * 60 * MS, v(1.0));
            assert_eq!(b.burst(k * 60 * MS), None);
        }
        assert_eq!(b.of(Field::Counts(0)), 20);
        assert_eq!(b.summary(), "20 counts[left]");
    }

    #[test]
    fn field_codes_are_distinct_and_round_trip() {
        for f in Field::ALL {
            assert_eq!(Field::from_code(f.code()), Some(f));
        }
        let codes: std::collections::HashSet<u8> = Field::ALL.iter().map(|f| f.code()).collect();
        assert_eq!(codes.len(), Field::ALL.len());
        for c in Check::ALL {
            assert_eq!(Check::from_code(c as u8), Some(c));
        }
    }

    #[test]
    fn numbers_read_as_a_person_writes_them() {
        assert_eq!(fmt_num(1e30), "1e30");
        assert_eq!(fmt_num(f64::from(1e30f32)), "1e30");
        assert_eq!(fmt_num(1.234_567_891_2e22), "1.2346e22");
        assert_eq!(fmt_num(-2_147_483_648.0), "-2147483648");
        assert_eq!(fmt_num(f64::NAN), "NaN");
        assert_eq!(fmt_num(0.25), "0.25");
        assert_eq!(fmt_num(f64::NEG_INFINITY), "-inf");
    }
}
