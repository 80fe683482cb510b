//! The controller process: [`Controller::step`](twip_controller::Controller::step) on a
//! fixed-period loop with absolute deadlines, or (`controller.trigger = "sample"`) on each state
//! sample as it arrives, the same cycle paced by the plant's or the device's samples.
//!
//! Each cycle takes the newest state sample, runs the same step function as the lockstep
//! simulation (the predictor bridges the sample's age plus τ, from the sample's own time stamp
//! to the command's acting instant) and publishes the torque. When the plant goes silent the
//! controller stops commanding and reports it. State samples are accepted only from the plant
//! that holds the rig's plant role ([`Origin`](twip_common::roles::Origin)). Every control period that passes without a
//! fresh command (a skipped or late wake-up) counts against `rig.max_deadline_miss_fraction`.

mod arming;
mod cycle;
pub mod external;
mod operate;
mod pacing;
mod ports;
pub mod redesign;

use crate::cycle::Control;
use crate::external::ExternalLaw;
use crate::operate::LiveParams;
use crate::ports::Ports;
use crate::redesign::Redesigner;
use std::sync::atomic::AtomicBool;
use twip_common::exit::RigExit;
use twip_common::service::linger;
use twip_common::supervision;
use twip_common::timing::LoopStats;
use twip_common::transport::publish;
use twip_config::Scenario;
use twip_controller::Design;
use twip_runtime::monotonic_now_ns;
use twip_shared_types::payload::{EventKind, Phase, Role, StageSet};

/// This many fresh samples in a row with an identical state of non-zero velocity is a frozen
/// sensor: a moving pendulum never repeats its state exactly.
pub const FROZEN_SENSOR_SAMPLES: u64 = 20;

/// Runs the controller process.
pub fn run(scenario: &Scenario, stop: &AtomicBool) -> anyhow::Result<RigExit> {
    let rt = &scenario.realtime;
    let design = Design::new(scenario.design)?;
    // Live parameters (`twip-rig param`): a worker thread with its own node, started before the
    // scheduling below (per thread), its publisher in the role claim. An external law has none:
    // the worker answers so (and never offers the loop a change).
    let (live, extra) = LiveParams::spawn(scenario)?;
    let live = Some(live);
    let mut ports = ports::open(rt, &extra)?;
    // `controller.law = "external"`: the client starts before the scheduling below, so it
    // inherits neither the loop's CPU nor its priority, and is connected before the plant may
    // start the motion (the ready heartbeat waits for it).
    let mut external = match &scenario.external {
        Some(config) => match start_external(&ports, scenario, config, stop) {
            Ok(law) => Some(law),
            Err(outcome) => {
                // Long enough for the launcher to read the event that names the failure.
                ports.beacon.send(monotonic_now_ns(), Phase::Faulted);
                linger(&mut ports.beacon, Phase::Faulted, stop);
                return Ok(outcome);
            }
        },
        None => None,
    };
    // `controller.delay = "measured"`: designs are re-solved on a worker thread, started before
    // the scheduling below (per thread) so it never runs at the loop's priority.
    let redesigner = match scenario.measured_delay {
        Some(_) => Some(Redesigner::spawn(scenario.design)?),
        None => None,
    };
    // The loop's statistics before the memory is locked, so they are resident when first touched.
    let stats =
        LoopStats::new(Role::Controller, scenario.controller_cycle_ns()).with_stages(StageSet::Controller, rt.trace_ns);
    let report = twip_runtime::rt_setup::apply(&rt.controller_rt);
    tracing::info!("controller scheduling: {report}");

    let Some(start_ns) = arming::arm(&mut ports, rt, stop)? else {
        if let Some(law) = external.as_mut() {
            law.finish();
        }
        return Ok(stop_outcome());
    };
    ports.connect();
    if let Some(law) = external.as_mut() {
        law.set_motion_start(start_ns);
    }
    let mut control =
        Control::new(scenario, stop, design, start_ns, stats, redesigner, external)?.with_live_params(live);

    let outcome = loop {
        let tick = control.next_tick(&mut ports);
        if let Some(outcome) = control.cycle(&mut ports, tick) {
            break outcome;
        }
    };
    Ok(finish(scenario, &mut ports, &mut control, outcome, stop))
}

