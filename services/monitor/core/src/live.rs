//! The live view's pure state besides the pages of [`crate::tui`]: the log line, when the
//! output is not a terminal (the newest values, the loops' lateness, the counters, as a pure
//! function of the [`Recording`]), and the parameters page's model ([`ParamsPage`]): the live
//! keys with their current values, a selected row, a draft edit, and the one parameter request
//! in flight with its answer (applied, refused, or no answer by a deadline). No I/O: the monitor
//! sends what [`ParamsPage::take_request`] hands it and feeds back replies and changes.

use crate::ingest::{Recording, phase_name, since_s};
use twip_shared_types::operate::{OperatorReply, ParamChange, ReplyStatus};
use twip_shared_types::payload::{LatencySummary, Phase, Role, TimingStats, TorqueSample};
use twip_shared_types::{TimeNs, state as sx};

/// `ns` in µs with one decimal.
pub fn us(ns: u64) -> String {
    format!("{:.1}", ns as f64 / 1e3)
}

fn latency_p(l: Option<&LatencySummary>) -> (String, String) {
    match l {
        Some(l) if l.count > 0 => (us(l.p50_ns), us(l.p99_ns)),
        _ => ("—".into(), "—".into()),
    }
}

/// `v` with a sign, `width` wide and `precision` decimals; "—" when there is no value.
fn signed(v: Option<f64>, width: usize, precision: usize) -> String {
    match v {
        Some(v) if v.is_finite() => format!("{v:+width$.precision$}"),
        _ => format!("{:>width$}", "—"),
    }
}

/// What the live view shows, gathered once per redraw.
struct Snapshot {
    t: Option<f64>,
    x: Option<[f64; 4]>,
    torque: Option<TorqueSample>,
    controller: Option<TimingStats>,
    plant: Option<TimingStats>,
}

impl Snapshot {
    fn of(rec: &Recording) -> Self {
        let last = rec.states.back();
        Self {
            t: last
                .zip(rec.motion_start_ns)
                .map(|(s, start)| since_s(s.sampled_ns, start)),
            x: last.map(|s| s.state),
            torque: rec.torques.back().copied(),
            controller: rec.controller_stats.latest,
            plant: rec.plant_stats.latest,
        }
    }

    fn x(&self, i: usize) -> Option<f64> {
        self.x.map(|x| x[i])
    }

    fn u(&self) -> Option<f64> {
        self.torque.map(|t| t.torque_nm)
    }
}

fn misses(st: Option<TimingStats>) -> String {
    st.map_or("—".into(), |s| s.deadline_misses.to_string())
}

/// The once-a-second log line when stdout is not a terminal.
pub fn log_line(rec: &Recording, phase: Phase) -> String {
    let snap = Snapshot::of(rec);
    let (c50, c99) = latency_p(snap.controller.as_ref().map(|c| &c.wake_lateness));
    let (p50, p99) = latency_p(snap.plant.as_ref().map(|p| &p.wake_lateness));
    let totals = rec.totals();
    format!(
        "monitor {}: t {} s, φ {} rad, x {} m, u {} N·m; wake-up lateness p50/p99: controller {c50}/{c99} µs, \
         plant {p50}/{p99} µs; misses {}/{}; received {} state, {} torque, {} rejected, {} gaps; {} events",
        phase_name(phase),
        snap.t.map_or("—".into(), |t| format!("{t:.1}")),
        signed(snap.x(sx::PHI), 0, 4),
        signed(snap.x(sx::X), 0, 3),
        signed(snap.u(), 0, 2),
        misses(snap.controller),
        misses(snap.plant),
        rec.state_counts.received,
        rec.torque_counts.received,
        totals.rejected,
        totals.sequence_gaps,
        rec.events_accepted()
    )
}

/// How long a parameter request waits for its reply before the page says "no answer", ns. The
/// controller's worker answers within its install wait (0.5 s) plus a design solve.
pub const ANSWER_DEADLINE_NS: TimeNs = 3_000_000_000;

