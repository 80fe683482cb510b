//! `twip-rig doctor`: is this machine ready for a hardware-in-the-loop session?
//!
//! Each check is a pure function from what was read off the machine ([`Facts`]) and the launch
//! file to a [`Check`]: a level (ok, warning, error), what was found, and what to do. [`gather`]
//! does all the reading (procfs, sysfs, a SCHED_FIFO trial on a short-lived thread, statvfs,
//! the iceoryx2 node list of the configured rig); [`checks`] judges. Tests feed fake facts and
//! sample file contents.
//!
//! An error means the configured rig will not get what it asks for (a refused SCHED_FIFO or
//! memory lock, an out_dir it cannot record to, a resource in its way); a warning means worse
//! timing than the machine could give (no PREEMPT_RT, a power-saving governor, no isolated
//! CPU) or leftovers worth removing. The command exits non-zero only on errors.

use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use twip_common::shm::leftovers::{self, Class, Inventory, RigFile};
use twip_config::Scenario;
use twip_monitor_service::preflight;

/// How serious a finding is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Level {
    /// Nothing to do.
    Ok,
    /// The rig runs, with worse timing or leftovers; the fix is worth doing before a session.
    Warning,
    /// The configured rig will not get what it asks for, or will not run.
    Error,
}

impl Level {
    fn label(self) -> &'static str {
        match self {
            Level::Ok => "ok",
            Level::Warning => "warning",
            Level::Error => "error",
        }
    }
}

/// One line of the doctor's report.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct Check {
    /// Short stable name, e.g. `sched_fifo`.
    pub name: &'static str,
    /// How serious.
    pub level: Level,
    /// What was found.
    pub detail: String,
    /// What to do (a command where there is one); `None` when nothing is to be done.
    pub fix: Option<String>,
}

impl Check {
    fn ok(name: &'static str, detail: impl Into<String>) -> Self {
        Self {
            name,
            level: Level::Ok,
            detail: detail.into(),
            fix: None,
        }
    }

    fn new(name: &'static str, level: Level, detail: impl Into<String>, fix: impl Into<String>) -> Self {
        Self {
            name,
            level,
            detail: detail.into(),
            fix: Some(fix.into()),
        }
    }
}

/// The whole report, as `--json` prints it.
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    /// The launch file the checks were made for.
    pub config: PathBuf,
    /// The rig's name.
    pub rig: String,
    /// Every check, in order.
    pub checks: Vec<Check>,
    /// How many are ok.
    pub ok: usize,
    /// How many are warnings.
    pub warnings: usize,
    /// How many are errors.
    pub errors: usize,
    /// Every twip rig file found, with what it is (`--json` only; the text summarises).
    pub rig_files: Vec<RigFile>,
}

impl Report {
    /// A report of `checks`.
    pub fn new(config: PathBuf, rig: String, checks: Vec<Check>) -> Self {
        let count = |level| checks.iter().filter(|c| c.level == level).count();
        Self {
            config,
            rig,
            ok: count(Level::Ok),
            warnings: count(Level::Warning),
            errors: count(Level::Error),
            checks,
            rig_files: Vec::new(),
        }
    }

    /// The report as text: one line per check, its fix indented below.
    pub fn text(&self) -> String {
        let mut out = format!("twip-rig doctor: {} (rig {:?})\n", self.config.display(), self.rig);
        let width = self.checks.iter().map(|c| c.name.len()).max().unwrap_or(0);
        for c in &self.checks {
            out += &format!("  {:<8} {:<width$}  {}\n", c.level.label(), c.name, c.detail);
            if let Some(fix) = &c.fix {
                out += &format!("  {:<8} {:<width$}  fix: {fix}\n", "", "");
            }
        }
        out += &format!(
            "{} ok, {} warning(s), {} error(s)\n",
            self.ok, self.warnings, self.errors
        );
        out
    }
}

/// Linux capability bits (linux/capability.h).
const CAP_IPC_LOCK: u32 = 14;
const CAP_SYS_NICE: u32 = 23;

/// Locked memory a rig service needs: the binary, its heap and thread stacks and the iceoryx2
/// segments mapped before `mlockall(MCL_CURRENT)`. Measured VmLck of the shipped scenario's
/// plant and controller (release build): 81 MiB and 80 MiB; with ~20 % margin.
pub const MEMLOCK_NEEDED_BYTES: u64 = 96 * 1024 * 1024;

/// A resource limit: soft and hard value, `None` meaning unlimited.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Limit {
    /// The soft limit (what applies).
    pub soft: Option<u64>,
    /// The hard limit (what the soft one may be raised to without privilege).
    pub hard: Option<u64>,
}

/// Everything the checks look at, read off the machine by [`gather`].
#[derive(Clone, Debug)]
pub struct Facts {
    /// The effective uid.
    pub euid: u32,
    /// The effective capability set (CapEff of /proc/self/status).
    pub cap_eff: Option<u64>,
    /// The SCHED_FIFO priority tried on a thread, and the result (an errno text when refused).
    pub fifo_trial: (u8, Result<(), String>),
    /// RLIMIT_RTPRIO.
    pub rtprio: Option<Limit>,
    /// RLIMIT_MEMLOCK, bytes.
    pub memlock: Option<Limit>,
    /// /sys/kernel/realtime, if present.
    pub kernel_realtime: Option<String>,
    /// The kernel's version string (`uname -v`, /proc/sys/kernel/version).
    pub kernel_version: Option<String>,
    /// /sys/kernel/debug/sched/preempt, if readable.
    pub debug_preempt: Option<String>,
    /// (cpu, scaling_governor) for every CPU that has cpufreq.
    pub governors: Vec<(String, String)>,
    /// Opening /dev/cpu_dma_latency for writing: ok, or the OS error.
    pub cpu_dma_latency: Result<(), String>,
    /// /sys/devices/system/cpu/isolated.
    pub isolated: Option<String>,
    /// /sys/devices/system/cpu/nohz_full.
    pub nohz_full: Option<String>,
    /// The number of online CPUs.
    pub online_cpus: usize,
    /// Every twip rig file on the machine, judged for this user (kept by design, live, stale,
    /// in the way), and how many processes could not be inspected.
    pub rig_files: Inventory,
    /// The out_dir checks: the folder probed (out_dir or the nearest existing parent) and the
    /// result of probing it, and its free bytes.
    pub out_dir: OutDirFacts,
}

