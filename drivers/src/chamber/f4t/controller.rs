//! [`F4tController`]: the simulated Watlow F4T and its chamber as a pure
//! state machine over controller time: loop 1 (set point, control mode,
//! the manual ramp), its alarms, a limit controller, the I/O point of a
//! door switch, answering register reads and writes as the controller's
//! Modbus server does (values or an exception code).
//!
//! Must not: frame Modbus or serve a connection (`sim.rs`), or hold the
//! thermal physics (the shared [`crate::chamber::plant`]).
//!
//! Where the public sources are silent, this controller (the full table is
//! in docs/chambers/watlow-f4t.md): refuses a write to a read-only or
//! unknown register, or one that covers half of a 32-bit value, with
//! exception 2 (illegal data address); a value it does not accept (a set
//! point outside the loop's range, an enumeration value the parameter does
//! not have, alarm set points with the high not above the low) with
//! exception 3 (illegal data value); reads unused registers inside the
//! identification block as 0; ramps a new set point from the process value
//! at the ramp rate when the ramp action is "set point" or "both"; keeps
//! controlling through an alarm (an F4T alarm only signals), but not while
//! a limit controller is tripped (the limit cuts the heater and the
//! refrigerator); clears an alarm when the air is back inside its set
//! points by the hysteresis (non-latching, the controller's default).

use super::config::{F4tConfig, F4tFaults};
use super::registers::{self as reg, alarm, enums, limit, loop1, profile};
use crate::chamber::plant::{self, AlarmsAt, Controlled, DoorWindows, Plant};

/// The codes the simulator's scheduled alarms take (`F4tFaults::alarms`),
/// and the station's codes for what the client reports
/// ([`crate::chamber::f4t::alarm_meaning`]).
pub mod alarm_code {
    /// Alarm n (1..=14) is its own code; the scheduled knob puts alarm n
    /// in its error state (its input failed).
    pub const ALARM_1: u16 = 1;
    /// The limit controller in slot s trips: code `LIMIT_BASE + s` (the
    /// numbering ESPEC's library uses).
    pub const LIMIT_BASE: u16 = 20;
    /// The door switch (on the configured I/O point).
    pub const DOOR: u16 = 40;
}

/// The simulated F4T's alarm hysteresis, degC (the controller's default).
const HYSTERESIS_C: f64 = 0.6;

/// The manual ramp in progress: the closed-loop set point moves from
/// `from_c` towards the set point at `rate_c_per_s`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Ramp {
    t0_s: f64,
    from_c: f64,
    rate_c_per_s: f64,
}

/// One alarm's settings and state.
#[derive(Debug, Clone, PartialEq)]
struct Alarm {
    kind: u16,
    high_c: f32,
    low_c: f32,
    state: u16,
}

/// The F4T and its chamber as a state machine.
pub struct F4tController {
    config: F4tConfig,
    pub(super) faults: F4tFaults,
    now_s: f64,
    control_mode: u16,
    set_point_c: f32,
    ramp_action: u16,
    ramp_scale: u16,
    ramp_rate: f32,
    ramp: Option<Ramp>,
    profile_state: u16,
    alarms: Vec<Alarm>,
    /// Whether the limit controller (in `config.limit_slot`) is tripped.
    limit_tripped: bool,
    plant: Plant,
}

impl F4tController {
    pub fn new(config: F4tConfig) -> Self {
        let lim = |kind| Alarm {
            kind,
            high_c: config.range_high_c as f32,
            low_c: config.range_low_c as f32,
            state: enums::STARTUP,
        };
        let mut alarms = vec![lim(enums::OFF); config.alarm_count as usize];
        if let Some(a) = alarms.first_mut() {
            // Alarm 1 is the chamber's temperature limit alarm.
            a.kind = enums::PROCESS_ALARM;
        }
        F4tController {
            faults: config.faults.clone(),
            now_s: 0.0,
            control_mode: enums::OFF,
            set_point_c: config.physics.start_c as f32,
            ramp_action: enums::OFF,
            ramp_scale: enums::MINUTES,
            ramp_rate: 1.0,
            ramp: None,
            profile_state: enums::NONE,
            alarms,
            limit_tripped: false,
            plant: Plant::new(config.physics.clone()),
            config,
        }
    }

