//! Reliable delivery over lossy, reordering, intermittent links, sans-IO (in the manner of
//! quinn-proto): the caller feeds in received bytes and the current time, and takes out bytes
//! to send. No sockets, clocks or files here; persistence goes through [`Store`], so the agent's
//! fsynced outbox and the ground's SQLite plug in, and tests drive it all in virtual time.
//!
//! - [`Sender`]: every sealed message is stored before it is first sent and dropped only when
//!   acknowledged; transmissions by priority (alerts, commands; then thumbnails, priors; status;
//!   evidence last) under a byte budget (bytes per second, a burst, the link's MTU), with
//!   retransmission on exponential backoff. A newer status replaces an older one not yet sent
//!   (of the same coverage chunk: a report over a large grid is one status per chunk).
//!   Kinds marked *ordered* (commands) go one at a time, so they arrive in order.
//! - [`Inbox`]: opens packets (forgeries and replays rejected and counted), reports duplicates
//!   of what it already committed (so they are acknowledged again, not shown twice), and
//!   acknowledges, cumulatively and selectively, only what the caller says it has committed.
//!
//! Missing evidence fragments need no separate request: each fragment is its own message,
//! retransmitted until the selective acknowledgements cover it.

use crate::ids::{Direction, DroneId};
use crate::wire::{
    Ack, AckRange, EncodeError, Kind, MAX_ACK_RANGES, Message, OpenError, Opened, Opener, RejectCounts, Sealer,
};
use std::collections::{BTreeMap, BTreeSet, HashMap};

/// Transmission order: lower first.
pub fn priority(kind: Kind) -> u8 {
    match kind {
        // The search's end is as urgent as an alert: it says why the drone comes home.
        Kind::Alert | Kind::Command | Kind::Ack | Kind::Ended => 0,
        Kind::AlertThumb | Kind::Priors => 1,
        Kind::Status => 2,
        Kind::Evidence => 3,
    }
}

/// A message waiting for its acknowledgement, as stored.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Stored {
    pub seq: u32,
    pub kind: Kind,
    pub bytes: Vec<u8>,
}

/// Where a [`Sender`] keeps what is not yet acknowledged. `put` must be durable when it returns.
pub trait Store {
    fn put(&mut self, m: &Stored) -> Result<(), String>;
    fn remove(&mut self, seq: u32) -> Result<(), String>;
}

/// A store that forgets everything (tests, and links where loss on restart is acceptable).
#[derive(Debug, Default)]
pub struct MemoryStore;

impl Store for MemoryStore {
    fn put(&mut self, _m: &Stored) -> Result<(), String> {
        Ok(())
    }
    fn remove(&mut self, _seq: u32) -> Result<(), String> {
        Ok(())
    }
}

/// The link's budget and timers.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkConfig {
    /// Largest datagram the link carries (340 for Iridium SBD mobile-originated).
    pub mtu: usize,
    /// Sustained bytes per second.
    pub rate_bytes_per_s: f64,
    /// Bytes that may go at once after a quiet spell.
    pub burst_bytes: f64,
    /// Shortest time between two transmissions (SBD: a session every ~40 s), seconds.
    pub min_interval_s: f64,
    /// First retransmission timeout, and its cap under exponential backoff (x2 per try).
    pub rto_s: f64,
    pub rto_max_s: f64,
}

impl LinkConfig {
    /// Iridium SBD through a RockBLOCK: one 340-byte message per 40 s session.
    pub fn sbd() -> LinkConfig {
        LinkConfig {
            mtu: 340,
            rate_bytes_per_s: 340.0 / 40.0,
            burst_bytes: 340.0,
            min_interval_s: 40.0,
            rto_s: 300.0,
            rto_max_s: 1800.0,
        }
    }

