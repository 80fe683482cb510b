//! What the core's integration tests share: the law options they step with.

use twip_controller::{LawOptions, SwitchingLaw};

/// The paper's law at 1 kHz with no slew limit and a torque limit that never binds.
pub fn options() -> LawOptions {
    LawOptions {
        switching: true,
        switching_law: SwitchingLaw::Sign,
        torque_slew_limit_nm_per_s: 0.0,
        predictor: true,
        torque_limit_nm: 1e6,
        period_ns: 1_000_000,
        max_measurement_age_ns: 5_000_000,
    }
}
