//! The plant's RK4 step of eq. (2) (or eq. 4) plus ω(t), specialized for speed, and the plain
//! step it is checked against.
//!
//! [`step`] is the textbook RK4 step with the stage inputs prepared once per step: sin φ and cos φ
//! of the later stages by angle addition from the step's start ([`Dynamics::trig_near`]), the
//! start's own from a nearby anchor's library sin_cos, the mass matrix inverted by one reciprocal
//! per stage instead of two divisions, and the mode's branches resolved at compile time. Each of
//! these changes a result by a few units in the last place at most, never accumulating (every
//! trig value is one series step from a library value), so a run agrees with [`plain_step`] to
//! rounding (tested to 1e-12 relative over the paper's 25 s scenario).
//!
//! [`step_nonlinear`] is the same step for eq. (2) as the plant runs it (the linear eq. 4 keeps
//! [`step`]): the (φ, x) rows of each stage in two lanes, and the later stages' sin φ and cos φ
//! nudged from values known early, so that fewer operations wait on each other; see its doc.

use crate::disturbance::Disturbance;
use crate::dynamics::{Dynamics, PlantMode};
use twip_shared_types::StateVector;

/// Two f64 lanes operated on together: written so the compiler can keep them in one SSE2
/// register (packed arithmetic is x86-64's baseline, so nothing depends on the CPU); each lane's
/// result is the IEEE operation's either way (Rust never contracts to FMA).
#[derive(Clone, Copy, Debug)]
struct F2([f64; 2]);

impl F2 {
    #[inline(always)]
    fn new(lo: f64, hi: f64) -> Self {
        Self([lo, hi])
    }
    #[inline(always)]
    fn splat(v: f64) -> Self {
        Self([v, v])
    }
    #[inline(always)]
    fn lo(self) -> f64 {
        self.0[0]
    }
    #[inline(always)]
    fn hi(self) -> f64 {
        self.0[1]
    }
    #[inline(always)]
    fn swap(self) -> Self {
        Self([self.0[1], self.0[0]])
    }
    #[inline(always)]
    fn add(self, o: Self) -> Self {
        Self([self.0[0] + o.0[0], self.0[1] + o.0[1]])
    }
    #[inline(always)]
    fn sub(self, o: Self) -> Self {
        Self([self.0[0] - o.0[0], self.0[1] - o.0[1]])
    }
    #[inline(always)]
    fn mul(self, o: Self) -> Self {
        Self([self.0[0] * o.0[0], self.0[1] * o.0[1]])
    }
}

/// What is constant over one step: the total torque, the push and ω(t)'s coefficients at the
/// step's start, middle and end ([`Disturbance::coefficients`]).
#[derive(Clone, Copy, Debug)]
pub(crate) struct StepInputs {
    pub torque_nm: f64,
    pub body_torque_nm: f64,
    pub start: [f64; 6],
    pub middle: [f64; 6],
    pub end: [f64; 6],
}

/// One RK4 step of length `h` s from `x`, whose (sin φ, cos φ) is `trig`.
#[inline]
pub(crate) fn step(dynamics: &Dynamics, x: &StateVector, h: f64, trig: (f64, f64), inputs: &StepInputs) -> StateVector {
    match dynamics.mode() {
        PlantMode::Nonlinear => step_in::<true>(dynamics, x, h, trig, inputs),
        PlantMode::Linear => step_in::<false>(dynamics, x, h, (x[0], 1.0), inputs),
    }
}

