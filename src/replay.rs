//! `twip-rig replay RUN`: a recorded run read back ([`twip_monitor::playback`]), its
//! configuration from the run itself, the controller stepped again over the recorded states
//! ([`twip_lockstep::replay`]), or the run re-simulated with changes; text or JSON, plots.

use anyhow::Context;
use serde::Serialize;
use std::path::{Path, PathBuf};
use twip_config::Scenario;
use twip_config::provenance::{self, Provenance};
use twip_lockstep::replay::{self as core, Replay, Resimulation};
use twip_monitor::playback::{self, Playback};
use twip_monitor::{Panel, Series, render_png};

/// Where the run's configuration came from.
#[derive(Clone, Debug, Serialize)]
pub struct Source {
    /// The recording read.
    pub recording: PathBuf,
    /// The build that recorded it (`None`: an older build that recorded no configuration).
    pub recorded_by: Option<String>,
    /// This build.
    pub this_build: String,
    /// The changes on top (`--with` fragments and `--set`), as `--set` arguments.
    pub changes: Vec<String>,
    /// Warnings: the recording's damage, another build, a configuration not from the run.
    pub warnings: Vec<String>,
}

/// A run read back with its scenario, the changes applied.
pub struct Loaded {
    /// The recording.
    pub playback: Playback,
    /// The run's scenario with the changes.
    pub scenario: Scenario,
    /// Where it came from.
    pub source: Source,
}

/// What the user asked to change and where an old run's configuration is.
#[derive(Clone, Debug, Default)]
pub struct Changes {
    /// `--set` arguments.
    pub overrides: Vec<String>,
    /// `--with FILE` fragments (applied before the `--set`s).
    pub fragments: Vec<PathBuf>,
    /// `--config FILE`: the configuration of a run recorded by a build that kept none.
    pub config: Option<PathBuf>,
}

fn build_name(version: &str, revision: &str) -> String {
    format!("twip-rig {version} ({})", revision.get(..12).unwrap_or(revision))
}

/// Reads `run` and the configuration it recorded (its MCAP metadata, else its `config.toml`;
/// `changes.config` only for a run that recorded none), with the changes applied.
pub fn load(run: &Path, changes: &Changes) -> anyhow::Result<Loaded> {
    let playback = playback::open(run)?;
    let mut warnings = Vec::new();
    if let Some(damage) = &playback.damage {
        warnings.push(format!("{}: {damage}", playback.path.display()));
    }
    let folder = playback.path.parent().unwrap_or(Path::new("."));
    let config_file = folder.join(provenance::CONFIG_FILE);
    let recorded = match playback.metadata(provenance::METADATA_NAME) {
        Some(entries) => Provenance::from_metadata(entries).map(|p| (p, playback.path.clone())),
        None => None,
    };
    let recorded = match recorded {
        Some(r) => Some(r),
        None if config_file.is_file() => {
            let text = std::fs::read_to_string(&config_file)
                .with_context(|| format!("cannot read {}", config_file.display()))?;
            Some((Provenance::from_config_file(&text), config_file.clone()))
        }
        None => None,
    };
    let mut sets = Vec::new();
    for fragment in &changes.fragments {
        let text = std::fs::read_to_string(fragment).with_context(|| format!("cannot read {}", fragment.display()))?;
        sets.extend(twip_config::fragment_overrides(&text, fragment)?);
    }
    sets.extend(changes.overrides.iter().cloned());
    let this_build = build_name(provenance::VERSION, provenance::GIT_REVISION);
    let (scenario, recorded_by) = match (recorded, &changes.config) {
        (Some(_), Some(given)) => anyhow::bail!(
            "{} records its own configuration: --config {} is for runs of older builds that do not; change keys \
             with --set or --with",
            playback.path.display(),
            given.display()
        ),
        (Some((p, named)), None) => {
            if !p.same_build() {
                warnings.push(format!(
                    "recorded by {}, replayed by {this_build}: commands match exactly only if the control law did \
                     not change between them",
                    build_name(&p.version, &p.git_revision)
                ));
            }
            (
                p.scenario(&named, &sets)?,
                Some(build_name(&p.version, &p.git_revision)),
            )
        }
        (None, Some(given)) => {
            warnings.push(format!(
                "{} was recorded by an older build that kept no configuration: replaying with {} as given; if it is \
                 not the run's own configuration the comparison is meaningless",
                playback.path.display(),
                given.display()
            ));
            (Scenario::load(given, &sets)?, None)
        }
        (None, None) => anyhow::bail!(
            "{} holds no configuration (no `{}` metadata record and no {} beside it): it was recorded by an older \
             build; give the launch file it ran with as --config FILE",
            playback.path.display(),
            provenance::METADATA_NAME,
            config_file.display()
        ),
    };
    Ok(Loaded {
        playback,
        scenario,
        source: Source {
            recording: run.to_owned(),
            recorded_by,
            this_build,
            changes: sets,
            warnings,
        },
    })
}

/// The open-loop caveat every replay prints.
pub const OPEN_LOOP: &str = "open loop: the recorded states are fed to the controller; a changed controller would have \
                             changed the states too (for that: --resimulate)";