/// What was found about `rig.out_dir`.
#[derive(Clone, Debug)]
pub struct OutDirFacts {
    /// The folder that was probed: `rig.out_dir`, or its nearest existing parent.
    pub probed: PathBuf,
    /// Whether `rig.out_dir` exists already.
    pub exists: bool,
    /// Creating and removing a probe file there.
    pub writable: Result<(), String>,
    /// Free bytes for this user there.
    pub available: Result<u64, String>,
}

/// Reads the facts the checks need. Touches nothing lasting: the SCHED_FIFO trial runs on a
/// thread that ends at once, /dev/cpu_dma_latency is opened and closed without a write, the
/// out_dir probe file is removed.
pub fn gather(scenario: &Scenario) -> Facts {
    let status = read("/proc/self/status").unwrap_or_default();
    let rt = &scenario.realtime;
    let priority = [rt.controller_rt.fifo_priority, rt.plant_rt.fifo_priority]
        .into_iter()
        .flatten()
        .max()
        .unwrap_or(1);
    Facts {
        euid: parse_euid(&status).unwrap_or(u32::MAX),
        cap_eff: parse_cap_eff(&status),
        fifo_trial: (priority, try_fifo(priority)),
        rtprio: rlimit(RlimitKind::RtPrio),
        memlock: rlimit(RlimitKind::MemLock),
        kernel_realtime: read("/sys/kernel/realtime"),
        kernel_version: read("/proc/sys/kernel/version"),
        debug_preempt: read("/sys/kernel/debug/sched/preempt"),
        governors: governors(),
        cpu_dma_latency: std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/cpu_dma_latency")
            .map(drop)
            .map_err(|e| e.to_string()),
        isolated: read("/sys/devices/system/cpu/isolated"),
        nohz_full: read("/sys/devices/system/cpu/nohz_full"),
        online_cpus: twip_runtime::rt_setup::online_cpus(),
        rig_files: leftovers::gather(),
        out_dir: out_dir_facts(&scenario.out_dir),
    }
}

/// Every check of `facts` for `scenario`, in report order.
pub fn checks(facts: &Facts, scenario: &Scenario) -> Vec<Check> {
    let rt = &scenario.realtime;
    let fifo_requested = [rt.controller_rt.fifo_priority, rt.plant_rt.fifo_priority]
        .into_iter()
        .flatten()
        .max();
    let lock_requested = rt.controller_rt.lock_memory || rt.plant_rt.lock_memory;
    let dma_requested = rt.controller_rt.cpu_dma_latency_us.is_some() || rt.plant_rt.cpu_dma_latency_us.is_some();
    let pinned: Vec<(&str, usize)> = [("controller", rt.controller_rt.cpu), ("plant", rt.plant_rt.cpu)]
        .into_iter()
        .filter_map(|(role, cpu)| cpu.map(|c| (role, c)))
        .collect();
    let mut all = vec![
        privileges_check(facts.euid, facts.cap_eff),
        fifo_check(
            fifo_requested,
            &facts.fifo_trial,
            facts.rtprio,
            facts.euid,
            facts.cap_eff,
        ),
        memlock_check(lock_requested, facts.memlock, facts.euid, facts.cap_eff),
        preemption_check(
            facts.kernel_realtime.as_deref(),
            facts.kernel_version.as_deref(),
            facts.debug_preempt.as_deref(),
        ),
        governor_check(&facts.governors),
        dma_latency_check(dma_requested, &facts.cpu_dma_latency),
        isolation_check(
            facts.isolated.as_deref(),
            facts.nohz_full.as_deref(),
            &pinned,
            facts.online_cpus,
        ),
    ];
    all.extend(resource_checks(&facts.rig_files, facts.euid, &rt.rig_name));
    all.push(out_dir_check(
        &scenario.out_dir,
        &facts.out_dir,
        preflight::recording_estimate(scenario),
        scenario.duration_ns,
    ));
    all
}

/// Runs every check for `scenario` (from `config`; `config_error` when it did not load and the
/// defaults stand in).
pub fn run(scenario: &Scenario, config: &Path, config_error: Option<String>) -> Report {
    let mut all = Vec::new();
    all.push(match config_error {
        None => Check::ok("config", format!("{} is valid", config.display())),
        Some(e) => Check::new(
            "config",
            Level::Error,
            format!("{e}; the checks below use the defaults"),
            "fix the launch file (twip-rig doctor --config FILE checks another one)",
        ),
    });
    let facts = gather(scenario);
    all.extend(checks(&facts, scenario));
    let mut report = Report::new(config.to_owned(), scenario.realtime.rig_name.clone(), all);
    report.rig_files = facts.rig_files.files;
    report
}

const SETCAP_FIX: &str = "run the rig as root, or grant the binary the capabilities: \
     sudo setcap cap_sys_nice,cap_ipc_lock+ep \"$(command -v twip-rig)\"";

fn has_cap(cap_eff: Option<u64>, bit: u32) -> bool {
    cap_eff.is_some_and(|caps| caps & (1 << bit) != 0)
}

/// Who the rig runs as: root, or which of the two capabilities real-time needs it holds.
pub fn privileges_check(euid: u32, cap_eff: Option<u64>) -> Check {
    let yes_no = |b: bool| if b { "yes" } else { "no" };
    let who = if euid == 0 {
        "root".to_owned()
    } else {
        format!("uid {euid}")
    };
    Check::ok(
        "privileges",
        format!(
            "running as {who}; CAP_SYS_NICE {}, CAP_IPC_LOCK {}",
            yes_no(has_cap(cap_eff, CAP_SYS_NICE)),
            yes_no(has_cap(cap_eff, CAP_IPC_LOCK))
        ),
    )
}

fn limit_text(limit: Option<u64>) -> String {
    limit.map_or_else(|| "unlimited".to_owned(), |v| v.to_string())
}

