//! A robust solver for the continuous-time algebraic Riccati equation (CARE).
//!
//! The optimal tracking part of the controller (eqs. 14–16 of the paper) needs the Riccati
//! matrix `P_z` of eq. (15). With an infinite horizon, `t_f = ∞`, the differential Riccati
//! equation settles to the algebraic equation
//!
//! ```text
//! AᵀP + PA − P B R⁻¹ Bᵀ P + Q = 0
//! ```
//!
//! and the matrix the design needs is its *stabilizing* solution: the symmetric `P` for which
//! the closed loop `A − B R⁻¹ Bᵀ P` is Hurwitz. [`solve_care`] computes that solution, the gain
//! `K = R⁻¹ Bᵀ P`, and enough diagnostics (a relative residual and the closed-loop eigenvalues)
//! for a design report. Invalid or ill-posed inputs are rejected with a [`CareError`] that says
//! what is wrong and how to fix it; the solver never panics.
//!
//! # Method
//!
//! 1. **Validation.** Shapes, finiteness, `Q = Qᵀ ⪰ 0`, `R = Rᵀ ≻ 0`, and stabilizability of
//!    `(A, B)` by a PBH rank test `rank [A − λI, B] = n` on every eigenvalue of `A` with
//!    `Re λ ≥ 0` (numerically: `Re λ ≥ −10⁻⁸‖A‖_F`, rank by the smallest singular value).
//! 2. **Hamiltonian.** `H = [[A, −G], [−Q, −Aᵀ]]` with `G = B R⁻¹ Bᵀ` (formed from a Cholesky
//!    factor of `R`, so it is symmetric positive semidefinite by construction). `Q` and `G` are
//!    balanced by a power-of-two factor `τ` (`Q/τ`, `τG`, which only rescales `P`). An
//!    eigenvalue of `H` on the imaginary axis means no stabilizing solution exists and is
//!    reported. "Numerically at the axis" is judged against the eigenvalue's own accuracy:
//!    `|Re λ| ≤ 4 ε ‖H‖_F κ(λ)`, with the condition number κ(λ) from left and right eigenvectors
//!    (inverse iteration), so that a defective axis eigenvalue split by rounding (by ~√ε) is
//!    caught while a well-conditioned, lightly damped mode is not.
//! 3. **Matrix sign function** of `H` by the Newton iteration `Z ← (cZ + (cZ)⁻¹)/2` with
//!    determinant scaling `c = |det Z|^(−1/2n)` (switched off near convergence), re-imposing the
//!    Hamiltonian structure after every step.
//! 4. **Extraction.** The stable invariant subspace of `H` is spanned by `[I; P]`, and
//!    `sign(H)[I; P] = −[I; P]`; so `[W₁₂; W₂₂ + I] P = −[W₁₁ + I; W₂₁]`, an overdetermined
//!    `2n × n` system solved in the least-squares sense by QR, then symmetrized.
//! 5. **Newton–Kleinman polish.** Each step solves the Lyapunov equation
//!    `(A − BK)ᵀX + X(A − BK) = −(Q + KᵀRK)`, written for the correction `D = X − P` as
//!    `(A − BK)ᵀD + D(A − BK) = −Res(P)` (the same step, but with the small residual as the
//!    right-hand side, which keeps full accuracy). Lyapunov equations are solved by a Kronecker
//!    product linear system of size `n²` for `n ≤ 12`, and by the sign-function (Roberts)
//!    iteration beyond. A step is kept while it lowers the residual and leaves the closed loop
//!    Hurwitz.
//! 6. **Acceptance.** The normwise backward error
//!    `‖Res‖_F / (‖Q‖_F + 2‖A‖_F‖P‖_F + ‖G‖_F‖P‖_F²)` must be at most `10⁻¹⁰` (it is ~10⁻¹⁷
//!    for a good solution) and every closed-loop eigenvalue must have a negative real part.

use std::fmt;

use nalgebra::linalg::{Cholesky, LU, QR, SVD, Schur, SymmetricEigen};
use nalgebra::{Complex, DMatrix, DVector, Dyn};

/// What [`solve_care`] returns.
#[derive(Debug, Clone, PartialEq)]
pub struct CareSolution {
    /// The stabilizing solution P (n×n, symmetric).
    pub p: DMatrix<f64>,
    /// The optimal state-feedback gain K = R⁻¹ Bᵀ P (m×n): u = −K x.
    pub gain: DMatrix<f64>,
    /// Relative residual `‖AᵀP + PA − PBR⁻¹BᵀP + Q‖_F / (‖Q‖_F + 2‖AᵀP‖_F + ‖PBR⁻¹BᵀP‖_F)`
    /// (0 if all those terms vanish). The denominator is the size of the terms before they
    /// cancel, so the value does not depend on the scaling of the problem, and ~10⁻¹⁶ is the
    /// rounding level of `f64` (the double integrator and the paper's system give ~10⁻¹⁶).
    /// As `2‖AᵀP‖_F ≥ ‖AᵀP + PA‖_F`, it never exceeds `‖·‖_F / (‖Q‖_F + ‖AᵀP + PA‖_F)`. Very
    /// ill-conditioned problems (‖P‖ ≫ 1 with cancellation in `B R⁻¹ Bᵀ P`) can show a larger
    /// value even though the solution is backward stable; acceptance is judged by the
    /// backward error described in the module documentation.
    pub residual: f64,
    /// Eigenvalues of the closed loop A − BK as (re, im), sorted by real part, then by imaginary
    /// part; all real parts are negative.
    pub closed_loop_eigenvalues: Vec<(f64, f64)>,
    /// Newton–Kleinman refinement steps taken (and kept) after the initial sign-function solve.
    pub refinement_steps: usize,
}

/// Why [`solve_care`] found no stabilizing solution.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CareError {
    /// A matrix has the wrong shape for the system defined by A (n×n) and B (n×m).
    #[error(
        "{matrix} is {}×{} but must be {}×{} (A is n×n, B is n×m, Q is n×n, R is m×m); \
         check that all four matrices describe the same model",
        found.0, found.1, expected.0, expected.1
    )]
    DimensionMismatch {
        /// Which matrix: "A", "B", "Q" or "R".
        matrix: &'static str,
        /// The shape it must have (rows, columns).
        expected: (usize, usize),
        /// The shape it has (rows, columns).
        found: (usize, usize),
    },
    /// The system has no states (A is 0×0) or no inputs (B has no columns).
    #[error(
        "the system has {states} states and {inputs} inputs; a Riccati design needs at least one \
         of each"
    )]
    EmptySystem {
        /// The number of states n.
        states: usize,
        /// The number of inputs m.
        inputs: usize,
    },
    /// An entry is NaN or infinite.
    #[error(
        "{matrix}[{row}, {col}] is not finite ({value}); fix whatever produced the model or the \
         weights"
    )]
    NonFinite {
        /// Which matrix: "A", "B", "Q" or "R".
        matrix: &'static str,
        /// Row of the (first) offending entry.
        row: usize,
        /// Column of the (first) offending entry.
        col: usize,
        /// The offending value.
        value: f64,
    },
    /// Q is not symmetric (beyond a relative tolerance of 10⁻¹⁰ of its largest entry).
    #[error(
        "Q is not symmetric: Q[{row}, {col}] − Q[{col}, {row}] = {}; the state weight must be \
         symmetric, e.g. use (Q + Qᵀ)/2",
        Num(*difference)
    )]
    QNotSymmetric {
        /// Row of the most asymmetric entry.
        row: usize,
        /// Column of the most asymmetric entry.
        col: usize,
        /// `Q[row, col] − Q[col, row]`.
        difference: f64,
    },
    /// Q has a negative eigenvalue (beyond a relative tolerance of 10⁻¹² of its largest one).
    #[error(
        "Q is not positive semidefinite: its smallest eigenvalue is {}; use a state weight \
         Q ⪰ 0, e.g. CᵀC or a diagonal with non-negative entries",
        Num(*min_eigenvalue)
    )]
    QNotPositiveSemidefinite {
        /// The smallest eigenvalue of Q.
        min_eigenvalue: f64,
    },
    /// R is not symmetric (beyond a relative tolerance of 10⁻¹⁰ of its largest entry).
    #[error(
        "R is not symmetric: R[{row}, {col}] − R[{col}, {row}] = {}; the input weight must be \
         symmetric positive definite",
        Num(*difference)
    )]
    RNotSymmetric {
        /// Row of the most asymmetric entry.
        row: usize,
        /// Column of the most asymmetric entry.
        col: usize,
        /// `R[row, col] − R[col, row]`.
        difference: f64,
    },
    /// R is not (numerically) positive definite: its smallest eigenvalue is not above
    /// `m·ε` times its largest one.
    #[error(
        "R is not positive definite: its eigenvalues range from {} to {}; every input needs a \
         strictly positive weight (R = Rᵀ ≻ 0 and not numerically singular)",
        Num(*min_eigenvalue), Num(*max_eigenvalue)
    )]
    RNotPositiveDefinite {
        /// The smallest eigenvalue of R.
        min_eigenvalue: f64,
        /// The largest eigenvalue of R.
        max_eigenvalue: f64,
    },
    /// (A, B) is not stabilizable: a mode of A with Re λ ≥ 0 fails the PBH rank test.
    #[error(
        "(A, B) is not stabilizable: the mode of A at λ = {} (Re λ ≥ 0, at least numerically) \
         cannot be influenced by any input (rank [A − λI, B] < n); add or re-route an actuator \
         so that B reaches this mode, or remove the mode from the model",
        Eig(*eigenvalue)
    )]
    NotStabilizable {
        /// The offending eigenvalue of A as (re, im).
        eigenvalue: (f64, f64),
    },
    /// The Hamiltonian has an eigenvalue on (or numerically at) the imaginary axis: (Q, A) has
    /// an unobservable mode on the imaginary axis, so no stabilizing solution exists.
    #[error(
        "the Hamiltonian matrix has an eigenvalue at λ = {} on (or numerically at) the imaginary \
         axis, so no stabilizing solution exists: (Q, A) is not detectable on the imaginary axis \
         (a marginally stable mode of A is not penalized by Q); put weight in Q on the states of \
         that mode",
        Eig(*eigenvalue)
    )]
    ImaginaryAxisEigenvalue {
        /// The eigenvalue of the Hamiltonian closest to the imaginary axis, as (re, im).
        eigenvalue: (f64, f64),
    },
    /// A numerical stage did not reach the required accuracy.
    #[error(
        "the {stage} did not converge after {iterations} iterations (error measure {}); the \
         problem is too ill-conditioned or badly scaled: rescale states and inputs to comparable \
         magnitudes and make sure (A, B) is stabilizable and (Q, A) detectable with some margin",
        Num(*measure)
    )]
    NotConverged {
        /// Which stage failed, e.g. "matrix sign iteration".
        stage: &'static str,
        /// Iterations performed in that stage.
        iterations: usize,
        /// The stage's last error measure (relative step, relative residual or relative pivot
        /// size, depending on the stage); infinite if the stage overflowed.
        measure: f64,
    },
    /// The computed solution is not stabilizing: a closed-loop eigenvalue has Re ≥ 0.
    #[error(
        "the computed solution is not stabilizing: the closed loop A − BK has the eigenvalue \
         λ = {} with Re λ ≥ 0; the problem is too ill-conditioned, or (numerically) at the limit \
         of stabilizability or detectability: increase the weight Q on the slow modes, improve \
         actuation, or rescale states and inputs",
        Eig(*eigenvalue)
    )]
    NotStabilizing {
        /// The closed-loop eigenvalue with the largest real part, as (re, im).
        eigenvalue: (f64, f64),
    },
}

