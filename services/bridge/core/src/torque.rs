//! The controller's total wheel torque u → two motor torques (docs/serial-protocol.md §6).
//!
//! Each wheel takes u/2 (the model's T is the torque of both wheels together), times its
//! direction sign, divided by the gear ratio (a motor torque τ_m gives τ_m × gear at the wheel),
//! clamped to the motor's limit and slew-limited: a command can change a motor's torque by at most
//! `slew_nm_per_s × Δt` since the previous one, so a glitch or a restart never jerks the motors.

use twip_shared_types::TimeNs;

/// Torque mapping parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TorqueMapConfig {
    /// Motor revolutions per wheel revolution.
    pub gear_ratio: f64,
    /// +1 or −1 per wheel (left, right).
    pub direction: [f64; 2],
    /// Symmetric limit per motor, N·m at the motor shaft.
    pub limit_nm: [f64; 2],
    /// Largest change of a motor's torque per second, N·m/s at the motor shaft.
    pub slew_nm_per_s: f64,
}

/// Two motor torques and what limited them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MotorTorques {
    /// Left, right, N·m at the motor shaft.
    pub nm: [f64; 2],
    /// A limit clamped the command.
    pub clamped: bool,
    /// The slew limit held the command back.
    pub slewed: bool,
}

/// The stateful mapping (the slew limit remembers the last output).
#[derive(Clone, Debug)]
pub struct TorqueMap {
    config: TorqueMapConfig,
    last: [f64; 2],
    last_ns: Option<TimeNs>,
}

impl TorqueMap {
    /// A mapping starting from zero torque.
    pub fn new(config: TorqueMapConfig) -> Self {
        Self {
            config,
            last: [0.0; 2],
            last_ns: None,
        }
    }

    /// The motor torques for the total wheel torque `u_nm` at `now_ns`. A non-finite `u_nm` is
    /// taken as zero.
    pub fn map(&mut self, now_ns: TimeNs, u_nm: f64) -> MotorTorques {
        let c = &self.config;
        let u = if u_nm.is_finite() { u_nm } else { 0.0 };
        let dt = self.last_ns.map_or(0.0, |t| now_ns.saturating_sub(t) as f64 * 1e-9);
        let max_step = c.slew_nm_per_s * dt;
        let mut out = MotorTorques {
            nm: [0.0; 2],
            clamped: false,
            slewed: false,
        };
        for w in 0..2 {
            let want = c.direction[w] * 0.5 * u / c.gear_ratio;
            let limited = want.clamp(-c.limit_nm[w], c.limit_nm[w]);
            out.clamped |= limited != want;
            let slewed = limited.clamp(self.last[w] - max_step, self.last[w] + max_step);
            out.slewed |= slewed != limited;
            out.nm[w] = slewed;
        }
        self.last = out.nm;
        self.last_ns = Some(now_ns);
        out
    }

    /// Forgets the last output: the next command slews from zero (after a disarm).
    pub fn reset(&mut self, now_ns: TimeNs) {
        self.last = [0.0; 2];
        self.last_ns = Some(now_ns);
    }

    /// The total wheel torque u that motor torques `nm` produce (the inverse mapping).
    pub fn total_nm(&self, nm: [f64; 2]) -> f64 {
        let c = &self.config;
        (c.direction[0] * nm[0] + c.direction[1] * nm[1]) * c.gear_ratio
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map() -> TorqueMap {
        TorqueMap::new(TorqueMapConfig {
            gear_ratio: 4.0,
            direction: [1.0, -1.0],
            limit_nm: [1.0, 2.0],
            slew_nm_per_s: 1000.0,
        })
    }

    #[test]
    fn splits_signs_divides_and_clamps() {
        let mut m = map();
        m.reset(0);
        // u = 4 N·m: 2 N·m per wheel, 0.5 N·m per motor, right reversed. 1 ms allows 1 N·m.
        let t = m.map(1_000_000, 4.0);
        assert_eq!(t.nm, [0.5, -0.5]);
        assert!(!t.clamped && !t.slewed);
        assert_eq!(m.total_nm(t.nm), 4.0);
        // u = 12: 1.5 per motor; the left limit is 1.0, the right 2.0.
        let t = m.map(2_000_000, 12.0);
        assert_eq!(t.nm, [1.0, -1.5]);
        assert!(t.clamped);
    }

    #[test]
    fn slew_limits_steps_and_nan_means_zero() {
        let mut m = map();
        m.reset(0);
        // 0.1 ms allows 0.1 N·m of change per motor.
        let t = m.map(100_000, 8.0);
        assert!(t.slewed);
        assert!(
            (t.nm[0] - 0.1).abs() < 1e-12 && (t.nm[1] + 0.1).abs() < 1e-12,
            "{:?}",
            t.nm
        );
        let t = m.map(200_000, f64::NAN);
        assert!(t.nm[0].abs() < 1e-12 && t.nm[1].abs() < 1e-12, "{:?}", t.nm);
        // The very first command (no previous instant) cannot move at all.
        let mut fresh = map();
        assert_eq!(fresh.map(5, 8.0).nm, [0.0, 0.0]);
    }
}
