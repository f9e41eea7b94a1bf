//! The link's delivery guarantees over the emulator, in virtual time, deterministic from seeds:
//! exactly-once alerts, reassembled evidence and an empty outbox through 30 % loss, duplication,
//! reordering and a 10-minute outage, also across a restart of the drone; hostile packets
//! counted and refused; priorities under an SBD budget; bytes on the wire per alert.

use agent::linksim::{LinkModel, LinkSimConfig, run};
use proto::link::{Inbox, LinkConfig, MemoryStore, Received, Sender};
use proto::wire::{Message, MissionKey, Opener, Sealer};
use proto::{Direction, DroneId};

fn hostile_link(seed: u64) -> LinkSimConfig {
    LinkSimConfig {
        seed,
        alerts: 1000,
        bundles: 20,
        model: LinkModel {
            loss: 0.3,
            dup: 0.1,
            reorder: true,
            delay_s: 0.5,
            jitter_s: 0.5,
            rate_bytes_per_s: 4000.0,
            mtu: 1200,
            outages: vec![(100.0, 700.0)],
        },
        link: LinkConfig { rate_bytes_per_s: 4000.0, burst_bytes: 4000.0, ..LinkConfig::lte() },
        alert_interval_s: 1.0,
        restart_at_s: None,
        outbox: None,
        max_time_s: 86_400.0,
    }
}

#[test]
fn every_alert_once_every_bundle_through_loss_and_an_outage() {
    let s = run(&hostile_link(11)).unwrap();
    assert_eq!((s.delivered, s.duplicates_shown), (1000, 0), "{}", s.line());
    assert_eq!(s.bundles, 20, "{}", s.line());
    assert_eq!(s.outbox, 0, "{}", s.line());
    assert!(s.duplicates_received > 0, "the emulator duplicated and the inbox recognised copies");
    assert_eq!(s.rejected, 0);
}

#[test]
fn a_drone_restarted_mid_stream_resends_from_its_outbox() {
    let dir = tempfile::tempdir().unwrap();
    for restart in [400.0, 900.0] {
        let path = dir.path().join(format!("outbox-{restart}.log"));
        let cfg = LinkSimConfig { restart_at_s: Some(restart), outbox: Some(path.clone()), ..hostile_link(12) };
        let s = run(&cfg).unwrap();
        assert!(s.restarted);
        assert_eq!((s.delivered, s.duplicates_shown, s.bundles, s.outbox), (1000, 0, 20, 0), "{}", s.line());
        let (_, held, _) = agent::outbox::FileOutbox::open(&path).unwrap();
        assert!(held.is_empty(), "the outbox file ends empty");
    }
}

#[test]
fn bytes_on_the_wire_per_alert() {
    let quiet = LinkSimConfig {
        model: LinkModel { loss: 0.0, dup: 0.0, reorder: false, outages: vec![], ..hostile_link(1).model },
        ..hostile_link(1)
    };
    let s0 = run(&quiet).unwrap();
    assert_eq!(s0.bytes_per_alert, s0.alert_size as f64, "no loss: each alert sent once");
    let lossy = LinkSimConfig { model: LinkModel { outages: vec![], ..hostile_link(1).model }, ..hostile_link(1) };
    let s30 = run(&lossy).unwrap();
    // The data's own losses alone take 1 / (1 - 0.3) = 1.43 sends per alert, and a lost ack
    // now and then one more: seeds 1-8 give 1.44-1.52x. A sender that resent what was acked, or
    // sent each alert twice, would be 2x or more.
    assert!(s30.bytes_per_alert <= 1.6 * s30.alert_size as f64, "30 % loss: {}", s30.line());
}

fn alert(i: u16) -> Message {
    agent::linksim::alert(usize::from(i))
}

#[test]
fn an_alert_never_waits_behind_evidence_on_sbd() {
    let key = MissionKey::from_bytes([1; 32]);
    let mut s = Sender::new(Sealer::new(&key, DroneId(1), Direction::Downlink, 1), LinkConfig::sbd());
    let mut store = MemoryStore;
    let mut rng = <rand::rngs::StdRng as rand::SeedableRng>::seed_from_u64(3);
    let frags = agent::linksim::bundle(9, &mut rng).fragments().unwrap();
    for f in frags.iter().take(100) {
        s.push(&Message::Evidence(f.clone()), &mut store).unwrap();
    }
    // One evidence fragment goes in the first session; the alert comes up right after.
    let first = s.poll_transmit(0.0).unwrap();
    assert_eq!(proto::wire::Header::parse(&first).unwrap().kind, proto::wire::Kind::Evidence);
    s.push(&alert(1), &mut store).unwrap();
    assert!(s.poll_transmit(20.0).is_none(), "one message per 40 s session");
    let next = s.poll_transmit(40.0).unwrap();
    assert_eq!(
        proto::wire::Header::parse(&next).unwrap().kind,
        proto::wire::Kind::Alert,
        "the next slot is the alert's"
    );
    assert!(next.len() <= 340 && first.len() <= 340);
}

