//! Rendering: pure functions of `&App` onto a frame. Every screen works at
//! 80x24 and uses extra room when there is some. Every state is shown with a
//! letter or word as well as a colour, so the screens read on a monochrome
//! terminal (and in the text snapshots).
//!
//! Must not: change state: rendering reads `&App` only.

use super::app::{App, LogLevel, Prompt, Screen, StepState};
use super::model::{BoardHealth, BoardResultView, ChipHealth, ChipResultView};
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

// ---------------------------------------------------------------- set-up

fn render_setup(app: &App, frame: &mut Frame, header: Rect, body: Rect, footer: Rect) {
    let s = &app.setup;
    frame.render_widget(
        header_line(
            vec![
                Span::styled(" SET-UP ", TITLE.add_modifier(Modifier::REVERSED)),
                Span::raw(" check before the table moves"),
            ],
            who(app),
            header.width,
        ),
        header,
    );

    // Warnings raised by the engine before the confirm count as set-up warnings.
    let mut warnings: Vec<&str> = s.warnings.iter().map(String::as_str).collect();
    warnings.extend(
        app.log
            .iter()
            .filter(|l| l.level != LogLevel::Info)
            .map(|l| l.text.as_str()),
    );

    let boards_h = s.boards.len().max(1) as u16 + 2;
    let warn_h = if warnings.is_empty() {
        0
    } else {
        (warnings.len() as u16 + 2).min(6)
    };
    let [boards_area, rig_area, plan_area, warn_area, banner] = Layout::vertical([
        Constraint::Length(boards_h),
        Constraint::Length(6),
        Constraint::Min(3),
        Constraint::Length(warn_h),
        Constraint::Length(1),
    ])
    .areas(body);

    let w = boards_area.width.saturating_sub(2) as usize;
    let mut lines: Vec<Line> = s
        .boards
        .iter()
        .enumerate()
        .map(|(i, (port, serial, model, chips))| {
            let text = format!("{}  {serial:<10} {chips:>2} chips  {model}  on ", i + 1);
            // The end of a by-id port path is the part that tells boards apart.
            let port = fit_left(port, w.saturating_sub(text.chars().count()));
            Line::raw(fit(&format!("{text}{port}"), w))
        })
        .collect();
    if lines.is_empty() {
        lines.push(Line::styled("no boards", BAD));
    }
    frame.render_widget(
        Paragraph::new(lines).block(block(&format!("boards ({})", s.boards.len()))),
        boards_area,
    );

    let field = |name: &str, value: String| {
        Line::from(vec![
            Span::styled(format!("{name:<9}"), DIM),
            Span::raw(fit(&value, w.saturating_sub(9))),
        ])
    };
    frame.render_widget(
        Paragraph::new(vec![
            field("site", s.site.clone()),
            field("table", s.table.clone()),
            field(
                "duration",
                format!("{} (nominal)", fmt_duration(s.total_duration_s)),
            ),
            field("output", s.out_dir.clone()),
        ])
        .block(block("rig")),
        rig_area,
    );

    frame.render_widget(
        Paragraph::new(
            s.plan_summary
                .iter()
                .map(|l| Line::raw(l.clone()))
                .collect::<Vec<_>>(),
        )
        .wrap(Wrap { trim: false })
        .block(block("plan")),
        plan_area,
    );

    if !warnings.is_empty() {
        let lines: Vec<Line> = warnings
            .iter()
            .map(|t| {
                Line::from(vec![
                    Span::styled("! ", WARN.add_modifier(Modifier::BOLD)),
                    Span::styled(fit(t, w.saturating_sub(2)), WARN),
                ])
            })
            .collect();
        frame.render_widget(
            Paragraph::new(lines).block(block("warnings").border_style(WARN)),
            warn_area,
        );
    }

    frame.render_widget(
        Line::styled(
            " Nothing moves until you confirm. Keep clear of the table.",
            WARN,
        ),
        banner,
    );
    frame.render_widget(
        keys_line(&[("Enter/y", "confirm and start motion"), ("q", "quit")]),
        footer,
    );
}

// ---------------------------------------------------------------- run

