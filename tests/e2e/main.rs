//! End-to-end tests of the whole station against simulated devices: the
//! in-process rig on tokio's paused clock (a 30-minute plan in seconds), real
//! pseudo-terminals with `station sim` in another process, and the terminal
//! UI inside tmux.

mod acutrol;
mod bad_input;
mod calibration;
mod chamber;
mod db;
mod f4t;
mod faults;
mod makes;
mod motion;
mod offline;
mod plan_resume;
mod pty;
mod support;
mod thermal;
mod thermal_faults;
mod tui;
