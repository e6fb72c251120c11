//! Exit codes and error printing, at the bottom of the crate: every layer
//! may use them.
//!
//! Owns: the process exit codes of the commands and the way an error chain
//! is printed for people. Must not: know any command, device or screen.

/// Exit codes of `station run`.
pub const EXIT_PASS: i32 = 0;
pub const EXIT_FAIL: i32 = 1;
pub const EXIT_ERROR: i32 = 2;

/// Print an error with its cause chain and the hint, the way people read it.
pub fn print_error(e: &anyhow::Error) {
    eprintln!("error: {e}");
    for cause in e.chain().skip(1) {
        eprintln!("  caused by: {cause}");
    }
}