fn render_run(app: &App, frame: &mut Frame, header: Rect, body: Rect, footer: Rect) {
    let n = app.steps.len();
    let mut left = vec![Span::styled(
        " RUN ",
        TITLE.add_modifier(Modifier::REVERSED),
    )];
    if app.abort_sent {
        left = vec![
            Span::styled(
                " ABORTING ",
                BAD.add_modifier(Modifier::REVERSED | Modifier::BOLD),
            ),
            Span::styled(" stopping the table…", BAD),
        ];
    } else if let Some(status) = &app.status {
        left.push(Span::raw(format!(" {status}")));
    } else if let Some(i) = app.current {
        left.push(Span::raw(format!(" step {}/{n}", i + 1)));
    } else {
        left.push(Span::raw(" waiting for the engine…"));
    }
    let right = format!(
        "elapsed {} · left {} ",
        fmt_duration(app.run_elapsed_s()),
        fmt_duration(app.run_remaining_s())
    );
    frame.render_widget(header_line(left, right, header.width), header);

    let log_h = (body.height / 4).max(5);
    let [top, log_area] =
        Layout::vertical([Constraint::Min(0), Constraint::Length(log_h)]).areas(body);
    let left_w = ((top.width as u32 * 2 / 5) as u16).clamp(40.min(top.width), 56);
    let [left_area, right_area] =
        Layout::horizontal([Constraint::Length(left_w), Constraint::Min(0)]).areas(top);
    let [steps_area, progress_area] =
        Layout::vertical([Constraint::Min(3), Constraint::Length(4)]).areas(left_area);
    let [table_area, boards_area] =
        Layout::vertical([Constraint::Length(5), Constraint::Min(0)]).areas(right_area);

    render_steps(app, frame, steps_area);
    render_progress(app, frame, progress_area);
    render_table(app, frame, table_area);
    render_boards(app, frame, boards_area);
    render_log(app, frame, log_area);

    let keys: &[(&str, &str)] = if app.fault_prompt.is_some() {
        &[
            ("y", "clear faults"),
            ("n/Esc", "keep, stop"),
            ("a", "abort"),
        ]
    } else if app.prompt.is_some() {
        &[("y", "yes"), ("n/Esc", "no"), ("a", "abort")]
    } else if app.operator_prompt.is_some() {
        &[
            ("Enter", "done"),
            ("a", "abort (stops the table)"),
            ("Tab", "next board"),
        ]
    } else {
        &[
            ("a", "abort (stops the table)"),
            ("Tab", "next board"),
            ("q", "quit"),
        ]
    };
    frame.render_widget(keys_line(keys), footer);

    if let Some(text) = &app.operator_prompt {
        popup(
            frame,
            top,
            "operator action",
            vec![
                Line::raw(text.clone()),
                Line::raw(""),
                Line::from(vec![
                    Span::styled("Enter", KEY),
                    Span::raw(": done · "),
                    Span::styled("a", KEY),
                    Span::raw(": abort"),
                ]),
            ],
            WARN,
        );
    }
    if let Some(text) = &app.fault_prompt {
        let mut lines = vec![Line::raw("The table has latched faults:")];
        lines.extend(text.split("; ").map(|t| Line::raw(format!("  {t}"))));
        lines.extend([
            Line::raw(""),
            Line::raw("Clear them only once the cause is found and removed."),
            Line::raw("The run record notes who cleared what and when."),
            Line::raw(""),
            Line::from(vec![
                Span::styled("y", KEY),
                Span::raw(": clear the faults and resume · "),
                Span::styled("n/Esc", KEY),
                Span::raw(": keep them, stop"),
            ]),
        ]);
        popup(frame, top, "latched table faults", lines, BAD);
    }
    match app.prompt {
        Some(Prompt::AbortBeforeQuit) => popup(
            frame,
            top,
            "quit?",
            vec![
                Line::raw("The run is in progress and the table may be moving."),
                Line::raw("Abort the run first?"),
                Line::raw(""),
                Line::from(vec![
                    Span::styled("y", KEY),
                    Span::raw(": abort (stops the table) · "),
                    Span::styled("n/Esc", KEY),
                    Span::raw(": keep running"),
                ]),
            ],
            BAD,
        ),
        Some(Prompt::QuitWhileStopping) => popup(
            frame,
            top,
            "quit?",
            vec![
                Line::raw("The engine has not yet confirmed the table stopped."),
                Line::raw(""),
                Line::from(vec![
                    Span::styled("y", KEY),
                    Span::raw(": quit anyway · "),
                    Span::styled("n/Esc", KEY),
                    Span::raw(": wait"),
                ]),
            ],
            BAD,
        ),
        None => {}
    }
}

