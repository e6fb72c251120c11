//! The failed and aborted screen: the cause chain and how to resume.
//!
//! Must not: change state: rendering reads `&App` only.

use super::*;

pub(super) fn render_failed(app: &App, frame: &mut Frame, header: Rect, body: Rect, footer: Rect) {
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