/// Relative asymmetry of Q or R that is accepted (and then removed by symmetrization).
const SYMMETRY_TOL: f64 = 1e-10;
/// Negative eigenvalues of Q down to this fraction of its largest |eigenvalue| count as zero.
const PSD_TOL: f64 = 1e-12;
/// Relative tolerance of the PBH rank test (and of "Re λ ≥ 0" for the modes it tests).
const PBH_TOL: f64 = 1e-8;
/// A Hamiltonian eigenvalue λ counts as numerically on the imaginary axis when
/// `|Re λ| ≤ AXIS_MARGIN · ε · ‖H‖_F · κ(λ)`, κ(λ) its condition number: a perturbation of H of a
/// few rounding errors could then move it across the axis.
const AXIS_MARGIN: f64 = 4.0;
/// Eigenvalue condition numbers are only evaluated where `|Re λ| ≤ AXIS_SCREEN · ‖H‖_F`.
const AXIS_SCREEN: f64 = 1e-3;
/// Iteration limit of the matrix sign function.
const SIGN_MAX_ITER: usize = 100;
/// The sign iteration has converged when its relative step is below this.
const SIGN_TOL: f64 = 1e-10;
/// Newton–Kleinman step limit.
const NK_MAX_STEPS: usize = 50;
/// Largest normwise backward error `‖Res‖_F / (‖Q‖_F + 2‖A‖_F‖P‖_F + ‖G‖_F‖P‖_F²)` accepted.
const BACKWARD_ERROR_ACCEPT: f64 = 1e-10;
/// Up to this many states, Lyapunov equations are solved through the n²×n² Kronecker system.
const KRONECKER_MAX_STATES: usize = 12;
/// Iteration limit of the sign-function Lyapunov solver.
const LYAP_MAX_ITER: usize = 100;

/// Solves the CARE `AᵀP + PA − P B R⁻¹ Bᵀ P + Q = 0` for its stabilizing solution.
///
/// `a` is n×n, `b` n×m, `q` n×n symmetric positive semidefinite, `r` m×m symmetric positive
/// definite. On success the returned `P` is exactly symmetric, `A − BK` with `K = R⁻¹BᵀP` is
/// Hurwitz, and `P` solves the equation to a normwise backward error of at most 10⁻¹⁰ (typically
/// ~10⁻¹⁷; the reported relative residual is typically ~10⁻¹⁶). See the module documentation for
/// the method and [`CareError`] for the failure cases.
pub fn solve_care(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<CareSolution, CareError> {
    let model = Model::new(a, b, q, r)?;
    check_stabilizable(&model.a, &model.b)?;
    let (p0, sign_iterations) = model.sign_function_solution()?;
    let (p, residual, refinement_steps) = model.refine(p0);
    let backward_error = model.backward_error(&p);
    if backward_error.is_nan() || backward_error > BACKWARD_ERROR_ACCEPT {
        return Err(CareError::NotConverged {
            stage: "Riccati solution (backward error after Newton–Kleinman refinement)",
            iterations: sign_iterations + refinement_steps,
            measure: if backward_error.is_nan() {
                f64::INFINITY
            } else {
                backward_error
            },
        });
    }
    let gain = model.gain(&p);
    let closed_loop = &model.a - &model.b * &gain;
    let mut closed_loop_eigenvalues = eigenvalues(&closed_loop).ok_or(CareError::NotConverged {
        stage: "closed-loop eigenvalue computation",
        iterations: 0,
        measure: f64::INFINITY,
    })?;
    closed_loop_eigenvalues.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.total_cmp(&y.1)));
    if let Some(&worst) = closed_loop_eigenvalues.last()
        && (worst.0 >= 0.0 || worst.0.is_nan())
    {
        return Err(CareError::NotStabilizing { eigenvalue: worst });
    }
    Ok(CareSolution {
        p,
        gain,
        residual,
        closed_loop_eigenvalues,
        refinement_steps,
    })
}

/// The validated problem data.
struct Model {
    /// Number of states.
    n: usize,
    /// A (n×n).
    a: DMatrix<f64>,
    /// B (n×m).
    b: DMatrix<f64>,
    /// Q (n×n), exactly symmetric.
    q: DMatrix<f64>,
    /// Cholesky factorization of R.
    r_chol: Cholesky<f64, Dyn>,
    /// L⁻¹Bᵀ (m×n) where R = LLᵀ, so that G = B R⁻¹ Bᵀ = (L⁻¹Bᵀ)ᵀ(L⁻¹Bᵀ).
    l_inv_bt: DMatrix<f64>,
    /// G = B R⁻¹ Bᵀ (n×n), symmetric positive semidefinite.
    g: DMatrix<f64>,
}

impl Model {
    /// Validates shapes, finiteness and the weights, and precomputes G.
    fn new(a: &DMatrix<f64>, b: &DMatrix<f64>, q: &DMatrix<f64>, r: &DMatrix<f64>) -> Result<Self, CareError> {
        let n = a.nrows();
        check_shape("A", a, (n, n))?;
        check_shape("B", b, (n, b.ncols()))?;
        let m = b.ncols();
        if n == 0 || m == 0 {
            return Err(CareError::EmptySystem { states: n, inputs: m });
        }
        check_shape("Q", q, (n, n))?;
        check_shape("R", r, (m, m))?;
        for (name, mat) in [("A", a), ("B", b), ("Q", q), ("R", r)] {
            check_finite(name, mat)?;
        }

        if let Some((row, col, difference)) = asymmetry(q) {
            return Err(CareError::QNotSymmetric { row, col, difference });
        }
        let q = symmetrize(q);
        let (q_min, q_max) = symmetric_eigen_range(&q).ok_or(CareError::NotConverged {
            stage: "symmetric eigenvalue computation for Q",
            iterations: 0,
            measure: f64::INFINITY,
        })?;
        let q_scale = q_min.abs().max(q_max.abs());
        if q_min < -PSD_TOL * q_scale {
            return Err(CareError::QNotPositiveSemidefinite { min_eigenvalue: q_min });
        }

        if let Some((row, col, difference)) = asymmetry(r) {
            return Err(CareError::RNotSymmetric { row, col, difference });
        }
        let r = symmetrize(r);
        let (r_min, r_max) = symmetric_eigen_range(&r).ok_or(CareError::NotConverged {
            stage: "symmetric eigenvalue computation for R",
            iterations: 0,
            measure: f64::INFINITY,
        })?;
        let r_error = CareError::RNotPositiveDefinite {
            min_eigenvalue: r_min,
            max_eigenvalue: r_max,
        };
        if r_min.is_nan() || r_min <= (f64::EPSILON * m as f64 * r_max).max(0.0) {
            return Err(r_error);
        }
        let r_chol = Cholesky::new(r).ok_or_else(|| r_error.clone())?;
        let l_inv_bt = r_chol
            .l()
            .solve_lower_triangular(&b.transpose())
            .filter(all_finite)
            .ok_or_else(|| r_error.clone())?;
        let g = symmetrize(&(l_inv_bt.transpose() * &l_inv_bt));
        if !all_finite(&g) {
            return Err(overflow("computation of G = B R⁻¹ Bᵀ"));
        }
        Ok(Self {
            n,
            a: a.clone(),
            b: b.clone(),
            q,
            r_chol,
            l_inv_bt,
            g,
        })
    }

    /// K = R⁻¹ Bᵀ P.
    fn gain(&self, p: &DMatrix<f64>) -> DMatrix<f64> {
        self.r_chol.solve(&(self.b.transpose() * p))
    }

    /// The residual matrix AᵀP + PA − PGP + Q (exactly symmetric for symmetric P) and its
    /// relative size as documented on [`CareSolution::residual`].
    fn residual(&self, p: &DMatrix<f64>) -> (DMatrix<f64>, f64) {
        let atp = self.a.transpose() * p;
        let linear = &atp + atp.transpose();
        let f = &self.l_inv_bt * p;
        let quadratic = f.transpose() * f;
        let res = &linear - &quadratic + &self.q;
        let denominator = fro(&self.q) + 2.0 * fro(&atp) + fro(&quadratic);
        let numerator = fro(&res);
        let relative = if denominator > 0.0 {
            numerator / denominator
        } else {
            numerator
        };
        (res, relative)
    }

