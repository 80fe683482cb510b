//! `[rig]` and the `[controller.rt]`, `[plant.rt]` scheduling: the run itself and what the
//! real-time processes need beyond the cores' parameters ([`RealTime`]).

use super::cross_keys::Grid;
use crate::checker::{Checker, closed, left_open};
use crate::error::ConfigError;
use crate::scenario::RealTime;
use crate::schema::{LaunchFile, RigSection, RtSection};
use twip_common::shm::{ICEORYX2_PATH_MAX, RIG_NAME_MAX_LEN, is_rig_name};
use twip_runtime::rt_setup::RtRequest;
use twip_shared_types::seconds_to_ns;

/// The longest bounded run, s (24 h: the monitor's memory does not grow with the run).
pub const MAX_DURATION_S: f64 = 86_400.0;

/// The longest trace, s (`rig.trace_s`): each process holds its traced cycles in memory.
pub const MAX_TRACE_S: f64 = 60.0;

/// The `[rig]` keys, each on its own.
pub(super) fn check(check: &Checker<'_>, rig: &RigSection) -> Result<(), ConfigError> {
    check.range(
        "rig.duration_s",
        rig.duration_s,
        closed(0.0, MAX_DURATION_S),
        "0 (until stopped, real-time rig only) or (0, 86400] seconds",
    )?;
    // The name becomes a directory and part of every iceoryx2 file name of the rig.
    if !is_rig_name(&rig.name) {
        return Err(check.error(
            "rig.name",
            &format!("{:?}", rig.name),
            "a non-empty name of letters, digits, '_' and '-'",
        ));
    }
    if rig.name.len() > RIG_NAME_MAX_LEN {
        return Err(check.error(
            "rig.name",
            &format!("{:?} ({} characters)", rig.name, rig.name.len()),
            &format!(
                "at most {RIG_NAME_MAX_LEN} characters: the name is part of every iceoryx2 file name of the \
                 rig, and iceoryx2 refuses paths over {ICEORYX2_PATH_MAX} bytes"
            ),
        ));
    }
    #[rustfmt::skip]
    let ranges = [
        ("rig.max_deadline_miss_fraction", rig.max_deadline_miss_fraction, closed(0.0, 1.0), "[0, 1]"),
        ("rig.connect_timeout_s", rig.connect_timeout_s, left_open(0.0, 600.0), "(0, 600] seconds"),
        ("rig.trace_s", rig.trace_s, closed(0.0, MAX_TRACE_S), "0 (no trace) or (0, 60] seconds"),
    ];
    check.ranges(&ranges)
}

/// A process's `[<key>]` scheduling section, as the runtime's request.
pub(super) fn scheduling(check: &Checker<'_>, key: &str, rt: &RtSection) -> Result<RtRequest, ConfigError> {
    check.within(
        &format!("{key}.fifo_priority"),
        rt.fifo_priority,
        0..=99,
        "0 (off) or 1..=99",
    )?;
    if rt.cpu < -1 {
        return Err(check.error(
            &format!("{key}.cpu"),
            &rt.cpu.to_string(),
            "-1 (any) or a CPU index >= 0",
        ));
    }
    Ok(RtRequest {
        fifo_priority: (rt.fifo_priority > 0).then_some(rt.fifo_priority),
        cpu: usize::try_from(rt.cpu).ok(),
        lock_memory: rt.lock_memory,
        cpu_dma_latency_us: u32::try_from(rt.cpu_dma_latency_us).ok(),
    })
}

/// The real-time processes' timing and scheduling, from keys already checked.
pub(super) fn realtime(file: &LaunchFile, grid: &Grid, controller_rt: RtRequest, plant_rt: RtRequest) -> RealTime {
    let (rig, c, p) = (&file.rig, &file.controller, &file.plant);
    RealTime {
        rig_name: rig.name.clone(),
        sensor_period_ns: grid.sensor_period_ns,
        controller_timeout_ns: seconds_to_ns(p.controller_timeout_s),
        plant_timeout_ns: seconds_to_ns(c.plant_timeout_s),
        lateness_budget_ns: seconds_to_ns(c.lateness_budget_s),
        sample_wait_ns: seconds_to_ns(c.sample_wait_s),
        wake: c.wake,
        wake_lead_ns: seconds_to_ns(c.wake_lead_s),
        trigger: c.trigger,
        connect_timeout_ns: seconds_to_ns(rig.connect_timeout_s),
        max_deadline_miss_fraction: rig.max_deadline_miss_fraction,
        trace_ns: seconds_to_ns(rig.trace_s),
        wait_for_monitor: rig.wait_for_monitor,
        controller_rt,
        plant_rt,
    }
}
