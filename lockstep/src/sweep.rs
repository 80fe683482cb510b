//! `twip-rig sweep`: launch-file keys over a grid, each point a lockstep run, on all cores.
//!
//! A `--param KEYS=LO:HI:STEP` names one or more keys (comma-separated, all set to the same
//! value: `plant.input_delay_s,controller.design_delay_s=0:0.3:0.005` moves the plant's delay
//! and the design's together) and a grid; one or two of them make a 1-D or 2-D sweep. Each
//! point is the base scenario (`--config`, `--set`) with `KEY=value` applied through the same
//! override path as `--set`, run by [`sim::run_metrics`], so a point equals `twip-rig sim --set
//! KEY=value` bit for bit. [`find_max`] bisects for the largest value that does not fall (the
//! delay margin, for `plant.input_delay_s`), assuming the run falls above that value and
//! stands below it; it checks both brackets and reports any non-monotone point it meets.

use crate::sim::{self, SimSummary};
use anyhow::Context;
use serde::Serialize;
use std::fmt::Write as _;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;
use twip_config::{ConfigError, Scenario};
use twip_monitor::{CsvWriter, Heatmap, Panel, Series, render_heatmap, render_png};

/// Why a sweep could not be set up or run.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    /// A `--param` is malformed.
    #[error("--param {argument}: {reason}")]
    Param {
        /// The argument as given.
        argument: String,
        /// What is wrong, and the expected form.
        reason: String,
    },
    /// A point's value is not valid for its key (unknown key, wrong type, out of range).
    #[error("--param {argument}: at {keys} = {value}: {source}")]
    Point {
        /// The `--param` (or `--find-max`) the value came from.
        argument: String,
        /// The keys set.
        keys: String,
        /// The value.
        value: String,
        /// The configuration's own error.
        source: Box<ConfigError>,
    },
    /// A point's controller design has no solution.
    #[error("at {point}: no controller design: {message}")]
    Design {
        /// The point's overrides.
        point: String,
        /// The design's error.
        message: String,
    },
    /// The bisection's brackets do not hold a margin.
    #[error("--find-max {keys}: {reason}")]
    Bracket {
        /// The keys searched.
        keys: String,
        /// Which bracket failed, and what to change.
        reason: String,
    },
}

/// Largest number of points one sweep runs.
pub const MAX_POINTS: usize = 100_000;

/// One sweep axis: keys set together to each value of a grid.
#[derive(Clone, Debug, PartialEq)]
pub struct Axis {
    /// The argument as given (for messages).
    pub argument: String,
    /// The launch-file keys, all set to the same value.
    pub keys: Vec<String>,
    /// The grid, as the text each value is written with in the override (exact in TOML).
    pub values: Vec<String>,
}

impl Axis {
    /// Parses `KEY[,KEY…]=LO:HI:STEP`: LO, LO + STEP, … up to HI (included when on the grid).
    ///
    /// Values are rounded to the decimals the three numbers are written with, so `0:0.3:0.005`
    /// gives 0.015, not 0.015000000000000001, and a point equals `--set KEY=0.015`.
    pub fn parse(argument: &str) -> Result<Self, SweepError> {
        let bad = |reason: &str| SweepError::Param {
            argument: argument.to_owned(),
            reason: format!("{reason} (expected KEY[,KEY…]=LO:HI:STEP, e.g. plant.input_delay_s=0:0.3:0.005)"),
        };
        let (keys, range) = argument.split_once('=').ok_or_else(|| bad("no `=`"))?;
        let keys = parse_keys(keys).ok_or_else(|| bad("a key is empty"))?;
        let parts: Vec<&str> = range.split(':').map(str::trim).collect();
        let [lo, hi, step] = parts[..] else {
            return Err(bad("the range needs three numbers LO:HI:STEP"));
        };
        let number = |text: &str, name: &str| {
            text.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| bad(&format!("{name} = {text:?} is not a finite number")))
        };
        let (lo_v, hi_v, step_v) = (number(lo, "LO")?, number(hi, "HI")?, number(step, "STEP")?);
        if step_v <= 0.0 {
            return Err(bad("STEP must be > 0"));
        }
        if hi_v < lo_v {
            return Err(bad("HI must be ≥ LO"));
        }
        let count = ((hi_v - lo_v) / step_v * (1.0 + 1e-12) + 1e-9).floor() + 1.0;
        if count > MAX_POINTS as f64 {
            return Err(bad(&format!("{count} points; at most {MAX_POINTS}")));
        }
        let decimals = [lo, hi, step].iter().map(|t| decimals_of(t)).max().unwrap_or(0);
        let values = (0..count as usize)
            .map(|i| format!("{:.*}", decimals, lo_v + i as f64 * step_v))
            .collect();
        Ok(Self {
            argument: argument.to_owned(),
            keys,
            values,
        })
    }

    /// The keys as written, comma-separated.
    pub fn name(&self) -> String {
        self.keys.join(",")
    }
}