/// SCHED_FIFO: the trial on a thread, with RLIMIT_RTPRIO and the privileges to explain it.
pub fn fifo_check(
    requested: Option<u8>,
    trial: &(u8, Result<(), String>),
    rtprio: Option<Limit>,
    euid: u32,
    cap_eff: Option<u64>,
) -> Check {
    let (tried, result) = trial;
    let limit = rtprio.map_or_else(
        || "RLIMIT_RTPRIO unknown".to_owned(),
        |l| format!("RLIMIT_RTPRIO {} (hard {})", limit_text(l.soft), limit_text(l.hard)),
    );
    match (result, requested) {
        (Ok(()), Some(p)) => Check::ok(
            "sched_fifo",
            format!("SCHED_FIFO priority {p} granted on a test thread; {limit}"),
        ),
        (Ok(()), None) => Check::new(
            "sched_fifo",
            Level::Warning,
            format!("SCHED_FIFO would be granted (tried priority {tried}) but the launch file asks for none"),
            "set controller.rt.fifo_priority and plant.rt.fifo_priority (e.g. 80 and 70)",
        ),
        (Err(e), requested) => {
            let why = if euid != 0 && !has_cap(cap_eff, CAP_SYS_NICE) {
                format!("not root, no CAP_SYS_NICE, {limit}")
            } else {
                limit
            };
            let fix = format!(
                "{SETCAP_FIX}; or allow it per user: add `{} - rtprio 99` to /etc/security/limits.conf and log in \
                 again; in a container, run it with --cap-add=SYS_NICE",
                if euid == 0 {
                    "root".to_owned()
                } else {
                    format!("{euid}:{euid}")
                }
            );
            match requested {
                Some(p) => Check::new(
                    "sched_fifo",
                    Level::Error,
                    format!("SCHED_FIFO priority {p} refused ({e}; {why}): the services would run under SCHED_OTHER"),
                    fix,
                ),
                None => Check::new(
                    "sched_fifo",
                    Level::Warning,
                    format!("SCHED_FIFO priority {tried} refused ({e}; {why}); the launch file asks for none"),
                    fix,
                ),
            }
        }
    }
}

/// mlockall(MCL_CURRENT): enough RLIMIT_MEMLOCK, or the privilege to exceed it.
pub fn memlock_check(requested: bool, memlock: Option<Limit>, euid: u32, cap_eff: Option<u64>) -> Check {
    let soft = memlock.and_then(|l| l.soft);
    let privileged = euid == 0 || has_cap(cap_eff, CAP_IPC_LOCK);
    let mib = |b: u64| format!("{:.1} MiB", b as f64 / (1024.0 * 1024.0));
    let detail = match (memlock, soft) {
        (None, _) => "RLIMIT_MEMLOCK unknown".to_owned(),
        (Some(_), None) => "RLIMIT_MEMLOCK unlimited".to_owned(),
        (Some(_), Some(s)) => format!("RLIMIT_MEMLOCK {}", mib(s)),
    };
    let enough = privileged || soft.is_none() && memlock.is_some() || soft.is_some_and(|s| s >= MEMLOCK_NEEDED_BYTES);
    if enough {
        let why = if privileged && soft.is_some() {
            format!(
                "{detail}, not binding ({})",
                if euid == 0 { "root" } else { "CAP_IPC_LOCK" }
            )
        } else {
            detail
        };
        return if requested {
            Check::ok("memlock", format!("{why}: mlockall(MCL_CURRENT) will be granted"))
        } else {
            Check::new(
                "memlock",
                Level::Warning,
                format!("{why}, but the launch file locks no memory: page faults may add latency"),
                "set controller.rt.lock_memory = true and plant.rt.lock_memory = true",
            )
        };
    }
    let fix = format!(
        "{SETCAP_FIX}; or raise the limit: `ulimit -l unlimited` (needs the hard limit), or add \
         `{} - memlock unlimited` to /etc/security/limits.conf",
        if euid == 0 {
            "root".to_owned()
        } else {
            format!("{euid}:{euid}")
        }
    );
    Check::new(
        "memlock",
        if requested { Level::Error } else { Level::Warning },
        format!(
            "{detail} is below the {} a service locks: mlockall(MCL_CURRENT) fails with ENOMEM{}",
            mib(MEMLOCK_NEEDED_BYTES),
            if requested { "" } else { " (the launch file locks none)" }
        ),
        fix,
    )
}

/// The current preemption model from /sys/kernel/debug/sched/preempt: the word in parentheses
/// of e.g. `none voluntary (full) lazy`.
pub fn parse_debug_preempt(text: &str) -> Option<&str> {
    text.split_whitespace()
        .find_map(|w| w.strip_prefix('(').and_then(|w| w.strip_suffix(')')))
}

/// The kernel's preemption model: PREEMPT_RT is what bounds worst-case wake-up latency.
pub fn preemption_check(realtime: Option<&str>, version: Option<&str>, debug_preempt: Option<&str>) -> Check {
    let version = version.map(str::trim).unwrap_or("");
    let has = |word: &str| version.split_whitespace().any(|w| w == word);
    if realtime.map(str::trim) == Some("1") || has("PREEMPT_RT") {
        return Check::ok("preemption", format!("PREEMPT_RT kernel ({version})"));
    }
    let fix = "boot a PREEMPT_RT kernel for bounded latency (Debian/Ubuntu: apt install linux-image-rt-amd64, \
               or Ubuntu Pro's realtime kernel)";
    let current = debug_preempt.and_then(parse_debug_preempt);
    let detail = if has("PREEMPT_DYNAMIC") {
        match current {
            Some(model) => format!("PREEMPT_DYNAMIC kernel, current model {model}; not PREEMPT_RT"),
            None => "PREEMPT_DYNAMIC kernel, current model unknown (/sys/kernel/debug/sched/preempt not readable; \
                     mount debugfs as root to see it); not PREEMPT_RT"
                .to_owned(),
        }
    } else if has("PREEMPT") {
        "PREEMPT (full preemption) kernel; not PREEMPT_RT".to_owned()
    } else if version.is_empty() {
        "preemption model unknown (no kernel version readable)".to_owned()
    } else {
        "voluntary or no preemption kernel: wake-ups may wait for long kernel paths".to_owned()
    };
    let fix = if has("PREEMPT_DYNAMIC") && current != Some("full") {
        format!("{fix}; meanwhile boot with preempt=full")
    } else {
        fix.to_owned()
    };
    Check::new(
        "preemption",
        Level::Warning,
        format!("{detail}: expect occasional wake-up latencies of 100 µs to ms under load"),
        fix,
    )
}

