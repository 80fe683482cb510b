//! `twip-rig identify RUN`: a recorded run read back (its states and commands, the configuration
//! it recorded) and the plant, its torque bias and its delay fitted ([`twip_identify`]).

use crate::replay::{self, Changes, Loaded};
use anyhow::Context;
use std::path::{Path, PathBuf};
use twip_identify::{Identification, Options, ParamKey, Trace, TracedCommand, TracedState};

/// The recording as the fit reads it: the accepted states and the finite commands with their
/// stamps (a fault's non-finite command never reached the plant), nothing the plant reported
/// about when commands acted.
pub fn trace_of(loaded: &Loaded) -> anyhow::Result<(Trace, Vec<String>)> {
    let p = &loaded.playback;
    let start = twip_lockstep::replay::motion_start_ns(p).with_context(|| {
        format!(
            "{}: no state sample after the motion started: nothing to identify",
            p.path.display()
        )
    })?;
    let states = p
        .states
        .iter()
        .map(|s| TracedState {
            sampled_ns: s.sampled_ns,
            state: s.state(),
        })
        .collect();
    let finite: Vec<TracedCommand> = p
        .commands
        .iter()
        .filter(|c| c.torque_nm.is_finite())
        .map(|c| TracedCommand {
            issued_ns: c.issued_ns,
            torque_nm: c.torque_nm,
        })
        .collect();
    let mut warnings = Vec::new();
    let dropped = p.commands.len() - finite.len();
    if dropped > 0 {
        warnings.push(format!(
            "{dropped} non-finite commands (a fault's) left out: the plant rejected them"
        ));
    }
    Ok((
        Trace {
            motion_start_ns: start,
            states,
            commands: finite,
        },
        warnings,
    ))
}

/// The keys of `--params` (`plant.params.body_mass_kg`, `input_delay_s`, ...).
pub fn parse_keys(keys: &[String]) -> anyhow::Result<Vec<ParamKey>> {
    keys.iter()
        .flat_map(|k| k.split(','))
        .filter(|k| !k.trim().is_empty())
        .map(|k| k.trim().parse::<ParamKey>().map_err(anyhow::Error::from))
        .collect()
}

/// What `identify` did.
pub struct Identified {
    /// The run, read back.
    pub loaded: Loaded,
    /// The fit.
    pub fit: Identification,
    /// Warnings about the recording.
    pub warnings: Vec<String>,
    /// The `[plant]` block written.
    pub toml_path: PathBuf,
    /// The plots written.
    pub plots: Vec<PathBuf>,
}

/// Where the fit starts from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Start {
    /// What the controller was designed on: `[model]`, `controller.design_delay_s`, no bias.
    Model,
    /// The run's `[plant]` as configured (for the simulated plant: the truth itself).
    Run,
}

/// The `--set`s that make the run's plant the controller's model (`Start::Model`).
fn model_as_plant(loaded: &Loaded) -> Vec<String> {
    let file = &loaded.scenario.file;
    let m = &file.model;
    vec![
        format!("plant.params.body_mass_kg={:?}", m.body_mass_kg),
        format!("plant.params.wheel_mass_kg={:?}", m.wheel_mass_kg),
        format!("plant.params.com_height_m={:?}", m.com_height_m),
        format!("plant.params.wheel_radius_m={:?}", m.wheel_radius_m),
        format!("plant.params.gravity_m_s2={:?}", m.gravity_m_s2),
        format!("plant.params.body_inertia_kg_m2={:?}", m.body_inertia_kg_m2),
        format!("plant.params.wheel_inertia_kg_m2={:?}", m.wheel_inertia_kg_m2),
        format!("plant.input_delay_s={:?}", file.controller.design_delay_s),
        "plant.disturbance.torque_bias_nm=0.0".to_owned(),
    ]
}

/// Identifies the run at `run` (with `changes` on its configuration), starting from `start`,
/// fitting `keys` (empty: the default set); writes the TOML block to `out` (default:
/// `identified.toml` in the run folder) and the validation plot beside it.
pub fn run(
    run: &Path,
    changes: &Changes,
    start: Start,
    keys: &[ParamKey],
    out: Option<PathBuf>,
) -> anyhow::Result<Identified> {
    let mut loaded = replay::load(run, changes)?;
    if start == Start::Model {
        let mut sets = model_as_plant(&loaded);
        sets.extend(changes.overrides.iter().cloned());
        loaded.scenario = loaded.scenario.with_overrides(&sets)?;
    }
    let (trace, mut warnings) = trace_of(&loaded)?;
    warnings.extend(loaded.source.warnings.iter().cloned());
    let options = Options {
        params: keys.to_vec(),
        ..Options::default()
    };
    let fit = twip_identify::identify(&trace, &loaded.scenario, &options)?;
    let folder = loaded.playback.path.parent().unwrap_or(Path::new(".")).to_owned();
    let toml_path = out.unwrap_or_else(|| folder.join("identified.toml"));
    std::fs::write(&toml_path, fit.toml_block()).with_context(|| format!("cannot write {}", toml_path.display()))?;
    let plot_dir = toml_path.parent().unwrap_or(Path::new(".")).join("identify");
    std::fs::create_dir_all(&plot_dir).with_context(|| format!("cannot create {}", plot_dir.display()))?;
    let plots = fit.write_plots(&plot_dir)?;
    Ok(Identified {
        loaded,
        fit,
        warnings,
        toml_path,
        plots,
    })
}