    /// A direct radio or LTE link.
    pub fn lte() -> LinkConfig {
        LinkConfig {
            mtu: 1200,
            rate_bytes_per_s: 4000.0,
            burst_bytes: 8000.0,
            min_interval_s: 0.0,
            rto_s: 5.0,
            rto_max_s: 60.0,
        }
    }
}

#[derive(Debug, Clone)]
struct Pending {
    stored: Stored,
    sends: u32,
    due_s: f64,
    /// For a status: the first cell of its coverage chunk. A newer status replaces an unsent
    /// one of the same chunk only: a report over a large grid is several statuses, one per
    /// chunk, and each must get through. `None` after a restart (never replaced then).
    status_chunk: Option<u16>,
}

/// What a sender did, for link statistics.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct SenderStats {
    pub queued: u64,
    pub transmissions: u64,
    pub retransmissions: u64,
    pub bytes_sent: u64,
    pub acknowledged: u64,
    /// Older status messages replaced before they were sent.
    pub superseded: u64,
    /// Bytes sent per kind (retransmissions included), indexed by the kind's code (codes
    /// start at 1, and a kind added takes the next one).
    pub bytes_by_kind: [u64; Kind::ALL.len() + 1],
}

#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    // In the message, not a `#[from]` source too: a chain printed it twice.
    #[error("cannot seal: {0}")]
    Encode(EncodeError),
    #[error("outbox store: {0}")]
    Store(String),
    #[error("a {kind:?} packet of {len} bytes exceeds the link's MTU of {mtu}")]
    TooLarge { kind: Kind, len: usize, mtu: usize },
}

impl From<EncodeError> for LinkError {
    fn from(e: EncodeError) -> Self {
        LinkError::Encode(e)
    }
}

/// The sending half of a link.
#[derive(Debug)]
pub struct Sender {
    sealer: Sealer,
    cfg: LinkConfig,
    pending: BTreeMap<u32, Pending>,
    tokens: f64,
    last_s: Option<f64>,
    last_send_s: f64,
    ordered: Vec<Kind>,
    last_ack_s: f64,
    sent_since_ack: u32,
    pub stats: SenderStats,
}

impl Sender {
    pub fn new(sealer: Sealer, cfg: LinkConfig) -> Sender {
        let tokens = cfg.burst_bytes;
        Sender {
            sealer,
            cfg,
            pending: BTreeMap::new(),
            tokens,
            last_s: None,
            last_send_s: f64::NEG_INFINITY,
            ordered: vec![Kind::Command],
            last_ack_s: 0.0,
            sent_since_ack: 0,
            stats: SenderStats::default(),
        }
    }

    /// A sender restarted with what its store still holds (sent again at once). The sealer's
    /// next sequence number must be above every stored one.
    pub fn restore(sealer: Sealer, cfg: LinkConfig, stored: Vec<Stored>) -> Sender {
        let mut s = Sender::new(sealer, cfg);
        if !stored.is_empty() {
            // The link's state is unknown after a restart: probe before flushing the backlog.
            s.sent_since_ack = 1;
            s.last_ack_s = f64::NEG_INFINITY;
        }
        for m in stored {
            s.pending.insert(m.seq, Pending { stored: m, sends: 0, due_s: f64::NEG_INFINITY, status_chunk: None });
        }
        s
    }

    pub fn config(&self) -> &LinkConfig {
        &self.cfg
    }

    pub fn next_seq(&self) -> u32 {
        self.sealer.next_seq()
    }

    /// Messages not yet acknowledged.
    pub fn pending(&self) -> usize {
        self.pending.len()
    }

    /// The sealed bytes of a message still waiting for its acknowledgement.
    pub fn stored(&self, seq: u32) -> Option<&[u8]> {
        self.pending.get(&seq).map(|p| p.stored.bytes.as_slice())
    }

    pub fn pending_of(&self, kind: Kind) -> usize {
        self.pending.values().filter(|p| p.stored.kind == kind).count()
    }

