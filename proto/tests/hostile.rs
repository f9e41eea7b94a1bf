//! Hostile input: random bytes into the packet opener and straight into every body decoder
//! (which in production only sees authentic bytes) never panic, and never allocate more than a
//! small bound, measured with a counting allocator.
//!
//! A coverage-guided fuzzer runs the same entry points: see `proto/fuzz/README.md`.

// A counting global allocator needs `unsafe impl GlobalAlloc`; it only forwards to `System`.
#![allow(unsafe_code)]

use proptest::prelude::*;
use proto::Direction;
use proto::wire::{EvidenceBundle, Kind, Message, MissionKey, Opener};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    static LIVE: Cell<usize> = const { Cell::new(0) };
    static PEAK: Cell<usize> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        let _ = LIVE.try_with(|live| {
            live.set(live.get() + l.size());
            let _ = PEAK.try_with(|p| p.set(p.get().max(live.get())));
        });
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, l: Layout) {
        let _ = LIVE.try_with(|live| live.set(live.get().saturating_sub(l.size())));
        unsafe { System.dealloc(ptr, l) }
    }
}

#[global_allocator]
static A: Counting = Counting;

/// Peak bytes allocated on this thread while `f` runs.
fn peak_during<R>(f: impl FnOnce() -> R) -> (R, usize) {
    let base = LIVE.with(|l| l.get());
    PEAK.with(|p| p.set(base));
    let r = f();
    (r, PEAK.with(|p| p.get()) - base)
}

/// Per-packet decoding may allocate at most this much (packets are <= 340 bytes).
const PACKET_BOUND: usize = 16 * 1024;

proptest! {
    #![proptest_config(ProptestConfig::with_cases(3000))]

    #[test]
    fn opener_survives_random_packets(bytes in proptest::collection::vec(any::<u8>(), 0..400), up in any::<bool>()) {
        let dir = if up { Direction::Uplink } else { Direction::Downlink };
        let mut o = Opener::new(&MissionKey::from_bytes([1; 32]), dir);
        let (r, peak) = peak_during(|| o.open(&bytes));
        prop_assert!(r.is_err());
        prop_assert!(peak <= PACKET_BOUND, "opener allocated {} bytes", peak);
    }

    #[test]
    fn body_decoders_survive_random_bytes(bytes in proptest::collection::vec(any::<u8>(), 0..340), k in 0usize..7) {
        let kind = Kind::ALL[k];
        let (_, peak) = peak_during(|| Message::decode_body(kind, &bytes));
        prop_assert!(peak <= PACKET_BOUND, "{:?} decoder allocated {} bytes", kind, peak);
    }

    #[test]
    fn bodies_with_huge_length_prefixes_do_not_allocate(k in 0usize..7, fill in any::<u8>(), at in 0usize..40) {
        // 0xff.. varints claim lengths of gigabytes wherever a length is read.
        let mut bytes = vec![fill; 60];
        for b in bytes.iter_mut().skip(at).take(5) {
            *b = 0xff;
        }
        bytes[at + 4] = 0x0f;
        let (_, peak) = peak_during(|| Message::decode_body(Kind::ALL[k], &bytes));
        prop_assert!(peak <= PACKET_BOUND, "allocated {}", peak);
    }

    #[test]
    fn bundle_decoder_survives_random_bytes(bytes in proptest::collection::vec(any::<u8>(), 0..2000)) {
        let (_, peak) = peak_during(|| EvidenceBundle::decode(&bytes));
        // serde preallocates at most 1 MiB for a claimed sequence; inputs are bounded too.
        prop_assert!(peak <= (1 << 20) + 2 * bytes.len() + 4096, "allocated {}", peak);
    }
}

/// A small zlib stream that would inflate to 64 MiB is cut at the bundle limit and fails. The
/// peak is miniz_oxide's inflating under its limit (1.58 MB for the 512 kB limit, measured with
/// this counter); the bound leaves room for serde's 1 MiB for a claimed sequence as well.
#[test]
fn a_zlib_bomb_stops_at_the_bundle_limit() {
    let bomb = miniz_oxide::deflate::compress_to_vec_zlib(&vec![0u8; 64 << 20], 9);
    assert!(bomb.len() < proto::wire::evidence::BUNDLE_MAX_BYTES, "{} bytes", bomb.len());
    let (r, peak) = peak_during(|| EvidenceBundle::decode(&bomb));
    assert!(r.is_err());
    let bound = (1 << 20) + 2 * proto::wire::evidence::BUNDLE_MAX_BYTES + (64 << 10);
    assert!(peak <= bound, "allocated {peak}");
}

#[test]
fn the_allocation_counter_counts() {
    let (_, peak) = peak_during(|| vec![0u8; 100_000]);
    assert!(peak >= 100_000, "counter is live: {peak}");
}
