//! The UI state and the one place it changes: [`App::update`].
//!
//! Must not: touch a device or the run directory: what it may do to the
//! run leaves as a [`Command`].

use super::model::{BoardHealth, ChamberView, FailureView, ResultsView, SetupView, SoakCriterion};
use crossterm::event::{KeyCode, KeyEvent, KeyEventKind, KeyModifiers};
use procedures::exec::ExecEvent;
use std::collections::VecDeque;

/// Log lines kept for the log pane.
pub const LOG_CAPACITY: usize = 500;

/// Everything that can change the UI state.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// A render tick (real time): redraw if anything changed.
    Tick,
    /// The terminal was resized: redraw.
    Resize,
    Key(KeyEvent),
    /// The engine has the go-ahead (the operator confirmed, or `--yes`):
    /// the table may move from now on, so the set-up screen gives way to the
    /// run screen whatever the input path.
    Started,
    /// Progress from the step executor.
    Exec(ExecEvent),
    /// Live board state.
    Health(BoardHealth),
    /// The engine asks the operator to do something by hand (e.g. remount the
    /// board on a one-axis table); Enter answers with [`Command::Confirm`].
    OperatorPrompt(String),
    /// The table has latched faults (in words): `y` clears them
    /// ([`Command::ClearFaults`]), `n` keeps them ([`Command::KeepFaults`]).
    FaultPrompt(String),
    /// The engine is busy after the steps (solving, writing reports): a
    /// one-line status shown on the run screen.
    Status(String),
    /// The run finished: show the results.
    Results(ResultsView),
    /// The run stopped early (operator abort or an error).
    Failed(FailureView),
    /// Leave the UI (e.g. the terminal input closed).
    Quit,
}

/// What the UI asks the engine to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    /// The operator confirmed the set-up (start motion), or answered an
    /// [`Action::OperatorPrompt`].
    Confirm,
    /// Operator abort: the engine must send the turntable's abort byte at
    /// once, then make the table safe.
    Abort,
    /// The operator left the UI.
    Quit,
    /// The operator says the latched faults' cause is removed: clear them.
    ClearFaults,
    /// The operator keeps the latched faults: the resume stops.
    KeepFaults,
}

/// Which screen is showing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Screen {
    Setup,
    Run,
    Results,
    Failed,
}

/// A step as the run screen lists it.
#[derive(Debug, Clone, PartialEq)]
pub struct StepView {
    pub name: String,
    /// Nominal duration, s.
    pub nominal_s: f64,
    pub state: StepState,
    /// Latest attempt number (1 for the first try).
    pub attempt: u32,
    /// Engine time spent in the step's latest attempt, s.
    pub elapsed_s: f64,
    /// Engine time spent in earlier, repeated attempts, s.
    pub repeated_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepState {
    Pending,
    Running,
    /// Failed a quality check; it runs again.
    Repeating,
    Done,
}

/// Live turntable state, deg and deg/s, indexed by axis number - 1.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TableView {
    pub pos_deg: [f64; 3],
    pub rate_dps: [f64; 3],
    pub moving: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogLevel {
    Info,
    Warn,
    Error,
}

#[derive(Debug, Clone, PartialEq)]
pub struct LogLine {
    pub level: LogLevel,
    pub text: String,
}

/// A question shown over the run screen.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Prompt {
    /// `q` while the run is going: abort first?
    AbortBeforeQuit,
    /// `q` after the abort was sent but before the engine reported back.
    QuitWhileStopping,
}

/// The whole UI state.
#[derive(Debug, Clone)]
pub struct App {
    pub setup: SetupView,
    pub screen: Screen,
    pub steps: Vec<StepView>,
    /// The step running now (or last run).
    pub current: Option<usize>,
    /// Fraction 0..1 of the current step done.
    pub step_fraction: f64,
    pub table: Option<TableView>,
    /// A thermal run's chamber, as the last soak report said.
    pub chamber: Option<ChamberView>,
    /// A thermal run's soak criterion (the chamber panel judges against it).
    pub soak: Option<SoakCriterion>,
    /// Latest health per board, indexed by board.
    pub health: Vec<Option<BoardHealth>>,
    /// The board the run and results screens show (Tab cycles).
    pub selected_board: usize,
    /// First chip row shown in the results table (↑/↓ scroll).
    pub results_scroll: usize,
    pub log: VecDeque<LogLine>,
    pub prompt: Option<Prompt>,
    pub operator_prompt: Option<String>,
    /// Latched table faults waiting for the operator's clear, in words.
    pub fault_prompt: Option<String>,
    pub status: Option<String>,
    pub results: Option<ResultsView>,
    pub failure: Option<FailureView>,
    /// An operator abort was sent to the engine.
    pub abort_sent: bool,
    pub should_quit: bool,
    /// Something changed since the last draw.
    pub dirty: bool,
}

