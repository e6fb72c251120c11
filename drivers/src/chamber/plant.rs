//! The make-independent simulated chamber: [`Plant`], the air and board
//! temperatures as a pure function of controller time, the timeline of the
//! scheduled fault knobs (alarms at a time, the door open over a window)
//! that every controller simulator shares ([`advance_to`]), and
//! [`SimCell`], a controller shared between its server task and the
//! handles of the tests, on tokio's clock.
//!
//! Must not: know any controller's command set, registers or wire (the
//! P300's ASCII server is `sim.rs`, the Watlow F4T's Modbus server
//! `f4t/sim.rs`).
//!
//! The physics:
//! - the air follows the set point as a first-order lag (`air_tau_s`),
//!   its rate limited by the heater and the refrigerator
//!   (`heat_c_per_min`, `cool_c_per_min`); without control (standby, off,
//!   an alarm that cuts the outputs) it drifts to the room (`drift_tau_s`);
//!   an open door mixes it with the room (`door_tau_s`);
//! - the board lags the air (`board_tau_s`) and runs `board_self_heat_c`
//!   above it (the chips dissipate): the chips' temperatures come from it.

use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;
use tokio::sync::Notify;
use tokio::time::Instant;

/// The chamber's thermal constants.
#[derive(Debug, Clone, PartialEq)]
pub struct Physics {
    /// The room around the chamber, degC.
    pub ambient_c: f64,
    /// Air and board at power-up, degC.
    pub start_c: f64,
    /// The air's first-order time constant under control, s.
    pub air_tau_s: f64,
    /// Heating and cooling capacity: the air's fastest rise and fall, degC/min.
    pub heat_c_per_min: f64,
    pub cool_c_per_min: f64,
    /// Drift to the room without control, s.
    pub drift_tau_s: f64,
    /// Mixing with the room through an open door, s.
    pub door_tau_s: f64,
    /// The board's lag behind the air, s.
    pub board_tau_s: f64,
    /// How far the powered board runs above the air, degC.
    pub board_self_heat_c: f64,
}

impl Physics {
    /// A bench-top temperature chamber: a room at 23 degC, the air 90 s
    /// behind the set point, 4 degC/min heating, 3 degC/min cooling, the
    /// board 7 minutes behind the air and 1.5 degC above it.
    pub fn bench_top() -> Self {
        Physics {
            ambient_c: 23.0,
            start_c: 23.0,
            air_tau_s: 90.0,
            heat_c_per_min: 4.0,
            cool_c_per_min: 3.0,
            drift_tau_s: 1800.0,
            door_tau_s: 120.0,
            board_tau_s: 420.0,
            board_self_heat_c: 1.5,
        }
    }

    /// A small chamber with a light board: the air 30 s behind the set
    /// point, 10 degC/min heating, 8 degC/min cooling, the board 90 s
    /// behind the air (a quick thermal run soaks in minutes).
    pub fn small() -> Self {
        Physics {
            air_tau_s: 30.0,
            heat_c_per_min: 10.0,
            cool_c_per_min: 8.0,
            board_tau_s: 90.0,
            ..Physics::bench_top()
        }
    }
}

/// The air and the board in the chamber.
#[derive(Debug, Clone, PartialEq)]
pub struct Plant {
    pub physics: Physics,
    /// True air temperature, degC (not quantised).
    pub air_c: f64,
    /// True board temperature, degC.
    pub board_c: f64,
    pub door_open: bool,
}

impl Plant {
    pub fn new(physics: Physics) -> Self {
        Plant {
            air_c: physics.start_c,
            board_c: physics.start_c,
            door_open: false,
            physics,
        }
    }