#[inline(always)]
fn step_in<const NONLINEAR: bool>(
    d: &Dynamics,
    x: &StateVector,
    h: f64,
    trig: (f64, f64),
    inputs: &StepInputs,
) -> StateVector {
    let StepInputs {
        torque_nm: torque,
        body_torque_nm: body,
        ..
    } = *inputs;
    let k = d.constants();
    let rhs_x_torque = torque * k.inv_radius;
    // Ẋ of eq. (2) (or 4) plus ω(t), as Dynamics::derivative_with_trig + state_rate_with_coefficients.
    let f = |y: &StateVector, (sin_phi, cos_phi): (f64, f64), c: &[f64; 6]| {
        let [phi, phi_dot, _, x_dot] = *y;
        let coupling = k.m12 * cos_phi;
        let rhs_phi = k.gravity_torque_nm * sin_phi - torque + body;
        let rhs_x = if NONLINEAR {
            rhs_x_torque + k.m12 * phi_dot * phi_dot * sin_phi
        } else {
            rhs_x_torque
        };
        let inv_det = 1.0 / (k.m11_m22 - coupling * coupling);
        let (p2, d2, pd) = (phi * phi, phi_dot * phi_dot, phi * phi_dot);
        let phi_ddot = (k.m22 * rhs_phi - coupling * rhs_x) * inv_det + (c[0] * p2 + c[1] * d2 + c[2] * pd);
        let x_ddot = (k.m11 * rhs_x - coupling * rhs_phi) * inv_det + (c[3] * p2 + c[4] * d2 + c[5] * pd);
        [phi_dot, phi_ddot, x_dot, x_ddot]
    };
    let near = |y: &StateVector| {
        if NONLINEAR {
            d.trig_near(y[0], x[0], trig)
        } else {
            (y[0], 1.0)
        }
    };
    let half = 0.5 * h;
    let k1 = f(x, trig, &inputs.start);
    let x2 = axpy(x, half, &k1);
    let k2 = f(&x2, near(&x2), &inputs.middle);
    let x3 = axpy(x, half, &k2);
    let k3 = f(&x3, near(&x3), &inputs.middle);
    let x4 = axpy(x, h, &k3);
    let k4 = f(&x4, near(&x4), &inputs.end);
    let sixth = h / 6.0;
    std::array::from_fn(|i| x[i] + sixth * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i]))
}

/// ω(t)'s factors by lane: ([f₁, 2.3 f₁], [f₂, 1.3 f₂], [f₃, 1.7 f₃]), so that ω₂ and ω₄ of one
/// stage are sin(2πΩt) · (F₁ φ² + F₂ φ̇² + F₃ φ φ̇) in one pass ([`Disturbance::state_rate`]).
#[derive(Clone, Copy, Debug)]
pub(crate) struct WaveFactors([F2; 3]);

impl WaveFactors {
    pub(crate) fn of(disturbance: &Disturbance) -> Self {
        let [f1, f2, f3] = disturbance.f;
        Self([F2::new(f1, 2.3 * f1), F2::new(f2, 1.3 * f2), F2::new(f3, 1.7 * f3)])
    }
}

/// What [`step_nonlinear`] holds over one step: the total torque, the push, and sin(2πΩt) at
/// the step's start, middle and end.
#[derive(Clone, Copy, Debug)]
pub(crate) struct WaveStepInputs {
    pub torque_nm: f64,
    pub body_torque_nm: f64,
    pub waves: [f64; 3],
}

/// Largest angle change [`step_nonlinear`] bridges by a second-order step (the dropped e³/6 is
/// below 2e-22), rad: its nudged angles are h²/4 · φ̈ to h²/2 · φ̈ from their references.
const NUDGE_ANGLE_RAD: f64 = 1e-7;

/// (sin, cos) of a + e from those of a, for |e| ≤ [`NUDGE_ANGLE_RAD`]: to second order in e,
/// exact to rounding there.
#[inline(always)]
fn nudged((s, c): (f64, f64), e: f64) -> (f64, f64) {
    let half_e = 0.5 * e;
    (s + e * (c - half_e * s), c - e * (s + half_e * c))
}

/// An angle and its (sin, cos).
pub(crate) type AngleTrig = (f64, (f64, f64));