    /// Seals `msg`, stores it durably, and queues it. Returns its sequence number.
    pub fn push(&mut self, msg: &Message, store: &mut dyn Store) -> Result<u32, LinkError> {
        let sealed = self.sealer.seal(msg)?;
        let kind = msg.kind();
        if sealed.bytes.len() > self.cfg.mtu {
            return Err(LinkError::TooLarge { kind, len: sealed.bytes.len(), mtu: self.cfg.mtu });
        }
        let seq = sealed.seq;
        let stored = Stored { seq, kind, bytes: sealed.bytes };
        store.put(&stored).map_err(LinkError::Store)?;
        let status_chunk = match msg {
            Message::Status(st) => Some(st.coverage.first_cell),
            _ => None,
        };
        if status_chunk.is_some() {
            let stale: Vec<u32> = self
                .pending
                .iter()
                .filter(|(_, p)| p.status_chunk == status_chunk && p.sends == 0)
                .map(|(s, _)| *s)
                .collect();
            for s in stale {
                self.pending.remove(&s);
                store.remove(s).map_err(LinkError::Store)?;
                self.stats.superseded += 1;
            }
        }
        self.stats.queued += 1;
        self.pending.insert(stored.seq, Pending { stored, sends: 0, due_s: f64::NEG_INFINITY, status_chunk });
        Ok(seq)
    }

    /// How often the message `seq` was transmitted, while it waits for its acknowledgement.
    pub fn sends(&self, seq: u32) -> Option<u32> {
        self.pending.get(&seq).map(|p| p.sends)
    }

    /// Drops every unacknowledged message of `kind` (newer priors replace older ones, sent or
    /// not: the receiver keeps only the newest revision anyway). Returns how many went.
    pub fn drop_pending(&mut self, kind: Kind, store: &mut dyn Store) -> Result<usize, LinkError> {
        let gone: Vec<u32> = self.pending.iter().filter(|(_, p)| p.stored.kind == kind).map(|(s, _)| *s).collect();
        for s in &gone {
            self.pending.remove(s);
            store.remove(*s).map_err(LinkError::Store)?;
        }
        self.stats.superseded += gone.len() as u64;
        Ok(gone.len())
    }

    /// Sends a message without storing or retransmitting it (acknowledgements).
    pub fn seal_unreliable(&mut self, msg: &Message) -> Result<Vec<u8>, LinkError> {
        Ok(self.sealer.seal(msg)?.bytes)
    }

    fn refill(&mut self, now_s: f64) {
        if let Some(last) = self.last_s {
            self.tokens = (self.tokens + (now_s - last).max(0.0) * self.cfg.rate_bytes_per_s).min(self.cfg.burst_bytes);
        }
        self.last_s = Some(now_s);
    }

    /// Whether the peer has gone quiet: transmissions without an acknowledgement for twice
    /// the retransmission timeout (an outage, or the peer is down).
    pub fn link_down(&self, now_s: f64) -> bool {
        self.sent_since_ack > 0 && now_s - self.last_ack_s > 2.0 * self.cfg.rto_s
    }

