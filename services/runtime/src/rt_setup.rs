//! Real-time setup of the calling thread: SCHED_FIFO, CPU affinity, memory locking, each with a
//! fallback.
//!
//! Each item is asked for separately and may be refused separately (an unprivileged user gets
//! `EPERM` for SCHED_FIFO, a container may hide a CPU, a small `RLIMIT_MEMLOCK` gives `ENOMEM`).
//! A refusal is never an error: the process runs on with what it has, and the [`RtReport`] says
//! what was granted so that a run's summary shows the conditions its latencies were measured
//! under. [`apply`] also logs every refusal with `tracing::warn!`.
//!
//! Scope: the scheduling policy and the CPU affinity are set for the **calling thread** (threads
//! it spawns afterwards inherit them); memory locking is process-wide. Call [`apply`] from the
//! thread that runs the periodic loop.
//!
//! Memory is locked with `mlockall(MCL_CURRENT)` only, never `MCL_FUTURE`: with `MCL_FUTURE` every
//! later mapping (iceoryx2's shared-memory segments among them) must fit `RLIMIT_MEMLOCK` too, and
//! fails when it does not. Lock after the shared memory has been mapped.
#![allow(unsafe_code)]

use std::fmt;

use serde::{Deserialize, Serialize};

/// The lowest SCHED_FIFO priority on Linux.
pub const FIFO_PRIORITY_MIN: u8 = 1;
/// The highest SCHED_FIFO priority on Linux.
pub const FIFO_PRIORITY_MAX: u8 = 99;

/// What to ask of the operating system for the calling thread.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RtRequest {
    /// Run the calling thread under SCHED_FIFO at this priority (1..=99); `None` leaves the
    /// scheduling policy as it is.
    pub fifo_priority: Option<u8>,
    /// Pin the calling thread to this CPU (0-based, below [`online_cpus`]); `None` leaves the
    /// affinity as it is.
    pub cpu: Option<usize>,
    /// Lock the process's current memory (`mlockall(MCL_CURRENT)`).
    pub lock_memory: bool,
    /// Ask the kernel's PM QoS to keep every CPU's wake-up latency at or below this many µs, by
    /// holding `/dev/cpu_dma_latency` open for the life of the process (what `cyclictest` does
    /// by default; 0 keeps CPUs out of deep idle states). `None` leaves power management alone.
    pub cpu_dma_latency_us: Option<u32>,
}

/// An [`RtRequest`] that asks for something no OS can grant.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum RtRequestError {
    /// The SCHED_FIFO priority is outside 1..=99.
    #[error("SCHED_FIFO priority {priority} is outside {FIFO_PRIORITY_MIN}..={FIFO_PRIORITY_MAX}")]
    PriorityOutOfRange {
        /// The priority asked for.
        priority: u8,
    },
    /// The CPU index is not below the number of online CPUs.
    #[error("CPU {cpu} does not exist: {online} CPUs are online (0..={})", online.saturating_sub(1))]
    CpuOutOfRange {
        /// The CPU asked for.
        cpu: usize,
        /// The number of online CPUs.
        online: usize,
    },
}

impl RtRequest {
    /// Nothing asked for: [`apply`] leaves the thread as it is.
    pub const NONE: RtRequest = RtRequest {
        fifo_priority: None,
        cpu: None,
        lock_memory: false,
        cpu_dma_latency_us: None,
    };

    /// Check the request against what any OS could grant here: priority in 1..=99, CPU below
    /// [`online_cpus`]. Say it at configuration time, before any process starts.
    pub fn validate(&self) -> Result<(), RtRequestError> {
        if let Some(priority) = self.fifo_priority {
            check_priority(priority)?;
        }
        if let Some(cpu) = self.cpu {
            check_cpu(cpu, online_cpus())?;
        }
        Ok(())
    }
}

