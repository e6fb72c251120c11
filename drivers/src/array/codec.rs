//! The array link's binary frames: the CRC, the encoder and the streaming
//! [`FrameDecoder`].
//!
//! Everything here is a pure function over bytes: no I/O, no clock. The
//! decoder follows the manual's receiver rules to the letter: scan for
//! `A5 5A`, check the version, a plausible length and the CRC, and on any
//! failure skip one byte and scan again. A length is never acted on before the
//! CRC over it has passed (a corrupt length only makes the decoder wait for at
//! most one maximum-size frame before the CRC rejects it).

use procedures::device::{ChipRaw, LinkCounters, MAX_CHIPS, SampleFrame, frame_status};
use std::borrow::Cow;

/// The two sync bytes every frame starts with.
pub const SYNC: [u8; 2] = [0xA5, 0x5A];
/// The only frame version this station speaks.
pub const VERSION: u8 = 1;
/// Frame type byte of a SAMPLE frame.
pub const TYPE_SAMPLE: u8 = 0x01;
/// Frame type byte of a REPLY frame.
pub const TYPE_REPLY: u8 = 0x02;
/// Sync, version, type and the 2-byte length.
pub const HEADER_LEN: usize = 6;
/// The CRC after the payload.
pub const CRC_LEN: usize = 2;
/// SAMPLE payload bytes before the chips.
pub const SAMPLE_FIXED_LEN: usize = 24;
/// SAMPLE payload bytes per chip (seven int16).
pub const CHIP_LEN: usize = 14;
/// Longest REPLY payload the manual allows.
pub const MAX_REPLY_LEN: usize = 200;
/// Longest SAMPLE payload (16 chips): 248 bytes.
pub const MAX_SAMPLE_LEN: usize = SAMPLE_FIXED_LEN + CHIP_LEN * MAX_CHIPS;
/// Longest frame of any type: 256 bytes (a 16-chip SAMPLE).
pub const MAX_FRAME_LEN: usize = HEADER_LEN + MAX_SAMPLE_LEN + CRC_LEN;

/// Frame size of a SAMPLE frame with `n` chips, bytes.
pub const fn sample_frame_len(n: usize) -> usize {
    HEADER_LEN + SAMPLE_FIXED_LEN + CHIP_LEN * n + CRC_LEN
}

// ---------------------------------------------------------------- CRC

/// CRC-16/IBM-3740 by the `crc` crate, with its 16-table (slicing-by-16)
/// implementation: the decoder checks every frame, so the CRC sets its speed.
static CRC16: crc::Crc<u16, crc::Table<16>> =
    crc::Crc::<u16, crc::Table<16>>::new(&crc::CRC_16_IBM_3740);

/// Continue a CRC-16/IBM-3740 over `data` from register `crc` (the
/// algorithm has no reflection and no final XOR, so the register is the CRC
/// so far).
pub fn crc16_update(crc: u16, data: &[u8]) -> u16 {
    let mut d = CRC16.digest_with_initial(crc);
    d.update(data);
    d.finalize()
}

/// CRC-16/IBM-3740 (CCITT-FALSE): poly 0x1021, init 0xFFFF, no reflection,
/// no final XOR. `crc16(b"123456789") == 0x29B1`.
pub fn crc16(data: &[u8]) -> u16 {
    CRC16.checksum(data)
}

// ---------------------------------------------------------------- encoder

/// Why a frame could not be encoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    #[error("reply text of {len} bytes is longer than the link's {MAX_REPLY_LEN}-byte limit")]
    ReplyTooLong { len: usize },
    #[error("a sample frame carries 1 to {MAX_CHIPS} chips, not {n}")]
    ChipCount { n: usize },
}

/// Append one frame of `frame_type` with `payload` (header, payload, CRC).
fn encode_frame(
    frame_type: u8,
    payload_len: usize,
    out: &mut Vec<u8>,
    fill: impl FnOnce(&mut Vec<u8>),
) {
    let start = out.len();
    out.extend_from_slice(&SYNC);
    out.push(VERSION);
    out.push(frame_type);
    out.extend_from_slice(&(payload_len as u16).to_le_bytes());
    fill(out);
    debug_assert_eq!(out.len() - start, HEADER_LEN + payload_len);
    let crc = crc16(&out[start + 2..]);
    out.extend_from_slice(&crc.to_le_bytes());
}

