//! The results screen: every board's verdict, per chip, and the files
//! written.
//!
//! Must not: change state: rendering reads `&App` only.

use super::*;

pub(super) fn render_results(app: &App, frame: &mut Frame, header: Rect, body: Rect, footer: Rect) {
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
