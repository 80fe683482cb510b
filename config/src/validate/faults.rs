//! `[[faults]]`: the fault schedule's entries into [`Fault`]s.

use super::cross_keys::fault_start;
use crate::checker::{Checker, closed, left_open};
use crate::error::ConfigError;
use crate::faults::{Fault, FaultKind, FaultSchedule};
use crate::schema::{FaultEntry, RigSection};
use twip_shared_types::payload::Role;
use twip_shared_types::seconds_to_ns;

/// Validates `[[faults]]` into the schedule; errors name `faults[i].key`.
pub(super) fn validate(
    check: &Checker<'_>,
    entries: &[FaultEntry],
    rig: &RigSection,
) -> Result<FaultSchedule, ConfigError> {
    let mut faults = Vec::with_capacity(entries.len());
    for (i, e) in entries.iter().enumerate() {
        let key = |k: &str| format!("faults[{i}].{k}");
        fault_start(check, i, e.at_s, rig)?;
        check.range(&key("for_s"), e.for_s, closed(0.0, 3600.0), "[0, 3600] s")?;
        let required = |name: &str, present: bool| {
            if present {
                Ok(())
            } else {
                Err(check.error(&key(name), "missing", &format!("required by kind = {:?}", e.kind)))
            }
        };
        let needs_duration = || {
            if e.for_s > 0.0 {
                Ok(())
            } else {
                Err(check.error(
                    &key("for_s"),
                    &e.for_s.to_string(),
                    &format!("> 0 for kind = {:?}", e.kind),
                ))
            }
        };
        let kind = match e.kind.as_str() {
            "drop_state" => FaultKind::DropState,
            "drop_commands" => FaultKind::DropCommands,
            "latency_spike" => {
                required("extra_s", e.extra_s.is_some())?;
                let extra = e.extra_s.unwrap_or_default();
                check.range(&key("extra_s"), extra, left_open(0.0, 1.0), "(0, 1] s")?;
                FaultKind::LatencySpike {
                    extra_ns: seconds_to_ns(extra),
                }
            }
            "frozen_sensor" => FaultKind::FrozenSensor,
            "sensor_bias" => {
                required("bias", e.bias.is_some())?;
                let bias = e.bias.unwrap_or_default();
                for (j, b) in bias.iter().enumerate() {
                    check.finite(&format!("faults[{i}].bias[{j}]"), *b)?;
                }
                FaultKind::SensorBias(bias)
            }
            "sensor_noise" => {
                required("std", e.std.is_some())?;
                let std = e.std.unwrap_or_default();
                for (j, s) in std.iter().enumerate() {
                    check.range(&format!("faults[{i}].std[{j}]"), *s, closed(0.0, 1e3), "[0, 1000]")?;
                }
                FaultKind::SensorNoise {
                    std,
                    seed: e.seed.unwrap_or(1),
                }
            }
            "non_finite_state" => FaultKind::NonFiniteState,
            "non_finite_torque" => FaultKind::NonFiniteTorque,
            "controller_stall" => FaultKind::ControllerStall,
            "kill" => {
                required("service", e.service.is_some())?;
                let name = e.service.as_deref().unwrap_or_default();
                let service = match name {
                    "plant" => Role::Plant,
                    "controller" => Role::Controller,
                    "monitor" => Role::Monitor,
                    other => {
                        return Err(check.error(
                            &key("service"),
                            &format!("{other:?}"),
                            "one of \"plant\", \"controller\", \"monitor\"",
                        ));
                    }
                };
                let signal = match e.signal.as_deref().unwrap_or("KILL") {
                    "KILL" => libc::SIGKILL,
                    "TERM" => libc::SIGTERM,
                    "INT" => libc::SIGINT,
                    "STOP" => libc::SIGSTOP,
                    other => {
                        return Err(check.error(
                            &key("signal"),
                            &format!("{other:?}"),
                            "one of \"KILL\", \"TERM\", \"INT\", \"STOP\"",
                        ));
                    }
                };
                FaultKind::Kill { service, signal }
            }
            other => {
                return Err(check.error(
                    &key("kind"),
                    &format!("{other:?}"),
                    &format!("one of {}", FaultKind::NAMES),
                ));
            }
        };
        if !matches!(kind, FaultKind::Kill { .. }) {
            needs_duration()?;
        }
        faults.push(Fault {
            at_ns: seconds_to_ns(e.at_s),
            for_ns: seconds_to_ns(e.for_s),
            kind,
        });
    }
    Ok(FaultSchedule { faults })
}
