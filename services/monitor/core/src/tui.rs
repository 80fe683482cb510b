//! The monitor's terminal view (ratatui): a pure model of the view ([`TuiState`]: page, window,
//! pause) and [`draw`], which renders a [`Recording`] into a ratatui frame. No terminal I/O here:
//! the monitor process owns the terminal and feeds keys and frames; tests render into ratatui's
//! `TestBackend`.
//!
//! Pages: **charts** (φ; x against x̄; u with u0 and u1; s, over a sliding window of the newest
//! samples), **timing** (per process: wake-up lateness and sensor-to-actuation percentiles with
//! their budget, misses, skipped periods), **streams** (counts, rejects, gaps of every stream,
//! and the events) and **parameters** (the live keys and their values in effect; a few are
//! edited here and sent to the controller, see [`ParamsPage`]).

use crate::ingest::{Recording, RoleStats, StreamCounts, event_name, phase_name, since_s};
use crate::live::{ParamKey, ParamsPage, step_of, us};
use ratatui::Frame;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Axis, Block, Chart, Dataset, GraphType, Paragraph, Row, Table};
use std::collections::VecDeque;
use twip_shared_types::payload::{EventKind, LatencySummary, Phase, StageSet, StateSample, TorqueSample};
use twip_shared_types::{TimeNs, state as sx};

/// The sliding window's shortest and longest span, s.
pub const WINDOW_RANGE_S: (f64, f64) = (0.5, 120.0);
/// At most this many points per chart line (the newest samples are decimated evenly).
const MAX_POINTS: usize = 2_000;

/// The view's pages, in `Tab` order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Page {
    /// φ, x and x̄, u with u0 and u1, s over the window.
    Charts,
    /// The processes' loop timing.
    Timing,
    /// What the monitor received, and the events.
    Streams,
    /// The live parameters: their values, and edits sent to the controller.
    Params,
}

impl Page {
    const ALL: [Page; 4] = [Page::Charts, Page::Timing, Page::Streams, Page::Params];

    fn title(self) -> &'static str {
        match self {
            Page::Charts => "1 charts",
            Page::Timing => "2 timing",
            Page::Streams => "3 streams & events",
            Page::Params => "4 parameters",
        }
    }
}

/// A key as the view takes it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Key {
    /// A character (Tab is `'\t'`).
    Char(char),
    /// Arrow up.
    Up,
    /// Arrow down.
    Down,
    /// Enter.
    Enter,
}

/// What the view shows and how: changed by keys only (and the parameters page by the replies
/// and changes the shell feeds it).
#[derive(Clone, Debug, PartialEq)]
pub struct TuiState {
    /// The page shown.
    pub page: Page,
    /// The charts' span, s.
    pub window_s: f64,
    /// When paused: the motion time at which the charts stopped moving, s.
    pub paused_at_s: Option<f64>,
    /// `q` was pressed: the view is to be left (the rig keeps running).
    pub quit: bool,
    /// `E` (shift-e) was pressed: an emergency stop is to be sent (taken by the shell).
    pub estop: bool,
    /// The parameters page.
    pub params: ParamsPage,
}

impl Default for TuiState {
    fn default() -> Self {
        Self {
            page: Page::Charts,
            window_s: 10.0,
            paused_at_s: None,
            quit: false,
            estop: false,
            params: ParamsPage::default(),
        }
    }
}

impl TuiState {
    /// Applies one character key (see [`Self::on`]).
    pub fn on_key(&mut self, key: char, now_s: Option<f64>) {
        self.on(Key::Char(key), now_s);
    }