/// One RK4 step of eq. (2) plus ω(t), as [`step`] computes it, arranged for fewer operations
/// and a shorter chain of dependent ones from stage to stage.
///
/// The two rows (φ, x) of each stage share the two lanes of [`F2`], and ω(t) is sin(2πΩt)
/// times its factors. sin φ and cos φ: the start's is `trig`; the second stage's by the series
/// from it ([`Dynamics::trig_near`]); the third's from the second's, the fourth's and the next
/// step's start from `linear` (the angle φ + h φ̇ and its trig, known before any stage ends),
/// each by a second-order step ([`nudged`]) in their tiny difference (h²/4 · φ̈ to h²/2 · φ̈).
/// Returns the new state and, when it was near enough to nudge, the new angle's trig. Each of
/// these changes a result by a few units in the last place, and every trig value is a bounded
/// number of such steps from a library value, so nothing accumulates; tested against
/// [`plain_step`] like [`step`].
#[inline(always)]
pub(crate) fn step_nonlinear(
    d: &Dynamics,
    factors: &WaveFactors,
    x: &StateVector,
    h: f64,
    trig: (f64, f64),
    linear: AngleTrig,
    inputs: &WaveStepInputs,
) -> (StateVector, Option<AngleTrig>) {
    let k = d.constants();
    let WaveFactors([f1, f2, f3]) = *factors;
    let rows = F2::new(k.m22, k.m11);
    let offset = F2::new(
        inputs.body_torque_nm - inputs.torque_nm,
        inputs.torque_nm * k.inv_radius,
    );
    // [φ̈, ẍ] at positions p = [φ, x] and rates v = [φ̇, ẋ].
    let acceleration = |p: F2, v: F2, (sin_phi, cos_phi): (f64, f64), wave: f64| {
        let (phi, phi_dot) = (p.lo(), v.lo());
        let coupling = k.m12 * cos_phi;
        let inv_det = 1.0 / (k.m11_m22 - coupling * coupling);
        let rhs = F2::new(k.gravity_torque_nm * sin_phi, k.m12 * sin_phi * phi_dot * phi_dot).add(offset);
        let solved = rows
            .mul(rhs)
            .sub(F2::splat(coupling).mul(rhs.swap()))
            .mul(F2::splat(inv_det));
        let omega = f1
            .mul(F2::splat(phi * phi))
            .add(f2.mul(F2::splat(phi_dot * phi_dot)))
            .add(f3.mul(F2::splat(phi * phi_dot)));
        solved.add(omega.mul(F2::splat(wave)))
    };
    let (phi_linear, trig_linear) = linear;
    let nudge_or_series = |phi: f64, from: AngleTrig| {
        let e = phi - from.0;
        if e.abs() <= NUDGE_ANGLE_RAD {
            nudged(from.1, e)
        } else {
            d.trig_near(phi, x[0], trig)
        }
    };
    let [w_start, w_middle, w_end] = inputs.waves;
    let (p, v) = (F2::new(x[0], x[2]), F2::new(x[1], x[3]));
    let (half, whole) = (F2::splat(0.5 * h), F2::splat(h));
    let a1 = acceleration(p, v, trig, w_start);
    let (p2, v2) = (p.add(half.mul(v)), v.add(half.mul(a1)));
    let trig2 = d.trig_near(p2.lo(), x[0], trig);
    let a2 = acceleration(p2, v2, trig2, w_middle);
    let (p3, v3) = (p.add(half.mul(v2)), v.add(half.mul(a2)));
    let a3 = acceleration(p3, v3, nudge_or_series(p3.lo(), (p2.lo(), trig2)), w_middle);
    let (p4, v4) = (p.add(whole.mul(v3)), v.add(whole.mul(a3)));
    let a4 = acceleration(p4, v4, nudge_or_series(p4.lo(), linear), w_end);
    let (two, sixth) = (F2::splat(2.0), F2::splat(h / 6.0));
    let p_new = p.add(sixth.mul(v.add(two.mul(v2.add(v3))).add(v4)));
    let v_new = v.add(sixth.mul(a1.add(two.mul(a2.add(a3))).add(a4)));
    let e = p_new.lo() - phi_linear;
    let next = (e.abs() <= NUDGE_ANGLE_RAD).then(|| (p_new.lo(), nudged(trig_linear, e)));
    ([p_new.lo(), v_new.lo(), p_new.hi(), v_new.hi()], next)
}

