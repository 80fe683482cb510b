//! Levenberg–Marquardt on the shooting residuals, by hand on nalgebra.
//!
//! The unknowns are the free keys θ (a handful) and four corrections per segment (hundreds on
//! a long run). Each correction moves only its own segment's residuals, so the normal matrix is
//! an arrow: a dense block U for θ, 4 × 4 blocks V_j on the diagonal for the segments, and W_j
//! between them. The step is solved through the Schur complement S = U − Σ W_j V_j⁻¹ W_jᵀ (a
//! p × p system), and S⁻¹ σ² is θ's covariance with the corrections marginalized. A general
//! crate would see a dense 4·segments-wide problem; this keeps a 25 s run at a few megabytes.

use crate::shooting::{Jacobian, Local, Shooting};
use nalgebra::{DMatrix, DVector, Matrix4, Vector4};

/// The Schur complement, its right-hand side and the damped blocks' inverses.
type Schur = (DMatrix<f64>, DVector<f64>, Vec<Matrix4<f64>>);

/// The normal equations of one Jacobian, in arrow form.
pub(crate) struct Normal {
    /// Σ Jθᵀ Jθ.
    pub u: DMatrix<f64>,
    /// Σ Jθᵀ r.
    pub eu: DVector<f64>,
    /// Per segment: Jθᵀ J_j.
    pub w: Vec<DMatrix<f64>>,
    /// Per segment: J_jᵀ J_j.
    pub v: Vec<Matrix4<f64>>,
    /// Per segment: J_jᵀ r.
    pub ev: Vec<Vector4<f64>>,
}

impl Normal {
    /// Accumulates the normal equations of `jac` over `shooting`'s segments.
    pub fn of(shooting: &Shooting, jac: &Jacobian) -> Self {
        let p = jac.globals.len();
        let mut u = DMatrix::zeros(p, p);
        let mut eu = DVector::zeros(p);
        let mut w = Vec::with_capacity(shooting.segments.len());
        let mut v = Vec::with_capacity(shooting.segments.len());
        let mut ev = Vec::with_capacity(shooting.segments.len());
        let mut g = vec![0.0; p];
        for range in &shooting.segments {
            let mut wj = DMatrix::zeros(p, 4);
            let mut vj = Matrix4::zeros();
            let mut evj = Vector4::zeros();
            for row in 4 * range.start..4 * range.end {
                let r = jac.r[row];
                for (k, gk) in g.iter_mut().enumerate() {
                    *gk = jac.globals[k][row];
                }
                let l: [f64; 4] = std::array::from_fn(|i| jac.locals[i][row]);
                for a in 0..p {
                    eu[a] += g[a] * r;
                    for b in a..p {
                        u[(a, b)] += g[a] * g[b];
                    }
                    for (i, li) in l.iter().enumerate() {
                        wj[(a, i)] += g[a] * li;
                    }
                }
                for i in 0..4 {
                    evj[i] += l[i] * r;
                    for k in i..4 {
                        vj[(i, k)] += l[i] * l[k];
                    }
                }
            }
            for i in 0..4 {
                for k in 0..i {
                    vj[(i, k)] = vj[(k, i)];
                }
            }
            w.push(wj);
            v.push(vj);
            ev.push(evj);
        }
        for a in 0..p {
            for b in 0..a {
                u[(a, b)] = u[(b, a)];
            }
        }
        Self { u, eu, w, v, ev }
    }

    /// The Schur complement of the corrections, S = U* − Σ W_j V_j*⁻¹ W_jᵀ, and its right-hand
    /// side −e_u + Σ W_j V_j*⁻¹ e_j, with the diagonals damped by (1 + λ); None when a block
    /// is singular.
    fn schur(&self, lambda: f64) -> Option<Schur> {
        let mut s = self.u.clone();
        for a in 0..s.nrows() {
            s[(a, a)] *= 1.0 + lambda;
        }
        let mut rhs = -&self.eu;
        let mut v_inv = Vec::with_capacity(self.v.len());
        for (j, vj) in self.v.iter().enumerate() {
            let mut damped = *vj;
            for i in 0..4 {
                damped[(i, i)] *= 1.0 + lambda;
            }
            let inv = damped.try_inverse()?;
            let wv = &self.w[j] * inv;
            s -= &wv * self.w[j].transpose();
            rhs += &wv * self.ev[j];
            v_inv.push(inv);
        }
        Some((s, rhs, v_inv))
    }