impl App {
    pub fn new(setup: SetupView) -> Self {
        let boards = setup.boards.len();
        App {
            setup,
            screen: Screen::Setup,
            steps: Vec::new(),
            current: None,
            step_fraction: 0.0,
            table: None,
            chamber: None,
            soak: None,
            health: vec![None; boards],
            selected_board: 0,
            results_scroll: 0,
            log: VecDeque::new(),
            prompt: None,
            operator_prompt: None,
            fault_prompt: None,
            status: None,
            results: None,
            failure: None,
            abort_sent: false,
            should_quit: false,
            dirty: true,
        }
    }

    /// The table's axes the run screen lists (all three if the set-up does
    /// not say).
    pub fn table_axes(&self) -> usize {
        match self.setup.table_axes {
            n @ 1..=3 => n,
            _ => 3,
        }
    }

    /// Boards the board selector cycles through.
    pub fn board_count(&self) -> usize {
        let from_results = self.results.as_ref().map_or(0, |r| r.boards.len());
        self.setup
            .boards
            .len()
            .max(self.health.len())
            .max(from_results)
    }

    /// Apply one action; returns what the engine must be told, if anything.
    pub fn update(&mut self, action: Action) -> Option<Command> {
        if !matches!(action, Action::Tick) {
            self.dirty = true;
        }
        match action {
            Action::Tick | Action::Resize => None,
            Action::Key(key) => self.on_key(key),
            Action::Started => {
                self.leave_setup("the run started: the table may move");
                None
            }
            Action::Exec(ev) => {
                // The table moving (or the plan starting) proves the go-ahead
                // even if its announcement was lost: never keep a screen
                // saying that nothing moves.
                let moves = matches!(
                    ev,
                    ExecEvent::PlanStarted { .. }
                        | ExecEvent::StepStarted { .. }
                        | ExecEvent::Table { moving: true, .. }
                );
                if moves {
                    self.leave_setup("the table is moving: the run started");
                }
                self.on_exec(ev);
                None
            }
            Action::Health(h) => {
                let i = h.board;
                if self.health.len() <= i {
                    self.health.resize(i + 1, None);
                }
                self.health[i] = Some(h);
                None
            }
            Action::OperatorPrompt(text) => {
                self.push_log(LogLevel::Info, format!("operator action: {text}"));
                self.operator_prompt = Some(text);
                None
            }
            Action::FaultPrompt(text) => {
                self.push_log(LogLevel::Warn, format!("latched table faults: {text}"));
                self.fault_prompt = Some(text);
                None
            }
            Action::Status(text) => {
                self.push_log(LogLevel::Info, text.clone());
                self.status = Some(text);
                None
            }
            Action::Results(r) => {
                self.results = Some(r);
                self.screen = Screen::Results;
                self.prompt = None;
                self.operator_prompt = None;
                self.selected_board = 0;
                self.results_scroll = 0;
                None
            }
            Action::Failed(f) => {
                for c in &f.causes {
                    self.push_log(LogLevel::Error, c.clone());
                }
                self.failure = Some(f);
                self.screen = Screen::Failed;
                self.prompt = None;
                self.operator_prompt = None;
                None
            }
            // The input closed: nobody can watch or steer a moving table,
            // so abort it on the way out.
            Action::Quit if self.screen == Screen::Run && !self.abort_sent => {
                self.should_quit = true;
                self.abort()
            }
            Action::Quit => self.quit(),
        }
    }

    /// From the set-up screen to the run screen (nothing if already past it).
    fn leave_setup(&mut self, why: &str) {
        if self.screen == Screen::Setup {
            self.screen = Screen::Run;
            self.push_log(LogLevel::Info, why.to_string());
        }
    }

