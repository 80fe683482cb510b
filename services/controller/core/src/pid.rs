//! The cascaded PID baseline (`controller.law = "pid"`): a position loop sets the lean angle a
//! pitch loop holds.
//!
//! Sign conventions are those of eq. (4) (`linearization.rs`): X = [φ, φ̇, x, ẋ] and, for the
//! paper's parameters, B = [0, −23/108, 0, 11/27]: a positive torque drives the wheels forward
//! under the body (ẍ > 0, φ̈ < 0), and a forward lean φ > 0 held steady accelerates forward.
//!
//! - Outer (position) loop: φ_ref = k_p,x e_x + k_i,x ∫e_x − k_d,x ẋ_f with e_x = x̄ − x,
//!   clamped to ±`max_pitch_rad`.
//! - Inner (pitch) loop: u = k_p,φ e_φ + k_i,φ ∫e_φ + k_d,φ φ̇_f with e_φ = φ − φ_ref, clamped
//!   to ± the torque limit: leaning ahead of φ_ref, the wheels are driven under the body.
//!
//! Both derivatives are on the measurement (a moving φ_ref or x̄ gives no derivative kick):
//! the backward difference of the measured φ and x through a first-order filter, the discrete
//! form of s / (1 + T_f s). Both integrals stop (conditional integration) while their loop's
//! output is clamped and the error would drive it further into the limit: no wind-up.
//! docs/pid-tuning.md derives the default gains.

/// Gains and limits of the cascaded PID (`[controller.pid]`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PidGains {
    /// Inner loop, proportional: N·m per rad of φ − φ_ref.
    pub pitch_kp: f64,
    /// Inner loop, integral: N·m per rad·s.
    pub pitch_ki: f64,
    /// Inner loop, derivative on the measured φ: N·m per rad/s.
    pub pitch_kd: f64,
    /// Outer loop, proportional: rad of lean per m of x̄ − x.
    pub position_kp: f64,
    /// Outer loop, integral: rad per m·s.
    pub position_ki: f64,
    /// Outer loop, derivative on the measured x: rad per m/s.
    pub position_kd: f64,
    /// Time constant T_f of the first-order filter of both derivatives, s (0: plain difference).
    pub derivative_filter_s: f64,
    /// Limit of the lean angle the outer loop asks for, rad.
    pub max_pitch_rad: f64,
}

impl PidGains {
    /// The default gains: the PD parts by the pole placement of docs/pid-tuning.md (inner pair
    /// ω = 6 rad/s, ζ = 0.7; outer pair ω = 0.5 rad/s, ζ = 0.9 on the linear model of eq. 4),
    /// the lean limit and the integral gains by `twip-rig sweep` runs of the shipped scenario.
    pub fn baseline() -> Self {
        Self {
            pitch_kp: 241.7,
            pitch_ki: 100.0,
            pitch_kd: 88.2,
            position_kp: 0.0251,
            position_ki: 0.0,
            position_kd: 0.0964,
            derivative_filter_s: 0.002,
            max_pitch_rad: 0.1,
        }
    }
}

/// The backward difference of a sampled signal through a first-order filter:
/// d_k = (T_f d_(k−1) + y_k − y_(k−1)) / (T_f + h), the backward-Euler form of s / (1 + T_f s).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DerivativeFilter {
    time_constant_s: f64,
    last: Option<f64>,
    value: f64,
}

impl DerivativeFilter {
    /// A filter of time constant `time_constant_s` (0: the plain backward difference).
    pub fn new(time_constant_s: f64) -> Self {
        Self {
            time_constant_s,
            last: None,
            value: 0.0,
        }
    }

    /// The filtered derivative after sample `y`, `h_s` after the previous one. The first
    /// sample, and one with no time elapsed, leave it unchanged (zero at the start).
    pub fn update(&mut self, y: f64, h_s: f64) -> f64 {
        if let Some(last) = self.last
            && h_s > 0.0
        {
            self.value = (self.time_constant_s * self.value + (y - last)) / (self.time_constant_s + h_s);
        }
        self.last = Some(y);
        self.value
    }

    /// The current filtered derivative.
    pub fn value(&self) -> f64 {
        self.value
    }
}

/// What one PID step computed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PidOutput {
    /// The torque, within ± the torque limit, N·m.
    pub torque_nm: f64,
    /// The lean angle the outer loop asked for, within ±`max_pitch_rad`.
    pub pitch_ref_rad: f64,
    /// True when the lean limit clamped φ_ref.
    pub pitch_limited: bool,
    /// True when the torque limit clamped u.
    pub torque_limited: bool,
}

