//! The numbers the paper prints in Sect. 4, as printed: the reference the design is checked
//! against (unit tests here, and the `twip-rig paper` table).

/// A row 2 and row 4, first column: 140/27 and −80/27.
pub const A21_A41: [f64; 2] = [140.0 / 27.0, -80.0 / 27.0];

/// B = [0, −23/108, 0, 11/27]ᵀ.
pub const B: [f64; 4] = [0.0, -23.0 / 108.0, 0.0, 11.0 / 27.0];

/// B0 = e^(−Aτ)B, printed to 4 decimals.
pub const B0: [f64; 4] = [0.0021, -0.2130, -0.0041, 0.4074];

/// P_z, the solution of eq. (15) with t_f = ∞ (printed to 5 significant digits).
#[rustfmt::skip]
pub const PZ: [[f64; 4]; 4] = [
    [4810.8, 1570.3, 125.33, 418.37],
    [1570.3, 910.00, 90.053, 330.89],
    [125.33, 90.053, 20.233, 41.141],
    [418.37, 330.89, 41.141, 148.96],
];

/// b_z(t) = (c2 t² + c1 t + c0) e^(−0.5t): one row [c2, c1, c0] per component.
#[rustfmt::skip]
pub const BZ: [[f64; 3]; 4] = [
    [115.18, -3003.9, 7208.4],
    [95.057, -2468.5, 5824.0],
    [8.4867, -228.80, 618.51],
    [42.604, -1106.8, 2615.4],
];

/// The bound on the tilt angle over the whole motion (Fig. 2), rad.
pub const TILT_BOUND_RAD: f64 = 0.13;