fn render_steps(app: &App, frame: &mut Frame, area: Rect) {
    let done = app
        .steps
        .iter()
        .filter(|s| s.state == StepState::Done)
        .count();
    let b = block(&format!("steps {done}/{}", app.steps.len()));
    let inner = b.inner(area);
    frame.render_widget(b, area);
    let rows = inner.height as usize;
    let w = inner.width as usize;
    if rows == 0 {
        return;
    }
    // Keep the current step in view, a third of the way down, so the
    // operator sees what just finished and what comes next.
    let cur = app.current.unwrap_or(0);
    let max_first = app.steps.len().saturating_sub(rows);
    let first = cur.saturating_sub(rows / 3).min(max_first);
    let num_w = app.steps.len().to_string().len();
    let lines: Vec<Line> = app
        .steps
        .iter()
        .enumerate()
        .skip(first)
        .take(rows)
        .map(|(i, s)| {
            let is_cur = app.current == Some(i);
            let (mark, style) = match s.state {
                StepState::Done => ("✓", OK),
                StepState::Running if is_cur => ("▶", TITLE),
                StepState::Running => ("▶", Style::new()),
                StepState::Repeating => ("↻", WARN),
                StepState::Pending => (" ", DIM),
            };
            let dur = if s.state == StepState::Done {
                fmt_duration(s.elapsed_s + s.repeated_s)
            } else {
                fmt_duration(s.nominal_s)
            };
            let attempt = if s.attempt > 1 {
                format!(" (try {})", s.attempt)
            } else {
                String::new()
            };
            let name_w = w.saturating_sub(num_w + 3 + dur.len() + 1);
            let name = fit(&format!("{}{attempt}", s.name), name_w);
            let text = format!("{mark} {:>num_w$} {name:<name_w$} {dur}", i + 1);
            let style = if is_cur {
                style.add_modifier(Modifier::REVERSED)
            } else {
                style
            };
            Line::styled(text, style)
        })
        .collect();
    frame.render_widget(Paragraph::new(lines), inner);
}

fn render_progress(app: &App, frame: &mut Frame, area: Rect) {
    let b = block("progress");
    let inner = b.inner(area);
    frame.render_widget(b, area);
    let w = inner.width as usize;
    let row = |label: &str, fraction: f64, left_s: Option<f64>| {
        let pct = format!("{:>3.0}%", (fraction * 100.0).clamp(0.0, 100.0).floor());
        let left = format!(
            "{:>7} left",
            left_s.map_or("--:--".to_string(), fmt_duration)
        );
        let bar_w = w.saturating_sub(label.len() + pct.len() + left.len() + 3);
        Line::from(vec![
            Span::styled(label.to_string(), TITLE),
            Span::raw(" "),
            Span::styled(bar(bar_w, fraction), OK),
            Span::raw(format!(" {pct} {left}")),
        ])
    };
    let step_f = if app.current.is_some() {
        app.step_fraction
    } else {
        0.0
    };
    let lines = vec![
        row("step", step_f, app.step_remaining_s()),
        row("run ", app.run_fraction(), Some(app.run_remaining_s())),
    ];
    frame.render_widget(Paragraph::new(lines), inner);
}

fn render_table(app: &App, frame: &mut Frame, area: Rect) {
    let title = match &app.table {
        Some(t) if t.moving => "table · MOVING",
        Some(_) => "table · still",
        None => "table",
    };
    let style = match &app.table {
        Some(t) if t.moving => WARN,
        _ => Style::new(),
    };
    let b = block(title).border_style(style);
    let inner = b.inner(area);
    frame.render_widget(b, area);
    let lines: Vec<Line> = match &app.table {
        None => vec![Line::styled("no status yet", DIM)],
        Some(t) => (0..app.table_axes())
            .map(|k| {
                Line::from(vec![
                    Span::styled(format!("axis {} ", k + 1), DIM),
                    Span::raw(format!("{:>9.3}°", t.pos_deg[k])),
                    Span::raw(format!("  {:>+9.3}°/s", t.rate_dps[k])),
                ])
            })
            .collect(),
    };
    frame.render_widget(Paragraph::new(lines), inner);
}

/// The letter and colour of a chip's health, worst condition first.
pub fn chip_letter(c: &ChipHealth) -> (char, Style) {
    if !c.ok {
        ('X', BAD)
    } else if c.saturated > 0 {
        ('S', BAD)
    } else if c.lost > 0 {
        ('L', WARN)
    } else {
        ('O', OK)
    }
}