/// Teardown: the final report, the verdict on the run's periods and samples, the summary, the
/// last heartbeat, and the linger that lets the peers read the last samples.
fn finish(
    scenario: &Scenario,
    ports: &mut Ports<impl Fn(u64) -> bool>,
    control: &mut Control,
    outcome: RigExit,
    stop: &AtomicBool,
) -> RigExit {
    let now = monotonic_now_ns();
    if let Some(law) = control.external.as_mut() {
        law.finish();
    }
    publish(&ports.stats_pub, control.stats.report(now, true));
    twip_common::trace::write_part_or_warn(&scenario.out_dir, &control.stats.stages);
    let outcome = verdict(scenario, control, outcome);
    if outcome == RigExit::ExternalRejected {
        ports
            .events
            .send(now, EventKind::ExternalFault, f64::from(outcome.code()));
    }
    if let Some(estimate) = control.controller.delay_estimate_ns() {
        tracing::info!(
            "controller: measured delay {:.3} ms at the end; {} designs re-solved, {} swapped in, design τ {:.3} ms",
            estimate as f64 / 1e6,
            control.redesigner.as_ref().map_or(0, |r| r.solved()),
            control.controller.designs_installed(),
            control.controller.design().params.delay_s * 1e3
        );
    }
    let stats = &control.stats;
    let l = stats.wake_lateness.summary();
    tracing::info!(
        "controller: {} cycles, wake-up lateness p50 {} µs p99 {} µs max {} µs, {} late, {} skipped, {} periods \
         without a fresh command",
        stats.cycles,
        l.p50_ns / 1000,
        l.p99_ns / 1000,
        l.max_ns / 1000,
        stats.deadline_misses,
        stats.skipped_cycles,
        stats.periods_without_command
    );
    let phase = if outcome == RigExit::Finished {
        Phase::Finished
    } else {
        Phase::Faulted
    };
    ports.beacon.send(now, phase);
    linger(&mut ports.beacon, phase, stop);
    outcome
}

/// A run that finished is judged on the periods that elapsed (a run cut short on what it ran)
/// against `rig.max_deadline_miss_fraction`, then on foreign state samples.
fn verdict(scenario: &Scenario, control: &Control, outcome: RigExit) -> RigExit {
    let rt = &scenario.realtime;
    let stats = &control.stats;
    let elapsed_periods = stats.cycles + stats.skipped_cycles;
    if let Some(law) = control.external.as_ref()
        && let Some(failed) = law.verdict(stats.external.missed, elapsed_periods)
        && outcome == RigExit::Finished
    {
        return failed;
    }
    let allowed = rt.max_deadline_miss_fraction * elapsed_periods as f64;
    if outcome == RigExit::Finished && stats.periods_without_command as f64 > allowed {
        tracing::error!(
            "controller: {} of {elapsed_periods} control periods without a fresh command (skipped, or lateness + \
             compute > {} µs) exceed rig.max_deadline_miss_fraction = {}",
            stats.periods_without_command,
            rt.lateness_budget_ns / 1000,
            rt.max_deadline_miss_fraction,
        );
        return RigExit::DeadlineBudgetExceeded;
    }
    if outcome == RigExit::Finished && control.foreign_samples {
        tracing::error!(
            "controller: {} state samples came from a publisher other than the armed plant (all rejected)",
            stats.foreign_samples
        );
        return RigExit::ForeignPublisher;
    }
    outcome
}

/// Starts the external controller and waits for it to connect; the outcome when it cannot.
fn start_external(
    ports: &Ports<impl Fn(u64) -> bool>,
    scenario: &Scenario,
    config: &twip_config::ExternalConfig,
    stop: &AtomicBool,
) -> Result<ExternalLaw, RigExit> {
    let failed = |message: String| {
        tracing::error!("controller: {message}");
        ports.events.send(
            monotonic_now_ns(),
            EventKind::ExternalFault,
            f64::from(RigExit::ExternalFailed.code()),
        );
        RigExit::ExternalFailed
    };
    let mut law = ExternalLaw::start(&ports.node, scenario, config).map_err(|e| failed(format!("{e:#}")))?;
    match law.wait_connected(scenario.realtime.connect_timeout_ns, stop) {
        Ok(()) => Ok(law),
        Err(_) if stop.load(std::sync::atomic::Ordering::Relaxed) => Err(stop_outcome()),
        Err(message) => Err(failed(message)),
    }
}

/// Why a stop was requested: the launcher died, or Ctrl-C / SIGTERM.
fn stop_outcome() -> RigExit {
    if supervision::launcher_lost() {
        RigExit::LauncherLost
    } else {
        RigExit::Stopped
    }
}
