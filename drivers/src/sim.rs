//! What the simulated table and the simulated boards share.
//!
//! Simulators run on `tokio::time`: in tests (paused clock) a 30-minute plan
//! runs in seconds; served over pseudo-terminals they run in real time.
//! Every simulator is seeded and deterministic and exposes its ground truth.

use procedures::kinematics::TableState;
use std::sync::{Arc, Mutex};
use tokio::time::Instant;

/// The table's true motion, as the physics sees it (not as reported).
pub trait MotionSource: Send + Sync {
    /// Exact axis angles, rates and accelerations at `t` (any t from a little
    /// in the past up to now; the table keeps a short history).
    fn state_at(&self, t: Instant) -> TableState;
}

/// A table that never moves (for board-only tests).
pub struct StaticMotion(pub TableState);

impl MotionSource for StaticMotion {
    fn state_at(&self, _t: Instant) -> TableState {
        self.0
    }
}

/// The SYNC OUT -> SYNC IN wire: the table records each pulse's instant,
/// every board reads them.
#[derive(Clone, Default)]
pub struct SyncLine {
    pulses: Arc<Mutex<Vec<Instant>>>,
}

impl SyncLine {
    pub fn new() -> Self {
        Self::default()
    }
    /// The table emits a pulse at `t`.
    pub fn pulse(&self, t: Instant) {
        self.pulses.lock().expect("sync line poisoned").push(t);
    }
    /// Pulses in (after, until], in order.
    pub fn pulses_between(&self, after: Instant, until: Instant) -> Vec<Instant> {
        self.pulses
            .lock()
            .expect("sync line poisoned")
            .iter()
            .copied()
            .filter(|t| *t > after && *t <= until)
            .collect()
    }
}