    /// The next datagram to transmit now, if the budget allows one. While the link is down only
    /// one probe (the most urgent message) goes per retransmission timeout, so an outage does
    /// not burn the budget on datagrams nobody receives.
    pub fn poll_transmit(&mut self, now_s: f64) -> Option<Vec<u8>> {
        self.refill(now_s);
        let interval =
            if self.link_down(now_s) { self.cfg.min_interval_s.max(self.cfg.rto_s) } else { self.cfg.min_interval_s };
        if now_s - self.last_send_s < interval {
            return None;
        }
        let probing = self.link_down(now_s);
        // An ordered kind waits while an earlier message of its kind is unacknowledged.
        let mut blocked: Vec<Kind> = Vec::new();
        let mut best: Option<(u8, u32)> = None;
        for (seq, p) in &self.pending {
            let k = p.stored.kind;
            if self.ordered.contains(&k) {
                if blocked.contains(&k) {
                    continue;
                }
                blocked.push(k);
            }
            if p.due_s > now_s && !probing {
                continue;
            }
            let key = (priority(k), *seq);
            if best.is_none_or(|b| key < b) {
                best = Some(key);
            }
        }
        let (_, seq) = best?;
        let len = self.pending[&seq].stored.bytes.len();
        if (len as f64) > self.tokens {
            return None;
        }
        self.tokens -= len as f64;
        self.last_send_s = now_s;
        let p = self.pending.get_mut(&seq).expect("chosen from pending");
        let backoff = self.cfg.rto_s * 2f64.powi(p.sends.min(16) as i32);
        p.due_s = now_s + backoff.min(self.cfg.rto_max_s);
        if p.sends > 0 {
            self.stats.retransmissions += 1;
        }
        p.sends += 1;
        if self.sent_since_ack == 0 {
            // The clock for "gone quiet" starts at the first unanswered transmission.
            self.last_ack_s = now_s;
        }
        self.sent_since_ack += 1;
        self.stats.transmissions += 1;
        self.stats.bytes_sent += len as u64;
        self.stats.bytes_by_kind[p.stored.kind as usize] += len as u64;
        Some(p.stored.bytes.clone())
    }

    /// Takes an acknowledgement from the peer; returns how many messages it settled.
    pub fn on_ack(&mut self, ack: &Ack, store: &mut dyn Store) -> Result<usize, LinkError> {
        let done: Vec<u32> = self.pending.keys().copied().filter(|s| ack.acks(*s)).collect();
        self.sent_since_ack = 0;
        for s in &done {
            self.pending.remove(s);
            store.remove(*s).map_err(LinkError::Store)?;
        }
        self.stats.acknowledged += done.len() as u64;
        Ok(done.len())
    }

    /// When the next retransmission falls due (for a caller that sleeps).
    pub fn next_due(&self) -> Option<f64> {
        self.pending.values().map(|p| p.due_s).min_by(f64::total_cmp)
    }
}

/// What [`Inbox::receive`] made of a datagram.
#[derive(Debug, Clone, PartialEq)]
pub enum Received {
    /// Authentic and new: commit it, then call [`Inbox::commit`].
    New(Box<Opened>),
    /// A copy of something already committed (a retransmission whose ack was lost); it will be
    /// acknowledged again.
    Duplicate {
        drone: DroneId,
        seq: u32,
    },
    Rejected(OpenError),
}

#[derive(Debug, Default, Clone)]
struct Committed {
    cumulative: u32,
    above: BTreeSet<u32>,
}

impl Committed {
    fn insert(&mut self, seq: u32) {
        if seq <= self.cumulative {
            return;
        }
        self.above.insert(seq);
        while self.above.remove(&(self.cumulative + 1)) {
            self.cumulative += 1;
        }
    }

    fn contains(&self, seq: u32) -> bool {
        seq <= self.cumulative || self.above.contains(&seq)
    }

    /// Acknowledgements of everything committed: the first has the lowest ranges above the
    /// cumulative point, further ones (when more gaps than one ack holds) the next ranges, each
    /// reaching its first range with a long gap. Every one is a valid ack on its own.
    fn acks(&self) -> Vec<Ack> {
        let mut runs: Vec<(u32, u32)> = Vec::new();
        for s in &self.above {
            match runs.last_mut() {
                Some((_, last)) if *last + 1 == *s => *last = *s,
                _ => runs.push((*s, *s)),
            }
        }
        if runs.is_empty() {
            return vec![Ack { cumulative: self.cumulative, ranges: heapless::Vec::new() }];
        }
        runs.chunks(MAX_ACK_RANGES)
            .map(|chunk| {
                let mut ranges = heapless::Vec::new();
                let mut prev = self.cumulative;
                for (first, last) in chunk {
                    ranges.push(AckRange { gap: first - prev - 2, len: last - first }).expect("chunk fits");
                    prev = *last;
                }
                Ack { cumulative: self.cumulative, ranges }
            })
            .collect()
    }
}

