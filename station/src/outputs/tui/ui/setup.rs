//! The set-up screen: what was found before anything moves, and the
//! confirmation (nothing moves until the operator confirms).
//!
//! Must not: change state: rendering reads `&App` only.

use super::*;

pub(super) fn render_setup(app: &App, frame: &mut Frame, header: Rect, body: Rect, footer: Rect) {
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
