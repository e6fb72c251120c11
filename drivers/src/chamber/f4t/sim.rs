//! The simulated Watlow F4T served over Modbus TCP: [`F4tSim`] /
//! [`F4tHandle`] (the shared [`crate::chamber::served`] shell over the
//! [`F4tController`] state machine), its Modbus TCP server on any byte
//! stream (in-process: a `tokio::io::duplex` pair) or a TCP port on
//! localhost, on tokio's clock (the paused, accelerated clock of
//! the tests and simulated runs, or real time under `station sim`), with
//! fault knobs ([`F4tFaults`]).
//!
//! Must not: hold the register semantics (`controller.rs`) or the physics
//! (the shared [`crate::chamber::plant`]).
//!
//! The server frames Modbus TCP itself (the MBAP header, functions 3, 6 and
//! 16) rather than through the client crate's server: the knobs answer
//! late, not at all, with bytes that are not Modbus, with a short read,
//! split into 1-byte segments, hang up and go silent, which a server
//! built on well-formed responses cannot do.

use super::config::{F4tConfig, F4tFaults};
use super::controller::F4tController;
use crate::chamber::plant::Plant;
use crate::chamber::served::{ChamberHandle, ChamberSim, SimController};
use crate::sim::LinkKnobs;
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite};

/// How the controller answers one request PDU.
#[derive(Debug, Clone, PartialEq)]
pub enum Answer {
    Pdu(Vec<u8>),
    Nothing,
    Garbage,
}

impl F4tController {
    /// Answer one request PDU received at `t_s`; the second value is the
    /// extra delay a knob asks for, ms.
    pub fn handle_pdu(&mut self, t_s: f64, pdu: &[u8]) -> (Answer, u64) {
        let be = |i: usize| pdu.get(i..i + 2).map(|b| u16::from_be_bytes([b[0], b[1]]));
        let fc = pdu.first().copied().unwrap_or(0);
        let (addr, n) = (be(1).unwrap_or(0), be(3).unwrap_or(1));
        let range = match fc {
            6 => addr as u32..addr as u32 + 1,
            _ => addr as u32..addr as u32 + n as u32,
        };
        let f = &mut self.faults;
        if let Some(code) = f
            .exception
            .iter_mut()
            .find_map(|(k, c)| k.hit(&range).then_some(*c))
        {
            return (Answer::Pdu(vec![fc | 0x80, code]), 0);
        }
        let delay = f
            .delay_reply
            .iter_mut()
            .filter_map(|(k, ms)| k.hit(&range).then_some(*ms))
            .sum();
        let short = f.short_reply.iter_mut().any(|k| k.hit(&range));
        let reply = match fc {
            3 if pdu.len() == 5 => self.read(t_s, addr, n).map(|w| {
                let w = if short { &w[..w.len() - 1] } else { &w[..] };
                let mut out = vec![3, (w.len() * 2) as u8];
                out.extend(w.iter().flat_map(|x| x.to_be_bytes()));
                out
            }),
            6 if pdu.len() == 5 => self.write(t_s, addr, &[n]).map(|()| pdu.to_vec()),
            16 if pdu.len() >= 6 && pdu.len() == 6 + pdu[5] as usize && pdu[5] as u16 == 2 * n => {
                let words: Vec<u16> = (0..n as usize).filter_map(|i| be(6 + 2 * i)).collect();
                self.write(t_s, addr, &words).map(|()| pdu[..5].to_vec())
            }
            3 | 6 | 16 => Err(3),
            _ => Err(1),
        };
        let pdu = reply.unwrap_or_else(|code| vec![fc | 0x80, code]);
        let f = &mut self.faults;
        let answer = if f.drop_reply.iter_mut().any(|k| k.hit(&range)) {
            Answer::Nothing
        } else if f.garbage_reply.iter_mut().any(|k| k.hit(&range)) {
            Answer::Garbage
        } else {
            Answer::Pdu(pdu)
        };
        (answer, delay)
    }
}

/// A handle on the running simulator: its ground truth and its knobs.
pub type F4tHandle = ChamberHandle<F4tController>;
/// The simulated chamber, ready to serve (on a stream, or a localhost TCP
/// port as the controller's Ethernet port does).
pub type F4tSim = ChamberSim<F4tController>;

impl F4tHandle {
    /// Loop 1's control mode in force ([`super::registers::enums::AUTO`], `MANUAL`, `OFF`).
    pub fn control_mode(&self) -> u16 {
        self.with(|c| c.control_mode())
    }
    /// The active alarms by the station's codes.
    pub fn alarms(&self) -> Vec<u16> {
        self.with(|c| c.active_alarms())
    }
}

/// How a served connection ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ServeEnd {
    HostClosed,
    HungUp,
    /// The host sent bytes that are not Modbus TCP: the server closes.
    NotModbus,
}

impl SimController for F4tController {
    type Config = F4tConfig;
    type Faults = F4tFaults;
    type End = ServeEnd;
    fn build(config: F4tConfig) -> Self {
        F4tController::new(config)
    }
    fn plant(&self) -> &Plant {
        F4tController::plant(self)
    }
    fn controlling(&self) -> bool {
        F4tController::controlling(self)
    }
    fn clear_alarms(&mut self) {
        F4tController::clear_alarms(self);
    }
    fn faults_mut(&mut self) -> &mut F4tFaults {
        &mut self.faults
    }
    fn link_knobs_mut(&mut self) -> (&mut Option<u64>, &mut Option<u64>) {
        (
            &mut self.faults.hang_up_at_ms,
            &mut self.faults.go_silent_at_ms,
        )
    }
    fn serve<S>(
        h: F4tHandle,
        stream: S,
    ) -> impl std::future::Future<Output = std::io::Result<ServeEnd>> + Send
    where
        S: AsyncRead + AsyncWrite + Send + Unpin + 'static,
    {
        serve(h, stream)
    }
}

