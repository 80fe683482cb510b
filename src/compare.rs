//! `twip-rig compare`: control laws side by side, one lockstep run of each law at each input
//! delay: the built-in ones, and an external controller (`--law external`, the configured
//! `controller.external.command`, started for each delay as `twip-rig sim` starts it).
//!
//! A cell is the configured scenario (`--config`, `--set`) with `controller.law` and both
//! `plant.input_delay_s` and `controller.design_delay_s` set to the cell's delay through the
//! `--set` path, as a user comparing laws would set them (the baselines ignore the design
//! delay: they assume none). It runs like `twip-rig sim --set …`, bit for bit.

use anyhow::Context;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;
use twip_config::{LawName, Scenario};
use twip_lockstep::report::PANEL_PX;
use twip_lockstep::sim::{self, SimSummary};
use twip_lockstep::sweep;
use twip_monitor::{Panel, Series, render_png};

/// The delays compared when `--delays` is not given, s.
pub const DEFAULT_DELAYS: &str = "0,0.005,0.01,0.02,0.05,0.1,0.15,0.2";

/// The laws compared when no `--law` is given.
pub const DEFAULT_LAWS: [LawName; 3] = [LawName::Paper, LawName::Lqr, LawName::Pid];

/// `--law NAME`: a built-in law, or `external` (the configured `controller.external.command`).
pub fn parse_law(text: &str) -> anyhow::Result<LawName> {
    match text.trim() {
        "paper" => Ok(LawName::Paper),
        "lqr" => Ok(LawName::Lqr),
        "pid" => Ok(LawName::Pid),
        "external" => Ok(LawName::External),
        other => anyhow::bail!("--law {other:?}: expected paper, lqr, pid or external"),
    }
}

/// `--delays 0,0.005,…`: each a finite delay ≥ 0 in seconds, kept as written (exact in TOML).
pub fn parse_delays(text: &str) -> anyhow::Result<Vec<String>> {
    let delays: Vec<String> = text.split(',').map(|d| d.trim().to_owned()).collect();
    for d in &delays {
        match d.parse::<f64>() {
            Ok(v) if v.is_finite() && v >= 0.0 => {}
            _ => anyhow::bail!("--delays {text}: {d:?} is not a delay in seconds (a number ≥ 0)"),
        }
    }
    Ok(delays)
}

/// One law at one delay.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Cell {
    /// `controller.law`.
    pub law: &'static str,
    /// The plant's and the design's delay, s.
    pub delay_s: f64,
    /// The run's summary (what `sim --json` prints).
    pub summary: SimSummary,
}

/// A finished comparison.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Comparison {
    /// The laws, in the order given.
    pub laws: Vec<&'static str>,
    /// The delays, s.
    pub delays: Vec<f64>,
    /// Every cell, delay-major (each delay's laws together).
    pub cells: Vec<Cell>,
    /// Wall-clock time of the runs, s.
    pub elapsed_s: f64,
}

impl Comparison {
    /// The cell of `law` at `delay_s`.
    pub fn cell(&self, law: &str, delay_s: f64) -> Option<&Cell> {
        self.cells.iter().find(|c| c.law == law && c.delay_s == delay_s)
    }
}

