//! `twip-rig paper`: the paper's Sect. 4 reproduced, number by number and figure by figure.
//!
//! The printed numbers (A, B, B0, P_z, b_z) come from the design; the claims about the motion
//! (Figs. 2–7) from lockstep runs of the configured scenario and four variants of it: Ω = 0.02 Hz,
//! no disturbance (nominal), τ = 0.015 s in the plant with the design kept at its delay, and
//! τ = 0.015 s with the design redone for it. Each becomes a row with a stated criterion.

pub mod delay_study;

use anyhow::Context;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use twip_config::Scenario;
use twip_controller::{Design, printed};
use twip_lockstep::report::{PANEL_PX, series};
use twip_lockstep::sim::{self, SimRow, SimRun};
use twip_monitor::{Panel, render_png};

/// One row of the reproduction table.
#[derive(Clone, Debug, PartialEq)]
pub struct Row {
    /// What is compared.
    pub quantity: String,
    /// The paper's printed value or claim.
    pub paper: String,
    /// The rig's value.
    pub rig: String,
    /// The pass criterion.
    pub criterion: String,
    /// Pass or fail; `None` for a row that only informs.
    pub pass: Option<bool>,
}

/// What [`reproduce`] produced.
#[derive(Clone, Debug)]
pub struct Outcome {
    /// The rows.
    pub rows: Vec<Row>,
    /// The table as markdown (also written to `paper.md`).
    pub markdown: String,
    /// Where the table went.
    pub table_path: PathBuf,
    /// The figures written.
    pub figures: Vec<PathBuf>,
    /// True when no row failed.
    pub all_passed: bool,
}

/// The runs the table and figures are made from.
struct Runs {
    omega_200: SimRun,
    omega_002: SimRun,
    nominal: SimRun,
    delay_mismatch: SimRun,
    delay_redesigned: SimRun,
}

/// Delay of the paper's Fig. 6 case, s.
const LONG_DELAY_S: f64 = 0.015;

/// Runs everything, writes `paper.md` and the figures into `out_dir`.
pub fn reproduce(base: &Scenario, out_dir: &Path) -> anyhow::Result<Outcome> {
    std::fs::create_dir_all(out_dir).with_context(|| format!("cannot create {}", out_dir.display()))?;
    let design = Design::new(base.design).context("the configured design has no solution")?;
    let runs = run_all(base)?;
    let mut rows = table_rows(&design, &runs, base);
    let study = delay_study::study(base)?;
    rows.extend(delay_study::paper_rows(&study));
    let figures = write_figures(&runs, out_dir)?;
    let all_passed = rows.iter().all(|r| r.pass != Some(false));
    let mut markdown = markdown(&rows, base);
    markdown.push_str("\n## Measured delay (the rows beyond the paper, in full)\n\n");
    markdown.push_str(&delay_study::markdown_table(&study));
    let table_path = out_dir.join("paper.md");
    std::fs::write(&table_path, &markdown).with_context(|| format!("cannot write {}", table_path.display()))?;
    Ok(Outcome {
        rows,
        markdown,
        table_path,
        figures,
        all_passed,
    })
}

fn run_all(base: &Scenario) -> anyhow::Result<Runs> {
    let variant = |sets: &[&str]| -> anyhow::Result<Scenario> {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        Ok(base.with_overrides(&sets)?)
    };
    let long = format!("plant.input_delay_s={LONG_DELAY_S}");
    let long_design = format!("controller.design_delay_s={LONG_DELAY_S}");
    let scenarios = [
        variant(&["plant.disturbance.omega_hz=200"])?,
        variant(&["plant.disturbance.omega_hz=0.02"])?,
        variant(&["plant.disturbance.f=[0.0, 0.0, 0.0]"])?,
        variant(&["plant.disturbance.omega_hz=200", &long])?,
        variant(&["plant.disturbance.omega_hz=200", &long, &long_design])?,
    ];
    // Two cores here: run the five scenarios on two threads.
    let results: Vec<anyhow::Result<SimRun>> = std::thread::scope(|scope| {
        let (first, second) = scenarios.split_at(3);
        let other = scope.spawn(|| second.iter().map(|s| Ok(sim::run(s)?)).collect::<Vec<_>>());
        let mut mine: Vec<anyhow::Result<SimRun>> = first.iter().map(|s| Ok(sim::run(s)?)).collect();
        match other.join() {
            Ok(rest) => mine.extend(rest),
            Err(_) => mine.push(Err(anyhow::anyhow!("a simulation thread panicked"))),
        }
        mine
    });
    let mut it = results.into_iter();
    let mut next = || it.next().unwrap_or_else(|| Err(anyhow::anyhow!("missing run")));
    Ok(Runs {
        omega_200: next()?,
        omega_002: next()?,
        nominal: next()?,
        delay_mismatch: next()?,
        delay_redesigned: next()?,
    })
}

