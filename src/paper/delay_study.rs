//! What `controller.delay = "measured"` buys, in lockstep: the plant's delay 0.02 s under a
//! design for 0.01 s, with the design kept (the paper's controller), with the measured delay
//! (the estimate and its re-design: [`twip_lockstep::sim::redesign_in_lockstep`]), and with the exact
//! design, each with and without jitter. The informative rows of `twip-rig paper` and the
//! README's "Measured delay".

use super::Row;
use twip_config::Scenario;
use twip_lockstep::sim::{self, SimSummary};
use twip_shared_types::TimeNs;

/// The plant's delay in the study, s.
pub const STUDY_PLANT_DELAY_S: f64 = 0.02;
/// The design's delay the study starts from (the paper's), s.
pub const STUDY_DESIGN_DELAY_S: f64 = 0.01;
/// The jitter of the study's jittered cases: normal, σ = 1 ms, seed 1.
pub const STUDY_JITTER_S: f64 = 0.001;

/// How a case of the study treats the delay.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StudyController {
    /// The design for 0.01 s, kept: the paper's controller under a longer delay.
    Fixed,
    /// The design for 0.01 s to start with, then the measured delay.
    Measured,
    /// The design for the plant's 0.02 s from the start.
    Exact,
}

impl StudyController {
    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Fixed => "fixed design (τ_d = 0.01 s)",
            Self::Measured => "measured delay",
            Self::Exact => "exact design (τ_d = 0.02 s)",
        }
    }
}

/// One run of the study.
#[derive(Clone, Debug)]
pub struct StudyCase {
    /// How the delay was treated.
    pub controller: StudyController,
    /// True for the jittered plant delay.
    pub jitter: bool,
    /// What the run achieved.
    pub summary: SimSummary,
    /// The delay the predictor bridged at the end, s.
    pub bridged_delay_s: f64,
    /// The delay of the design in use at the end, s.
    pub design_delay_s: f64,
    /// Designs swapped in during the run.
    pub designs_installed: u64,
    /// When the bridged delay last changed by more than 0.1 ms: settled after this, s.
    pub settled_at_s: f64,
}

/// The six runs of the study on `base` (the paper's scenario), two at a time.
pub fn study(base: &Scenario) -> anyhow::Result<Vec<StudyCase>> {
    let plant = format!("plant.input_delay_s={STUDY_PLANT_DELAY_S}");
    let jitter = [
        "plant.delay.jitter=\"normal\"".to_string(),
        format!("plant.delay.jitter_s={STUDY_JITTER_S}"),
        "plant.delay.seed=1".to_string(),
    ];
    let mut cases = Vec::new();
    for jittered in [false, true] {
        for controller in [
            StudyController::Fixed,
            StudyController::Measured,
            StudyController::Exact,
        ] {
            let mut sets = vec![plant.clone()];
            match controller {
                StudyController::Fixed => sets.push(format!("controller.design_delay_s={STUDY_DESIGN_DELAY_S}")),
                StudyController::Measured => {
                    sets.push(format!("controller.design_delay_s={STUDY_DESIGN_DELAY_S}"));
                    sets.push("controller.delay=\"measured\"".into());
                }
                StudyController::Exact => sets.push(format!("controller.design_delay_s={STUDY_PLANT_DELAY_S}")),
            }
            if jittered {
                sets.extend(jitter.iter().cloned());
            }
            cases.push((controller, jittered, base.with_overrides(&sets)?));
        }
    }
    let run = |(controller, jitter, scenario): &(StudyController, bool, Scenario)| -> anyhow::Result<StudyCase> {
        // The bridged delay at its last move of more than 0.1 ms, and when that was.
        let mut reference: Option<TimeNs> = None;
        let mut settled_at_s = 0.0;
        let mut end = (0, 0.0, 0);
        let summary = sim::run_observed(scenario, |row, c| {
            let bridged = c.delay_ns();
            if reference.is_none_or(|r| bridged.abs_diff(r) > 100_000) {
                reference = Some(bridged);
                settled_at_s = row.t_s;
            }
            end = (bridged, c.design().params.delay_s, c.designs_installed());
        })?;
        Ok(StudyCase {
            controller: *controller,
            jitter: *jitter,
            summary,
            bridged_delay_s: twip_shared_types::ns_to_seconds(end.0),
            design_delay_s: end.1,
            designs_installed: end.2,
            settled_at_s,
        })
    };
    let results: Vec<anyhow::Result<StudyCase>> = std::thread::scope(|scope| {
        let (first, second) = cases.split_at(cases.len() / 2);
        let other = scope.spawn(|| second.iter().map(run).collect::<Vec<_>>());
        let mut mine: Vec<_> = first.iter().map(run).collect();
        match other.join() {
            Ok(rest) => mine.extend(rest),
            Err(_) => mine.push(Err(anyhow::anyhow!("a study thread panicked"))),
        }
        mine
    });
    results.into_iter().collect()
}