/// `a,b` into its keys; None when one is empty.
fn parse_keys(text: &str) -> Option<Vec<String>> {
    let keys: Vec<String> = text.split(',').map(|k| k.trim().to_owned()).collect();
    (!keys.iter().any(String::is_empty)).then_some(keys)
}

/// Decimals a number is written with (`0.005` → 3, `1e-3` → 3, `12` → 0).
fn decimals_of(text: &str) -> usize {
    let (mantissa, exponent) = match text.split_once(['e', 'E']) {
        Some((m, e)) => (m, e.parse::<i64>().unwrap_or(0)),
        None => (text, 0),
    };
    let fraction = mantissa.split_once('.').map_or(0, |(_, f)| f.len()) as i64;
    (fraction - exponent).clamp(0, 17) as usize
}

/// The base scenario with `keys` set to `value` through the `--set` path.
fn point_scenario(base: &Scenario, argument: &str, keys: &[String], value: &str) -> Result<Scenario, SweepError> {
    let overrides: Vec<String> = keys.iter().map(|k| format!("{k}={value}")).collect();
    let scenario = base.with_overrides(&overrides).map_err(|source| SweepError::Point {
        argument: argument.to_owned(),
        keys: keys.join(","),
        value: value.to_owned(),
        source: Box::new(source),
    })?;
    // A point runs in-process; an external controller needs a client process per run.
    if scenario.external.is_some() {
        return Err(SweepError::Param {
            argument: argument.to_owned(),
            reason: "controller.law = \"external\" runs its client in `twip-rig sim`, one run at a time; sweep \
                     and --find-max run the built-in laws (paper, lqr, pid)"
                .into(),
        });
    }
    Ok(scenario)
}

/// Runs `work` on every item on `threads` threads (each takes the next item when done), and
/// calls `progress` with the number done on the calling thread after each. Results in order.
/// `twip-rig compare` runs its cells on it too.
pub fn parallel<T: Sync, R: Send>(
    items: &[T],
    threads: usize,
    work: impl Fn(&T) -> R + Sync,
    progress: &mut dyn FnMut(usize, usize),
) -> Vec<R> {
    let next = AtomicUsize::new(0);
    let mut results: Vec<Option<R>> = (0..items.len()).map(|_| None).collect();
    std::thread::scope(|scope| {
        let (sender, receiver) = std::sync::mpsc::channel();
        for _ in 0..threads.clamp(1, items.len().max(1)) {
            let sender = sender.clone();
            let (next, work) = (&next, &work);
            scope.spawn(move || {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(item) = items.get(i) else { break };
                    if sender.send((i, work(item))).is_err() {
                        break;
                    }
                }
            });
        }
        drop(sender);
        progress(0, items.len());
        // Ends when every worker has finished and dropped its sender.
        for (done, (i, r)) in receiver.iter().enumerate() {
            results[i] = Some(r);
            progress(done + 1, items.len());
        }
    });
    // A worker that panicked re-raises its panic when the scope ends, so every slot is filled.
    results.into_iter().flatten().collect()
}

