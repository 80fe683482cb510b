//! The state X = [φ, φ̇, x, ẋ] from an IMU and two wheel encoders (docs/serial-protocol.md §6).
//!
//! φ̇ is the gyro's pitch rate. φ fuses the accelerometer's tilt atan2(a_forward, a_up), right on
//! average but disturbed by every acceleration, with the integrated gyro, smooth but drifting, by
//! a complementary filter of time constant T: φ ← α (φ + φ̇ Δt) + (1 − α) φ_acc, α = T / (T + Δt);
//! the accelerometer wins below about 1/(2πT) Hz. A device that fuses its own pitch overrides it.
//! The encoders sit between body and wheel, so a wheel's angle is its encoder angle plus φ, and
//! x = r × the mean wheel angle (ẋ likewise), from the origin set at the motion start.

use crate::message::ImuSample;
use twip_shared_types::StateVector;

/// How the IMU sits on the body.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuMounting {
    /// Gyro axis (0 = x, 1 = y, 2 = z) about which the body pitches.
    pub gyro_axis: usize,
    /// Accelerometer axis pointing forward (+x of the rig) when upright.
    pub forward_axis: usize,
    /// Accelerometer axis pointing up when upright.
    pub up_axis: usize,
    /// +1 or −1: the sign that makes the IMU's pitch the rig's φ.
    pub sign: f64,
    /// The IMU's pitch reading when the body is exactly upright, rad.
    pub pitch_offset_rad: f64,
}

impl Default for ImuMounting {
    fn default() -> Self {
        Self {
            gyro_axis: 1,
            forward_axis: 0,
            up_axis: 2,
            sign: 1.0,
            pitch_offset_rad: 0.0,
        }
    }
}

/// Wheels, gears and encoders.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WheelGeometry {
    /// r, m.
    pub wheel_radius_m: f64,
    /// Motor revolutions per wheel revolution.
    pub gear_ratio: f64,
    /// Encoder counts per motor revolution.
    pub counts_per_rev: u32,
    /// +1 or −1 per wheel (left, right): the sign that makes positive counts and positive motor
    /// torque drive the rig forward.
    pub direction: [f64; 2],
}

impl WheelGeometry {
    /// Wheel radians (relative to the body) per encoder count, signed, per wheel.
    pub fn rad_per_count(&self, wheel: usize) -> f64 {
        self.direction[wheel] * std::f64::consts::TAU / (f64::from(self.counts_per_rev) * self.gear_ratio)
    }
}

/// Everything the estimator needs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EstimatorConfig {
    /// The IMU's mounting.
    pub imu: ImuMounting,
    /// The wheels.
    pub wheels: WheelGeometry,
    /// T of the complementary filter, s.
    pub filter_time_constant_s: f64,
    /// Use the device's fused pitch when it sends one.
    pub use_fused_pitch: bool,
}

/// The estimator's running state.
#[derive(Clone, Debug)]
pub struct Estimator {
    config: EstimatorConfig,
    pitch: Option<f64>,
    pitch_rate: f64,
    imu_us: Option<u64>,
    /// The wheels' angles relative to the body, rad.
    encoder_angle: [f64; 2],
    wheel_us: Option<u64>,
    encoder_rate: [f64; 2],
    origin_m: Option<f64>,
    rejected: u64,
}

impl Estimator {
    /// An estimator that has seen nothing.
    pub fn new(config: EstimatorConfig) -> Self {
        Self {
            config,
            pitch: None,
            pitch_rate: 0.0,
            imu_us: None,
            encoder_angle: [0.0; 2],
            wheel_us: None,
            encoder_rate: [0.0; 2],
            origin_m: None,
            rejected: 0,
        }
    }

    /// Samples rejected for non-finite values.
    pub fn rejected(&self) -> u64 {
        self.rejected
    }