/// Append a SAMPLE frame carrying `frame.n_chips` chips to `out`.
pub fn encode_sample(frame: &SampleFrame, out: &mut Vec<u8>) -> Result<(), EncodeError> {
    let n = frame.n_chips as usize;
    if !(1..=MAX_CHIPS).contains(&n) {
        return Err(EncodeError::ChipCount { n });
    }
    encode_frame(TYPE_SAMPLE, SAMPLE_FIXED_LEN + CHIP_LEN * n, out, |out| {
        out.extend_from_slice(&frame.seq.to_le_bytes());
        out.extend_from_slice(&frame.t_us.to_le_bytes());
        out.extend_from_slice(&frame.sync_count.to_le_bytes());
        out.extend_from_slice(&frame.sync_age_us.to_le_bytes());
        out.extend_from_slice(&frame.status.to_le_bytes());
        out.extend_from_slice(&frame.chip_ok.to_le_bytes());
        for c in &frame.chips[..n] {
            for v in c
                .accel
                .iter()
                .chain(c.gyro.iter())
                .chain(std::iter::once(&c.temp))
            {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
    });
    Ok(())
}

/// Append a REPLY frame whose payload is `text` (no line ending) to `out`.
pub fn encode_reply(text: &str, out: &mut Vec<u8>) -> Result<(), EncodeError> {
    let len = text.len();
    if len > MAX_REPLY_LEN {
        return Err(EncodeError::ReplyTooLong { len });
    }
    encode_frame(TYPE_REPLY, len, out, |out| {
        out.extend_from_slice(text.as_bytes())
    });
    Ok(())
}

// ---------------------------------------------------------------- decoder

/// One good frame, as the decoder hands it out.
#[derive(Debug, Clone, PartialEq)]
pub enum Decoded<'a> {
    /// Borrowed from the decoder (copy it to keep it: it is `Copy`).
    Sample(&'a SampleFrame),
    /// The reply text, borrowed from the decoder's input when it is valid
    /// UTF-8 (the board sends ASCII); other bytes are replaced by U+FFFD.
    Reply(Cow<'a, str>),
}

/// What one scan step found at the start of a slice.
enum Step {
    /// A good frame of this many bytes.
    Frame(usize),
    /// Skip this many bytes (garbage before a sync, or one byte after a
    /// failed check).
    Skip(usize),
    /// The slice may be the start of a frame; more bytes are needed.
    NeedMore,
}

/// A streaming decoder of the array link. Feed it the bytes as they come, in
/// pieces of any size; it hands out every good frame exactly once. Keeps the
/// link counters. After construction it allocates nothing: a partial frame at
/// the end of a piece is kept in a fixed-capacity buffer.
#[derive(Debug, Clone)]
pub struct FrameDecoder {
    /// Bytes of a frame split across pieces (never more than one maximum frame).
    pending: Vec<u8>,
    counters: LinkCounters,
    last_seq: Option<u32>,
    restart_pending: bool,
    seq_restarts: u64,
    /// The frame being handed out (so the callback gets a reference, not a
    /// 264-byte value).
    scratch: SampleFrame,
}

impl Default for FrameDecoder {
    fn default() -> Self {
        Self::new()
    }
}

impl FrameDecoder {
    pub fn new() -> Self {
        FrameDecoder {
            pending: Vec::with_capacity(2 * MAX_FRAME_LEN),
            counters: LinkCounters::default(),
            last_seq: None,
            restart_pending: false,
            seq_restarts: 0,
            scratch: SampleFrame {
                seq: 0,
                t_us: 0,
                sync_count: 0,
                sync_age_us: 0,
                status: 0,
                chip_ok: 0,
                n_chips: 0,
                chips: [ChipRaw::default(); MAX_CHIPS],
            },
        }
    }

    /// Counters since construction.
    pub fn counters(&self) -> LinkCounters {
        self.counters
    }

    /// Times `seq` went backwards without the host having sent a START from
    /// the stopped state (the board restarted on its own, e.g. a brown-out).
    /// Such a jump is not counted as lost frames.
    pub fn unexpected_seq_restarts(&self) -> u64 {
        self.seq_restarts
    }

    /// The host is about to send `START` to a stopped board: the next SAMPLE
    /// should carry `seq` 0. A first seq of k > 0 then counts k lost frames; a
    /// seq that simply continues the previous one (the board was streaming
    /// after all, and a START while streaming does not restart seq) counts none.
    pub fn expect_restart(&mut self) {
        self.restart_pending = true;
    }

    /// Bytes held back waiting for the rest of a frame.
    pub fn pending_len(&self) -> usize {
        self.pending.len()
    }

    /// Decode `bytes`, calling `out` for every good frame in order.
    pub fn push(&mut self, bytes: &[u8], out: &mut impl FnMut(Decoded<'_>)) {
        self.counters.bytes += bytes.len() as u64;
        let mut input = bytes;
        // Finish a frame split across pieces: top the small buffer up with at
        // most one frame's worth of the new bytes, scan it, and as soon as the
        // scan has moved past the old bytes continue in `input` itself.
        while !self.pending.is_empty() {
            if input.is_empty() {
                return;
            }
            let old = self.pending.len();
            let take = input.len().min(MAX_FRAME_LEN + MAX_FRAME_LEN - old);
            let mut pending = std::mem::take(&mut self.pending);
            pending.extend_from_slice(&input[..take]);
            let pos = self.scan(&pending, out);
            if pos >= old {
                input = &input[pos - old..];
                pending.clear();
                self.pending = pending;
                break;
            }
            pending.drain(..pos);
            self.pending = pending;
            input = &input[take..];
        }
        let pos = self.scan(input, out);
        self.pending.extend_from_slice(&input[pos..]);
    }

    /// Decode frames from `data` until more bytes are needed; returns how many
    /// bytes were consumed.
    fn scan(&mut self, data: &[u8], out: &mut impl FnMut(Decoded<'_>)) -> usize {
        let mut pos = 0;
        while pos < data.len() {
            match Self::step(&data[pos..], &mut self.counters) {
                Step::Frame(len) => {
                    self.deliver(&data[pos..pos + len], out);
                    pos += len;
                }
                Step::Skip(n) => {
                    self.counters.resyncs += n as u64;
                    pos += n;
                }
                Step::NeedMore => break,
            }
        }
        pos
    }

    /// Look at the start of `d`.
    #[inline]
    fn step(d: &[u8], counters: &mut LinkCounters) -> Step {
        if d[0] != SYNC[0] {
            return match d.iter().position(|&b| b == SYNC[0]) {
                Some(i) => Step::Skip(i),
                None => Step::Skip(d.len()),
            };
        }
        if d.len() < 2 {
            return Step::NeedMore;
        }
        if d[1] != SYNC[1] {
            return Step::Skip(1);
        }
        if d.len() >= 3 && d[2] != VERSION {
            return Step::Skip(1);
        }
        if d.len() >= 4 && d[3] != TYPE_SAMPLE && d[3] != TYPE_REPLY {
            return Step::Skip(1);
        }
        if d.len() < HEADER_LEN {
            return Step::NeedMore;
        }
        let len = u16::from_le_bytes([d[4], d[5]]) as usize;
        let plausible = match d[3] {
            TYPE_SAMPLE => {
                // Exactly 24 + 14 n bytes for 1 <= n <= 16 chips.
                let n = len.saturating_sub(SAMPLE_FIXED_LEN) / CHIP_LEN;
                (1..=MAX_CHIPS).contains(&n) && len == SAMPLE_FIXED_LEN + CHIP_LEN * n
            }
            _ => len <= MAX_REPLY_LEN,
        };
        if !plausible {
            return Step::Skip(1);
        }
        let total = HEADER_LEN + len + CRC_LEN;
        if d.len() < total {
            return Step::NeedMore;
        }
        let crc = u16::from_le_bytes([d[HEADER_LEN + len], d[HEADER_LEN + len + 1]]);
        if crc16(&d[2..HEADER_LEN + len]) != crc {
            counters.crc_failures += 1;
            return Step::Skip(1);
        }
        Step::Frame(total)
    }

    /// Hand out one CRC-checked frame and count it.
    fn deliver(&mut self, f: &[u8], out: &mut impl FnMut(Decoded<'_>)) {
        self.counters.frames += 1;
        let payload = &f[HEADER_LEN..f.len() - CRC_LEN];
        if f[3] == TYPE_REPLY {
            self.counters.reply_frames += 1;
            out(Decoded::Reply(String::from_utf8_lossy(payload)));
            return;
        }
        self.counters.sample_frames += 1;
        parse_sample(payload, &mut self.scratch);
        let (seq, status) = (self.scratch.seq, self.scratch.status);
        self.track_seq(seq);
        if status & frame_status::FIFO_OVERFLOW != 0 {
            self.counters.overflow_flags += 1;
        }
        if status & frame_status::LINK_DROP != 0 {
            self.counters.link_drop_flags += 1;
        }
        out(Decoded::Sample(&self.scratch));
    }

    fn track_seq(&mut self, seq: u32) {
        let restart = std::mem::take(&mut self.restart_pending);
        match self.last_seq {
            Some(last) if seq == last.wrapping_add(1) => {}
            _ if restart => self.counters.lost_frames += seq as u64,
            None => {}
            Some(last) => {
                let ahead = seq.wrapping_sub(last);
                if ahead == 0 {
                    // A repeated frame: nothing lost, nothing to count.
                } else if ahead < 1 << 31 {
                    self.counters.lost_frames += (ahead - 1) as u64;
                } else {
                    self.seq_restarts += 1;
                }
            }
        }
        self.last_seq = Some(seq);
    }
}

fn le_u32(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

fn le_i16(b: &[u8], at: usize) -> i16 {
    i16::from_le_bytes([b[at], b[at + 1]])
}

/// A SAMPLE payload whose length the decoder has already checked, into `f`
/// (chips beyond the frame's are zeroed, so equal frames compare equal).
fn parse_sample(p: &[u8], f: &mut SampleFrame) {
    let n = (p.len() - SAMPLE_FIXED_LEN) / CHIP_LEN;
    for (i, c) in f.chips.iter_mut().enumerate() {
        let o = SAMPLE_FIXED_LEN + CHIP_LEN * i;
        *c = if i < n {
            ChipRaw {
                accel: [le_i16(p, o), le_i16(p, o + 2), le_i16(p, o + 4)],
                gyro: [le_i16(p, o + 6), le_i16(p, o + 8), le_i16(p, o + 10)],
                temp: le_i16(p, o + 12),
            }
        } else {
            ChipRaw::default()
        };
    }
    f.seq = le_u32(p, 0);
    f.t_us = u64::from_le_bytes(p[4..12].try_into().expect("8 bytes"));
    f.sync_count = le_u32(p, 12);
    f.sync_age_us = le_u32(p, 16);
    f.status = u16::from_le_bytes([p[20], p[21]]);
    f.chip_ok = u16::from_le_bytes([p[22], p[23]]);
    f.n_chips = n as u8;
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The algorithm written out bit by bit, as the link's spec gives it.
    fn crc_bitwise(data: &[u8]) -> u16 {
        let mut crc = 0xFFFFu16;
        for &b in data {
            crc ^= (b as u16) << 8;
            for _ in 0..8 {
                crc = if crc & 0x8000 != 0 {
                    (crc << 1) ^ 0x1021
                } else {
                    crc << 1
                };
            }
        }
        crc
    }

    #[test]
    fn crc_check_value_and_the_crate_matches_bitwise() {
        assert_eq!(crc16(b"123456789"), 0x29B1);
        assert_eq!(crc16(b""), 0xFFFF);
        let data: Vec<u8> = (0..1000u32).map(|i| (i * 7919 % 251) as u8).collect();
        for len in 0..data.len() {
            assert_eq!(crc16(&data[..len]), crc_bitwise(&data[..len]), "len {len}");
        }
        // Continuing a CRC over two pieces is the CRC of the whole.
        assert_eq!(crc16_update(crc16(&data[..13]), &data[13..]), crc16(&data));
    }

    #[test]
    fn seq_tracking_counts_gaps_and_restarts() {
        let mut d = FrameDecoder::new();
        for s in [0, 1, 2, 5, 6] {
            d.track_seq(s);
        }
        assert_eq!(d.counters.lost_frames, 2);
        // START from stopped: seq begins again at 0, nothing lost.
        d.expect_restart();
        d.track_seq(0);
        assert_eq!(d.counters.lost_frames, 2);
        // ... and the first three of a new run missing count three.
        d.expect_restart();
        d.track_seq(3);
        assert_eq!(d.counters.lost_frames, 5);
        // A START to a board that was streaming after all: seq goes on.
        d.expect_restart();
        d.track_seq(4);
        assert_eq!(d.counters.lost_frames, 5);
        // A backward jump nobody asked for is a restart, not 4 billion losses.
        d.track_seq(1);
        assert_eq!(d.counters.lost_frames, 5);
        assert_eq!(d.unexpected_seq_restarts(), 1);
        // Wrapping through u32::MAX is continuity.
        d.track_seq(u32::MAX);
        let before = d.counters.lost_frames;
        d.track_seq(0);
        assert_eq!(d.counters.lost_frames, before);
    }
}
