//! `rig.trace_s`: each process's traced cycles written on exit as a part of its own
//! (`trace-<process>.part.json` in the run folder), and the parts merged into one `trace.json`
//! in the Chrome trace event format that ui.perfetto.dev and chrome://tracing open.
//!
//! The merged trace has one process per part (its pid) and one track (tid) per stage, plus a
//! `cycle` track (tid 0) with each whole cycle; every stage of every cycle is a complete event
//! (`"ph": "X"`, Trace Event Format, "Complete Events") with its start and duration in µs from
//! the rig's start instant. A killed process writes no part: the merge names what is missing or
//! damaged and goes on with the rest.

use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use twip_runtime::stages::StageTimer;
use twip_shared_types::payload::MAX_STAGES;

/// The processes that may write a part, in the merged trace's order.
pub const TRACE_PROCESSES: [&str; 3] = ["controller", "plant", "bridge"];

/// The merged trace's file name in the run folder.
pub const TRACE_FILE: &str = "trace.json";

/// Where `process` writes its part in `out_dir`.
pub fn part_path(out_dir: &Path, process: &str) -> PathBuf {
    out_dir.join(format!("trace-{process}.part.json"))
}

/// One process's traced cycles, as it writes them on exit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TracePart {
    /// The process (`controller`, `plant`, `bridge`).
    pub process: String,
    /// Its OS process id (the trace's pid).
    pub pid: u32,
    /// Its stages' names, in cycle order.
    pub stages: Vec<String>,
    /// Each cycle: its wake-up (CLOCK_MONOTONIC ns) and then each stage's duration, ns.
    pub cycles: Vec<Vec<u64>>,
}

impl TracePart {
    /// The part of a process's `timer` (none when it traced no cycle).
    pub fn of(timer: &StageTimer, pid: u32) -> Option<Self> {
        let names = timer.set().names();
        let cycles: Vec<Vec<u64>> = timer
            .trace()
            .iter()
            .map(|c| {
                std::iter::once(c.woke_ns)
                    .chain(c.durations_ns[..names.len()].iter().map(|d| u64::from(*d)))
                    .collect()
            })
            .collect();
        (!cycles.is_empty()).then(|| Self {
            process: timer.set().process().to_string(),
            pid,
            stages: names.iter().map(|s| s.to_string()).collect(),
            cycles,
        })
    }

    /// Checks a part read from a file: a known process, 1..=MAX_STAGES stages, every cycle
    /// its wake-up and one duration per stage, wake-ups in order.
    fn check(&self) -> Result<(), String> {
        if !TRACE_PROCESSES.contains(&self.process.as_str()) {
            return Err(format!(
                "process {:?} is not one of {}",
                self.process,
                TRACE_PROCESSES.join(", ")
            ));
        }
        if self.stages.is_empty() || self.stages.len() > MAX_STAGES {
            return Err(format!("{} stages, expected 1..={MAX_STAGES}", self.stages.len()));
        }
        let mut last = 0;
        for (i, c) in self.cycles.iter().enumerate() {
            if c.len() != self.stages.len() + 1 {
                return Err(format!(
                    "cycle {i} has {} values, expected the wake-up and {} durations",
                    c.len(),
                    self.stages.len()
                ));
            }
            if c[0] < last {
                return Err(format!(
                    "cycle {i} woke at {} ns, before the cycle ahead of it ({last} ns)",
                    c[0]
                ));
            }
            last = c[0];
        }
        Ok(())
    }
}

/// Writes `timer`'s part (if it traced anything) into `out_dir`; the path written.
pub fn write_part(out_dir: &Path, timer: &StageTimer) -> anyhow::Result<Option<PathBuf>> {
    let Some(part) = TracePart::of(timer, std::process::id()) else {
        return Ok(None);
    };
    std::fs::create_dir_all(out_dir).map_err(|e| anyhow::anyhow!("cannot create {}: {e}", out_dir.display()))?;
    let path = part_path(out_dir, &part.process);
    let text = serde_json::to_string(&part)?;
    std::fs::write(&path, text).map_err(|e| anyhow::anyhow!("cannot write {}: {e}", path.display()))?;
    Ok(Some(path))
}

