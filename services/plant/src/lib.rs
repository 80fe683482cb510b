//! The plant process: the TWIP model advanced in real time, with the injected delay and disturbances.
//!
//! The model's time is the wall clock. The loop wakes every sensor period on absolute deadlines
//! (a late wake-up catches up, never drifts). At each wake-up it takes the torque commands that
//! arrived and queues them in the core's delay line under their own stamps (a command stamped t
//! acts exactly from t + τ: the RK4 step containing that instant is split), integrates up to the
//! wake-up instant itself and publishes the state sampled there, so the plant's own wake-up
//! lateness is never part of a sample's age. Then it integrates ahead, but only as far as no
//! command still unsent could act: τ − [`IN_FLIGHT_GUARD_NS`] past the wake-up for a constant τ,
//! not at all for a varying one. Every command that reaches the plant within that guard of its
//! stamp therefore acts exactly τ after it, for every τ ≥ 0, τ = 0 included; one in flight
//! longer acts late, and the achieved-delay statistics show by how much.
//!
//! Safety: torque commands are accepted only from the controller that holds the rig's
//! controller role ([`Origin`](twip_common::roles::Origin)); anything else is rejected, counted
//! and reported. A watchdog latches zero torque at the first integrator step
//! `plant.controller_timeout_s` after the last command's own stamp (a real motor must not keep
//! its last command), and so do a recording failure of the monitor and the loss of the launcher.

mod arming;
mod cycle;
mod ports;

use crate::cycle::{Motion, Records};
use crate::ports::Ports;
use std::sync::atomic::AtomicBool;
use twip_common::exit::RigExit;
use twip_common::service::linger;
use twip_common::supervision;
use twip_common::transport::publish;
use twip_config::Scenario;
use twip_runtime::monotonic_now_ns;
use twip_shared_types::payload::{EventKind, Phase};

/// Runs the plant process until the end of the run, a fall, a lost controller or `stop`.
pub fn run(scenario: &Scenario, stop: &AtomicBool) -> anyhow::Result<RigExit> {
    let mut ports = Ports::open(&scenario.realtime)?;
    let records = Records::new(scenario);
    let report = twip_runtime::rt_setup::apply(&scenario.realtime.plant_rt);
    tracing::info!("plant scheduling: {report}");

    let start_ns = match arming::arm(&mut ports, scenario, stop)? {
        Ok(start_ns) => start_ns,
        Err(operator) => return Ok(before_motion(&mut ports, operator, stop)),
    };
    ports.connect();
    let mut motion = Motion::new(scenario, stop, start_ns, records)?;
    if let Some(outcome) = arming::announce_start(&mut ports, scenario, start_ns) {
        return Ok(before_motion(&mut ports, Some(outcome), stop));
    }
    ports.events.send(start_ns, EventKind::MotionStarted, 0.0);

    let outcome = loop {
        let tick = motion.timer.wait_next();
        if let Some(outcome) = motion.cycle(&mut ports, tick) {
            break outcome;
        }
    };
    Ok(finish(scenario, &mut ports, &mut motion, outcome, stop))
}

/// The end of a run stopped before its motion: by a signal, or by an operator (the last
/// heartbeat then says faulted, and the peers have the finished sample).
fn before_motion(ports: &mut Ports, operator: Option<RigExit>, stop: &AtomicBool) -> RigExit {
    let Some(outcome) = operator else {
        return stop_outcome();
    };
    ports.beacon.send(monotonic_now_ns(), Phase::Faulted);
    linger(&mut ports.beacon, Phase::Faulted, stop);
    outcome
}

/// Teardown: the final verdict and report, the last heartbeat, and the linger that lets the
/// peers read the last samples.
fn finish(
    scenario: &Scenario,
    ports: &mut Ports,
    motion: &mut Motion,
    mut outcome: RigExit,
    stop: &AtomicBool,
) -> RigExit {
    let foreign_commands = motion.foreign_commands;
    let stats = &mut motion.stats;
    if foreign_commands && outcome == RigExit::Finished {
        tracing::error!(
            "plant: {} torque commands came from a publisher other than the armed controller (all rejected)",
            stats.foreign_samples
        );
        outcome = RigExit::ForeignPublisher;
    }

    let now = monotonic_now_ns();
    publish(&ports.stats_pub, stats.report(now, true));
    twip_common::trace::write_part_or_warn(&scenario.out_dir, &stats.stages);
    let phase = if outcome == RigExit::Finished {
        Phase::Finished
    } else {
        Phase::Faulted
    };
    ports.beacon.send(now, phase);
    let a = stats.achieved_delay.summary();
    tracing::info!(
        "plant: {} steps; injected τ = {} µs achieved p50 {} µs, p99 {} µs; wake-up lateness p50 {} µs, p99 {} µs",
        stats.cycles,
        scenario.plant.input_delay_ns / 1000,
        a.p50_ns / 1000,
        a.p99_ns / 1000,
        stats.wake_lateness.summary().p50_ns / 1000,
        stats.wake_lateness.summary().p99_ns / 1000
    );
    linger(&mut ports.beacon, phase, stop);
    outcome
}

/// How long a command may be in flight (stamped by the controller, not yet drained here) and
/// still act exactly τ after its stamp: the plant integrates ahead of its wake-up by at most
/// τ minus this. One that takes longer acts late, and the achieved delays show by how much.
pub const IN_FLIGHT_GUARD_NS: u64 = 200_000;

/// How far past its wake-up the plant may integrate, ns: τ − [`IN_FLIGHT_GUARD_NS`] for a
/// constant τ (a command still unsent is stamped after the wake-up, so it acts after that);
/// zero when τ varies, since a draw may be any delay ≥ 0.
pub fn safe_lookahead_ns(plant: &twip_plant::PlantConfig) -> u64 {
    if plant.delay.is_constant() {
        plant.input_delay_ns.saturating_sub(IN_FLIGHT_GUARD_NS)
    } else {
        0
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