/// Threads to run on: all cores.
pub fn default_threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// A progress line on stderr, redrawn in place, only when stderr is a terminal.
pub fn terminal_progress(label: &str) -> impl FnMut(usize, usize) + '_ {
    let tty = std::io::stderr().is_terminal();
    move |done, total| {
        if tty {
            eprint!("\r{label}: {done}/{total} points");
            if done >= total {
                eprintln!();
            }
        }
    }
}

/// One point of a sweep: its values (one per axis) and its run.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Point {
    /// The value of each axis, as set.
    pub values: Vec<f64>,
    /// The run's summary (the same as `sim --json` prints).
    pub summary: SimSummary,
}

/// A finished grid sweep.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Sweep {
    /// Each axis's keys (comma-separated when several move together).
    pub axes: Vec<String>,
    /// Each axis's grid.
    pub grids: Vec<Vec<f64>>,
    /// The points, the first axis varying fastest.
    pub points: Vec<Point>,
    /// Wall-clock time of the runs, s.
    pub elapsed_s: f64,
    /// Threads the runs used.
    pub threads: usize,
}

/// Runs the grid of `axes` (one or two) over `base` on `threads` threads.
pub fn run_grid(
    base: &Scenario,
    axes: &[Axis],
    threads: usize,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<Sweep, SweepError> {
    if axes.is_empty() || axes.len() > 2 {
        return Err(SweepError::Param {
            argument: axes.iter().map(|a| a.argument.as_str()).collect::<Vec<_>>().join(" "),
            reason: format!("give one or two --param, not {}", axes.len()),
        });
    }
    // Every point's scenario first, so a bad value fails before anything runs.
    let mut points: Vec<(Vec<usize>, Scenario, String)> = Vec::new();
    let outer = axes.get(1).map_or(1, |a| a.values.len());
    for j in 0..outer {
        for i in 0..axes[0].values.len() {
            let index = if axes.len() == 2 { vec![i, j] } else { vec![i] };
            let mut scenario = base.clone();
            let mut label = Vec::new();
            for (axis, &k) in axes.iter().zip(&index) {
                scenario = point_scenario(&scenario, &axis.argument, &axis.keys, &axis.values[k])?;
                label.push(format!("{}={}", axis.name(), axis.values[k]));
            }
            points.push((index, scenario, label.join(" ")));
        }
    }
    let start = Instant::now();
    let results = parallel(&points, threads, |(_, s, _)| sim::run_metrics(s), progress);
    let elapsed_s = start.elapsed().as_secs_f64();
    let grids: Vec<Vec<f64>> = axes
        .iter()
        .map(|a| a.values.iter().map(|v| v.parse().unwrap_or(f64::NAN)).collect())
        .collect();
    let points = points
        .iter()
        .zip(results)
        .map(|((index, _, label), result)| {
            let summary = result.map_err(|e| SweepError::Design {
                point: label.clone(),
                message: e.to_string(),
            })?;
            Ok(Point {
                values: index.iter().zip(&grids).map(|(&k, g)| g[k]).collect(),
                summary,
            })
        })
        .collect::<Result<Vec<_>, SweepError>>()?;
    Ok(Sweep {
        axes: axes.iter().map(Axis::name).collect(),
        grids,
        points,
        elapsed_s,
        threads,
    })
}

/// One evaluation of a bisection.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Probe {
    /// The value set.
    pub value: f64,
    /// Whether the pendulum fell.
    pub fell: bool,
    /// When, s.
    pub fell_at_s: Option<f64>,
    /// max |φ| of the run, rad.
    pub phi_max_rad: f64,
}

/// What [`find_max`] found.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Margin {
    /// The keys searched (comma-separated when several move together).
    pub keys: String,
    /// The largest value run that does not fall: the margin, to within `tol`.
    pub margin: f64,
    /// The smallest value run that falls; `falls_at − margin ≤ tol`.
    pub falls_at: f64,
    /// The requested tolerance.
    pub tol: f64,
    /// Every run, in value order.
    pub probes: Vec<Probe>,
    /// False when a run stood above one that fell: the monotonicity assumption failed there,
    /// and the margin is the edge of the first falling region only.
    pub monotone: bool,
    /// Wall-clock time, s.
    pub elapsed_s: f64,
    /// Threads used.
    pub threads: usize,
}