    pub fn config(&self) -> &F4tConfig {
        &self.config
    }
    pub fn now_s(&self) -> f64 {
        self.now_s
    }
    /// True air temperature, degC (not quantised).
    pub fn air_c(&self) -> f64 {
        self.plant.air_c
    }
    /// True board temperature, degC: what the chips' sensors see.
    pub fn board_c(&self) -> f64 {
        self.plant.board_c
    }
    pub fn door_is_open(&self) -> bool {
        self.plant.door_open
    }
    /// The air and the board as they are.
    pub fn plant(&self) -> &Plant {
        &self.plant
    }
    /// Loop 1's control mode in force (auto, manual, off).
    pub fn control_mode(&self) -> u16 {
        self.control_mode
    }
    /// The set point written, degC.
    pub fn set_point_c(&self) -> f64 {
        self.set_point_c as f64
    }
    /// Where the loop controls to now (a ramp's closed-loop set point), degC.
    pub fn closed_loop_sp_c(&self) -> f64 {
        let sp = self.set_point_c as f64;
        match self.ramp {
            Some(r) => {
                let moved = r.rate_c_per_s * (self.now_s - r.t0_s).max(0.0);
                if sp >= r.from_c {
                    (r.from_c + moved).min(sp)
                } else {
                    (r.from_c - moved).max(sp)
                }
            }
            None => sp,
        }
    }
    /// True while the chamber heats or cools to a set point.
    pub fn controlling(&self) -> bool {
        self.control_mode == enums::AUTO && !self.limit_tripped
    }
    /// Active alarms by the station's codes.
    pub fn active_alarms(&self) -> Vec<u16> {
        let mut v: Vec<u16> = self
            .alarms
            .iter()
            .enumerate()
            .filter(|(_, a)| !enums::alarm_inactive(a.state))
            .map(|(i, _)| i as u16 + 1)
            .collect();
        if self.limit_tripped {
            v.push(alarm_code::LIMIT_BASE + self.config.limit_slot.unwrap_or(0) as u16);
        }
        if self.plant.door_open && self.config.door_io.is_some() {
            v.push(alarm_code::DOOR);
        }
        v
    }

    /// Alarm n in its error state, or a limit trip, or (for the door code)
    /// the door opened.
    pub fn raise_alarm(&mut self, code: u16) {
        let n = code as usize;
        if (1..=self.alarms.len()).contains(&n) {
            self.alarms[n - 1].state = enums::ERROR;
        } else if code > alarm_code::LIMIT_BASE && self.config.limit_slot.is_some() {
            self.limit_tripped = true;
            self.ramp = None;
        } else if code == alarm_code::DOOR {
            self.set_door(true);
        }
    }

    /// The operator clears the latched states at the panel: the limit
    /// reset, alarms in error back to none.
    pub fn clear_alarms(&mut self) {
        self.limit_tripped = false;
        for a in &mut self.alarms {
            if a.state == enums::ERROR {
                a.state = enums::NONE;
            }
        }
    }

    /// The door switch.
    pub fn set_door(&mut self, open: bool) {
        self.plant.door_open = open;
    }

    /// Let time pass up to `t_s` (never backwards).
    pub fn advance_to(&mut self, t_s: f64) {
        plant::advance_to(self, t_s);
    }

    fn check_alarms(&mut self) {
        let pv = self.plant.air_c;
        for a in &mut self.alarms {
            if a.kind != enums::PROCESS_ALARM || a.state == enums::ERROR {
                continue;
            }
            let (hi, lo) = (a.high_c as f64, a.low_c as f64);
            a.state = if pv > hi {
                enums::ALARM_HIGH
            } else if pv < lo {
                enums::ALARM_LOW
            } else if (a.state == enums::ALARM_HIGH && pv > hi - HYSTERESIS_C)
                || (a.state == enums::ALARM_LOW && pv < lo + HYSTERESIS_C)
            {
                a.state
            } else {
                enums::NONE
            };
        }
        let at_sp = (self.closed_loop_sp_c() - self.set_point_c as f64).abs() < 1e-9;
        if self.ramp.is_some() && at_sp {
            self.ramp = None;
        }
    }

    // ------------------------------------------------------------ registers

    fn alarm_of(&self, addr: u16) -> Option<(usize, u16)> {
        let off = addr.checked_sub(alarm::TYPE)?;
        let n = (off / alarm::STRIDE) as usize;
        (n < self.alarms.len()).then_some((n, off % alarm::STRIDE))
    }

    fn limit_of(&self, addr: u16) -> Option<u16> {
        let slot = self.config.limit_slot? as u16;
        let base = limit::STATE + (slot - 1) * limit::STRIDE;
        addr.checked_sub(base).filter(|o| *o < limit::STRIDE)
    }

