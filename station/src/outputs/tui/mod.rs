//! The station's terminal UI.
//!
//! The shape is ratatui's async-app pattern: [`run_tui`] is one
//! `tokio::select!` loop over terminal input, engine events and a render
//! tick; every change of state goes through [`App::update`], which returns the
//! [`Command`] (if any) the engine must act on; [`ui::render`] draws `&App`
//! and changes nothing. The loop is generic over the ratatui `Backend`, so
//! tests drive the real app on a `TestBackend` and snapshot the screens.
//!
//! Screens: set-up (confirm before anything moves), run (steps, progress,
//! ETA, table, per-chip health, link counters, log), results (per chip and
//! per board verdicts, files) and failed/aborted (cause chain, resume hint).
//!
//! The engine fills the view model in [`model`] and sends
//! [`Action::Exec`], [`Action::Health`], [`Action::Results`],
//! [`Action::Failed`]; it receives [`Command::Confirm`], [`Command::Abort`]
//! (send the turntable's abort byte at once) and [`Command::Quit`].
//!
//! Real terminals: [`TerminalGuard::enter`] sets up raw mode and the
//! alternate screen and restores them on drop; [`install_panic_hook`]
//! restores them before a panic message is printed; [`terminal_actions`]
//! maps crossterm's key events to actions.

pub mod app;
pub mod drive;
pub mod model;
pub mod ui;

pub use app::{Action, App, Command, Prompt, Screen, StepState};
pub use model::{
    BoardHealth, BoardResultView, ChipHealth, ChipResultView, FailureView, ResultsView, SetupView,
    SoakCriterion,
};

use crossterm::event::{Event, EventStream};
use crossterm::execute;
use crossterm::terminal::{
    EnterAlternateScreen, LeaveAlternateScreen, disable_raw_mode, enable_raw_mode,
};
use futures::{Stream, StreamExt};
use ratatui::Terminal;
use ratatui::backend::{Backend, CrosstermBackend};
use std::io::{self, Stdout};
use std::time::{Duration, Instant};
use tokio::sync::mpsc;

/// Shortest real time between two redraws (about 20 frames per second).
pub const FRAME_INTERVAL: Duration = Duration::from_millis(50);

/// What can go wrong running the UI.
#[derive(Debug, thiserror::Error)]
pub enum TuiError {
    #[error("cannot set up the terminal: {0}")]
    Setup(#[source] io::Error),
    #[error("cannot draw the terminal: {detail}")]
    Draw { detail: String },
}

/// Run the UI until the operator quits (or the input closes).
///
/// `input` carries terminal events (see [`terminal_actions`]); `engine`
/// carries the run engine's actions; both may end. Commands from
/// [`App::update`] go to `commands` in order, right away (the engine should
/// drain the channel promptly: an [`Command::Abort`] must reach the table at
/// once). When the input ends while the table may be moving, the run is
/// aborted first. A [`Command::Quit`] is always the last command sent.
///
/// Redraws are throttled to [`FRAME_INTERVAL`] of real time
/// (`std::time::Instant`, not tokio's clock: a simulated run may use tokio's
/// paused clock, which races ahead of real time). The last state is always
/// drawn before returning.
pub async fn run_tui<B, I, E>(
    terminal: &mut Terminal<B>,
    app: &mut App,
    input: I,
    engine: E,
    commands: mpsc::Sender<Command>,
) -> Result<(), TuiError>
where
    B: Backend,
    I: Stream<Item = Action>,
    E: Stream<Item = Action>,
{
    let mut input = std::pin::pin!(input);
    let mut engine = std::pin::pin!(engine);
    let mut ticks = spawn_render_ticker(FRAME_INTERVAL).map_err(TuiError::Setup)?;
    let mut ticks_open = true;
    let mut input_open = true;
    let mut engine_open = true;
    let mut quit_sent = false;

    draw(terminal, app)?;
    let mut last_draw = Instant::now();

    while !app.should_quit {
        let action = tokio::select! {
            a = input.next(), if input_open => match a {
                Some(a) => a,
                None => {
                    input_open = false;
                    // Nobody can see or steer the run any more.
                    Action::Quit
                }
            },
            a = engine.next(), if engine_open => match a {
                Some(a) => a,
                None => {
                    engine_open = false;
                    continue;
                }
            },
            t = ticks.recv(), if ticks_open => match t {
                Some(()) => Action::Tick,
                // The ticker thread died: redraws still follow actions.
                None => {
                    ticks_open = false;
                    Action::Tick
                }
            },
        };
        let is_tick = action == Action::Tick;
        if let Some(cmd) = app.update(action) {
            quit_sent |= cmd == Command::Quit;
            // The engine may have finished and dropped its receiver.
            let _ = commands.send(cmd).await;
        }
        if app.dirty && (is_tick || last_draw.elapsed() >= FRAME_INTERVAL) {
            draw(terminal, app)?;
            last_draw = Instant::now();
        }
    }
    if !quit_sent {
        let _ = commands.send(Command::Quit).await;
    }
    draw(terminal, app)
}

fn draw<B: Backend>(terminal: &mut Terminal<B>, app: &mut App) -> Result<(), TuiError> {
    terminal
        .draw(|f| ui::render(app, f))
        .map_err(|e| TuiError::Draw {
            detail: e.to_string(),
        })?;
    app.dirty = false;
    Ok(())
}

/// Real-time ticks from a plain thread: independent of tokio's clock, which
/// may be paused (a tokio interval there would fire in a busy loop whenever
/// the runtime is idle). The thread ends with the receiver.
fn spawn_render_ticker(period: Duration) -> io::Result<mpsc::Receiver<()>> {
    let (tx, rx) = mpsc::channel(1);
    std::thread::Builder::new()
        .name("tui-ticker".into())
        .spawn(move || {
            loop {
                std::thread::sleep(period);
                match tx.try_send(()) {
                    Ok(()) | Err(mpsc::error::TrySendError::Full(())) => {}
                    Err(mpsc::error::TrySendError::Closed(())) => break,
                }
            }
        })?;
    Ok(rx)
}

// ---------------------------------------------------------------- real terminal

/// The terminal type of a real run.
pub type CrosstermTerminal = Terminal<CrosstermBackend<Stdout>>;

/// Put the terminal back: raw mode off, leave the alternate screen, show the
/// cursor. Safe to call more than once.
pub fn restore_terminal() -> io::Result<()> {
    // Raw mode first: it has the larger side effects if left on.
    let raw = disable_raw_mode();
    let screen = execute!(io::stdout(), LeaveAlternateScreen, crossterm::cursor::Show);
    raw.and(screen)
}

/// Restore the terminal before the panic message prints, so it is readable
/// and the shell is usable. Call once, before [`TerminalGuard::enter`].
pub fn install_panic_hook() {
    let previous = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let _ = restore_terminal();
        previous(info);
    }));
}