/// Bisects `keys` (set together) in [lo, hi] for the largest value at which the run does not
/// fall, to within `tol`.
///
/// Assumes monotonicity: the run stands for every value below the margin and falls for every
/// value above it (true of an input delay: a longer delay never helps). It checks the brackets
/// (lo must stand, hi must fall) and, with n threads, splits each bracket at n interior points
/// run in parallel (n + 1 times narrower per round), flagging a run that stands above one that
/// fell.
pub fn find_max(
    base: &Scenario,
    keys_text: &str,
    lo: f64,
    hi: f64,
    tol: f64,
    threads: usize,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<Margin, SweepError> {
    let argument = format!("{keys_text} --lo {lo} --hi {hi} --tol {tol}");
    let bracket = |reason: String| SweepError::Bracket {
        keys: keys_text.to_owned(),
        reason,
    };
    let keys = parse_keys(keys_text).ok_or_else(|| bracket("a key is empty".into()))?;
    if !(lo.is_finite() && hi.is_finite() && lo < hi) {
        return Err(bracket(format!("needs finite --lo < --hi, got {lo} and {hi}")));
    }
    if !(tol.is_finite() && tol > 0.0) {
        return Err(bracket(format!("--tol must be > 0, got {tol}")));
    }
    let start = Instant::now();
    let threads = threads.max(1);
    let mut probes: Vec<Probe> = Vec::new();
    let run = |values: &[f64], probes: &mut Vec<Probe>, progress: &mut dyn FnMut(usize, usize)| {
        let scenarios = values
            .iter()
            .map(|&v| Ok((v, point_scenario(base, &argument, &keys, &format!("{v}"))?)))
            .collect::<Result<Vec<_>, SweepError>>()?;
        let results = parallel(&scenarios, threads, |(_, s)| sim::run_metrics(s), progress);
        let mut out = Vec::with_capacity(values.len());
        for ((v, _), r) in scenarios.iter().zip(results) {
            let s = r.map_err(|e| SweepError::Design {
                point: format!("{keys_text}={v}"),
                message: e.to_string(),
            })?;
            let probe = Probe {
                value: *v,
                fell: s.fell,
                fell_at_s: s.fell_at_s,
                phi_max_rad: s.phi_max_rad,
            };
            probes.push(probe);
            out.push(probe);
        }
        Ok::<_, SweepError>(out)
    };
    let ends = run(&[lo, hi], &mut probes, progress)?;
    if ends[0].fell {
        return Err(bracket(format!("falls already at --lo {lo}: lower --lo")));
    }
    if !ends[1].fell {
        return Err(bracket(format!(
            "does not fall at --hi {hi}: the margin is above it; raise --hi"
        )));
    }
    let (mut stands, mut falls) = (lo, hi);
    let mut monotone = true;
    while falls - stands > tol {
        let n = threads;
        let values: Vec<f64> = (1..=n)
            .map(|i| stands + (falls - stands) * i as f64 / (n + 1) as f64)
            .filter(|&v| v > stands && v < falls)
            .collect();
        if values.is_empty() {
            break; // the bracket is as narrow as f64 allows
        }
        let round = run(&values, &mut probes, progress)?;
        let first_fall = round.iter().position(|p| p.fell);
        if let Some(k) = first_fall {
            monotone &= round[k..].iter().all(|p| p.fell);
            falls = round[k].value;
            if k > 0 {
                stands = round[k - 1].value;
            }
        } else if let Some(last) = round.last() {
            stands = last.value;
        }
    }
    probes.sort_by(|a, b| a.value.total_cmp(&b.value));
    monotone &= probes.windows(2).all(|w| !w[0].fell || w[1].fell);
    Ok(Margin {
        keys: keys_text.to_owned(),
        margin: stands,
        falls_at: falls,
        tol,
        probes,
        monotone,
        elapsed_s: start.elapsed().as_secs_f64(),
        threads,
    })
}

/// The metric a 2-D sweep's heatmap shows.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Metric {
    /// max |φ|, rad.
    PhiMax,
    /// Travel: max x, m.
    Travel,
    /// x at the end, m.
    FinalX,
    /// J of eq. (21).
    Cost,
    /// Chattering of φ̇, rad/s.
    ChatterPhiDot,
    /// Chattering of ẋ, m/s.
    ChatterXDot,
}

