//! The shell every make's simulated chamber controller is served in:
//! [`ChamberSim`] (built from the make's configuration, served on any byte
//! stream in a task or on a localhost TCP port) and [`ChamberHandle`] (its
//! ground truth and its knobs), over the shared [`SimCell`] on tokio's
//! clock. `P300Sim` / `P300Handle` and `F4tSim` / `F4tHandle` are this
//! shell over their controllers.
//!
//! Must not: know a controller's command set, registers or wire (each
//! make's [`SimController::serve`]), or hold the thermal physics
//! ([`super::plant`]).

use super::plant::{Controlled, Plant, SimCell};
use crate::sim::LinkKnobs;
use procedures::device::DeviceError;
use std::future::Future;
use std::net::SocketAddr;
use tokio::io::{AsyncRead, AsyncWrite};
use tokio::time::Instant;

/// A make's simulated controller, as the shell serves it.
pub trait SimController: Controlled + Send + Sized + 'static {
    /// The simulated chamber as built.
    type Config;
    /// Its fault knobs.
    type Faults;
    /// How a served connection ended.
    type End: Send + 'static;
    fn build(config: Self::Config) -> Self;
    fn plant(&self) -> &Plant;
    /// True while the chamber heats or cools to a set point.
    fn controlling(&self) -> bool;
    /// The operator clears the latched alarms at the panel.
    fn clear_alarms(&mut self);
    fn faults_mut(&mut self) -> &mut Self::Faults;
    /// The link knobs: close the connection at, and go silent from,
    /// controller time ms.
    fn link_knobs_mut(&mut self) -> (&mut Option<u64>, &mut Option<u64>);
    /// Answer the host on `stream` until it closes or a knob hangs up.
    fn serve<S>(
        h: ChamberHandle<Self>,
        stream: S,
    ) -> impl Future<Output = std::io::Result<Self::End>> + Send
    where
        S: AsyncRead + AsyncWrite + Send + Unpin + 'static;
}

/// A handle on a running simulated chamber: its ground truth and its knobs.
pub struct ChamberHandle<C> {
    pub(crate) cell: SimCell<C>,
}

impl<C> Clone for ChamberHandle<C> {
    fn clone(&self) -> Self {
        ChamberHandle {
            cell: self.cell.clone(),
        }
    }
}

impl<C: SimController> ChamberHandle<C> {
    /// Controller time now, s.
    pub fn now_s(&self) -> f64 {
        self.cell.now_s()
    }
    /// The tokio instant controller time `t_s` falls on.
    pub fn instant_of(&self, t_s: f64) -> Instant {
        self.cell.instant_of(t_s)
    }
    /// Run `f` on the controller brought up to now.
    pub fn with<R>(&self, f: impl FnOnce(&mut C) -> R) -> R {
        self.cell.with(f)
    }
    /// True air temperature now, degC.
    pub fn air_c(&self) -> f64 {
        self.with(|c| c.plant().air_c)
    }
    /// True board temperature now, degC (what the chips' sensors see).
    pub fn board_c(&self) -> f64 {
        self.with(|c| c.plant().board_c)
    }
    /// True board temperature at `t` (not before the controller's now),
    /// degC. Wakes no one.
    pub fn board_c_at(&self, t: Instant) -> f64 {
        self.cell.board_c_at(t)
    }
    /// The board simulator's temperature source: this chamber's board.
    pub fn board_temperature(&self) -> crate::array::sim::ExternalTemperature {
        self.cell.board_temperature()
    }
    /// Raise alarm `code` (the make's codes).
    pub fn raise_alarm(&self, code: u16) {
        self.with(|c| c.raise_alarm(code));
    }
    pub fn clear_alarms(&self) {
        self.with(|c| c.clear_alarms());
    }
    pub fn open_door(&self) {
        self.with(|c| c.set_door(true));
    }
    pub fn close_door(&self) {
        self.with(|c| c.set_door(false));
    }
    pub fn knobs(&self, f: impl FnOnce(&mut C::Faults)) {
        self.with(|c| f(c.faults_mut()));
    }
    /// Close the connection now.
    pub fn hang_up(&self) {
        let ms = (self.now_s() * 1000.0) as u64;
        self.with(|c| *c.link_knobs_mut().0 = Some(ms));
    }
    /// Stop answering now, without closing.
    pub fn go_silent(&self) {
        let ms = (self.now_s() * 1000.0) as u64;
        self.with(|c| *c.link_knobs_mut().1 = Some(ms));
    }
    /// Safe: not heating or cooling to anything but the room.
    pub fn safe(&self) -> bool {
        self.with(|c| !c.controlling())
    }

    /// What the link knobs say now; a hang-up is spent by saying so.
    pub(crate) fn link_now(&self) -> LinkKnobs {
        let now_ms = (self.now_s() * 1000.0) as u64;
        let mut c = self.cell.lock();
        let (hang, silent) = c.link_knobs_mut();
        let knobs = LinkKnobs::at(now_ms, *hang, *silent, |t| self.cell.instant_of(t));
        if matches!(knobs, LinkKnobs::HangUp) {
            *hang = None;
        }
        knobs
    }
}

/// A simulated chamber, ready to serve.
pub struct ChamberSim<C> {
    handle: ChamberHandle<C>,
}

impl<C: SimController> ChamberSim<C> {
    pub fn new(config: C::Config) -> Self {
        ChamberSim {
            handle: ChamberHandle {
                cell: SimCell::new(C::build(config)),
            },
        }
    }

    pub fn handle(&self) -> ChamberHandle<C> {
        self.handle.clone()
    }

    /// Serve one stream in a task (in-process: a `tokio::io::duplex` pair).
    pub fn spawn<S>(&self, stream: S) -> tokio::task::JoinHandle<std::io::Result<C::End>>
    where
        S: AsyncRead + AsyncWrite + Send + Unpin + 'static,
    {
        tokio::spawn(C::serve(self.handle.clone(), stream))
    }

    /// Listen on 127.0.0.1 (`port` 0: any free port) and serve one host
    /// connection after the other, as a controller's network port (or a
    /// serial-to-Ethernet adapter) does.
    pub async fn serve_tcp(
        &self,
        port: u16,
    ) -> Result<(SocketAddr, tokio::task::JoinHandle<()>), DeviceError> {
        let h = self.handle.clone();
        crate::sim::serve_tcp_local(port, move |s| C::serve(h.clone(), s)).await
    }
}

/// Write one reply whole, or (the split-replies knob) in 1-byte segments,
/// yielding between them so the host reads each on its own.
pub(crate) async fn write_reply<W: AsyncWrite + Unpin>(
    wr: &mut W,
    bytes: &[u8],
    split: bool,
) -> std::io::Result<()> {
    use tokio::io::AsyncWriteExt;
    if split {
        for b in bytes {
            wr.write_all(&[*b]).await?;
            wr.flush().await?;
            tokio::task::yield_now().await;
        }
    } else {
        wr.write_all(bytes).await?;
    }
    wr.flush().await
}
