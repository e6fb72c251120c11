//! Rendering: pure functions of `&App` onto a frame. Every screen works at
//! 80x24 and uses extra room when there is some. Every state is shown with a
//! letter or word as well as a colour, so the screens read on a monochrome
//! terminal (and in the text snapshots).
//!
//! Must not: change state: rendering reads `&App` only.

use crate::outputs::tui::app::{App, LogLevel, Prompt, Screen, StepState};
use crate::outputs::tui::model::{
    BoardHealth, BoardResultView, ChamberView, ChipHealth, ChipResultView, SoakCriterion,
};
use ratatui::Frame;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span, Text};
use ratatui::widgets::{Block, Clear, Paragraph, Wrap};

const OK: Style = Style::new().fg(Color::Green);
const WARN: Style = Style::new().fg(Color::Yellow);
const BAD: Style = Style::new().fg(Color::Red);
const DIM: Style = Style::new().fg(Color::DarkGray);
const KEY: Style = Style::new().fg(Color::Cyan).add_modifier(Modifier::BOLD);
const TITLE: Style = Style::new().add_modifier(Modifier::BOLD);

/// Draw the current screen.
pub fn render(app: &App, frame: &mut Frame) {
    let area = frame.area();
    let [header, body, footer] = Layout::vertical([
        Constraint::Length(1),
        Constraint::Min(0),
        Constraint::Length(1),
    ])
    .areas(area);
    match app.screen {
        Screen::Setup => render_setup(app, frame, header, body, footer),
        Screen::Run => render_run(app, frame, header, body, footer),
        Screen::Results => render_results(app, frame, header, body, footer),
        Screen::Failed => render_failed(app, frame, header, body, footer),
    }
}

mod failed;
mod results;
mod run;
mod setup;

use failed::render_failed;
use results::render_results;
pub use run::chip_letter;
use run::render_run;
use setup::render_setup;

// ---------------------------------------------------------------- helpers

/// `m:ss` or `h:mm:ss` of a duration in seconds.
pub fn fmt_duration(s: f64) -> String {
    if !s.is_finite() || s < 0.0 {
        return "--:--".to_string();
    }
    let total = s.round() as u64;
    let (h, m, sec) = (total / 3600, (total / 60) % 60, total % 60);
    if h > 0 {
        format!("{h}:{m:02}:{sec:02}")
    } else {
        format!("{m}:{sec:02}")
    }
}

/// A text progress bar (`█` done, `░` to go) that reads without colour.
fn bar(width: usize, fraction: f64) -> String {
    let f = if fraction.is_finite() {
        fraction.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let full = ((width as f64) * f).round() as usize;
    let mut s = "█".repeat(full.min(width));
    s.push_str(&"░".repeat(width - full.min(width)));
    s
}

/// Cut `s` to `width` characters, marking the cut with `…`.
fn fit(s: &str, width: usize) -> String {
    let n = s.chars().count();
    if n <= width {
        s.to_string()
    } else if width == 0 {
        String::new()
    } else {
        let mut out: String = s.chars().take(width - 1).collect();
        out.push('…');
        out
    }
}

/// Cut `s` to its last `width` characters, marking the cut with `…`.
fn fit_left(s: &str, width: usize) -> String {
    let n = s.chars().count();
    if n <= width {
        s.to_string()
    } else if width == 0 {
        String::new()
    } else {
        let mut out = String::from("…");
        out.extend(s.chars().skip(n - (width - 1)));
        out
    }
}

fn header_line<'a>(left: Vec<Span<'a>>, right: String, width: u16) -> Line<'a> {
    let used: usize = left.iter().map(|s| s.width()).sum();
    let right = fit(&right, (width as usize).saturating_sub(used + 1));
    let pad = (width as usize).saturating_sub(used + right.chars().count());
    let mut spans = left;
    spans.push(Span::raw(" ".repeat(pad)));
    spans.push(Span::styled(right, DIM));
    Line::from(spans)
}

fn who(app: &App) -> String {
    format!(
        "station {} · operator {} ",
        app.setup.station_id, app.setup.operator
    )
}

/// Footer of key hints: pairs of (key, what it does).
fn keys_line(keys: &[(&str, &str)]) -> Line<'static> {
    let mut spans = vec![Span::raw(" ")];
    for (i, (k, what)) in keys.iter().enumerate() {
        if i > 0 {
            spans.push(Span::styled(" · ", DIM));
        }
        spans.push(Span::styled(k.to_string(), KEY));
        spans.push(Span::raw(format!(": {what}")));
    }
    Line::from(spans)
}

fn block(title: &str) -> Block<'static> {
    Block::bordered().title(Span::styled(format!(" {title} "), TITLE))
}

fn log_lines(app: &App, rows: usize, width: usize) -> Vec<Line<'static>> {
    let skip = app.log.len().saturating_sub(rows);
    app.log
        .iter()
        .skip(skip)
        .map(|l| {
            let (tag, style) = match l.level {
                LogLevel::Info => ("     ", Style::new()),
                LogLevel::Warn => ("WARN ", WARN),
                LogLevel::Error => ("ERR  ", BAD),
            };
            Line::from(vec![
                Span::styled(tag, style.add_modifier(Modifier::BOLD)),
                Span::styled(fit(&l.text, width.saturating_sub(5)), style),
            ])
        })
        .collect()
}

fn render_log(app: &App, frame: &mut Frame, area: Rect) {
    let b = block("log");
    let inner = b.inner(area);
    frame.render_widget(b, area);
    let lines = log_lines(app, inner.height as usize, inner.width as usize);
    frame.render_widget(Paragraph::new(lines), inner);
}

/// A box in the middle of `area`, cleared, for prompts.
fn popup(frame: &mut Frame, area: Rect, title: &str, lines: Vec<Line<'static>>, style: Style) {
    let width = (lines.iter().map(|l| l.width()).max().unwrap_or(0) as u16 + 4)
        .max(title.len() as u16 + 6)
        .min(area.width);
    let height = (lines.len() as u16 + 2).min(area.height);
    let r = Rect {
        x: area.x + (area.width - width) / 2,
        y: area.y + (area.height - height) / 2,
        width,
        height,
    };
    frame.render_widget(Clear, r);
    let b = block(title).border_style(style);
    frame.render_widget(
        Paragraph::new(lines)
            .block(b.padding(ratatui::widgets::Padding::horizontal(1)))
            .wrap(Wrap { trim: false }),
        r,
    );
}