fn check_priority(priority: u8) -> Result<(), RtRequestError> {
    if (FIFO_PRIORITY_MIN..=FIFO_PRIORITY_MAX).contains(&priority) {
        Ok(())
    } else {
        Err(RtRequestError::PriorityOutOfRange { priority })
    }
}

fn check_cpu(cpu: usize, online: usize) -> Result<(), RtRequestError> {
    // A cpu_set_t holds CPU_SETSIZE (1024) CPUs; an index beyond it cannot be expressed.
    if cpu < online && cpu < 8 * std::mem::size_of::<libc::cpu_set_t>() {
        Ok(())
    } else {
        Err(RtRequestError::CpuOutOfRange { cpu, online })
    }
}

/// What became of one item of an [`RtRequest`].
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "status", rename_all = "snake_case")]
pub enum RtOutcome {
    /// The item was not asked for; nothing was changed.
    NotRequested,
    /// The OS granted it.
    Granted,
    /// The OS refused it (or the request was invalid); the process runs on without it.
    Refused {
        /// Why, e.g. `"EPERM: Operation not permitted"`.
        error: String,
    },
}

impl RtOutcome {
    /// True for [`RtOutcome::Granted`].
    pub fn is_granted(&self) -> bool {
        matches!(self, RtOutcome::Granted)
    }

    /// The reason, for [`RtOutcome::Refused`].
    pub fn refusal(&self) -> Option<&str> {
        match self {
            RtOutcome::Refused { error } => Some(error),
            RtOutcome::NotRequested | RtOutcome::Granted => None,
        }
    }

    fn from_result(result: Result<(), String>) -> Self {
        match result {
            Ok(()) => RtOutcome::Granted,
            Err(error) => RtOutcome::Refused { error },
        }
    }
}

/// What [`apply`] obtained, item by item. Serializes into a run's summary.json.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct RtReport {
    /// What was asked for.
    pub request: RtRequest,
    /// SCHED_FIFO at `request.fifo_priority`.
    pub fifo: RtOutcome,
    /// Pinning to `request.cpu`.
    pub affinity: RtOutcome,
    /// `mlockall(MCL_CURRENT)`.
    pub memory_lock: RtOutcome,
    /// The `/dev/cpu_dma_latency` request.
    pub cpu_dma_latency: RtOutcome,
    /// The calling thread's scheduling policy once `apply` was done, e.g. `"SCHED_OTHER"` or
    /// `"SCHED_FIFO priority 80"`.
    pub thread_policy: String,
}

impl RtReport {
    /// True if something asked for was refused.
    pub fn has_refusals(&self) -> bool {
        [&self.fifo, &self.affinity, &self.memory_lock, &self.cpu_dma_latency]
            .iter()
            .any(|outcome| outcome.refusal().is_some())
    }

    /// One human message per refused item, saying what it costs; empty if nothing was refused.
    pub fn warnings(&self) -> Vec<String> {
        let mut warnings = Vec::new();
        if let Some(error) = self.fifo.refusal() {
            let priority = self
                .request
                .fifo_priority
                .map_or_else(|| "?".to_owned(), |p| p.to_string());
            warnings.push(format!(
                "SCHED_FIFO priority {priority} refused ({error}); running at {}: expect larger wake-up lateness",
                self.thread_policy
            ));
        }
        if let Some(error) = self.affinity.refusal() {
            let cpu = self.request.cpu.map_or_else(|| "?".to_owned(), |c| c.to_string());
            warnings.push(format!(
                "pinning to CPU {cpu} refused ({error}); the thread may migrate between CPUs: expect larger \
                 wake-up lateness and cache misses"
            ));
        }
        if let Some(error) = self.memory_lock.refusal() {
            warnings.push(format!(
                "mlockall(MCL_CURRENT) refused ({error}); memory stays unlocked: page faults may add latency"
            ));
        }
        if let Some(error) = self.cpu_dma_latency.refusal() {
            warnings.push(format!(
                "/dev/cpu_dma_latency refused ({error}); CPUs may enter deep idle states: expect tens of µs \
                 more wake-up lateness"
            ));
        }
        warnings
    }
}