    /// The normwise backward error `‖Res‖_F / (‖Q‖_F + 2‖A‖_F‖P‖_F + ‖G‖_F‖P‖_F²)` of `p`: the
    /// relative size of the smallest perturbation of (A, G, Q) that `p` solves exactly, up to a
    /// small factor. It is ~10⁻¹⁷ for a backward-stable solution even when the problem is so
    /// ill-conditioned that the relative residual is dominated by rounding. NaN if it cannot be
    /// evaluated in floating point.
    fn backward_error(&self, p: &DMatrix<f64>) -> f64 {
        let (res, _) = self.residual(p);
        let (res_norm, p_norm) = (fro(&res), fro(p));
        if p_norm == 0.0 {
            let q_norm = fro(&self.q);
            return if q_norm > 0.0 { res_norm / q_norm } else { res_norm };
        }
        // Divided through by ‖P‖ to stay in range.
        let denominator = fro(&self.q) / p_norm + 2.0 * fro(&self.a) + fro(&self.g) * p_norm;
        let value = (res_norm / p_norm) / denominator;
        if denominator.is_finite() && value.is_finite() {
            value
        } else {
            f64::NAN
        }
    }

    /// Steps 2–4 of the method: the P of the stable invariant subspace of the Hamiltonian,
    /// and the number of sign iterations used.
    fn sign_function_solution(&self) -> Result<(DMatrix<f64>, usize), CareError> {
        let n = self.n;
        // Balance ‖Q/τ‖ against ‖τG‖; a power of two keeps the scaling exact.
        let (q_norm, g_norm) = (fro(&self.q), fro(&self.g));
        let tau = if q_norm > 0.0 && g_norm > 0.0 {
            (0.5 * (q_norm.log2() - g_norm.log2())).round().exp2()
        } else {
            1.0
        };
        let mut h = DMatrix::zeros(2 * n, 2 * n);
        h.view_mut((0, 0), (n, n)).copy_from(&self.a);
        h.view_mut((0, n), (n, n)).copy_from(&(&self.g * -tau));
        h.view_mut((n, 0), (n, n)).copy_from(&(&self.q / -tau));
        h.view_mut((n, n), (n, n)).copy_from(&-self.a.transpose());
        if !all_finite(&h) {
            return Err(overflow("assembly of the Hamiltonian"));
        }

        // Eigenvalues on or numerically at the imaginary axis: no stabilizing solution.
        if let Some(eig) = eigenvalues(&h)
            && let Some(eigenvalue) = numerically_imaginary(&h, &eig)
        {
            return Err(CareError::ImaginaryAxisEigenvalue { eigenvalue });
        }

        let (w, iterations) = match sign_hamiltonian(&h, n) {
            Ok(found) => found,
            Err(failure) => {
                // A singular iterate comes from an eigenvalue (numerically) on the axis.
                if let Some(closest) = eigenvalues(&h).as_deref().and_then(closest_to_axis)
                    && matches!(failure, SignFailure::Singular)
                    && closest.0.abs() <= f64::EPSILON.sqrt() * fro(&h)
                {
                    return Err(CareError::ImaginaryAxisEigenvalue {
                        eigenvalue: (closest.0, closest.1.abs()),
                    });
                }
                let (iterations, measure) = match failure {
                    SignFailure::Singular => (0, f64::INFINITY),
                    SignFailure::NoConvergence {
                        iterations,
                        last_change,
                    } => (iterations, last_change),
                };
                return Err(CareError::NotConverged {
                    stage: "matrix sign iteration on the Hamiltonian",
                    iterations,
                    measure,
                });
            }
        };

        // [W12; W22 + I] P = −[W11 + I; W21], solved by QR least squares.
        let identity = DMatrix::<f64>::identity(n, n);
        let mut lhs = DMatrix::zeros(2 * n, n);
        lhs.view_mut((0, 0), (n, n)).copy_from(&w.view((0, n), (n, n)));
        lhs.view_mut((n, 0), (n, n))
            .copy_from(&(w.view((n, n), (n, n)) + &identity));
        let mut rhs = DMatrix::zeros(2 * n, n);
        rhs.view_mut((0, 0), (n, n))
            .copy_from(&-(w.view((0, 0), (n, n)) + &identity));
        rhs.view_mut((n, 0), (n, n)).copy_from(&-w.view((n, 0), (n, n)));

        let lhs_norm = fro(&lhs);
        let qr = QR::new(lhs);
        let r_factor = qr.r();
        let min_pivot = r_factor
            .diagonal()
            .iter()
            .fold(f64::INFINITY, |acc, d| acc.min(d.abs()));
        let relative_pivot = if lhs_norm > 0.0 { min_pivot / lhs_norm } else { 0.0 };
        let solved = if relative_pivot > 10.0 * (n as f64) * f64::EPSILON {
            qr.q_tr_mul(&mut rhs);
            r_factor
                .solve_upper_triangular(&rhs.rows(0, n).into_owned())
                .filter(all_finite)
        } else {
            None
        };
        let Some(p_scaled) = solved else {
            // The stable subspace is not a graph over the states: with Q ⪰ 0 and no
            // imaginary-axis eigenvalues this means (numerically) lost stabilizability.
            if let Ok(Some((eigenvalue, sigma))) = least_controllable_mode(&self.a, &self.b)
                && sigma <= PBH_TOL.sqrt()
            {
                return Err(CareError::NotStabilizable { eigenvalue });
            }
            return Err(CareError::NotConverged {
                stage: "extraction of P from the sign of the Hamiltonian",
                iterations,
                measure: relative_pivot,
            });
        };
        let p = symmetrize(&(p_scaled * tau));
        if !all_finite(&p) {
            return Err(overflow("extraction of P from the sign of the Hamiltonian"));
        }
        Ok((p, iterations))
    }

    /// Whether `A − B R⁻¹ Bᵀ P` is (numerically) Hurwitz.
    fn is_stabilizing(&self, p: &DMatrix<f64>) -> bool {
        let closed_loop = &self.a - &self.b * self.gain(p);
        eigenvalues(&closed_loop).is_some_and(|eig| eig.iter().all(|&(re, _)| re < 0.0))
    }

    /// Step 5: Newton–Kleinman steps from `p` while the relative residual keeps decreasing.
    /// Returns the best P, its relative residual and the number of steps kept.
    fn refine(&self, mut p: DMatrix<f64>) -> (DMatrix<f64>, f64, usize) {
        let (mut res, mut relative) = self.residual(&p);
        let mut steps = 0;
        while steps < NK_MAX_STEPS && relative > 0.0 && relative.is_finite() {
            let closed_loop = &self.a - &self.b * self.gain(&p);
            let Some(correction) = lyapunov(&closed_loop, &res) else {
                break;
            };
            let candidate = symmetrize(&(&p + correction));
            let (candidate_res, candidate_relative) = self.residual(&candidate);
            if candidate_relative.is_nan() || candidate_relative >= relative || !self.is_stabilizing(&candidate) {
                break;
            }
            let stalled = candidate_relative > 0.5 * relative;
            p = candidate;
            res = candidate_res;
            relative = candidate_relative;
            steps += 1;
            if stalled {
                break;
            }
        }
        (p, relative, steps)
    }
}

/// Why the sign iteration stopped without a result.
enum SignFailure {
    /// An iterate was singular (an eigenvalue at zero) or overflowed.
    Singular,
    /// The iteration limit was reached.
    NoConvergence {
        /// Iterations performed.
        iterations: usize,
        /// The last relative step.
        last_change: f64,
    },
}

/// The matrix sign function of the 2n×2n Hamiltonian `h` by the scaled Newton iteration.
/// Returns the sign matrix and the number of iterations.
fn sign_hamiltonian(h: &DMatrix<f64>, n: usize) -> Result<(DMatrix<f64>, usize), SignFailure> {
    let dim = (2 * n) as f64;
    let mut z = h.clone();
    let mut scaling = true;
    let mut previous_change = f64::INFINITY;
    let mut last_change = f64::INFINITY;
    for iteration in 1..=SIGN_MAX_ITER {
        let (inverse, log_abs_det) = inverse_and_log_det(&z).ok_or(SignFailure::Singular)?;
        let c = if scaling { (-log_abs_det / dim).exp() } else { 1.0 };
        let mut next = (&z * c + inverse / c) * 0.5;
        project_hamiltonian(&mut next, n);
        if !all_finite(&next) {
            return Err(SignFailure::Singular);
        }
        let change = fro(&(&next - &z)) / fro(&next);
        z = next;
        last_change = change;
        if !change.is_finite() {
            return Err(SignFailure::Singular);
        }
        if change <= SIGN_TOL || (change <= 1e-6 && change >= 0.5 * previous_change) {
            return Ok((z, iteration));
        }
        if change < 1e-2 {
            scaling = false;
        }
        previous_change = change;
    }
    Err(SignFailure::NoConvergence {
        iterations: SIGN_MAX_ITER,
        last_change,
    })
}

/// The inverse of `m` and `ln |det m|`, or `None` if `m` is (numerically) singular.
fn inverse_and_log_det(m: &DMatrix<f64>) -> Option<(DMatrix<f64>, f64)> {
    let lu = LU::new(m.clone());
    let mut log_abs_det = 0.0;
    for d in lu.u().diagonal().iter() {
        if *d == 0.0 || !d.is_finite() {
            return None;
        }
        log_abs_det += d.abs().ln();
    }
    let inverse = lu.try_inverse()?;
    all_finite(&inverse).then_some((inverse, log_abs_det))
}

