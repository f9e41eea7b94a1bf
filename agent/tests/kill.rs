//! The agent process killed with SIGKILL mid-mission: what its outbox held unacknowledged is
//! delivered by `aos-agent deliver` after the restart, and the ground has all of it. The ground
//! here is the link's own receiver (`proto::link::Inbox`, commit then acknowledge) on a UDP port
//! of 127.0.0.1; the real ground's durability is tested in `ground/tests/kill.rs`.

mod common;

use common::{Ground, ground};
use proto::wire::MissionKey;
use std::collections::BTreeSet;
use std::net::UdpSocket;
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

#[test]
fn a_killed_agent_delivers_what_its_outbox_held() {
    if !common::onnxruntime_or_skip("the simulated mission's detector") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let key = MissionKey::from_bytes([5; 32]);
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    let addr = sock.local_addr().unwrap();
    let g = Arc::new(Ground::default());
    let rx = ground(sock, key.clone(), g.clone());

    let mut drone = Command::new(env!("CARGO_BIN_EXE_aos-agent"))
        .args(["demo", "--rows", "2", "--cols", "2", "--speed", "40", "--ground-udp", &addr.to_string()])
        .args(["--key", &key.to_hex(), "--out"])
        .arg(dir.path())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("aos-agent demo starts");
    // Mid-mission: once the ground has some of it, an outage, then the kill.
    let t0 = Instant::now();
    while g.committed.lock().unwrap().len() < 10 {
        assert!(t0.elapsed() < Duration::from_secs(120), "the drone delivered nothing");
        assert!(drone.try_wait().unwrap().is_none(), "the mission ended before the kill");
        std::thread::sleep(Duration::from_millis(20));
    }
    g.deaf.store(true, Ordering::Relaxed);
    let outbox = dir.path().join("outbox.log");
    let t1 = Instant::now();
    loop {
        // Read only: opening it would compact it under the running agent.
        let (held, _) = agent::outbox::FileOutbox::read(&outbox).unwrap();
        let committed = g.committed.lock().unwrap().clone();
        if held.iter().filter(|m| !committed.contains(&m.seq)).count() >= 10 {
            break;
        }
        assert!(t1.elapsed() < Duration::from_secs(90), "the drone queued nothing new during the outage");
        assert!(drone.try_wait().unwrap().is_none(), "the mission ended before the kill");
        std::thread::sleep(Duration::from_millis(50));
    }
    drone.kill().unwrap();
    drone.wait().unwrap();
    let before = g.committed.lock().unwrap().clone();
    let (held, _) = agent::outbox::FileOutbox::read(&outbox).unwrap();
    let held: BTreeSet<u32> = held.iter().map(|m| m.seq).collect();
    let missing: Vec<u32> = held.difference(&before).copied().collect();
    eprintln!(
        "SIGKILL with {} committed; the outbox held {}, {} of them not at the ground",
        before.len(),
        held.len(),
        missing.len()
    );
    assert!(!missing.is_empty(), "the kill left something undelivered");

    // The drone is back: `aos-agent deliver` resends what the outbox held.
    g.deaf.store(false, Ordering::Relaxed);
    let out = Command::new(env!("CARGO_BIN_EXE_aos-agent"))
        .args(["deliver", "--ground-udp", &addr.to_string(), "--key", &key.to_hex(), "--timeout", "60", "--outbox"])
        .arg(&outbox)
        .output()
        .expect("aos-agent deliver runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains(&format!("delivered {} held messages", held.len())), "{stdout}");
    let after = g.committed.lock().unwrap().clone();
    assert!(held.is_subset(&after), "not at the ground: {:?}", held.difference(&after).collect::<Vec<_>>());
    assert!(before.is_subset(&after));
    let (left, _) = agent::outbox::FileOutbox::read(&outbox).unwrap();
    assert!(left.is_empty(), "{} left in the outbox", left.len());
    // A second run has nothing to do.
    let again = Command::new(env!("CARGO_BIN_EXE_aos-agent"))
        .args(["deliver", "--ground-udp", &addr.to_string(), "--key", &key.to_hex(), "--outbox"])
        .arg(&outbox)
        .output()
        .unwrap();
    assert!(again.status.success() && String::from_utf8_lossy(&again.stdout).contains("nothing unacknowledged"));
    g.stop.store(true, Ordering::Relaxed);
    rx.join().unwrap();
}