    /// The damped step (δθ, δ corrections), or None when the system is singular.
    pub fn step(&self, lambda: f64) -> Option<(DVector<f64>, Vec<Local>)> {
        let (s, rhs, v_inv) = self.schur(lambda)?;
        let dtheta = if s.nrows() == 0 {
            DVector::zeros(0)
        } else {
            s.cholesky()?.solve(&rhs)
        };
        let locals = v_inv
            .iter()
            .enumerate()
            .map(|(j, inv)| {
                let d = inv * (-self.ev[j] - self.w[j].transpose() * &dtheta);
                [d[0], d[1], d[2], d[3]]
            })
            .collect();
        Some((dtheta, locals))
    }

    /// θ's information with the corrections marginalized: the undamped Schur complement.
    pub fn information(&self) -> Option<DMatrix<f64>> {
        self.schur(0.0).map(|(s, _, _)| s)
    }
}

/// Where the fit ended.
pub(crate) struct Fit {
    /// The free keys' coordinates.
    pub theta: Vec<f64>,
    /// The segments' corrections.
    pub locals: Vec<Local>,
    /// The residuals there.
    pub r: Vec<f64>,
    /// The normal equations there (for the covariance).
    pub normal: Normal,
    /// Iterations taken.
    pub iterations: usize,
    /// True when the cost stopped decreasing (not the iteration limit).
    pub converged: bool,
}

/// Minimizes the shooting residuals from `theta` (corrections zero); `admissible` refuses a
/// trial θ outside the physical ranges (taken as a failed step).
pub(crate) fn minimize(
    shooting: &Shooting,
    theta: Vec<f64>,
    max_iterations: usize,
    admissible: impl Fn(&[f64]) -> bool,
) -> Fit {
    let mut theta = theta;
    let mut locals = vec![[0.0; 4]; shooting.segments.len()];
    let mut r = vec![0.0; shooting.residual_len()];
    shooting.residuals(&theta, &locals, &mut r);
    let mut cost = sum_sq(&r);
    let mut lambda = 1e-3;
    let mut jac = shooting.jacobian(&theta, &locals, &r);
    let mut normal = Normal::of(shooting, &jac);
    let mut trial = vec![0.0; r.len()];
    let mut converged = false;
    let mut iterations = 0;
    while iterations < max_iterations && !converged {
        iterations += 1;
        let mut accepted = false;
        while lambda < 1e12 {
            let Some((dtheta, dlocals)) = normal.step(lambda) else {
                lambda *= 10.0;
                continue;
            };
            let t: Vec<f64> = theta.iter().zip(dtheta.iter()).map(|(a, b)| a + b).collect();
            if !admissible(&t) {
                lambda *= 4.0;
                continue;
            }
            let l: Vec<Local> = locals
                .iter()
                .zip(&dlocals)
                .map(|(a, b)| std::array::from_fn(|i| a[i] + b[i]))
                .collect();
            shooting.residuals(&t, &l, &mut trial);
            let new_cost = sum_sq(&trial);
            if new_cost.is_finite() && new_cost < cost {
                let decrease = (cost - new_cost) / cost.max(f64::MIN_POSITIVE);
                let small_step = dtheta.iter().all(|d| d.abs() < 1e-10);
                (theta, locals, cost) = (t, l, new_cost);
                std::mem::swap(&mut r, &mut trial);
                lambda = (lambda / 3.0).max(1e-12);
                accepted = true;
                converged = decrease < 1e-12 || small_step || cost < 1e-24;
                break;
            }
            lambda *= 4.0;
        }
        if !accepted {
            converged = true; // no step lowers the cost: a minimum to working precision
            break;
        }
        jac = shooting.jacobian(&theta, &locals, &r);
        normal = Normal::of(shooting, &jac);
    }
    Fit {
        theta,
        locals,
        r,
        normal,
        iterations,
        converged,
    }
}

/// Σ rᵢ².
pub(crate) fn sum_sq(r: &[f64]) -> f64 {
    r.iter().map(|v| v * v).sum()
}
