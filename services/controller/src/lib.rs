//! The controller process: [`Controller::step`] on a fixed-period loop with absolute deadlines.
//!
//! Each cycle takes the newest state sample, runs the same step function as the lockstep
//! simulation (the predictor bridges the sample's age plus τ, from the sample's own time stamp
//! to the command's acting instant) and publishes the torque. When the plant goes silent the
//! controller stops commanding and reports it. State samples are accepted only from the plant
//! that holds the rig's plant role ([`Origin`]). Every control period that passes without a
//! fresh command (a skipped or late wake-up) counts against `rig.max_deadline_miss_fraction`.

pub mod redesign;

use crate::redesign::Redesigner;
use std::sync::atomic::{AtomicBool, Ordering};
use twip_common::exit::RigExit;
use twip_common::health::{Watchdog, all_finite};
use twip_common::roles::Origin;
use twip_common::service::{EventLog, STATS_PERIOD_NS, is_stall, linger};
use twip_common::supervision;
use twip_common::timing::LoopStats;
use twip_common::transport::{Beacon, RigNode, connect_now, publish, wait_notified};
use twip_config::Scenario;
use twip_config::WakeName;
use twip_config::faults::{FaultClock, controller_faults};
use twip_controller::{Design, Measurement, StepStatus};
use twip_runtime::{PeriodicLoop, monotonic_now_ns, sleep_until_ns};
use twip_shared_types::payload::{
    EventKind, Phase, RigEvent, Role, STATE_FINISHED, StateSample, TimingStats, TorqueSample,
};

/// This many fresh samples in a row with an identical state of non-zero velocity is a frozen
/// sensor: a moving pendulum never repeats its state exactly.
pub const FROZEN_SENSOR_SAMPLES: u64 = 20;