/// The CPU frequency governor of every CPU: `performance` avoids frequency ramps in the loops.
pub fn governor_check(governors: &[(String, String)]) -> Check {
    if governors.is_empty() {
        return Check::new(
            "cpu_governor",
            Level::Warning,
            "no cpufreq interface (/sys/devices/system/cpu/cpu*/cpufreq absent): a virtual machine or a driver \
             without frequency scaling; the frequency cannot be checked here",
            "on a VM, set the host's governor to performance; on bare metal, load the cpufreq driver \
             (intel_pstate, amd-pstate, acpi-cpufreq)",
        );
    }
    let mut by_governor: BTreeMap<&str, Vec<&str>> = BTreeMap::new();
    for (cpu, g) in governors {
        by_governor.entry(g.trim()).or_default().push(cpu);
    }
    let summary = by_governor
        .iter()
        .map(|(g, cpus)| format!("{g} on {}", cpus.join(", ")))
        .collect::<Vec<_>>()
        .join("; ");
    if by_governor.keys().all(|g| *g == "performance") {
        Check::ok("cpu_governor", summary)
    } else {
        Check::new(
            "cpu_governor",
            Level::Warning,
            format!("{summary}: frequency ramps add latency"),
            "sudo cpupower frequency-set -g performance (or: echo performance | sudo tee \
             /sys/devices/system/cpu/cpu*/cpufreq/scaling_governor)",
        )
    }
}

/// /dev/cpu_dma_latency: the services hold it to keep CPUs out of deep idle states.
pub fn dma_latency_check(requested: bool, open: &Result<(), String>) -> Check {
    match (open, requested) {
        (Ok(()), true) => Check::ok("cpu_dma_latency", "/dev/cpu_dma_latency is writable"),
        (Ok(()), false) => Check::new(
            "cpu_dma_latency",
            Level::Warning,
            "/dev/cpu_dma_latency is writable but the launch file does not use it: deep idle states add wake-up latency",
            "set controller.rt.cpu_dma_latency_us = 0 and plant.rt.cpu_dma_latency_us = 0",
        ),
        (Err(e), requested) => Check::new(
            "cpu_dma_latency",
            if requested { Level::Error } else { Level::Warning },
            format!("cannot open /dev/cpu_dma_latency for writing: {e}"),
            "run the rig as root, or allow the group: sudo chgrp realtime /dev/cpu_dma_latency && sudo chmod g+w \
             /dev/cpu_dma_latency (a udev rule makes it last)",
        ),
    }
}

/// A kernel CPU list (`1-3,5`) as indices; `None` when malformed. Empty text is the empty list.
pub fn parse_cpu_list(text: &str) -> Option<Vec<usize>> {
    let mut cpus = Vec::new();
    for part in text.trim().split(',').filter(|p| !p.is_empty()) {
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b): (usize, usize) = (a.trim().parse().ok()?, b.trim().parse().ok()?);
                if a > b {
                    return None;
                }
                cpus.extend(a..=b);
            }
            None => cpus.push(part.trim().parse().ok()?),
        }
    }
    Some(cpus)
}

/// Isolated CPUs: the pinned real-time threads do best on CPUs the scheduler keeps free.
pub fn isolation_check(
    isolated: Option<&str>,
    nohz_full: Option<&str>,
    pinned: &[(&str, usize)],
    online_cpus: usize,
) -> Check {
    let isolated_cpus = isolated.and_then(parse_cpu_list).unwrap_or_default();
    let nohz_cpus = nohz_full.and_then(parse_cpu_list).unwrap_or_default();
    let list = |cpus: &[usize]| {
        if cpus.is_empty() {
            "none".to_owned()
        } else {
            cpus.iter().map(usize::to_string).collect::<Vec<_>>().join(",")
        }
    };
    let found = format!(
        "isolated CPUs: {}, nohz_full: {} ({online_cpus} online)",
        list(&isolated_cpus),
        if nohz_full.is_some() {
            list(&nohz_cpus)
        } else {
            "not supported".to_owned()
        }
    );
    if pinned.is_empty() {
        return Check::new(
            "isolated_cpus",
            Level::Warning,
            format!("{found}; no service is pinned, so the scheduler may move them"),
            "set controller.rt.cpu and plant.rt.cpu to CPUs of their own",
        );
    }
    let outside: Vec<String> = pinned
        .iter()
        .filter(|(_, cpu)| !isolated_cpus.contains(cpu))
        .map(|(role, cpu)| format!("{role} on CPU {cpu}"))
        .collect();
    if outside.is_empty() {
        return Check::ok(
            "isolated_cpus",
            format!("{found}; every pinned service is on an isolated CPU"),
        );
    }
    let wanted: Vec<usize> = pinned
        .iter()
        .map(|(_, c)| *c)
        .filter(|c| *c != 0 || online_cpus == 1)
        .collect();
    let cpus = list(&wanted);
    Check::new(
        "isolated_cpus",
        Level::Warning,
        format!("{found}; {} not isolated: other tasks share it", outside.join(", ")),
        if wanted.is_empty() || online_cpus < 2 {
            "with more CPUs, pin the services off CPU 0 and isolate their CPUs (isolcpus=, nohz_full=)".to_owned()
        } else {
            format!(
                "boot with isolcpus={cpus} nohz_full={cpus} rcu_nocbs={cpus} (keep CPU 0 for the system), \
                 or use cpusets/cgroups to keep other tasks off them"
            )
        },
    )
}

