//! The run screen of a thermal run on ratatui's `TestBackend`: during a
//! soak the chamber panel shows the point, the set point, the air, the
//! chips' temperatures, the worst chip's spread against the soak band and
//! how long they have been stable against the time required; once the point is
//! soaked and its calibration runs, the panel says the chamber holds it.

use procedures::exec::ExecEvent;
use procedures::timeline::{Purpose, StepKind, StepRecord};
use ratatui::Terminal;
use ratatui::backend::TestBackend;
use station::outputs::tui::{Action, App, SetupView, SoakCriterion, ui};

fn setup() -> SetupView {
    SetupView {
        operator: "m.keller".into(),
        station_id: "CAL-02".into(),
        boards: vec![(
            "/dev/serial/by-id/usb-IMU_Array_IA16-0412-if00".into(),
            "IA16-0412".into(),
            "IMUARRAY-16 / fw 2.3.1".into(),
            16,
        )],
        site: "30.5300 deg N, 114.3500 deg E, 23 m, g = 9.793590 m/s^2".into(),
        table: "RTC-3 two-axis, SN 7731, fw 4.02".into(),
        table_axes: 2,
        plan_summary: vec!["thermal: 3 points 10, 25, 40 degC, verify at 32.5 degC".into()],
        total_duration_s: 9000.0,
        out_dir: "/data/cal-runs".into(),
        warnings: vec![],
    }
}

/// The quick thermal plan as the executor announces it: (name, nominal s).
fn plan() -> Vec<(String, f64)> {
    let mut steps = Vec::new();
    for (k, t) in [10.0, 25.0, 40.0].iter().enumerate() {
        steps.push((format!("T{}/3: ramp to {t} degC and soak", k + 1), 960.0));
        for p in ["+Z up", "-Z up", "+X up"] {
            steps.push((format!("T{}/3 {t} degC: accel {p}", k + 1), 20.0));
        }
    }
    steps.push(("verify: ramp to 32.5 degC and soak".into(), 810.0));
    steps
}

fn screen(app: &App) -> String {
    let mut t = Terminal::new(TestBackend::new(100, 30)).expect("test terminal");
    t.draw(|f| ui::render(app, f)).expect("draw");
    t.backend().to_string()
}

fn soaking_app() -> App {
    let mut app = App::new(setup());
    // `[chamber.soak]`'s defaults: every chip within 0.2 degC for 5 minutes.
    app.soak = Some(SoakCriterion {
        band_c: 0.2,
        stable_s: 300.0,
    });
    app.update(Action::Started);
    app.update(Action::Exec(ExecEvent::PlanStarted {
        steps: plan(),
        start: 0,
    }));
    app.update(Action::Exec(ExecEvent::StepStarted {
        index: 0,
        name: "T1/3: ramp to 10 degC and soak".into(),
        attempt: 1,
    }));
    app.update(Action::Exec(ExecEvent::StepProgress {
        index: 0,
        fraction: 0.62,
        elapsed_s: 598.0,
    }));
    app.update(Action::Exec(ExecEvent::Table {
        pos_deg: [0.0, 0.0, 0.0],
        rate_dps: [0.0, 0.0, 0.0],
        moving: false,
    }));
    app.update(Action::Exec(ExecEvent::Chamber {
        index: 0,
        air_c: 10.04,
        setpoint_c: 10.0,
        chips_c: Some((11.18, 12.47)),
        spread_c: Some(0.142),
        stable_s: 190.0,
    }));
    app
}

#[test]
fn the_run_screen_shows_the_chamber_and_the_soak() {
    let app = soaking_app();
    let s = screen(&app);
    assert!(
        s.contains("chamber · T1/3: ramp to 10 degC and soak"),
        "{s}"
    );
    assert!(
        s.contains("soak      worst chip within 0.142°C of the 0.20°C band"),
        "{s}"
    );
    assert!(s.contains("stable    3:10 of 5:00"), "{s}");
    insta::assert_snapshot!("thermal_run_soak_100x30", s);
}

#[test]
fn after_the_soak_the_chamber_panel_says_it_holds_the_point() {
    let mut app = soaking_app();
    app.update(Action::Exec(ExecEvent::StepFinished {
        index: 0,
        record: Box::new(StepRecord {
            index: 0,
            name: "T1/3: ramp to 10 degC and soak".into(),
            purpose: Purpose::Accel,
            kind: StepKind::Chamber {
                point: Some(0),
                setpoint_c: 10.0,
            },
            session: 1,
            attempt: 1,
            marks: vec![],
            samples: vec![],
        }),
    }));
    app.update(Action::Exec(ExecEvent::StepStarted {
        index: 1,
        name: "T1/3 10 degC: accel +Z up".into(),
        attempt: 1,
    }));
    let s = screen(&app);
    assert!(
        s.contains("chamber · holding (T1/3: ramp to 10 degC and soak done)"),
        "{s}"
    );
}

#[test]
fn before_the_set_point_the_soak_lines_say_what_is_required() {
    let mut app = soaking_app();
    app.update(Action::Exec(ExecEvent::Chamber {
        index: 0,
        air_c: 17.5,
        setpoint_c: 12.0,
        chips_c: None,
        spread_c: None,
        stable_s: 0.0,
    }));
    let s = screen(&app);
    assert!(s.contains("soak      waiting for the set point"), "{s}");
    assert!(s.contains("stable    0:00 of 5:00"), "{s}");
}