    /// Applies one key: `p` or space pauses and resumes the charts (at `now_s`, the newest motion
    /// time), `+`/`-` double and halve the window, Tab (`\t`) or `n` the next page, `1`–`4` a page,
    /// `q` leaves the view, `E` (shift-e) asks for an emergency stop. On the parameters page the
    /// arrows select a row, `+`/`-` step its value, space toggles it and Enter sends it
    /// ([`ParamsPage::on_key`]). Other keys do nothing.
    pub fn on(&mut self, key: Key, now_s: Option<f64>) {
        if self.page == Page::Params {
            let param = match key {
                Key::Up => Some(ParamKey::Up),
                Key::Down => Some(ParamKey::Down),
                Key::Enter => Some(ParamKey::Send),
                Key::Char('+' | '=') => Some(ParamKey::Increase),
                Key::Char('-' | '_') => Some(ParamKey::Decrease),
                Key::Char(' ') => Some(ParamKey::Toggle),
                Key::Char(_) => None,
            };
            if let Some(k) = param {
                self.params.on_key(k);
                return;
            }
        }
        let Key::Char(key) = key else {
            return;
        };
        match key {
            'p' | ' ' => {
                self.paused_at_s = match self.paused_at_s {
                    Some(_) => None,
                    None => Some(now_s.unwrap_or(0.0)),
                }
            }
            '+' | '=' => self.window_s = (self.window_s * 2.0).min(WINDOW_RANGE_S.1),
            '-' | '_' => self.window_s = (self.window_s / 2.0).max(WINDOW_RANGE_S.0),
            '\t' | 'n' => {
                let i = Page::ALL.iter().position(|p| *p == self.page).unwrap_or(0);
                self.page = Page::ALL[(i + 1) % Page::ALL.len()];
            }
            '1' => self.page = Page::Charts,
            '2' => self.page = Page::Timing,
            '3' => self.page = Page::Streams,
            '4' => self.page = Page::Params,
            'q' => self.quit = true,
            'E' => self.estop = true,
            _ => {}
        }
    }
}

/// What [`draw`] needs besides the recording.
pub struct TuiInputs<'a> {
    /// The recording so far.
    pub rec: &'a Recording,
    /// `rig.name`.
    pub rig_name: &'a str,
    /// The configured run length, s (0: until stopped).
    pub duration_s: f64,
    /// The monitor's phase.
    pub phase: Phase,
    /// The controller's lateness budget, ns (lateness + compute beyond it is a miss).
    pub lateness_budget_ns: TimeNs,
    /// The injected input delay τ, ns (the floor of sensor-to-actuation).
    pub input_delay_ns: TimeNs,
    /// The target position x̄(t), m, t in s since the motion start.
    pub x_target: &'a dyn Fn(f64) -> f64,
}

/// The newest motion time of the recording (its last state sample or command), s; None before
/// the motion started.
pub fn newest_s(rec: &Recording) -> Option<f64> {
    let start = rec.motion_start_ns?;
    let state = rec.states.back().map(|s| s.sampled_ns);
    let torque = rec.torques.back().map(|t| t.issued_ns);
    state.max(torque).map(|t| since_s(t, start))
}

/// Renders the page of `state` for `inputs` into the whole frame.
pub fn draw(frame: &mut Frame, state: &TuiState, inputs: &TuiInputs) {
    let [header, body, footer] =
        Layout::vertical([Constraint::Length(1), Constraint::Min(0), Constraint::Length(1)]).areas(frame.area());
    frame.render_widget(Paragraph::new(header_line(state, inputs)), header);
    match state.page {
        Page::Charts => draw_charts(frame, body, state, inputs),
        Page::Timing => draw_timing(frame, body, inputs),
        Page::Streams => draw_streams(frame, body, inputs.rec),
        Page::Params => draw_params(frame, body, &state.params),
    }
    let tabs: Vec<Span> = Page::ALL
        .iter()
        .flat_map(|p| {
            let style = if *p == state.page {
                Style::default().add_modifier(Modifier::REVERSED)
            } else {
                Style::default()
            };
            [Span::styled(format!(" {} ", p.title()), style), Span::raw(" ")]
        })
        .collect();
    let mut help = tabs;
    help.push(Span::raw(match state.page {
        Page::Params => "  Tab/1-4 page · ↑↓ select · +/- step · space toggle · Enter send · E E-STOP · Ctrl-C stop",
        _ => "  Tab/1-4 page · p pause · +/- window · q leave the view (the rig runs on) · E E-STOP · Ctrl-C stop",
    }));
    frame.render_widget(Paragraph::new(Line::from(help)), footer);
}

fn header_line(state: &TuiState, inputs: &TuiInputs) -> Line<'static> {
    let t = match newest_s(inputs.rec) {
        Some(t) if inputs.duration_s == 0.0 => format!("t = {t:7.3} s (until stopped)"),
        Some(t) => format!("t = {t:7.3} s of {:.1} s", inputs.duration_s),
        None => "waiting for the motion".into(),
    };
    let paused = match state.paused_at_s {
        Some(at) => format!(" · PAUSED at {at:.3} s"),
        None => String::new(),
    };
    Line::from(vec![
        Span::styled("twip-rig monitor", Style::default().add_modifier(Modifier::BOLD)),
        Span::raw(format!(
            " · {:?} · {} · {t} · window {} s{paused}",
            inputs.rig_name,
            phase_name(inputs.phase),
            state.window_s
        )),
    ])
}