/// How the page steps a key's value: `+`/`-` multiply or divide by a factor (weights and widths,
/// which stay positive) or add and subtract a step; space toggles a bool or flips between two
/// names.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Step {
    /// ×factor / ÷factor (every element of an array).
    Factor(f64),
    /// ±step.
    Add(f64),
    /// true ↔ false.
    Toggle,
    /// One name ↔ the other (quoted TOML strings).
    Either(&'static str, &'static str),
}

/// The keys the page edits, and how; the rest of the live keys are shown only (`twip-rig param
/// set` changes them).
pub const EDITABLE: [(&str, Step); 7] = [
    ("controller.q", Step::Factor(1.1)),
    ("controller.r", Step::Factor(1.1)),
    ("controller.switching", Step::Toggle),
    ("controller.switching_law", Step::Either("sign", "saturation")),
    ("controller.boundary_width", Step::Factor(1.1)),
    ("target.a", Step::Add(1.0)),
    ("target.alpha", Step::Factor(1.1)),
];

/// How `key` is edited here; `None` when it is shown only.
pub fn step_of(key: &str) -> Option<Step> {
    EDITABLE.iter().find(|(k, _)| *k == key).map(|(_, s)| *s)
}

/// A number as TOML, rounded to 6 significant digits (so ×1.1 does not print 17 of them).
fn toml_number(v: f64) -> String {
    let rounded: f64 = format!("{v:.5e}").parse().unwrap_or(v);
    format!("{rounded:?}")
}

/// `value` (TOML text as the controller reports it) moved one step `up` or down by `step`;
/// `None` when the text is not of the step's kind or a result is not finite.
pub fn stepped(value: &str, step: Step, up: bool) -> Option<String> {
    let v = value.trim();
    let number = |x: f64| -> Option<String> {
        let y = match step {
            Step::Factor(f) if up => x * f,
            Step::Factor(f) => x / f,
            Step::Add(d) if up => x + d,
            Step::Add(d) => x - d,
            Step::Toggle | Step::Either(..) => return None,
        };
        y.is_finite().then(|| toml_number(y))
    };
    match step {
        Step::Toggle => match v {
            "true" => Some("false".into()),
            "false" => Some("true".into()),
            _ => None,
        },
        Step::Either(a, b) => {
            let name = v.strip_prefix('"')?.strip_suffix('"')?;
            let other = if name == a {
                b
            } else if name == b {
                a
            } else {
                return None;
            };
            Some(format!("\"{other}\""))
        }
        Step::Factor(_) | Step::Add(_) => match v.strip_prefix('[').and_then(|r| r.strip_suffix(']')) {
            Some(inner) => {
                let items: Option<Vec<String>> = inner
                    .split(',')
                    .map(|x| x.trim().parse::<f64>().ok().filter(|x| x.is_finite()).and_then(number))
                    .collect();
                Some(format!("[{}]", items?.join(", ")))
            }
            None => v.parse::<f64>().ok().filter(|x| x.is_finite()).and_then(number),
        },
    }
}

/// One live key on the page.
#[derive(Clone, Debug, PartialEq)]
pub struct ParamRow {
    /// The dotted key.
    pub key: String,
    /// Its value in effect (the configured one, then each applied change), TOML.
    pub value: String,
    /// The value being edited, not sent yet.
    pub draft: Option<String>,
}

/// A change the page asks for: to be sent as a parameter request.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ParamEdit {
    /// The dotted key.
    pub key: String,
    /// The new value, TOML.
    pub value: String,
}

