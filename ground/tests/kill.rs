//! The ground station killed with SIGKILL mid-stream and restarted on the same database: no
//! acknowledged packet is lost, the drone's outbox resends the rest, the API shows the same
//! state as before the kill; afterwards a replayed packet is counted as a duplicate (shown
//! once) and a packet under another mission key is rejected, both visible in `/api/link`.

use agent::outbox::FileOutbox;
use agent::transport::UdpTransport;
use proto::link::{LinkConfig, Sender};
use proto::wire::{MissionKey, Sealer};
use proto::{Direction, DroneId};
use std::time::{Duration, Instant};

mod common;
use common::{free_port, free_udp_port, get, login, serve};

#[test]
fn sigkill_loses_nothing_acknowledged() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("g.db");
    let store = ground::store::Store::open(&db).unwrap();
    store.add_user("op", ground::store::Role::Operator, "operator password").unwrap();
    let grid = proto::GridSpec::new(0.0, 0.0, 30.0, 10, 10).unwrap();
    let id = store.create_mission("kill", 4, proto::Wgs84::new(48.3, 14.3, 300.0), grid, proto::SearchMode::Adaptive);
    let id = id.unwrap().id;
    drop(store);
    let key = MissionKey::from_bytes([7; 32]);
    let (http, udp) = (free_port(), free_udp_port());
    let mut ground = serve(&db, http, udp, &key, None);

    const N: u16 = 300;
    let (mut outbox, _, next) = FileOutbox::open(&dir.path().join("outbox.log")).unwrap();
    let link = LinkConfig {
        rto_s: 0.3,
        rto_max_s: 1.0,
        rate_bytes_per_s: 20_000.0,
        burst_bytes: 2_000.0,
        ..LinkConfig::lte()
    };
    let mut sender = Sender::new(Sealer::new(&key, DroneId(4), Direction::Downlink, next), link);
    let mut first = None;
    for i in 1..=N {
        let seq = sender.push(&agent::linksim::alert(usize::from(i)), &mut outbox).unwrap();
        first.get_or_insert(seq);
    }
    let early = sender.stored(first.unwrap()).unwrap().to_vec();
    eprintln!("{N} alerts queued");
    let mut t = UdpTransport::connect(format!("127.0.0.1:{udp}").parse().unwrap(), &key).unwrap();
    let t0 = Instant::now();
    // Until about a third is acknowledged, then SIGKILL.
    while sender.stats.acknowledged < u64::from(N) / 3 {
        assert!(t0.elapsed() < Duration::from_secs(30), "no progress before the kill");
        t.pump(DroneId(4), &mut sender, &mut outbox, t0.elapsed().as_secs_f64()).unwrap();
        std::thread::sleep(Duration::from_millis(2));
    }
    ground.kill().unwrap();
    ground.wait().unwrap();
    let acked_before = sender.stats.acknowledged;
    eprintln!("SIGKILL after {acked_before} of {N} acknowledged");
    assert!(acked_before < u64::from(N), "the kill came mid-stream");
    // The drone keeps sending into the void for a while.
    for _ in 0..50 {
        t.pump(DroneId(4), &mut sender, &mut outbox, t0.elapsed().as_secs_f64()).unwrap();
        std::thread::sleep(Duration::from_millis(5));
    }
    ground = serve(&db, http, udp, &key, None);
    let cookie = login(http, "op", "operator password");
    let after_restart = get(http, &cookie, &format!("/api/missions/{id}/detections")).as_array().unwrap().len();
    assert!(
        after_restart as u64 >= acked_before,
        "{after_restart} stored, {acked_before} acknowledged before the kill"
    );
    while sender.pending() > 0 {
        assert!(t0.elapsed() < Duration::from_secs(60), "{} never acknowledged after the restart", sender.pending());
        t.pump(DroneId(4), &mut sender, &mut outbox, t0.elapsed().as_secs_f64()).unwrap();
        std::thread::sleep(Duration::from_millis(2));
    }
    assert!(outbox.is_empty());
    let dets = get(http, &cookie, &format!("/api/missions/{id}/detections"));
    let mut ids: Vec<u64> = dets.as_array().unwrap().iter().map(|d| d["detection"].as_u64().unwrap()).collect();
    ids.sort_unstable();
    // `linksim::alert(i)` is detection i + 1.
    assert_eq!(ids, (2..=u64::from(N) + 1).collect::<Vec<_>>(), "every alert exactly once");

    // A replay of a committed packet and a packet under another mission key.
    let before = get(http, &cookie, "/api/link");
    let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    sock.send_to(&early, ("127.0.0.1", udp)).unwrap();
    let other = MissionKey::from_bytes([8; 32]);
    let foreign = Sealer::new(&other, DroneId(4), Direction::Downlink, 5000).seal(&agent::linksim::alert(999)).unwrap();
    sock.send_to(&foreign.bytes, ("127.0.0.1", udp)).unwrap();
    let t1 = Instant::now();
    loop {
        let s = get(http, &cookie, "/api/link");
        let dup = s["duplicates"].as_u64().unwrap() > before["duplicates"].as_u64().unwrap();
        let forged = s["rejected"]["forged"].as_u64().unwrap() > before["rejected"]["forged"].as_u64().unwrap();
        if dup && forged {
            break;
        }
        assert!(t1.elapsed() < Duration::from_secs(5), "{s}");
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_eq!(get(http, &cookie, &format!("/api/missions/{id}/detections")).as_array().unwrap().len(), usize::from(N));
    ground.kill().unwrap();
    let _ = ground.wait();
}