/// Runs the controller process.
pub fn run(scenario: &Scenario, stop: &AtomicBool) -> anyhow::Result<RigExit> {
    let rt = &scenario.realtime;
    let design = Design::new(scenario.design)?;
    let mut node = RigNode::create(&rt.rig_name, Role::Controller)?;
    let state_sub = node.subscriber::<StateSample>(&node.names.state, 16)?;
    let torque_pub = node.publisher::<TorqueSample>(&node.names.torque)?;
    let stats_pub = node.publisher::<TimingStats>(&node.names.stats)?;
    let events = EventLog::new(node.publisher::<RigEvent>(&node.names.events)?, Role::Controller);
    let mut beacon = Beacon::new(&node, Role::Controller)?;
    // controller.wake = "event": sleep until the plant says a state sample is out (anyone may
    // notify: a wake-up only leads to a drain, which checks each sample's origin).
    let state_ready = match rt.wake {
        WakeName::Event => Some(node.listener(&node.names.state_ready)?),
        WakeName::Poll => None,
    };
    node.announce(&[
        ("torque", torque_pub.id().value()),
        ("stats", stats_pub.id().value()),
        ("events", events.publisher_id()),
        ("heartbeat", beacon.publisher_id()),
    ])?;
    let mut state_origin = Origin::new(&rt.rig_name, Role::Plant, "state");
    // `controller.delay = "measured"`: designs are re-solved on a worker thread, started before
    // the scheduling below (per thread) so it never runs at the loop's priority.
    let mut redesigner = match scenario.measured_delay {
        Some(_) => Some(Redesigner::spawn(scenario.design)?),
        None => None,
    };
    // The loop's statistics before the memory is locked, so they are resident when first touched.
    let period = scenario.period_ns;
    let mut stats = LoopStats::new(Role::Controller, period);
    let report = twip_runtime::rt_setup::apply(&rt.controller_rt);
    tracing::info!("controller scheduling: {report}");

    // Arming: announce readiness until the plant names the motion start.
    let armed_at = monotonic_now_ns();
    let start_ns = loop {
        let now = monotonic_now_ns();
        if stop.load(Ordering::Relaxed) {
            return Ok(stop_outcome());
        }
        beacon.poll(now, Phase::Ready);
        let mut start = 0;
        state_origin.drain(&state_sub, |s| start = start.max(s.motion_start_ns), |_, _| {});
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

    // Ports connected before the start, so that the first command and report do not pay for it.
    connect_now(&torque_pub);
    connect_now(&stats_pub);
    events.connect();
    let mut controller = scenario.controller(design, start_ns);
    // Each cycle wakes `lead` before its sample instant (the plant's, on the same grid) and
    // waits for the sample there, so only the transport and the wait separate the two.
    let lead = scenario.controller_wake_lead_ns();
    let mut timer = PeriodicLoop::new(period, start_ns.saturating_sub(lead))?;
    let mut watchdog = Watchdog::new(rt.plant_timeout_ns, start_ns);
    let mut newest: Option<StateSample> = None;
    let mut seq = 0u64;
    let mut next_stats_ns = start_ns + STATS_PERIOD_NS;
    let mut outcome = RigExit::Finished;
    let mut foreign_samples = false;
    // The periods the miss budget is a fraction of: the whole run's; until stopped, those so far
    // (at least a minute's, so that one early miss is not a blown budget).
    let budget_periods = |now: u64| {
        if scenario.until_stopped() {
            (now.saturating_sub(start_ns) / period).max(60_000_000_000 / period)
        } else {
            scenario.duration_ns / period
        }
    };
    let mut budget_reported = false;
    let faults = &scenario.faults;
    let mut fault_clock = FaultClock::default();
    let mut frozen = FrozenSensorCheck::default();
    let mut rejecting = false;

    loop {
        let tick = timer.wait_next();
        stats.woke(&tick);
        // Periods a late wake-up skipped got no command.
        stats.periods_without_command += tick.skipped;
        if is_stall(tick.lateness_ns, period) {
            events.send(tick.woke_ns, EventKind::Stalled, tick.lateness_ns as f64 / 1e9);
        }
        let since_start = tick.woke_ns.saturating_sub(start_ns);
        fault_clock.update(faults, Role::Controller, since_start, |edge| {
            events.fault(tick.woke_ns, edge.event())
        });
        let (stall_until, nan_torque) = controller_faults(faults, since_start);
        if let Some(until) = stall_until {
            // The schedule's controller stall: the loop blocks, as a real stall would.
            sleep_until_ns(start_ns + until);
            continue;
        }
        if stop.load(Ordering::Relaxed) {
            outcome = stop_outcome();
            events.send(tick.woke_ns, supervision::stop_event(), 0.0);
            break;
        }
        // The plant samples on the same grid: wait (busy-polling or asleep on the plant's event,
        // bounded by sample_wait_s either way) for the sample of this deadline, so the command is
        // computed from a state as fresh as the transport allows.
        let mut fresh = false;
        let mut foreign_first = false;
        let mut rejected = None;
        let sample_due_ns = tick.deadline_ns + lead;
        let wait_until = sample_due_ns + rt.sample_wait_ns;
        loop {
            state_origin.drain(
                &state_sub,
                |s| {
                    if !all_finite(&s.state) {
                        stats.rejected_samples += 1;
                        rejected = s.state.iter().copied().find(|v| !v.is_finite());
                        return;
                    }
                    if stats.sequence.accept(s.seq) {
                        newest = Some(s);
                        fresh = true;
                    }
                },
                |_, first| {
                    stats.foreign_samples += 1;
                    foreign_first |= first;
                },
            );
            let current = newest.is_some_and(|s| s.sampled_ns >= sample_due_ns || s.flags & STATE_FINISHED != 0);
            let now = monotonic_now_ns();
            if current || now >= wait_until {
                break;
            }
            match &state_ready {
                Some(listener) if wait_notified(listener, wait_until - now) => {}
                _ => std::hint::spin_loop(),
            }
        }
        let now = monotonic_now_ns();
        // One event per burst of rejected samples.
        match rejected {
            Some(value) if !rejecting => events.send(now, EventKind::SampleRejected, value),
            _ => {}
        }
        rejecting = rejected.is_some();
        if foreign_first {
            foreign_samples = true;
            events.send(now, EventKind::ForeignSample, stats.foreign_samples as f64);
        }
        if fresh {
            watchdog.feed(now);
        } else {
            stats.stale_cycles += 1;
        }
        if watchdog.expired(now) {
            let silence = watchdog.silence_ns(now) as f64 / 1e9;
            tracing::error!("controller: no state sample for {silence:.3} s: the plant is lost; commanding stops");
            events.send(now, EventKind::PlantLost, silence);
            outcome = RigExit::ServiceFailed;
            break;
        }
        let Some(sample) = newest else {
            stats.periods_without_command += 1;
            continue;
        };
        if sample.flags & STATE_FINISHED != 0 {
            break;
        }
        if fresh && frozen.note(&sample.state) {
            tracing::error!(
                "controller: the same state for {FROZEN_SENSOR_SAMPLES} samples in a row: the sensor is frozen; \
                 commanding stops"
            );
            events.send(now, EventKind::FrozenSensor, FROZEN_SENSOR_SAMPLES as f64);
            outcome = RigExit::SensorFrozen;
            break;
        }
        // When commands really acted (a measured delay learns from it), and a re-solved design
        // swapped in here, between two steps.
        if sample.acting_issued_ns != 0 {
            controller.observe_acting(sample.acting_issued_ns, sample.acting_since_ns);
        }
        if let Some(redesigner) = redesigner.as_mut() {
            redesigner.at_cycle_boundary(&mut controller);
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
            torque_nm: if nan_torque { f64::NAN } else { out.torque_nm },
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
        if stats.done(&tick, done, rt.lateness_budget_ns) {
            stats.periods_without_command += 1; // the command came too late for its period
        }
        let fraction = stats.periods_without_command as f64 / budget_periods(done).max(1) as f64;
        if !budget_reported && fraction > rt.max_deadline_miss_fraction {
            budget_reported = true;
            tracing::error!(
                "controller: {} control periods without a fresh command ({:.2} % of the run) exceed \
                 rig.max_deadline_miss_fraction = {}",
                stats.periods_without_command,
                100.0 * fraction,
                rt.max_deadline_miss_fraction
            );
            events.send(done, EventKind::DeadlineBudgetExceeded, fraction);
        }
        beacon.poll(done, Phase::Running);
        if done >= next_stats_ns {
            publish(&stats_pub, stats.report(done, false));
            next_stats_ns = done + STATS_PERIOD_NS;
        }
    }

    let now = monotonic_now_ns();
    publish(&stats_pub, stats.report(now, true));
    // Against the periods that elapsed (a run cut short is judged on what it ran).
    let elapsed_periods = stats.cycles + stats.skipped_cycles;
    let allowed = rt.max_deadline_miss_fraction * elapsed_periods as f64;
    if outcome == RigExit::Finished && stats.periods_without_command as f64 > allowed {
        tracing::error!(
            "controller: {} of {elapsed_periods} control periods without a fresh command (skipped, or lateness + \
             compute > {} µs) exceed rig.max_deadline_miss_fraction = {}",
            stats.periods_without_command,
            rt.lateness_budget_ns / 1000,
            rt.max_deadline_miss_fraction,
        );
        outcome = RigExit::DeadlineBudgetExceeded;
    }
    if outcome == RigExit::Finished && foreign_samples {
        tracing::error!(
            "controller: {} state samples came from a publisher other than the armed plant (all rejected)",
            stats.foreign_samples
        );
        outcome = RigExit::ForeignPublisher;
    }
    if let Some(estimate) = controller.delay_estimate_ns() {
        tracing::info!(
            "controller: measured delay {:.3} ms at the end; {} designs re-solved, {} swapped in, design τ {:.3} ms",
            estimate as f64 / 1e6,
            redesigner.as_ref().map_or(0, |r| r.solved()),
            controller.designs_installed(),
            controller.design().params.delay_s * 1e3
        );
    }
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
    beacon.send(now, phase);
    linger(&mut beacon, phase, stop);
    Ok(outcome)
}

/// Counts fresh samples whose state repeats the previous one bit for bit while its velocities
/// are not zero: a moving pendulum cannot be in the same state twice, a resting one can.
#[derive(Default)]
struct FrozenSensorCheck {
    last: Option<[u64; 4]>,
    repeats: u64,
}

impl FrozenSensorCheck {
    /// Notes a fresh sample's state; true once it repeated [`FROZEN_SENSOR_SAMPLES`] times.
    fn note(&mut self, state: &[f64; 4]) -> bool {
        let bits = state.map(f64::to_bits);
        let moving = state[1] != 0.0 || state[3] != 0.0;
        if moving && self.last == Some(bits) {
            self.repeats += 1;
        } else {
            self.repeats = 0;
            self.last = Some(bits);
        }
        self.repeats >= FROZEN_SENSOR_SAMPLES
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

/// The step status as a wire code.
fn status_code(status: StepStatus) -> u32 {
    match status {
        StepStatus::Ok => 0,
        StepStatus::BeforeStart => 1,
        StepStatus::NonFiniteMeasurement => 2,
        StepStatus::MeasurementTooOld => 3,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_a_moving_state_that_repeats_is_a_frozen_sensor() {
        let mut resting = FrozenSensorCheck::default();
        assert!(
            (0..100).all(|_| !resting.note(&[0.01, 0.0, 2.0, 0.0])),
            "at rest a state may repeat"
        );
        let mut frozen = FrozenSensorCheck::default();
        let moving = [0.01, 0.2, 2.0, -0.1];
        let fired: Vec<bool> = (0..=FROZEN_SENSOR_SAMPLES).map(|_| frozen.note(&moving)).collect();
        assert_eq!(fired.iter().position(|f| *f), Some(FROZEN_SENSOR_SAMPLES as usize));
        let mut live = FrozenSensorCheck::default();
        assert!((0..100).all(|i| !live.note(&[0.01, 0.2 + f64::from(i) * 1e-9, 2.0, -0.1])));
    }
}