/// The receiving half of a link (the ground's inbox, or the drone's for the uplink).
#[derive(Debug)]
pub struct Inbox {
    opener: Opener,
    committed: HashMap<DroneId, Committed>,
    ack_due: HashMap<DroneId, f64>,
    /// Delay before acknowledging, so one ack covers a burst, seconds.
    pub ack_delay_s: f64,
    pub accepted: u64,
    pub duplicates: u64,
    replay_duplicates: u64,
}

impl Inbox {
    pub fn new(opener: Opener) -> Inbox {
        Inbox {
            opener,
            committed: HashMap::new(),
            ack_due: HashMap::new(),
            ack_delay_s: 1.0,
            accepted: 0,
            duplicates: 0,
            replay_duplicates: 0,
        }
    }

    /// Rejected packets by reason. Copies of committed packets are duplicates, not replays
    /// (an attacker's replay of a committed packet is harmless and looks the same).
    pub fn rejected(&self) -> RejectCounts {
        let mut c = self.opener.counts();
        c.replayed -= self.replay_duplicates;
        c
    }

    /// What a restarted receiver had committed before (from its database).
    pub fn restore(&mut self, drone: DroneId, seqs: impl IntoIterator<Item = u32>) {
        let c = self.committed.entry(drone).or_default();
        for s in seqs {
            c.insert(s);
            self.opener.mark_seen(drone, s);
        }
    }

    pub fn receive(&mut self, bytes: &[u8], now_s: f64) -> Received {
        match self.opener.open(bytes) {
            Ok(o) => {
                let (drone, seq) = (o.header.drone, o.header.seq);
                if self.committed.get(&drone).is_some_and(|c| c.contains(seq)) {
                    self.duplicates += 1;
                    self.ack_due.entry(drone).or_insert(now_s + self.ack_delay_s);
                    return Received::Duplicate { drone, seq };
                }
                self.accepted += 1;
                Received::New(Box::new(o))
            }
            Err(OpenError::Replay { drone, seq }) if self.committed.get(&drone).is_some_and(|c| c.contains(seq)) => {
                self.duplicates += 1;
                self.replay_duplicates += 1;
                self.ack_due.entry(drone).or_insert(now_s + self.ack_delay_s);
                Received::Duplicate { drone, seq }
            }
            Err(e) => Received::Rejected(e),
        }
    }

    /// The caller has durably stored (`drone`, `seq`): it may now be acknowledged.
    pub fn commit(&mut self, drone: DroneId, seq: u32, now_s: f64) {
        self.committed.entry(drone).or_default().insert(seq);
        self.ack_due.entry(drone).or_insert(now_s + self.ack_delay_s);
    }

    /// Marks (`drone`, `seq`) as handled without scheduling an acknowledgement: for packets
    /// that need none (acknowledgements themselves; acking them would ping-pong forever), so
    /// they leave no gap in the acknowledgements of what follows.
    pub fn commit_quiet(&mut self, drone: DroneId, seq: u32) {
        self.committed.entry(drone).or_default().insert(seq);
    }

    pub fn is_committed(&self, drone: DroneId, seq: u32) -> bool {
        self.committed.get(&drone).is_some_and(|c| c.contains(seq))
    }

    /// The acknowledgements of everything committed from `drone` (more than one when there
    /// are more gaps than one ack can list).
    pub fn acks(&self, drone: DroneId) -> Vec<Ack> {
        self.committed
            .get(&drone)
            .map_or_else(|| vec![Ack { cumulative: 0, ranges: heapless::Vec::new() }], Committed::acks)
    }

