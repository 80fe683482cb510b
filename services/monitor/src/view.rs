//! The monitor's live view, the I/O half: on a terminal the ratatui view of `twip_monitor::tui`
//! (crossterm backend, alternate screen, keys read from the terminal), otherwise a log line per
//! second. Keys are read every 5 ms (an `E` e-stop goes out within that), the view redrawn every
//! 200 ms and after a key. `q` leaves the view for log lines, the rig running on; Ctrl-C (a key in raw mode, so
//! no signal) is turned back into SIGINT to this process group, so it stops the rig as on a
//! plain terminal.

use std::time::Duration;
use twip_controller::exp_poly::ExpPoly;
use twip_monitor::ingest::Recording;
use twip_monitor::live::{ParamsPage, log_line};
use twip_monitor::tui::{self, Key, TuiInputs, TuiState};
use twip_shared_types::operate::ParamChange;
use twip_shared_types::payload::Phase;
use twip_shared_types::{TimeNs, state as sx};

use ratatui::crossterm::event::{self, Event, KeyCode, KeyEventKind, KeyModifiers};
use twip_config::{ControlPolicyName, Scenario};

/// Redraw period of the terminal view, ns.
const TUI_PERIOD_NS: u64 = 200_000_000;
/// Keys are read this often, ns: an `E` (e-stop) leaves within this of its press, and a key
/// redraws at once.
const KEY_PERIOD_NS: u64 = 5_000_000;
/// The terminal view is cleared and redrawn whole this often, ns: other processes' log lines
/// that reached the terminal are wiped.
const TUI_FULL_REDRAW_NS: u64 = 2_000_000_000;
/// Period of the log line when the output is not a terminal, ns.
const LOG_PERIOD_NS: u64 = 1_000_000_000;

/// The terminal view, while it is shown; the monitor's own log lines go to the run's log file
/// meanwhile (see [`twip_common::logs`]).
struct Tui {
    terminal: ratatui::DefaultTerminal,
    state: TuiState,
    next_clear_ns: TimeNs,
}

impl Drop for Tui {
    fn drop(&mut self) {
        ratatui::restore();
        twip_common::logs::restore();
    }
}

/// The live view of one monitor run.
pub(super) struct LiveView {
    tui: Option<Tui>,
    next_ns: TimeNs,
    next_keys_ns: TimeNs,
    target: ExpPoly,
    rig_name: String,
    duration_s: f64,
    lateness_budget_ns: TimeNs,
    input_delay_ns: TimeNs,
}

impl LiveView {
    /// The terminal view when `terminal` (stdout is one) and it can be set up, else log lines.
    pub(super) fn new(scenario: &Scenario, terminal: bool) -> Self {
        let log = match terminal {
            true => match twip_common::logs::open_log(&scenario.out_dir) {
                Ok(file) => Some(file),
                Err(e) => {
                    tracing::warn!("cannot open the run's log file ({e}); logging instead of the terminal view");
                    None
                }
            },
            false => None,
        };
        let tui = if let Some(log) = log {
            twip_common::logs::divert(log);
            match ratatui::try_init() {
                Ok(terminal) => Some(Tui {
                    terminal,
                    state: TuiState {
                        params: ParamsPage::new(
                            twip_config::live::values(scenario)
                                .into_iter()
                                .map(|(k, v)| (k.to_string(), v)),
                            scenario.monitor.control != ControlPolicyName::Off,
                        ),
                        ..TuiState::default()
                    },
                    next_clear_ns: 0,
                }),
                Err(e) => {
                    ratatui::restore();
                    twip_common::logs::restore();
                    tracing::warn!("cannot set up the terminal view ({e}); logging instead");
                    None
                }
            }
        } else {
            None
        };
        Self {
            tui,
            next_ns: 0,
            next_keys_ns: 0,
            target: scenario.design.target.state(),
            rig_name: scenario.realtime.rig_name.clone(),
            duration_s: twip_shared_types::ns_to_seconds(scenario.duration_ns),
            lateness_budget_ns: scenario.realtime.lateness_budget_ns,
            input_delay_ns: scenario.plant.input_delay_ns,
        }
    }