/// [`write_part`] at a process's exit, a failure logged (the run's outcome does not depend on it).
pub fn write_part_or_warn(out_dir: &Path, timer: &StageTimer) {
    match write_part(out_dir, timer) {
        Ok(Some(path)) => tracing::info!("{}: stage trace in {}", timer.set().process(), path.display()),
        Ok(None) => {}
        Err(e) => tracing::warn!("{}: no stage trace: {e:#}", timer.set().process()),
    }
}

/// Merges the parts (each a file name and its text, or why it could not be read) into one
/// Chrome trace, times relative to `origin_ns` (the rig's start instant; `None`: the earliest
/// wake-up). Returns the trace and one message per part that was missing or damaged.
pub fn merge(parts: &[(String, Result<String, String>)], origin_ns: Option<u64>) -> (Value, Vec<String>) {
    let mut problems = Vec::new();
    let mut good = Vec::new();
    for (name, text) in parts {
        let part = text
            .as_ref()
            .map_err(|e| e.clone())
            .and_then(|t| serde_json::from_str::<TracePart>(t).map_err(|e| format!("not a trace part: {e}")))
            .and_then(|p| p.check().map(|()| p));
        match part {
            Ok(p) => good.push(p),
            Err(e) => problems.push(format!("trace part {name}: {e}; left out of {TRACE_FILE}")),
        }
    }
    let earliest = good.iter().filter_map(|p| p.cycles.first().map(|c| c[0])).min();
    let origin = origin_ns.or(earliest).unwrap_or(0);
    // µs with ns resolution; an instant before the origin (a controller waking ahead of the
    // motion start) is negative, which the format allows.
    let us = |ns: u64| (ns as i128 - origin as i128) as f64 / 1e3;
    let mut events = Vec::new();
    for p in &good {
        let pid = p.pid;
        events.push(json!({"ph": "M", "name": "process_name", "pid": pid, "args": {"name": p.process}}));
        events.push(json!({"ph": "M", "name": "thread_name", "pid": pid, "tid": 0, "args": {"name": "cycle"}}));
        for (i, stage) in p.stages.iter().enumerate() {
            let tid = i + 1;
            events.push(json!({"ph": "M", "name": "thread_name", "pid": pid, "tid": tid, "args": {"name": stage}}));
            events.push(
                json!({"ph": "M", "name": "thread_sort_index", "pid": pid, "tid": tid, "args": {"sort_index": tid}}),
            );
        }
        for (n, c) in p.cycles.iter().enumerate() {
            let woke = c[0];
            let total: u64 = c[1..].iter().sum();
            events.push(json!({
                "ph": "X", "name": "cycle", "cat": p.process, "pid": pid, "tid": 0,
                "ts": us(woke), "dur": total as f64 / 1e3, "args": {"cycle": n}
            }));
            let mut at = woke;
            for (i, d) in c[1..].iter().enumerate() {
                events.push(json!({
                    "ph": "X", "name": p.stages[i], "cat": p.process, "pid": pid, "tid": i + 1,
                    "ts": us(at), "dur": *d as f64 / 1e3
                }));
                at = at.saturating_add(*d);
            }
        }
    }
    (json!({"traceEvents": events, "displayTimeUnit": "ns"}), problems)
}

/// Merges the parts of `out_dir` into its `trace.json` (a part that is missing — a killed
/// process writes none — or damaged is named in the messages returned, the rest are merged);
/// removes the parts merged.
pub fn merge_run(out_dir: &Path, origin_ns: Option<u64>, expected: &[&str]) -> anyhow::Result<Vec<String>> {
    let parts: Vec<(String, Result<String, String>)> = expected
        .iter()
        .map(|process| {
            let path = part_path(out_dir, process);
            let name = path.display().to_string();
            let text = std::fs::read_to_string(&path).map_err(|e| match e.kind() {
                std::io::ErrorKind::NotFound => {
                    format!("missing (the {process} wrote none: it was killed, or ended before its first cycle)")
                }
                _ => format!("cannot be read: {e}"),
            });
            (name, text)
        })
        .collect();
    let (trace, problems) = merge(&parts, origin_ns);
    let path = out_dir.join(TRACE_FILE);
    std::fs::write(&path, serde_json::to_string(&trace)?)
        .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", path.display()))?;
    for process in expected {
        let _ = std::fs::remove_file(part_path(out_dir, process));
    }
    Ok(problems)
}

#[cfg(test)]
mod tests {
    use super::*;
    use twip_shared_types::payload::StageSet;