/// A replay's text report.
pub fn replay_text(source: &Source, r: &Replay) -> String {
    let mut out = header(source, "replay");
    out.push_str(&format!("{OPEN_LOOP}\n"));
    for note in &r.notes {
        out.push_str(&format!("note: {note}\n"));
    }
    let span = |rows: &[core::ReplayRow]| match (rows.first(), rows.last()) {
        (Some(a), Some(b)) => format!("t = {:.3} … {:.3} s", a.t_s, b.t_s),
        _ => String::new(),
    };
    out.push_str(&format!("commands compared: {} ({})\n", r.compared, span(&r.rows)));
    match r.first_divergence {
        None => out.push_str("exact: every command matches the recording bit for bit\n"),
        Some(d) => out.push_str(&format!(
            "first divergence: command {} at t = {:.6} s (from state sample {}): recorded {:.9} N·m, replayed {:.9} \
             N·m\n",
            d.seq, d.t_s, d.state_seq, d.recorded_nm, d.replayed_nm
        )),
    }
    out.push_str(&format!(
        "difference replayed − recorded: RMS {:.6} N·m, max |Δu| {:.6} N·m at t = {:.3} s\n",
        r.rms_diff_nm, r.max_abs_diff_nm, r.t_max_diff_s
    ));
    out
}

/// A re-simulation's text report.
pub fn resimulation_text(source: &Source, r: &Resimulation) -> String {
    let mut out = header(source, "re-simulation");
    out.push_str(&format!(
        "the lockstep simulation of the run's configuration with the changes, from the run's initial state, against \
         the recorded states over {:.3} s\n",
        r.compared_s
    ));
    let names = ["φ [rad]", "φ̇ [rad/s]", "x [m]", "ẋ [m/s]"];
    out.push_str("| | RMS simulated − recorded | largest difference |\n|---|---:|---:|\n");
    for (name, (rms, max)) in names.iter().zip(r.rms_diff.iter().zip(&r.max_abs_diff)) {
        out.push_str(&format!("| {name} | {rms:.6} | {max:.6} |\n"));
    }
    let s = &r.summary;
    out.push_str(&format!(
        "simulated: max |φ| {:.4} rad, x peak {:.3} m, J {:.1}{}\n",
        s.phi_max_rad,
        s.x_peak_m,
        s.cost_j,
        match s.fell_at_s {
            Some(t) => format!(", FELL at {t:.3} s"),
            None if s.fell => ", FELL".to_owned(),
            None => String::new(),
        }
    ));
    out
}

fn header(source: &Source, what: &str) -> String {
    let mut out = format!(
        "{what} of {} (recorded by {}, this is {})\n",
        source.recording.display(),
        source.recorded_by.as_deref().unwrap_or("an older build"),
        source.this_build
    );
    for w in &source.warnings {
        out.push_str(&format!("warning: {w}\n"));
    }
    match source.changes.is_empty() {
        true => out.push_str("changes: none (the run's own configuration)\n"),
        false => out.push_str(&format!("changes: --set {}\n", source.changes.join(" --set "))),
    }
    out
}

/// Plots a replay (`replay.png`: both command series, their difference) into `dir`.
pub fn write_replay_plot(r: &Replay, dir: &Path) -> anyhow::Result<PathBuf> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let path = dir.join("replay.png");
    let t = "t [s]";
    let panels = [
        Panel::new("Torque command: recorded and replayed", t, "u [N·m]")
            .with_series(Series::new("recorded", r.rows.iter().map(|x| (x.t_s, x.recorded_nm))))
            .with_series(Series::new("replayed", r.rows.iter().map(|x| (x.t_s, x.replayed_nm)))),
        Panel::new("Replayed − recorded", t, "Δu [N·m]").with_series(Series::new(
            "Δu",
            r.rows.iter().map(|x| (x.t_s, x.replayed_nm - x.recorded_nm)),
        )),
    ];
    render_png(&path, &panels, 1, twip_lockstep::report::PANEL_PX)?;
    Ok(path)
}

/// Plots a re-simulation beside the recording (`resimulate.png`: φ, φ̇, x, ẋ) into `dir`.
pub fn write_resimulation_plot(r: &Resimulation, dir: &Path) -> anyhow::Result<PathBuf> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let path = dir.join("resimulate.png");
    let names = [
        ("Tilt angle φ", "φ [rad]"),
        ("Tilt rate dφ/dt", "dφ/dt [rad/s]"),
        ("Displacement x", "x [m]"),
        ("Velocity dx/dt", "dx/dt [m/s]"),
    ];
    let panels: Vec<Panel> = (0..4)
        .map(|i| {
            Panel::new(names[i].0, "t [s]", names[i].1)
                .with_series(Series::new("recorded", r.recorded.iter().map(|(t, x)| (*t, x[i]))))
                .with_series(Series::new(
                    "re-simulated",
                    r.rows.iter().map(|row| (row.t_s, row.state[i])),
                ))
        })
        .collect();
    render_png(&path, &panels, 2, twip_lockstep::report::PANEL_PX)?;
    Ok(path)
}

/// `replay`'s JSON.
#[derive(Serialize)]
pub struct ReplayJson<'a> {
    /// Where it came from.
    pub source: &'a Source,
    /// Always `"open loop"` (see [`OPEN_LOOP`]).
    pub mode: &'static str,
    /// The replay.
    pub replay: Option<&'a Replay>,
    /// The re-simulation.
    pub resimulation: Option<&'a Resimulation>,
    /// Whether the exit code says it passed.
    pub passed: bool,
}
