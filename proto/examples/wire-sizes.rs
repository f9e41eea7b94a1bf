//! Prints the sealed size of the largest message of every kind:
//! `<Kind> <encoded bytes including auth>`, then the limit it must meet and Iridium credits.
//!
//! `cargo run -p aos-proto --example wire-sizes`

use proto::DroneId;
use proto::wire::{Kind, MissionKey, Sealer, credits, samples};
use std::collections::BTreeMap;

fn main() {
    let key = MissionKey::from_bytes([7; 32]);
    // Largest size per kind over all worst cases, against the strictest limit it travels under.
    let mut largest: BTreeMap<Kind, (usize, usize)> = BTreeMap::new();
    for (direction, msg) in samples::worst_cases() {
        let mut sealer = Sealer::new(&key, DroneId(u16::MAX), direction, u32::MAX - 1);
        let sealed = match sealer.seal(&msg) {
            Ok(s) => s,
            Err(e) => {
                eprintln!("{}: {e}", msg.kind().name());
                std::process::exit(1);
            }
        };
        let limit = msg.kind().max_packet(direction);
        let e = largest.entry(msg.kind()).or_insert((0, limit));
        e.0 = e.0.max(sealed.bytes.len());
        e.1 = e.1.min(limit);
    }
    for (kind, (len, limit)) in largest {
        println!("{} {len}\t# limit {limit}, {} Iridium credit(s)", kind.name(), credits(len));
    }
}