impl fmt::Display for RtReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fn item(outcome: &RtOutcome) -> &str {
            match outcome {
                RtOutcome::NotRequested => "not requested",
                RtOutcome::Granted => "granted",
                RtOutcome::Refused { error } => error,
            }
        }
        write!(
            f,
            "scheduling: {} ({}), affinity: {}, memory lock: {}, cpu_dma_latency: {}",
            self.thread_policy,
            item(&self.fifo),
            item(&self.affinity),
            item(&self.memory_lock),
            item(&self.cpu_dma_latency)
        )
    }
}

/// The number of online CPUs (`sysconf(_SC_NPROCESSORS_ONLN)`), at least 1.
pub fn online_cpus() -> usize {
    // SAFETY: sysconf takes no pointers and only reads system configuration.
    let n = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) };
    usize::try_from(n).ok().filter(|&n| n > 0).unwrap_or(1)
}

/// Ask the OS for each item of `request`, for the calling thread (affinity, scheduling) and the
/// process (memory lock), in the order affinity, memory lock, SCHED_FIFO.
///
/// Never fails: an invalid or refused item is reported as [`RtOutcome::Refused`], logged with
/// `tracing::warn!`, and the rest is still tried.
pub fn apply(request: &RtRequest) -> RtReport {
    let affinity = match request.cpu {
        None => RtOutcome::NotRequested,
        Some(cpu) => RtOutcome::from_result(
            check_cpu(cpu, online_cpus())
                .map_err(|e| format!("invalid request: {e}"))
                .and_then(|()| pin_to_cpu(cpu)),
        ),
    };
    let memory_lock = if request.lock_memory {
        RtOutcome::from_result(lock_current_memory())
    } else {
        RtOutcome::NotRequested
    };
    let cpu_dma_latency = match request.cpu_dma_latency_us {
        None => RtOutcome::NotRequested,
        Some(us) => RtOutcome::from_result(hold_cpu_dma_latency(us)),
    };
    // Last, so that the set-up work above does not run at real-time priority.
    let fifo = match request.fifo_priority {
        None => RtOutcome::NotRequested,
        Some(priority) => RtOutcome::from_result(
            check_priority(priority)
                .map_err(|e| format!("invalid request: {e}"))
                .and_then(|()| set_fifo(priority)),
        ),
    };
    let report = RtReport {
        request: *request,
        fifo,
        affinity,
        memory_lock,
        cpu_dma_latency,
        thread_policy: current_thread_policy(),
    };
    for warning in report.warnings() {
        tracing::warn!("{warning}");
    }
    report
}

/// The open `/dev/cpu_dma_latency`: the kernel honours the request while it stays open.
static CPU_DMA_LATENCY: std::sync::OnceLock<std::fs::File> = std::sync::OnceLock::new();

/// Writes the PM QoS request (a native-endian i32 of µs) and keeps the file open until exit.
fn hold_cpu_dma_latency(us: u32) -> Result<(), String> {
    use std::io::Write;
    if CPU_DMA_LATENCY.get().is_some() {
        return Ok(());
    }
    let value = i32::try_from(us).map_err(|_| format!("invalid request: {us} µs is too large"))?;
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/cpu_dma_latency")
        .map_err(|e| io_error_text(&e))?;
    file.write_all(&value.to_ne_bytes()).map_err(|e| io_error_text(&e))?;
    let _ = CPU_DMA_LATENCY.set(file);
    Ok(())
}

fn io_error_text(e: &std::io::Error) -> String {
    e.raw_os_error().map_or_else(|| e.to_string(), os_error_text)
}

