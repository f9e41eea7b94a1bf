//! A ground for the agent's tests: the link's own receiver (`proto::link::Inbox`, commit then
//! acknowledge) on a UDP port of 127.0.0.1. The real ground is tested in the `ground` crate
//! and in `tests/`.

// Each test file compiles this module on its own, and not every one uses all of it.
#![allow(dead_code)]

use proto::link::{Inbox, Received};
use proto::wire::{Message, MissionKey, Opener, Sealer};
use proto::{Direction, DroneId};
use std::collections::BTreeSet;
use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// What the test ground has committed, and whether it is deaf (an outage).
#[derive(Default)]
pub struct Ground {
    pub committed: Mutex<BTreeSet<u32>>,
    pub deaf: AtomicBool,
    pub stop: AtomicBool,
}

pub fn ground(sock: UdpSocket, key: MissionKey, g: Arc<Ground>) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let mut inbox = Inbox::new(Opener::new(&key, Direction::Downlink));
        let mut acks = Sealer::new(&key, DroneId(1), Direction::Uplink, 1);
        sock.set_read_timeout(Some(Duration::from_millis(20))).unwrap();
        let mut buf = [0u8; 2048];
        let t0 = Instant::now();
        let mut peer = None;
        while !g.stop.load(Ordering::Relaxed) {
            if let Ok((n, from)) = sock.recv_from(&mut buf) {
                if g.deaf.load(Ordering::Relaxed) {
                    continue;
                }
                peer = Some(from);
                if let Received::New(o) = inbox.receive(&buf[..n], t0.elapsed().as_secs_f64()) {
                    g.committed.lock().unwrap().insert(o.header.seq);
                    inbox.commit(o.header.drone, o.header.seq, t0.elapsed().as_secs_f64());
                }
            }
            for (_, ack) in inbox.poll_acks(t0.elapsed().as_secs_f64()) {
                if let Some(to) = peer {
                    let _ = sock.send_to(&acks.seal(&Message::Ack(ack)).unwrap().bytes, to);
                }
            }
        }
    })
}

/// Whether ONNX Runtime is there; in CI (or with AOS_REQUIRE_GPU) its absence fails the test,
/// elsewhere the test says it skips.
pub fn onnxruntime_or_skip(what: &str) -> bool {
    match agent::detect::onnxruntime_path() {
        Ok(_) => true,
        Err(e) if std::env::var_os("CI").is_some() || std::env::var_os("AOS_REQUIRE_GPU").is_some() => {
            panic!("ONNX Runtime is required here: {e:#}")
        }
        Err(e) => {
            eprintln!("SKIPPED: {what} needs ONNX Runtime: {e:#}");
            false
        }
    }
}