/// The study as a markdown table (the README's "Measured delay").
pub fn markdown_table(cases: &[StudyCase]) -> String {
    let mut md = String::from(
        "| plant delay | controller | J | chattering φ̇ [rad/s] | chattering ẋ [m/s] | max \\|φ\\| [rad] | delay bridged at the end [ms] | design τ at the end [ms] | designs swapped in |\n\
         |---|---|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    for c in cases {
        let s = &c.summary;
        md.push_str(&format!(
            "| {} | {} | {:.1} | {:.2e} | {:.2e} | {:.4} | {:.3} | {:.3} | {} |\n",
            if c.jitter {
                "0.02 s, normal jitter σ = 1 ms"
            } else {
                "0.02 s"
            },
            c.controller.name(),
            s.cost_j,
            s.chatter_phi_dot_rad_s,
            s.chatter_x_dot_m_s,
            s.phi_max_rad,
            c.bridged_delay_s * 1e3,
            c.design_delay_s * 1e3,
            c.designs_installed,
        ));
    }
    md
}

/// The study as informative rows of `twip-rig paper`: one for the constant delay, one jittered.
pub fn paper_rows(cases: &[StudyCase]) -> Vec<Row> {
    [false, true]
        .into_iter()
        .filter_map(|jitter| {
            let of = |controller| cases.iter().find(|c| c.jitter == jitter && c.controller == controller);
            let (fixed, measured, exact) = (
                of(StudyController::Fixed)?,
                of(StudyController::Measured)?,
                of(StudyController::Exact)?,
            );
            let three = |f: fn(&SimSummary) -> f64, precision: usize| {
                let v = [fixed, measured, exact].map(|c| f(&c.summary));
                if precision == 0 {
                    format!("{:.2e} / {:.2e} / {:.2e}", v[0], v[1], v[2])
                } else {
                    format!("{:.1} / {:.1} / {:.1}", v[0], v[1], v[2])
                }
            };
            Some(Row {
                quantity: format!(
                    "τ = {STUDY_PLANT_DELAY_S} s in the plant{}, design for {STUDY_DESIGN_DELAY_S} s: fixed / \
                     measured delay / exact design",
                    if jitter { " with normal jitter σ = 1 ms" } else { "" }
                ),
                paper: "(beyond the paper: issue 11)".into(),
                rig: format!(
                    "chattering φ̇ {} rad/s, ẋ {} m/s; J {}; measured: bridges {:.3} ms, design τ {:.3} ms, {} \
                     design(s) swapped in",
                    three(|s| s.chatter_phi_dot_rad_s, 0),
                    three(|s| s.chatter_x_dot_m_s, 0),
                    three(|s| s.cost_j, 1),
                    measured.bridged_delay_s * 1e3,
                    measured.design_delay_s * 1e3,
                    measured.designs_installed,
                ),
                criterion: "informative: the measured delay takes the fixed design's chattering and J to the \
                            exact design's"
                    .into(),
                pass: None,
            })
        })
        .collect()
}
