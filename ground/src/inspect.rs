//! Packet inspection: the ground side of the wire format, without the server around it.

use proto::Direction;
use proto::wire::{Message, MissionKey, Opener, RejectCounts};
use serde::Serialize;

/// One line of the inspection report.
#[derive(Debug, Serialize)]
#[serde(untagged)]
pub enum Verdict {
    Accepted { drone: u16, seq: u32, message: Message },
    Rejected { rejected: String },
}

/// Opens packets of one direction and keeps statistics.
#[derive(Debug)]
pub struct Inspector {
    opener: Opener,
    accepted: u64,
    not_hex: u64,
}

impl Inspector {
    pub fn new(key: &MissionKey, direction: Direction) -> Self {
        Inspector { opener: Opener::new(key, direction), accepted: 0, not_hex: 0 }
    }

    /// Decodes one packet given as hex (surrounding whitespace ignored).
    pub fn inspect_hex(&mut self, line: &str) -> Verdict {
        match hex::decode(line.trim()) {
            Ok(bytes) => self.inspect(&bytes),
            Err(e) => {
                self.not_hex += 1;
                Verdict::Rejected { rejected: format!("not hex: {e}") }
            }
        }
    }

    pub fn inspect(&mut self, packet: &[u8]) -> Verdict {
        match self.opener.open(packet) {
            Ok(o) => {
                self.accepted += 1;
                Verdict::Accepted { drone: o.header.drone.0, seq: o.header.seq, message: o.message }
            }
            Err(e) => Verdict::Rejected { rejected: e.to_string() },
        }
    }

    pub fn accepted(&self) -> u64 {
        self.accepted
    }

    /// Lines that were not hex (never reached the opener, so not in [`Self::rejected`]).
    pub fn not_hex(&self) -> u64 {
        self.not_hex
    }

    pub fn rejected(&self) -> RejectCounts {
        self.opener.counts()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::DroneId;
    use proto::wire::{Ack, Sealer};

    #[test]
    fn accepts_counts_and_explains() {
        let key = MissionKey::from_bytes([9; 32]);
        let p =
            Sealer::new(&key, DroneId(4), Direction::Downlink, 1).seal(&Message::Ack(Ack::from_received([1]))).unwrap();
        let mut i = Inspector::new(&key, Direction::Downlink);
        let line = hex::encode(&p.bytes);
        assert!(matches!(i.inspect_hex(&format!("  {line}\n")), Verdict::Accepted { drone: 4, seq: 1, .. }));
        let Verdict::Rejected { rejected } = i.inspect_hex(&line) else { panic!("replay accepted") };
        assert!(rejected.contains("replay"), "{rejected}");
        assert!(matches!(i.inspect_hex("zz"), Verdict::Rejected { .. }));
        assert_eq!((i.accepted(), i.rejected().replayed, i.not_hex()), (1, 1, 1));
        let json = serde_json::to_string(
            &i.inspect(
                &Sealer::new(&key, DroneId(4), Direction::Downlink, 2)
                    .seal(&Message::Ack(Ack::from_received([])))
                    .unwrap()
                    .bytes,
            ),
        )
        .unwrap();
        assert!(json.contains(r#""kind":"ack""#), "{json}");
    }
}
