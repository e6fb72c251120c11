//! What the design model predicts for a configuration's plan on its table:
//! the set-up screen and the report show it beside what the run measured.
//!
//! Owns: the design context of a configuration ([`context`]) and the
//! predicted 1-sigma per parameter group ([`predicted_groups`]). Must not:
//! search for plans (`station plan design`, a command, does) or print.

use crate::config::StationConfig;
use procedures::design::{self, DesignContext, Group};
use procedures::plan::PlanLimits;
use procedures::signal::ChipClass;

/// The design context of a configuration: its table (the `[turntable]`
/// geometry, continuous or limited axes, and its `max_rate_dps` and
/// `max_acc_dps2` where configured, else the make's factory limits), site,
/// gyro range and output rate, the ICM20602 board's noise, drift and
/// warm-up. The limits' `identity` says which limits these are.
pub fn context(cfg: &StationConfig) -> DesignContext {
    let table = cfg.turntable.geometry();
    let factory = drivers::turntable::factory_limits(&table);
    let t = &cfg.turntable;
    let limits = if t.max_rate_dps.is_some() || t.max_acc_dps2.is_some() {
        let f = factory.axes.first();
        let rate = t
            .max_rate_dps
            .unwrap_or_else(|| f.map_or(0.0, |a| a.max_rate_dps));
        let acc = t
            .max_acc_dps2
            .unwrap_or_else(|| f.map_or(0.0, |a| a.max_acc_dps2));
        procedures::device::TableInfo {
            identity: format!(
                "the configured limits ([turntable] {rate} deg/s, {acc} deg/s^2{})",
                match (t.max_rate_dps, t.max_acc_dps2) {
                    (Some(_), None) => ", the acceleration the factory's",
                    (None, Some(_)) => ", the rate the factory's",
                    _ => "",
                }
            ),
            ..design::table_limits(&table, rate, acc)
        }
    } else {
        let a = factory.axes.first();
        procedures::device::TableInfo {
            identity: format!(
                "the RTC-3 factory limits ({} deg/s, {} deg/s^2; none configured in [turntable]{})",
                a.map_or(0.0, |a| a.max_rate_dps),
                a.map_or(0.0, |a| a.max_acc_dps2),
                if t.model == crate::config::TableModel::Rtc3 {
                    ""
                } else {
                    ", none known for this make: set max_rate_dps and max_acc_dps2"
                }
            ),
            ..factory
        }
    };
    let mut ctx = DesignContext::for_class(table, limits.clone(), cfg.site, ChipClass::Realistic);
    ctx.config.rate_hz = cfg.array.rate_hz;
    ctx.config.gyro_fs_dps = cfg.array.gyro_range_dps as f64;
    ctx.limits = PlanLimits {
        table: Some(limits),
        gyro_fs_dps: cfg.array.gyro_range_dps as f64,
    };
    ctx
}

/// The predicted 1-sigma of the configuration's plan on its table, per
/// group the solver estimates: (group, value in its unit, unit). Empty when
/// the plan cannot be predicted (an operator remount on a one-axis table).
pub fn predicted_groups(cfg: &StationConfig) -> Vec<(String, f64, String)> {
    match design::predict(&cfg.plan, &context(cfg)) {
        Ok(p) => Group::ALL
            .iter()
            .filter_map(|g| Some((g.name().to_string(), p.sigma(*g)?, g.unit().to_string())))
            .collect(),
        Err(_) => Vec::new(),
    }
}