/// The rig files: kept by design (not a warning), live, stale (a count and a glob per rig, with
/// `twip-rig clean`), open to other users or another user's at this user's names (each with its
/// owner and path), other users' own.
///
/// Errors: a file of the configured rig that others may write or (for a non-root user) another
/// user owns at its names, and the configured rig running now (a launch of it is refused).
/// Warnings: the same for other rigs (another rig running competes for the CPUs), and stale files.
pub fn resource_checks(inventory: &Inventory, euid: u32, rig: &str) -> Vec<Check> {
    let of = |class| inventory.of(class).collect::<Vec<&RigFile>>();
    let configured = |fs: &[&RigFile]| fs.iter().any(|f| f.rig.as_deref() == Some(rig));
    let mut out = Vec::new();
    let open = of(Class::WritableByOthers);
    if !open.is_empty() {
        let used = open.iter().any(|f| !f.users.is_empty());
        out.push(Check::new(
            "rig_resources.writable_by_others",
            if configured(&open) {
                Level::Error
            } else {
                Level::Warning
            },
            format!(
                "{} writable by other users, who can corrupt the rig or deny its name: {}",
                open.len(),
                listing(&open)
            ),
            if used {
                format!("stop the processes using them, then {}", removal_command(&open, euid))
            } else {
                removal_command(&open, euid)
            },
        ));
    }
    let foreign = of(Class::Foreign);
    if !foreign.is_empty() {
        out.push(Check::new(
            "rig_resources.foreign",
            if euid != 0 && configured(&foreign) {
                Level::Error
            } else {
                Level::Warning
            },
            format!(
                "{} owned by another user at this user's rig names{}: {}",
                foreign.len(),
                if euid == 0 {
                    ""
                } else {
                    "; a rig of the same name cannot use them"
                },
                listing(&foreign)
            ),
            format!(
                "ask the owner to stop their rig, or (once it is stopped) {}",
                removal_command(&foreign, euid)
            ),
        ));
    }
    let live = &inventory.live_rigs;
    if !live.is_empty() {
        let mut pids: Vec<u32> = of(Class::Live).iter().flat_map(|f| f.users.iter().copied()).collect();
        pids.sort_unstable();
        pids.dedup();
        let names = names(live.iter().map(String::as_str));
        let pids = if pids.is_empty() {
            String::new()
        } else {
            format!(
                " (pid {})",
                pids.iter().map(u32::to_string).collect::<Vec<_>>().join(",")
            )
        };
        out.push(if live.contains(rig) {
            Check::new(
                "rig_resources.in_use",
                Level::Error,
                format!("rig {rig:?} runs now{pids}: a launch of it is refused until it ends (running: {names})"),
                "let that rig finish or stop it (Ctrl-C in its terminal, or kill -INT its launcher) before launching \
                 one of the same name",
            )
        } else {
            Check::new(
                "rig_resources.in_use",
                Level::Warning,
                format!(
                    "{} other rig(s) run on this machine{pids}: {names}; they compete for the CPUs",
                    live.len()
                ),
                "let them finish or stop them before a session that needs the machine's timing",
            )
        });
    }
    let stale = of(Class::Stale);
    if !stale.is_empty() {
        let rigs = inventory.rigs(Class::Stale);
        out.push(Check::new(
            "rig_resources.stale",
            Level::Warning,
            format!(
                "{} stale file(s) of {} rig(s) no process runs, left by processes that did not end cleanly, by older \
                 tokens or by older versions{}: {}",
                stale.len(),
                rigs.len(),
                match inventory.unreadable_processes {
                    0 => String::new(),
                    n => format!(" ({n} process(es) could not be inspected)"),
                },
                leftovers::summary(&stale, LISTED)
            ),
            "twip-rig clean (removes this user's stale rig files, never a running rig's)",
        ));
    }
    let kept = inventory.rigs(Class::KeptByDesign);
    if !kept.is_empty() {
        let node_ids = of(Class::KeptByDesign)
            .iter()
            .filter(|f| f.path.starts_with(twip_common::shm::SHM_DIR))
            .count();
        out.push(Check::ok(
            "rig_resources.kept",
            format!(
                "{} rig(s) not running keep, by design, what their next run reuses: {node_ids} node-id file(s) of 16 \
                 bytes in /dev/shm, their directory and iceoryx2 root in this user's private directory ({}); \
                 `twip-rig clean --all` removes them",
                kept.len(),
                names(kept.iter().copied())
            ),
        ));
    }
    let others = of(Class::OtherUsers);
    if !others.is_empty() {
        let mut owners: Vec<u32> = others.iter().map(|f| f.uid).collect();
        owners.sort_unstable();
        owners.dedup();
        out.push(Check::ok(
            "rig_resources.other_users",
            format!(
                "{} file(s) of other users' rigs at their own names (uid {}): theirs, in this user's way in nothing",
                others.len(),
                owners.iter().map(u32::to_string).collect::<Vec<_>>().join(", ")
            ),
        ));
    }
    if out.is_empty() {
        out.push(Check::ok(
            "rig_resources",
            "no twip rig files in /dev/shm, /tmp/iceoryx2 or this user's private directories",
        ));
    }
    out
}

/// How many files or rigs a check names before it counts the rest.
const LISTED: usize = 3;

/// The first [`LISTED`] names, then how many more.
fn names<'a>(all: impl Iterator<Item = &'a str>) -> String {
    let all: Vec<&str> = all.collect();
    let mut parts: Vec<String> = all.iter().take(LISTED).map(|n| format!("{n:?}")).collect();
    if all.len() > LISTED {
        parts.push(format!("and {} more", all.len() - LISTED));
    }
    parts.join(", ")
}

/// "path (uid, mode, users); …" for the first [`LISTED`], then how many more.
fn listing(fs: &[&RigFile]) -> String {
    let mut parts: Vec<String> = fs
        .iter()
        .take(LISTED)
        .map(|f| {
            let users = if f.users.is_empty() {
                String::new()
            } else {
                let pids: Vec<String> = f.users.iter().map(u32::to_string).collect();
                format!(", used by pid {}", pids.join(","))
            };
            format!("{} (uid {}, mode {:04o}{users})", f.path.display(), f.uid, f.mode)
        })
        .collect();
    if fs.len() > LISTED {
        parts.push(format!("and {} more", fs.len() - LISTED));
    }
    parts.join("; ")
}

/// The command that removes `fs`: `sudo` for another user's files.
fn removal_command(fs: &[&RigFile], euid: u32) -> String {
    let sudo = if euid != 0 && fs.iter().any(|f| f.uid != euid) {
        "sudo "
    } else {
        ""
    };
    let args: Vec<String> = fs.iter().map(|f| shell_quote(&f.path.to_string_lossy())).collect();
    format!("{sudo}rm -rf -- {}", args.join(" "))
}

fn shell_quote(s: &str) -> String {
    if s.chars().all(|c| c.is_ascii_alphanumeric() || "/._-+=:".contains(c)) {
        s.to_owned()
    } else {
        format!("'{}'", s.replace('\'', r"'\''"))
    }
}