    /// Let `dt` seconds pass (at most a second or so for accuracy), the air
    /// controlled to `setpoint_c` or, with `None`, drifting to the room.
    pub fn step(&mut self, dt: f64, setpoint_c: Option<f64>) {
        let c = &self.physics;
        let amb = c.ambient_c;
        let a = self.air_c;
        let mut na = match setpoint_c {
            Some(sp) => {
                let free = sp + (a - sp) * (-dt / c.air_tau_s).exp();
                free.clamp(
                    a - c.cool_c_per_min / 60.0 * dt,
                    a + c.heat_c_per_min / 60.0 * dt,
                )
            }
            None => amb + (a - amb) * (-dt / c.drift_tau_s).exp(),
        };
        if self.door_open {
            na = amb + (na - amb) * (-dt / c.door_tau_s).exp();
        }
        // The board sees the air over the step (trapezoid), plus its own heat.
        let drive = 0.5 * (a + na) + c.board_self_heat_c;
        self.board_c = drive + (self.board_c - drive) * (-dt / c.board_tau_s).exp();
        self.air_c = na;
    }
}

/// Scheduled alarms: `(controller ms, code)`.
pub type AlarmsAt = Vec<(u64, u16)>;
/// Scheduled door openings: `(open ms, close ms)`.
pub type DoorWindows = Vec<(u64, u64)>;

/// A simulated controller over its [`Plant`], as [`advance_to`] drives it.
pub trait Controlled {
    /// Controller time, s since power-up.
    fn now_s(&self) -> f64;
    fn set_now_s(&mut self, t_s: f64);
    fn plant_mut(&mut self) -> &mut Plant;
    /// The set point the air is controlled to now; `None`: not controlling.
    fn control_setpoint_c(&self) -> Option<f64>;
    /// The knobs still to come: alarms `(ms, code)` and door windows
    /// `(open ms, close ms)`, in controller time.
    fn schedule_mut(&mut self) -> (&mut AlarmsAt, &mut DoorWindows);
    fn raise_alarm(&mut self, code: u16);
    fn set_door(&mut self, open: bool);
    /// After every step: the controller's own limit alarms.
    fn check_limits(&mut self);
}

fn next_scheduled_s<C: Controlled>(c: &mut C) -> Option<f64> {
    let now = c.now_s();
    let (alarms, doors) = c.schedule_mut();
    let a = alarms.iter().map(|(ms, _)| *ms);
    let d = doors
        .iter()
        .flat_map(|(o, c)| [*o, *c])
        .filter(|ms| *ms as f64 / 1000.0 > now);
    a.chain(d).map(|ms| ms as f64 / 1000.0).reduce(f64::min)
}

fn apply_scheduled<C: Controlled>(c: &mut C) {
    let now_ms = (c.now_s() * 1000.0).round() as u64;
    let door_now = c.plant_mut().door_open;
    let (alarms, doors) = c.schedule_mut();
    let due: Vec<u16> = alarms
        .iter()
        .filter(|(ms, _)| *ms <= now_ms)
        .map(|(_, code)| *code)
        .collect();
    alarms.retain(|(ms, _)| *ms > now_ms);
    let door = (!doors.is_empty()).then(|| {
        let open = doors.iter().any(|(o, c)| *o <= now_ms && now_ms < *c);
        if doors.iter().all(|(_, c)| *c <= now_ms) {
            doors.clear();
        }
        open
    });
    for code in due {
        c.raise_alarm(code);
    }
    if let Some(open) = door.filter(|o| *o != door_now) {
        c.set_door(open);
    }
}

/// Let time pass up to `t_s` (never backwards), in steps of at most a
/// second, applying the scheduled knobs at their times.
pub fn advance_to<C: Controlled>(c: &mut C, t_s: f64) {
    loop {
        apply_scheduled(c);
        let next = next_scheduled_s(c).filter(|s| *s <= t_s).unwrap_or(t_s);
        while c.now_s() < next {
            let now = c.now_s();
            let dt = (next - now).min(1.0);
            let sp = c.control_setpoint_c();
            c.plant_mut().step(dt, sp);
            let mut t = now + dt;
            if next - t < 1e-9 {
                t = next;
            }
            c.set_now_s(t);
            c.check_limits();
        }
        if next >= t_s {
            apply_scheduled(c);
            break;
        }
    }
}