    fn quit(&mut self) -> Option<Command> {
        self.should_quit = true;
        Some(Command::Quit)
    }

    fn abort(&mut self) -> Option<Command> {
        if !self.abort_sent {
            self.push_log(
                LogLevel::Warn,
                "operator abort: stopping the table".to_string(),
            );
        }
        self.abort_sent = true;
        self.operator_prompt = None;
        self.fault_prompt = None;
        Some(Command::Abort)
    }

    fn on_key(&mut self, key: KeyEvent) -> Option<Command> {
        // Terminals that report releases (Windows, kitty protocol) would
        // otherwise act twice per press.
        if key.kind == KeyEventKind::Release {
            return None;
        }
        let ctrl_c = key.modifiers.contains(KeyModifiers::CONTROL)
            && matches!(key.code, KeyCode::Char('c') | KeyCode::Char('C'));
        match self.screen {
            Screen::Setup => match key.code {
                _ if ctrl_c => self.quit(),
                KeyCode::Enter | KeyCode::Char('y') | KeyCode::Char('Y') => {
                    self.screen = Screen::Run;
                    self.push_log(
                        LogLevel::Info,
                        format!("set-up confirmed by {}", self.setup.operator),
                    );
                    Some(Command::Confirm)
                }
                KeyCode::Char('q') | KeyCode::Char('Q') | KeyCode::Esc => self.quit(),
                _ => None,
            },
            Screen::Run => {
                // Abort wins over everything, prompts included: raw mode
                // swallows SIGINT, so Ctrl-C is an abort too.
                if ctrl_c || matches!(key.code, KeyCode::Char('a') | KeyCode::Char('A')) {
                    self.prompt = None;
                    return self.abort();
                }
                if let Some(text) = self.fault_prompt.clone() {
                    return match key.code {
                        KeyCode::Char('y') | KeyCode::Char('Y') => {
                            self.fault_prompt = None;
                            self.push_log(
                                LogLevel::Warn,
                                format!(
                                    "latched faults cleared by {}: {text}",
                                    self.setup.operator
                                ),
                            );
                            Some(Command::ClearFaults)
                        }
                        KeyCode::Char('n') | KeyCode::Char('N') | KeyCode::Esc => {
                            self.fault_prompt = None;
                            self.push_log(
                                LogLevel::Warn,
                                "latched faults kept: the resume stops".into(),
                            );
                            Some(Command::KeepFaults)
                        }
                        _ => None,
                    };
                }
                if let Some(prompt) = self.prompt {
                    return match key.code {
                        KeyCode::Char('y') | KeyCode::Char('Y') => {
                            self.prompt = None;
                            match prompt {
                                Prompt::AbortBeforeQuit => self.abort(),
                                Prompt::QuitWhileStopping => self.quit(),
                            }
                        }
                        KeyCode::Char('n') | KeyCode::Char('N') | KeyCode::Esc => {
                            self.prompt = None;
                            None
                        }
                        _ => None,
                    };
                }
                match key.code {
                    KeyCode::Char('q') | KeyCode::Char('Q') => {
                        self.prompt = Some(if self.abort_sent {
                            Prompt::QuitWhileStopping
                        } else {
                            Prompt::AbortBeforeQuit
                        });
                        None
                    }
                    KeyCode::Tab => {
                        self.next_board(1);
                        None
                    }
                    KeyCode::BackTab => {
                        self.next_board(-1);
                        None
                    }
                    KeyCode::Enter if self.operator_prompt.is_some() => {
                        let text = self.operator_prompt.take().unwrap_or_default();
                        self.push_log(LogLevel::Info, format!("operator done: {text}"));
                        Some(Command::Confirm)
                    }
                    _ => None,
                }
            }
            Screen::Results | Screen::Failed => match key.code {
                _ if ctrl_c => self.quit(),
                KeyCode::Char('q') | KeyCode::Char('Q') | KeyCode::Esc => self.quit(),
                KeyCode::Tab => {
                    self.next_board(1);
                    None
                }
                KeyCode::BackTab => {
                    self.next_board(-1);
                    None
                }
                KeyCode::Down | KeyCode::Char('j') => {
                    let chips = self.selected_result_chips();
                    if self.results_scroll + 1 < chips {
                        self.results_scroll += 1;
                    }
                    None
                }
                KeyCode::Up | KeyCode::Char('k') => {
                    self.results_scroll = self.results_scroll.saturating_sub(1);
                    None
                }
                _ => None,
            },
        }
    }