fn max_relative_deviation(pairs: impl Iterator<Item = (f64, f64)>) -> f64 {
    pairs
        .map(|(got, printed)| (got - printed).abs() / printed.abs())
        .fold(0.0, f64::max)
}

fn relative_difference(a: f64, b: f64) -> f64 {
    (a - b).abs() / a.abs().max(b.abs())
}

fn table_rows(d: &Design, runs: &Runs, base: &Scenario) -> Vec<Row> {
    let mut rows = Vec::new();
    let mut push = |quantity: &str, paper: String, rig: String, criterion: &str, pass: Option<bool>| {
        rows.push(Row {
            quantity: quantity.into(),
            paper,
            rig,
            criterion: criterion.into(),
            pass,
        })
    };
    let a21 = d.linear.a[(1, 0)];
    let a41 = d.linear.a[(3, 0)];
    push(
        "A, row 2 and row 4 (first column)",
        "140/27, −80/27".into(),
        format!("{a21:.12}, {a41:.12}"),
        "relative error < 1e-12",
        Some(max_relative_deviation([(a21, printed::A21_A41[0]), (a41, printed::A21_A41[1])].into_iter()) < 1e-12),
    );
    let b = d.linear.b;
    push(
        "B",
        "[0, −23/108, 0, 11/27]ᵀ".into(),
        format!("[{}, {:.12}, {}, {:.12}]ᵀ", b[0], b[1], b[2], b[3]),
        "zeros exact, others relative error < 1e-12",
        Some(
            b[0] == 0.0
                && b[2] == 0.0
                && max_relative_deviation([(b[1], printed::B[1]), (b[3], printed::B[3])].into_iter()) < 1e-12,
        ),
    );
    let printed_b0 = printed::B0;
    push(
        "B0 = e^(−Aτ)B",
        "[0.0021, −0.2130, −0.0041, 0.4074]ᵀ".into(),
        format!("[{:.6}, {:.6}, {:.6}, {:.6}]ᵀ", d.b0[0], d.b0[1], d.b0[2], d.b0[3]),
        "equal to 4 decimals (|Δ| ≤ 5e-5)",
        Some((0..4).all(|i| (d.b0[i] - printed_b0[i]).abs() <= 0.5e-4)),
    );
    let printed_pz = printed::PZ;
    let pz_dev = max_relative_deviation((0..16).map(|k| (d.pz[(k / 4, k % 4)], printed_pz[k / 4][k % 4])));
    push(
        "P_z (eq. 15, t_f = ∞): all 16 entries",
        "row 1: 4810.8 1570.3 125.33 418.37 …".into(),
        format!(
            "row 1: {:.1} {:.1} {:.2} {:.2} …; max relative deviation {:.2e}; residual {:.1e}",
            d.pz[(0, 0)],
            d.pz[(0, 1)],
            d.pz[(0, 2)],
            d.pz[(0, 3)],
            pz_dev,
            d.riccati_residual
        ),
        "every entry within 0.01 %",
        Some(pz_dev < 1e-4),
    );
    let printed_bz = printed::BZ;
    let got_bz = d.bz_coeffs_printed_order();
    let bz_dev = max_relative_deviation((0..12).map(|k| (got_bz[k / 3][k % 3], printed_bz[k / 3][k % 3])));
    push(
        "b_z(t) coefficients (eq. 16, σ(t + τ) as written)",
        "b_z1 = (115.18t² − 3003.9t + 7208.4)e^(−0.5t) …".into(),
        format!(
            "b_z1 = ({:.2}t² − {:.1}t + {:.1})e^(−{}t) …; max relative deviation {:.2} %",
            got_bz[0][0],
            -got_bz[0][1],
            got_bz[0][2],
            d.bz.rate,
            100.0 * bz_dev
        ),
        "every coefficient within 1 %",
        Some(bz_dev < 0.01),
    );
    for (label, run) in [("Ω = 200 Hz", &runs.omega_200), ("Ω = 0.02 Hz", &runs.omega_002)] {
        push(
            &format!("max |φ| over the motion, {label} (Fig. 2)"),
            "< 0.13 rad".into(),
            format!("{:.4} rad", run.summary.phi_max_rad),
            "max |φ| < 0.13 rad and no fall",
            Some(run.summary.phi_max_rad < printed::TILT_BOUND_RAD && !run.summary.fell),
        );
    }
    let s = &runs.omega_200.summary;
    push(
        "travel s (Fig. 3)",
        "about 3.2 m forward".into(),
        format!("{:.3} m at t = {:.2} s", s.x_peak_m, s.t_x_peak_s),
        "3.1 m ≤ max x ≤ 3.4 m",
        Some((3.1..=3.4).contains(&s.x_peak_m)),
    );
    push(
        "return to the start (Fig. 3)",
        "back to the starting point".into(),
        format!("x({:.0} s) = {:.4} m", s.duration_s, s.x_final_m),
        "|x(end)| < 0.05 m",
        Some(s.x_final_m.abs() < 0.05),
    );
    let (a, b) = (&runs.omega_200.summary, &runs.omega_002.summary);
    let phi_diff = relative_difference(a.phi_max_rad, b.phi_max_rad);
    let j_diff = relative_difference(a.cost_j, b.cost_j);
    push(
        "effect of Ω: 200 Hz vs 0.02 Hz",
        "very weak".into(),
        format!(
            "max |φ| {:.4} vs {:.4} rad (Δ {:.2} %); J {:.1} vs {:.1} (Δ {:.2} %)",
            a.phi_max_rad,
            b.phi_max_rad,
            100.0 * phi_diff,
            a.cost_j,
            b.cost_j,
            100.0 * j_diff
        ),
        "max |φ| and J differ by < 2 %",
        Some(phi_diff < 0.02 && j_diff < 0.02),
    );
    let (m, r) = (&runs.delay_mismatch.summary, &runs.delay_redesigned.summary);
    let ratio_phi = m.chatter_phi_dot_rad_s / a.chatter_phi_dot_rad_s;
    let ratio_x = m.chatter_x_dot_m_s / a.chatter_x_dot_m_s;
    push(
        &format!(
            "τ = {LONG_DELAY_S} s in the plant, design kept at τ = {} s (Fig. 6)",
            base.design.delay_s
        ),
        "visibly stronger chattering in φ̇ and ẋ".into(),
        format!(
            "chattering φ̇ {:.2e} → {:.2e} rad/s (×{ratio_phi:.2}), ẋ {:.2e} → {:.2e} m/s (×{ratio_x:.2})",
            a.chatter_phi_dot_rad_s, m.chatter_phi_dot_rad_s, a.chatter_x_dot_m_s, m.chatter_x_dot_m_s
        ),
        "chattering (RMS above a ±25 ms moving average) ≥ 1.5× in both, no fall",
        Some(ratio_phi >= 1.5 && ratio_x >= 1.5 && !m.fell),
    );
    push(
        &format!("τ = {LONG_DELAY_S} s in the plant and in the design (exact predictor)"),
        "(the paper does not separate the two)".into(),
        format!(
            "chattering φ̇ ×{:.2}, ẋ ×{:.2}; max |φ| {:.4} rad",
            r.chatter_phi_dot_rad_s / a.chatter_phi_dot_rad_s,
            r.chatter_x_dot_m_s / a.chatter_x_dot_m_s,
            r.phi_max_rad
        ),
        "informative: with an exact predictor a longer delay alone adds no chattering",
        None,
    );
    let n = &runs.nominal.summary;
    let j_gap = relative_difference(a.cost_j, n.cost_j);
    push(
        "J(t), nominal vs uncertain (Fig. 7)",
        "the two curves differ little".into(),
        format!(
            "J(end) {:.2} nominal vs {:.2} uncertain (Δ {:.3} %)",
            n.cost_j,
            a.cost_j,
            100.0 * j_gap
        ),
        "J(end) differs by < 5 %",
        Some(j_gap < 0.05),
    );
    rows
}