#[test]
fn hostile_packets_are_counted_and_refused() {
    let key = MissionKey::from_bytes([2; 32]);
    let other = MissionKey::from_bytes([3; 32]);
    let mut inbox = Inbox::new(Opener::new(&key, Direction::Downlink));
    let good = Sealer::new(&key, DroneId(1), Direction::Downlink, 1).seal(&alert(1)).unwrap().bytes;
    let Received::New(o) = inbox.receive(&good, 0.0) else { panic!("the genuine packet is accepted") };
    // Not committed yet: a copy now is a replay, refused.
    assert!(matches!(inbox.receive(&good, 0.1), Received::Rejected(_)));
    inbox.commit(o.header.drone, o.header.seq, 0.2);
    let mut forged = good.clone();
    let last = forged.len() - 1;
    forged[last] ^= 1;
    let wrong_key = Sealer::new(&other, DroneId(1), Direction::Downlink, 2).seal(&alert(2)).unwrap().bytes;
    for (pkt, what) in [(&forged, "forged"), (&wrong_key, "wrong key"), (&good[..10].to_vec(), "truncated")] {
        assert!(matches!(inbox.receive(pkt, 1.0), Received::Rejected(_)), "{what} refused");
    }
    // After the commit, a copy is a duplicate to acknowledge again, not shown again.
    assert_eq!(inbox.receive(&good, 2.0), Received::Duplicate { drone: DroneId(1), seq: 1 });
    let r = inbox.rejected();
    assert_eq!((r.forged, r.truncated, r.replayed), (2, 1, 1), "{r:?}");
    assert_eq!(inbox.accepted, 1);
}

/// The uplink the same way: operator commands reach the drone exactly once and in order,
/// priors revisions in any order with the newest winning, through 30 % loss, duplication and
/// reordering (the drone acknowledges over the lossy downlink).
#[test]
fn uplink_commands_in_order_exactly_once_and_newest_priors_win() {
    use agent::linksim::Channel;
    use proto::link::Inbox;
    use proto::wire::{PriorsAssembler, priors};
    let key = MissionKey::from_bytes([8; 32]);
    let drone = DroneId(4);
    let model = LinkModel { loss: 0.3, dup: 0.1, reorder: true, jitter_s: 2.0, ..LinkModel::default() };
    let (mut up, mut down) = (Channel::new(model.clone(), 21), Channel::new(model, 22));
    let mut ground = Sender::new(Sealer::new(&key, drone, Direction::Uplink, 1), LinkConfig::lte());
    let mut drone_ack = Sender::new(Sealer::new(&key, drone, Direction::Downlink, 1), LinkConfig::lte());
    let mut drone_in = Inbox::new(Opener::new(&key, Direction::Uplink));
    let mut ground_open = Opener::new(&key, Direction::Downlink);
    let mut store = MemoryStore;
    let commands = [
        proto::MissionCommand::Pause,
        proto::MissionCommand::Resume,
        proto::MissionCommand::SetMode { mode: proto::SearchMode::Bayesian },
        proto::MissionCommand::Pause,
        proto::MissionCommand::ReturnHome,
    ];
    let grid = proto::GridSpec::new(0.0, 0.0, 30.0, 20, 20).unwrap();
    for (i, c) in commands.iter().enumerate() {
        ground.push(&Message::Command(*c), &mut store).unwrap();
        // A priors revision after each command: 400 cells, several chunks each.
        let p =
            proto::CellPriors::new(grid, i as u32 + 1, (0..400).map(|k| ((k * (i + 1)) % 7) as f32).collect()).unwrap();
        for chunk in priors::split(&p).unwrap() {
            ground.push(&Message::Priors(chunk), &mut store).unwrap();
        }
    }
    let mut got: Vec<proto::MissionCommand> = Vec::new();
    let mut assembler = PriorsAssembler::new();
    let mut now = 0.0;
    while ground.pending() > 0 {
        assert!(now < 3600.0, "{} uplink messages never acknowledged", ground.pending());
        while let Some(p) = ground.poll_transmit(now) {
            up.send(now, &p);
        }
        for p in up.recv(now) {
            if let Received::New(o) = drone_in.receive(&p, now) {
                match &o.message {
                    Message::Command(c) => got.push(*c),
                    Message::Priors(c) => {
                        let _ = assembler.add(c).unwrap();
                    }
                    _ => {}
                }
                drone_in.commit(o.header.drone, o.header.seq, now);
            }
        }
        for (_, a) in drone_in.poll_acks(now) {
            down.send(now, &drone_ack.seal_unreliable(&Message::Ack(a)).unwrap());
        }
        for p in down.recv(now) {
            if let Ok(o) = ground_open.open(&p)
                && let Message::Ack(a) = &o.message
            {
                ground.on_ack(a, &mut store).unwrap();
            }
        }
        now += 0.05;
    }
    assert_eq!(got, commands.to_vec(), "every command once, in order");
    assert_eq!(assembler.current_revision(), Some(commands.len() as u32), "the newest priors revision wins");
}