    /// The 32-bit value or 16-bit word starting at `addr`, if there is one.
    fn value_at(&self, addr: u16) -> Option<Value> {
        let ident = [124, 0, 4, 2, 7];
        let v = match addr {
            0..=9 if addr.is_multiple_of(2) => Value::I(ident[addr as usize / 2]),
            reg::UNITS => Value::U(self.config.units),
            loop1::RANGE_LOW => Value::F(self.config.range_low_c as f32),
            loop1::RANGE_HIGH => Value::F(self.config.range_high_c as f32),
            loop1::CONTROL_MODE | loop1::CURRENT_MODE => Value::U(self.control_mode),
            loop1::SET_POINT => Value::F(self.set_point_c),
            loop1::CLOSED_LOOP_SP => Value::F(self.closed_loop_sp_c() as f32),
            loop1::PROCESS_VALUE => Value::F(self.plant.air_c as f32),
            loop1::RAMP_ACTION => Value::U(self.ramp_action),
            loop1::RAMP_SCALE => Value::U(self.ramp_scale),
            loop1::RAMP_RATE => Value::F(self.ramp_rate),
            profile::ACTION => Value::U(enums::NONE),
            profile::STATE => Value::U(self.profile_state),
            _ => {
                if let Some((n, off)) = self.alarm_of(addr) {
                    let a = &self.alarms[n];
                    match off {
                        0 => Value::U(a.kind),
                        4 => Value::F(a.high_c),
                        6 => Value::F(a.low_c),
                        26 => Value::U(a.state),
                        _ => return None,
                    }
                } else if let Some(off) = self.limit_of(addr) {
                    let trip = self.limit_tripped;
                    match off {
                        0 => Value::U(if trip { enums::ERROR } else { enums::NONE }),
                        14 => Value::U(if trip { enums::FAIL } else { enums::OK }),
                        38 => Value::U(enums::NONE),
                        _ => return None,
                    }
                } else if self.config.door_io.map(|(m, p)| reg::io_state(m, p)) == Some(addr) {
                    Value::U(if self.plant.door_open {
                        enums::ON
                    } else {
                        enums::OFF
                    })
                } else {
                    return None;
                }
            }
        };
        Some(v)
    }

    fn word(&self, addr: u16) -> Option<u16> {
        let pn = reg::PART_NUMBER..reg::PART_NUMBER + reg::PART_NUMBER_LEN;
        if pn.contains(&addr) {
            let i = (addr - reg::PART_NUMBER) as usize;
            return Some(
                self.config
                    .part_number
                    .as_bytes()
                    .get(i)
                    .map_or(0, |b| *b as u16),
            );
        }
        if addr < reg::IDENT_COUNT && !addr.is_multiple_of(2) {
            return self.value_at(addr - 1).map(|v| v.words()[1]);
        }
        if let Some(v) = self.value_at(addr) {
            return Some(v.words()[0]);
        }
        let prev = self.value_at(addr.checked_sub(1)?)?;
        prev.wide().then(|| prev.words()[1])
    }

    /// Read `count` holding registers from `addr` (function 3).
    pub fn read(&mut self, t_s: f64, addr: u16, count: u16) -> Result<Vec<u16>, u8> {
        self.advance_to(t_s);
        if count == 0 || count > 125 {
            return Err(3);
        }
        (0..count)
            .map(|i| addr.checked_add(i).and_then(|a| self.word(a)).ok_or(2))
            .collect()
    }

    /// Write `words` from `addr` (functions 6 and 16): every value whole,
    /// checked before anything is written.
    pub fn write(&mut self, t_s: f64, addr: u16, words: &[u16]) -> Result<(), u8> {
        self.advance_to(t_s);
        let mut parts = Vec::new();
        let mut i = 0usize;
        while i < words.len() {
            let a = addr.checked_add(i as u16).ok_or(2u8)?;
            let v = self.value_at(a).ok_or(2u8)?;
            let w = if v.wide() {
                let hi = *words.get(i + 1).ok_or(2u8)?;
                i += 2;
                v.with_words([words[i - 2], hi])
            } else {
                i += 1;
                Value::U(words[i - 1])
            };
            self.check_write(a, &w)?;
            parts.push((a, w));
        }
        let mut after = self.alarms.clone();
        for (a, v) in &parts {
            match (self.alarm_of(*a), v) {
                (Some((n, 4)), Value::F(c)) => after[n].high_c = *c,
                (Some((n, 6)), Value::F(c)) => after[n].low_c = *c,
                _ => {}
            }
        }
        if after.iter().any(|a| a.high_c <= a.low_c) {
            return Err(3);
        }
        for (a, v) in parts {
            self.apply_write(a, v);
        }
        Ok(())
    }

