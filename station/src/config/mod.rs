//! `station.toml`: the station's configuration. Strict (unknown fields are
//! errors), versioned (`config_version = 1`), every field documented with its
//! default in [`DEFAULT_TOML`] (what `station init` writes).
//!
//! | module | owns |
//! |---|---|
//! | `station` | [`StationConfig`]: the whole file, loading it (version first, then `plan_file`) and checking it |
//! | `parse` | strict TOML reading: [`parse_toml`], [`ConfigError`] naming the file, line and field |
//! | `builtin` | [`DEFAULT_TOML`] and [`StationConfig::builtin`] |
//! | `turntable` | `[turntable]`: [`TurntableConfig`], [`TableModel`] |
//! | `chamber` | `[chamber]`: [`ChamberConfig`], [`ChamberMake`], [`DoorInput`], [`SoakCriteria`] |
//! | `thermal` | the thermal plan checked against `[chamber]` ([`StationConfig::thermal_steps`]) |
//! | `board` | `[array]`, `[[board]]`, `[simulator]`: the boards and the simulated chips |
//! | `quality` | `[quality]`: the per-step data limits |
//! | `output` | `[output]`, `[database]`: where results go |
//!
//! The section modules import nothing from each other or from `station`:
//! each owns its fields, defaults and range checks; `station` composes them.
//!
//! Must not: open devices, read the command line or write anything
//! (`station init` writes [`DEFAULT_TOML`]).

mod board;
mod builtin;
mod chamber;
mod output;
mod parse;
mod quality;
mod station;
mod thermal;
mod turntable;

pub use board::{ArraySettings, BoardPort, SimulatorConfig};
pub use builtin::DEFAULT_TOML;
pub use chamber::{ChamberConfig, ChamberMake, DoorInput, SoakCriteria};
pub use output::{DatabaseConfig, OutputConfig};
pub use parse::{ConfigError, parse_toml};
pub use quality::QualityLimits;
pub use station::{CONFIG_VERSION, StationConfig, load_plan_file};
pub use turntable::{TableModel, TurntableConfig};

#[cfg(test)]
mod tests;
