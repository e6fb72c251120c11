//! The array link codec against byte literals written from the manual, split
//! reads, garbage and bit flips.

use drivers::array::codec::{
    Decoded, FrameDecoder, MAX_FRAME_LEN, crc16, encode_reply, encode_sample, sample_frame_len,
};
use procedures::device::{ChipRaw, MAX_CHIPS, SampleFrame, frame_status};
use proptest::prelude::*;

/// A 16-chip SAMPLE frame, byte by byte from the manual's table: seq 1234,
/// t_us 5000000123, sync_count 3, sync_age_us 4500, status 0x0004 (SYNC IN in
/// this period), chip_ok 0xFFFF; chip i = (ax, ay, az, gx, gy, gz, temp) =
/// (100i+1, -(100i+2), 4096, i, -i-1, 16i-5, 1634+i).
#[rustfmt::skip]
const SAMPLE_16: [u8; 256] = [
    0xA5, 0x5A, 0x01, 0x01, 0xF8, 0x00,             // sync, version 1, SAMPLE, L = 248
    0xD2, 0x04, 0x00, 0x00,                         // seq 1234
    0x7B, 0xF2, 0x05, 0x2A, 0x01, 0x00, 0x00, 0x00, // t_us 5000000123
    0x03, 0x00, 0x00, 0x00,                         // sync_count 3
    0x94, 0x11, 0x00, 0x00,                         // sync_age_us 4500
    0x04, 0x00,                                     // status: bit 2
    0xFF, 0xFF,                                     // chip_ok
    0x01, 0x00, 0xFE, 0xFF, 0x00, 0x10, 0x00, 0x00, 0xFF, 0xFF, 0xFB, 0xFF, 0x62, 0x06, // chip 0
    0x65, 0x00, 0x9A, 0xFF, 0x00, 0x10, 0x01, 0x00, 0xFE, 0xFF, 0x0B, 0x00, 0x63, 0x06, // chip 1
    0xC9, 0x00, 0x36, 0xFF, 0x00, 0x10, 0x02, 0x00, 0xFD, 0xFF, 0x1B, 0x00, 0x64, 0x06, // chip 2
    0x2D, 0x01, 0xD2, 0xFE, 0x00, 0x10, 0x03, 0x00, 0xFC, 0xFF, 0x2B, 0x00, 0x65, 0x06, // chip 3
    0x91, 0x01, 0x6E, 0xFE, 0x00, 0x10, 0x04, 0x00, 0xFB, 0xFF, 0x3B, 0x00, 0x66, 0x06, // chip 4
    0xF5, 0x01, 0x0A, 0xFE, 0x00, 0x10, 0x05, 0x00, 0xFA, 0xFF, 0x4B, 0x00, 0x67, 0x06, // chip 5
    0x59, 0x02, 0xA6, 0xFD, 0x00, 0x10, 0x06, 0x00, 0xF9, 0xFF, 0x5B, 0x00, 0x68, 0x06, // chip 6
    0xBD, 0x02, 0x42, 0xFD, 0x00, 0x10, 0x07, 0x00, 0xF8, 0xFF, 0x6B, 0x00, 0x69, 0x06, // chip 7
    0x21, 0x03, 0xDE, 0xFC, 0x00, 0x10, 0x08, 0x00, 0xF7, 0xFF, 0x7B, 0x00, 0x6A, 0x06, // chip 8
    0x85, 0x03, 0x7A, 0xFC, 0x00, 0x10, 0x09, 0x00, 0xF6, 0xFF, 0x8B, 0x00, 0x6B, 0x06, // chip 9
    0xE9, 0x03, 0x16, 0xFC, 0x00, 0x10, 0x0A, 0x00, 0xF5, 0xFF, 0x9B, 0x00, 0x6C, 0x06, // chip 10
    0x4D, 0x04, 0xB2, 0xFB, 0x00, 0x10, 0x0B, 0x00, 0xF4, 0xFF, 0xAB, 0x00, 0x6D, 0x06, // chip 11
    0xB1, 0x04, 0x4E, 0xFB, 0x00, 0x10, 0x0C, 0x00, 0xF3, 0xFF, 0xBB, 0x00, 0x6E, 0x06, // chip 12
    0x15, 0x05, 0xEA, 0xFA, 0x00, 0x10, 0x0D, 0x00, 0xF2, 0xFF, 0xCB, 0x00, 0x6F, 0x06, // chip 13
    0x79, 0x05, 0x86, 0xFA, 0x00, 0x10, 0x0E, 0x00, 0xF1, 0xFF, 0xDB, 0x00, 0x70, 0x06, // chip 14
    0xDD, 0x05, 0x22, 0xFA, 0x00, 0x10, 0x0F, 0x00, 0xF0, 0xFF, 0xEB, 0x00, 0x71, 0x06, // chip 15
    0x99, 0xD0,                                     // CRC 0xD099 over bytes 2..253, low byte first
];