/// What the page says about the last request.
#[derive(Clone, Debug, PartialEq)]
pub enum ParamAnswer {
    /// Sent; no reply yet.
    Waiting(ParamEdit),
    /// Applied from `at_s` (s since the motion start; `None` before it), with the controller's
    /// text.
    Applied {
        /// The key.
        key: String,
        /// When it took effect, s since the motion start.
        at_s: Option<f64>,
        /// The controller's text.
        text: String,
    },
    /// Accepted but not in effect yet (the motion has not started).
    Pending {
        /// The key.
        key: String,
        /// The controller's text.
        text: String,
    },
    /// Refused: the controller's text names the key, the value and the rule.
    Refused {
        /// The key.
        key: String,
        /// The controller's text.
        text: String,
    },
    /// No reply by [`ANSWER_DEADLINE_NS`].
    NoAnswer(ParamEdit),
    /// `[monitor] control = "off"`: nothing was sent.
    ControlOff,
    /// A request is in flight: one at a time.
    Busy,
    /// The selected key is shown only.
    NotEditable(String),
}

impl ParamAnswer {
    /// The page's status line.
    pub fn line(&self) -> String {
        match self {
            Self::Waiting(e) => format!("sent {} = {}: waiting for the controller", e.key, e.value),
            Self::Applied {
                key,
                at_s: Some(t),
                text,
            } => format!("{key} applied at t = {t:.3} s ({text})"),
            Self::Applied { key, at_s: None, text } => format!("{key} applied ({text})"),
            Self::Pending { key, text } => format!("{key} accepted, not in effect yet: {text}"),
            Self::Refused { key, text } => format!("{key} refused: {text}"),
            Self::NoAnswer(e) => format!(
                "{} = {}: no answer from the controller within {:.0} s (is the rig running?)",
                e.key,
                e.value,
                ANSWER_DEADLINE_NS as f64 / 1e9
            ),
            Self::ControlOff => "control is off (monitor.control = \"off\"): nothing is sent".into(),
            Self::Busy => "a request is in flight: wait for its answer".into(),
            Self::NotEditable(key) => format!("{key} is not editable here (twip-rig param set {key}=…)"),
        }
    }
}

/// A key of the parameters page.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ParamKey {
    /// The row above.
    Up,
    /// The row below.
    Down,
    /// `+`: one step up.
    Increase,
    /// `-`: one step down.
    Decrease,
    /// Space: toggle.
    Toggle,
    /// Enter: send the draft.
    Send,
}

/// The request in flight.
#[derive(Clone, Debug, PartialEq)]
struct InFlight {
    id: u64,
    edit: ParamEdit,
    deadline_ns: TimeNs,
}

/// The parameters page's model.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ParamsPage {
    /// The live keys, in the controller's order.
    pub rows: Vec<ParamRow>,
    /// The selected row.
    pub selected: usize,
    /// Whether requests may be sent (`[monitor] control` is not `"off"`).
    pub control: bool,
    /// The last request's answer, or why nothing was sent.
    pub answer: Option<ParamAnswer>,
    outgoing: Option<ParamEdit>,
    in_flight: Option<InFlight>,
}

impl ParamsPage {
    /// The page with the configured `values` (key, TOML text), sending when `control`.
    pub fn new(values: impl IntoIterator<Item = (String, String)>, control: bool) -> Self {
        Self {
            rows: values
                .into_iter()
                .map(|(key, value)| ParamRow {
                    key,
                    value,
                    draft: None,
                })
                .collect(),
            control,
            ..Self::default()
        }
    }

    /// Applies one key.
    pub fn on_key(&mut self, key: ParamKey) {
        let n = self.rows.len();
        match key {
            ParamKey::Up => self.selected = self.selected.saturating_sub(1),
            ParamKey::Down => self.selected = (self.selected + 1).min(n.saturating_sub(1)),
            ParamKey::Increase | ParamKey::Decrease | ParamKey::Toggle => self.edit(key),
            ParamKey::Send => self.send(),
        }
    }

    fn edit(&mut self, key: ParamKey) {
        let Some(row) = self.rows.get_mut(self.selected) else {
            return;
        };
        let Some(step) = step_of(&row.key) else {
            self.answer = Some(ParamAnswer::NotEditable(row.key.clone()));
            return;
        };
        let toggles = matches!(step, Step::Toggle | Step::Either(..));
        if toggles != (key == ParamKey::Toggle) {
            return; // +/- on a bool or a name, space on a number
        }
        let from = row.draft.as_deref().unwrap_or(&row.value);
        if let Some(next) = stepped(from, step, key == ParamKey::Increase) {
            row.draft = (next != row.value).then_some(next);
        }
    }