#[inline(always)]
fn axpy(x: &StateVector, h: f64, k: &StateVector) -> StateVector {
    std::array::from_fn(|i| x[i] + h * k[i])
}

/// The plain RK4 step: [`Dynamics::derivative`] (a library sin_cos per stage) plus
/// [`Disturbance::state_rate`] (a library sin per stage) at `t_s`, `t_s + h/2` and `t_s + h`.
/// The straightforward computation [`step`] is tested against.
pub fn plain_step(
    dynamics: &Dynamics,
    disturbance: &Disturbance,
    x: &StateVector,
    t_s: f64,
    h: f64,
    torque_nm: f64,
    body_torque_nm: f64,
) -> StateVector {
    let f = |y: &StateVector, t: f64| {
        let dx = dynamics.derivative(y, torque_nm, body_torque_nm);
        let w = if disturbance.omega_is_zero() {
            [0.0; 4]
        } else {
            disturbance.state_rate(t, y)
        };
        std::array::from_fn(|i| dx[i] + w[i])
    };
    let k1 = f(x, t_s);
    let k2 = f(&axpy(x, 0.5 * h, &k1), t_s + 0.5 * h);
    let k3 = f(&axpy(x, 0.5 * h, &k2), t_s + 0.5 * h);
    let k4 = f(&axpy(x, h, &k3), t_s + h);
    std::array::from_fn(|i| x[i] + h / 6.0 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i]))
}

#[cfg(test)]
mod tests {
    use crate::{Disturbance, Plant, PlantConfig, PlantMode, Push};
    use twip_shared_types::StateVector;

    /// `plant` under u = −k·X every 1 ms, the stamps off the step grid by a varying 0–90 µs (so
    /// steps split), for `steps` steps, advanced by `advance`: the state after each step.
    fn trajectory(config: PlantConfig, steps: u64, advance: fn(&mut Plant)) -> Vec<StateVector> {
        let mut plant = Plant::new(config, 0);
        let gain = [-60.0, -8.0, -0.5, -1.5];
        let mut out = Vec::with_capacity(steps as usize);
        for k in 0..steps {
            if k % 10 == 0 {
                let x = plant.state();
                let u = -(0..4).map(|i| gain[i] * x[i]).sum::<f64>();
                plant.command(plant.time_ns() + (k * 7_919) % 90_000, u);
            }
            advance(&mut plant);
            out.push(plant.state());
        }
        out
    }

    fn assert_close(fast: &[StateVector], plain: &[StateVector], what: &str) {
        for i in 0..4 {
            let scale = plain.iter().map(|x| x[i].abs()).fold(0.0, f64::max);
            assert!(scale > 1e-6, "{what}: component {i} moved");
            for (k, (a, b)) in fast.iter().zip(plain).enumerate() {
                assert!(
                    (a[i] - b[i]).abs() <= 1e-12 * scale,
                    "{what}, step {k}, component {i}: {} vs {}",
                    a[i],
                    b[i]
                );
            }
        }
    }

    #[test]
    fn the_fast_step_agrees_with_the_plain_rk4_to_1e_12() {
        // 5 s from a tilt, with the paper's ω(t), a push and a bias, nonlinear and linear.
        let config = PlantConfig {
            initial_state: [0.05, -0.2, 0.0, 0.1],
            disturbance: Disturbance {
                torque_bias_nm: 0.3,
                push: Some(Push {
                    torque_nm: 2.0,
                    start_ns: 1_000_000_000,
                    duration_ns: 50_000_000,
                }),
                ..Disturbance::paper()
            },
            ..PlantConfig::paper()
        };
        for mode in [PlantMode::Nonlinear, PlantMode::Linear] {
            let config = PlantConfig { mode, ..config };
            let fast = trajectory(config, 50_000, |p| {
                p.advance();
            });
            let plain = trajectory(config, 50_000, |p| {
                p.advance_plain();
            });
            assert!(fast.iter().all(|x| x[0].abs() < 0.5), "{mode:?}: the feedback holds it");
            assert_close(&fast, &plain, &format!("{mode:?}"));
        }
    }
}
