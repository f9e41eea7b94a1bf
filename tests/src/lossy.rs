//! A seeded packet channel for tests: each packet put in is dropped with probability `loss`,
//! duplicated with probability `dup`, and what comes out of a round is shuffled. The full
//! link emulator (delay, bandwidth, MTU, outages, virtual clock) belongs to the link issue.

use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};

#[derive(Debug)]
pub struct Lossy {
    rng: StdRng,
    pub loss: f64,
    pub dup: f64,
    queue: Vec<Vec<u8>>,
    pub sent: usize,
    pub dropped: usize,
}

impl Lossy {
    pub fn new(seed: u64, loss: f64, dup: f64) -> Self {
        Lossy { rng: StdRng::seed_from_u64(seed), loss, dup, queue: Vec::new(), sent: 0, dropped: 0 }
    }

    pub fn send(&mut self, packet: &[u8]) {
        self.sent += 1;
        if self.rng.random_bool(self.loss) {
            self.dropped += 1;
            return;
        }
        self.queue.push(packet.to_vec());
        if self.rng.random_bool(self.dup) {
            self.queue.push(packet.to_vec());
        }
    }

    /// Everything in flight, in random order.
    pub fn deliver(&mut self) -> Vec<Vec<u8>> {
        let mut out = std::mem::take(&mut self.queue);
        out.shuffle(&mut self.rng);
        out
    }
}
