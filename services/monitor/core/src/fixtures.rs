//! Samples of a known recording for tests: a state, a torque command and a timing report built
//! from a few numbers, on a motion that starts at [`START`]. Compiled for this crate's tests and,
//! with the `test-fixtures` feature, for the tests of the crates that use it.

#![allow(missing_docs)]

use twip_shared_types::payload::{LatencySummary, Role, StateSample, TimingStats, TorqueSample};

/// The motion's t = 0, CLOCK_MONOTONIC ns.
pub const START: u64 = 1_000_000_000_000;
/// One millisecond, ns.
pub const MS: u64 = 1_000_000;

/// A state sample `t_ns` after [`START`], sent 10 µs after its sampling.
pub fn state(seq: u64, t_ns: u64, x: [f64; 4], u: f64, flags: u32) -> StateSample {
    StateSample {
        seq,
        sampled_ns: START + t_ns,
        sent_ns: START + t_ns + 10_000,
        motion_start_ns: START,
        state: x,
        applied_torque_nm: u,
        acting_issued_ns: 0,
        acting_since_ns: 0,
        flags,
        reserved: 0,
    }
}

/// The command computed from state `state_seq` (sampled `t_ns` after [`START`]), issued 50 µs
/// later: u0 = ¾u, u1 = ¼u, s = 0.125.
pub fn torque(seq: u64, state_seq: u64, t_ns: u64, u: f64) -> TorqueSample {
    TorqueSample {
        seq,
        issued_ns: START + t_ns + 50_000,
        acts_at_ns: START + t_ns + 10 * MS,
        sent_ns: START + t_ns + 60_000,
        state_seq,
        state_sampled_ns: START + t_ns,
        torque_nm: u,
        u0_nm: 0.75 * u,
        u1_nm: 0.25 * u,
        s: 0.125,
        status: 0,
        reserved: 0,
    }
}

/// A timing report of `role`: 1000 cycles + `seq`, 2 misses, 3 rejected samples, a
/// sensor-to-actuation of 10.0005 ms p50 and a wake-up lateness of 8 µs p50, 30 µs p99; CPU
/// 0.3 s user + 0.1 s system over 2 s of wall time, 1500 voluntary and 7 involuntary switches.
pub fn stats(role: Role, seq: u64, is_final: bool) -> TimingStats {
    let l = LatencySummary {
        count: 1000,
        min_ns: 1_000,
        p50_ns: 10_000_500,
        p90_ns: 10_020_000,
        p99_ns: 10_050_000,
        p999_ns: 10_080_000,
        max_ns: 10_200_000,
        mean_ns: 10_003_000.0,
        stddev_ns: 4_000.0,
    };
    TimingStats {
        seq,
        sent_ns: START + seq * 250 * MS,
        role: role as u32,
        is_final: u32::from(is_final),
        cycles: 1000 + seq,
        deadline_misses: 2,
        rejected_samples: 3,
        sensor_to_actuation: l,
        wake_lateness: LatencySummary {
            p50_ns: 8_000,
            p99_ns: 30_000,
            ..l
        },
        cpu_user_ns: 300 * MS,
        cpu_system_ns: 100 * MS,
        cpu_wall_ns: 2000 * MS,
        voluntary_switches: 1500,
        involuntary_switches: 7,
        ..TimingStats::default()
    }
}

/// [`stats`] with the controller's (or plant's) stages: every stage counts every cycle, stage
/// `i` takes (i + 1) · 10 µs at p50 and the idle stage the rest of a 1 ms period.
pub fn stats_with_stages(role: Role, seq: u64, is_final: bool) -> TimingStats {
    use twip_shared_types::payload::StageSet;
    let mut st = stats(role, seq, is_final);
    let set = match role {
        Role::Controller => StageSet::Controller,
        _ => StageSet::Plant,
    };
    let n = set.names().len();
    st.stage_set = set as u32;
    st.stage_count = n as u32;
    for (i, slot) in st.stages.iter_mut().take(n).enumerate() {
        let p50 = if i + 1 == n {
            1_000_000 - 10_000 * (n as u64 - 1) * n as u64 / 2
        } else {
            10_000 * (i as u64 + 1)
        };
        *slot = LatencySummary {
            count: st.cycles,
            min_ns: p50 / 2,
            p50_ns: p50,
            p90_ns: p50 + 1_000,
            p99_ns: p50 + 2_000,
            p999_ns: p50 + 3_000,
            max_ns: p50 + 4_000,
            mean_ns: p50 as f64,
            stddev_ns: 500.0,
        };
    }
    st
}
