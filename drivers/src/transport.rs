//! Serial transport (in progress).
