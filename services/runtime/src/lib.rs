//! The thin real-time layer that every process shell of twip-rig shares.
//!
//! The real-time rig runs the controller, the plant and the monitor as separate processes that
//! exchange samples over shared memory. Each of those shells needs the same few things from the
//! operating system, and this crate gives them, knowing nothing of the control law or of the
//! transport:
//!
//! - [`clock`]: `CLOCK_MONOTONIC` in integer nanoseconds ([`monotonic_now_ns`]), the time base
//!   all processes share, and absolute sleeps on it ([`sleep_until_ns`]).
//! - [`periodic`]: a [`PeriodicLoop`] on the fixed grid `first + k·period`, which never drifts,
//!   reports each wake-up's lateness and skips (and counts) deadlines it was too late for.
//! - [`rt_setup`]: SCHED_FIFO, CPU pinning and `mlockall(MCL_CURRENT)` for the calling thread,
//!   each granted or refused on its own; a refusal is a warning in the [`RtReport`], not an error,
//!   so the rig still runs (with larger latencies) where it is not root.
//! - [`cpu`]: the process's CPU time and context switches (`getrusage`), and a [`CpuClock`] that
//!   gives the [`CpuSpan`] since it started (what a process reports as its CPU per second of run).
//! - [`stats`]: [`LatencyStats`], an HDR histogram of nanoseconds with exact extremes and moments,
//!   coordinated-omission correction, merging, a shared-memory-safe [`StatsSummary`], and
//!   HdrHistogram's base64 V2 text for files.
//!
//! **Architecture Invariant:** the pure cores (controller, plant) never depend on this crate;
//! only the process shells do. Nothing here allocates in [`PeriodicLoop::wait_next`] or
//! [`LatencyStats::record`].
//!
//! Linux only (`clock_nanosleep`, `sched_setaffinity`, `pthread_setschedparam`).
//!
//! ```
//! use twip_runtime::{LatencyStats, PeriodicLoop, RtRequest, monotonic_now_ns, rt_setup};
//!
//! // Ask for nothing: nothing is changed and nothing is refused.
//! let report = rt_setup::apply(&RtRequest::NONE);
//! assert!(report.warnings().is_empty());
//!
//! // Five ticks of a 1 ms loop, recording the wake-up lateness.
//! let period_ns = 1_000_000;
//! let first = monotonic_now_ns() + period_ns;
//! let mut timer = PeriodicLoop::new(period_ns, first)?;
//! let mut lateness = LatencyStats::new();
//! for _ in 0..5 {
//!     let tick = timer.wait_next();
//!     assert_eq!(tick.deadline_ns, first + tick.index * period_ns);
//!     lateness.record_with_expected_interval(tick.lateness_ns, period_ns);
//! }
//! let summary = lateness.summary();
//! assert!(summary.count >= 5);
//! assert!(summary.min_ns <= summary.p50_ns && summary.p50_ns <= summary.max_ns);
//! # Ok::<(), twip_runtime::ZeroPeriodError>(())
//! ```

#[cfg(not(target_os = "linux"))]
compile_error!("twip-runtime supports Linux only (clock_nanosleep, sched_setaffinity, pthread_setschedparam)");

mod base64;
pub mod clock;
pub mod cpu;
pub mod periodic;
pub mod rt_setup;
pub mod stages;
pub mod stats;

/// The histogram crate of [`LatencyStats::histogram`] and [`histogram_from_base64`], re-exported
/// so that users see the same version.
pub use hdrhistogram;

pub use clock::{monotonic_now_ns, sleep_until_ns};
pub use cpu::{CpuClock, CpuSpan, CpuUsage};
pub use periodic::{GridPosition, PeriodicLoop, Tick, ZeroPeriodError, grid_deadline_ns, grid_position};
pub use rt_setup::{RtOutcome, RtReport, RtRequest, RtRequestError, online_cpus};
pub use stages::{MAX_TRACE_CYCLES, StageTimer, TracedCycle};
pub use stats::{LatencyStats, StatsError, StatsSummary, histogram_from_base64};
