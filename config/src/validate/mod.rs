//! Validation of a deserialized [`LaunchFile`] into a [`Scenario`]: each section's keys on their
//! own first (one module per section), then the rules between keys (`cross_keys`), then the
//! cores' types are built. Every error comes from one [`Checker`], so it names the key, the value,
//! the allowed range and the file or `--set` that gave the value.

mod can;
mod controller;
mod cross_keys;
mod emulator;
mod faults;
mod hardware;
mod monitor;
mod plant;
mod rig;

pub use cross_keys::WATCHDOG_MIN_PERIODS;
pub use rig::MAX_DURATION_S;

use crate::checker::Checker;
use crate::error::ConfigError;
use crate::overrides::SetKey;
use crate::scenario::Scenario;
use crate::schema::LaunchFile;
use std::path::Path;
use twip_shared_types::seconds_to_ns;

/// Validates `file` (read from `path`, `set` the keys given by `--set`) into a [`Scenario`].
pub(crate) fn scenario(file: LaunchFile, path: &Path, set: &[SetKey]) -> Result<Scenario, ConfigError> {
    let check = Checker::new(path, set);
    let (c, p) = (&file.controller, &file.plant);
    rig::check(&check, &file.rig)?;
    controller::check(&check, &file)?;
    plant::check(&check, &file)?;
    let grid = cross_keys::check(&check, &file)?;
    let controller_rt = rig::scheduling(&check, "controller.rt", &c.rt)?;
    let plant_rt = rig::scheduling(&check, "plant.rt", &p.rt)?;
    let plant = plant::config(p, &file.model, grid.step_ns);
    let faults = faults::validate(&check, &file.faults, &file.rig)?;
    let hardware = hardware::validate(&check, p, &file.emulator, &plant, grid.period_ns)?;
    let monitor = monitor::validate(&check, &file.monitor)?;
    let external = controller::external(&check, c)?;
    Ok(Scenario {
        source: path.to_owned(),
        design: controller::design(&file),
        law: controller::law(c, p, &grid),
        measured_delay: controller::measured_delay(c),
        law_name: c.law,
        control_law: controller::control_law(c),
        external,
        realtime: rig::realtime(&file, &grid, controller_rt, plant_rt),
        duration_ns: seconds_to_ns(file.rig.duration_s),
        out_dir: file.rig.out_dir.clone(),
        period_ns: grid.period_ns,
        plant,
        faults,
        hardware,
        monitor,
        file,
    })
}