/// Projects a 2n×2n matrix onto the Hamiltonian matrices `[[E, F], [G, −Eᵀ]]`, `F = Fᵀ`,
/// `G = Gᵀ` (the Frobenius-nearest one).
fn project_hamiltonian(z: &mut DMatrix<f64>, n: usize) {
    let e = (z.view((0, 0), (n, n)) - z.view((n, n), (n, n)).transpose()) * 0.5;
    let f = symmetrize(&z.view((0, n), (n, n)).into_owned());
    let g = symmetrize(&z.view((n, 0), (n, n)).into_owned());
    z.view_mut((0, 0), (n, n)).copy_from(&e);
    z.view_mut((n, n), (n, n)).copy_from(&-e.transpose());
    z.view_mut((0, n), (n, n)).copy_from(&f);
    z.view_mut((n, 0), (n, n)).copy_from(&g);
}

/// Solves `AᵀX + XA = −C` for symmetric `C` (A Hurwitz); `None` if that fails numerically.
fn lyapunov(a: &DMatrix<f64>, c: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let x = if a.nrows() <= KRONECKER_MAX_STATES {
        lyapunov_kronecker(a, c)?
    } else {
        lyapunov_sign(a, c)?
    };
    let x = symmetrize(&x);
    all_finite(&x).then_some(x)
}

/// `AᵀX + XA = −C` as the n²×n² system `(I ⊗ Aᵀ + Aᵀ ⊗ I) vec X = −vec C` (column-major vec).
fn lyapunov_kronecker(a: &DMatrix<f64>, c: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let n = a.nrows();
    let mut kron = DMatrix::<f64>::zeros(n * n, n * n);
    for j in 0..n {
        for i in 0..n {
            let row = i + j * n;
            for k in 0..n {
                // (AᵀX)ᵢⱼ = Σₖ Aₖᵢ Xₖⱼ and (XA)ᵢⱼ = Σₖ Xᵢₖ Aₖⱼ.
                kron[(row, k + j * n)] += a[(k, i)];
                kron[(row, i + k * n)] += a[(k, j)];
            }
        }
    }
    let rhs = DVector::from_iterator(n * n, c.iter().map(|v| -v));
    let x = LU::new(kron).solve(&rhs)?;
    Some(DMatrix::from_column_slice(n, n, x.as_slice()))
}

/// `AᵀX + XA = −C` by the scaled sign-function (Roberts) iteration: with
/// `E₀ = A`, `F₀ = C`, `E ← (cE + (cE)⁻¹)/2`, `F ← (cF + E⁻ᵀFE⁻¹/c)/2`, `F → 2X`.
fn lyapunov_sign(a: &DMatrix<f64>, c: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let dim = a.nrows() as f64;
    let mut e = a.clone();
    let mut f = c.clone();
    let mut scaling = true;
    let mut previous_change = f64::INFINITY;
    for _ in 0..LYAP_MAX_ITER {
        let (e_inv, log_abs_det) = inverse_and_log_det(&e)?;
        let s = if scaling { (-log_abs_det / dim).exp() } else { 1.0 };
        let e_next = (&e * s + &e_inv / s) * 0.5;
        let f_next = symmetrize(&((&f * s + e_inv.transpose() * &f * &e_inv / s) * 0.5));
        if !all_finite(&e_next) || !all_finite(&f_next) {
            return None;
        }
        let change = fro(&(&e_next - &e)) / fro(&e_next);
        e = e_next;
        f = f_next;
        if !change.is_finite() {
            return None;
        }
        if change <= SIGN_TOL || (change <= 1e-6 && change >= 0.5 * previous_change) {
            return Some(f * 0.5);
        }
        if change < 1e-2 {
            scaling = false;
        }
        previous_change = change;
    }
    None
}

/// Returns an error if a mode of A with Re λ ≥ 0 fails the PBH rank test.
fn check_stabilizable(a: &DMatrix<f64>, b: &DMatrix<f64>) -> Result<(), CareError> {
    match least_controllable_mode(a, b)? {
        Some((eigenvalue, sigma)) if sigma <= PBH_TOL => Err(CareError::NotStabilizable { eigenvalue }),
        _ => Ok(()),
    }
}

/// An eigenvalue (re, im) of A with the relative smallest singular value of its PBH matrix.
type PbhMode = ((f64, f64), f64);

/// Among the eigenvalues λ of A with Re λ ≥ −PBH_TOL·‖A‖_F (one of each conjugate pair), the one
/// whose PBH matrix `[A − λI, B̂]` has the smallest smallest singular value, relative to
/// ‖A‖_F, with that relative value. The columns of B̂ are those of B rescaled to norm ‖A‖_F
/// (which changes no rank). `None` if no eigenvalue qualifies.
fn least_controllable_mode(a: &DMatrix<f64>, b: &DMatrix<f64>) -> Result<Option<PbhMode>, CareError> {
    let n = a.nrows();
    let a_norm = fro(a);
    let scale = if a_norm > 0.0 && a_norm.is_finite() {
        a_norm
    } else {
        1.0
    };
    let mut b_hat = b.clone();
    for mut column in b_hat.column_iter_mut() {
        let norm = euclidean_norm(column.clone_owned().as_slice());
        if norm > 0.0 {
            column *= scale / norm;
        }
    }
    let eig = eigenvalues(a).ok_or(CareError::NotConverged {
        stage: "eigenvalue computation for A (PBH test)",
        iterations: 0,
        measure: f64::INFINITY,
    })?;
    let mut worst: Option<PbhMode> = None;
    for &(re, im) in eig.iter().filter(|(re, im)| *im >= 0.0 && *re >= -PBH_TOL * scale) {
        let m = b_hat.ncols();
        let pbh = if im == 0.0 {
            let mut pbh = DMatrix::zeros(n, n + m);
            pbh.view_mut((0, 0), (n, n))
                .copy_from(&(a - DMatrix::identity(n, n) * re));
            pbh.view_mut((0, n), (n, m)).copy_from(&b_hat);
            pbh
        } else {
            // Real form of the complex [A − λI, B̂]: [[Re, −Im], [Im, Re]]; its singular values
            // are those of the complex matrix, each twice.
            let mut real_part = DMatrix::zeros(n, n + m);
            real_part
                .view_mut((0, 0), (n, n))
                .copy_from(&(a - DMatrix::identity(n, n) * re));
            real_part.view_mut((0, n), (n, m)).copy_from(&b_hat);
            let mut imag_part = DMatrix::zeros(n, n + m);
            imag_part
                .view_mut((0, 0), (n, n))
                .copy_from(&(DMatrix::identity(n, n) * -im));
            let mut pbh = DMatrix::zeros(2 * n, 2 * (n + m));
            pbh.view_mut((0, 0), (n, n + m)).copy_from(&real_part);
            pbh.view_mut((0, n + m), (n, n + m)).copy_from(&-&imag_part);
            pbh.view_mut((n, 0), (n, n + m)).copy_from(&imag_part);
            pbh.view_mut((n, n + m), (n, n + m)).copy_from(&real_part);
            pbh
        };
        let sigma = smallest_singular_value(&pbh).ok_or(CareError::NotConverged {
            stage: "singular value computation (PBH test)",
            iterations: 0,
            measure: f64::INFINITY,
        })? / scale;
        if worst.is_none_or(|(_, s)| sigma < s) {
            worst = Some(((re, im), sigma));
        }
    }
    Ok(worst)
}

/// The smallest singular value of a finite, non-empty matrix with at most as many rows as
/// columns.
fn smallest_singular_value(m: &DMatrix<f64>) -> Option<f64> {
    if m.is_empty() || !all_finite(m) {
        return None;
    }
    let iterations = 200 * m.nrows().max(m.ncols());
    let svd = SVD::try_new_unordered(m.clone(), false, false, f64::EPSILON, iterations)?;
    let smallest = svd.singular_values.iter().fold(f64::INFINITY, |acc, s| acc.min(*s));
    smallest.is_finite().then_some(smallest)
}

/// The eigenvalue of `h` (among `eig`, its computed eigenvalues) that is numerically on the
/// imaginary axis, if any, as (re, |im|): `|Re λ| ≤ AXIS_MARGIN · ε · ‖h‖_F · κ(λ)`. If several
/// are, the one with the smallest ratio of the two sides.
fn numerically_imaginary(h: &DMatrix<f64>, eig: &[(f64, f64)]) -> Option<(f64, f64)> {
    let h_norm = fro(h);
    let mut worst: Option<((f64, f64), f64)> = None;
    for &(re, im) in eig
        .iter()
        .filter(|(re, im)| *im >= 0.0 && re.abs() <= AXIS_SCREEN * h_norm)
    {
        // Without a condition number, fall back to the defective-eigenvalue error √ε‖H‖.
        let uncertainty = match eigenvalue_condition(h, (re, im)) {
            Some(kappa) => AXIS_MARGIN * f64::EPSILON * h_norm * kappa,
            None => f64::EPSILON.sqrt() * h_norm,
        };
        let ratio = re.abs() / uncertainty;
        if (ratio <= 1.0 || ratio.is_nan()) && worst.is_none_or(|(_, r)| ratio < r) {
            worst = Some(((re, im), ratio));
        }
    }
    worst.map(|(eigenvalue, _)| eigenvalue)
}

/// The condition number `‖x‖‖y‖/|yᴴx|` of the eigenvalue `lambda` of `h`, with the right and
/// left eigenvectors x, y from a few steps of inverse iteration (in complex arithmetic, at a
/// shift a few rounding errors away from `lambda` so that the factorization stays regular).
/// `None` if that fails numerically.
fn eigenvalue_condition(h: &DMatrix<f64>, lambda: (f64, f64)) -> Option<f64> {
    let dim = h.nrows();
    let offset = 64.0 * f64::EPSILON * fro(h).max(lambda.0.abs() + lambda.1.abs());
    let shift = Complex::new(lambda.0 + offset, lambda.1);
    let hc = h.map(|x| Complex::new(x, 0.0));
    let identity = DMatrix::<Complex<f64>>::identity(dim, dim);
    let right = inverse_iteration(&(&hc - &identity * shift))?;
    let left = inverse_iteration(&(hc.adjoint() - &identity * shift.conj()))?;
    let overlap = left.dotc(&right).norm();
    let kappa = 1.0 / overlap;
    (kappa.is_finite() && kappa >= 1.0 - 1e-6).then_some(kappa.max(1.0))
}

