//! Faults survived (written after the drivers land).