/// REPLY "ERR 4 OUT_OF_RANGE" (L = 18, CRC 0xA03A).
#[rustfmt::skip]
const REPLY_ERR4: [u8; 26] = [
    0xA5, 0x5A, 0x01, 0x02, 0x12, 0x00,
    b'E', b'R', b'R', b' ', b'4', b' ', b'O', b'U', b'T', b'_', b'O', b'F', b'_', b'R', b'A', b'N', b'G', b'E',
    0x3A, 0xA0,
];

fn literal_frame() -> SampleFrame {
    let mut chips = [ChipRaw::default(); MAX_CHIPS];
    for (i, c) in chips.iter_mut().enumerate() {
        let i = i as i16;
        *c = ChipRaw {
            accel: [100 * i + 1, -(100 * i + 2), 4096],
            gyro: [i, -i - 1, 16 * i - 5],
            temp: 1634 + i,
        };
    }
    SampleFrame {
        seq: 1234,
        t_us: 5_000_000_123,
        sync_count: 3,
        sync_age_us: 4500,
        status: frame_status::SYNC_IN,
        chip_ok: 0xFFFF,
        n_chips: 16,
        chips,
    }
}

/// What came out of the decoder, owned. (Boxing the sample would only make
/// the tests harder to read.)
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
enum Out {
    Sample(SampleFrame),
    Reply(String),
}

fn decode_pieces(pieces: &[&[u8]]) -> (Vec<Out>, FrameDecoder) {
    let mut d = FrameDecoder::new();
    let mut out = Vec::new();
    for p in pieces {
        d.push(p, &mut |f| {
            out.push(match f {
                Decoded::Sample(s) => Out::Sample(*s),
                Decoded::Reply(t) => Out::Reply(t.into_owned()),
            })
        });
    }
    (out, d)
}

#[test]
fn crc_check_value() {
    assert_eq!(crc16(b"123456789"), 0x29B1);
    assert_eq!(crc16(&SAMPLE_16[2..254]), 0xD099);
    assert_eq!(crc16(&REPLY_ERR4[2..24]), 0xA03A);
}

#[test]
fn encoder_writes_the_literal_bytes() {
    let mut v = Vec::new();
    encode_sample(&literal_frame(), &mut v).unwrap();
    assert_eq!(v.as_slice(), &SAMPLE_16[..]);
    assert_eq!(v.len(), sample_frame_len(16));
    assert_eq!(v.len(), MAX_FRAME_LEN);
    v.clear();
    encode_reply("ERR 4 OUT_OF_RANGE", &mut v).unwrap();
    assert_eq!(v.as_slice(), &REPLY_ERR4[..]);
    assert!(encode_reply(&"x".repeat(201), &mut v).is_err());
    let mut f = literal_frame();
    f.n_chips = 17;
    assert!(encode_sample(&f, &mut v).is_err());
}

#[test]
fn decoder_reads_the_literal_bytes() {
    let mut stream = Vec::new();
    stream.extend_from_slice(&SAMPLE_16);
    stream.extend_from_slice(&REPLY_ERR4);
    let (out, d) = decode_pieces(&[&stream]);
    assert_eq!(
        out,
        vec![
            Out::Sample(literal_frame()),
            Out::Reply("ERR 4 OUT_OF_RANGE".into())
        ]
    );
    let c = d.counters();
    assert_eq!((c.frames, c.sample_frames, c.reply_frames), (2, 1, 1));
    assert_eq!((c.crc_failures, c.resyncs, c.lost_frames), (0, 0, 0));
    assert_eq!(c.bytes, 282);
}

#[test]
fn a_corrupt_crc_costs_one_resync_and_no_frame() {
    let mut bad = SAMPLE_16;
    bad[255] ^= 0x01;
    let (out, d) = decode_pieces(&[&bad, &REPLY_ERR4]);
    assert_eq!(out, vec![Out::Reply("ERR 4 OUT_OF_RANGE".into())]);
    let c = d.counters();
    assert_eq!(c.crc_failures, 1);
    // Every byte of the bad frame was skipped on the way to the reply.
    assert_eq!(c.resyncs, 256);
}