    fn send(&mut self) {
        let Some(row) = self.rows.get(self.selected) else {
            return;
        };
        let Some(value) = row.draft.clone() else {
            return;
        };
        if !self.control {
            self.answer = Some(ParamAnswer::ControlOff);
        } else if self.in_flight.is_some() || self.outgoing.is_some() {
            self.answer = Some(ParamAnswer::Busy);
        } else {
            self.outgoing = Some(ParamEdit {
                key: row.key.clone(),
                value,
            });
        }
    }

    /// The change to send, once (the shell sends it and calls [`Self::sent`]).
    pub fn take_request(&mut self) -> Option<ParamEdit> {
        self.outgoing.take()
    }

    /// `edit` went out at `now_ns` as the request `id`: its reply is awaited until the deadline.
    pub fn sent(&mut self, id: u64, edit: ParamEdit, now_ns: TimeNs) {
        self.answer = Some(ParamAnswer::Waiting(edit.clone()));
        self.in_flight = Some(InFlight {
            id,
            edit,
            deadline_ns: now_ns.saturating_add(ANSWER_DEADLINE_NS),
        });
    }

    /// A reply on `operator/reply`: taken when it answers the request in flight and comes from
    /// the controller (others' replies are theirs); true when taken. An undecodable text or
    /// status is shown as such, never trusted.
    pub fn on_reply(&mut self, r: &OperatorReply, motion_start_ns: Option<TimeNs>) -> bool {
        let ours = self
            .in_flight
            .as_ref()
            .is_some_and(|f| f.id == r.id && r.source == Role::Controller as u32);
        let Some(flight) = self.in_flight.take_if(|_| ours) else {
            return false;
        };
        let key = flight.edit.key;
        let text = r.text.text().unwrap_or("(the reply's text is not UTF-8)").to_string();
        self.answer = Some(match ReplyStatus::from_code(r.status) {
            Some(ReplyStatus::Done) if r.effective_ns > 0 => {
                if let Some(row) = self.rows.iter_mut().find(|row| row.key == key) {
                    row.draft = None;
                }
                ParamAnswer::Applied {
                    key,
                    at_s: motion_start_ns.map(|s| since_s(r.effective_ns, s)),
                    text,
                }
            }
            Some(ReplyStatus::Done) => ParamAnswer::Pending { key, text },
            Some(ReplyStatus::Invalid | ReplyStatus::Refused) => ParamAnswer::Refused { key, text },
            None => ParamAnswer::Refused {
                key,
                text: format!("unknown reply status {} ({text})", r.status),
            },
        });
        true
    }

    /// An applied change (the controller's `params` stream): the key's value in effect.
    pub fn on_change(&mut self, c: &ParamChange) {
        let (Some(key), Some(new)) = (c.key.text(), c.new.text()) else {
            return;
        };
        if let Some(row) = self.rows.iter_mut().find(|row| row.key == key) {
            row.value = new.to_string();
            if row.draft.as_deref() == Some(new) {
                row.draft = None;
            }
        }
    }

    /// At `now_ns`: the request in flight past its deadline is given up ("no answer").
    pub fn tick(&mut self, now_ns: TimeNs) {
        if let Some(flight) = self.in_flight.take_if(|f| now_ns >= f.deadline_ns) {
            self.answer = Some(ParamAnswer::NoAnswer(flight.edit));
        }
    }

