//! Decoding throughput of the array link on one core: a realistic stream of
//! 16-chip SAMPLE frames with an occasional REPLY and a little line noise
//! (garbage bytes and a corrupted frame now and then), fed in 4 KiB reads as
//! a serial port delivers them. Target: at least 500 MB/s.
//!
//! `cargo bench -p drivers --bench decode`

use criterion::{Criterion, Throughput, criterion_group};
use drivers::array::codec::{Decoded, FrameDecoder, encode_reply, encode_sample};
use procedures::device::{ChipRaw, MAX_CHIPS, SampleFrame};
use procedures::rng::SimRng;
use std::hint::black_box;

fn stream() -> Vec<u8> {
    let mut rng = SimRng::new(42);
    let mut v = Vec::with_capacity(4 << 20);
    let mut seq = 0u32;
    while v.len() < 4 << 20 {
        let mut chips = [ChipRaw::default(); MAX_CHIPS];
        for c in &mut chips {
            let mut r = || (rng.normal() * 300.0) as i16;
            *c = ChipRaw {
                accel: [r(), r(), r().saturating_add(4096)],
                gyro: [r(), r(), r()],
                temp: 1634,
            };
        }
        let f = SampleFrame {
            seq,
            t_us: 10_000_000 + seq as u64 * 5000,
            sync_count: seq / 1000,
            sync_age_us: (seq % 1000) * 5000,
            status: 0,
            chip_ok: 0xFFFF,
            n_chips: 16,
            chips,
        };
        seq += 1;
        let start = v.len();
        encode_sample(&f, &mut v).expect("16 chips");
        // About one frame in 500 is hit by a flipped bit, one in 200 is
        // followed by a few garbage bytes, one in 1000 by a reply.
        if rng.uniform() < 0.002 {
            let at = start + (rng.next_u64() as usize % 256);
            v[at] ^= 0x10;
        }
        if rng.uniform() < 0.005 {
            for _ in 0..(rng.next_u64() % 8) {
                v.push(rng.next_u64() as u8);
            }
        }
        if rng.uniform() < 0.001 {
            encode_reply("OK 123456", &mut v).expect("short reply");
        }
    }
    v
}

fn decode(c: &mut Criterion) {
    let data = stream();
    let mut g = c.benchmark_group("array_link");
    g.throughput(Throughput::Bytes(data.len() as u64));
    g.bench_function("decode_16chip_stream_4k_reads", |b| {
        let mut d = FrameDecoder::new();
        b.iter(|| {
            let mut n = 0u64;
            let mut acc = 0i64;
            for piece in data.chunks(4096) {
                d.push(black_box(piece), &mut |f| {
                    n += 1;
                    if let Decoded::Sample(s) = f {
                        acc += s.chips[15].gyro[2] as i64;
                    }
                });
            }
            black_box((n, acc))
        })
    });
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .sample_size(20)
        .warm_up_time(std::time::Duration::from_secs(1))
        .measurement_time(std::time::Duration::from_secs(3));
    targets = decode
}

/// Peak resident memory of this process, KiB (Linux `VmHWM`).
fn peak_rss_kib() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let l = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    l.split_whitespace().nth(1)?.parse().ok()
}

fn main() {
    let t = std::time::Instant::now();
    benches();
    Criterion::default().configure_from_args().final_summary();
    println!(
        "decode bench: wall {:.1} s, peak RSS {:.1} MiB (the 4 MiB stream included)",
        t.elapsed().as_secs_f64(),
        peak_rss_kib().unwrap_or(0) as f64 / 1024.0
    );
}