/// Smallest board panel (border included) that shows a 4x4 grid.
const PANEL_MIN_W: u16 = 36;
const PANEL_H: u16 = 9;

fn render_boards(app: &App, frame: &mut Frame, area: Rect) {
    let n = app.board_count();
    if n == 0 || area.height < 3 {
        frame.render_widget(Paragraph::new("no boards").block(block("boards")), area);
        return;
    }
    let cols = (area.width / PANEL_MIN_W).max(1) as usize;
    let rows = (area.height / PANEL_H).max(1) as usize;
    if cols * rows >= n && n > 1 {
        // Room for every board: a grid of panels, the selected one marked.
        let rows_used = n.div_ceil(cols);
        let row_areas =
            Layout::vertical(vec![Constraint::Ratio(1, rows_used as u32); rows_used]).split(area);
        for (r, row_area) in row_areas.iter().enumerate() {
            let col_areas =
                Layout::horizontal(vec![Constraint::Ratio(1, cols as u32); cols]).split(*row_area);
            for (c, cell) in col_areas.iter().enumerate() {
                let i = r * cols + c;
                if i < n {
                    render_board_panel(app, frame, *cell, i, false);
                }
            }
        }
    } else {
        render_board_panel(app, frame, area, app.selected_board.min(n - 1), n > 1);
    }
}

fn board_serial(app: &App, i: usize) -> String {
    app.health
        .get(i)
        .and_then(|h| h.as_ref())
        .map(|h| h.serial.clone())
        .or_else(|| app.setup.boards.get(i).map(|b| b.1.clone()))
        .unwrap_or_else(|| format!("#{}", i + 1))
}

fn render_board_panel(app: &App, frame: &mut Frame, area: Rect, i: usize, selector: bool) {
    let n = app.board_count();
    let health: Option<&BoardHealth> = app.health.get(i).and_then(|h| h.as_ref());
    let bad = health.is_some_and(|h| h.chips.iter().any(|c| !c.ok || c.saturated > 0));
    let title = if selector {
        format!("board {}/{n} {} · Tab", i + 1, board_serial(app, i))
    } else {
        format!("board {} {}", i + 1, board_serial(app, i))
    };
    let selected = i == app.selected_board && !selector && n > 1;
    let b = block(&title).border_style(if bad {
        BAD
    } else if selected {
        KEY
    } else {
        Style::new()
    });
    let inner = b.inner(area);
    frame.render_widget(b, area);
    let Some(h) = health else {
        frame.render_widget(Paragraph::new(Line::styled("no data yet", DIM)), inner);
        return;
    };
    frame.render_widget(Paragraph::new(board_lines(h, inner)), inner);
}

