#![no_main]
//! Whole packets into the ground's and the drone's opener.

use libfuzzer_sys::fuzz_target;
use proto::wire::{MissionKey, Opener};
use proto::Direction;

fuzz_target!(|data: &[u8]| {
    let key = MissionKey::from_bytes([1; 32]);
    for dir in [Direction::Downlink, Direction::Uplink] {
        let _ = Opener::new(&key, dir).open(data);
    }
});