    /// Whether a request is awaiting its reply.
    pub fn waiting(&self) -> bool {
        self.in_flight.is_some()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixtures::{MS, START, state, stats, torque};
    use twip_shared_types::payload::{EventKind, RigEvent, Role};

    #[test]
    fn the_log_line_shows_the_newest_values_and_no_nan() {
        let empty = Recording::default();
        let mut busy = Recording::default();
        for k in 0..3 {
            busy.on_state(&state(k, k * MS, [-0.123456, -12.3456, -1234.5678, -99.9999], -50.0, 0));
            busy.on_torque(&torque(k, k, k * MS, -50.0));
        }
        busy.on_stats(&stats(Role::Plant, 0, false));
        busy.on_event(&RigEvent {
            seq: 0,
            t_ns: START,
            kind: EventKind::MotionStarted as u32,
            source: Role::Plant as u32,
            value: f64::NAN,
        });
        assert!(!log_line(&empty, Phase::Running).contains("NaN"));
        let line = log_line(&busy, Phase::Running);
        assert!(!line.contains("NaN"), "{line}");
        for needle in [
            "running",
            "φ -0.1235 rad",
            "x -1234.568 m",
            "u -50.00 N·m",
            "plant 8.0/30.0 µs",
            "3 state",
            "1 events",
        ] {
            assert!(line.contains(needle), "{needle:?} not in {line}");
        }
    }
}

#[cfg(test)]
mod params_tests {
    use super::*;
    use twip_shared_types::operate::FixedText;

    fn page(control: bool) -> ParamsPage {
        let values = [
            ("controller.q", "[10000.0, 0.0, 5.0, 0.0]"),
            ("controller.r", "1.0"),
            ("controller.switching", "true"),
            ("controller.switching_law", "\"sign\""),
            ("controller.boundary_width", "0.005"),
            ("controller.g", "[1.0, 0.0, 1.0, 0.0]"),
            ("target.a", "20.0"),
        ];
        ParamsPage::new(values.map(|(k, v)| (k.to_string(), v.to_string())), control)
    }

    fn select(p: &mut ParamsPage, key: &str) {
        while p.selected > 0 {
            p.on_key(ParamKey::Up);
        }
        while p.rows[p.selected].key != key {
            p.on_key(ParamKey::Down);
        }
    }

    fn reply(id: u64, status: ReplyStatus, effective_ns: u64, source: Role, text: &str) -> OperatorReply {
        OperatorReply {
            id,
            effective_ns,
            status: status as u32,
            source: source as u32,
            text: FixedText::new(text),
        }
    }

    #[test]
    fn steps_scale_weights_add_to_targets_and_toggle_bools_and_names() {
        assert_eq!(
            stepped("[10000.0, 0.0, 5.0, 0.0]", Step::Factor(1.1), true).as_deref(),
            Some("[11000.0, 0.0, 5.5, 0.0]")
        );
        assert_eq!(stepped("1.0", Step::Factor(1.1), false).as_deref(), Some("0.909091"));
        assert_eq!(stepped("20.0", Step::Add(1.0), false).as_deref(), Some("19.0"));
        assert_eq!(stepped("true", Step::Toggle, true).as_deref(), Some("false"));
        assert_eq!(
            stepped("\"sign\"", Step::Either("sign", "saturation"), true).as_deref(),
            Some("\"saturation\"")
        );
        // Not of the step's kind, or not finite: no step.
        for (text, step) in [
            ("yes", Step::Toggle),
            ("\"other\"", Step::Either("sign", "saturation")),
            ("[1.0, x]", Step::Factor(1.1)),
            ("1e308", Step::Factor(1e10)),
            ("nan", Step::Add(1.0)),
            ("true", Step::Add(1.0)),
        ] {
            assert_eq!(stepped(text, step, true), None, "{text}");
        }
    }