/// A board's health in `area`: the 4x4 chip grid (one or two lines per chip
/// row, as room allows), link counters, the chips that need attention, and
/// the legend.
fn board_lines(h: &BoardHealth, area: Rect) -> Vec<Line<'static>> {
    let w = area.width as usize;
    let rows = area.height as usize;
    // Four cells and three one-space gaps.
    let cell_w = (w.saturating_sub(3) / 4).max(7);
    // Grid, summary, counters, legend.
    let two_line = cell_w >= 14 && rows >= 8 + 3;
    let mut lines: Vec<Line> = Vec::new();
    for row in 0..4 {
        let mut first = Vec::new();
        let mut second = Vec::new();
        for col in 0..4 {
            let k = row * 4 + col;
            if col > 0 {
                first.push(Span::raw(" "));
                second.push(Span::raw(" "));
            }
            let Some(c) = h.chips.get(k) else {
                first.push(Span::styled(
                    format!("{:<cell_w$}", format!("{k:02} -")),
                    DIM,
                ));
                second.push(Span::raw(" ".repeat(cell_w)));
                continue;
            };
            let (letter, style) = chip_letter(c);
            let (a, b) = if two_line {
                (
                    format!("{k:02} {letter} {:>5.1} Hz", c.frame_rate_hz),
                    format!("   {:>4.1}° L{} S{}", c.temp_c, c.lost, c.saturated),
                )
            } else if cell_w >= 16 {
                (
                    format!(
                        "{k:02} {letter} {:>3.0}Hz {:>4.1}°",
                        c.frame_rate_hz, c.temp_c
                    ),
                    String::new(),
                )
            } else {
                (format!("{k:02} {letter} {:>2.0}", c.temp_c), String::new())
            };
            first.push(Span::styled(format!("{:<cell_w$}", fit(&a, cell_w)), style));
            second.push(Span::styled(format!("{:<cell_w$}", fit(&b, cell_w)), style));
        }
        lines.push(Line::from(first));
        if two_line {
            lines.push(Line::from(second));
        }
    }

    let ct = &h.counters;
    let min_rate = h
        .chips
        .iter()
        .map(|c| c.frame_rate_hz)
        .fold(f64::INFINITY, f64::min);
    let t_max = h
        .chips
        .iter()
        .map(|c| c.temp_c)
        .fold(f64::NEG_INFINITY, f64::max);
    if h.chips.is_empty() {
        lines.push(Line::styled("no chips", BAD));
    } else {
        lines.push(Line::raw(fit(
            &format!("rate ≥ {min_rate:.1} Hz · temp ≤ {t_max:.1} °C"),
            w,
        )));
    }
    let link_bad = ct.crc_failures > 0 || ct.lost_frames > 0;
    lines.push(Line::styled(
        fit(
            &format!(
                "frames {} crc {} resync {} lost {}",
                ct.frames, ct.crc_failures, ct.resyncs, ct.lost_frames
            ),
            w,
        ),
        if link_bad { WARN } else { Style::new() },
    ));

    // Chips needing attention, worst first, in the rows left above the legend.
    let mut problems: Vec<(usize, &ChipHealth)> = h
        .chips
        .iter()
        .enumerate()
        .filter(|(_, c)| chip_letter(c).0 != 'O')
        .collect();
    problems.sort_by_key(|(k, c)| (c.ok, c.saturated == 0, c.lost == 0, *k));
    let room = rows.saturating_sub(lines.len() + 1);
    if problems.is_empty() {
        if room > 0 {
            lines.push(Line::styled(
                fit(&format!("all {} chips ok", h.chips.len()), w),
                OK,
            ));
        }
    } else {
        let shown = if problems.len() > room {
            room.saturating_sub(1)
        } else {
            problems.len()
        };
        for (k, c) in problems.iter().take(shown) {
            let (letter, style) = chip_letter(c);
            let what = match letter {
                'X' => format!("no data ({:.1} Hz)", c.frame_rate_hz),
                'S' => format!("saturated {} · lost {}", c.saturated, c.lost),
                _ => format!("lost {} · {:.1} Hz", c.lost, c.frame_rate_hz),
            };
            lines.push(Line::styled(
                fit(&format!("{k:02} {letter} {what}"), w),
                style,
            ));
        }
        if shown < problems.len() && room > 0 {
            lines.push(Line::styled(
                format!("+{} more chips need attention", problems.len() - shown),
                WARN,
            ));
        }
    }
    if lines.len() < rows {
        let legend = if cell_w >= 16 {
            "O ok · L lost · S saturated · X no data · L/S: counts"
        } else {
            "O ok L lost S sat X dead · temp °C"
        };
        lines.push(Line::styled(fit(legend, w), DIM));
    }
    lines
}

// ---------------------------------------------------------------- results