impl Metric {
    /// Every metric, in CSV order.
    pub const ALL: [Metric; 6] = [
        Metric::PhiMax,
        Metric::Travel,
        Metric::FinalX,
        Metric::Cost,
        Metric::ChatterPhiDot,
        Metric::ChatterXDot,
    ];

    /// Its value in a summary.
    pub fn of(self, s: &SimSummary) -> f64 {
        match self {
            Metric::PhiMax => s.phi_max_rad,
            Metric::Travel => s.x_peak_m,
            Metric::FinalX => s.x_final_m,
            Metric::Cost => s.cost_j,
            Metric::ChatterPhiDot => s.chatter_phi_dot_rad_s,
            Metric::ChatterXDot => s.chatter_x_dot_m_s,
        }
    }

    /// CSV column name, with the unit.
    pub fn column(self) -> &'static str {
        match self {
            Metric::PhiMax => "phi_max_rad",
            Metric::Travel => "travel_m",
            Metric::FinalX => "x_final_m",
            Metric::Cost => "cost_j",
            Metric::ChatterPhiDot => "chatter_phi_dot_rad_s",
            Metric::ChatterXDot => "chatter_x_dot_m_s",
        }
    }

    /// Plot label.
    pub fn label(self) -> &'static str {
        match self {
            Metric::PhiMax => "max |φ| [rad]",
            Metric::Travel => "travel (max x) [m]",
            Metric::FinalX => "final x [m]",
            Metric::Cost => "J (eq. 21)",
            Metric::ChatterPhiDot => "chattering of dφ/dt [rad/s]",
            Metric::ChatterXDot => "chattering of dx/dt [m/s]",
        }
    }
}

/// Writes `sweep.csv`, `sweep.md` and `sweep.png` (1-D: the metrics against the key; 2-D: a
/// heatmap of `metric` with the fall boundary) into `dir`.
pub fn write_outputs(sweep: &Sweep, metric: Metric, dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create output folder {}", dir.display()))?;
    let csv_path = dir.join("sweep.csv");
    let mut columns: Vec<&str> = sweep.axes.iter().map(String::as_str).collect();
    columns.extend(Metric::ALL.iter().map(|m| m.column()));
    columns.extend(["fell", "fell_at_s"]);
    let mut csv = CsvWriter::create(&csv_path, &columns)?;
    for p in &sweep.points {
        let mut row = p.values.clone();
        row.extend(Metric::ALL.iter().map(|m| m.of(&p.summary)));
        row.push(f64::from(u8::from(p.summary.fell)));
        row.push(p.summary.fell_at_s.unwrap_or(f64::NAN));
        csv.write_row(&row)?;
    }
    csv.finish()?;
    let md_path = dir.join("sweep.md");
    std::fs::write(&md_path, markdown(sweep)).with_context(|| format!("cannot write {}", md_path.display()))?;
    let png_path = dir.join("sweep.png");
    if sweep.axes.len() == 1 {
        render_png(&png_path, &line_panels(sweep), 2, crate::report::PANEL_PX)?;
    } else {
        render_heatmap(&png_path, &heatmap(sweep, metric), (1100, 700))?;
    }
    Ok(vec![csv_path, md_path, png_path])
}