/// `"EPERM: Operation not permitted"` for an errno value.
fn os_error_text(errno: i32) -> String {
    let name = match errno {
        libc::EPERM => "EPERM",
        libc::ESRCH => "ESRCH",
        libc::EINVAL => "EINVAL",
        libc::ENOMEM => "ENOMEM",
        libc::EAGAIN => "EAGAIN",
        libc::EFAULT => "EFAULT",
        libc::ENOSYS => "ENOSYS",
        libc::ENOTSUP => "ENOTSUP",
        _ => "",
    };
    let full = std::io::Error::from_raw_os_error(errno).to_string();
    let message = full.strip_suffix(&format!(" (os error {errno})")).unwrap_or(&full);
    if name.is_empty() {
        format!("errno {errno}: {message}")
    } else {
        format!("{name}: {message}")
    }
}

fn last_os_error_text() -> String {
    os_error_text(std::io::Error::last_os_error().raw_os_error().unwrap_or(0))
}

fn pin_to_cpu(cpu: usize) -> Result<(), String> {
    // SAFETY: cpu_set_t is a plain bit array, valid when zeroed (the empty set).
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    // SAFETY: `cpu` was checked against CPU_SETSIZE by `check_cpu`, so CPU_SET stays in bounds.
    unsafe { libc::CPU_SET(cpu, &mut set) };
    // SAFETY: `set` is a valid cpu_set_t of the size passed; pid 0 means the calling thread.
    let rc = unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) };
    if rc == 0 { Ok(()) } else { Err(last_os_error_text()) }
}

fn lock_current_memory() -> Result<(), String> {
    // SAFETY: mlockall takes no pointers; MCL_CURRENT only pins pages already mapped.
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT) };
    if rc == 0 { Ok(()) } else { Err(last_os_error_text()) }
}

fn set_fifo(priority: u8) -> Result<(), String> {
    let param = libc::sched_param {
        sched_priority: libc::c_int::from(priority),
    };
    // SAFETY: pthread_self() is the calling thread, alive for the call; `param` is a valid
    // sched_param that outlives it.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    // pthread functions return the error number itself.
    if rc == 0 { Ok(()) } else { Err(os_error_text(rc)) }
}

