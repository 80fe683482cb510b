//! Arming: the plant is the time master; it names the start instant once every peer is up.

use crate::cycle::{STOPS_ONLY, answer_stop};
use crate::ports::Ports;
use std::sync::atomic::{AtomicBool, Ordering};
use twip_common::exit::RigExit;
use twip_common::transport::drain;
use twip_config::Scenario;
use twip_runtime::{monotonic_now_ns, sleep_until_ns};
use twip_shared_types::payload::{Phase, Role};

/// Delay between the moment every peer is ready and the motion start, so all of them see the
/// start instant before it comes.
const START_MARGIN_NS: u64 = 50_000_000;

/// Publishes the resting state until the controller (and the monitor) are up; the start
/// instant, [`START_MARGIN_NS`] ahead, or the outcome when the run ended first: `None` on a
/// signal, an operator's stop or e-stop (answered: the run ends before any motion).
pub(crate) fn arm(
    ports: &mut Ports,
    scenario: &Scenario,
    stop: &AtomicBool,
) -> anyhow::Result<Result<u64, Option<RigExit>>> {
    let rt = &scenario.realtime;
    let initial = scenario.plant.initial_state;
    let armed_at = monotonic_now_ns();
    let start_ns = loop {
        let now = monotonic_now_ns();
        if stop.load(Ordering::Relaxed) {
            return Ok(Err(None));
        }
        if let Some(outcome) = stopped_before_motion(ports, initial, now) {
            return Ok(Err(Some(outcome)));
        }
        ports.beacon.poll(now, Phase::Ready);
        ports.peers.update(now);
        drain(&ports.event_sub, |_| {});
        drain(&ports.torque_sub, |_| {}); // commands before the start are meaningless
        ports.states.send(now, initial, 0.0, 0);
        let fresh = 3 * twip_shared_types::payload::HEARTBEAT_PERIOD_NS;
        let controller = ports.peers.is_up(Role::Controller, now, fresh);
        let monitor = !rt.wait_for_monitor || ports.peers.is_up(Role::Monitor, now, fresh);
        if controller && monitor {
            break now + START_MARGIN_NS;
        }
        if now - armed_at > rt.connect_timeout_ns {
            anyhow::bail!(
                "no {} connected within rig.connect_timeout_s = {} s",
                if controller { "monitor" } else { "controller" },
                rt.connect_timeout_ns as f64 / 1e9
            );
        }
        sleep_until_ns(now + scenario.realtime.sensor_period_ns);
    };
    tracing::info!(
        "plant: all peers ready; the motion starts in {} ms",
        START_MARGIN_NS / 1_000_000
    );
    Ok(Ok(start_ns))
}

/// An operator's stop or e-stop while the pendulum rests (no torque acts yet): answered, the
/// run's outcome.
fn stopped_before_motion(ports: &mut Ports, resting: [f64; 4], now: u64) -> Option<RigExit> {
    let (kind, request) = ports.stops.poll_stop(STOPS_ONLY)?;
    Some(answer_stop(
        ports,
        kind,
        &request,
        now,
        resting,
        "before the motion started",
    ))
}

/// Keeps announcing the resting state, now with the start instant, until it comes; the outcome
/// when an operator stopped the run first.
pub(crate) fn announce_start(ports: &mut Ports, scenario: &Scenario, start_ns: u64) -> Option<RigExit> {
    let rt = &scenario.realtime;
    let initial = scenario.plant.initial_state;
    ports.states.motion_start_ns = start_ns;
    loop {
        let now = monotonic_now_ns();
        if now >= start_ns {
            return None;
        }
        if let Some(outcome) = stopped_before_motion(ports, initial, now) {
            return Some(outcome);
        }
        ports.states.send(now, initial, 0.0, 0);
        ports.beacon.poll(now, Phase::Ready);
        sleep_until_ns((now + rt.sensor_period_ns).min(start_ns));
    }
}
