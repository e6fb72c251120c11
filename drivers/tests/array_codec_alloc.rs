//! The decoder allocates nothing per frame: count the allocator's calls
//! while it decodes a long stream in awkward pieces.

use drivers::array::codec::{Decoded, FrameDecoder, encode_reply, encode_sample};
use procedures::device::{ChipRaw, MAX_CHIPS, SampleFrame};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

struct Counting;

static ALLOCS: AtomicU64 = AtomicU64::new(0);

thread_local! {
    // Only the decoding thread's calls count: the test harness allocates on
    // its own threads (output capture, timing notes under load).
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

fn count() {
    if COUNTING.with(Cell::get) {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
    }
}

// SAFETY: forwards to the system allocator; only counts the calls.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: same contract as ours.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as ours.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        // SAFETY: same contract as ours.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn decoding_allocates_nothing_per_frame() {
    let mut stream = Vec::new();
    let mut f = SampleFrame {
        seq: 0,
        t_us: 1,
        sync_count: 0,
        sync_age_us: u32::MAX,
        status: 0,
        chip_ok: 0xFFFF,
        n_chips: 16,
        chips: [ChipRaw::default(); MAX_CHIPS],
    };
    for k in 0..5000u32 {
        f.seq = k;
        f.chips[3].gyro[1] = k as i16;
        encode_sample(&f, &mut stream).unwrap();
        if k % 100 == 0 {
            stream.extend_from_slice(&[0xA5, 0x5A, 0x01, 0x01, 0xF8]); // a torn header
            encode_reply("OK 1234", &mut stream).unwrap();
        }
    }
    let mut d = FrameDecoder::new();
    let (mut samples, mut replies) = (0u32, 0u32);
    let before = ALLOCS.load(Ordering::Relaxed);
    COUNTING.with(|c| c.set(true));
    // Pieces of 1, 7, 255, 256, 257 and 4096 bytes, in turn.
    let sizes = [1usize, 7, 255, 256, 257, 4096];
    let mut at = 0;
    let mut i = 0;
    while at < stream.len() {
        let end = (at + sizes[i % sizes.len()]).min(stream.len());
        d.push(&stream[at..end], &mut |x| match x {
            Decoded::Sample(s) => {
                assert_eq!(s.seq, samples);
                samples += 1;
            }
            Decoded::Reply(t) => {
                assert_eq!(t, "OK 1234");
                replies += 1;
            }
        });
        at = end;
        i += 1;
    }
    COUNTING.with(|c| c.set(false));
    let allocs = ALLOCS.load(Ordering::Relaxed) - before;
    assert_eq!((samples, replies), (5000, 50));
    assert_eq!(allocs, 0, "{allocs} allocations while decoding");
    assert_eq!(d.counters().lost_frames, 0);
}