/// `rig.out_dir`: writable and with room for the configured run (what the launcher's preflight
/// requires).
pub fn out_dir_check(out_dir: &Path, facts: &OutDirFacts, needed: u64, duration_ns: u64) -> Check {
    let where_ = if facts.exists {
        out_dir.display().to_string()
    } else {
        format!("{} (to be created in {})", out_dir.display(), facts.probed.display())
    };
    let mib = |b: u64| format!("{:.1} MiB", b as f64 / 1048576.0);
    if let Err(e) = &facts.writable {
        return Check::new(
            "out_dir",
            Level::Error,
            format!("cannot write in {where_}: {e}"),
            "choose a writable folder: --set rig.out_dir=DIR (or rig.out_dir in the launch file)",
        );
    }
    match &facts.available {
        Err(e) => Check::new(
            "out_dir",
            Level::Warning,
            format!("{where_} is writable; its free space is unknown: {e}"),
            "check the free space by hand (df -h)",
        ),
        Ok(available) => {
            let found = format!(
                "{where_} is writable; {} free ({available} bytes), a {} s run needs about {} ({needed} bytes)",
                mib(*available),
                duration_ns as f64 / 1e9,
                mib(needed)
            );
            match preflight::check_space(&facts.probed, needed, *available, duration_ns) {
                Ok(()) => Check::ok("out_dir", found),
                Err(_) => Check::new(
                    "out_dir",
                    Level::Error,
                    found,
                    "free space there, choose another folder (--set rig.out_dir=DIR) or shorten rig.duration_s",
                ),
            }
        }
    }
}

/// The uid field's effective value from /proc/self/status (`Uid: real effective saved fs`).
pub fn parse_euid(status: &str) -> Option<u32> {
    status
        .lines()
        .find_map(|l| l.strip_prefix("Uid:"))
        .and_then(|rest| rest.split_whitespace().nth(1))
        .and_then(|v| v.parse().ok())
}

/// The effective capability set from /proc/self/status (`CapEff: 000001ffffffffff`).
pub fn parse_cap_eff(status: &str) -> Option<u64> {
    status
        .lines()
        .find_map(|l| l.strip_prefix("CapEff:"))
        .and_then(|v| u64::from_str_radix(v.trim(), 16).ok())
}

fn read(path: &str) -> Option<String> {
    std::fs::read_to_string(path).ok().map(|s| s.trim().to_owned())
}

fn governors() -> Vec<(String, String)> {
    let Ok(entries) = std::fs::read_dir("/sys/devices/system/cpu") else {
        return Vec::new();
    };
    let mut out: Vec<(usize, String, String)> = entries
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            let index: usize = name.strip_prefix("cpu")?.parse().ok()?;
            let governor = std::fs::read_to_string(e.path().join("cpufreq/scaling_governor")).ok()?;
            Some((index, name, governor.trim().to_owned()))
        })
        .collect();
    out.sort();
    out.into_iter().map(|(_, cpu, g)| (cpu, g)).collect()
}

fn out_dir_facts(out_dir: &Path) -> OutDirFacts {
    let exists = out_dir.is_dir();
    // Probe the folder itself, or the nearest parent that exists (where it would be created).
    let probed = out_dir
        .ancestors()
        .find(|p| p.is_dir())
        .map_or_else(|| PathBuf::from("."), Path::to_path_buf);
    OutDirFacts {
        writable: preflight::probe_writable(&probed).map_err(|e| match e {
            preflight::PreflightError::NotWritable { error, .. } => error,
            other => other.to_string(),
        }),
        available: preflight::free_space(&probed).map_err(|e| e.to_string()),
        probed,
        exists,
    }
}

/// Tries SCHED_FIFO at `priority` on a thread that ends at once; the errno text when refused.
fn try_fifo(priority: u8) -> Result<(), String> {
    std::thread::Builder::new()
        .name("doctor-fifo".into())
        .spawn(move || set_thread_fifo(priority))
        .map_err(|e| format!("cannot start the test thread: {e}"))?
        .join()
        .map_err(|_| "the test thread failed".to_owned())?
}

#[allow(unsafe_code)]
fn set_thread_fifo(priority: u8) -> Result<(), String> {
    let param = libc::sched_param {
        sched_priority: libc::c_int::from(priority),
    };
    // SAFETY: pthread_self() is the calling thread, alive for the call; `param` outlives it.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        // pthread functions return the error number itself.
        Err(std::io::Error::from_raw_os_error(rc).to_string())
    }
}

enum RlimitKind {
    RtPrio,
    MemLock,
}

