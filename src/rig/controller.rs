//! The controller process: [`Controller::step`] on a fixed-period loop with absolute deadlines.
//!
//! Each cycle takes the newest state sample, runs the same step function as the lockstep
//! simulation (the predictor bridges the sample's age plus τ, from the sample's own time stamp
//! to the command's acting instant) and publishes the torque. When the plant goes silent the
//! controller stops commanding and reports it.

use crate::config::Scenario;
use crate::rig::health::{Watchdog, all_finite};
use crate::rig::plant::linger;
use crate::rig::timing::LoopStats;
use crate::rig::transport::{Beacon, RigNode, drain, publish};
use std::sync::atomic::{AtomicBool, Ordering};
use twip_controller::{Controller, Design, Measurement, StepStatus};
use twip_runtime::{PeriodicLoop, monotonic_now_ns, sleep_until_ns};
use twip_shared_types::payload::{Phase, Role, STATE_FINISHED, StateSample, TimingStats, TorqueSample};

/// How a controller run ended; also its process exit code.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ControllerOutcome {
    /// The plant reported the end of the run (or its fall) and the timing stayed in budget.
    Finished = 0,
    /// The plant went silent; the controller stopped commanding.
    PlantLost = 3,
    /// More deadline misses than `rig.max_deadline_miss_fraction` of the cycles.
    DeadlineBudgetExceeded = 4,
    /// Stopped on request.
    Stopped = 130,
}

const STATS_PERIOD_NS: u64 = 250_000_000;

