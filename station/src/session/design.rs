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

/// The design context of a configuration: its table, site, gyro range and
/// output rate, the ICM20602 board's noise, drift and warm-up.
pub fn context(cfg: &StationConfig) -> DesignContext {
    let table = cfg.turntable.geometry();
    let mut ctx = DesignContext::for_class(
        table.clone(),
        drivers::turntable::factory_limits(&table),
        cfg.site,
        ChipClass::Realistic,
    );
    ctx.config.rate_hz = cfg.array.rate_hz;
    ctx.config.gyro_fs_dps = cfg.array.gyro_range_dps as f64;
    ctx.limits = PlanLimits {
        table: Some(drivers::turntable::factory_limits(&table)),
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
