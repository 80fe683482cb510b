//! Timing-jitter statistics of one process's fixed-period loop, as HDR histograms, and the
//! process's CPU use since the motion started.

use crate::health::SequenceTracker;
use twip_runtime::cpu::CpuClock;
use twip_runtime::periodic::Tick;
use twip_runtime::stages::StageTimer;
use twip_runtime::stats::LatencyStats;
use twip_shared_types::payload::{Role, StageSet, TimingStats};

/// An external controller's commands, counted by the controller process.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ExternalCounts {
    /// Passed on to the plant.
    pub accepted: u64,
    /// Rejected as late.
    pub late: u64,
    /// Rejected as invalid or foreign.
    pub rejected: u64,
    /// Periods in which no command passed.
    pub missed: u64,
}

/// Everything a loop measures about itself, cumulative since the motion started.
pub struct LoopStats {
    role: Role,
    period_ns: u64,
    reports: u64,
    last_woke_ns: Option<u64>,
    /// Started at the first wake-up (the motion start); read when a report is built.
    cpu: Option<CpuClock>,
    /// Loop cycles run.
    pub cycles: u64,
    /// Cycles whose lateness plus compute exceeded the budget.
    pub deadline_misses: u64,
    /// Whole periods skipped.
    pub skipped_cycles: u64,
    /// Received samples rejected as non-finite.
    pub rejected_samples: u64,
    /// Cycles without a fresh sample from the peer.
    pub stale_cycles: u64,
    /// Samples rejected as coming from a publisher other than the peer's.
    pub foreign_samples: u64,
    /// Controller: control periods without a fresh command (skipped, late beyond the budget, or
    /// nothing published).
    pub periods_without_command: u64,
    /// Order of the peer's samples.
    pub sequence: SequenceTracker,
    /// Wake-up lateness against the absolute deadline (coordinated omission corrected).
    pub wake_lateness: LatencyStats,
    /// Time between wake-ups.
    pub period: LatencyStats,
    /// Work per cycle.
    pub compute: LatencyStats,
    /// Age of the peer's sample when used.
    pub sample_age: LatencyStats,
    /// Sensor sampling to the instant the resulting torque acted.
    pub sensor_to_actuation: LatencyStats,
    /// Command stamp to the instant it acted.
    pub achieved_delay: LatencyStats,
    /// Controller with an external law: state sent → accepted command received.
    pub external_latency: LatencyStats,
    /// Controller with an external law: commands passed on, late, rejected; periods missed.
    pub external: ExternalCounts,
    /// Each cycle split into its stages (a cycle runs from one wake-up to the next).
    pub stages: StageTimer,
}

impl LoopStats {
    /// Empty statistics of `role`'s loop with period `period_ns`.
    pub fn new(role: Role, period_ns: u64) -> Self {
        Self {
            role,
            period_ns,
            reports: 0,
            last_woke_ns: None,
            cpu: None,
            cycles: 0,
            deadline_misses: 0,
            skipped_cycles: 0,
            rejected_samples: 0,
            stale_cycles: 0,
            foreign_samples: 0,
            periods_without_command: 0,
            sequence: SequenceTracker::default(),
            wake_lateness: LatencyStats::new(),
            period: LatencyStats::new(),
            compute: LatencyStats::new(),
            sample_age: LatencyStats::new(),
            sensor_to_actuation: LatencyStats::new(),
            achieved_delay: LatencyStats::new(),
            external_latency: LatencyStats::new(),
            external: ExternalCounts::default(),
            stages: StageTimer::new(
                match role {
                    Role::Controller => StageSet::Controller,
                    _ => StageSet::Plant,
                },
                0,
                period_ns,
            ),
        }
    }

    /// The same statistics with `set`'s stages, tracing the first `trace_ns` of cycles
    /// (`rig.trace_s`; 0: none). Allocates the trace now, never in the loop.
    pub fn with_stages(mut self, set: StageSet, trace_ns: u64) -> Self {
        self.stages = StageTimer::new(set, trace_ns, self.period_ns);
        self
    }

    /// Stage `stage` of this cycle ended at `now_ns` (an instant the loop read).
    pub fn mark(&mut self, stage: usize, now_ns: u64) {
        self.stages.mark(stage, now_ns);
    }

    /// Notes a wake-up: lateness (with the periods a stall hid, as cyclictest would not) and period.
    /// The first one starts the CPU clock (one `getrusage`, once per run).
    pub fn woke(&mut self, tick: &Tick) {
        if self.cpu.is_none() {
            self.cpu = Some(CpuClock::start());
        }
        self.stages.begin(tick.woke_ns);
        self.cycles += 1;
        self.skipped_cycles += tick.skipped;
        self.wake_lateness
            .record_with_expected_interval(tick.lateness_ns, self.period_ns);
        if let Some(last) = self.last_woke_ns {
            self.period.record(tick.woke_ns.saturating_sub(last));
        }
        self.last_woke_ns = Some(tick.woke_ns);
    }

    /// Notes the end of a cycle's work at `done_ns`; true (a miss) when lateness + work > `budget_ns`.
    pub fn done(&mut self, tick: &Tick, done_ns: u64, budget_ns: u64) -> bool {
        let work = done_ns.saturating_sub(tick.woke_ns);
        self.compute.record(work);
        let missed = tick.lateness_ns + work > budget_ns;
        if missed {
            self.deadline_misses += 1;
        }
        missed
    }

    /// The statistics as a payload sent at `now_ns`, with the process's CPU use read now (zero
    /// before the first wake-up). The final one closes the last cycle at `now_ns`, so its stage
    /// counts are the cycles run; a periodic one's count the cycles closed (one fewer).
    pub fn report(&mut self, now_ns: u64, is_final: bool) -> TimingStats {
        if is_final {
            self.stages.finish(now_ns);
        }
        self.reports += 1;
        let cpu = self.cpu.map(|c| c.elapsed()).unwrap_or_default();
        TimingStats {
            seq: self.reports - 1,
            sent_ns: now_ns,
            role: self.role as u32,
            is_final: u32::from(is_final),
            cycles: self.cycles,
            deadline_misses: self.deadline_misses,
            skipped_cycles: self.skipped_cycles,
            rejected_samples: self.rejected_samples,
            sequence_gaps: self.sequence.gaps,
            reordered_samples: self.sequence.reordered,
            stale_cycles: self.stale_cycles,
            foreign_samples: self.foreign_samples,
            periods_without_command: self.periods_without_command,
            wake_lateness: self.wake_lateness.summary(),
            period: self.period.summary(),
            compute: self.compute.summary(),
            sample_age: self.sample_age.summary(),
            sensor_to_actuation: self.sensor_to_actuation.summary(),
            achieved_delay: self.achieved_delay.summary(),
            external_latency: self.external_latency.summary(),
            external_accepted: self.external.accepted,
            external_late: self.external.late,
            external_rejected: self.external.rejected,
            external_missed: self.external.missed,
            cpu_user_ns: cpu.usage.user_ns,
            cpu_system_ns: cpu.usage.system_ns,
            cpu_wall_ns: cpu.wall_ns,
            voluntary_switches: cpu.usage.voluntary_switches,
            involuntary_switches: cpu.usage.involuntary_switches,
            stage_set: self.stages.set() as u32,
            stage_count: self.stages.count() as u32,
            stages: self.stages.summaries(),
        }
    }
}