/// The calling thread's policy and, for the real-time policies, its priority.
pub(crate) fn current_thread_policy() -> String {
    let mut policy: libc::c_int = 0;
    let mut param = libc::sched_param { sched_priority: 0 };
    // SAFETY: both out-pointers are valid and writable for the call; pthread_self() is alive.
    let rc = unsafe { libc::pthread_getschedparam(libc::pthread_self(), &mut policy, &mut param) };
    if rc != 0 {
        return format!("unknown policy ({})", os_error_text(rc));
    }
    match policy {
        libc::SCHED_FIFO => format!("SCHED_FIFO priority {}", param.sched_priority),
        libc::SCHED_RR => format!("SCHED_RR priority {}", param.sched_priority),
        libc::SCHED_OTHER => "SCHED_OTHER".to_owned(),
        libc::SCHED_BATCH => "SCHED_BATCH".to_owned(),
        libc::SCHED_IDLE => "SCHED_IDLE".to_owned(),
        other => format!("scheduling policy {other}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn assert_consistent(outcome: &RtOutcome, requested: bool) {
        match outcome {
            RtOutcome::NotRequested => assert!(!requested),
            RtOutcome::Granted => assert!(requested),
            RtOutcome::Refused { error } => {
                assert!(requested);
                assert!(!error.trim().is_empty());
            }
        }
    }

    #[test]
    fn validate_rejects_priorities_outside_1_to_99() {
        for priority in [0, 100, 255] {
            let request = RtRequest {
                fifo_priority: Some(priority),
                ..RtRequest::NONE
            };
            assert_eq!(request.validate(), Err(RtRequestError::PriorityOutOfRange { priority }));
        }
        for priority in [1, 50, 99] {
            assert_eq!(
                RtRequest {
                    fifo_priority: Some(priority),
                    ..RtRequest::NONE
                }
                .validate(),
                Ok(())
            );
        }
    }

    #[test]
    fn validate_rejects_a_cpu_that_is_not_online() {
        let online = online_cpus();
        assert!(online >= 1);
        for cpu in [online, online + 1, usize::MAX] {
            let request = RtRequest {
                cpu: Some(cpu),
                ..RtRequest::NONE
            };
            assert_eq!(request.validate(), Err(RtRequestError::CpuOutOfRange { cpu, online }));
        }
        assert_eq!(
            RtRequest {
                cpu: Some(online - 1),
                ..RtRequest::NONE
            }
            .validate(),
            Ok(())
        );
        assert_eq!(RtRequest::NONE.validate(), Ok(()));
    }

    #[test]
    fn validation_errors_name_the_value_and_the_range() {
        let text = RtRequestError::PriorityOutOfRange { priority: 0 }.to_string();
        assert_eq!(text, "SCHED_FIFO priority 0 is outside 1..=99");
        let text = RtRequestError::CpuOutOfRange { cpu: 2, online: 2 }.to_string();
        assert_eq!(text, "CPU 2 does not exist: 2 CPUs are online (0..=1)");
    }

    #[test]
    fn nothing_requested_changes_nothing() {
        let before = current_thread_policy();
        let report = apply(&RtRequest::NONE);
        assert_eq!(report.fifo, RtOutcome::NotRequested);
        assert_eq!(report.affinity, RtOutcome::NotRequested);
        assert_eq!(report.memory_lock, RtOutcome::NotRequested);
        assert!(!report.has_refusals());
        assert!(report.warnings().is_empty());
        assert_eq!(report.thread_policy, before);
    }

    #[test]
    fn an_invalid_request_is_refused_without_asking_the_os() {
        std::thread::spawn(|| {
            let request = RtRequest {
                fifo_priority: Some(0),
                cpu: Some(usize::MAX),
                lock_memory: false,
                cpu_dma_latency_us: None,
            };
            let before = current_thread_policy();
            let report = apply(&request);
            assert!(
                report
                    .fifo
                    .refusal()
                    .unwrap()
                    .starts_with("invalid request: SCHED_FIFO priority 0")
            );
            assert!(report.affinity.refusal().unwrap().starts_with("invalid request: CPU "));
            assert_eq!(report.memory_lock, RtOutcome::NotRequested);
            assert_eq!(report.thread_policy, before);
            let warnings = report.warnings();
            assert_eq!(warnings.len(), 2);
            assert!(warnings[0].starts_with("SCHED_FIFO priority 0 refused (invalid request"));
            assert!(warnings[0].ends_with("expect larger wake-up lateness"));
        })
        .join()
        .unwrap();
    }

    #[test]
    fn locking_memory_is_granted_or_refused_with_a_reason() {
        let report = apply(&RtRequest {
            lock_memory: true,
            ..RtRequest::NONE
        });
        assert_consistent(&report.memory_lock, true);
        assert_eq!(report.fifo, RtOutcome::NotRequested);
        assert_eq!(report.affinity, RtOutcome::NotRequested);
        assert_eq!(report.has_refusals(), !report.memory_lock.is_granted());
        assert_eq!(report.warnings().len(), usize::from(!report.memory_lock.is_granted()));
        if report.memory_lock.is_granted() {
            // Leave the test process as it was.
            // SAFETY: munlockall takes no pointers.
            assert_eq!(unsafe { libc::munlockall() }, 0);
        } else {
            assert!(report.warnings()[0].starts_with("mlockall(MCL_CURRENT) refused ("));
        }
    }

    fn thread_affinity() -> Vec<usize> {
        // SAFETY: cpu_set_t is a plain bit array, valid when zeroed (the empty set).
        let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
        // SAFETY: `set` is a valid, writable cpu_set_t of the size passed; pid 0 is this thread.
        let rc = unsafe { libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) };
        assert_eq!(rc, 0);
        // SAFETY: every index is below CPU_SETSIZE.
        (0..8 * std::mem::size_of::<libc::cpu_set_t>())
            .filter(|&cpu| unsafe { libc::CPU_ISSET(cpu, &set) })
            .collect()
    }

    #[test]
    fn pinning_a_thread_either_pins_it_or_says_why_not() {
        // In a thread of its own: affinity is per thread, and the test harness's threads stay as
        // they were.
        std::thread::spawn(|| {
            let cpu = online_cpus() - 1;
            let before = thread_affinity();
            let report = apply(&RtRequest {
                cpu: Some(cpu),
                ..RtRequest::NONE
            });
            assert_consistent(&report.affinity, true);
            if report.affinity.is_granted() {
                assert_eq!(thread_affinity(), vec![cpu]);
            } else {
                assert_eq!(thread_affinity(), before);
                assert!(report.warnings()[0].starts_with(&format!("pinning to CPU {cpu} refused (")));
            }
        })
        .join()
        .unwrap();
    }

    #[test]
    fn sched_fifo_in_a_spawned_thread_is_granted_or_refused_with_a_reason() {
        // In a thread of its own, which ends right after: the test process never runs at
        // SCHED_FIFO. The thread only reads its own policy back.
        std::thread::spawn(|| {
            let report = apply(&RtRequest {
                fifo_priority: Some(10),
                ..RtRequest::NONE
            });
            assert_consistent(&report.fifo, true);
            if report.fifo.is_granted() {
                assert_eq!(report.thread_policy, "SCHED_FIFO priority 10");
                assert!(report.warnings().is_empty());
            } else {
                assert!(!report.thread_policy.starts_with("SCHED_FIFO priority 10"));
                let warnings = report.warnings();
                assert_eq!(warnings.len(), 1);
                assert!(warnings[0].starts_with("SCHED_FIFO priority 10 refused ("));
                assert!(warnings[0].contains(&format!("running at {}", report.thread_policy)));
            }
        })
        .join()
        .unwrap();
        // The harness thread is untouched.
        assert!(!current_thread_policy().starts_with("SCHED_FIFO"));
    }

    #[test]
    fn os_errors_read_as_name_and_message() {
        assert_eq!(os_error_text(libc::EPERM), "EPERM: Operation not permitted");
        assert_eq!(os_error_text(libc::ENOMEM), "ENOMEM: Cannot allocate memory");
        assert!(os_error_text(libc::EBADF).starts_with(&format!("errno {}: ", libc::EBADF)));
    }

    #[test]
    fn cpu_dma_latency_is_granted_or_refused_with_a_reason() {
        let report = apply(&RtRequest {
            cpu_dma_latency_us: Some(0),
            ..RtRequest::NONE
        });
        assert_consistent(&report.cpu_dma_latency, true);
        assert_eq!(report.has_refusals(), !report.cpu_dma_latency.is_granted());
        if report.cpu_dma_latency.is_granted() {
            assert!(CPU_DMA_LATENCY.get().is_some(), "the request is held open");
        }
    }

    #[test]
    fn the_refusal_warning_reads_as_specified() {
        let report = RtReport {
            request: RtRequest {
                fifo_priority: Some(80),
                ..RtRequest::NONE
            },
            fifo: RtOutcome::Refused {
                error: os_error_text(libc::EPERM),
            },
            affinity: RtOutcome::NotRequested,
            memory_lock: RtOutcome::NotRequested,
            cpu_dma_latency: RtOutcome::NotRequested,
            thread_policy: "SCHED_OTHER".to_owned(),
        };
        assert_eq!(
            report.warnings(),
            vec![
                "SCHED_FIFO priority 80 refused (EPERM: Operation not permitted); running at SCHED_OTHER: expect \
                 larger wake-up lateness"
                    .to_owned()
            ]
        );
    }
}
