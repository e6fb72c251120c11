//! `station init`: write the documented default configuration.
//!
//! Owns: refusing to overwrite without `--force`. Must not: validate or
//! interpret the configuration (the config layer does).

use crate::config::DEFAULT_TOML;
use anyhow::{Result, bail};
use std::path::Path;

/// `station init [<path>] [--force]`.
pub fn cmd_init(path: &Path, force: bool) -> Result<()> {
    if path.exists() && !force {
        bail!(
            "'{}' exists; not overwriting it (use --force to replace it)",
            path.display()
        );
    }
    crate::session::rundir::write_atomic(path, DEFAULT_TOML.as_bytes())?;
    println!("wrote {}", path.display());
    Ok(())
}