    fn check_write(&self, addr: u16, v: &Value) -> Result<(), u8> {
        let in_range = |c: f32| {
            c.is_finite()
                && (self.config.range_low_c as f32..=self.config.range_high_c as f32).contains(&c)
        };
        let ok = match (addr, v) {
            (loop1::CONTROL_MODE, Value::U(m)) => {
                [enums::AUTO, enums::MANUAL, enums::OFF].contains(m)
            }
            (loop1::SET_POINT, Value::F(c)) => in_range(*c),
            (loop1::RAMP_ACTION, Value::U(m)) => {
                [enums::OFF, enums::STARTUP, enums::SET_POINT, enums::BOTH].contains(m)
            }
            (loop1::RAMP_SCALE, Value::U(m)) => [enums::MINUTES, enums::HOURS].contains(m),
            (loop1::RAMP_RATE, Value::F(r)) => r.is_finite() && (0.0..=99_999.0).contains(r),
            (profile::ACTION, Value::U(m)) => {
                [enums::PAUSE, enums::TERMINATE, enums::NONE].contains(m)
            }
            _ => match self.alarm_of(addr) {
                Some((_, 0)) => {
                    matches!(v, Value::U(k) if [enums::OFF, enums::PROCESS_ALARM, enums::DEVIATION_ALARM].contains(k))
                }
                Some((_, 4 | 6)) => matches!(v, Value::F(c) if c.is_finite()),
                _ => return Err(2),
            },
        };
        if ok { Ok(()) } else { Err(3) }
    }

    fn apply_write(&mut self, addr: u16, v: Value) {
        match (addr, v) {
            (loop1::CONTROL_MODE, Value::U(m)) => {
                if m != enums::AUTO {
                    self.ramp = None;
                }
                self.control_mode = m;
            }
            (loop1::SET_POINT, Value::F(c)) => {
                let ramps = [enums::SET_POINT, enums::BOTH].contains(&self.ramp_action);
                self.ramp = (ramps && self.ramp_rate > 0.0).then(|| {
                    let per_s = if self.ramp_scale == enums::HOURS {
                        3600.0
                    } else {
                        60.0
                    };
                    Ramp {
                        t0_s: self.now_s,
                        from_c: self.plant.air_c,
                        rate_c_per_s: self.ramp_rate as f64 / per_s,
                    }
                });
                self.set_point_c = c;
            }
            (loop1::RAMP_ACTION, Value::U(m)) => self.ramp_action = m,
            (loop1::RAMP_SCALE, Value::U(m)) => self.ramp_scale = m,
            (loop1::RAMP_RATE, Value::F(r)) => self.ramp_rate = r,
            (profile::ACTION, Value::U(m)) => {
                if m == enums::TERMINATE && self.profile_state == enums::RUNNING {
                    self.profile_state = enums::TERMINATED;
                }
            }
            (a, v) => {
                if let Some((n, off)) = self.alarm_of(a) {
                    let al = &mut self.alarms[n];
                    match (off, v) {
                        (0, Value::U(k)) => al.kind = k,
                        (4, Value::F(c)) => al.high_c = c,
                        (6, Value::F(c)) => al.low_c = c,
                        _ => {}
                    }
                }
            }
        }
    }

    /// Start a profile (the simulator stores none: for the tests of a
    /// chamber left running one at the panel).
    pub fn start_profile_at_panel(&mut self) {
        self.profile_state = enums::RUNNING;
        self.control_mode = enums::AUTO;
    }
}

/// A register's value by its type.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Value {
    U(u16),
    I(i32),
    F(f32),
}

impl Value {
    fn wide(&self) -> bool {
        !matches!(self, Value::U(_))
    }
    fn words(&self) -> [u16; 2] {
        match *self {
            Value::U(w) => [w, 0],
            Value::I(v) => reg::i32_words(v),
            Value::F(v) => reg::f32_words(v),
        }
    }
    fn with_words(&self, w: [u16; 2]) -> Value {
        match self {
            Value::U(_) => Value::U(w[0]),
            Value::I(_) => Value::I(reg::words_i32(w)),
            Value::F(_) => Value::F(reg::words_f32(w)),
        }
    }
}