    /// Takes an IMU sample stamped `t_us` (device clock, unwrapped); false if rejected.
    pub fn imu(&mut self, t_us: u64, s: &ImuSample) -> bool {
        let m = &self.config.imu;
        let (Some(&rate), Some(&fwd), Some(&up)) = (
            s.gyro_rad_s.get(m.gyro_axis),
            s.accel_m_s2.get(m.forward_axis),
            s.accel_m_s2.get(m.up_axis),
        ) else {
            self.rejected += 1;
            return false;
        };
        let rate = m.sign * f64::from(rate);
        let fused = f64::from(s.fused_pitch_rad);
        let use_fused = self.config.use_fused_pitch && fused.is_finite();
        let accel_pitch = m.sign * f64::from(fwd).atan2(f64::from(up)) - m.pitch_offset_rad;
        if !rate.is_finite() || (!use_fused && !accel_pitch.is_finite()) {
            self.rejected += 1;
            return false;
        }
        let dt = match self.imu_us {
            Some(last) if t_us > last => (t_us - last) as f64 * 1e-6,
            Some(_) => {
                self.rejected += 1; // not newer: out of order or repeated
                return false;
            }
            None => 0.0,
        };
        self.pitch = Some(if use_fused {
            m.sign * fused - m.pitch_offset_rad
        } else {
            match self.pitch {
                None => accel_pitch,
                Some(p) => {
                    let tc = self.config.filter_time_constant_s;
                    let alpha = tc / (tc + dt);
                    // Trapezoidal gyro integration over the interval.
                    alpha * (p + 0.5 * (rate + self.pitch_rate) * dt) + (1.0 - alpha) * accel_pitch
                }
            }
        });
        self.pitch_rate = rate;
        self.imu_us = Some(t_us);
        true
    }

    /// Takes the wheels' angles relative to the body, rad (signed: forward positive), and their
    /// rates if the device measured them, stamped `t_us` on the wheels' clock; false if rejected.
    pub fn wheel_angles(&mut self, t_us: u64, angle_rad: [f64; 2], rate_rad_s: [Option<f64>; 2]) -> bool {
        if angle_rad
            .iter()
            .chain(rate_rad_s.iter().flatten())
            .any(|v| !v.is_finite())
        {
            self.rejected += 1;
            return false;
        }
        let dt = match self.wheel_us {
            Some(last) if t_us > last => (t_us - last) as f64 * 1e-6,
            Some(_) => {
                self.rejected += 1;
                return false;
            }
            None => 0.0,
        };
        for w in 0..2 {
            self.encoder_rate[w] = match rate_rad_s[w] {
                Some(rate) => rate,
                None if dt > 0.0 => (angle_rad[w] - self.encoder_angle[w]) / dt,
                None => 0.0,
            };
        }
        self.encoder_angle = angle_rad;
        self.wheel_us = Some(t_us);
        true
    }

    /// The device times of the newest IMU and wheel samples.
    pub fn sample_times_us(&self) -> (Option<u64>, Option<u64>) {
        (self.imu_us, self.wheel_us)
    }

    /// r × the mean wheel angle (encoder angle + φ), m, without the origin.
    fn raw_position_m(&self, phi: f64) -> f64 {
        let angles = self.encoder_angle.iter().map(|a| a + phi);
        self.config.wheels.wheel_radius_m * angles.sum::<f64>() / 2.0
    }

    /// Makes the current position x = 0.
    pub fn set_origin(&mut self) {
        if let Some(phi) = self.pitch {
            self.origin_m = Some(self.raw_position_m(phi));
        }
    }

