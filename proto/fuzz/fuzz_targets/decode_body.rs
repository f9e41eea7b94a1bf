#![no_main]
//! Bodies straight into every decoder, bypassing authentication (the stricter test), plus the
//! evidence bundle decoder and the reassembler fed with decoded fragments.

use libfuzzer_sys::fuzz_target;
use proto::wire::{EvidenceBundle, Kind, Message, PriorsAssembler, Reassembler};

fuzz_target!(|data: &[u8]| {
    let Some((&k, body)) = data.split_first() else { return };
    let kind = Kind::ALL[usize::from(k) % Kind::ALL.len()];
    match Message::decode_body(kind, body) {
        Ok(Message::Evidence(f)) => {
            if let Ok(r) = Reassembler::new(&f) {
                let _ = r.finish();
            }
        }
        Ok(Message::Priors(c)) => {
            let _ = PriorsAssembler::new().add(&c);
        }
        Ok(Message::Ack(a)) => {
            let _ = a.ranges_abs();
        }
        _ => {}
    }
    let _ = EvidenceBundle::decode(body);
});