/// A unit vector in the numerical null space of the nearly singular `m`, by three steps of
/// inverse iteration from a fixed generic start.
fn inverse_iteration(m: &DMatrix<Complex<f64>>) -> Option<DVector<Complex<f64>>> {
    let dim = m.nrows();
    let lu = m.clone().lu();
    let mut x = DVector::from_fn(dim, |i, _| {
        Complex::new(1.0 + 0.5 * ((i as f64) * 1.3).sin(), 0.25 * ((i as f64) * 0.7).cos())
    });
    for _ in 0..3 {
        x = lu.solve(&x)?;
        let norm = x.norm();
        if norm == 0.0 || !norm.is_finite() {
            return None;
        }
        x /= Complex::new(norm, 0.0);
    }
    Some(x)
}

/// The (re, im) eigenvalue with the smallest |re|.
fn closest_to_axis(eig: &[(f64, f64)]) -> Option<(f64, f64)> {
    eig.iter().copied().min_by(|x, y| x.0.abs().total_cmp(&y.0.abs()))
}

/// Eigenvalues of a finite square matrix as (re, im), from a real Schur form. If the QR
/// algorithm stalls, it is retried on orthogonally similar matrices. `None` if all attempts fail.
fn eigenvalues(m: &DMatrix<f64>) -> Option<Vec<(f64, f64)>> {
    let n = m.nrows();
    if n != m.ncols() || !all_finite(m) {
        return None;
    }
    if n == 0 {
        return Some(Vec::new());
    }
    for attempt in 0..4_usize {
        let candidate = if attempt == 0 {
            m.clone()
        } else {
            let reflector = householder_reflector(n, attempt);
            &reflector * m * &reflector
        };
        if let Some(schur) = Schur::try_new(candidate, f64::EPSILON, 100 * n) {
            let (_, t) = schur.unpack();
            if all_finite(&t) {
                return Some(quasi_triangular_eigenvalues(&t));
            }
        }
    }
    None
}

/// A deterministic Householder reflector `I − 2vvᵀ/vᵀv` (orthogonal and symmetric).
fn householder_reflector(n: usize, seed: usize) -> DMatrix<f64> {
    let golden = 0.618_033_988_749_895_f64;
    let v = DVector::from_fn(n, |i, _| {
        ((i + 1) as f64 * golden * seed as f64 + 0.1 * seed as f64).fract() + 0.25
    });
    let vtv = v.dot(&v);
    DMatrix::identity(n, n) - (&v * v.transpose()) * (2.0 / vtv)
}

/// Eigenvalues of a real upper quasi-triangular matrix (1×1 and 2×2 diagonal blocks).
fn quasi_triangular_eigenvalues(t: &DMatrix<f64>) -> Vec<(f64, f64)> {
    let n = t.nrows();
    let mut out = Vec::with_capacity(n);
    let mut i = 0;
    while i < n {
        if i + 1 < n && t[(i + 1, i)] != 0.0 {
            let block = [t[(i, i)], t[(i, i + 1)], t[(i + 1, i)], t[(i + 1, i + 1)]];
            let scale = block.iter().fold(0.0_f64, |acc, x| acc.max(x.abs()));
            let [a, b, c, d] = block.map(|x| x / scale);
            let half_trace = 0.5 * (a + d);
            let half_diff = 0.5 * (a - d);
            let discriminant = half_diff * half_diff + b * c;
            if discriminant >= 0.0 {
                let root = discriminant.sqrt();
                out.push(((half_trace + root) * scale, 0.0));
                out.push(((half_trace - root) * scale, 0.0));
            } else {
                let root = (-discriminant).sqrt();
                out.push((half_trace * scale, root * scale));
                out.push((half_trace * scale, -root * scale));
            }
            i += 2;
        } else {
            out.push((t[(i, i)], 0.0));
            i += 1;
        }
    }
    out
}

/// The smallest and largest eigenvalue of a finite symmetric matrix.
fn symmetric_eigen_range(m: &DMatrix<f64>) -> Option<(f64, f64)> {
    if m.is_empty() || !all_finite(m) {
        return None;
    }
    let eigen = SymmetricEigen::try_new(m.clone(), f64::EPSILON, 100 * m.nrows().max(1))?;
    let values = eigen.eigenvalues;
    let min = values.iter().fold(f64::INFINITY, |acc, v| acc.min(*v));
    let max = values.iter().fold(f64::NEG_INFINITY, |acc, v| acc.max(*v));
    (min.is_finite() && max.is_finite()).then_some((min, max))
}

/// Errors unless `m` has the `expected` shape.
fn check_shape(matrix: &'static str, m: &DMatrix<f64>, expected: (usize, usize)) -> Result<(), CareError> {
    let found = m.shape();
    if found == expected {
        Ok(())
    } else {
        Err(CareError::DimensionMismatch {
            matrix,
            expected,
            found,
        })
    }
}

/// Errors on the first (column-major) non-finite entry of `m`.
fn check_finite(matrix: &'static str, m: &DMatrix<f64>) -> Result<(), CareError> {
    let ncols = m.ncols();
    for row in 0..m.nrows() {
        for col in 0..ncols {
            let value = m[(row, col)];
            if !value.is_finite() {
                return Err(CareError::NonFinite {
                    matrix,
                    row,
                    col,
                    value,
                });
            }
        }
    }
    Ok(())
}

/// The most asymmetric entry `(row, col, m[row, col] − m[col, row])` of the square matrix `m`
/// if it exceeds the relative tolerance, else `None`.
fn asymmetry(m: &DMatrix<f64>) -> Option<(usize, usize, f64)> {
    let max_abs = m.iter().fold(0.0_f64, |acc, x| acc.max(x.abs()));
    let mut worst: Option<(usize, usize, f64)> = None;
    for col in 0..m.ncols() {
        for row in 0..col {
            let difference = m[(row, col)] - m[(col, row)];
            if difference.abs() > SYMMETRY_TOL * max_abs && worst.is_none_or(|(_, _, d)| difference.abs() > d.abs()) {
                worst = Some((row, col, difference));
            }
        }
    }
    worst
}

/// (M + Mᵀ)/2.
fn symmetrize(m: &DMatrix<f64>) -> DMatrix<f64> {
    (m + m.transpose()) * 0.5
}

/// Whether every entry is finite.
fn all_finite(m: &DMatrix<f64>) -> bool {
    m.iter().all(|x| x.is_finite())
}

/// Frobenius norm, computed without intermediate overflow; NaN if an entry is NaN.
fn fro(m: &DMatrix<f64>) -> f64 {
    euclidean_norm(m.as_slice())
}

/// Euclidean norm of a slice, computed without intermediate overflow; NaN if an entry is NaN.
fn euclidean_norm(values: &[f64]) -> f64 {
    if values.iter().any(|x| x.is_nan()) {
        return f64::NAN;
    }
    let max_abs = values.iter().fold(0.0_f64, |acc, x| acc.max(x.abs()));
    if max_abs == 0.0 || !max_abs.is_finite() {
        return max_abs;
    }
    let sum: f64 = values.iter().map(|x| (x / max_abs) * (x / max_abs)).sum();
    max_abs * sum.sqrt()
}

/// The error for a stage whose numbers overflowed.
fn overflow(stage: &'static str) -> CareError {
    CareError::NotConverged {
        stage,
        iterations: 0,
        measure: f64::INFINITY,
    }
}

/// Formats a number compactly for error messages.
struct Num(f64);

impl fmt::Display for Num {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let x = self.0;
        if x == 0.0 || (x.abs() >= 1e-3 && x.abs() < 1e6) {
            write!(f, "{}", (x * 1e9).round() / 1e9)
        } else {
            write!(f, "{x:.6e}")
        }
    }
}

/// Formats an eigenvalue (re, im) for error messages.
struct Eig((f64, f64));

