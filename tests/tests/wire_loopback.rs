//! The agent's packets reach the ground over a link that loses 30 %, duplicates 10 % and
//! reorders everything, with the ground acknowledging over the same lossy link: every message
//! arrives exactly once, the evidence reassembles, and forgeries are counted, not accepted.

use aos_tests::lossy::Lossy;
use proto::wire::{Ack, Message, MissionKey, OpenError, Opener, Reassembler, Sealer};
use proto::{Direction, DroneId};
use std::collections::{BTreeMap, BTreeSet};

#[test]
fn scripted_detection_survives_a_lossy_link() {
    let key = MissionKey::from_bytes([0x5a; 32]);
    let messages = agent::report::scripted_detection().unwrap();
    let mut drone_seal = Sealer::new(&key, DroneId(1), Direction::Downlink, 1);
    let packets = agent::report::seal_all(&mut drone_seal, &messages).unwrap();
    let mut unacked: BTreeMap<u32, Vec<u8>> = packets.iter().map(|p| (p.seq, p.bytes.clone())).collect();

    let mut ground_open = Opener::new(&key, Direction::Downlink);
    let mut ground_seal = Sealer::new(&key, DroneId(1), Direction::Uplink, 1);
    let mut drone_open = Opener::new(&key, Direction::Uplink);
    let mut down = Lossy::new(7, 0.3, 0.1);
    let mut up = Lossy::new(8, 0.3, 0.1);

    let mut received: BTreeSet<u32> = BTreeSet::new();
    let mut delivered: Vec<Message> = Vec::new();
    let mut reassembler: Option<Reassembler> = None;
    let mut rounds = 0;
    while !unacked.is_empty() {
        rounds += 1;
        assert!(rounds <= 60, "link did not converge: {} unacked", unacked.len());
        for bytes in unacked.values() {
            down.send(bytes);
        }
        // A forgery and a wrong-key packet ride along every round.
        let mut forged = packets[0].bytes.clone();
        forged[12] ^= 0x40;
        down.send(&forged);
        let other = Sealer::new(&MissionKey::from_bytes([1; 32]), DroneId(1), Direction::Downlink, 999)
            .seal(&messages[0])
            .unwrap();
        down.send(&other.bytes);

        for p in down.deliver() {
            match ground_open.open(&p) {
                Ok(o) => {
                    assert!(received.insert(o.header.seq), "seq {} delivered twice", o.header.seq);
                    if let Message::Evidence(f) = &o.message {
                        match &mut reassembler {
                            None => reassembler = Some(Reassembler::new(f).unwrap()),
                            Some(r) => assert!(r.add(f).unwrap()),
                        }
                    }
                    delivered.push(o.message);
                }
                // A retransmission of something already committed: acknowledge again below.
                Err(OpenError::Replay { seq, .. }) => assert!(received.contains(&seq) || seq == 999),
                Err(OpenError::Forged) => {}
                Err(e) => panic!("unexpected rejection {e}"),
            }
        }
        let ack = ground_seal.seal(&Message::Ack(Ack::from_received(received.iter().copied()))).unwrap();
        up.send(&ack.bytes);
        for p in up.deliver() {
            if let Ok(o) = drone_open.open(&p) {
                let Message::Ack(a) = o.message else { panic!("drone got a non-ack") };
                unacked.retain(|seq, _| !a.acks(*seq));
            }
        }
    }
    assert_eq!(delivered.len(), messages.len());
    let mut want = messages.clone();
    let mut got = delivered.clone();
    let key_of = |m: &Message| format!("{m:?}");
    want.sort_by_key(key_of);
    got.sort_by_key(key_of);
    assert_eq!(got, want, "exactly the agent's messages, each once");
    let bundle = reassembler.expect("evidence arrived").finish().unwrap();
    assert_eq!(bundle.frames.len(), 30);
    let c = ground_open.counts();
    assert!(c.forged >= rounds as u64, "forgeries and wrong-key packets counted: {c:?}");
    assert!(c.replayed > 0, "duplicates were seen and rejected as replays");
    assert!(down.dropped > 0 && rounds > 1, "the link really lost packets");
}