/// The next complete request frame in `buf`: `(transaction id, unit, PDU)`,
/// taken out of it; `Err` when the bytes are not Modbus TCP.
fn take_frame(buf: &mut Vec<u8>) -> Result<Option<(u16, u8, Vec<u8>)>, ()> {
    if buf.len() < 7 {
        return Ok(None);
    }
    let pid = u16::from_be_bytes([buf[2], buf[3]]);
    let len = u16::from_be_bytes([buf[4], buf[5]]) as usize;
    if pid != 0 || !(2..=254).contains(&len) {
        return Err(());
    }
    if buf.len() < 6 + len {
        return Ok(None);
    }
    let frame: Vec<u8> = buf.drain(..6 + len).collect();
    Ok(Some((
        u16::from_be_bytes([frame[0], frame[1]]),
        frame[6],
        frame[7..].to_vec(),
    )))
}

/// Answer the host on `stream` until it closes or a knob hangs up.
async fn serve<S>(h: F4tHandle, stream: S) -> std::io::Result<ServeEnd>
where
    S: AsyncRead + AsyncWrite + Unpin,
{
    let (mut rd, mut wr) = tokio::io::split(stream);
    let mut pending: Vec<u8> = Vec::new();
    let mut buf = vec![0u8; 1024];
    let latency = Duration::from_millis(h.cell.lock().config().reply_latency_ms);
    loop {
        let (silent, next_knob) = match h.link_now() {
            LinkKnobs::HangUp => return Ok(ServeEnd::HungUp),
            LinkKnobs::Serve { silent, next } => (silent, next),
        };
        tokio::select! {
            r = rd.read(&mut buf) => {
                let n = r?;
                if n == 0 {
                    return Ok(ServeEnd::HostClosed);
                }
                if silent {
                    continue;
                }
                pending.extend_from_slice(&buf[..n]);
                loop {
                    let (tid, unit, pdu) = match take_frame(&mut pending) {
                        Err(()) => return Ok(ServeEnd::NotModbus),
                        Ok(None) => break,
                        Ok(Some(f)) => f,
                    };
                    let now = h.now_s();
                    let (ans, delay) = h.cell.lock().handle_pdu(now, &pdu);
                    tokio::time::sleep(latency + Duration::from_millis(delay)).await;
                    write_answer(&h, &mut wr, tid, unit, ans).await?;
                }
            }
            _ = tokio::time::sleep_until(next_knob) => {}
            _ = h.cell.changed() => {}
        }
    }
}

async fn write_answer<W: AsyncWrite + Unpin>(
    h: &F4tHandle,
    wr: &mut W,
    tid: u16,
    unit: u8,
    ans: Answer,
) -> std::io::Result<()> {
    let bytes = match ans {
        Answer::Nothing => return Ok(()),
        // A header whose protocol id is not 0, with a short length: the
        // client's decoder meets it at once.
        Answer::Garbage => b"\x13\x37\xff\xfe\x00\x03\x01\x99\x00".to_vec(),
        Answer::Pdu(pdu) => {
            let mut v = Vec::with_capacity(7 + pdu.len());
            v.extend(tid.to_be_bytes());
            v.extend([0, 0]);
            v.extend((pdu.len() as u16 + 1).to_be_bytes());
            v.push(unit);
            v.extend(pdu);
            v
        }
    };
    let split = h.cell.lock().faults.split_replies;
    crate::chamber::served::write_reply(wr, &bytes, split).await
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::chamber::f4t::registers::enums;

    #[test]
    fn frames_are_taken_whole_and_non_modbus_bytes_refused() {
        let mut b = vec![0, 7, 0, 0, 0, 6, 1, 3, 0x0A, 0xFE, 0];
        assert_eq!(take_frame(&mut b), Ok(None));
        b.push(2);
        b.extend([0, 8]);
        assert_eq!(
            take_frame(&mut b),
            Ok(Some((7, 1, vec![3, 0x0A, 0xFE, 0, 2])))
        );
        assert_eq!(b, [0, 8]);
        let mut ascii = b"TEMP?\r\n".to_vec();
        assert_eq!(take_frame(&mut ascii), Err(()));
    }

    #[test]
    fn requests_are_answered_as_modbus_pdus() {
        let mut c = F4tController::new(F4tConfig::standard());
        let (a, _) = c.handle_pdu(0.0, &[3, 0x1A, 0x4A, 0, 1]);
        assert_eq!(a, Answer::Pdu(vec![3, 2, 0, enums::C as u8]));
        let (a, _) = c.handle_pdu(0.0, &[6, 0x0A, 0xAA, 0, 10]);
        assert_eq!(a, Answer::Pdu(vec![6, 0x0A, 0xAA, 0, 10]));
        let (a, _) = c.handle_pdu(0.0, &[4, 0, 0, 0, 1]);
        assert_eq!(a, Answer::Pdu(vec![0x84, 1]));
        let (a, _) = c.handle_pdu(0.0, &[16, 0x0A, 0xDE, 0, 2, 3, 0, 0, 0]);
        assert_eq!(a, Answer::Pdu(vec![0x90, 3]));
    }
}