/// Runs the controller process.
pub fn run(scenario: &Scenario, stop: &AtomicBool) -> anyhow::Result<ControllerOutcome> {
    let rt = &scenario.realtime;
    let design = Design::new(scenario.design)?;
    let node = RigNode::create(&rt.rig_name, Role::Controller)?;
    let state_sub = node.subscriber::<StateSample>(&node.names.state, 16)?;
    let torque_pub = node.publisher::<TorqueSample>(&node.names.torque)?;
    let stats_pub = node.publisher::<TimingStats>(&node.names.stats)?;
    let mut beacon = Beacon::new(&node, Role::Controller)?;
    let report = twip_runtime::rt_setup::apply(&rt.controller_rt);
    tracing::info!("controller scheduling: {report}");

    // Arming: announce readiness until the plant names the motion start.
    let armed_at = monotonic_now_ns();
    let start_ns = loop {
        let now = monotonic_now_ns();
        if stop.load(Ordering::Relaxed) {
            return Ok(ControllerOutcome::Stopped);
        }
        beacon.poll(now, Phase::Ready);
        let mut start = 0;
        drain(&state_sub, |s| start = start.max(s.motion_start_ns));
        if start != 0 {
            break start;
        }
        if now - armed_at > rt.connect_timeout_ns {
            anyhow::bail!(
                "no plant announced a motion start within rig.connect_timeout_s = {} s",
                rt.connect_timeout_ns as f64 / 1e9
            );
        }
        sleep_until_ns(now + 1_000_000);
    };

    let period = scenario.period_ns;
    let mut controller = Controller::new(design, scenario.law, start_ns);
    let mut timer = PeriodicLoop::new(period, start_ns)?;
    let mut stats = LoopStats::new(Role::Controller, period);
    let mut watchdog = Watchdog::new(rt.plant_timeout_ns, start_ns);
    let mut newest: Option<StateSample> = None;
    let mut seq = 0u64;
    let mut next_stats_ns = start_ns + STATS_PERIOD_NS;
    let mut outcome = ControllerOutcome::Finished;

    loop {
        let tick = timer.wait_next();
        stats.woke(&tick);
        if stop.load(Ordering::Relaxed) {
            outcome = ControllerOutcome::Stopped;
            break;
        }
        // The plant samples on the same grid: wait (busy-polling, bounded) for the sample of this
        // deadline, so the command is computed from a state as fresh as the transport allows.
        let mut fresh = false;
        let wait_until = tick.deadline_ns + rt.sample_wait_ns;
        loop {
            drain(&state_sub, |s| {
                if !all_finite(&s.state) {
                    stats.rejected_samples += 1;
                    return;
                }
                if stats.sequence.accept(s.seq) {
                    newest = Some(s);
                    fresh = true;
                }
            });
            let current = newest.is_some_and(|s| s.sampled_ns >= tick.deadline_ns || s.flags & STATE_FINISHED != 0);
            if current || monotonic_now_ns() >= wait_until {
                break;
            }
            std::hint::spin_loop();
        }
        let now = monotonic_now_ns();
        if fresh {
            watchdog.feed(now);
        } else {
            stats.stale_cycles += 1;
        }
        if watchdog.expired(now) {
            tracing::error!(
                "controller: no state sample for {:.3} s: the plant is lost; commanding stops",
                watchdog.silence_ns(now) as f64 / 1e9
            );
            outcome = ControllerOutcome::PlantLost;
            break;
        }
        let Some(sample) = newest else { continue };
        if sample.flags & STATE_FINISHED != 0 {
            break;
        }
        let out = controller.step(
            &Measurement {
                sampled_ns: sample.sampled_ns,
                state: sample.state,
            },
            now,
        );
        let command = TorqueSample {
            seq,
            issued_ns: out.issued_ns,
            acts_at_ns: out.acts_at_ns,
            sent_ns: monotonic_now_ns(),
            state_seq: sample.seq,
            state_sampled_ns: sample.sampled_ns,
            torque_nm: out.torque_nm,
            u0_nm: out.u0,
            u1_nm: out.u1,
            s: out.s,
            status: status_code(out.status),
            reserved: 0,
        };
        publish(&torque_pub, command);
        seq += 1;
        let done = monotonic_now_ns();
        stats.sample_age.record(now.saturating_sub(sample.sampled_ns));
        stats.done(&tick, done, rt.lateness_budget_ns);
        beacon.poll(done, Phase::Running);
        if done >= next_stats_ns {
            publish(&stats_pub, stats.report(done, false));
            next_stats_ns = done + STATS_PERIOD_NS;
        }
    }

    let now = monotonic_now_ns();
    publish(&stats_pub, stats.report(now, true));
    let allowed = rt.max_deadline_miss_fraction * (stats.cycles + stats.skipped_cycles) as f64;
    if outcome == ControllerOutcome::Finished && stats.deadline_misses as f64 > allowed {
        tracing::error!(
            "controller: {} deadline misses (lateness + compute > {} µs) exceed rig.max_deadline_miss_fraction = {} \
             of {} cycles",
            stats.deadline_misses,
            rt.lateness_budget_ns / 1000,
            rt.max_deadline_miss_fraction,
            stats.cycles + stats.skipped_cycles
        );
        outcome = ControllerOutcome::DeadlineBudgetExceeded;
    }
    let l = stats.wake_lateness.summary();
    tracing::info!(
        "controller: {} cycles, wake-up lateness p50 {} µs p99 {} µs max {} µs, {} misses, {} skipped",
        stats.cycles,
        l.p50_ns / 1000,
        l.p99_ns / 1000,
        l.max_ns / 1000,
        stats.deadline_misses,
        stats.skipped_cycles
    );
    let phase = if outcome == ControllerOutcome::Finished {
        Phase::Finished
    } else {
        Phase::Faulted
    };
    beacon.send(now, phase);
    linger(&mut beacon, phase, stop);
    Ok(outcome)
}

/// The step status as a wire code.
fn status_code(status: StepStatus) -> u32 {
    match status {
        StepStatus::Ok => 0,
        StepStatus::BeforeStart => 1,
        StepStatus::NonFiniteMeasurement => 2,
        StepStatus::MeasurementTooOld => 3,
    }
}