/// The cascaded PID's state: two integrals and two derivative filters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CascadedPid {
    gains: PidGains,
    torque_limit_nm: f64,
    /// ∫(x̄ − x) dt, m·s.
    position_integral: f64,
    /// ∫(φ − φ_ref) dt, rad·s.
    pitch_integral: f64,
    speed: DerivativeFilter,
    pitch_rate: DerivativeFilter,
    last_t_s: Option<f64>,
}

impl CascadedPid {
    /// A PID with `gains`, its torque clamped to ±`torque_limit_nm`, at rest.
    pub fn new(gains: PidGains, torque_limit_nm: f64) -> Self {
        Self {
            gains,
            torque_limit_nm,
            position_integral: 0.0,
            pitch_integral: 0.0,
            speed: DerivativeFilter::new(gains.derivative_filter_s),
            pitch_rate: DerivativeFilter::new(gains.derivative_filter_s),
            last_t_s: None,
        }
    }

    /// One step on the measured φ and x, sampled at `t_s`, towards the target position
    /// `x_target_m`. Never allocates.
    pub fn step(&mut self, phi_rad: f64, x_m: f64, x_target_m: f64, t_s: f64) -> PidOutput {
        let h = self.last_t_s.map_or(0.0, |last| (t_s - last).max(0.0));
        self.last_t_s = Some(t_s);
        let g = self.gains;
        let speed = self.speed.update(x_m, h);
        let pitch_rate = self.pitch_rate.update(phi_rad, h);

        let e_x = x_target_m - x_m;
        let (pitch_ref_rad, pitch_limited) = clamped_pi(
            g.position_kp * e_x - g.position_kd * speed,
            g.position_ki,
            &mut self.position_integral,
            e_x * h,
            g.max_pitch_rad,
        );
        let e_phi = phi_rad - pitch_ref_rad;
        let (torque_nm, torque_limited) = clamped_pi(
            g.pitch_kp * e_phi + g.pitch_kd * pitch_rate,
            g.pitch_ki,
            &mut self.pitch_integral,
            e_phi * h,
            self.torque_limit_nm,
        );
        PidOutput {
            torque_nm,
            pitch_ref_rad,
            pitch_limited,
            torque_limited,
        }
    }

    /// ∫(x̄ − x) dt so far, m·s.
    pub fn position_integral(&self) -> f64 {
        self.position_integral
    }

    /// ∫(φ − φ_ref) dt so far, rad·s.
    pub fn pitch_integral(&self) -> f64 {
        self.pitch_integral
    }

    /// New gains from the next step on (a live change), keeping the integrals and the filters'
    /// state, so the command does not jump by more than the gains' change makes it.
    pub fn set_gains(&mut self, gains: PidGains) {
        self.gains = gains;
        self.speed.time_constant_s = gains.derivative_filter_s;
        self.pitch_rate.time_constant_s = gains.derivative_filter_s;
    }

    /// The gains.
    pub fn gains(&self) -> &PidGains {
        &self.gains
    }
}

/// `rest + ki · (integral + increment)` clamped to ±`limit`, with the increment kept only when
/// it does not drive a clamped output further into its limit (conditional integration).
/// Returns the output and whether it was clamped.
fn clamped_pi(rest: f64, ki: f64, integral: &mut f64, increment: f64, limit: f64) -> (f64, bool) {
    let candidate = *integral + increment;
    let raw = rest + ki * candidate;
    let winds_up = raw.abs() > limit && (ki * increment) * raw > 0.0;
    if !winds_up {
        *integral = candidate;
    }
    let raw = rest + ki * *integral;
    let out = raw.clamp(-limit, limit);
    (out, out != raw)
}

#[cfg(test)]
mod tests {
    use super::*;

    const H: f64 = 1e-3;