impl Controlled for F4tController {
    fn now_s(&self) -> f64 {
        self.now_s
    }
    fn set_now_s(&mut self, t_s: f64) {
        self.now_s = t_s;
    }
    fn plant_mut(&mut self) -> &mut Plant {
        &mut self.plant
    }
    fn control_setpoint_c(&self) -> Option<f64> {
        self.controlling().then(|| self.closed_loop_sp_c())
    }
    fn schedule_mut(&mut self) -> (&mut AlarmsAt, &mut DoorWindows) {
        (&mut self.faults.alarms, &mut self.faults.door_open)
    }
    fn raise_alarm(&mut self, code: u16) {
        F4tController::raise_alarm(self, code);
    }
    fn set_door(&mut self, open: bool) {
        F4tController::set_door(self, open);
    }
    fn check_limits(&mut self) {
        self.check_alarms();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::chamber::f4t::F4tConfig;

    fn f(w: &[u16]) -> f64 {
        reg::words_f32([w[0], w[1]]) as f64
    }

    #[test]
    fn the_registers_read_and_write_as_the_map_says() {
        let mut c = F4tController::new(F4tConfig::standard());
        let id = c.read(0.0, 0, 10).unwrap();
        assert_eq!(reg::words_i32([id[0], id[1]]), 124);
        let pn = c.read(0.0, 16, 15).unwrap();
        assert!(reg::words_text(&pn).starts_with("F4T"));
        assert_eq!(c.read(0.0, reg::UNITS, 1).unwrap(), [enums::C]);
        assert_eq!(f(&c.read(0.0, loop1::PROCESS_VALUE, 2).unwrap()), 23.0);
        // A write that covers half a float, or a read-only register.
        assert_eq!(c.write(0.0, loop1::SET_POINT, &[0]), Err(2));
        assert_eq!(
            c.write(0.0, loop1::PROCESS_VALUE, &reg::f32_words(1.0)),
            Err(2)
        );
        assert_eq!(c.read(0.0, 2784, 2), Err(2));
        // Out of range, and an enumeration value the parameter lacks.
        assert_eq!(
            c.write(0.0, loop1::SET_POINT, &reg::f32_words(200.0)),
            Err(3)
        );
        assert_eq!(c.write(0.0, loop1::CONTROL_MODE, &[63]), Err(3));
        c.write(0.0, loop1::SET_POINT, &reg::f32_words(40.0))
            .unwrap();
        c.write(0.0, loop1::CONTROL_MODE, &[enums::AUTO]).unwrap();
        c.advance_to(3600.0);
        assert!((c.air_c() - 40.0).abs() < 1e-3);
        assert_eq!(c.read(3600.0, alarm::STATE, 1).unwrap(), [enums::NONE]);
    }

    #[test]
    fn a_manual_ramp_moves_the_closed_loop_set_point_at_the_rate() {
        let mut c = F4tController::new(F4tConfig::standard());
        c.write(0.0, loop1::RAMP_ACTION, &[enums::SET_POINT])
            .unwrap();
        c.write(0.0, loop1::RAMP_SCALE, &[enums::MINUTES]).unwrap();
        c.write(0.0, loop1::RAMP_RATE, &reg::f32_words(0.5))
            .unwrap();
        c.write(0.0, loop1::SET_POINT, &reg::f32_words(33.0))
            .unwrap();
        c.write(0.0, loop1::CONTROL_MODE, &[enums::AUTO]).unwrap();
        c.advance_to(600.0);
        assert!((c.closed_loop_sp_c() - 28.0).abs() < 1e-6);
        // The air follows a tau behind.
        assert!(
            (c.air_c() - (28.0 - 0.5 / 60.0 * 90.0)).abs() < 0.05,
            "{}",
            c.air_c()
        );
        c.advance_to(1300.0);
        assert_eq!(c.closed_loop_sp_c(), 33.0);
        assert!(c.ramp.is_none());
    }

    #[test]
    fn alarms_follow_the_air_and_a_limit_trip_stops_control() {
        let mut c = F4tController::new(F4tConfig::standard());
        let hi_lo = [reg::f32_words(30.0), reg::f32_words(10.0)].concat();
        let swapped = [reg::f32_words(10.0), reg::f32_words(30.0)].concat();
        assert_eq!(c.write(0.0, alarm::HIGH_SET_POINT, &swapped), Err(3));
        c.write(0.0, alarm::HIGH_SET_POINT, &hi_lo).unwrap();
        c.write(0.0, loop1::SET_POINT, &reg::f32_words(40.0))
            .unwrap();
        c.write(0.0, loop1::CONTROL_MODE, &[enums::AUTO]).unwrap();
        c.advance_to(600.0);
        assert_eq!(c.active_alarms(), [1]);
        assert_eq!(c.read(600.0, alarm::STATE, 1).unwrap(), [enums::ALARM_HIGH]);
        c.raise_alarm(alarm_code::LIMIT_BASE + 5);
        assert!(!c.controlling());
        assert_eq!(c.active_alarms(), [1, 25]);
        c.clear_alarms();
        assert!(c.controlling());
    }
}