/// A markdown table, one row per point.
pub fn markdown(sweep: &Sweep) -> String {
    let mut out = String::new();
    let head: Vec<String> = sweep.axes.iter().map(|a| format!("`{a}`")).collect();
    let _ = writeln!(
        out,
        "| {} | max \\|φ\\| [rad] | travel [m] | final x [m] | J | chattering φ̇ [rad/s] | chattering ẋ [m/s] | fell |",
        head.join(" | ")
    );
    let _ = writeln!(out, "|{}", "---:|".repeat(sweep.axes.len() + 7));
    for p in &sweep.points {
        let s = &p.summary;
        let keys: Vec<String> = p.values.iter().map(|v| format!("{v}")).collect();
        let fell = s.fell_at_s.map_or("no".to_owned(), |t| format!("at {t:.3} s"));
        let _ = writeln!(
            out,
            "| {} | {:.4} | {:.3} | {:.4} | {:.1} | {:.2e} | {:.2e} | {fell} |",
            keys.join(" | "),
            s.phi_max_rad,
            s.x_peak_m,
            s.x_final_m,
            s.cost_j,
            s.chatter_phi_dot_rad_s,
            s.chatter_x_dot_m_s
        );
    }
    out
}

/// The 1-D figure: one panel per metric against the key, standing and fallen points apart.
fn line_panels(sweep: &Sweep) -> Vec<Panel> {
    let key = &sweep.axes[0];
    Metric::ALL
        .iter()
        .map(|&m| {
            let split = |fell: bool| {
                sweep.points.iter().map(move |p| {
                    (
                        p.values[0],
                        if p.summary.fell == fell {
                            m.of(&p.summary)
                        } else {
                            f64::NAN
                        },
                    )
                })
            };
            let panel = Panel::new(m.label(), key.as_str(), m.label());
            let panel = if sweep.points.iter().any(|p| !p.summary.fell) {
                panel.with_series(Series::new("does not fall", split(false)))
            } else {
                panel
            };
            if sweep.points.iter().any(|p| p.summary.fell) {
                panel.with_series(Series::new("falls", split(true)))
            } else {
                panel
            }
        })
        .collect()
}

/// The 2-D figure: `metric` over the grid, falls grey behind the boundary.
fn heatmap(sweep: &Sweep, metric: Metric) -> Heatmap {
    Heatmap {
        title: format!("{} over the sweep", metric.label()),
        x_label: sweep.axes[0].clone(),
        y_label: sweep.axes[1].clone(),
        value_label: metric.label().to_owned(),
        x: sweep.grids[0].clone(),
        y: sweep.grids[1].clone(),
        values: sweep.points.iter().map(|p| metric.of(&p.summary)).collect(),
        marked: sweep.points.iter().map(|p| p.summary.fell).collect(),
        marked_label: "fell".to_owned(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grids_are_exact_decimals_and_include_hi() {
        let axis = match Axis::parse("plant.input_delay_s=0:0.3:0.005") {
            Ok(a) => a,
            Err(e) => panic!("{e}"),
        };
        assert_eq!(axis.values.len(), 61);
        assert_eq!(axis.values[3], "0.015");
        assert_eq!(axis.values[60], "0.300");
        let two = match Axis::parse("a.b , c.d=6:12:0.5") {
            Ok(a) => a,
            Err(e) => panic!("{e}"),
        };
        assert_eq!(two.keys, ["a.b", "c.d"]);
        assert_eq!(two.values.first().map(String::as_str), Some("6.0"));
        assert_eq!(two.values.len(), 13);
        assert_eq!(decimals_of("1e-3"), 3);
        assert_eq!(decimals_of("12"), 0);
    }

    #[test]
    fn malformed_params_name_themselves() {
        for bad in [
            "plant.input_delay_s",
            "x=1:0:0.1",
            "x=0:1:0",
            "x=0:1",
            "=0:1:0.1",
            "x=a:1:0.1",
        ] {
            match Axis::parse(bad) {
                Ok(a) => panic!("{bad} parsed as {a:?}"),
                Err(e) => assert!(e.to_string().contains(bad), "{e}"),
            }
        }
    }
}