    #[test]
    fn derivative_filter_step_response_is_the_first_order_impulse() {
        // A unit step of y at t = 0: the derivative of a step through 1/(1 + T_f s) is
        // e^(−t/T_f)/T_f; backward Euler gives (1/(T_f + h)) (T_f/(T_f + h))^k, whose sum × h is 1.
        let tf = 0.01;
        let mut f = DerivativeFilter::new(tf);
        assert_eq!(f.update(0.0, 0.0), 0.0);
        let response: Vec<f64> = (0..2000).map(|_| f.update(1.0, H)).collect();
        assert!((response[0] - 1.0 / (tf + H)).abs() < 1e-9);
        let area: f64 = response.iter().sum::<f64>() * H;
        assert!((area - 1.0).abs() < 1e-6, "area {area}");
        for (k, d) in response.iter().enumerate().skip(1).step_by(97) {
            let t = k as f64 * H;
            let continuous = (-t / tf).exp() / tf;
            // Backward Euler's error for h/T_f = 0.1: within 10 % of the peak.
            assert!((d - continuous).abs() < 0.1 / tf, "t = {t}: {d} vs {continuous}");
        }
        // Half-life near T_f ln 2.
        let half = response.iter().position(|&d| d < 0.5 * response[0]).unwrap_or(0);
        assert!(
            ((half as f64 * H) - tf * 2f64.ln()).abs() < 2.0 * H,
            "half-life index {half}"
        );
        // No filter: the plain backward difference, a ramp's slope exactly.
        let mut plain = DerivativeFilter::new(0.0);
        plain.update(0.0, 0.0);
        assert!((plain.update(0.003, H) - 3.0).abs() < 1e-12);
    }

    #[test]
    fn derivative_on_measurement_ignores_the_target() {
        // A jump of the target moves u by k_p terms only: no derivative kick.
        let gains = PidGains {
            pitch_ki: 0.0,
            position_ki: 0.0,
            ..PidGains::baseline()
        };
        let mut pid = CascadedPid::new(gains, 1e9);
        pid.step(0.0, 0.0, 0.0, 0.0);
        let out = pid.step(0.0, 0.0, 1.0, H);
        assert!((out.pitch_ref_rad - gains.position_kp).abs() < 1e-15);
        assert!((out.torque_nm + gains.pitch_kp * gains.position_kp).abs() < 1e-12);
    }

    #[test]
    fn the_lean_angle_and_the_torque_stay_within_their_limits() {
        let mut pid = CascadedPid::new(PidGains::baseline(), 5.0);
        let mut saw = (false, false);
        for k in 0..500 {
            // 100 m behind the target, leaning back: both loops want far more than allowed.
            let out = pid.step(-0.3, 0.0, 100.0, k as f64 * H);
            assert!(out.pitch_ref_rad.abs() <= PidGains::baseline().max_pitch_rad);
            assert!(out.torque_nm.abs() <= 5.0);
            saw.0 |= out.pitch_limited;
            saw.1 |= out.torque_limited;
        }
        assert_eq!(saw, (true, true));
        let out = pid.step(-0.3, 0.0, 100.0, 0.5);
        assert_eq!(out.pitch_ref_rad, PidGains::baseline().max_pitch_rad);
        assert_eq!(out.torque_nm, -5.0);
    }

    #[test]
    fn anti_windup_holds_the_integrals_while_saturated() {
        let gains = PidGains {
            pitch_ki: 50.0,
            position_ki: 0.01,
            // No derivative kick when x jumps below.
            position_kd: 0.0,
            ..PidGains::baseline()
        };
        let mut pid = CascadedPid::new(gains, 2.0);
        // A constant error that saturates both loops: the integrals move only on the first
        // step, where the outputs are not clamped yet, then hold.
        pid.step(0.2, 0.0, 500.0, 0.0);
        pid.step(0.2, 0.0, 500.0, H);
        let held = (pid.position_integral(), pid.pitch_integral());
        for k in 2..1000 {
            let out = pid.step(0.2, 0.0, 500.0, k as f64 * H);
            assert!(out.torque_limited && out.pitch_limited);
        }
        assert_eq!((pid.position_integral(), pid.pitch_integral()), held);
        // Without the limits the same error integrates: 1 s of e_x = 500 m.
        let mut free = CascadedPid::new(
            PidGains {
                max_pitch_rad: 1e9,
                ..gains
            },
            1e12,
        );
        for k in 0..=1000 {
            free.step(0.2, 0.0, 500.0, k as f64 * H);
        }
        assert!((free.position_integral() - 500.0).abs() < 1e-9);
        // A small error of the other sign leaves the limit: it integrates again at once.
        let out = pid.step(0.2, 500.5, 500.0, 1.0);
        assert!(!out.pitch_limited);
        assert!(pid.position_integral() < held.0, "{out:?}");
    }
}
