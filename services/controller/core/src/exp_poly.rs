//! Vector signals of the form e^(−αt) (c₀ + c₁t + c₂t²).
//!
//! The paper's target x̄(t) = (a t − t²) e^(−αt) (Sect. 4), its derivatives, σ(t) = A X̄ − dX̄/dt
//! (eq. 6) and, with t_f = ∞, the feed-forward b_z(t) of eq. (16) all have this form, so the
//! design works on their coefficients and evaluates them in closed form at run time.

use nalgebra::{Matrix4, Vector4};
use twip_shared_types::{TimeNs, ns_to_seconds};

/// e^(−rate·t) (c₀ + c₁t + c₂t²) with 4-vector coefficients `coeffs = [c₀, c₁, c₂]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExpPoly {
    /// Decay rate α, 1/s.
    pub rate: f64,
    /// Coefficients of 1, t, t².
    pub coeffs: [Vector4<f64>; 3],
}

impl ExpPoly {
    /// The zero signal with decay rate `rate`.
    pub fn zero(rate: f64) -> Self {
        Self {
            rate,
            coeffs: [Vector4::zeros(); 3],
        }
    }

    /// Value at time `t_s`.
    pub fn eval(&self, t_s: f64) -> Vector4<f64> {
        let [c0, c1, c2] = &self.coeffs;
        (c0 + (c1 + c2 * t_s) * t_s) * (-self.rate * t_s).exp()
    }

    /// Time derivative: e^(−αt) (p′(t) − α p(t)).
    pub fn derivative(&self) -> Self {
        let [c0, c1, c2] = self.coeffs;
        let a = self.rate;
        Self {
            rate: a,
            coeffs: [c1 - c0 * a, c2 * 2.0 - c1 * a, -c2 * a],
        }
    }

    /// The signal advanced by `shift_s`: t ↦ self(t + shift_s).
    pub fn shifted(&self, shift_s: f64) -> Self {
        let [c0, c1, c2] = self.coeffs;
        let h = shift_s;
        let decay = (-self.rate * h).exp();
        Self {
            rate: self.rate,
            coeffs: [
                (c0 + c1 * h + c2 * (h * h)) * decay,
                (c1 + c2 * (2.0 * h)) * decay,
                c2 * decay,
            ],
        }
    }

    /// The signal mapped through a constant matrix: t ↦ m · self(t).
    pub fn mapped(&self, m: &Matrix4<f64>) -> Self {
        Self {
            rate: self.rate,
            coeffs: self.coeffs.map(|c| m * c),
        }
    }

    /// Sum of two signals with the same decay rate.
    ///
    /// Callers only add signals derived from one target, which share its rate.
    pub fn plus(&self, other: &Self) -> Self {
        debug_assert_eq!(self.rate, other.rate);
        let [a0, a1, a2] = self.coeffs;
        let [b0, b1, b2] = other.coeffs;
        Self {
            rate: self.rate,
            coeffs: [a0 + b0, a1 + b1, a2 + b2],
        }
    }

    /// Scalar projection t ↦ row · self(t), as coefficients of 1, t, t² (the decay rate stays).
    pub fn project(&self, row: &Vector4<f64>) -> [f64; 3] {
        self.coeffs.map(|c| row.dot(&c))
    }
}

/// An [`ExpPoly`] sampled on a fixed time grid t = k · step, as an integrator's cost quadrature
/// visits it: one library exp per [`GRID_BLOCK`] grid points instead of one per point.
///
/// e^(−αt) at grid point k = b + j (b the first point of its block) is e^(−α t_b) · e^(−α j step),
/// the second factor from a table: one rounding more than [`ExpPoly::eval`] and none
/// accumulating (within a few ulp of it). Off-grid instants fall back to [`ExpPoly::eval`].
#[derive(Clone, Debug)]
pub struct GridSampler {
    poly: ExpPoly,
    step_ns: TimeNs,
    /// e^(−α j step) for j < [`GRID_BLOCK`].
    decay_steps: [f64; GRID_BLOCK],
    /// The block of the last grid point sampled and its e^(−α t_b).
    block: Option<(u64, f64)>,
    /// The last grid point sampled: (its instant, its index).
    last: Option<(TimeNs, u64)>,
}

/// Grid points per library exp in [`GridSampler`].
pub const GRID_BLOCK: usize = 16;