fn render_results(app: &App, frame: &mut Frame, header: Rect, body: Rect, footer: Rect) {
    let Some(r) = &app.results else {
        return;
    };
    let passed = r.boards.iter().filter(|b| b.pass).count();
    let all = passed == r.boards.len() && !r.boards.is_empty();
    frame.render_widget(
        header_line(
            vec![
                Span::styled(" RESULTS ", TITLE.add_modifier(Modifier::REVERSED)),
                Span::styled(
                    format!(" {passed} of {} boards PASS", r.boards.len()),
                    if all { OK } else { BAD },
                ),
            ],
            who(app),
            header.width,
        ),
        header,
    );

    let reports_h = if r.report_paths.is_empty() {
        0
    } else {
        (r.report_paths.len() as u16).min(3) + 2
    };
    let [summary_area, detail_area, reports_area] = Layout::vertical([
        Constraint::Length(r.boards.len() as u16 + 2),
        Constraint::Min(5),
        Constraint::Length(reports_h),
    ])
    .areas(body);

    let w = summary_area.width.saturating_sub(2) as usize;
    let lines: Vec<Line> = r
        .boards
        .iter()
        .enumerate()
        .map(|(i, b)| {
            let good = b.chips.iter().filter(|c| c.pass).count();
            let sel = if i == app.selected_board { "▶" } else { " " };
            let verdict = if b.pass { "PASS" } else { "FAIL" };
            let first_fail = b
                .failures
                .first()
                .map(|f| format!(" · {f}"))
                .unwrap_or_default();
            let text = format!(
                "{sel} {} {:<10} {verdict}  {good:>2}/{} chips{first_fail}",
                i + 1,
                b.serial,
                b.chips.len()
            );
            let style = if b.pass { OK } else { BAD };
            let style = if i == app.selected_board {
                style.add_modifier(Modifier::BOLD)
            } else {
                style
            };
            Line::styled(fit(&text, w), style)
        })
        .collect();
    frame.render_widget(Paragraph::new(lines).block(block("boards")), summary_area);

    if let Some(b) = r.boards.get(app.selected_board) {
        render_board_result(app, frame, detail_area, b);
    }

    if !r.report_paths.is_empty() {
        let lines: Vec<Line> = r
            .report_paths
            .iter()
            .take(3)
            .map(|p| Line::raw(p.clone()))
            .collect();
        frame.render_widget(Paragraph::new(lines).block(block("reports")), reports_area);
    }

    let mut keys = vec![];
    if r.boards.len() > 1 {
        keys.push(("Tab", "next board"));
    }
    keys.push(("↑/↓", "scroll chips"));
    keys.push(("q", "quit"));
    frame.render_widget(keys_line(&keys), footer);
}

fn render_board_result(app: &App, frame: &mut Frame, area: Rect, b: &BoardResultView) {
    let verdict = if b.pass { "PASS" } else { "FAIL" };
    let b_style = if b.pass { OK } else { BAD };
    let block = Block::bordered()
        .title(Span::styled(
            format!(
                " board {} {} · {verdict} ",
                app.selected_board + 1,
                b.serial
            ),
            b_style.add_modifier(Modifier::BOLD),
        ))
        .border_style(b_style);
    let inner = block.inner(area);
    frame.render_widget(block, area);
    let w = inner.width as usize;
    let wide = w >= 110;

    let mut top: Vec<Line> = b
        .failures
        .iter()
        .map(|f| {
            Line::from(vec![
                Span::styled("✗ ", BAD.add_modifier(Modifier::BOLD)),
                Span::styled(fit(f, w.saturating_sub(2)), BAD),
            ])
        })
        .collect();
    if b.pass && b.failures.is_empty() {
        top.push(Line::styled("✓ every chip within limits", OK));
    }
    let files: Vec<Line> = if b.files.is_empty() {
        vec![Line::styled("no files written", DIM)]
    } else {
        b.files
            .iter()
            .map(|f| {
                Line::from(vec![
                    Span::styled("→ ", DIM),
                    Span::raw(fit(f, w.saturating_sub(2))),
                ])
            })
            .collect()
    };
    let top_h = (top.len() as u16).min(3);
    let files_h = (files.len() as u16).min(3);
    let [top_area, table_area, files_area] = Layout::vertical([
        Constraint::Length(top_h),
        Constraint::Min(2),
        Constraint::Length(files_h),
    ])
    .areas(inner);
    frame.render_widget(Paragraph::new(top), top_area);
    frame.render_widget(Paragraph::new(files), files_area);

    let mis = |m: &[f64; 3]| {
        if wide {
            format!("{:>5.2} {:>5.2} {:>5.2}", m[0], m[1], m[2])
        } else {
            format!("{:>5.2}", m.iter().fold(0.0_f64, |a, x| a.max(x.abs())))
        }
    };
    let mis_head = if wide { "  misalign mrad   " } else { "misal" };
    let mis_sub = if wide { "   yz    zx    xy" } else { " mrad" };
    let header = format!(
        "chip      {:<17} {mis_head} {:<17} {mis_head} {:>6} {:>7}",
        "accel scale ppm", "gyro scale ppm", "resid", "resid"
    );
    let sub = format!(
        "          {:<17} {mis_sub} {:<17} {mis_sub} {:>6} {:>7}",
        "    x     y     z", "    x     y     z", "mg", "deg/s"
    );
    let rows = table_area.height as usize;
    let mut lines = vec![
        Line::styled(fit(&header, w), DIM),
        Line::styled(fit(&sub, w), DIM),
    ];
    let scale = |s: &[f64; 3]| format!("{:>+5.0} {:>+5.0} {:>+5.0}", s[0], s[1], s[2]);
    let chip_line = |c: &ChipResultView| {
        let verdict = if c.pass { "PASS" } else { "FAIL" };
        format!(
            "{:>4} {verdict} {:<17} {} {:<17} {} {:>6.2} {:>7.4}",
            format!("{:02}", c.index),
            scale(&c.accel_scale_ppm),
            mis(&c.accel_misalign_mrad),
            scale(&c.gyro_scale_ppm),
            mis(&c.gyro_misalign_mrad),
            c.accel_resid_mg,
            c.gyro_resid_dps
        )
    };
    // Failed chips first: on a small screen they are what the operator
    // must see without scrolling.
    let mut order: Vec<&ChipResultView> = b.chips.iter().filter(|c| !c.pass).collect();
    order.extend(b.chips.iter().filter(|c| c.pass));
    let mut body: Vec<Line> = Vec::new();
    for c in order.into_iter().skip(app.results_scroll) {
        let style = if c.pass { Style::new() } else { BAD };
        body.push(Line::styled(fit(&chip_line(c), w), style));
        if let Some(reason) = &c.reason {
            body.push(Line::styled(fit(&format!("          ↳ {reason}"), w), BAD));
        }
    }
    let room = rows.saturating_sub(2);
    let more = body.len().saturating_sub(room);
    if more > 0 && room > 0 {
        body.truncate(room - 1);
        body.push(Line::styled("  … more below (↓)", DIM));
    }
    lines.extend(body);
    frame.render_widget(Paragraph::new(Text::from(lines)), table_area);
}

