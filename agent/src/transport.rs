//! The drone's link transports: UDP datagrams to the ground (direct radio or LTE). The sender
//! ([`proto::link::Sender`]) decides what goes when; this moves the bytes and feeds the ground's
//! acknowledgements back. Iridium SBD goes through the modem's serial AT interface on the
//! drone and arrives at the ground via the RockBLOCK webhook (see `ground::link`).

use anyhow::{Context, Result};
use proto::link::{Sender, Store};
use proto::wire::{Message, MissionKey, Opener};
use proto::{Direction, DroneId};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::net::{SocketAddr, UdpSocket};

/// UDP to the ground, with optional seeded loss in each direction (link drills and tests).
#[derive(Debug)]
pub struct UdpTransport {
    sock: UdpSocket,
    opener: Opener,
    pub drop_out: f64,
    pub drop_in: f64,
    rng: StdRng,
    pub sent: u64,
    pub acks: u64,
}

impl UdpTransport {
    pub fn connect(ground: SocketAddr, key: &MissionKey) -> Result<UdpTransport> {
        let sock = UdpSocket::bind("0.0.0.0:0").context("cannot bind a UDP socket")?;
        sock.connect(ground).with_context(|| format!("cannot reach the ground at {ground}"))?;
        sock.set_nonblocking(true)?;
        Ok(UdpTransport {
            sock,
            opener: Opener::new(key, Direction::Uplink),
            drop_out: 0.0,
            drop_in: 0.0,
            rng: StdRng::seed_from_u64(0x11d),
            sent: 0,
            acks: 0,
        })
    }

    pub fn with_loss(mut self, out: f64, inbound: f64, seed: u64) -> UdpTransport {
        (self.drop_out, self.drop_in, self.rng) = (out, inbound, StdRng::seed_from_u64(seed));
        self
    }

    /// Applies the acknowledgements that arrived for `drone`, transmits what the sender allows
    /// at `now_s`, and applies what came back meanwhile; returns how many messages were settled.
    /// Acks are read first, so nothing acknowledged since the last call is sent again.
    pub fn pump(&mut self, drone: DroneId, sender: &mut Sender, store: &mut dyn Store, now_s: f64) -> Result<usize> {
        let mut settled = self.read_acks(drone, sender, store)?;
        while let Some(pkt) = sender.poll_transmit(now_s) {
            self.sent += 1;
            if self.rng.random_bool(self.drop_out.clamp(0.0, 1.0)) {
                continue;
            }
            if let Err(e) = self.sock.send(&pkt) {
                // The ground is unreachable right now (ICMP refused): the sender retries.
                tracing::debug!("udp send: {e}");
            }
        }
        settled += self.read_acks(drone, sender, store)?;
        Ok(settled)
    }

    fn read_acks(&mut self, drone: DroneId, sender: &mut Sender, store: &mut dyn Store) -> Result<usize> {
        let mut settled = 0;
        let mut buf = [0u8; 2048];
        loop {
            match self.sock.recv(&mut buf) {
                Ok(n) => {
                    if self.rng.random_bool(self.drop_in.clamp(0.0, 1.0)) {
                        continue;
                    }
                    if let Ok(o) = self.opener.open(&buf[..n])
                        && o.header.drone == drone
                        && let Message::Ack(a) = &o.message
                    {
                        self.acks += 1;
                        settled += sender.on_ack(a, store)?;
                    }
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => break,
                Err(e) => return Err(e).context("udp receive"),
            }
        }
        Ok(settled)
    }
}