impl fmt::Display for Eig {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (re, im) = self.0;
        if im == 0.0 {
            write!(f, "{}", Num(re))
        } else {
            write!(f, "{} ± {}i", Num(re), Num(im.abs()))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A matrix from row-major data.
    fn mat(rows: usize, cols: usize, data: &[f64]) -> DMatrix<f64> {
        DMatrix::from_row_slice(rows, cols, data)
    }

    /// The solution, or a test failure naming the error.
    fn solved(a: &DMatrix<f64>, b: &DMatrix<f64>, q: &DMatrix<f64>, r: &DMatrix<f64>) -> CareSolution {
        match solve_care(a, b, q, r) {
            Ok(solution) => solution,
            Err(error) => panic!("solve_care failed: {error}"),
        }
    }

    /// The error, or a test failure if the solver succeeded.
    fn failed(a: &DMatrix<f64>, b: &DMatrix<f64>, q: &DMatrix<f64>, r: &DMatrix<f64>) -> CareError {
        match solve_care(a, b, q, r) {
            Ok(solution) => panic!("expected an error, got P = {}", solution.p),
            Err(error) => error,
        }
    }

    /// ‖X − Y‖_F / ‖Y‖_F.
    fn relative_error(x: &DMatrix<f64>, y: &DMatrix<f64>) -> f64 {
        fro(&(x - y)) / fro(y)
    }

    /// The invariants every returned solution must satisfy.
    fn assert_valid(s: &CareSolution, a: &DMatrix<f64>, b: &DMatrix<f64>, r: &DMatrix<f64>) {
        assert!(s.residual <= 1e-12, "residual {:e}", s.residual);
        assert_eq!(s.p, s.p.transpose(), "P must be exactly symmetric");
        assert!(all_finite(&s.p) && all_finite(&s.gain));
        let r_inv = r.clone().try_inverse().unwrap_or_else(|| panic!("R is invertible"));
        let gain = r_inv * b.transpose() * &s.p;
        assert!(relative_error(&s.gain, &gain) < 1e-12 || fro(&gain) == 0.0);
        assert_eq!(s.closed_loop_eigenvalues.len(), a.nrows());
        assert!(s.closed_loop_eigenvalues.iter().all(|&(re, _)| re < 0.0));
        let closed_loop = a - b * &s.gain;
        let trace: f64 = s.closed_loop_eigenvalues.iter().map(|e| e.0).sum();
        assert!((trace - closed_loop.trace()).abs() <= 1e-9 * (1.0 + fro(&closed_loop)));
    }

    /// A deterministic pseudo-random number in [−1, 1).
    fn next(state: &mut u64) -> f64 {
        *state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        ((*state >> 11) as f64 / (1_u64 << 53) as f64) * 2.0 - 1.0
    }

    /// A CARE with a known stabilizing solution, built backwards: given P ≻ 0, B, R ≻ 0, a skew
    /// S and C ⪰ 0, put W = PGP + C (G = BR⁻¹Bᵀ), A_cl = P⁻¹(S − W/2) and A = A_cl + GP. Then
    /// A_clᵀP + PA_cl = −W ≺ 0, so A_cl = A − GP is Hurwitz, and AᵀP + PA − PGP + C = 0: the
    /// CARE with Q = C has the stabilizing solution P. Returns (A, B, Q, R, P).
    #[allow(clippy::type_complexity)]
    fn constructed(
        p: &DMatrix<f64>,
        b: &DMatrix<f64>,
        r: &DMatrix<f64>,
        s: &DMatrix<f64>,
        c: &DMatrix<f64>,
    ) -> (DMatrix<f64>, DMatrix<f64>, DMatrix<f64>, DMatrix<f64>, DMatrix<f64>) {
        let r_inv = r.clone().try_inverse().unwrap_or_else(|| panic!("R is invertible"));
        let p_inv = p.clone().try_inverse().unwrap_or_else(|| panic!("P is invertible"));
        let g = b * r_inv * b.transpose();
        let w = p * &g * p + c;
        let a_cl = p_inv * (s - w * 0.5);
        let a = a_cl + g * p;
        (a, b.clone(), c.clone(), r.clone(), p.clone())
    }

    /// A pseudo-random constructed problem with n states and m inputs.
    #[allow(clippy::type_complexity)]
    fn random_problem(
        n: usize,
        m: usize,
        seed: u64,
    ) -> (DMatrix<f64>, DMatrix<f64>, DMatrix<f64>, DMatrix<f64>, DMatrix<f64>) {
        let mut state = seed;
        let mut random = |rows: usize, cols: usize| DMatrix::from_fn(rows, cols, |_, _| next(&mut state));
        let mp = random(n, n);
        let p = &mp * mp.transpose() + DMatrix::identity(n, n) * 0.5;
        let b = random(n, m);
        let mr = random(m, m);
        let r = &mr * mr.transpose() + DMatrix::identity(m, m);
        let ms = random(n, n);
        let s = &ms - ms.transpose();
        // A rank-deficient C ⪰ 0.
        let mc = random(n, n.div_ceil(2));
        let c = &mc * mc.transpose();
        constructed(&p, &b, &r, &s, &symmetrize(&c))
    }

    #[test]
    fn scalar_matches_closed_form() {
        // P = r(a + √(a² + b²q/r))/b², evaluated as q/(√(a² + b²q/r) − a) for a ≤ 0 (no
        // cancellation).
        let cases: [(f64, f64, f64, f64); 8] = [
            (1.0, 1.0, 1.0, 1.0),
            (3.0, 0.5, 2.0, 0.1),
            (25.0, 2.0, 1e-3, 10.0),
            (-2.0, 0.5, 3.0, 0.7),
            (-1e-3, 7.0, 1e4, 2.0),
            (0.0, 1.0, 4.0, 1.0),
            (2.0, 1.0, 0.0, 1.0),
            (-5.0, -3.0, 0.25, 4.0),
        ];
        for (a, b, q, r) in cases {
            let root = (a * a + b * b * q / r).sqrt();
            let golden = if a > 0.0 {
                r * (a + root) / (b * b)
            } else {
                q / (root - a)
            };
            let s = solved(&mat(1, 1, &[a]), &mat(1, 1, &[b]), &mat(1, 1, &[q]), &mat(1, 1, &[r]));
            let rel = (s.p[(0, 0)] - golden).abs() / golden.abs();
            assert!(rel < 1e-12, "a={a} b={b} q={q} r={r}: P={} vs {golden}", s.p[(0, 0)]);
            assert!((s.gain[(0, 0)] - b * golden / r).abs() <= 1e-12 * (b * golden / r).abs());
            // The closed loop a − b²P/r = −√(a² + b²q/r).
            assert!((s.closed_loop_eigenvalues[0].0 + root).abs() <= 1e-12 * root);
            assert_eq!(s.closed_loop_eigenvalues[0].1, 0.0);
        }
    }

    #[test]
    fn scalar_without_input_is_the_lyapunov_solution() {
        // a < 0, b = 0: 2aP + q = 0.
        let s = solved(
            &mat(1, 1, &[-1.0]),
            &mat(1, 1, &[0.0]),
            &mat(1, 1, &[2.0]),
            &mat(1, 1, &[1.0]),
        );
        assert!((s.p[(0, 0)] - 1.0).abs() < 1e-14);
        assert_eq!(s.gain[(0, 0)], 0.0);
    }

    #[test]
    fn double_integrator() {
        let a = mat(2, 2, &[0.0, 1.0, 0.0, 0.0]);
        let b = mat(2, 1, &[0.0, 1.0]);
        let q = DMatrix::identity(2, 2);
        let r = mat(1, 1, &[1.0]);
        let s = solved(&a, &b, &q, &r);
        let sqrt3 = 3.0_f64.sqrt();
        let golden = mat(2, 2, &[sqrt3, 1.0, 1.0, sqrt3]);
        assert!(relative_error(&s.p, &golden) < 1e-12, "P = {}", s.p);
        assert!(relative_error(&s.gain, &mat(1, 2, &[1.0, sqrt3])) < 1e-12);
        assert!(s.residual < 1e-14, "residual {:e}", s.residual);
        // s² + √3 s + 1: s = (−√3 ± i)/2.
        for &(re, im) in &s.closed_loop_eigenvalues {
            assert!((re + sqrt3 / 2.0).abs() < 1e-12 && (im.abs() - 0.5).abs() < 1e-12);
        }
        assert_valid(&s, &a, &b, &r);
    }

    #[test]
    fn lightly_damped_oscillator_matches_closed_form() {
        // A = [[0, 1], [−w², 0]], B = [0, 1]ᵀ, Q = qI, R = 1: the (1,1), (2,2), (1,2) entries of
        // the equation give p₂ = q/(w² + √(w⁴ + q)), p₃ = √(2p₂ + q), p₁ = p₃(w² + p₂); the
        // closed loop s² + p₃s + w² + p₂ has Re s = −p₃/2. Tiny q puts well-conditioned
        // eigenvalues of H very close to (but not numerically at) the imaginary axis.
        for (w, q) in [(1.0_f64, 1.0_f64), (3.0, 1e-6), (1.0, 1e-12), (0.5, 1e-14)] {
            let p2 = q / (w * w + (w.powi(4) + q).sqrt());
            let p3 = (2.0 * p2 + q).sqrt();
            let golden = mat(2, 2, &[p3 * (w * w + p2), p2, p2, p3]);
            let a = mat(2, 2, &[0.0, 1.0, -w * w, 0.0]);
            let b = mat(2, 1, &[0.0, 1.0]);
            let r = mat(1, 1, &[1.0]);
            let s = solved(&a, &b, &(DMatrix::identity(2, 2) * q), &r);
            let err = relative_error(&s.p, &golden);
            assert!(err < 1e-9, "w={w} q={q}: relative error {err:e}");
            for &(re, _) in &s.closed_loop_eigenvalues {
                assert!((re + p3 / 2.0).abs() <= 1e-6 * p3, "w={w} q={q}: Re {re:e}");
            }
            assert_valid(&s, &a, &b, &r);
        }
    }

    #[test]
    fn three_states_two_inputs_by_construction() {
        let p = mat(3, 3, &[2.0, 0.5, 0.0, 0.5, 1.0, 0.2, 0.0, 0.2, 3.0]);
        let b = mat(3, 2, &[1.0, 0.0, 0.0, 1.0, 1.0, -1.0]);
        let r = mat(2, 2, &[1.0, 0.0, 0.0, 2.0]);
        let skew = mat(3, 3, &[0.0, 1.0, 0.0, -1.0, 0.0, 0.5, 0.0, -0.5, 0.0]);
        let c = mat(3, 3, &[1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5]);
        let (a, b, q, r, golden) = constructed(&p, &b, &r, &skew, &c);
        let s = solved(&a, &b, &q, &r);
        assert!(relative_error(&s.p, &golden) < 1e-9, "P = {} vs {golden}", s.p);
        let gain = mat(2, 2, &[1.0, 0.0, 0.0, 0.5]) * b.transpose() * &golden;
        assert!(relative_error(&s.gain, &gain) < 1e-9);
        assert_valid(&s, &a, &b, &r);
    }

    #[test]
    fn zero_state_weight_mirrors_the_unstable_poles() {
        // Q = 0 with a constructed unstable A: the stabilizing solution still exists.
        let p = mat(2, 2, &[1.0, 0.3, 0.3, 2.0]);
        let b = mat(2, 1, &[1.0, 1.0]);
        let r = mat(1, 1, &[0.5]);
        let skew = mat(2, 2, &[0.0, 2.0, -2.0, 0.0]);
        let (a, b, q, r, golden) = constructed(&p, &b, &r, &skew, &DMatrix::zeros(2, 2));
        let s = solved(&a, &b, &q, &r);
        assert!(relative_error(&s.p, &golden) < 1e-9);
        assert_valid(&s, &a, &b, &r);
    }

    #[test]
    fn random_constructed_problems_are_recovered() {
        // n = 13 and 16 take the sign-function Lyapunov path in the refinement.
        let mut seed = 7;
        for (n, m) in [(2, 1), (3, 3), (4, 1), (5, 2), (6, 3), (8, 2), (13, 3), (16, 4)] {
            for _ in 0..3 {
                seed += 1;
                let (a, b, q, r, golden) = random_problem(n, m, seed);
                let s = solved(&a, &b, &q, &r);
                let err = relative_error(&s.p, &golden);
                assert!(err < 1e-9, "n={n} m={m} seed={seed}: relative error {err:e}");
                assert_valid(&s, &a, &b, &r);
            }
        }
    }

    #[test]
    fn paper_system_smoke_test() {
        let a = mat(
            4,
            4,
            &[
                0.0,
                1.0,
                0.0,
                0.0, //
                140.0 / 27.0,
                0.0,
                0.0,
                0.0, //
                0.0,
                0.0,
                0.0,
                1.0, //
                -80.0 / 27.0,
                0.0,
                0.0,
                0.0,
            ],
        );
        let b = mat(4, 1, &[0.0021, -0.2130, -0.0041, 0.4074]);
        let q = DMatrix::from_diagonal(&DVector::from_vec(vec![10000.0, 0.0, 5.0, 0.0]));
        let r = mat(1, 1, &[1.0]);
        let s = solved(&a, &b, &q, &r);
        assert!(s.residual < 1e-10, "residual {:e}", s.residual);
        assert_eq!(s.p, s.p.transpose());
        assert!(s.closed_loop_eigenvalues.iter().all(|&(re, _)| re < 0.0));
        assert_valid(&s, &a, &b, &r);
        // The brief-style relative residual too.
        let k = &s.gain;
        let res = a.transpose() * &s.p + &s.p * &a - &s.p * &b * k + &q;
        let brief = fro(&res) / (fro(&q) + fro(&(a.transpose() * &s.p + &s.p * &a))).max(1.0);
        assert!(brief < 1e-10, "brief-style residual {brief:e}");
    }

    #[test]
    fn unstabilizable_pair_names_the_mode() {
        let a = mat(2, 2, &[1.0, 0.0, 0.0, -1.0]);
        let b = mat(2, 1, &[0.0, 1.0]);
        let error = failed(&a, &b, &DMatrix::identity(2, 2), &mat(1, 1, &[1.0]));
        match error {
            CareError::NotStabilizable { eigenvalue } => {
                assert!((eigenvalue.0 - 1.0).abs() < 1e-12 && eigenvalue.1.abs() < 1e-12);
            }
            other => panic!("expected NotStabilizable, got {other:?}"),
        }
        assert!(error.to_string().contains("λ = 1 "), "{error}");
    }

    #[test]
    fn unstabilizable_complex_and_defective_modes() {
        // An uncontrolled oscillator next to a controlled state.
        let a = mat(3, 3, &[0.0, 1.0, 0.0, -4.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
        let b = mat(3, 1, &[0.0, 0.0, 1.0]);
        match failed(&a, &b, &DMatrix::identity(3, 3), &mat(1, 1, &[1.0])) {
            CareError::NotStabilizable { eigenvalue } => {
                assert!(eigenvalue.0.abs() < 1e-12 && (eigenvalue.1 - 2.0).abs() < 1e-12);
            }
            other => panic!("expected NotStabilizable, got {other:?}"),
        }
        // A rotated Jordan block at 1 whose second state is unreachable.
        let (c, s) = (0.7_f64.cos(), 0.7_f64.sin());
        let u = mat(2, 2, &[c, -s, s, c]);
        let a = &u * mat(2, 2, &[1.0, 1.0, 0.0, 1.0]) * u.transpose();
        let b = &u * mat(2, 1, &[1.0, 0.0]);
        match failed(&a, &b, &DMatrix::identity(2, 2), &mat(1, 1, &[1.0])) {
            CareError::NotStabilizable { eigenvalue } => {
                assert!((eigenvalue.0 - 1.0).abs() < 1e-6 && eigenvalue.1.abs() < 1e-6);
            }
            other => panic!("expected NotStabilizable, got {other:?}"),
        }
    }

    #[test]
    fn imaginary_axis_hamiltonian_is_rejected() {
        let one = mat(1, 1, &[1.0]);
        // An integrator without state weight.
        match failed(&mat(1, 1, &[0.0]), &one, &mat(1, 1, &[0.0]), &one) {
            CareError::ImaginaryAxisEigenvalue { eigenvalue } => {
                assert!(eigenvalue.0.abs() < 1e-12 && eigenvalue.1.abs() < 1e-12);
            }
            other => panic!("expected ImaginaryAxisEigenvalue, got {other:?}"),
        }
        // An undamped oscillator without state weight: eigenvalues ±2i.
        let a = mat(2, 2, &[0.0, 1.0, -4.0, 0.0]);
        let b = mat(2, 1, &[0.0, 1.0]);
        match failed(&a, &b, &DMatrix::zeros(2, 2), &one) {
            CareError::ImaginaryAxisEigenvalue { eigenvalue } => {
                assert!(eigenvalue.0.abs() < 1e-6 && (eigenvalue.1 - 2.0).abs() < 1e-6);
            }
            other => panic!("expected ImaginaryAxisEigenvalue, got {other:?}"),
        }
        // The same unweighted oscillator next to a weighted stable mode, in rotated coordinates:
        // rounding splits the defective eigenvalue pair at 2i by ~√ε, which must still count as
        // on the axis.
        let (c1, s1, c2, s2) = (0.8_f64.cos(), 0.8_f64.sin(), 0.3_f64.cos(), 0.3_f64.sin());
        let u = mat(3, 3, &[c1, -s1, 0.0, s1, c1, 0.0, 0.0, 0.0, 1.0])
            * mat(3, 3, &[1.0, 0.0, 0.0, 0.0, c2, -s2, 0.0, s2, c2]);
        let a0 = mat(3, 3, &[0.0, 1.0, 0.0, -4.0, 0.0, 0.0, 0.0, 0.0, -1.0]);
        let b0 = mat(3, 1, &[0.0, 1.0, 1.0]);
        let q0 = mat(3, 3, &[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
        let rotated_q = symmetrize(&(&u * q0 * u.transpose()));
        match failed(&(&u * a0 * u.transpose()), &(&u * b0), &rotated_q, &one) {
            CareError::ImaginaryAxisEigenvalue { eigenvalue } => {
                assert!(eigenvalue.0.abs() < 1e-6 && (eigenvalue.1 - 2.0).abs() < 1e-6);
            }
            other => panic!("expected ImaginaryAxisEigenvalue, got {other:?}"),
        }
        // A double integrator weighting only the velocity: the position mode is unobservable.
        let a = mat(2, 2, &[0.0, 1.0, 0.0, 0.0]);
        let q = mat(2, 2, &[0.0, 0.0, 0.0, 1.0]);
        assert!(matches!(
            failed(&a, &b, &q, &one),
            CareError::ImaginaryAxisEigenvalue { .. }
        ));
    }

    #[test]
    fn invalid_r_is_rejected() {
        let a = mat(1, 1, &[1.0]);
        let b = mat(1, 1, &[1.0]);
        let q = mat(1, 1, &[1.0]);
        for r in [0.0, -1.0] {
            match failed(&a, &b, &q, &mat(1, 1, &[r])) {
                CareError::RNotPositiveDefinite { min_eigenvalue, .. } => {
                    assert_eq!(min_eigenvalue, r);
                }
                other => panic!("expected RNotPositiveDefinite, got {other:?}"),
            }
        }
        let a = DMatrix::identity(2, 2);
        let b = DMatrix::identity(2, 2);
        let q = DMatrix::identity(2, 2);
        let indefinite = mat(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        assert!(matches!(
            failed(&a, &b, &q, &indefinite),
            CareError::RNotPositiveDefinite { min_eigenvalue, .. } if (min_eigenvalue + 1.0).abs() < 1e-12
        ));
        let singular = mat(2, 2, &[1.0, 0.0, 0.0, 1e-20]);
        assert!(matches!(
            failed(&a, &b, &q, &singular),
            CareError::RNotPositiveDefinite { .. }
        ));
        let asymmetric = mat(2, 2, &[1.0, 0.5, 0.0, 1.0]);
        assert_eq!(
            failed(&a, &b, &q, &asymmetric),
            CareError::RNotSymmetric {
                row: 0,
                col: 1,
                difference: 0.5
            }
        );
    }

    #[test]
    fn invalid_q_is_rejected() {
        let a = DMatrix::identity(2, 2);
        let b = DMatrix::identity(2, 2);
        let r = DMatrix::identity(2, 2);
        let asymmetric = mat(2, 2, &[1.0, 0.0, 0.3, 1.0]);
        assert_eq!(
            failed(&a, &b, &asymmetric, &r),
            CareError::QNotSymmetric {
                row: 0,
                col: 1,
                difference: -0.3
            }
        );
        let indefinite = mat(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        match failed(&a, &b, &indefinite, &r) {
            CareError::QNotPositiveSemidefinite { min_eigenvalue } => {
                assert!((min_eigenvalue + 1.0).abs() < 1e-12);
            }
            other => panic!("expected QNotPositiveSemidefinite, got {other:?}"),
        }
        let negative = mat(2, 2, &[-1e-3, 0.0, 0.0, 1.0]);
        assert!(matches!(
            failed(&a, &b, &negative, &r),
            CareError::QNotPositiveSemidefinite { .. }
        ));
    }

    #[test]
    fn wrong_shapes_are_rejected() {
        let a = DMatrix::identity(2, 2);
        let b = mat(2, 1, &[0.0, 1.0]);
        let q = DMatrix::identity(2, 2);
        let r = mat(1, 1, &[1.0]);
        let mismatch = |matrix, expected, found| CareError::DimensionMismatch {
            matrix,
            expected,
            found,
        };
        assert_eq!(failed(&DMatrix::zeros(2, 3), &b, &q, &r), mismatch("A", (2, 2), (2, 3)));
        assert_eq!(failed(&a, &DMatrix::zeros(3, 1), &q, &r), mismatch("B", (2, 1), (3, 1)));
        assert_eq!(
            failed(&a, &b, &DMatrix::identity(3, 3), &r),
            mismatch("Q", (2, 2), (3, 3))
        );
        assert_eq!(
            failed(&a, &b, &q, &DMatrix::identity(2, 2)),
            mismatch("R", (1, 1), (2, 2))
        );
        assert_eq!(
            failed(&DMatrix::zeros(0, 0), &DMatrix::zeros(0, 1), &DMatrix::zeros(0, 0), &r),
            CareError::EmptySystem { states: 0, inputs: 1 }
        );
        assert_eq!(
            failed(&a, &DMatrix::zeros(2, 0), &q, &DMatrix::zeros(0, 0)),
            CareError::EmptySystem { states: 2, inputs: 0 }
        );
        let message = mismatch("B", (2, 1), (3, 1)).to_string();
        assert!(message.contains("B is 3×1 but must be 2×1"), "{message}");
    }

    #[test]
    fn non_finite_entries_are_rejected() {
        let a = DMatrix::identity(2, 2);
        let b = mat(2, 1, &[0.0, 1.0]);
        let q = DMatrix::identity(2, 2);
        let r = mat(1, 1, &[1.0]);
        let mut bad_a = a.clone();
        bad_a[(1, 0)] = f64::NAN;
        assert!(matches!(
            failed(&bad_a, &b, &q, &r),
            CareError::NonFinite {
                matrix: "A",
                row: 1,
                col: 0,
                ..
            }
        ));
        let mut bad_b = b.clone();
        bad_b[(0, 0)] = f64::INFINITY;
        assert!(matches!(
            failed(&a, &bad_b, &q, &r),
            CareError::NonFinite {
                matrix: "B",
                row: 0,
                col: 0,
                ..
            }
        ));
        let mut bad_q = q.clone();
        bad_q[(1, 1)] = f64::NEG_INFINITY;
        assert!(matches!(
            failed(&a, &b, &bad_q, &r),
            CareError::NonFinite {
                matrix: "Q",
                row: 1,
                col: 1,
                ..
            }
        ));
        assert!(matches!(
            failed(&a, &b, &q, &mat(1, 1, &[f64::NAN])),
            CareError::NonFinite {
                matrix: "R",
                row: 0,
                col: 0,
                ..
            }
        ));
    }

    #[test]
    fn extreme_finite_inputs_never_panic() {
        let big = f64::MAX / 4.0;
        let tiny = f64::MIN_POSITIVE;
        let cases = [
            (
                mat(1, 1, &[big]),
                mat(1, 1, &[1.0]),
                mat(1, 1, &[1.0]),
                mat(1, 1, &[1.0]),
            ),
            (
                mat(1, 1, &[1.0]),
                mat(1, 1, &[big]),
                mat(1, 1, &[1.0]),
                mat(1, 1, &[tiny]),
            ),
            (
                mat(1, 1, &[1.0]),
                mat(1, 1, &[tiny]),
                mat(1, 1, &[big]),
                mat(1, 1, &[big]),
            ),
            (
                mat(1, 1, &[-tiny]),
                mat(1, 1, &[tiny]),
                mat(1, 1, &[tiny]),
                mat(1, 1, &[1.0]),
            ),
            (
                mat(2, 2, &[big, -big, big, big]),
                mat(2, 1, &[1.0, tiny]),
                mat(2, 2, &[big, 0.0, 0.0, tiny]),
                mat(1, 1, &[1.0]),
            ),
            (
                mat(2, 2, &[1e150, 1e-150, -1e-150, 1e150]),
                mat(2, 2, &[1e150, 0.0, 0.0, 1e-150]),
                mat(2, 2, &[1e300, 0.0, 0.0, 1e-300]),
                mat(2, 2, &[1e-300, 0.0, 0.0, 1e300]),
            ),
            (
                DMatrix::zeros(3, 3),
                DMatrix::zeros(3, 1),
                DMatrix::zeros(3, 3),
                mat(1, 1, &[1.0]),
            ),
        ];
        for (a, b, q, r) in &cases {
            if let Ok(s) = solve_care(a, b, q, r) {
                assert!(s.residual.is_finite() && all_finite(&s.p));
                assert!(s.closed_loop_eigenvalues.iter().all(|&(re, _)| re < 0.0));
            }
        }
        // The double integrator with time sped up by t (A, B, Q, R → tA, tB, tQ, tR leaves P
        // alone) and cost scaled by c (Q, R → cQ, cR scales P by c): P = c·[[√3, 1], [1, √3]],
        // with G = 2⁷⁰⁰ and P ~ 2⁻³⁰⁰.
        let (t, c) = (2.0_f64.powi(400), 2.0_f64.powi(-300));
        let a = mat(2, 2, &[0.0, t, 0.0, 0.0]);
        let b = mat(2, 1, &[0.0, t]);
        let q = DMatrix::identity(2, 2) * (t * c);
        let r = mat(1, 1, &[t * c]);
        let s = solved(&a, &b, &q, &r);
        let sqrt3 = 3.0_f64.sqrt();
        assert!(relative_error(&(&s.p / c), &mat(2, 2, &[sqrt3, 1.0, 1.0, sqrt3])) < 1e-12);
    }

    #[test]
    fn lyapunov_solvers_agree() {
        let mut state = 99;
        for n in [1, 3, 6] {
            let m = DMatrix::from_fn(n, n, |_, _| next(&mut state));
            let a = &m - DMatrix::identity(n, n) * (fro(&m) + 1.0);
            let mc = DMatrix::from_fn(n, n, |_, _| next(&mut state));
            let c = &mc * mc.transpose();
            let x_kron = lyapunov_kronecker(&a, &c).unwrap_or_else(|| panic!("Kronecker solve"));
            let x_sign = lyapunov_sign(&a, &c).unwrap_or_else(|| panic!("sign solve"));
            for x in [&x_kron, &x_sign] {
                let res = a.transpose() * x + x * &a + &c;
                assert!(fro(&res) < 1e-12 * (fro(&c) + 2.0 * fro(&(a.transpose() * x))));
            }
            assert!(relative_error(&x_sign, &x_kron) < 1e-10);
        }
    }

    #[test]
    fn eigenvalues_of_awkward_matrices() {
        // A cyclic permutation (eigenvalues: the cube roots of unity).
        let cyclic = mat(3, 3, &[0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0]);
        let mut eig = eigenvalues(&cyclic).unwrap_or_else(|| panic!("eigenvalues"));
        eig.sort_by(|x, y| x.1.total_cmp(&y.1));
        let h = 3.0_f64.sqrt() / 2.0;
        for (got, want) in eig.iter().zip([(-0.5, -h), (1.0, 0.0), (-0.5, h)]) {
            assert!((got.0 - want.0).abs() < 1e-12 && (got.1 - want.1).abs() < 1e-12);
        }
        // The similarity used when the QR algorithm stalls is an orthogonal involution.
        let reflector = householder_reflector(3, 2);
        assert!(fro(&(&reflector * &reflector - DMatrix::identity(3, 3))) < 1e-14);
        // A 2×2 block with a positive discriminant left by the QR algorithm.
        let eig = quasi_triangular_eigenvalues(&mat(2, 2, &[1.0, 2.0, 3.0, 1.0]));
        let six = 6.0_f64.sqrt();
        assert!((eig[0].0 - (1.0 + six)).abs() < 1e-12 && eig[0].1 == 0.0);
        assert!((eig[1].0 - (1.0 - six)).abs() < 1e-12 && eig[1].1 == 0.0);
    }

    #[test]
    fn error_messages_say_what_and_what_to_do() {
        let cases = [
            (
                CareError::NotStabilizable { eigenvalue: (0.5, 2.0) },
                ["0.5 ± 2i", "actuator"],
            ),
            (
                CareError::ImaginaryAxisEigenvalue { eigenvalue: (0.0, 1.0) },
                ["0 ± 1i", "weight in Q"],
            ),
            (
                CareError::QNotPositiveSemidefinite { min_eigenvalue: -2.5 },
                ["-2.5", "Q ⪰ 0"],
            ),
            (
                CareError::RNotPositiveDefinite {
                    min_eigenvalue: 0.0,
                    max_eigenvalue: 1.0,
                },
                ["from 0 to 1", "strictly positive"],
            ),
            (
                CareError::NotConverged {
                    stage: "matrix sign iteration",
                    iterations: 100,
                    measure: 1e-3,
                },
                ["matrix sign iteration", "rescale"],
            ),
            (
                CareError::NotStabilizing {
                    eigenvalue: (1e-9, 0.0),
                },
                ["1.000000e-9", "increase the weight"],
            ),
            (
                CareError::NonFinite {
                    matrix: "Q",
                    row: 1,
                    col: 2,
                    value: f64::NAN,
                },
                ["Q[1, 2]", "NaN"],
            ),
        ];
        for (error, needles) in cases {
            let message = error.to_string();
            for needle in needles {
                assert!(message.contains(needle), "{message:?} lacks {needle:?}");
            }
        }
    }
}