/// `v` with a sign and `precision` decimals; "—" when there is none.
fn signed(v: Option<f64>, precision: usize) -> String {
    match v {
        Some(v) if v.is_finite() => format!("{v:+.precision$}"),
        _ => "—".into(),
    }
}

/// The samples whose time (by `t_ns`) lies in the window ending at `end_s`, decimated evenly to
/// at most [`MAX_POINTS`] (every k-th) and always ending with the window's newest one.
fn in_window<T: Copy>(
    items: &VecDeque<T>,
    t_ns: impl Fn(&T) -> TimeNs,
    start: TimeNs,
    from_s: f64,
    end_s: f64,
) -> Vec<T> {
    let lo = items.partition_point(|x| since_s(t_ns(x), start) < from_s);
    let hi = items.partition_point(|x| since_s(t_ns(x), start) <= end_s).max(lo);
    let step = (hi - lo).div_ceil(MAX_POINTS).max(1);
    let mut out: Vec<T> = items.range(lo..hi).step_by(step).copied().collect();
    if hi > lo
        && !(hi - lo - 1).is_multiple_of(step)
        && let Some(newest) = items.get(hi - 1)
    {
        out.push(*newest);
    }
    out
}

/// One chart's lines: (name, colour, points).
type Lines = Vec<(&'static str, Color, Vec<(f64, f64)>)>;

fn draw_charts(frame: &mut Frame, area: Rect, state: &TuiState, inputs: &TuiInputs) {
    let rec = inputs.rec;
    let end_s = state.paused_at_s.or_else(|| newest_s(rec)).unwrap_or(0.0);
    let from_s = end_s - state.window_s;
    // Until the motion has lasted one window, the axis spans [0, window] and fills from the left.
    let axis = if from_s < 0.0 {
        (0.0, state.window_s)
    } else {
        (from_s, end_s)
    };
    let start = rec.motion_start_ns.unwrap_or(0);
    let states: Vec<StateSample> = if rec.motion_start_ns.is_some() {
        in_window(&rec.states, |s| s.sampled_ns, start, from_s, end_s)
    } else {
        Vec::new()
    };
    let torques: Vec<TorqueSample> = if rec.motion_start_ns.is_some() {
        in_window(&rec.torques, |t| t.issued_ns, start, from_s, end_s)
    } else {
        Vec::new()
    };
    let (states, torques) = (states.as_slice(), torques.as_slice());
    let ts = |s: &StateSample| since_s(s.sampled_ns, start);
    let tu = |t: &TorqueSample| since_s(t.issued_ns, start);
    let state_line = |i: usize| states.iter().map(|s| (ts(s), s.state[i])).collect::<Vec<_>>();
    let torque_line = |f: fn(&TorqueSample) -> f64| torques.iter().map(|t| (tu(t), f(t))).collect::<Vec<_>>();
    let last_state = states.last();
    let last_torque = torques.last();
    let x_bar = states
        .iter()
        .map(|s| (ts(s), (inputs.x_target)(ts(s))))
        .collect::<Vec<_>>();

    let charts: [(String, Lines); 4] = [
        (
            format!("φ = {} rad", signed(last_state.map(|s| s.state[sx::PHI]), 5)),
            vec![("φ", Color::Cyan, state_line(sx::PHI))],
        ),
        (
            format!(
                "x = {} m, x̄ = {} m",
                signed(last_state.map(|s| s.state[sx::X]), 4),
                signed(last_state.map(|s| (inputs.x_target)(ts(s))), 4)
            ),
            vec![("x", Color::Cyan, state_line(sx::X)), ("x̄", Color::Yellow, x_bar)],
        ),
        (
            format!(
                "u = {} N·m (u0 {}, u1 {})",
                signed(last_torque.map(|t| t.torque_nm), 3),
                signed(last_torque.map(|t| t.u0_nm), 3),
                signed(last_torque.map(|t| t.u1_nm), 3)
            ),
            vec![
                ("u", Color::Cyan, torque_line(|t| t.torque_nm)),
                ("u0", Color::Yellow, torque_line(|t| t.u0_nm)),
                ("u1", Color::Magenta, torque_line(|t| t.u1_nm)),
            ],
        ),
        (
            format!("s = {}", signed(last_torque.map(|t| t.s), 5)),
            vec![("s", Color::Cyan, torque_line(|t| t.s))],
        ),
    ];
    let [top, bottom] = Layout::vertical([Constraint::Ratio(1, 2), Constraint::Ratio(1, 2)]).areas(area);
    let [a, b] = Layout::horizontal([Constraint::Ratio(1, 2), Constraint::Ratio(1, 2)]).areas(top);
    let [c, d] = Layout::horizontal([Constraint::Ratio(1, 2), Constraint::Ratio(1, 2)]).areas(bottom);
    for ((title, lines), cell) in charts.iter().zip([a, b, c, d]) {
        frame.render_widget(chart(title, lines, axis), cell);
    }
}

/// A line chart over `x_bounds` with the y range of its finite points (widened when flat).
fn chart<'a>(title: &'a str, lines: &'a Lines, x_bounds: (f64, f64)) -> Chart<'a> {
    let finite = lines
        .iter()
        .flat_map(|(_, _, p)| p.iter().map(|q| q.1))
        .filter(|y| y.is_finite());
    let (lo, hi) = finite.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), y| (lo.min(y), hi.max(y)));
    let (lo, hi) = if lo > hi {
        (-1.0, 1.0)
    } else if hi - lo < 1e-12 {
        (lo - 0.5 * lo.abs().max(1e-3), hi + 0.5 * hi.abs().max(1e-3))
    } else {
        let pad = 0.05 * (hi - lo);
        (lo - pad, hi + pad)
    };
    let datasets = lines
        .iter()
        .map(|(name, colour, points)| {
            Dataset::default()
                .name(*name)
                .marker(Marker::Braille)
                .graph_type(GraphType::Line)
                .style(Style::default().fg(*colour))
                .data(points)
        })
        .collect();
    let label = |v: f64| Line::from(format!("{v:.3}"));
    Chart::new(datasets)
        .block(Block::bordered().title(title))
        .x_axis(Axis::default().bounds([x_bounds.0, x_bounds.1]).labels([
            label(x_bounds.0),
            Line::from("t [s]"),
            label(x_bounds.1),
        ]))
        .y_axis(Axis::default().bounds([lo, hi]).labels([label(lo), label(hi)]))
}