#[test]
fn implausible_headers_are_skipped_without_waiting() {
    // A SAMPLE length that is not 24 + 14n, a REPLY over 200 bytes, a wrong
    // version: each is rejected from its header alone, and the good reply
    // that follows comes out at once.
    let mut s = vec![0xA5, 0x5A, 0x01, 0x01, 25, 0x00];
    s.extend_from_slice(&[0xA5, 0x5A, 0x01, 0x02, 201, 0x00]);
    s.extend_from_slice(&[0xA5, 0x5A, 0x02, 0x02, 2, 0x00]);
    s.extend_from_slice(&REPLY_ERR4);
    let (out, d) = decode_pieces(&[&s]);
    assert_eq!(out.len(), 1);
    assert_eq!(d.counters().resyncs, 18);
    assert_eq!(d.counters().crc_failures, 0);
    assert_eq!(d.pending_len(), 0);
}

#[test]
fn seq_gaps_and_status_flags_are_counted() {
    let mut v = Vec::new();
    let mut f = literal_frame();
    for (seq, status) in [
        (10, 0),
        (11, frame_status::FIFO_OVERFLOW),
        (14, frame_status::LINK_DROP),
        (15, 0),
    ] {
        f.seq = seq;
        f.status = status;
        encode_sample(&f, &mut v).unwrap();
    }
    let (out, d) = decode_pieces(&[&v]);
    assert_eq!(out.len(), 4);
    let c = d.counters();
    assert_eq!(c.lost_frames, 2);
    assert_eq!(c.overflow_flags, 1);
    assert_eq!(c.link_drop_flags, 1);
}

#[test]
fn fewer_chips_decode_with_the_rest_empty() {
    let mut f = literal_frame();
    f.n_chips = 3;
    f.chip_ok = 0b101;
    for c in &mut f.chips[3..] {
        *c = ChipRaw::default();
    }
    let mut v = Vec::new();
    encode_sample(&f, &mut v).unwrap();
    assert_eq!(v.len(), 6 + 24 + 42 + 2);
    let (out, _) = decode_pieces(&[&v]);
    let Out::Sample(g) = &out[0] else {
        panic!("{out:?}")
    };
    assert_eq!(*g, f);
    assert!(g.chip_valid(0) && !g.chip_valid(1) && g.chip_valid(2) && !g.chip_valid(3));
}

/// The link's limit, not the decoder's: CRC-16/IBM-3740 has Hamming distance
/// 4, so some four-bit error patterns keep the CRC valid. This one (found by
/// the property test below with four flips allowed) turns a 15-chip frame into
/// another valid 15-chip frame. At a byte error rate of 1e-4 a 256-byte frame
/// takes four or more flips with probability ~7e-5 and 2^-16 of those pass:
/// about one wrong sample in 10^9 frames.
#[test]
fn four_flips_can_pass_the_crc() {
    let mut f = literal_frame();
    f.n_chips = 15;
    f.chips[15] = ChipRaw::default();
    let mut s = Vec::new();
    encode_sample(&f, &mut s).unwrap();
    for (at, bit) in [(63, 5), (130, 3), (207, 4), (188, 6)] {
        s[at] ^= 1u8 << bit;
    }
    let (out, d) = decode_pieces(&[&s]);
    assert_eq!(out.len(), 1, "the damaged frame passes the CRC");
    assert_ne!(
        out[0],
        Out::Sample(f),
        "and it is not the frame that was sent"
    );
    assert_eq!(d.counters().crc_failures, 0);
}

// ---------------------------------------------------------------- properties

fn arb_frame() -> impl Strategy<Value = Out> {
    let sample = (
        any::<u32>(),
        any::<u64>(),
        any::<u32>(),
        any::<u32>(),
        any::<u16>(),
        any::<u16>(),
        1usize..=16,
        proptest::collection::vec(any::<[i16; 7]>(), 16),
    )
        .prop_map(|(seq, t_us, sc, age, status, ok, n, raw)| {
            let mut chips = [ChipRaw::default(); MAX_CHIPS];
            for (c, r) in chips.iter_mut().zip(&raw).take(n) {
                *c = ChipRaw {
                    accel: [r[0], r[1], r[2]],
                    gyro: [r[3], r[4], r[5]],
                    temp: r[6],
                };
            }
            Out::Sample(SampleFrame {
                seq,
                t_us,
                sync_count: sc,
                sync_age_us: age,
                status,
                chip_ok: ok,
                n_chips: n as u8,
                chips,
            })
        });
    let reply = "[ -~]{0,200}".prop_map(Out::Reply);
    prop_oneof![3 => sample, 1 => reply]
}

fn encode(o: &Out, v: &mut Vec<u8>) {
    match o {
        Out::Sample(f) => encode_sample(f, v).unwrap(),
        Out::Reply(t) => encode_reply(t, v).unwrap(),
    }
}