struct Shared<C> {
    ctl: Mutex<C>,
    /// Power-up instant: controller time 0.
    base: Instant,
    wake: Notify,
}

/// A simulated controller shared by its server tasks and its handles,
/// its time on tokio's clock from the cell's creation.
pub struct SimCell<C> {
    inner: Arc<Shared<C>>,
}

impl<C> Clone for SimCell<C> {
    fn clone(&self) -> Self {
        SimCell {
            inner: self.inner.clone(),
        }
    }
}

impl<C: Controlled + Send + 'static> SimCell<C> {
    pub fn new(ctl: C) -> Self {
        SimCell {
            inner: Arc::new(Shared {
                ctl: Mutex::new(ctl),
                base: Instant::now(),
                wake: Notify::new(),
            }),
        }
    }
    /// The controller as it is (not brought up to now).
    pub fn lock(&self) -> MutexGuard<'_, C> {
        self.inner.ctl.lock().expect("chamber simulator poisoned")
    }
    fn t_of(&self, t: Instant) -> f64 {
        t.saturating_duration_since(self.inner.base).as_secs_f64()
    }
    /// Controller time now, s.
    pub fn now_s(&self) -> f64 {
        self.t_of(Instant::now())
    }
    /// The tokio instant controller time `t_s` falls on.
    pub fn instant_of(&self, t_s: f64) -> Instant {
        self.inner.base + Duration::from_secs_f64(t_s.max(0.0))
    }
    /// Run `f` on the controller brought up to now, then wake the servers
    /// (a knob may have changed).
    pub fn with<R>(&self, f: impl FnOnce(&mut C) -> R) -> R {
        let now = self.now_s();
        let mut c = self.lock();
        advance_to(&mut *c, now);
        let r = f(&mut c);
        drop(c);
        self.inner.wake.notify_waiters();
        r
    }
    /// Woken when a handle changed the controller.
    pub async fn changed(&self) {
        self.inner.wake.notified().await
    }
    /// True board temperature at `t` (not before the controller's now),
    /// degC. Wakes no one.
    pub fn board_c_at(&self, t: Instant) -> f64 {
        let t_s = self.t_of(t);
        let mut c = self.lock();
        advance_to(&mut *c, t_s);
        c.plant_mut().board_c
    }
    /// The board simulator's temperature source: this chamber's board.
    pub fn board_temperature(&self) -> crate::array::sim::ExternalTemperature {
        let h = self.clone();
        crate::array::sim::ExternalTemperature(Arc::new(move |t| h.board_c_at(t)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_air_is_rate_limited_and_the_board_lags() {
        let mut p = Plant::new(Physics::bench_top());
        for _ in 0..300 {
            p.step(1.0, Some(63.0));
        }
        // 40 degC at 4 degC/min: rate-limited for most of the way.
        assert!((p.air_c - 43.0).abs() < 1e-6, "{}", p.air_c);
        assert!(p.board_c < p.air_c - 5.0, "{}", p.board_c);
        for _ in 0..7200 {
            p.step(1.0, Some(63.0));
        }
        assert!((p.air_c - 63.0).abs() < 1e-3);
        assert!((p.board_c - 64.5).abs() < 1e-3, "{}", p.board_c);
        for _ in 0..1800 {
            p.step(1.0, None);
        }
        let expect = 23.0 + 40.0 * (-1.0f64).exp();
        assert!((p.air_c - expect).abs() < 0.05, "{}", p.air_c);
    }

    #[test]
    fn an_open_door_mixes_the_air_with_the_room() {
        let mut p = Plant::new(Physics::bench_top());
        p.air_c = 63.0;
        p.door_open = true;
        for _ in 0..120 {
            p.step(1.0, None);
        }
        // Drift (1800 s) and the door (120 s) together.
        let expect = 23.0 + 40.0 * (-120.0f64 / 1800.0 - 1.0).exp();
        assert!((p.air_c - expect).abs() < 0.05, "{}", p.air_c);
    }
}