    /// X = [φ, φ̇, x, ẋ] once both an IMU and a wheel sample have arrived.
    pub fn state(&self) -> Option<StateVector> {
        let phi = self.pitch?;
        self.wheel_us?;
        let g = &self.config.wheels;
        let raw = self.raw_position_m(phi);
        let x = raw - self.origin_m.unwrap_or(raw);
        let x_dot = g.wheel_radius_m * ((self.encoder_rate[0] + self.encoder_rate[1]) / 2.0 + self.pitch_rate);
        Some([phi, self.pitch_rate, x, x_dot])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> EstimatorConfig {
        EstimatorConfig {
            imu: ImuMounting::default(),
            wheels: WheelGeometry {
                wheel_radius_m: 0.25,
                gear_ratio: 10.0,
                counts_per_rev: 4000,
                direction: [1.0, -1.0],
            },
            filter_time_constant_s: 0.5,
            use_fused_pitch: true,
        }
    }

    fn imu(t_us: u32, phi: f64, rate: f64) -> ImuSample {
        ImuSample {
            t_us,
            gyro_rad_s: [0.0, rate as f32, 0.0],
            accel_m_s2: [(9.81 * phi.sin()) as f32, 0.0, (9.81 * phi.cos()) as f32],
            fused_pitch_rad: f32::NAN,
        }
    }

    #[test]
    fn pitch_follows_a_sinusoid_through_the_filter() {
        // φ(t) = A sin(2π f t): gyro and accelerometer both exact; the filter must track it with an
        // error of integration order only (trapezoid, Δt = 1 ms: ~(2πf Δt)²/12 relative).
        let mut e = Estimator::new(config());
        let (a, f) = (0.1, 2.0);
        let w = std::f64::consts::TAU * f;
        let mut worst: f64 = 0.0;
        for k in 0..3000u32 {
            let t = f64::from(k) * 1e-3;
            assert!(e.imu(
                u64::from(k) * 1000,
                &imu(k * 1000, a * (w * t).sin(), a * w * (w * t).cos())
            ));
            e.wheel_angles(u64::from(k) * 1000, [0.0; 2], [Some(0.0); 2]);
            let s = e.state().unwrap();
            worst = worst.max((s[0] - a * (w * t).sin()).abs());
        }
        assert!(worst < 2e-5, "{worst}");
    }

    #[test]
    fn gyro_bias_is_bounded_by_the_accelerometer() {
        // A constant φ = 0.05 rad with a gyro bias b: steady-state error b·T (the filter's DC gain).
        let mut e = Estimator::new(config());
        let bias = 0.01;
        for k in 0..20_000u32 {
            e.imu(u64::from(k) * 1000, &imu(k * 1000, 0.05, bias));
        }
        e.wheel_angles(0, [0.0; 2], [Some(0.0); 2]);
        let phi = e.state().unwrap()[0];
        assert!((phi - (0.05 + bias * 0.5)).abs() < 2e-4, "{phi}");
    }

    #[test]
    fn position_is_encoder_angle_plus_pitch() {
        // Body tilted 0.1 rad; wheels rolled one wheel turn forward relative to the ground, so the
        // encoders (relative to the body) read one turn − 0.1 rad.
        let mut e = Estimator::new(config());
        let fused = |t_us: u32, phi: f32| ImuSample {
            fused_pitch_rad: phi,
            ..imu(t_us, 0.0, 0.0)
        };
        e.imu(0, &fused(0, 0.0));
        e.wheel_angles(0, [3.0, 3.0], [None, None]);
        e.set_origin();
        e.imu(1000, &fused(1000, 0.1));
        let turn = std::f64::consts::TAU;
        e.wheel_angles(1000, [3.0 + turn - 0.1, 3.0 + turn - 0.1], [None, None]);
        let s = e.state().unwrap();
        assert!((s[2] - 0.25 * turn).abs() < 1e-6, "{}", s[2]);
        // ẋ from the differentiated angles over 1 ms (+ r φ̇ = 0 here: the gyro read 0).
        let expected_v = 0.25 * (turn - 0.1) / 1e-3;
        assert!((s[3] - expected_v).abs() < 1e-6 * expected_v, "{}", s[3]);
        // A device-measured rate wins over differentiation.
        e.wheel_angles(2000, [3.0, 3.0], [Some(1.0), Some(3.0)]);
        assert!((e.state().unwrap()[3] - 0.25 * 2.0).abs() < 1e-12);
    }

    #[test]
    fn non_finite_or_stale_samples_are_rejected() {
        let mut e = Estimator::new(config());
        let mut bad = imu(0, 0.0, 0.0);
        bad.gyro_rad_s[1] = f32::NAN;
        assert!(!e.imu(0, &bad));
        assert!(e.imu(10, &imu(10, 0.0, 0.0)));
        assert!(!e.imu(10, &imu(10, 0.0, 0.0)));
        assert_eq!(e.rejected(), 2);
        assert_eq!(e.state(), None); // no wheel sample yet
    }

    #[test]
    fn mounting_sign_offset_and_axes() {
        // Gyro pitch on z, forward on y, up on x, mounted reversed, reading 0.02 rad when upright.
        let mut e = Estimator::new(EstimatorConfig {
            imu: ImuMounting {
                gyro_axis: 2,
                forward_axis: 1,
                up_axis: 0,
                sign: -1.0,
                pitch_offset_rad: 0.02,
            },
            ..config()
        });
        // True φ = 0.1: the IMU reads θ = sign·(φ + offset)... i.e. φ = sign·θ − offset.
        let theta: f64 = -(0.1 + 0.02);
        let s = ImuSample {
            t_us: 0,
            gyro_rad_s: [0.0, 0.0, -0.3],
            accel_m_s2: [(9.81 * theta.cos()) as f32, (9.81 * theta.sin()) as f32, 0.0],
            fused_pitch_rad: f32::NAN,
        };
        assert!(e.imu(0, &s));
        e.wheel_angles(0, [0.0; 2], [Some(0.0); 2]);
        let x = e.state().unwrap();
        assert!((x[0] - 0.1).abs() < 1e-6, "{}", x[0]);
        assert!((x[1] - 0.3).abs() < 1e-6);
    }
}