#[allow(unsafe_code)]
fn rlimit(kind: RlimitKind) -> Option<Limit> {
    let resource = match kind {
        RlimitKind::RtPrio => libc::RLIMIT_RTPRIO,
        RlimitKind::MemLock => libc::RLIMIT_MEMLOCK,
    };
    let mut limit = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: `limit` is a valid, writable rlimit for the call.
    if unsafe { libc::getrlimit(resource, &mut limit) } != 0 {
        return None;
    }
    let value = |v: libc::rlim_t| (v != libc::RLIM_INFINITY).then_some(v);
    Some(Limit {
        soft: value(limit.rlim_cur),
        hard: value(limit.rlim_max),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unlimited() -> Option<Limit> {
        Some(Limit { soft: None, hard: None })
    }

    #[test]
    fn status_fields_parse() {
        let status = "Name:\ttwip-rig\nUid:\t1000\t1001\t1000\t1000\nCapEff:\t0000000000800000\n";
        assert_eq!(parse_euid(status), Some(1001));
        assert_eq!(parse_cap_eff(status), Some(1 << 23));
        assert!(has_cap(parse_cap_eff(status), CAP_SYS_NICE));
        assert!(!has_cap(parse_cap_eff(status), CAP_IPC_LOCK));
        assert_eq!(parse_cap_eff("Name: x\n"), None);
    }

    #[test]
    fn fifo_refused_as_requested_is_an_error_with_the_fix() {
        let trial = (80, Err("Operation not permitted (os error 1)".to_owned()));
        let limit = Some(Limit {
            soft: Some(0),
            hard: Some(0),
        });
        let c = fifo_check(Some(80), &trial, limit, 1000, Some(0));
        assert_eq!(c.level, Level::Error);
        assert!(c.detail.contains("priority 80 refused"), "{}", c.detail);
        assert!(
            c.detail.contains("no CAP_SYS_NICE") && c.detail.contains("RLIMIT_RTPRIO 0"),
            "{}",
            c.detail
        );
        let fix = c.fix.unwrap_or_default();
        assert!(
            fix.contains("setcap cap_sys_nice") && fix.contains("rtprio 99"),
            "{fix}"
        );
        // Not asked for: only a warning.
        assert_eq!(fifo_check(None, &trial, limit, 1000, Some(0)).level, Level::Warning);
        assert_eq!(
            fifo_check(Some(80), &(80, Ok(())), unlimited(), 0, None).level,
            Level::Ok
        );
    }

    #[test]
    fn memlock_needs_the_limit_or_the_privilege() {
        let small = Some(Limit {
            soft: Some(8 << 20),
            hard: Some(8 << 20),
        });
        let c = memlock_check(true, small, 1000, Some(0));
        assert_eq!(c.level, Level::Error);
        assert!(
            c.detail.contains("8.0 MiB") && c.detail.contains("ENOMEM"),
            "{}",
            c.detail
        );
        assert!(c.fix.unwrap_or_default().contains("memlock unlimited"));
        // CAP_IPC_LOCK or root lifts the limit; an unlimited limit is enough too.
        assert_eq!(memlock_check(true, small, 1000, Some(1 << 14)).level, Level::Ok);
        assert_eq!(memlock_check(true, small, 0, Some(0)).level, Level::Ok);
        assert_eq!(memlock_check(true, unlimited(), 1000, Some(0)).level, Level::Ok);
        assert_eq!(memlock_check(false, small, 1000, Some(0)).level, Level::Warning);
    }

    #[test]
    fn preemption_models_are_told_apart() {
        // Sample `uname -v` strings of Debian's kernels and /sys/kernel/debug/sched/preempt.
        let rt = preemption_check(None, Some("#1 SMP PREEMPT_RT Debian 6.1.76-1 (2024-02-01)"), None);
        assert_eq!(rt.level, Level::Ok);
        assert_eq!(preemption_check(Some("1\n"), Some("#1 SMP"), None).level, Level::Ok);
        let dynamic = preemption_check(
            None,
            Some("#1 SMP PREEMPT_DYNAMIC Debian 6.12.9-1"),
            Some("none voluntary (full) lazy\n"),
        );
        assert_eq!(dynamic.level, Level::Warning);
        assert!(dynamic.detail.contains("current model full"), "{}", dynamic.detail);
        assert!(!dynamic.fix.clone().unwrap_or_default().contains("preempt=full"));
        let voluntary = preemption_check(None, Some("#1 SMP PREEMPT_DYNAMIC"), Some("none (voluntary) full"));
        assert!(voluntary.fix.unwrap_or_default().contains("preempt=full"));
        let unknown = preemption_check(None, Some("#1 SMP PREEMPT_DYNAMIC @0"), None);
        assert!(unknown.detail.contains("unknown"), "{}", unknown.detail);
        let full = preemption_check(None, Some("#1 SMP PREEMPT Thu Jan 1"), None);
        assert!(full.detail.starts_with("PREEMPT (full"), "{}", full.detail);
        let none = preemption_check(None, Some("#1 SMP Thu Jan 1"), None);
        assert!(none.detail.contains("voluntary or no"), "{}", none.detail);
        assert_eq!(parse_debug_preempt("none voluntary full (lazy)"), Some("lazy"));
    }

    #[test]
    fn governors_other_than_performance_warn() {
        let g = |pairs: &[(&str, &str)]| -> Vec<(String, String)> {
            pairs.iter().map(|(c, g)| (c.to_string(), g.to_string())).collect()
        };
        assert_eq!(
            governor_check(&g(&[("cpu0", "performance"), ("cpu1", "performance\n")])).level,
            Level::Ok
        );
        let mixed = governor_check(&g(&[("cpu0", "performance"), ("cpu1", "powersave")]));
        assert_eq!(mixed.level, Level::Warning);
        assert!(mixed.detail.contains("powersave on cpu1"), "{}", mixed.detail);
        let vm = governor_check(&[]);
        assert_eq!(vm.level, Level::Warning);
        assert!(vm.detail.contains("virtual machine"), "{}", vm.detail);
    }

    #[test]
    fn cpu_lists_parse_like_the_kernel_writes_them() {
        assert_eq!(parse_cpu_list(""), Some(vec![]));
        assert_eq!(parse_cpu_list("1\n"), Some(vec![1]));
        assert_eq!(parse_cpu_list("1-3,5,7-8"), Some(vec![1, 2, 3, 5, 7, 8]));
        assert_eq!(parse_cpu_list("3-1"), None);
        assert_eq!(parse_cpu_list("a"), None);
    }

    #[test]
    fn isolation_is_judged_on_the_pinned_cpus() {
        let pinned = [("controller", 1), ("plant", 0)];
        let c = isolation_check(Some(""), None, &pinned, 2);
        assert_eq!(c.level, Level::Warning);
        assert!(
            c.detail.contains("controller on CPU 1") && c.detail.contains("not supported"),
            "{}",
            c.detail
        );
        assert!(c.fix.unwrap_or_default().contains("isolcpus=1 "));
        assert_eq!(
            isolation_check(Some("2-3"), Some("2-3"), &[("controller", 3), ("plant", 2)], 4).level,
            Level::Ok
        );
        assert_eq!(isolation_check(Some("1"), None, &[], 2).level, Level::Warning);
    }

    #[test]
    fn dma_latency_refusal_is_an_error_only_when_used() {
        let refused = Err("Permission denied (os error 13)".to_owned());
        assert_eq!(dma_latency_check(true, &refused).level, Level::Error);
        assert_eq!(dma_latency_check(false, &refused).level, Level::Warning);
        assert_eq!(dma_latency_check(true, &Ok(())).level, Level::Ok);
    }

    fn file(path: &str, uid: u32, rig: Option<&str>, class: Class, users: &[u32]) -> RigFile {
        RigFile {
            path: PathBuf::from(path),
            uid,
            mode: if class == Class::WritableByOthers { 0o666 } else { 0o600 },
            dir: false,
            rig: rig.map(str::to_owned),
            users: users.to_vec(),
            class,
        }
    }

    fn inventory(files: Vec<RigFile>, live: &[&str]) -> Inventory {
        Inventory {
            files,
            live_rigs: live.iter().map(|r| r.to_string()).collect(),
            unreadable_processes: 0,
        }
    }

    fn by_name(checks: &[Check], name: &str) -> Check {
        match checks.iter().find(|c| c.name == name) {
            Some(c) => c.clone(),
            None => panic!("no {name} in {checks:?}"),
        }
    }

    const NODE_ID: &str = "9204dd183d1c4d8e1ff592a30766ffa6765aa8b5_node.0_10_0.global_mgmt";

    #[test]
    fn kept_by_design_files_are_no_warning_and_stale_ones_a_count_and_a_glob() {
        // 71 rigs that ended cleanly (a node-id file each) and three files of one that did not.
        let mut files: Vec<RigFile> = (0..71)
            .map(|i| {
                let path = format!("/dev/shm/twip_u1000_t{i}_x.abcdefgh_{NODE_ID}");
                file(&path, 1000, Some(&format!("t{i}_x")), Class::KeptByDesign, &[])
            })
            .collect();
        for i in 0..3 {
            let path = format!("/dev/shm/twip_u1000_dead.zzzzzzzz_{i}.data");
            files.push(file(&path, 1000, Some("dead"), Class::Stale, &[]));
        }
        let checks = resource_checks(&inventory(files, &[]), 1000, "lab");
        let kept = by_name(&checks, "rig_resources.kept");
        assert_eq!(kept.level, Level::Ok);
        assert!(
            kept.detail.starts_with("71 rig(s) not running keep, by design"),
            "{}",
            kept.detail
        );
        assert!(
            kept.detail.contains("71 node-id file(s)") && kept.detail.contains("and 68 more"),
            "{}",
            kept.detail
        );
        assert!(
            !kept.detail.contains("/dev/shm/twip_u1000"),
            "no paths: {}",
            kept.detail
        );
        let stale = by_name(&checks, "rig_resources.stale");
        assert_eq!(stale.level, Level::Warning);
        assert!(
            stale.detail.starts_with("3 stale file(s) of 1 rig(s)"),
            "{}",
            stale.detail
        );
        assert!(
            stale.detail.ends_with(": /dev/shm/twip_u1000_dead.zzzzzzzz_*"),
            "{}",
            stale.detail
        );
        assert!(stale.fix.unwrap_or_default().starts_with("twip-rig clean"));
        assert_eq!(checks.len(), 2, "{checks:?}");
    }

    #[test]
    fn open_foreign_and_live_rig_files_are_named_with_owner_and_path() {
        let checks = resource_checks(
            &inventory(
                vec![
                    file(
                        &format!("/dev/shm/twip_u1000_lab.abcdefgh_{NODE_ID}"),
                        0,
                        Some("lab"),
                        Class::WritableByOthers,
                        &[],
                    ),
                    file(
                        &format!("/dev/shm/twip_u1000_old.abcdefgh_{NODE_ID}"),
                        1001,
                        None,
                        Class::Foreign,
                        &[],
                    ),
                    file(
                        "/dev/shm/twip_u1000_run.abcdefgh_1.data",
                        1000,
                        Some("run"),
                        Class::Live,
                        &[4242],
                    ),
                    file(
                        &format!("/dev/shm/twip_u65534_x.abcdefgh_{NODE_ID}"),
                        65534,
                        None,
                        Class::OtherUsers,
                        &[],
                    ),
                ],
                &["run"],
            ),
            1000,
            "lab",
        );
        // World-writable and of the configured rig: an error with the command that removes it.
        let open = by_name(&checks, "rig_resources.writable_by_others");
        assert_eq!(open.level, Level::Error);
        assert!(open.detail.contains("uid 0, mode 0666"), "{}", open.detail);
        assert_eq!(
            open.fix.as_deref(),
            Some(format!("sudo rm -rf -- /dev/shm/twip_u1000_lab.abcdefgh_{NODE_ID}").as_str())
        );
        let foreign = by_name(&checks, "rig_resources.foreign");
        assert_eq!(foreign.level, Level::Warning, "not the configured rig's");
        assert!(foreign.detail.contains("uid 1001"), "{}", foreign.detail);
        // Another rig runs: a warning naming it and its pid; the configured one: an error.
        let live = by_name(&checks, "rig_resources.in_use");
        assert_eq!(live.level, Level::Warning);
        assert!(
            live.detail.contains("\"run\"") && live.detail.contains("pid 4242"),
            "{}",
            live.detail
        );
        let mine = resource_checks(&inventory(Vec::new(), &["lab"]), 1000, "lab");
        assert_eq!(by_name(&mine, "rig_resources.in_use").level, Level::Error);
        assert_eq!(by_name(&checks, "rig_resources.other_users").level, Level::Ok);
        // Nothing at all.
        assert_eq!(
            resource_checks(&inventory(Vec::new(), &[]), 1000, "lab")[0].level,
            Level::Ok
        );
    }

    #[test]
    fn out_dir_without_room_is_an_error_naming_the_numbers() {
        let facts = OutDirFacts {
            probed: PathBuf::from("/mnt/small"),
            exists: false,
            writable: Ok(()),
            available: Ok(2 << 20),
        };
        let c = out_dir_check(Path::new("/mnt/small/run"), &facts, 40 << 20, 25_000_000_000);
        assert_eq!(c.level, Level::Error);
        assert!(
            c.detail.contains("/mnt/small") && c.detail.contains("2097152 bytes"),
            "{}",
            c.detail
        );
        let roomy = OutDirFacts {
            available: Ok(1 << 40),
            ..facts.clone()
        };
        let ok = out_dir_check(Path::new("/mnt/small/run"), &roomy, 40 << 20, 25_000_000_000);
        assert_eq!(ok.level, Level::Ok);
        assert!(ok.detail.contains("to be created in /mnt/small"), "{}", ok.detail);
        let read_only = OutDirFacts {
            writable: Err("Read-only file system (os error 30)".to_owned()),
            ..facts
        };
        assert_eq!(
            out_dir_check(Path::new("/mnt/small/run"), &read_only, 1, 1).level,
            Level::Error
        );
    }

    #[test]
    fn the_report_counts_levels_and_prints_fixes() {
        let r = Report::new(
            PathBuf::from("launch.toml"),
            "twip".into(),
            vec![
                Check::ok("a", "fine"),
                Check::new("b", Level::Warning, "meh", "do x"),
                Check::new("c", Level::Error, "bad", "do y"),
            ],
        );
        assert_eq!((r.ok, r.warnings, r.errors), (1, 1, 1));
        let text = r.text();
        assert!(text.contains("error    c  bad") && text.contains("fix: do y"), "{text}");
        let json = match serde_json::to_value(&r) {
            Ok(v) => v,
            Err(e) => panic!("{e}"),
        };
        assert_eq!(json["checks"][2]["level"], "error");
        assert_eq!(json["checks"][0]["fix"], serde_json::Value::Null);
    }
}
