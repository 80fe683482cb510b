//! An external controller written against the ABI only (docs/external-controller.md): a
//! discrete-time LQR on the linear model of eq. (4), u = −K (X − X̄), computed here from the
//! paper's Table 1 and the weights of Sect. 4, with no code of the rig's but the client.
//!
//! ```text
//! cargo build --release --example external_lqr
//! cargo run --release -- launch --set controller.law=\"external\" \
//!     --set 'controller.external.command=["target/release/examples/external_lqr"]'
//! ```
//!
//! With `--predict` it feeds back the state predicted at the command's acting instant
//! (the rig's own predictor, offered by the client), which bridges the input delay.

use nalgebra::{Matrix4, Vector4};
use twip_client::{ExternalState, IssuedCommand, Predictor, run_controller};

/// A and B of eq. (4) for Table 1 (M = 8, M_w = 4, l = 1, r = 0.25, g = 10, I_B = 12, I_w = 0.125).
fn model() -> (Matrix4<f64>, Vector4<f64>) {
    #[rustfmt::skip]
    let a = Matrix4::new(
        0.0, 1.0, 0.0, 0.0,
        140.0 / 27.0, 0.0, 0.0, 0.0,
        0.0, 0.0, 0.0, 1.0,
        -80.0 / 27.0, 0.0, 0.0, 0.0,
    );
    (a, Vector4::new(0.0, -23.0 / 108.0, 0.0, 11.0 / 27.0))
}

/// The LQR gain of the zero-order-hold discretization with period `h`, for Q = diag(q), R = r:
/// the discrete Riccati equation iterated to its fixed point.
fn lqr_gain(h: f64, q: [f64; 4], r: f64) -> [f64; 4] {
    let (a, b) = model();
    // [A B; 0 0] exponentiated gives Ad and Bd in one matrix exponential.
    let mut m = nalgebra::Matrix5::zeros();
    m.fixed_view_mut::<4, 4>(0, 0).copy_from(&(a * h));
    m.fixed_view_mut::<4, 1>(0, 4).copy_from(&(b * h));
    let e = m.exp();
    let (ad, bd) = (
        e.fixed_view::<4, 4>(0, 0).into_owned(),
        e.fixed_view::<4, 1>(0, 4).into_owned(),
    );
    let q = Matrix4::from_diagonal(&Vector4::from(q));
    let mut p = q;
    let mut k = nalgebra::RowVector4::zeros();
    for _ in 0..200_000 {
        let s = r + (bd.transpose() * p * bd)[0];
        k = (bd.transpose() * p * ad) / s;
        let next = q + ad.transpose() * p * (ad - bd * k);
        let change = (next - p).norm() / next.norm();
        p = next;
        if change < 1e-13 {
            break;
        }
    }
    [k[0], k[1], k[2], k[3]]
}

/// The largest position error the law acts on, m.
const POSITION_ERROR_M: f64 = 1.0;
/// The largest velocity error the law acts on, m/s.
const VELOCITY_ERROR_M_S: f64 = 1.0;

fn main() {
    let predict = std::env::args().any(|a| a == "--predict");
    let mut gain = None;
    let mut predictor: Option<Predictor> = None;
    let result = run_controller(|s: &ExternalState| {
        let k = *gain.get_or_insert_with(|| lqr_gain(s.period_ns as f64 * 1e-9, [10_000.0, 0.0, 5.0, 0.0], 1.0));
        let mut x = Vector4::from(s.state);
        if predict {
            let (a, b) = model();
            let p = predictor.get_or_insert_with(|| Predictor::new(a, b, s.design_delay_ns, 1024));
            x = p.predict(&x, s.sampled_ns, s.issued_ns + s.design_delay_ns).state;
        }
        // The target runs off at 20 m/s, far faster than the pendulum can follow (the paper's
        // law has a feed-forward for it, eq. 14): the error is bounded to what the linear
        // design can take without saturating, so the law tracks what it can and stays upright.
        let mut error = [0.0; 4];
        for i in 0..4 {
            error[i] = x[i] - s.target[i];
        }
        error[2] = error[2].clamp(-POSITION_ERROR_M, POSITION_ERROR_M);
        error[3] = error[3].clamp(-VELOCITY_ERROR_M_S, VELOCITY_ERROR_M_S);
        let u: f64 = -(0..4).map(|i| k[i] * error[i]).sum::<f64>();
        let u = u.clamp(-s.torque_limit_nm, s.torque_limit_nm);
        if let Some(p) = predictor.as_mut() {
            p.record(IssuedCommand {
                issued_ns: s.issued_ns,
                torque_nm: u,
            });
        }
        u
    });
    match result {
        Ok(summary) => eprintln!("external_lqr: answered {} states", summary.answered),
        Err(e) => {
            eprintln!("external_lqr: {e}");
            std::process::exit(1);
        }
    }
}
