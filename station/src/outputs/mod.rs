//! The outputs: consumers of the session's one event stream. The headless
//! printer writes one JSON line per event; the terminal UI draws screens.
//!
//! Owns: what people and automation see of a run. Must not: decide anything
//! about the run; the only ways back into the session are its commands
//! (confirm, abort, quit, the operator's answers), through the
//! [`crate::session::engine::StopControl`] and the confirmation channel.

pub mod headless;
pub mod tui;