/// p50, p90, p99, max of `l` in µs; dashes without samples.
fn percentile_cells(l: Option<&LatencySummary>) -> [String; 5] {
    match l {
        Some(l) if l.count > 0 => [
            l.count.to_string(),
            us(l.p50_ns),
            us(l.p90_ns),
            us(l.p99_ns),
            us(l.max_ns),
        ],
        _ => std::array::from_fn(|_| "—".into()),
    }
}

fn draw_timing(frame: &mut Frame, area: Rect, inputs: &TuiInputs) {
    let rec = inputs.rec;
    let mut rows = Vec::new();
    let budget = format!("{} (+compute)", us(inputs.lateness_budget_ns));
    let tau = format!("τ = {}", us(inputs.input_delay_ns));
    let roles: [(&str, &RoleStats); 2] = [("controller", &rec.controller_stats), ("plant", &rec.plant_stats)];
    for (role, stats) in roles {
        let st = stats.best();
        let lateness_budget = if role == "controller" { budget.as_str() } else { "" };
        let measured = [
            (
                "wake-up lateness",
                st.as_ref().map(|s| &s.wake_lateness),
                lateness_budget,
            ),
            (
                "sensor-to-actuation",
                st.as_ref().map(|s| &s.sensor_to_actuation),
                tau.as_str(),
            ),
        ];
        for (what, l, budget) in measured {
            if role == "controller" && what == "sensor-to-actuation" {
                continue; // measured where the torque acts: in the plant
            }
            let mut cells = vec![role.to_string(), what.to_string()];
            cells.extend(percentile_cells(l));
            cells.push(budget.to_string());
            cells.push(st.map_or("—".into(), |s| s.deadline_misses.to_string()));
            cells.push(st.map_or("—".into(), |s| s.skipped_cycles.to_string()));
            cells.push(st.map_or("—".into(), |s| s.cycles.to_string()));
            rows.push(Row::new(cells));
        }
        // Each stage of the cycle (wake-up to wake-up; they add up to it), the idle one last.
        let Some(st) = st else { continue };
        let names = StageSet::from_code(st.stage_set).map_or(&[][..], StageSet::names);
        for (name, l) in names.iter().zip(&st.stages) {
            let mut cells = vec![String::new(), format!("  stage {name}")];
            cells.extend(percentile_cells(Some(l)));
            rows.push(Row::new(cells));
        }
    }
    let header = Row::new([
        "process", "µs", "count", "p50", "p90", "p99", "max", "budget", "misses", "skipped", "cycles",
    ])
    .style(Style::default().add_modifier(Modifier::BOLD));
    let widths = [
        Constraint::Length(11),
        Constraint::Length(20),
        Constraint::Length(8),
        Constraint::Length(9),
        Constraint::Length(9),
        Constraint::Length(9),
        Constraint::Length(10),
        Constraint::Length(18),
        Constraint::Length(7),
        Constraint::Length(8),
        Constraint::Length(8),
    ];
    let note = if rec.controller_stats.final_report.is_some() && rec.plant_stats.final_report.is_some() {
        "final reports"
    } else {
        "newest reports (4 Hz)"
    };
    frame.render_widget(
        Table::new(rows, widths)
            .header(header)
            .block(Block::bordered().title(format!("Loop timing, {note}"))),
        area,
    );
}

