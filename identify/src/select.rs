//! Which keys a run separates: a greedy subset selection on the Fisher information.
//!
//! Eq. (2) sees the five `[plant.params]` keys only through three combinations (with r and g
//! fixed): m11 = M l² + I_B, m12 = M l (gravity's M g l = g m12) and m22 = M_w + M + I_w / r².
//! So at most three of the five can be fitted, and which three is a choice, not a property of
//! the data. The keys are taken in an order of preference ([`crate::keys::DEFAULT_KEYS`]); a key
//! is accepted when the part of its sensitivity that the keys accepted before it (and the
//! segments' initial states) cannot explain is at least [`MIN_SEPARATION`] of the whole: that is
//! the information's Schur complement d² = S_kk − S_kA S_AA⁻¹ S_Ak against S_kk.

use crate::keys::ParamKey;
use nalgebra::{DMatrix, DVector};

/// The least share of a key's sensitivity not explained by the keys before it (1 %: a
/// collinearity index of 100).
pub const MIN_SEPARATION: f64 = 0.01;

/// The least RMS effect, in units of the channels' spread, of doubling a key for it to count as
/// seen at all.
pub const MIN_EFFECT: f64 = 1e-6;

/// What the selection decided for one key.
#[derive(Clone, Debug, PartialEq)]
pub enum Verdict {
    /// Fitted.
    Fitted,
    /// The run does not move it: changing it leaves the simulated states alike.
    NoEffect,
    /// Its effect is (within [`MIN_SEPARATION`]) that of these keys fitted before it.
    NotSeparable {
        /// The fitted keys that stand in for it.
        from: Vec<ParamKey>,
        /// The share of its sensitivity they leave unexplained.
        separation: f64,
    },
}

/// The verdict on each of `keys` (the columns of `information`, in preference order) for a
/// fit with `rows` residuals.
pub fn select(keys: &[ParamKey], information: &DMatrix<f64>, rows: usize) -> Vec<Verdict> {
    let mut accepted: Vec<usize> = Vec::new();
    let mut verdicts = Vec::with_capacity(keys.len());
    for k in 0..keys.len() {
        let skk = information[(k, k)];
        if !(skk.is_finite() && (skk / rows.max(1) as f64).sqrt() >= MIN_EFFECT) {
            verdicts.push(Verdict::NoEffect);
            continue;
        }
        let (d2, coefficients) = if accepted.is_empty() {
            (skk, DVector::zeros(0))
        } else {
            let a = DMatrix::from_fn(accepted.len(), accepted.len(), |i, j| {
                information[(accepted[i], accepted[j])]
            });
            let b = DVector::from_fn(accepted.len(), |i, _| information[(accepted[i], k)]);
            match a.cholesky() {
                Some(ch) => {
                    let c = ch.solve(&b);
                    (skk - b.dot(&c), c)
                }
                None => (0.0, DVector::zeros(accepted.len())),
            }
        };
        let separation = (d2.max(0.0) / skk).sqrt();
        if separation >= MIN_SEPARATION {
            accepted.push(k);
            verdicts.push(Verdict::Fitted);
        } else {
            let from = accepted
                .iter()
                .zip(coefficients.iter())
                .filter(|&(&i, c)| c.abs() > 1e-3 && keys[i].is_model_param())
                .map(|(&i, _)| keys[i])
                .collect();
            verdicts.push(Verdict::NotSeparable { from, separation });
        }
    }
    verdicts
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_column_in_the_span_of_earlier_ones_is_not_separable() {
        // Columns a, b, a + 2b, and a zero one: the third is refused naming a and b.
        let cols = [[1.0, 0.0, 1.0, 2.0], [0.0, 1.0, 1.0, 0.0]];
        let j = DMatrix::from_fn(4, 4, |r, c| match c {
            0 | 1 => cols[c][r],
            2 => cols[0][r] + 2.0 * cols[1][r],
            _ => 0.0,
        });
        let info = j.transpose() * &j;
        let keys = [
            ParamKey::ComHeight,
            ParamKey::BodyInertia,
            ParamKey::BodyMass,
            ParamKey::WheelMass,
        ];
        let v = select(&keys, &info, 4);
        assert_eq!(v[0], Verdict::Fitted);
        assert_eq!(v[1], Verdict::Fitted);
        assert!(
            matches!(&v[2], Verdict::NotSeparable { from, separation } if from.len() == 2 && *separation < 1e-6),
            "{:?}",
            v[2]
        );
        assert_eq!(v[3], Verdict::NoEffect);
    }
}