/// Runs every law of `laws` at every delay of `delays` on `base`: the built-in laws on `threads`
/// threads, an external one a cell at a time (a client process per cell, as `sim` starts it).
pub fn run(base: &Scenario, laws: &[LawName], delays: &[String], threads: usize) -> anyhow::Result<Comparison> {
    if laws.contains(&LawName::External) && base.file.controller.external.command.is_empty() {
        anyhow::bail!(
            "--law external: set controller.external.command (argv of your controller): compare starts it once \
             per delay, as `twip-rig sim` does"
        );
    }
    let mut cells = Vec::with_capacity(laws.len() * delays.len());
    for delay in delays {
        for &law in laws {
            let overrides = [
                format!("controller.law=\"{}\"", law.as_str()),
                format!("plant.input_delay_s={delay}"),
                format!("controller.design_delay_s={delay}"),
            ];
            let scenario = base
                .with_overrides(&overrides)
                .with_context(|| format!("{} at {delay} s", law.as_str()))?;
            cells.push((law, delay.parse::<f64>().unwrap_or(f64::NAN), scenario));
        }
    }
    let start = Instant::now();
    let mut progress = sweep::terminal_progress("compare");
    let built_in = |(law, _, s): &(LawName, f64, Scenario)| match law {
        LawName::External => None,
        _ => Some(sim::run_metrics(s).map_err(|e| anyhow::anyhow!("no controller design: {e}"))),
    };
    let mut results = sweep::parallel(&cells, threads, built_in, &mut progress);
    for (result, (_, _, scenario)) in results.iter_mut().zip(&cells) {
        if result.is_none() {
            *result = Some(external_cell(scenario));
        }
    }
    let elapsed_s = start.elapsed().as_secs_f64();
    let cells = cells
        .iter()
        .zip(results)
        .map(|((law, delay_s, _), r)| {
            let summary = r
                .unwrap_or_else(|| Err(anyhow::anyhow!("not run")))
                .with_context(|| format!("{} at {delay_s} s", law.as_str()))?;
            Ok(Cell {
                law: law.as_str(),
                delay_s: *delay_s,
                summary,
            })
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    Ok(Comparison {
        laws: laws.iter().map(|l| l.as_str()).collect(),
        delays: delays.iter().map(|d| d.parse().unwrap_or(f64::NAN)).collect(),
        cells,
        elapsed_s,
    })
}

/// One external cell: the client started, the run in lockstep; an error when the client failed
/// (the run is then no comparison).
fn external_cell(scenario: &Scenario) -> anyhow::Result<SimSummary> {
    match crate::external_sim::run(scenario)? {
        (Some(run), None) => Ok(run.summary),
        (_, Some(outcome)) => anyhow::bail!(
            "the external controller failed: {} (exit code {}; the log above says why)",
            outcome.name(),
            outcome.code()
        ),
        (None, None) => anyhow::bail!("the external controller did not run"),
    }
}

/// The table: one row per delay and law.
pub fn markdown(c: &Comparison) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "| τ [s] | law | max \\|φ\\| [rad] | travel [m] | J | chattering φ̇ [rad/s] | chattering ẋ [m/s] | fell |"
    );
    let _ = writeln!(out, "|---:|---|---:|---:|---:|---:|---:|---|");
    for cell in &c.cells {
        let s = &cell.summary;
        let fell = s.fell_at_s.map_or("no".to_owned(), |t| format!("at {t:.3} s"));
        let _ = writeln!(
            out,
            "| {} | {} | {:.4} | {:.3} | {:.1} | {:.2e} | {:.2e} | {fell} |",
            cell.delay_s, cell.law, s.phi_max_rad, s.x_peak_m, s.cost_j, s.chatter_phi_dot_rad_s, s.chatter_x_dot_m_s
        );
    }
    out
}

/// The figure: max |φ|, travel, J and chattering of φ̇ against the delay, a line per law for
/// the runs that stand and its fallen runs as a series of their own.
fn panels(c: &Comparison) -> Vec<Panel> {
    type Metric = fn(&SimSummary) -> f64;
    let metrics: [(&str, Metric); 4] = [
        ("max |φ| [rad]", |s| s.phi_max_rad),
        ("travel (max x) [m]", |s| s.x_peak_m),
        ("J (eq. 21)", |s| s.cost_j),
        ("chattering of dφ/dt [rad/s]", |s| s.chatter_phi_dot_rad_s),
    ];
    metrics
        .iter()
        .map(|&(label, metric)| {
            let mut panel = Panel::new(format!("{label} against the input delay"), "τ [s]", label);
            for &law in &c.laws {
                for fell in [false, true] {
                    let points: Vec<(f64, f64)> = c
                        .cells
                        .iter()
                        .filter(|cell| cell.law == law && cell.summary.fell == fell)
                        .map(|cell| (cell.delay_s, metric(&cell.summary)))
                        .collect();
                    if !points.is_empty() {
                        let name = if fell { format!("{law} (fell)") } else { law.to_owned() };
                        panel = panel.with_series(Series::new(name, points));
                    }
                }
            }
            panel
        })
        .collect()
}

/// Writes `compare.md`, `compare.csv` and `compare.png` into `dir`.
pub fn write_outputs(c: &Comparison, dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create output folder {}", dir.display()))?;
    let md_path = dir.join("compare.md");
    std::fs::write(&md_path, markdown(c)).with_context(|| format!("cannot write {}", md_path.display()))?;
    // By hand: the law is a name, and the rig's CSV writer takes numbers only.
    let csv_path = dir.join("compare.csv");
    let mut csv = String::from(
        "delay_s,law,phi_max_rad,travel_m,cost_j,chatter_phi_dot_rad_s,chatter_x_dot_m_s,fell,fell_at_s\n",
    );
    for cell in &c.cells {
        let s = &cell.summary;
        let _ = writeln!(
            csv,
            "{},{},{},{},{},{},{},{},{}",
            cell.delay_s,
            cell.law,
            s.phi_max_rad,
            s.x_peak_m,
            s.cost_j,
            s.chatter_phi_dot_rad_s,
            s.chatter_x_dot_m_s,
            u8::from(s.fell),
            s.fell_at_s.map_or(String::new(), |t| t.to_string())
        );
    }
    std::fs::write(&csv_path, csv).with_context(|| format!("cannot write {}", csv_path.display()))?;
    let png_path = dir.join("compare.png");
    render_png(&png_path, &panels(c), 2, PANEL_PX)?;
    Ok(vec![md_path, csv_path, png_path])
}