fn draw_params(frame: &mut Frame, area: Rect, page: &ParamsPage) {
    let [table, status] = Layout::vertical([Constraint::Min(0), Constraint::Length(3)]).areas(area);
    let rows = page.rows.iter().enumerate().map(|(i, row)| {
        let edit = match (step_of(&row.key), &row.draft) {
            (_, Some(draft)) => format!("→ {draft}  (Enter sends)"),
            (Some(_), None) => "editable".into(),
            (None, None) => String::new(),
        };
        let style = if i == page.selected {
            Style::default().add_modifier(Modifier::REVERSED)
        } else {
            Style::default()
        };
        Row::new([row.key.clone(), row.value.clone(), edit]).style(style)
    });
    let widths = [Constraint::Length(40), Constraint::Length(36), Constraint::Min(20)];
    let title = match page.control {
        true => "Live parameters (values in effect)".to_string(),
        false => "Live parameters (values in effect) · control is off (monitor.control = \"off\"): nothing is sent"
            .to_string(),
    };
    frame.render_widget(
        Table::new(rows, widths)
            .header(Row::new(["key", "value", "edit"]).style(Style::default().add_modifier(Modifier::BOLD)))
            .block(Block::bordered().title(title)),
        table,
    );
    let line = page.answer.as_ref().map_or(String::new(), |a| a.line());
    frame.render_widget(
        Paragraph::new(line).block(Block::bordered().title("Last request")),
        status,
    );
}