    #[test]
    fn enter_sends_the_selected_draft_once_and_only_with_control_on() {
        let mut p = page(true);
        assert_eq!(p.rows[0].key, "controller.q");
        p.on_key(ParamKey::Send);
        assert_eq!(p.take_request(), None, "nothing edited: nothing sent");
        p.on_key(ParamKey::Increase);
        p.on_key(ParamKey::Increase);
        assert_eq!(p.rows[0].draft.as_deref(), Some("[12100.0, 0.0, 6.05, 0.0]"));
        assert_eq!(
            p.rows[0].value, "[10000.0, 0.0, 5.0, 0.0]",
            "the value in effect is unchanged"
        );
        p.on_key(ParamKey::Send);
        let edit = p.take_request();
        assert_eq!(
            edit,
            Some(ParamEdit {
                key: "controller.q".into(),
                value: "[12100.0, 0.0, 6.05, 0.0]".into()
            })
        );
        assert_eq!(p.take_request(), None, "taken once");

        select(&mut p, "controller.switching");
        p.on_key(ParamKey::Increase); // + on a bool: nothing
        assert_eq!(p.rows[p.selected].draft, None);
        p.on_key(ParamKey::Toggle);
        assert_eq!(p.rows[p.selected].draft.as_deref(), Some("false"));
        p.on_key(ParamKey::Toggle);
        assert_eq!(p.rows[p.selected].draft, None, "back to the value in effect: no draft");

        select(&mut p, "controller.g");
        p.on_key(ParamKey::Increase);
        assert_eq!(p.answer, Some(ParamAnswer::NotEditable("controller.g".into())));
        assert_eq!(p.rows[p.selected].draft, None);

        let mut off = page(false);
        select(&mut off, "controller.switching");
        off.on_key(ParamKey::Toggle);
        off.on_key(ParamKey::Send);
        assert_eq!(off.take_request(), None, "control off: nothing is sent");
        assert_eq!(off.answer, Some(ParamAnswer::ControlOff));
        assert!(off.answer.as_ref().is_some_and(|a| a.line().contains("control is off")));
    }

    #[test]
    fn the_reply_to_the_request_in_flight_is_shown_and_others_are_not_taken() {
        let start = 1_000_000_000;
        let mut p = page(true);
        select(&mut p, "controller.boundary_width");
        p.on_key(ParamKey::Increase);
        p.on_key(ParamKey::Send);
        let edit = p.take_request().unwrap();
        assert_eq!(edit.value, "0.0055");
        p.sent(42, edit.clone(), 5 * start);
        assert!(p.waiting());
        // A second change while one is in flight: not sent.
        p.on_key(ParamKey::Increase);
        p.on_key(ParamKey::Send);
        assert_eq!(p.take_request(), None);
        assert_eq!(p.answer, Some(ParamAnswer::Busy));
        // Someone else's reply, and ours from a process that does not answer parameters.
        assert!(!p.on_reply(&reply(41, ReplyStatus::Done, 7, Role::Controller, "x"), Some(start)));
        assert!(!p.on_reply(&reply(42, ReplyStatus::Done, 7, Role::Plant, "x"), Some(start)));
        assert!(p.waiting());
        // Ours: applied 2.5 s after the motion start.
        let ok = reply(
            42,
            ReplyStatus::Done,
            start + 2_500_000_000,
            Role::Controller,
            "0.005 → 0.0055",
        );
        assert!(p.on_reply(&ok, Some(start)));
        assert!(!p.waiting());
        let line = p.answer.as_ref().map(ParamAnswer::line).unwrap_or_default();
        assert!(line.contains("applied at t = 2.500 s"), "{line}");
        assert_eq!(p.rows[p.selected].draft, None);
        // The change itself arrives on `params`: the value in effect follows.
        let change = ParamChange {
            key: FixedText::new("controller.boundary_width"),
            new: FixedText::new("0.0055"),
            ..ParamChange::default()
        };
        p.on_change(&change);
        assert_eq!(p.rows[p.selected].value, "0.0055");
        // A corrupt change changes nothing.
        let corrupt = ParamChange {
            key: FixedText::raw(999, [0; 64]),
            ..change
        };
        p.on_change(&corrupt);
        assert_eq!(p.rows[p.selected].value, "0.0055");

        // Refused: the controller's text is shown, the draft stays to be corrected.
        p.on_key(ParamKey::Decrease);
        p.on_key(ParamKey::Send);
        let edit = p.take_request().unwrap();
        p.sent(43, edit, 6 * start);
        let no = reply(
            43,
            ReplyStatus::Invalid,
            0,
            Role::Controller,
            "boundary_width: allowed > 0",
        );
        assert!(p.on_reply(&no, Some(start)));
        let line = p.answer.as_ref().map(ParamAnswer::line).unwrap_or_default();
        assert!(line.contains("refused: boundary_width: allowed > 0"), "{line}");
        assert!(p.rows[p.selected].draft.is_some());
    }