// ---------------------------------------------------------------- failed

fn render_failed(app: &App, frame: &mut Frame, header: Rect, body: Rect, footer: Rect) {
    let Some(f) = &app.failure else {
        return;
    };
    let what = if app.abort_sent { "aborted" } else { "failed" };
    frame.render_widget(
        header_line(
            vec![Span::styled(
                format!(" RUN {} ", what.to_uppercase()),
                BAD.add_modifier(Modifier::REVERSED | Modifier::BOLD),
            )],
            who(app),
            header.width,
        ),
        header,
    );
    let log_h = (body.height / 3).max(5);
    let [main_area, log_area] =
        Layout::vertical([Constraint::Min(6), Constraint::Length(log_h)]).areas(body);

    let mut lines = Vec::new();
    if f.table_safe {
        lines.push(Line::styled(
            format!("run {what}: table stopped and disarmed"),
            WARN.add_modifier(Modifier::BOLD),
        ));
    } else {
        lines.push(Line::styled(
            format!("run {what}: the table could NOT be confirmed stopped"),
            BAD.add_modifier(Modifier::BOLD),
        ));
        lines.push(Line::styled(
            "check the table (e-stop) before approaching it",
            BAD,
        ));
    }
    lines.push(Line::raw(""));
    for (k, c) in f.causes.iter().enumerate() {
        let lead = if k == 0 {
            "error: ".to_string()
        } else {
            format!("{}caused by: ", "  ".repeat(k))
        };
        lines.push(Line::from(vec![
            Span::styled(lead, DIM),
            Span::styled(c.clone(), if k == 0 { BAD } else { Style::new() }),
        ]));
    }
    lines.push(Line::raw(""));
    let done = app
        .steps
        .iter()
        .filter(|s| s.state == StepState::Done)
        .count();
    if done > 0 {
        lines.push(Line::raw(format!(
            "{done} of {} steps done; their data is kept.",
            app.steps.len()
        )));
    }
    if let Some(h) = &f.hint {
        lines.push(Line::from(vec![
            Span::styled("hint: ", DIM),
            Span::raw(h.clone()),
        ]));
    }
    let resume = match &f.run_dir {
        Some(d) => format!("station resume {d}"),
        None => "station resume <run-dir>".to_string(),
    };
    lines.push(Line::from(vec![
        Span::raw("to continue: "),
        Span::styled(resume, KEY),
    ]));
    if f.run_dir.is_none() && !app.setup.out_dir.is_empty() {
        lines.push(Line::styled(
            format!("(the run directory is under {})", app.setup.out_dir),
            DIM,
        ));
    }
    frame.render_widget(
        Paragraph::new(lines)
            .wrap(Wrap { trim: false })
            .block(block(&format!("run {what}")).border_style(BAD)),
        main_area,
    );
    render_log(app, frame, log_area);
    frame.render_widget(keys_line(&[("q", "quit")]), footer);
}