fn draw_streams(frame: &mut Frame, area: Rect, rec: &Recording) {
    let [top, bottom] = Layout::vertical([Constraint::Length(9), Constraint::Min(0)]).areas(area);
    let streams: [(&str, StreamCounts); 5] = [
        ("state", rec.state_counts),
        ("torque", rec.torque_counts),
        ("stats", rec.stats_counts),
        ("events", rec.event_counts),
        ("heartbeat", rec.heartbeat_counts),
    ];
    let rows = streams.iter().map(|(name, c)| {
        Row::new([
            name.to_string(),
            c.received.to_string(),
            c.rejected.to_string(),
            c.sequence_gaps.to_string(),
            c.reordered.to_string(),
        ])
    });
    let widths = [
        Constraint::Length(11),
        Constraint::Length(10),
        Constraint::Length(10),
        Constraint::Length(10),
        Constraint::Length(10),
    ];
    frame.render_widget(
        Table::new(rows, widths)
            .header(
                Row::new(["stream", "received", "rejected", "gaps", "reordered"])
                    .style(Style::default().add_modifier(Modifier::BOLD)),
            )
            .block(Block::bordered().title("Streams")),
        top,
    );
    let shown = bottom.height.saturating_sub(2) as usize;
    let recent = &rec.recent_events;
    let lines: Vec<Line> = recent
        .range(recent.len().saturating_sub(shown)..)
        .map(|e| {
            let name = EventKind::from_code(e.kind).map_or("unknown", event_name);
            let t = rec
                .motion_start_ns
                .map_or("—".into(), |s| format!("{:8.3} s", since_s(e.t_ns, s)));
            let value = if e.value.is_finite() {
                format!("{}", e.value)
            } else {
                "—".into()
            };
            Line::from(format!("{t}  {name:<16} {value}"))
        })
        .collect();
    frame.render_widget(
        Paragraph::new(lines).block(Block::bordered().title(format!("Events ({})", rec.events_accepted()))),
        bottom,
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixtures::{MS, START, state, stats, torque};
    use ratatui::Terminal;
    use ratatui::backend::TestBackend;
    use twip_shared_types::payload::{RigEvent, Role};

    /// 3 s of a known motion: φ = 0.01·sin, x = t/10, u = 2 − t, one report each, two events.
    fn known_recording() -> Recording {
        let mut rec = Recording::default();
        for k in 0..=3000_u64 {
            let t = k as f64 * 1e-3;
            rec.on_state(&state(
                k,
                k * MS,
                [0.01 * (3.0 * t).sin(), 0.0, 0.1 * t, 0.1],
                2.0 - t,
                0,
            ));
            rec.on_torque(&torque(k, k, k * MS, 2.0 - t));
        }
        rec.on_stats(&stats(Role::Controller, 0, false));
        rec.on_stats(&stats(Role::Plant, 0, true));
        for (seq, kind) in [EventKind::MotionStarted, EventKind::SampleRejected]
            .into_iter()
            .enumerate()
        {
            rec.on_event(&RigEvent {
                seq: seq as u64,
                t_ns: START + 1500 * MS * seq as u64,
                kind: kind as u32,
                source: Role::Plant as u32,
                value: 0.25,
            });
        }
        rec
    }

    fn screen(state: &TuiState, rec: &Recording) -> String {
        let target = |t: f64| 0.2 * t;
        let inputs = TuiInputs {
            rec,
            rig_name: "twip",
            duration_s: 25.0,
            phase: Phase::Running,
            lateness_budget_ns: 500_000,
            input_delay_ns: 10 * MS,
            x_target: &target,
        };
        let mut terminal = match Terminal::new(TestBackend::new(140, 40)) {
            Ok(t) => t,
            Err(e) => panic!("{e}"),
        };
        if let Err(e) = terminal.draw(|f| draw(f, state, &inputs)) {
            panic!("{e}");
        }
        let buffer = terminal.backend().buffer();
        let width = buffer.area.width as usize;
        let cells: Vec<&str> = buffer.content().iter().map(|c| c.symbol()).collect();
        cells.chunks(width).map(|row| row.concat() + "\n").collect()
    }

    #[test]
    fn the_chart_page_shows_the_newest_values_and_the_window() {
        let rec = known_recording();
        let text = screen(&TuiState::default(), &rec);
        println!("{text}"); // `--nocapture` shows the screen
        // The newest sample, t = 3 s: φ = 0.01 sin 9, x = 0.3, x̄ = 0.2·3, u = 2 − 3 = −1.
        let phi = format!("φ = {:+.5} rad", 0.01 * 9.0_f64.sin());
        for needle in [
            "t =   3.000 s of 25.0 s", // the newest command, issued 50 µs after its state
            "window 10 s",
            phi.as_str(),
            "x = +0.3000 m, x̄ = +0.6000 m",
            "u = -1.000 N·m (u0 -0.750, u1 -0.250)",
            "s = +0.12500",
        ] {
            assert!(text.contains(needle), "{needle:?} not on the screen:\n{text}");
        }
    }

    #[test]
    fn the_timing_page_shows_each_stage_of_each_process() {
        let mut rec = Recording::default();
        rec.on_state(&state(0, 0, [0.0; 4], 0.0, 0));
        rec.on_stats(&crate::fixtures::stats_with_stages(Role::Controller, 1, true));
        rec.on_stats(&crate::fixtures::stats_with_stages(Role::Plant, 1, true));
        let state = TuiState {
            page: Page::Timing,
            ..TuiState::default()
        };
        let text = screen(&state, &rec);
        println!("{text}");
        let text: String = text.split_whitespace().collect::<Vec<_>>().join(" ");
        // The fixture: stage i at (i + 1)·10 µs p50, the idle stage the rest of 1 ms; 1001 cycles.
        for needle in [
            "stage wait 1001 10.0 11.0 12.0 14.0",
            "stage compute 1001 20.0",
            "stage idle 1001 900.0",
            "stage lookahead 1001 40.0",
            "stage idle 1001 850.0",
        ] {
            assert!(text.contains(needle), "{needle:?} not on the screen:\n{text}");
        }
    }

    #[test]
    fn the_timing_and_streams_pages_show_the_reports_and_counts() {
        let rec = known_recording();
        let mut state = TuiState::default();
        state.on_key('\t', None);
        assert_eq!(state.page, Page::Timing);
        let text = screen(&state, &rec);
        println!("{text}");
        // The fixture's reports: wake-up lateness p50 8 µs, p99 30 µs; sensor-to-actuation p50
        // 10000.5 µs; 2 misses; 1000 cycles (seq 0).
        for needle in [
            "controller",
            "plant",
            "8.0",
            "30.0",
            "10000.5",
            "500.0",
            "τ = 10000.0",
            "1000",
        ] {
            assert!(text.contains(needle), "{needle:?} not on the screen:\n{text}");
        }
        state.on_key('3', None);
        let text = screen(&state, &rec);
        for needle in [
            "state",
            "3001",
            "Events (2)",
            "motion_started",
            "sample_rejected",
            "1.500 s",
        ] {
            assert!(text.contains(needle), "{needle:?} not on the screen:\n{text}");
        }
    }

    #[test]
    fn keys_pause_resize_and_quit() {
        let mut s = TuiState::default();
        s.on_key('p', Some(2.5));
        assert_eq!(s.paused_at_s, Some(2.5));
        s.on_key('+', None);
        s.on_key('+', None);
        assert_eq!(s.window_s, 40.0);
        for _ in 0..20 {
            s.on_key('-', None);
        }
        assert_eq!(s.window_s, WINDOW_RANGE_S.0);
        s.on_key(' ', Some(9.0));
        assert_eq!(s.paused_at_s, None);
        assert!(!s.quit);
        s.on_key('q', None);
        assert!(s.quit);
        assert!(!s.estop);
        s.on_key('e', None);
        assert!(!s.estop, "a lower-case e is no e-stop");
        s.on_key('E', None);
        assert!(s.estop);
        // Paused at 1 s with a 0.5 s window: the header says so and the charts stop there.
        let mut paused = TuiState::default();
        paused.on_key('p', Some(1.0));
        let text = screen(&paused, &known_recording());
        assert!(text.contains("PAUSED at 1.000 s"), "{text}");
        assert!(
            text.contains(&format!("φ = {:+.5} rad", 0.01 * 3.0_f64.sin())),
            "{text}"
        );
    }

    #[test]
    fn the_parameters_page_routes_its_keys_and_shows_values_drafts_and_answers() {
        let values = [("controller.q", "[10000.0, 0.0, 5.0, 0.0]"), ("controller.r", "1.0")];
        let mut s = TuiState {
            params: ParamsPage::new(values.map(|(k, v)| (k.to_string(), v.to_string())), true),
            ..TuiState::default()
        };
        // Elsewhere + widens the window and Enter does nothing.
        s.on(Key::Char('+'), None);
        s.on(Key::Enter, None);
        assert_eq!(s.window_s, 20.0);
        assert_eq!(s.params.take_request(), None);
        s.on_key('4', None);
        assert_eq!(s.page, Page::Params);
        s.on(Key::Down, None);
        s.on(Key::Char('+'), None);
        assert_eq!(s.window_s, 20.0, "+ steps the value here, not the window");
        let text = screen(&s, &known_recording());
        println!("{text}");
        for needle in [
            "4 parameters",
            "controller.q",
            "[10000.0, 0.0, 5.0, 0.0]",
            "controller.r",
            "→ 1.1",
        ] {
            assert!(text.contains(needle), "{needle:?} not on the screen:\n{text}");
        }
        s.on(Key::Enter, None);
        let edit = s.params.take_request();
        assert_eq!(
            edit.as_ref().map(|e| (e.key.as_str(), e.value.as_str())),
            Some(("controller.r", "1.1"))
        );
        // Tab leaves the page (to the charts: the first page).
        s.on_key('\t', None);
        assert_eq!(s.page, Page::Charts);
        // Control off: the page says so.
        let mut off = TuiState {
            params: ParamsPage::new([("controller.r".to_string(), "1.0".to_string())], false),
            ..TuiState::default()
        };
        off.on_key('4', None);
        let text = screen(&off, &known_recording());
        assert!(text.contains("control is off"), "{text}");
    }
}