fn markdown(rows: &[Row], base: &Scenario) -> String {
    let mut md = String::new();
    let _ = writeln!(md, "# Zhou & Wang, Sect. 4, reproduced by twip-rig\n");
    let _ = writeln!(
        md,
        "Scenario: `{}`; plant {:?}, RK4 step {} µs, control period {} ms, τ = {} s, {} s of motion, lockstep.\n",
        base.source.display(),
        base.plant.mode,
        base.plant.step_ns / 1000,
        base.period_ns as f64 / 1e6,
        base.design.delay_s,
        base.duration_ns as f64 / 1e9
    );
    let _ = writeln!(md, "| # | quantity | paper | twip-rig | criterion | result |");
    let _ = writeln!(md, "|---|---|---|---|---|---|");
    for (i, r) in rows.iter().enumerate() {
        let result = match r.pass {
            Some(true) => "pass",
            Some(false) => "**FAIL**",
            None => "info",
        };
        let cell = |s: &str| s.replace('|', "\\|");
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} |",
            i + 1,
            cell(&r.quantity),
            cell(&r.paper),
            cell(&r.rig),
            cell(&r.criterion),
            result
        );
    }
    let passed = rows.iter().filter(|r| r.pass == Some(true)).count();
    let failed = rows.iter().filter(|r| r.pass == Some(false)).count();
    let _ = writeln!(md, "\n{passed} passed, {failed} failed\n");
    let _ = writeln!(
        md,
        "Notes. The paper explains Fig. 6 by the predictor's error growing with the delay. The rig's \
         predictor is exact for the linear model under held commands, so the delay changes chattering \
         only through what the predictor gets wrong: row 11 makes that error real by keeping the design \
         at the nominal delay while the plant's delay grows; row 12 shows that with the design redone \
         for the longer delay, chattering stays where it was."
    );
    md
}