    #[test]
    fn no_reply_by_the_deadline_is_said_and_a_late_reply_is_ignored() {
        let mut p = page(true);
        p.on_key(ParamKey::Increase);
        p.on_key(ParamKey::Send);
        let edit = p.take_request().unwrap();
        p.sent(7, edit.clone(), 1_000);
        p.tick(1_000 + ANSWER_DEADLINE_NS - 1);
        assert_eq!(p.answer, Some(ParamAnswer::Waiting(edit.clone())));
        p.tick(1_000 + ANSWER_DEADLINE_NS);
        assert_eq!(p.answer, Some(ParamAnswer::NoAnswer(edit)));
        assert!(!p.waiting());
        assert!(!p.on_reply(&reply(7, ReplyStatus::Done, 5, Role::Controller, "late"), None));
        // The next request may go.
        p.on_key(ParamKey::Send);
        assert!(p.take_request().is_some());
    }
}

#[cfg(test)]
mod params_properties {
    use super::*;
    use proptest::prelude::*;

    fn any_key() -> impl Strategy<Value = ParamKey> {
        prop_oneof![
            Just(ParamKey::Up),
            Just(ParamKey::Down),
            Just(ParamKey::Increase),
            Just(ParamKey::Decrease),
            Just(ParamKey::Toggle),
            Just(ParamKey::Send),
        ]
    }

    proptest! {
        // PROPTEST_CASES sets the count (default 256).
        #[test]
        fn any_text_steps_without_panic_and_a_weight_scales_by_its_factor(
            text in ".{0,40}",
            x in 1e-6f64..1e6,
            up in any::<bool>(),
        ) {
            for (_, step) in EDITABLE {
                let _ = stepped(&text, step, up);
            }
            let y: f64 = stepped(&format!("{x:?}"), Step::Factor(1.1), up).unwrap().parse().unwrap();
            let want = if up { x * 1.1 } else { x / 1.1 };
            prop_assert!(((y - want) / want).abs() < 1e-5, "{x} → {y}, want {want}");
        }

        #[test]
        fn any_keys_and_replies_keep_one_request_at_a_time_and_a_row_selected(
            keys in proptest::collection::vec((any_key(), any::<u64>(), any::<u32>(), any::<u32>()), 0..60),
        ) {
            let values = [("controller.q", "[1.0, 0.0, 2.0, 0.0]"), ("controller.switching", "true"), ("controller.g", "[1.0]")];
            let mut p = ParamsPage::new(values.map(|(k, v)| (k.to_string(), v.to_string())), true);
            let mut now = 0;
            let mut next_id = 0;
            for (key, id, status, source) in keys {
                p.on_key(key);
                prop_assert!(p.selected < p.rows.len());
                if let Some(edit) = p.take_request() {
                    prop_assert!(!p.waiting(), "a second request while one is in flight");
                    prop_assert!(step_of(&edit.key).is_some());
                    next_id += 1;
                    p.sent(next_id, edit, now);
                }
                let reply = OperatorReply {
                    id: if id % 2 == 0 { next_id } else { id },
                    effective_ns: id,
                    status,
                    source,
                    text: twip_shared_types::operate::FixedText::raw(status, [0xff; 1024]),
                };
                let _ = p.on_reply(&reply, Some(id / 2));
                now += id % 4_000_000_000;
                p.tick(now);
                let _ = p.answer.as_ref().map(ParamAnswer::line);
            }
        }
    }
}