/// The real terminal in raw mode on the alternate screen; restored on drop
/// (normal return, `?` and unwinding panics alike).
pub struct TerminalGuard {
    terminal: CrosstermTerminal,
}

impl TerminalGuard {
    /// Enter raw mode and the alternate screen, hide the cursor.
    pub fn enter() -> Result<Self, TuiError> {
        enable_raw_mode().map_err(TuiError::Setup)?;
        let setup = || -> io::Result<CrosstermTerminal> {
            execute!(io::stdout(), EnterAlternateScreen)?;
            let mut terminal = Terminal::new(CrosstermBackend::new(io::stdout()))?;
            terminal.hide_cursor()?;
            terminal.clear()?;
            Ok(terminal)
        };
        match setup() {
            Ok(terminal) => Ok(TerminalGuard { terminal }),
            Err(e) => {
                let _ = restore_terminal();
                Err(TuiError::Setup(e))
            }
        }
    }

    pub fn terminal(&mut self) -> &mut CrosstermTerminal {
        &mut self.terminal
    }
}

impl Drop for TerminalGuard {
    fn drop(&mut self) {
        let _ = restore_terminal();
    }
}

/// The whole UI on the real terminal: set it up (restored on return, error
/// or panic), feed it crossterm's key events and `engine`'s actions, and run
/// [`run_tui`] until the operator quits.
pub async fn run_on_terminal<E>(
    app: &mut App,
    engine: E,
    commands: mpsc::Sender<Command>,
) -> Result<(), TuiError>
where
    E: Stream<Item = Action>,
{
    install_panic_hook();
    let mut guard = TerminalGuard::enter()?;
    run_tui(guard.terminal(), app, terminal_actions(), engine, commands).await
}

/// Terminal input as actions: key presses and resizes. Ends when the
/// terminal input fails (e.g. the terminal went away).
pub fn terminal_actions() -> impl Stream<Item = Action> + Send + Unpin {
    EventStream::new()
        .take_while(|ev| std::future::ready(ev.is_ok()))
        .filter_map(|ev| std::future::ready(ev.ok().and_then(action_from_event)))
}

/// The action of one terminal event, if it has one (mouse, focus and paste
/// events are ignored).
pub fn action_from_event(event: Event) -> Option<Action> {
    match event {
        Event::Key(key) => Some(Action::Key(key)),
        Event::Resize(_, _) => Some(Action::Resize),
        _ => None,
    }
}
