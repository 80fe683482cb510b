//! Arming: the controller announces readiness until the plant names the motion start.

use crate::ports::Ports;
use std::sync::atomic::{AtomicBool, Ordering};
use twip_config::RealTime;
use twip_runtime::{monotonic_now_ns, sleep_until_ns};
use twip_shared_types::payload::Phase;

/// Sends the ready heartbeat until a state sample from the plant names the start instant; that
/// instant, or `None` when a stop was requested first.
pub(crate) fn arm(
    ports: &mut Ports<impl Fn(u64) -> bool>,
    rt: &RealTime,
    stop: &AtomicBool,
) -> anyhow::Result<Option<u64>> {
    let armed_at = monotonic_now_ns();
    loop {
        let now = monotonic_now_ns();
        if stop.load(Ordering::Relaxed) {
            return Ok(None);
        }
        ports.beacon.poll(now, Phase::Ready);
        let mut start = 0;
        ports
            .state_origin
            .drain(&ports.state_sub, |s| start = start.max(s.motion_start_ns), |_, _| {});
        if start != 0 {
            return Ok(Some(start));
        }
        if now - armed_at > rt.connect_timeout_ns {
            anyhow::bail!(
                "no plant announced a motion start within rig.connect_timeout_s = {} s",
                rt.connect_timeout_ns as f64 / 1e9
            );
        }
        sleep_until_ns(now + 1_000_000);
    }
}
