//! The checks on an external controller's commands (`controller.law = "external"`), pure.
//!
//! The external process never holds the controller role: the rig's controller process sends it
//! one [`ExternalState`] per period and passes on only a command that answers that very state
//! ([`CommandCheck::judge`]): the right ABI version and session token, the echo of the state's
//! `seq` and `issued_ns`, a finite torque within the limit, the first answer to the state, in
//! time. Everything else is counted by [`Rejection`] and never reaches the plant.

use twip_shared_types::TimeNs;
use twip_shared_types::external::{EXTERNAL_ABI_VERSION, ExternalCommand, ExternalState};

/// Why a command was not passed on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Rejection {
    /// Another ABI version.
    AbiVersion,
    /// Not the session's token: not the client the rig started.
    Token,
    /// NaN or ±∞ torque.
    NonFinite,
    /// |torque| beyond the limit.
    BeyondLimit,
    /// It answers a state the rig has not sent (a future or unknown `seq`).
    UnknownState,
    /// It answers an older state than the newest one sent.
    Stale,
    /// `issued_ns` is not the stamp of the state it names.
    WrongStamp,
    /// A second answer to a state already answered.
    Duplicate,
    /// It arrived after the state's deadline.
    Late,
}

impl Rejection {
    /// Every reason, in the order reports list them.
    pub const ALL: [Self; 9] = [
        Self::AbiVersion,
        Self::Token,
        Self::NonFinite,
        Self::BeyondLimit,
        Self::UnknownState,
        Self::Stale,
        Self::WrongStamp,
        Self::Duplicate,
        Self::Late,
    ];

    /// Snake-case name, for logs and the verdict.
    pub fn name(self) -> &'static str {
        match self {
            Self::AbiVersion => "abi_version",
            Self::Token => "token",
            Self::NonFinite => "non_finite",
            Self::BeyondLimit => "beyond_limit",
            Self::UnknownState => "unknown_state",
            Self::Stale => "stale",
            Self::WrongStamp => "wrong_stamp",
            Self::Duplicate => "duplicate",
            Self::Late => "late",
        }
    }
}

/// Rejected commands by reason.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RejectionCounts([u64; Rejection::ALL.len()]);

impl RejectionCounts {
    /// Counts one.
    pub fn add(&mut self, why: Rejection) {
        self.0[why as usize] += 1;
    }

    /// How many for `why`.
    pub fn of(&self, why: Rejection) -> u64 {
        self.0[why as usize]
    }

    /// All reasons together.
    pub fn total(&self) -> u64 {
        self.0.iter().sum()
    }

    /// Commands that came too late: after their state's deadline, or after a newer state was
    /// sent (stale).
    pub fn late(&self) -> u64 {
        self.of(Rejection::Late) + self.of(Rejection::Stale)
    }

    /// Late ones aside: commands that were wrong, not slow.
    pub fn invalid(&self) -> u64 {
        self.total() - self.late()
    }

    /// `" (non_finite 4, duplicate 1)"`: the non-zero counts of the invalid reasons, or `""`.
    pub fn describe_invalid(&self) -> String {
        let parts = self.listed(|r| !matches!(r, Rejection::Late | Rejection::Stale));
        if parts.is_empty() {
            String::new()
        } else {
            format!(" ({parts})")
        }
    }

    /// `"late 312, non_finite 4"`: the non-zero counts, or `"none"`.
    pub fn describe(&self) -> String {
        let parts = self.listed(|_| true);
        if parts.is_empty() { "none".into() } else { parts }
    }

    /// `"name count"` of every reason `which` keeps with a non-zero count, comma-separated.
    fn listed(&self, which: impl Fn(Rejection) -> bool) -> String {
        let parts: Vec<String> = Rejection::ALL
            .into_iter()
            .filter(|r| which(*r) && self.of(*r) > 0)
            .map(|r| format!("{} {}", r.name(), self.of(r)))
            .collect();
        parts.join(", ")
    }
}

/// The check of commands against the states sent: one per run.
#[derive(Clone, Debug)]
pub struct CommandCheck {
    token: u64,
    /// The newest state sent, and whether it was answered.
    outstanding: Option<(ExternalState, bool)>,
    /// Rejected commands so far.
    pub rejected: RejectionCounts,
    /// Commands passed on so far.
    pub accepted: u64,
}

impl CommandCheck {
    /// A check for the session with `token`.
    pub fn new(token: u64) -> Self {
        Self {
            token,
            outstanding: None,
            rejected: RejectionCounts::default(),
            accepted: 0,
        }
    }

    /// Notes the state just sent: from now on only an answer to it is accepted.
    pub fn sent(&mut self, state: &ExternalState) {
        self.outstanding = Some((*state, false));
    }

    /// Whether the newest state sent has been answered by an accepted command.
    pub fn answered(&self) -> bool {
        self.outstanding.is_some_and(|(_, answered)| answered)
    }

