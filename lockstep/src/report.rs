//! Files a run leaves behind: the CSV time series, the plots and `summary.json`.

use crate::sim::{CSV_COLUMNS, SimRow, SimRun};
use anyhow::Context;
use std::path::{Path, PathBuf};
use twip_controller::Design;
use twip_monitor::{CsvWriter, Panel, Series, render_png};

/// Pixel size of one plot panel.
pub const PANEL_PX: (u32, u32) = (900, 420);

/// Writes `<dir>/<stem>.csv`, `<dir>/<stem>.png` and `<dir>/summary.json` for `run`.
pub fn write_sim_outputs(run: &SimRun, dir: &Path, stem: &str) -> anyhow::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create output folder {}", dir.display()))?;
    let csv_path = dir.join(format!("{stem}.csv"));
    let mut csv = CsvWriter::create(&csv_path, &CSV_COLUMNS)?;
    for row in &run.rows {
        csv.write_row(&row.values())?;
    }
    csv.finish()?;
    let png_path = dir.join(format!("{stem}.png"));
    render_png(&png_path, &run_panels(&run.rows), 2, PANEL_PX)?;
    let summary_path = dir.join("summary.json");
    std::fs::write(&summary_path, serde_json::to_string_pretty(&run.summary)? + "\n")
        .with_context(|| format!("cannot write {}", summary_path.display()))?;
    Ok(vec![csv_path, png_path, summary_path])
}

/// A series of one column of `rows` against time.
pub fn series(label: &str, rows: &[SimRow], value: impl Fn(&SimRow) -> f64) -> Series {
    Series::new(label, rows.iter().map(|r| (r.t_s, value(r))))
}

/// The six panels of a run: φ, x with x̄, φ̇, ẋ, u with u0, s.
pub fn run_panels(rows: &[SimRow]) -> Vec<Panel> {
    let t = "t [s]";
    vec![
        Panel::new("Tilt angle φ", t, "φ [rad]").with_series(series("φ", rows, |r| r.state[0])),
        Panel::new("Displacement x and target", t, "x [m]")
            .with_series(series("x", rows, |r| r.state[2]))
            .with_series(series("target", rows, |r| r.x_target_m)),
        Panel::new("Tilt rate dφ/dt", t, "dφ/dt [rad/s]").with_series(series("dφ/dt", rows, |r| r.state[1])),
        Panel::new("Velocity dx/dt", t, "dx/dt [m/s]").with_series(series("dx/dt", rows, |r| r.state[3])),
        Panel::new("Torque command", t, "u [N·m]")
            .with_series(series("u = u0 + u1", rows, |r| r.u))
            .with_series(series("u0 (optimal)", rows, |r| r.u0)),
        Panel::new("Sliding functional s (eq. 17)", t, "s").with_series(series("s", rows, |r| r.s)),
    ]
}

/// The design as a human-readable block of text.
pub fn design_text(d: &Design) -> String {
    let mut out = String::new();
    let row = |v: &[f64]| v.iter().map(|x| format!("{x:>12.5}")).collect::<Vec<_>>().join(" ");
    let matrix = |out: &mut String, name: &str, m: &nalgebra::Matrix4<f64>| {
        out.push_str(&format!("{name}:\n"));
        for i in 0..4 {
            let r: Vec<f64> = (0..4).map(|j| m[(i, j)]).collect();
            out.push_str(&format!("  {}\n", row(&r)));
        }
    };
    matrix(&mut out, "A (eq. 4)", &d.linear.a);
    out.push_str(&format!("B (eq. 4):\n  {}\n", row(d.linear.b.as_slice())));
    out.push_str(&format!(
        "B0 = e^(-Aτ)B, τ = {} s:\n  {}\n",
        d.params.delay_s,
        row(d.b0.as_slice())
    ));
    matrix(&mut out, "P_z (eq. 15, t_f = ∞)", &d.pz);
    out.push_str(&format!("K = R⁻¹B0ᵀP_z:\n  {}\n", row(d.gain.as_slice())));
    out.push_str("b_z(t) = (c2 t² + c1 t + c0) e^(-αt) (eq. 16):\n");
    for (i, [c2, c1, c0]) in d.bz_coeffs_printed_order().iter().enumerate() {
        out.push_str(&format!(
            "  b_z{}: ({c2:.5} t² {c1:+.5} t {c0:+.5}) e^(-{}t)\n",
            i + 1,
            d.bz.rate
        ));
    }
    out.push_str(&format!(
        "G B0 = {:.6}, ‖G e^(-Aτ)‖ = {:.6}, switching gain (eq. 19) = {:.6} N·m\n",
        d.g_b0, d.g_exp_neg_a_tau_norm, d.switching_gain
    ));
    let eig: Vec<String> = d
        .closed_loop_eigenvalues
        .iter()
        .map(|(re, im)| {
            if *im == 0.0 {
                format!("{re:.4}")
            } else {
                format!("{re:.4}{im:+.4}i")
            }
        })
        .collect();
    out.push_str(&format!("closed-loop eigenvalues: {}\n", eig.join(", ")));
    out.push_str(&format!("Riccati relative residual: {:.3e}\n", d.riccati_residual));
    out
}

/// The design as JSON (keys `a`, `b`, `b0`, `pz`, `k`, `bz_coeffs`, `switching_gain`, ...).
pub fn design_json(d: &Design) -> serde_json::Value {
    let rows =
        |m: &nalgebra::Matrix4<f64>| -> Vec<Vec<f64>> { (0..4).map(|i| (0..4).map(|j| m[(i, j)]).collect()).collect() };
    serde_json::json!({
        "a": rows(&d.linear.a),
        "b": d.linear.b.as_slice(),
        "b0": d.b0.as_slice(),
        "q_tilde": rows(&d.q_tilde),
        "pz": rows(&d.pz),
        "k": d.gain.as_slice(),
        "bz_coeffs": d.bz_coeffs_printed_order(),
        "bz_rate": d.bz.rate,
        "g_b0": d.g_b0,
        "g_exp_neg_a_tau_norm": d.g_exp_neg_a_tau_norm,
        "switching_gain": d.switching_gain,
        "closed_loop_eigenvalues": d.closed_loop_eigenvalues,
        "riccati_residual": d.riccati_residual,
        "design_delay_s": d.params.delay_s,
    })
}