    fn selected_result_chips(&self) -> usize {
        self.results
            .as_ref()
            .and_then(|r| r.boards.get(self.selected_board))
            .map_or(0, |b| b.chips.len())
    }

    fn next_board(&mut self, step: isize) {
        let n = self.board_count();
        if n == 0 {
            return;
        }
        let i = (self.selected_board as isize + step).rem_euclid(n as isize);
        self.selected_board = i as usize;
        self.results_scroll = 0;
    }

    fn on_exec(&mut self, ev: ExecEvent) {
        match ev {
            ExecEvent::PlanStarted { steps, start } => {
                // A later part of the run (the verification drive) lists the
                // whole plan again: what was done stays done, with its times.
                let before = std::mem::take(&mut self.steps);
                self.steps = steps
                    .into_iter()
                    .enumerate()
                    .map(|(i, (name, nominal_s))| {
                        let done = i < start;
                        match before.get(i) {
                            Some(v) if v.name == name && done => StepView {
                                state: StepState::Done,
                                ..v.clone()
                            },
                            _ => StepView {
                                name,
                                nominal_s,
                                state: if done {
                                    StepState::Done
                                } else {
                                    StepState::Pending
                                },
                                attempt: 0,
                                elapsed_s: 0.0,
                                repeated_s: 0.0,
                            },
                        }
                    })
                    .collect();
                self.current = None;
                self.step_fraction = 0.0;
            }
            ExecEvent::StepStarted {
                index,
                name,
                attempt,
            } => {
                let step = self.step_mut(index, &name);
                step.state = StepState::Running;
                step.attempt = attempt;
                step.elapsed_s = 0.0;
                self.current = Some(index);
                self.step_fraction = 0.0;
                self.status = None;
            }
            ExecEvent::StepProgress {
                index,
                fraction,
                elapsed_s,
            } => {
                if let Some(step) = self.steps.get_mut(index) {
                    step.elapsed_s = elapsed_s.max(0.0);
                }
                if self.current == Some(index) {
                    self.step_fraction = if fraction.is_finite() {
                        fraction.clamp(0.0, 1.0)
                    } else {
                        0.0
                    };
                }
            }
            ExecEvent::StepFinished { index, record } => {
                let step = self.step_mut(index, &record.name);
                step.state = StepState::Done;
                step.attempt = record.attempt;
                if self.current == Some(index) {
                    self.step_fraction = 1.0;
                }
            }
            ExecEvent::StepRepeated { index, reason } => {
                let name = match self.steps.get_mut(index) {
                    Some(step) => {
                        step.state = StepState::Repeating;
                        step.repeated_s += step.elapsed_s;
                        step.elapsed_s = 0.0;
                        step.name.clone()
                    }
                    None => format!("#{}", index + 1),
                };
                self.push_log(
                    LogLevel::Warn,
                    format!("step {} '{name}' repeated: {reason}", index + 1),
                );
            }
            ExecEvent::Table {
                pos_deg,
                rate_dps,
                moving,
            } => {
                self.table = Some(TableView {
                    pos_deg,
                    rate_dps,
                    moving,
                });
            }
            ExecEvent::Warning(text) => self.push_log(LogLevel::Warn, text),
            ExecEvent::Log(text) => self.push_log(LogLevel::Info, text),
            // The soak's progress shows as its step's progress, the
            // temperatures in the chamber panel.
            ExecEvent::Chamber {
                index,
                air_c,
                setpoint_c,
                chips_c,
                spread_c,
                stable_s,
            } => {
                self.chamber = Some(ChamberView {
                    step: index,
                    air_c,
                    setpoint_c,
                    chips_c,
                    spread_c,
                    stable_s,
                });
            }
        }
    }