    /// Judges `command`, received at `received_ns`: its torque when it is to be passed on, else
    /// why not (counted).
    pub fn judge(&mut self, command: &ExternalCommand, received_ns: TimeNs) -> Result<f64, Rejection> {
        let verdict = self.verdict(command, received_ns);
        match verdict {
            Ok(_) => {
                self.accepted += 1;
                if let Some((_, answered)) = self.outstanding.as_mut() {
                    *answered = true;
                }
            }
            Err(why) => self.rejected.add(why),
        }
        verdict
    }

    fn verdict(&self, c: &ExternalCommand, received_ns: TimeNs) -> Result<f64, Rejection> {
        if c.abi_version != EXTERNAL_ABI_VERSION {
            return Err(Rejection::AbiVersion);
        }
        if c.token != self.token {
            return Err(Rejection::Token);
        }
        let Some((state, answered)) = self.outstanding else {
            return Err(Rejection::UnknownState);
        };
        if c.state_seq > state.seq {
            return Err(Rejection::UnknownState);
        }
        if c.state_seq < state.seq {
            return Err(Rejection::Stale);
        }
        if c.issued_ns != state.issued_ns {
            return Err(Rejection::WrongStamp);
        }
        if answered {
            return Err(Rejection::Duplicate);
        }
        if !c.torque_nm.is_finite() {
            return Err(Rejection::NonFinite);
        }
        if c.torque_nm.abs() > state.torque_limit_nm {
            return Err(Rejection::BeyondLimit);
        }
        if received_ns > state.deadline_ns {
            return Err(Rejection::Late);
        }
        Ok(c.torque_nm)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TOKEN: u64 = 0x5eed_1234_abcd_0001;

    fn state(seq: u64) -> ExternalState {
        ExternalState {
            abi_version: EXTERNAL_ABI_VERSION,
            seq,
            issued_ns: 1_000_000 * (seq + 1),
            deadline_ns: 1_000_000 * (seq + 1) + 500_000,
            torque_limit_nm: 10.0,
            ..ExternalState::default()
        }
    }

    fn answer(s: &ExternalState, torque_nm: f64) -> ExternalCommand {
        ExternalCommand {
            abi_version: EXTERNAL_ABI_VERSION,
            state_seq: s.seq,
            issued_ns: s.issued_ns,
            token: TOKEN,
            torque_nm,
            ..ExternalCommand::default()
        }
    }

    /// Every way an attacker or a buggy client can get a command wrong, one at a time, against
    /// a well-formed answer that passes.
    #[test]
    fn only_a_timely_valid_answer_to_the_newest_state_passes() {
        let s = state(7);
        let on_time = s.deadline_ns;
        let cases: [(ExternalCommand, TimeNs, Rejection); 11] = [
            (
                ExternalCommand {
                    abi_version: 2,
                    ..answer(&s, 1.0)
                },
                on_time,
                Rejection::AbiVersion,
            ),
            (
                ExternalCommand {
                    token: TOKEN ^ 1,
                    ..answer(&s, 1.0)
                },
                on_time,
                Rejection::Token,
            ),
            (answer(&s, f64::NAN), on_time, Rejection::NonFinite),
            (answer(&s, f64::INFINITY), on_time, Rejection::NonFinite),
            (answer(&s, f64::NEG_INFINITY), on_time, Rejection::NonFinite),
            (answer(&s, 10.000_001), on_time, Rejection::BeyondLimit),
            (answer(&s, -1e300), on_time, Rejection::BeyondLimit),
            (answer(&state(8), 1.0), on_time, Rejection::UnknownState),
            (answer(&state(6), 1.0), on_time, Rejection::Stale),
            (
                ExternalCommand {
                    issued_ns: s.issued_ns + 1,
                    ..answer(&s, 1.0)
                },
                on_time,
                Rejection::WrongStamp,
            ),
            (answer(&s, 1.0), on_time + 1, Rejection::Late),
        ];
        for (command, at, why) in cases {
            let mut check = CommandCheck::new(TOKEN);
            check.sent(&s);
            assert_eq!(check.judge(&command, at), Err(why), "{command:?}");
            assert_eq!(check.rejected.of(why), 1);
            assert!(!check.answered());
            // The good answer still passes after a rejected one.
            assert_eq!(check.judge(&answer(&s, -10.0), on_time), Ok(-10.0));
            assert!(check.answered());
        }
    }

    #[test]
    fn a_second_answer_is_a_duplicate_and_nothing_passes_before_a_state() {
        let mut check = CommandCheck::new(TOKEN);
        let s = state(0);
        assert_eq!(check.judge(&answer(&s, 0.5), 0), Err(Rejection::UnknownState));
        check.sent(&s);
        assert_eq!(check.judge(&answer(&s, 0.5), 0), Ok(0.5));
        assert_eq!(check.judge(&answer(&s, 0.5), 0), Err(Rejection::Duplicate));
        check.sent(&state(1));
        assert_eq!(check.judge(&answer(&s, 0.5), 0), Err(Rejection::Stale));
        assert_eq!(check.accepted, 1);
        assert_eq!(check.rejected.total(), 3);
        assert_eq!(check.rejected.invalid(), 2, "a stale answer is a late one");
        assert_eq!(check.rejected.late(), 1);
        assert_eq!(check.rejected.describe(), "unknown_state 1, stale 1, duplicate 1");
    }
}