    /// Reads keys (every [`KEY_PERIOD_NS`]) and redraws (terminal: every [`TUI_PERIOD_NS`] and
    /// after a key) or logs a line (otherwise) when it is time.
    pub(super) fn tick(&mut self, rec: &Recording, phase: Phase, now: TimeNs) {
        let Some(tui) = self.tui.as_mut() else {
            if now >= self.next_ns {
                self.next_ns = now + LOG_PERIOD_NS;
                tracing::info!("{}", log_line(rec, phase));
            }
            return;
        };
        let keyed = now >= self.next_keys_ns && {
            self.next_keys_ns = now + KEY_PERIOD_NS;
            read_keys(&mut tui.state, rec)
        };
        if !keyed && now < self.next_ns {
            return;
        }
        self.next_ns = now + TUI_PERIOD_NS;
        if tui.state.quit {
            self.tui = None; // restores the terminal
            tracing::info!("left the terminal view; the rig runs on (Ctrl-C stops it)");
            return;
        }
        if now >= tui.next_clear_ns {
            tui.next_clear_ns = now + TUI_FULL_REDRAW_NS;
            let _ = tui.terminal.clear();
        }
        let target = &self.target;
        let x_target = |t: f64| target.eval(t)[sx::X];
        let inputs = TuiInputs {
            rec,
            rig_name: &self.rig_name,
            duration_s: self.duration_s,
            phase,
            lateness_budget_ns: self.lateness_budget_ns,
            input_delay_ns: self.input_delay_ns,
            x_target: &x_target,
        };
        let Tui { terminal, state, .. } = tui;
        if let Err(e) = terminal.draw(|f| tui::draw(f, state, &inputs)) {
            self.tui = None;
            tracing::warn!("the terminal view failed ({e}); logging instead");
        }
    }

    /// Whether `E` was pressed since the last call (an emergency stop to send).
    pub(super) fn take_estop(&mut self) -> bool {
        self.tui.as_mut().is_some_and(|t| std::mem::take(&mut t.state.estop))
    }

    /// The parameters page of the terminal view, while it is shown.
    pub(super) fn params(&mut self) -> Option<&mut ParamsPage> {
        self.tui.as_mut().map(|t| &mut t.state.params)
    }

    /// Feeds an applied change to the parameters page.
    pub(super) fn on_change(&mut self, change: &ParamChange) {
        if let Some(p) = self.params() {
            p.on_change(change);
        }
    }

    /// Leaves the terminal view and logs the final state once.
    pub(super) fn finish(&mut self, rec: &Recording) {
        self.tui = None;
        tracing::info!("{}", log_line(rec, Phase::Finished));
    }
}

/// Applies the keys pressed since the last call; Ctrl-C interrupts the process group. Whether
/// a key was pressed.
fn read_keys(state: &mut TuiState, rec: &Recording) -> bool {
    let mut any = false;
    while let Ok(true) = event::poll(Duration::ZERO) {
        let Ok(Event::Key(key)) = event::read() else {
            continue;
        };
        if key.kind != KeyEventKind::Press {
            continue;
        }
        any = true;
        match key.code {
            KeyCode::Char('c') if key.modifiers.contains(KeyModifiers::CONTROL) => interrupt_process_group(),
            KeyCode::Char(c) => state.on_key(c, tui::newest_s(rec)),
            KeyCode::Tab => state.on_key('\t', None),
            KeyCode::Up => state.on(Key::Up, None),
            KeyCode::Down => state.on(Key::Down, None),
            KeyCode::Enter => state.on(Key::Enter, None),
            _ => {}
        }
    }
    any
}

/// Sends SIGINT to this process's group: what the terminal does on Ctrl-C outside raw mode (the
/// launcher and every service of the rig, or this monitor alone when run by hand).
#[allow(unsafe_code)]
fn interrupt_process_group() {
    // SAFETY: kill(2) with pid 0 (the caller's process group) and a valid signal number; it
    // touches no memory of this process.
    unsafe {
        libc::kill(0, libc::SIGINT);
    }
}
