//! `[monitor]`: the monitor's live outputs.

use crate::checker::Checker;
use crate::error::ConfigError;
use crate::scenario::MonitorConfig;
use crate::schema::MonitorSection;

/// The `[monitor]` keys into the monitor's options.
pub(super) fn validate(check: &Checker<'_>, m: &MonitorSection) -> Result<MonitorConfig, ConfigError> {
    let foxglove = &m.foxglove;
    Ok(MonitorConfig {
        foxglove: match foxglove.trim() {
            "" => None,
            text => Some(text.parse().map_err(|_| {
                check.error(
                    "monitor.foxglove",
                    &format!("{foxglove:?}"),
                    "an IP address and port such as \"127.0.0.1:8765\", or \"\" for off",
                )
            })?),
        },
        foxglove_origins: m
            .foxglove_origins
            .iter()
            .map(|o| {
                web_origin(o).ok_or_else(|| {
                    check.error(
                        "monitor.foxglove_origins",
                        &format!("{o:?}"),
                        "origins as a browser sends them: \"https://host\" or \"http://host:port\" (no path)",
                    )
                })
            })
            .collect::<Result<_, _>>()?,
        control: m.control,
        foxglove_control: m.foxglove_control,
    })
}

/// `text` as a browser writes an origin (`scheme://host[:port]`, http or https, lower case),
/// or None.
fn web_origin(text: &str) -> Option<String> {
    let origin = text.trim().to_ascii_lowercase();
    let rest = origin
        .strip_prefix("https://")
        .or_else(|| origin.strip_prefix("http://"))?;
    let (host, port) = match rest.rsplit_once(':') {
        Some((host, port)) if !port.contains(']') => (host, Some(port)),
        _ => (rest, None),
    };
    let host_ok = !host.is_empty()
        && host
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'-' | b'[' | b']' | b':'));
    let port_ok = port.is_none_or(|p| !p.is_empty() && p.len() <= 5 && p.bytes().all(|b| b.is_ascii_digit()));
    (host_ok && port_ok).then_some(origin)
}
