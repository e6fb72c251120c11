//! The run screen: the steps, the progress and ETA, the table, in a
//! thermal run the chamber (the point, set point, air, the chips'
//! temperatures and the soak), every board's health (chip grid, link
//! counters) and the log, with the prompts over it.
//!
//! Must not: change state: rendering reads `&App` only.

use super::*;

pub(super) fn render_run(app: &App, frame: &mut Frame, header: Rect, body: Rect, footer: Rect) {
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
    let chamber_h = if app.chamber.is_some() { 6 } else { 0 };
    let [table_area, chamber_area, boards_area] = Layout::vertical([
        Constraint::Length(5),
        Constraint::Length(chamber_h),
        Constraint::Min(0),
    ])
    .areas(right_area);

    render_steps(app, frame, steps_area);
    render_progress(app, frame, progress_area);
    render_table(app, frame, table_area);
    if let Some(c) = &app.chamber {
        render_chamber(app, c, frame, chamber_area);
    }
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

/// The chamber panel: which point, where the set point and the air are,
/// the chips' temperatures and how still they have been.
fn render_chamber(app: &App, c: &ChamberView, frame: &mut Frame, area: Rect) {
    let point = app
        .steps
        .get(c.step)
        .map_or_else(|| format!("step {}", c.step + 1), |s| s.name.clone());
    let soaking = app.current == Some(c.step)
        && app
            .steps
            .get(c.step)
            .is_some_and(|s| s.state == StepState::Running);
    let title = if soaking {
        format!("chamber · {point}")
    } else {
        format!("chamber · holding ({point} done)")
    };
    let b = block(&title);
    let inner = b.inner(area);
    frame.render_widget(b, area);
    let chips = match c.chips_c {
        Some((lo, hi)) => format!("{lo:>7.2} .. {hi:.2}°C"),
        None => "no temperatures yet".into(),
    };
    let [soak, stable] = soak_lines(c, app.soak);
    let lines = vec![
        Line::from(vec![
            Span::styled("set point ", DIM),
            Span::raw(format!("{:>7.2}°C", c.setpoint_c)),
            Span::styled("   air ", DIM),
            Span::raw(format!("{:>7.2}°C", c.air_c)),
        ]),
        Line::from(vec![Span::styled("chips     ", DIM), Span::raw(chips)]),
        soak,
        stable,
    ];
    frame.render_widget(Paragraph::new(lines), inner);
}

/// `m:ss` of a duration in seconds.
fn min_sec(s: f64) -> String {
    let s = s.max(0.0).round() as u64;
    format!("{}:{:02}", s / 60, s % 60)
}

/// The soak lines: the worst chip's spread against the band, and how long
/// the chips have been judged stable against the time required.
fn soak_lines(c: &ChamberView, soak: Option<SoakCriterion>) -> [Line<'static>; 2] {
    let line =
        |label: &'static str, text: Span<'static>| Line::from(vec![Span::styled(label, DIM), text]);
    let band = soak.map_or_else(String::new, |k| format!(" of the {:.2}°C band", k.band_c));
    let required = soak.map_or_else(String::new, |k| format!(" of {}", min_sec(k.stable_s)));
    match c.spread_c {
        Some(s) if c.stable_s > 0.0 => {
            let outside = soak.is_some_and(|k| s > k.band_c);
            let spread = format!("worst chip within {s:.3}°C{band}");
            [
                line(
                    "soak      ",
                    Span::styled(spread, if outside { WARN } else { Style::new() }),
                ),
                line(
                    "stable    ",
                    Span::raw(format!("{}{required}", min_sec(c.stable_s))),
                ),
            ]
        }
        _ => [
            line("soak      ", Span::styled("waiting for the set point", DIM)),
            line(
                "stable    ",
                Span::styled(format!("{}{required}", min_sec(0.0)), DIM),
            ),
        ],
    }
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
