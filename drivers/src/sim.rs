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

// ---------------------------------------------------------------- table simulators

/// What every simulated table controller offers the shared parts: its own
/// time and its exact motion. The make-specific part (its wire syntax, its
/// modes and faults) stays in the make's module.
pub trait TableController: Send + 'static {
    /// Controller time the state has been brought up to, s since power-up.
    fn now_s(&self) -> f64;
    /// Run the servo (profiles, scheduled faults) up to `t_s`.
    fn advance_to(&mut self, t_s: f64);
    /// Exact motion at `t_s` (a little in the past up to now).
    fn state_at(&self, t_s: f64) -> TableState;
}

struct ClockShared<C> {
    ctl: Mutex<C>,
    /// The simulated power-up instant (controller time 0).
    base: Instant,
    sync: SyncLine,
    /// Wakes the serving task when a knob or the ground truth changed
    /// something that must go out now.
    wake: tokio::sync::Notify,
}

/// A simulated table controller on `tokio::time`: controller time 0 at
/// power-up, its SYNC line, and a wake-up for whatever serves it. Cheap to
/// clone; the ground truth for the board simulators ([`MotionSource`]).
pub struct SimClock<C> {
    inner: Arc<ClockShared<C>>,
}

impl<C> Clone for SimClock<C> {
    fn clone(&self) -> Self {
        SimClock {
            inner: self.inner.clone(),
        }
    }
}

impl<C: TableController> SimClock<C> {
    /// Power `ctl` up now, pulsing `sync`.
    pub fn new(ctl: C, sync: SyncLine) -> Self {
        SimClock {
            inner: Arc::new(ClockShared {
                ctl: Mutex::new(ctl),
                base: Instant::now(),
                sync,
                wake: tokio::sync::Notify::new(),
            }),
        }
    }

    pub fn lock(&self) -> std::sync::MutexGuard<'_, C> {
        self.inner
            .ctl
            .lock()
            .expect("simulated controller poisoned")
    }

    /// Controller time of instant `t`, s.
    pub fn t_of(&self, t: Instant) -> f64 {
        t.saturating_duration_since(self.inner.base).as_secs_f64()
    }

    /// Controller time now, s since the simulated power-up.
    pub fn now_s(&self) -> f64 {
        self.t_of(Instant::now())
    }

    /// The instant of controller time `t_s`.
    pub fn instant_of(&self, t_s: f64) -> Instant {
        self.inner.base + std::time::Duration::from_secs_f64(t_s.max(0.0))
    }

    /// The simulated power-up instant (controller time 0).
    pub fn power_up(&self) -> Instant {
        self.inner.base
    }

    /// The SYNC OUT line.
    pub fn sync_line(&self) -> SyncLine {
        self.inner.sync.clone()
    }

    /// Put pulses at controller times `ts` on the SYNC line.
    pub fn pulse_at(&self, ts: impl IntoIterator<Item = f64>) {
        for t in ts {
            self.inner.sync.pulse(self.instant_of(t));
        }
    }

    /// Run `f` on the controller brought up to now (never before its own
    /// time: a caller outside the simulated clock's runtime sees another
    /// clock), then wake the server so that whatever `f` caused goes out.
    pub fn with<R>(&self, f: impl FnOnce(&mut C, f64) -> R) -> R {
        let now = self.now_s();
        let r = {
            let mut c = self.lock();
            let t = now.max(c.now_s());
            c.advance_to(t);
            f(&mut c, t)
        };
        self.wake();
        r
    }

    /// Wake the serving task.
    pub fn wake(&self) {
        self.inner.wake.notify_one();
    }

    /// Wait until woken.
    pub async fn woken(&self) {
        self.inner.wake.notified().await
    }
}

impl<C: TableController> MotionSource for SimClock<C> {
    /// Exact motion at `t`; anything due before `t` (a fault mid-rotation)
    /// happens before it is answered. Instants after now are now's plan
    /// extrapolated.
    fn state_at(&self, t: Instant) -> TableState {
        let t_s = self.t_of(t);
        let now_s = self.now_s();
        let mut c = self.lock();
        if t_s.min(now_s) > c.now_s() {
            c.advance_to(t_s.min(now_s));
            drop(c);
            self.wake();
            return self.lock().state_at(t_s);
        }
        c.state_at(t_s)
    }
}

/// Listen on 127.0.0.1 (`port` 0: any free port) and serve one host
/// connection after the other with `serve`. Returns the address and the task.
pub async fn serve_tcp_local<F, Fut>(
    port: u16,
    serve: F,
) -> Result<(std::net::SocketAddr, tokio::task::JoinHandle<()>), procedures::device::DeviceError>
where
    F: Fn(tokio::net::TcpStream) -> Fut + Send + 'static,
    Fut: std::future::Future + Send,
{
    let io = |detail: String| procedures::device::DeviceError::Io {
        port: format!("127.0.0.1:{port}"),
        detail,
    };
    let l = tokio::net::TcpListener::bind(("127.0.0.1", port))
        .await
        .map_err(|e| io(format!("cannot listen: {e}")))?;
    let addr = l.local_addr().map_err(|e| io(e.to_string()))?;
    let task = tokio::spawn(async move {
        while let Ok((s, _)) = l.accept().await {
            let _ = s.set_nodelay(true);
            let _ = serve(s).await;
        }
    });
    Ok((addr, task))
}

/// What a simulated device's link knobs say at controller time `now_ms`:
/// hang up now, or serve (silently once `go_silent_at_ms` has passed) until
/// the next knob is due. The knobs are times in controller ms; `instant_of`
/// turns a controller time (s) into the tokio instant it falls on.
pub enum LinkKnobs {
    /// `hang_up_at_ms` has come: close the connection (the knob is spent).
    HangUp,
    /// Go on serving: `silent` drops every host line unanswered; `next` is
    /// when a knob still to come is due (an hour ahead when none is).
    Serve { silent: bool, next: Instant },
}

impl LinkKnobs {
    pub fn at(
        now_ms: u64,
        hang_up_at_ms: Option<u64>,
        go_silent_at_ms: Option<u64>,
        instant_of: impl Fn(f64) -> Instant,
    ) -> Self {
        if hang_up_at_ms.is_some_and(|t| t <= now_ms) {
            return LinkKnobs::HangUp;
        }
        let next = [hang_up_at_ms, go_silent_at_ms]
            .into_iter()
            .flatten()
            .filter(|t| *t > now_ms)
            .min()
            .map(|ms| instant_of(ms as f64 / 1000.0))
            .unwrap_or_else(|| Instant::now() + std::time::Duration::from_secs(3600));
        LinkKnobs::Serve {
            silent: go_silent_at_ms.is_some_and(|t| t <= now_ms),
            next,
        }
    }
}