/// Garbage that likes to look like the start of a frame.
fn arb_garbage() -> impl Strategy<Value = Vec<u8>> {
    proptest::collection::vec(
        prop_oneof![
            4 => any::<u8>(),
            1 => Just(0xA5u8),
            1 => Just(0x5Au8),
            1 => Just(0x01u8),
        ],
        0..40,
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    /// Garbage between frames never yields a frame that was not encoded and
    /// never hides one: the decoder skips one byte at a time, so it always
    /// reaches the real frame's sync (a garbage header that claims a length
    /// only makes it wait until the CRC rejects it).
    #[test]
    fn garbage_never_makes_or_hides_a_frame(
        items in proptest::collection::vec((arb_garbage(), arb_frame()), 1..12)
    ) {
        let mut stream = Vec::new();
        for (g, f) in &items {
            stream.extend_from_slice(g);
            encode(f, &mut stream);
        }
        let (out, d) = decode_pieces(&[&stream]);
        let expect: Vec<Out> = items.iter().map(|(_, f)| f.clone()).collect();
        prop_assert_eq!(out, expect);
        let garbage: usize = items.iter().map(|(g, _)| g.len()).sum();
        prop_assert_eq!(d.counters().resyncs, garbage as u64);
    }

    /// Splitting the stream at any offset, or into many pieces, changes nothing.
    #[test]
    fn split_reads_give_the_same_frames(
        items in proptest::collection::vec((arb_garbage(), arb_frame()), 1..6),
        cuts in proptest::collection::vec(any::<prop::sample::Index>(), 0..20),
    ) {
        let mut stream = Vec::new();
        for (g, f) in &items {
            stream.extend_from_slice(g);
            encode(f, &mut stream);
        }
        let (whole, dw) = decode_pieces(&[&stream]);
        // Every single split point.
        for at in 0..=stream.len() {
            let (a, b) = stream.split_at(at);
            let (o, d) = decode_pieces(&[a, b]);
            prop_assert_eq!(&o, &whole, "split at {}", at);
            prop_assert_eq!(d.counters(), dw.counters());
        }
        // Many random pieces.
        let mut points: Vec<usize> = cuts.iter().map(|c| c.index(stream.len() + 1)).collect();
        points.sort_unstable();
        let mut pieces = Vec::new();
        let mut last = 0;
        for p in points {
            pieces.push(&stream[last..p]);
            last = p;
        }
        pieces.push(&stream[last..]);
        let (o, d) = decode_pieces(&pieces);
        prop_assert_eq!(&o, &whole);
        prop_assert_eq!(d.counters(), dw.counters());
        // Byte by byte.
        let singles: Vec<&[u8]> = stream.chunks(1).collect();
        let (o, _) = decode_pieces(&singles);
        prop_assert_eq!(&o, &whole);
    }

    /// Up to three flipped bits cost the frames they hit (counted as CRC
    /// failures or resyncs) and never produce a wrong frame: CRC-16/IBM-3740
    /// has Hamming distance 4 at these lengths (four flips can pass, see
    /// `four_flips_can_pass_the_crc`).
    #[test]
    fn bit_flips_are_counted_and_never_make_a_wrong_frame(
        frames in proptest::collection::vec(arb_frame(), 1..10),
        flips in proptest::collection::vec((any::<prop::sample::Index>(), 0u8..8), 1..4),
    ) {
        let mut stream = Vec::new();
        let mut bounds = Vec::new();
        for f in &frames {
            let start = stream.len();
            encode(f, &mut stream);
            bounds.push(start..stream.len());
        }
        let clean = stream.clone();
        for (idx, bit) in &flips {
            let at = idx.index(stream.len());
            stream[at] ^= 1 << bit;
        }
        // A frame is damaged when its bytes differ in the end: two flips of
        // the same bit cancel and leave the frame intact.
        let hit: Vec<bool> = bounds.iter().map(|r| stream[r.clone()] != clean[r.clone()]).collect();
        let (out, d) = decode_pieces(&[&stream]);
        let mut k = 0;
        for o in &out {
            while k < frames.len() && (&frames[k] != o || hit[k]) {
                k += 1;
            }
            prop_assert!(k < frames.len(), "wrong frame decoded: {:?}", o);
            k += 1;
        }
        // Once the decoder is flushed (zeros hold no sync byte), every frame
        // no flip touched has come out: a damaged frame costs only itself.
        let mut d = d;
        let mut rest = 0;
        d.push(&[0u8; 2 * MAX_FRAME_LEN], &mut |_| rest += 1);
        let decoded = out.len() + rest;
        let intact = hit.iter().filter(|h| !**h).count();
        let c = d.counters();
        prop_assert_eq!(decoded, intact);
        if hit.iter().any(|h| *h) {
            prop_assert!(c.crc_failures + c.resyncs >= 1);
        }
    }
}