impl GridSampler {
    /// Samples `poly` at multiples of `step_ns` (> 0).
    pub fn new(poly: ExpPoly, step_ns: TimeNs) -> Self {
        let step_s = ns_to_seconds(step_ns);
        Self {
            poly,
            step_ns: step_ns.max(1),
            decay_steps: std::array::from_fn(|j| (-poly.rate * (j as f64 * step_s)).exp()),
            block: None,
            last: None,
        }
    }

    /// The signal at `t_ns` (seconds `ns_to_seconds(t_ns)`), as [`ExpPoly::eval`] to a few ulp.
    ///
    /// Inlined: the lockstep cost samples it at every plant step.
    #[inline]
    pub fn at(&mut self, t_ns: TimeNs) -> Vector4<f64> {
        let k = match self.last {
            Some((last, k)) if t_ns == last + self.step_ns => k + 1,
            _ if t_ns.is_multiple_of(self.step_ns) => t_ns / self.step_ns,
            _ => return self.poly.eval(ns_to_seconds(t_ns)),
        };
        self.last = Some((t_ns, k));
        let block = k / GRID_BLOCK as u64;
        let block_decay = match self.block {
            Some((b, decay)) if b == block => decay,
            _ => {
                let start_ns = block * GRID_BLOCK as u64 * self.step_ns;
                let decay = (-self.poly.rate * ns_to_seconds(start_ns)).exp();
                self.block = Some((block, decay));
                decay
            }
        };
        let decay = block_decay * self.decay_steps[(k % GRID_BLOCK as u64) as usize];
        let t_s = ns_to_seconds(t_ns);
        let [c0, c1, c2] = &self.poly.coeffs;
        (c0 + (c1 + c2 * t_s) * t_s) * decay
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> ExpPoly {
        ExpPoly {
            rate: 0.5,
            coeffs: [
                Vector4::new(1.0, 0.0, 0.0, 2.0),
                Vector4::new(0.0, 20.0, -1.0, 0.5),
                Vector4::new(-1.0, 0.0, 3.0, 0.0),
            ],
        }
    }

    #[test]
    fn derivative_matches_central_difference() {
        let p = sample();
        let d = p.derivative();
        for &t in &[0.0, 0.7, 3.0, 11.0] {
            let h = 1e-5;
            let numeric = (p.eval(t + h) - p.eval(t - h)) / (2.0 * h);
            assert!((numeric - d.eval(t)).norm() < 1e-7 * (1.0 + d.eval(t).norm()));
        }
    }

    #[test]
    fn shift_is_evaluation_later() {
        let p = sample();
        let s = p.shifted(0.01);
        for &t in &[0.0, 1.3, 9.0] {
            assert!((s.eval(t) - p.eval(t + 0.01)).norm() < 1e-12);
        }
    }

    #[test]
    fn map_and_projection_are_linear() {
        let p = sample();
        let m = Matrix4::from_diagonal_element(2.0);
        let row = Vector4::new(1.0, 1.0, 0.0, 0.0);
        let t = 2.0;
        assert!((p.mapped(&m).eval(t) - p.eval(t) * 2.0).norm() < 1e-12);
        let [q0, q1, q2] = p.project(&row);
        let direct = row.dot(&p.eval(t));
        assert!(((q0 + q1 * t + q2 * t * t) * (-0.5 * t).exp() - direct).abs() < 1e-12);
    }

    #[test]
    fn grid_sampler_is_eval_to_a_few_ulp_on_and_off_the_grid() {
        let p = sample();
        let mut grid = GridSampler::new(p, 100_000);
        // In order, with a skip, backwards and off the grid.
        let instants =
            (0..5_000u64)
                .map(|k| k * 100_000)
                .chain([7_000_000_000, 123_400_000, 123_456_789, 250_000_000_000]);
        for t_ns in instants {
            let (fast, direct) = (grid.at(t_ns), p.eval(ns_to_seconds(t_ns)));
            for i in 0..4 {
                let tolerance = 4.0 * f64::EPSILON * direct[i].abs();
                assert!(
                    (fast[i] - direct[i]).abs() <= tolerance,
                    "t {t_ns} ns, {i}: {} vs {}",
                    fast[i],
                    direct[i]
                );
            }
        }
    }
}