fn write_figures(runs: &Runs, dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let t = "t [s]";
    let a = &runs.omega_200.rows;
    let b = &runs.omega_002.rows;
    let phi = |r: &SimRow| r.state[0];
    let phi_dot = |r: &SimRow| r.state[1];
    let x = |r: &SimRow| r.state[2];
    let x_dot = |r: &SimRow| r.state[3];
    let zoom =
        |rows: &[SimRow]| -> Vec<SimRow> { rows.iter().filter(|r| (4.0..=4.5).contains(&r.t_s)).copied().collect() };
    let mismatch_label = format!("τ = {LONG_DELAY_S} s, design τ = 0.01 s");
    let redesign_label = format!("τ = {LONG_DELAY_S} s, design τ = {LONG_DELAY_S} s");
    let six_panel = |title: &str, unit: &str, value: &dyn Fn(&SimRow) -> f64, rows: &[&[SimRow]; 3]| {
        Panel::new(title, t, unit)
            .with_series(series("τ = 0.01 s", rows[0], value))
            .with_series(series(&mismatch_label, rows[1], value))
            .with_series(series(&redesign_label, rows[2], value))
    };
    let (zoom_a, zoom_m, zoom_r) = (
        zoom(a),
        zoom(&runs.delay_mismatch.rows),
        zoom(&runs.delay_redesigned.rows),
    );
    let full = [
        a.as_slice(),
        runs.delay_mismatch.rows.as_slice(),
        runs.delay_redesigned.rows.as_slice(),
    ];
    let zoomed = [zoom_a.as_slice(), zoom_m.as_slice(), zoom_r.as_slice()];
    let figures: Vec<(&str, Vec<Panel>, usize)> = vec![
        (
            "fig2_tilt_angle.png",
            vec![
                Panel::new("Fig. 2: tilt angle φ", t, "φ [rad]")
                    .with_series(series("Ω = 200 Hz", a, phi))
                    .with_series(series("Ω = 0.02 Hz", b, phi))
                    .with_reference("+0.13 rad", 0.13)
                    .with_reference("−0.13 rad", -0.13),
            ],
            1,
        ),
        (
            "fig3_displacement.png",
            vec![
                Panel::new("Fig. 3: displacement x", t, "x [m]")
                    .with_series(series("Ω = 200 Hz", a, x))
                    .with_series(series("Ω = 0.02 Hz", b, x))
                    .with_series(series("target (a t − t²) e^(−αt)", a, |r| r.x_target_m)),
            ],
            1,
        ),
        (
            "fig4_tilt_rate.png",
            vec![
                Panel::new("Fig. 4: tilt rate dφ/dt", t, "dφ/dt [rad/s]")
                    .with_series(series("Ω = 200 Hz", a, phi_dot))
                    .with_series(series("Ω = 0.02 Hz", b, phi_dot)),
            ],
            1,
        ),
        (
            "fig5_velocity.png",
            vec![
                Panel::new("Fig. 5: velocity dx/dt", t, "dx/dt [m/s]")
                    .with_series(series("Ω = 200 Hz", a, x_dot))
                    .with_series(series("Ω = 0.02 Hz", b, x_dot)),
            ],
            1,
        ),
        (
            "fig6_delay_0015.png",
            vec![
                six_panel("Fig. 6a: tilt rate dφ/dt", "dφ/dt [rad/s]", &phi_dot, &full),
                six_panel("Fig. 6b: velocity dx/dt", "dx/dt [m/s]", &x_dot, &full),
                six_panel("Fig. 6a, zoom 4.0–4.5 s", "dφ/dt [rad/s]", &phi_dot, &zoomed),
                six_panel("Fig. 6b, zoom 4.0–4.5 s", "dx/dt [m/s]", &x_dot, &zoomed),
            ],
            2,
        ),
        (
            "fig7_cost.png",
            vec![
                Panel::new("Fig. 7: J(t) of eq. (21)", t, "J")
                    .with_series(series("nominal (ω = 0)", &runs.nominal.rows, |r| r.cost_j))
                    .with_series(series("uncertain (Ω = 200 Hz)", a, |r| r.cost_j)),
            ],
            1,
        ),
    ];
    let mut written = Vec::new();
    for (name, panels, columns) in figures {
        let path = dir.join(name);
        render_png(&path, &panels, columns, PANEL_PX)?;
        written.push(path);
    }
    Ok(written)
}