    /// The step at `index`, created if the plan did not list it (a resumed
    /// run may start at a later step than the UI saw announced).
    fn step_mut(&mut self, index: usize, name: &str) -> &mut StepView {
        while self.steps.len() <= index {
            self.steps.push(StepView {
                name: String::new(),
                nominal_s: 0.0,
                state: StepState::Pending,
                attempt: 0,
                elapsed_s: 0.0,
                repeated_s: 0.0,
            });
        }
        let step = &mut self.steps[index];
        if step.name.is_empty() {
            step.name = name.to_string();
        }
        step
    }

    fn push_log(&mut self, level: LogLevel, text: String) {
        // Multi-line messages would break the one-line-per-entry pane.
        for line in text.lines() {
            if self.log.len() == LOG_CAPACITY {
                self.log.pop_front();
            }
            self.log.push_back(LogLine {
                level,
                text: line.to_string(),
            });
        }
    }

    // ------------------------------------------------------------ progress

    /// Total nominal duration of the plan, s.
    pub fn total_nominal_s(&self) -> f64 {
        self.steps.iter().map(|s| s.nominal_s).sum()
    }

    /// Engine time spent in the run so far (all attempts of all steps), s.
    pub fn run_elapsed_s(&self) -> f64 {
        self.steps
            .iter()
            .map(|s| {
                s.repeated_s
                    + if s.state == StepState::Pending {
                        0.0
                    } else {
                        s.elapsed_s
                    }
            })
            .sum()
    }

    /// Fraction 0..1 of the run done, by nominal durations (a repeated step
    /// counts as not done until it finishes).
    pub fn run_fraction(&self) -> f64 {
        let total = self.total_nominal_s();
        if self.steps.is_empty() {
            return 0.0;
        }
        if total <= 0.0 {
            let done = self
                .steps
                .iter()
                .filter(|s| s.state == StepState::Done)
                .count();
            return done as f64 / self.steps.len() as f64;
        }
        let mut done = 0.0;
        for (i, s) in self.steps.iter().enumerate() {
            match s.state {
                StepState::Done => done += s.nominal_s,
                StepState::Running if self.current == Some(i) => {
                    done += s.nominal_s * self.step_fraction
                }
                _ => {}
            }
        }
        (done / total).clamp(0.0, 1.0)
    }

    /// Remaining time of the current step, s.
    ///
    /// Early in a step only the nominal duration is known; as it runs the
    /// rate of actual progress (elapsed / fraction) takes over, weighted by
    /// the fraction done, so the estimate neither jumps at the start nor
    /// ignores a step that runs slow.
    pub fn step_remaining_s(&self) -> Option<f64> {
        let i = self.current?;
        let s = self.steps.get(i)?;
        if s.state == StepState::Done {
            return Some(0.0);
        }
        let f = self.step_fraction.clamp(0.0, 1.0);
        let total_est = (1.0 - f) * s.nominal_s + s.elapsed_s;
        Some(((1.0 - f) * total_est).max(0.0))
    }

    /// Ratio of actual to nominal time over the finished steps (1 before
    /// any finished), used to scale the nominal durations still to come.
    pub fn pace(&self) -> f64 {
        let (actual, nominal) = self
            .steps
            .iter()
            .filter(|s| s.state == StepState::Done && s.nominal_s > 0.0)
            .fold((0.0, 0.0), |(a, n), s| (a + s.elapsed_s, n + s.nominal_s));
        if nominal > 0.0 && actual > 0.0 {
            actual / nominal
        } else {
            1.0
        }
    }

    /// Remaining time of the whole run, s.
    pub fn run_remaining_s(&self) -> f64 {
        if self.steps.is_empty() {
            // Before the executor announces the steps: the set-up's estimate.
            return self.setup.total_duration_s.max(0.0);
        }
        let pace = self.pace();
        let pending: f64 = self
            .steps
            .iter()
            .enumerate()
            .filter(|(i, s)| Some(*i) != self.current && !matches!(s.state, StepState::Done))
            .map(|(_, s)| s.nominal_s)
            .sum();
        self.step_remaining_s().unwrap_or(0.0) + pace * pending
    }

    /// All steps finished.
    pub fn steps_done(&self) -> bool {
        !self.steps.is_empty() && self.steps.iter().all(|s| s.state == StepState::Done)
    }
}
