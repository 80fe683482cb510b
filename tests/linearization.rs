//! Two independent derivations of the linear model Ẋ = A X + B u of eq. (4) agree: the
//! controller's closed forms of eq. (3) (`twip_controller::linearization`) and the plant's own
//! equations (`twip_plant::dynamics`: its linear mode, and the Jacobian of its nonlinear mode at
//! the upright equilibrium). The two crates share no code but the parameters.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

use twip_controller::linearization::LinearModel;
use twip_plant::{Dynamics, PlantMode};
use twip_shared_types::{ModelParams, StateVector};

/// The paper's Table 1 and physical variations of it (heavier wheels, a taller and lighter
/// body, a small robot), each positive.
fn parameter_sets() -> Vec<ModelParams> {
    let paper = ModelParams::paper();
    vec![
        paper,
        ModelParams {
            wheel_mass_kg: paper.wheel_mass_kg * 3.0,
            wheel_inertia_kg_m2: paper.wheel_inertia_kg_m2 * 2.5,
            ..paper
        },
        ModelParams {
            body_mass_kg: paper.body_mass_kg * 0.6,
            com_height_m: paper.com_height_m * 1.7,
            body_inertia_kg_m2: paper.body_inertia_kg_m2 * 1.3,
            ..paper
        },
        ModelParams {
            body_mass_kg: 1.2,
            wheel_mass_kg: 0.08,
            com_height_m: 0.09,
            wheel_radius_m: 0.035,
            body_inertia_kg_m2: 0.004,
            wheel_inertia_kg_m2: 5e-5,
            ..paper
        },
    ]
}

fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * a.abs().max(b.abs()).max(1e-12)
}

fn unit(i: usize) -> StateVector {
    let mut x = [0.0; 4];
    x[i] = 1.0;
    x
}

#[test]
fn the_plants_linear_mode_is_the_controllers_eq_3_linearization() {
    for params in parameter_sets() {
        let lin = LinearModel::from_params(&params);
        let plant = Dynamics::new(&params, PlantMode::Linear);
        for j in 0..4 {
            let column = plant.derivative(&unit(j), 0.0, 0.0);
            for (i, &value) in column.iter().enumerate() {
                assert!(
                    close(value, lin.a[(i, j)], 1e-12),
                    "A[{i}][{j}]: plant {value} vs eq. (3) {} ({params:?})",
                    lin.a[(i, j)]
                );
            }
        }
        let b = plant.derivative(&[0.0; 4], 1.0, 0.0);
        for (i, &value) in b.iter().enumerate() {
            assert!(
                close(value, lin.b[i], 1e-12),
                "B[{i}]: plant {value} vs eq. (3) {} ({params:?})",
                lin.b[i]
            );
        }
    }
}

#[test]
fn the_nonlinear_plants_jacobian_at_upright_is_a_and_b() {
    // Central differences of eq. (2) at X = 0, u = 0: exact to O(h²) for the smooth terms.
    let h = 1e-6;
    for params in parameter_sets() {
        let lin = LinearModel::from_params(&params);
        let plant = Dynamics::new(&params, PlantMode::Nonlinear);
        for j in 0..4 {
            let plus = plant.derivative(&unit(j).map(|v| v * h), 0.0, 0.0);
            let minus = plant.derivative(&unit(j).map(|v| -v * h), 0.0, 0.0);
            for i in 0..4 {
                let d = (plus[i] - minus[i]) / (2.0 * h);
                assert!(
                    (d - lin.a[(i, j)]).abs() <= 1e-6 * lin.a.amax().max(1.0),
                    "∂f{i}/∂x{j}: {d} vs A {} ({params:?})",
                    lin.a[(i, j)]
                );
            }
        }
        let plus = plant.derivative(&[0.0; 4], h, 0.0);
        let minus = plant.derivative(&[0.0; 4], -h, 0.0);
        for i in 0..4 {
            let d = (plus[i] - minus[i]) / (2.0 * h);
            assert!(
                (d - lin.b[i]).abs() <= 1e-6 * lin.b.amax().max(1e-3),
                "∂f{i}/∂u: {d} vs B {}",
                lin.b[i]
            );
        }
    }
}