    /// Acknowledgements due now, per drone; each drone is then scheduled again only by new
    /// commits or duplicates.
    pub fn poll_acks(&mut self, now_s: f64) -> Vec<(DroneId, Ack)> {
        let due: Vec<DroneId> = self.ack_due.iter().filter(|(_, t)| **t <= now_s).map(|(d, _)| *d).collect();
        let mut out = Vec::new();
        for d in due {
            self.ack_due.remove(&d);
            out.extend(self.acks(d).into_iter().map(|a| (d, a)));
        }
        out
    }

    pub fn direction(&self) -> Direction {
        self.opener.direction()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::{MissionKey, Status};

    fn key() -> MissionKey {
        MissionKey::from_bytes([7; 32])
    }

    fn status(t: u32) -> Message {
        Message::Status(Status {
            time_ds: t,
            east_dm: 0,
            north_dm: 0,
            up_dm: 0,
            agl_dm: 0,
            heading: 0,
            battery_pct: 50,
            mode: crate::wire::FlightMode::Scanning,
            cell: 0,
            distance_dm: 0,
            frames: 0,
            detections: 0,
            confirmed: 0,
            coverage: crate::wire::CoverageChunk { first_cell: 0, total_cells: 0, bits: vec![] },
        })
    }

    #[test]
    fn committed_acks_are_cumulative_and_selective() {
        let mut c = Committed::default();
        for s in [1, 2, 3, 5, 6, 9] {
            c.insert(s);
        }
        let a = &c.acks()[0];
        assert_eq!(a.cumulative, 3);
        assert_eq!(a.ranges_abs().unwrap(), vec![(5, 6), (9, 9)]);
        c.insert(4);
        assert_eq!(c.acks()[0].cumulative, 6);
        // More gaps than one ack lists: several acks, together covering everything.
        let mut c = Committed::default();
        for s in (1..=200).map(|i| i * 2) {
            c.insert(s);
        }
        let acks = c.acks();
        assert_eq!(acks.len(), 200usize.div_ceil(MAX_ACK_RANGES));
        for s in (1..=200).map(|i| i * 2) {
            assert!(acks.iter().any(|a| a.acks(s)), "{s}");
        }
        assert!(acks.iter().all(|a| !a.acks(3)));
    }

    #[test]
    fn every_chunk_of_a_large_grid_report_gets_through() {
        let sealer = Sealer::new(&key(), DroneId(1), Direction::Downlink, 1);
        let cfg = LinkConfig { burst_bytes: 1e6, min_interval_s: 0.0, ..LinkConfig::lte() };
        let mut s = Sender::new(sealer, cfg);
        let mut store = MemoryStore;
        // 5,000 cells: three chunks per report.
        let scanned: Vec<bool> = (0..5000).map(|i| i % 3 == 0).collect();
        let Message::Status(t) = status(1) else { unreachable!() };
        for time in [10, 20] {
            for c in Status::with_coverage(&Status { time_ds: time, ..t.clone() }, &scanned) {
                s.push(&Message::Status(c), &mut store).unwrap();
            }
        }
        assert_eq!(s.pending(), 3, "the newest of each chunk");
        assert_eq!(s.stats.superseded, 3);
        let mut inbox = Inbox::new(Opener::new(&key(), Direction::Downlink));
        let mut bitmap = vec![false; 5000];
        while let Some(pkt) = s.poll_transmit(0.0) {
            let Received::New(o) = inbox.receive(&pkt, 0.0) else { panic!() };
            let Message::Status(st) = o.message else { panic!() };
            assert_eq!(st.time_ds, 20);
            st.coverage.apply(&mut bitmap);
        }
        assert_eq!(bitmap, scanned, "the ground gets the whole coverage");
    }

    /// Every kind the drone sends is sent and counted under its own code, the newest kind too
    /// (its code was once past the end of the counters).
    #[test]
    fn every_downlink_kind_is_sent_and_counted() {
        let mut s = Sender::new(Sealer::new(&key(), DroneId(1), Direction::Downlink, 1), LinkConfig::lte());
        let mut want = [0u64; Kind::ALL.len() + 1];
        for (dir, m) in crate::wire::samples::worst_cases() {
            if dir == Direction::Downlink {
                s.push(&m, &mut MemoryStore).unwrap();
                want[m.kind() as usize] += m.sealed_len().unwrap() as u64;
            }
        }
        let mut t = 0.0;
        while s.stats.transmissions < s.stats.queued {
            assert!(
                s.poll_transmit(t).is_some() || t < 60.0,
                "stuck with {} of {} sent",
                s.stats.transmissions,
                s.stats.queued
            );
            t += 0.1;
        }
        assert_eq!(s.stats.bytes_by_kind, want);
        assert!(Kind::ALL.iter().filter(|k| k.allowed(Direction::Downlink)).all(|k| want[*k as usize] > 0));
    }

    #[test]
    fn newer_status_replaces_an_unsent_one_and_ack_settles() {
        let sealer = Sealer::new(&key(), DroneId(1), Direction::Downlink, 1);
        let mut s = Sender::new(sealer, LinkConfig::lte());
        let mut store = MemoryStore;
        s.push(&status(1), &mut store).unwrap();
        s.push(&status(2), &mut store).unwrap();
        assert_eq!(s.pending(), 1);
        assert_eq!(s.stats.superseded, 1);
        let pkt = s.poll_transmit(0.0).unwrap();
        let mut inbox = Inbox::new(Opener::new(&key(), Direction::Downlink));
        let Received::New(o) = inbox.receive(&pkt, 0.0) else { panic!() };
        assert_eq!(o.header.seq, 2);
        assert!(inbox.poll_acks(0.5).is_empty(), "nothing committed yet");
        inbox.commit(o.header.drone, o.header.seq, 0.5);
        let acks = inbox.poll_acks(2.0);
        assert_eq!(acks.len(), 1);
        assert_eq!(s.on_ack(&acks[0].1, &mut store).unwrap(), 1);
        assert_eq!(s.pending(), 0);
        // The retransmitted copy is a duplicate, acknowledged again.
        assert_eq!(inbox.receive(&pkt, 3.0), Received::Duplicate { drone: DroneId(1), seq: 2 });
        assert_eq!(inbox.poll_acks(5.0).len(), 1);
    }

    #[test]
    fn newer_priors_drop_older_and_acks_need_no_ack() {
        let sealer = Sealer::new(&key(), DroneId(1), Direction::Uplink, 1);
        let mut s = Sender::new(sealer, LinkConfig::lte());
        let mut store = MemoryStore;
        let a = s.push(&Message::Command(crate::MissionCommand::Pause), &mut store).unwrap();
        let g = crate::GridSpec::new(0.0, 0.0, 30.0, 2, 2).unwrap();
        for c in crate::wire::priors::split(&crate::CellPriors::uniform(g)).unwrap() {
            s.push(&Message::Priors(c), &mut store).unwrap();
        }
        assert_eq!(s.sends(a), Some(0));
        assert!(s.poll_transmit(0.0).is_some());
        assert_eq!(s.sends(a), Some(1));
        assert_eq!(s.drop_pending(Kind::Priors, &mut store).unwrap(), 1);
        assert_eq!(s.pending(), 1);
        assert_eq!(s.pending_of(Kind::Command), 1);
        // A quietly committed packet leaves no gap and schedules no ack.
        let mut inbox = Inbox::new(Opener::new(&key(), Direction::Downlink));
        inbox.commit_quiet(DroneId(1), 1);
        assert!(inbox.poll_acks(10.0).is_empty());
        inbox.commit(DroneId(1), 2, 10.0);
        let acks = inbox.poll_acks(20.0);
        assert_eq!(acks[0].1.cumulative, 2);
    }
}