    fn controller_part() -> String {
        let mut t = StageTimer::new(StageSet::Controller, 10_000_000, 1_000_000);
        for k in 0..3u64 {
            let w = 5_000_000 + k * 1_000_000;
            t.begin(w);
            t.mark(0, w + 10_000);
            t.mark(1, w + 30_000);
            t.mark(2, w + 31_000);
            t.mark(3, w + 32_000);
        }
        t.finish(8_000_000);
        serde_json::to_string(&TracePart::of(&t, 41).unwrap()).unwrap()
    }

    #[test]
    fn a_part_merges_into_complete_events_per_stage_and_cycle() {
        let parts = vec![("c".to_string(), Ok(controller_part()))];
        let (trace, problems) = merge(&parts, Some(5_000_000));
        assert!(problems.is_empty(), "{problems:?}");
        let events = trace["traceEvents"].as_array().unwrap();
        let x: Vec<&Value> = events.iter().filter(|e| e["ph"] == "X").collect();
        // 3 cycles × (the cycle + 5 stages).
        assert_eq!(x.len(), 18);
        let compute: Vec<&&Value> = x.iter().filter(|e| e["name"] == "compute").collect();
        assert_eq!(compute.len(), 3);
        assert_eq!(
            (compute[1]["ts"].as_f64(), compute[1]["dur"].as_f64()),
            (Some(1_010.0), Some(20.0))
        );
        assert_eq!(compute[1]["pid"], 41);
        assert_eq!(compute[1]["tid"], 2);
        let cycles: Vec<&&Value> = x.iter().filter(|e| e["name"] == "cycle").collect();
        assert_eq!(cycles[0]["dur"].as_f64(), Some(1_000.0));
        let names: Vec<&Value> = events
            .iter()
            .filter(|e| e["name"] == "thread_name")
            .map(|e| &e["args"]["name"])
            .collect();
        assert_eq!(names, ["cycle", "wait", "compute", "publish", "book", "idle"]);
    }

    #[test]
    fn a_missing_or_damaged_part_is_named_and_the_rest_merged() {
        let mut wrong_count: TracePart = serde_json::from_str(&controller_part()).unwrap();
        wrong_count.cycles[1].pop();
        let mut unknown = wrong_count.clone();
        unknown.process = "toaster".into();
        let mut backwards: TracePart = serde_json::from_str(&controller_part()).unwrap();
        backwards.cycles[2][0] = 1;
        let parts = vec![
            ("good".to_string(), Ok(controller_part())),
            ("gone".to_string(), Err("missing".to_string())),
            ("cut".to_string(), Ok(controller_part()[..40].to_string())),
            ("short".to_string(), Ok(serde_json::to_string(&wrong_count).unwrap())),
            ("unknown".to_string(), Ok(serde_json::to_string(&unknown).unwrap())),
            ("backwards".to_string(), Ok(serde_json::to_string(&backwards).unwrap())),
        ];
        let (trace, problems) = merge(&parts, None);
        assert_eq!(problems.len(), 5, "{problems:?}");
        for (p, name) in problems.iter().zip(["gone", "cut", "short", "unknown", "backwards"]) {
            assert!(p.contains(&format!("trace part {name}:")), "{p}");
        }
        assert!(problems[2].contains("cycle 1 has 5 values"), "{}", problems[2]);
        assert!(problems[3].contains("\"toaster\""), "{}", problems[3]);
        let x = trace["traceEvents"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|e| e["ph"] == "X")
            .count();
        assert_eq!(x, 18, "the good part is merged");
    }

    #[test]
    fn merging_a_run_folder_writes_the_trace_and_names_the_killed_process() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(part_path(dir.path(), "controller"), controller_part()).unwrap();
        let problems = merge_run(dir.path(), None, &["controller", "plant"]).unwrap();
        assert_eq!(problems.len(), 1);
        assert!(problems[0].contains("trace-plant.part.json") && problems[0].contains("missing"));
        let text = std::fs::read_to_string(dir.path().join(TRACE_FILE)).unwrap();
        let trace: Value = serde_json::from_str(&text).unwrap();
        assert!(trace["traceEvents"].as_array().unwrap().len() > 18);
        assert!(
            !part_path(dir.path(), "controller").exists(),
            "merged parts are removed"
        );
    }
}
