//! A seeded link emulator in virtual time (loss, duplication, reordering, delay and jitter,
//! bandwidth, MTU, scheduled outages) and `aos-agent link-sim`: the drone's sender and the
//! ground's inbox ([`proto::link`]) driven over it, with a restart of the drone mid-stream.

use crate::outbox::FileOutbox;
use proto::link::{Inbox, LinkConfig, MemoryStore, Received, Sender, Store};
use proto::wire::{
    Alert, EvidenceBundle, EvidenceFrame, Kind, Message, MissionKey, Opener, Reassembler, Sealer, Verdict,
};
use proto::{DetectionId, Direction, DroneId, Enu};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::Serialize;
use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::PathBuf;

/// What the emulated link does to datagrams.
#[derive(Debug, Clone, Serialize)]
pub struct LinkModel {
    pub loss: f64,
    pub dup: f64,
    /// Deliver in random order within the jitter (else in order of sending).
    pub reorder: bool,
    pub delay_s: f64,
    pub jitter_s: f64,
    /// Bytes per second on the wire (0 = unlimited).
    pub rate_bytes_per_s: f64,
    pub mtu: usize,
    /// Intervals (start, end) in seconds during which everything is lost.
    pub outages: Vec<(f64, f64)>,
}

impl Default for LinkModel {
    fn default() -> Self {
        LinkModel {
            loss: 0.0,
            dup: 0.0,
            reorder: false,
            delay_s: 0.5,
            jitter_s: 0.2,
            rate_bytes_per_s: 0.0,
            mtu: 1500,
            outages: Vec::new(),
        }
    }
}

/// One direction of the emulated link.
#[derive(Debug)]
pub struct Channel {
    pub model: LinkModel,
    rng: StdRng,
    /// (deliver at, order) -> datagram.
    flight: BTreeMap<(u64, u64), Vec<u8>>,
    order: u64,
    busy_until: f64,
    last_deliver: f64,
    pub sent: u64,
    pub lost: u64,
    pub bytes: u64,
}

impl Channel {
    pub fn new(model: LinkModel, seed: u64) -> Channel {
        Channel {
            model,
            rng: StdRng::seed_from_u64(seed),
            flight: BTreeMap::new(),
            order: 0,
            busy_until: 0.0,
            last_deliver: 0.0,
            sent: 0,
            lost: 0,
            bytes: 0,
        }
    }

    fn in_outage(&self, t: f64) -> bool {
        self.model.outages.iter().any(|(a, b)| (*a..*b).contains(&t))
    }

    /// Puts a datagram on the wire at `now`.
    pub fn send(&mut self, now: f64, bytes: &[u8]) {
        self.sent += 1;
        self.bytes += bytes.len() as u64;
        if bytes.len() > self.model.mtu || self.in_outage(now) || self.rng.random_bool(self.model.loss.clamp(0.0, 1.0))
        {
            self.lost += 1;
            return;
        }
        let tx = if self.model.rate_bytes_per_s > 0.0 { bytes.len() as f64 / self.model.rate_bytes_per_s } else { 0.0 };
        self.busy_until = self.busy_until.max(now) + tx;
        let copies = if self.rng.random_bool(self.model.dup.clamp(0.0, 1.0)) { 2 } else { 1 };
        for _ in 0..copies {
            let jitter = self.rng.random_range(0.0..=self.model.jitter_s.max(0.0));
            let mut at = self.busy_until + self.model.delay_s + jitter;
            if !self.model.reorder {
                at = at.max(self.last_deliver);
                self.last_deliver = at;
            }
            self.order += 1;
            self.flight.insert(((at * 1e6) as u64, self.order), bytes.to_vec());
        }
    }

    /// Datagrams arriving by `now`.
    pub fn recv(&mut self, now: f64) -> Vec<Vec<u8>> {
        let cut = ((now * 1e6) as u64, u64::MAX);
        let rest = self.flight.split_off(&cut);
        std::mem::replace(&mut self.flight, rest).into_values().collect()
    }
}

/// The `link-sim` run.
#[derive(Debug, Clone)]
pub struct LinkSimConfig {
    pub seed: u64,
    pub alerts: usize,
    pub bundles: usize,
    /// Downlink and uplink behaviour.
    pub model: LinkModel,
    pub link: LinkConfig,
    /// Seconds between generated alerts.
    pub alert_interval_s: f64,
    /// Kill the drone (drop its sender) at this time and restart it from its outbox file.
    pub restart_at_s: Option<f64>,
    pub outbox: Option<PathBuf>,
    /// Give up after this much virtual time.
    pub max_time_s: f64,
}

/// One summary line's figures.
#[derive(Debug, Clone, Serialize)]
pub struct LinkSimSummary {
    pub delivered: usize,
    pub alerts: usize,
    pub duplicates_shown: usize,
    pub duplicates_received: u64,
    pub bundles: usize,
    pub bundles_total: usize,
    pub outbox: usize,
    /// Bytes of alert packets on the wire (retransmissions included) per delivered alert.
    pub bytes_per_alert: f64,
    pub alert_size: usize,
    pub rejected: u64,
    pub time_s: f64,
    pub restarted: bool,
}

impl LinkSimSummary {
    pub fn line(&self) -> String {
        format!(
            "delivered {}/{} duplicates {} bundles {}/{} outbox {} bytes-per-alert {:.1} rejected {}",
            self.delivered,
            self.alerts,
            self.duplicates_shown,
            self.bundles,
            self.bundles_total,
            self.outbox,
            self.bytes_per_alert,
            self.rejected
        )
    }
}

/// Alert number `i` of a test stream (distinct detection ids, positions on a 300 m row grid).
pub fn alert(i: usize) -> Message {
    let info = proto::wire::messages::AlertInfo {
        detection: DetectionId((i % 60000) as u16 + 1),
        sample: 0,
        verdict: Verdict::Candidate,
        time_s: i as f64,
        position: Enu::new((i % 300) as f64, (i / 300) as f64, 1.0),
        confidence: 0.3,
        box_w: 20.0,
        box_h: 30.0,
        frames: 30,
        cell: None,
    };
    Message::Alert(Alert::new(&info).expect("in range"))
}

/// An evidence bundle of 30 frames of 32 x 32 crops of noise, which does not deflate (about 107
/// fragments).
pub fn bundle(id: u16, rng: &mut StdRng) -> EvidenceBundle {
    EvidenceBundle {
        detection: id,
        sample: 1,
        target_cm: [100, 200, 0],
        image_size: 512,
        f_factor_milli: 950,
        roi_w: 32,
        roi_h: 32,
        frames: (0..30)
            .map(|i| EvidenceFrame {
                time_ds: i * 10,
                position_cm: [i as i32 * 100, 0, 3500],
                rotation: [32767, 0, 0, 0],
                crop_x: 240,
                crop_y: 240,
                lo: 0.0,
                hi: 1.0,
                pixels: (0..1024).map(|_| rng.random()).collect(),
            })
            .collect(),
    }
}

/// Runs the drone's sender and the ground's inbox over the emulator until everything is
/// acknowledged (or `max_time_s`).
pub fn run(cfg: &LinkSimConfig) -> anyhow::Result<LinkSimSummary> {
    let key = MissionKey::from_bytes(StdRng::seed_from_u64(cfg.seed).random());
    let drone = DroneId(1);
    let mut down = Channel::new(cfg.model.clone(), cfg.seed ^ 1);
    let mut up = Channel::new(cfg.model.clone(), cfg.seed ^ 2);
    let mut rng = StdRng::seed_from_u64(cfg.seed ^ 3);

    // The drone: a sender over a file outbox (or memory); the ground's acks come up the
    // uplink, sealed by the ground.
    let open_outbox = || -> anyhow::Result<(Box<dyn Store>, Vec<proto::link::Stored>, u32)> {
        match &cfg.outbox {
            Some(p) => {
                let (ob, held, next) = FileOutbox::open(p)?;
                Ok((Box::new(ob), held, next))
            }
            None => Ok((Box::new(MemoryStore), Vec::new(), 1)),
        }
    };
    let (mut store, held, next) = open_outbox()?;
    let mut sender = Sender::restore(Sealer::new(&key, drone, Direction::Downlink, next), cfg.link.clone(), held);
    let mut ground_acker = Sender::new(Sealer::new(&key, drone, Direction::Uplink, 1), cfg.link.clone());
    let mut inbox = Inbox::new(Opener::new(&key, Direction::Downlink));
    let mut drone_opener = Opener::new(&key, Direction::Uplink);

    // Everything the drone will produce, by time.
    let mut plan: Vec<(f64, Message)> = (0..cfg.alerts).map(|i| (i as f64 * cfg.alert_interval_s, alert(i))).collect();
    let span = cfg.alerts as f64 * cfg.alert_interval_s;
    for b in 0..cfg.bundles {
        let t = (b as f64 + 0.5) * span / cfg.bundles.max(1) as f64;
        for f in bundle(b as u16 + 1, &mut rng).fragments()? {
            plan.push((t, Message::Evidence(f)));
        }
    }
    plan.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut plan = std::collections::VecDeque::from(plan);

    let mut shown: HashMap<u16, usize> = HashMap::new();
    let mut reassembly: HashMap<u16, Reassembler> = HashMap::new();
    let mut done_bundles: HashSet<u16> = HashSet::new();
    let alert_size = Sealer::new(&key, drone, Direction::Downlink, 1).seal(&alert(0))?.bytes.len();
    let mut alert_bytes = 0.0;
    let dt = 0.05;
    let mut now = 0.0;
    let mut restarted = false;
    while now < cfg.max_time_s {
        while plan.front().is_some_and(|(t, _)| *t <= now) {
            let (_, m) = plan.pop_front().expect("front exists");
            sender.push(&m, store.as_mut())?;
        }
        if let Some(t) = cfg.restart_at_s
            && !restarted
            && now >= t
        {
            // The agent dies: its in-memory state is gone; the outbox file is all that remains.
            alert_bytes += sender.stats.bytes_by_kind[Kind::Alert as usize] as f64;
            drop(sender);
            drop(store);
            let (s, held, next) = open_outbox()?;
            store = s;
            sender = Sender::restore(Sealer::new(&key, drone, Direction::Downlink, next), cfg.link.clone(), held);
            restarted = true;
        }
        while let Some(pkt) = sender.poll_transmit(now) {
            down.send(now, &pkt);
        }
        for pkt in down.recv(now) {
            match inbox.receive(&pkt, now) {
                Received::New(o) => {
                    match &o.message {
                        Message::Alert(a) => *shown.entry(a.detection).or_default() += 1,
                        Message::Evidence(f) => {
                            let r = match reassembly.entry(f.detection) {
                                std::collections::hash_map::Entry::Occupied(e) => e.into_mut(),
                                std::collections::hash_map::Entry::Vacant(v) => v.insert(Reassembler::new(f)?),
                            };
                            if r.add(f)? && r.is_complete() {
                                r.finish()?;
                                done_bundles.insert(f.detection);
                            }
                        }
                        _ => {}
                    }
                    // Committed (in memory here; the ground server commits to SQLite first).
                    inbox.commit(o.header.drone, o.header.seq, now);
                }
                Received::Duplicate { .. } => {}
                Received::Rejected(e) => tracing::debug!("rejected: {e}"),
            }
        }
        for (_, ack) in inbox.poll_acks(now) {
            let bytes = ground_acker.seal_unreliable(&Message::Ack(ack))?;
            up.send(now, &bytes);
        }
        for pkt in up.recv(now) {
            if let Ok(o) = drone_opener.open(&pkt)
                && let Message::Ack(a) = &o.message
            {
                sender.on_ack(a, store.as_mut())?;
            }
        }
        if plan.is_empty() && sender.pending() == 0 && (cfg.restart_at_s.is_none() || restarted) {
            break;
        }
        now += dt;
    }
    let delivered = shown.len().min(cfg.alerts);
    alert_bytes += sender.stats.bytes_by_kind[Kind::Alert as usize] as f64;
    Ok(LinkSimSummary {
        delivered,
        alerts: cfg.alerts,
        duplicates_shown: shown.values().map(|n| n.saturating_sub(1)).sum(),
        duplicates_received: inbox.duplicates,
        bundles: done_bundles.len(),
        bundles_total: cfg.bundles,
        outbox: sender.pending(),
        bytes_per_alert: if delivered > 0 { alert_bytes / delivered as f64 } else { f64::NAN },
        alert_size,
        rejected: inbox.rejected().total(),
        time_s: now,
        restarted,
    })
}

/// Relay statistics (datagrams each way, and lost on the way).
#[derive(Debug, Clone, Default, Serialize)]
pub struct RelayStats {
    pub up_sent: u64,
    pub up_lost: u64,
    pub down_sent: u64,
    pub down_lost: u64,
    pub bytes_up: u64,
}

/// The emulator between a drone and a ground on 127.0.0.1, in real time: the drone sends to
/// [`UdpRelay::addr`], which forwards to the ground through one [`Channel`] and carries the
/// ground's answers back through another. Stops when dropped.
#[derive(Debug)]
pub struct UdpRelay {
    pub addr: std::net::SocketAddr,
    pub stats: std::sync::Arc<std::sync::Mutex<RelayStats>>,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl UdpRelay {
    /// `up` shapes drone-to-ground datagrams, `down` the ground's; outages are in seconds from now.
    pub fn spawn(ground: std::net::SocketAddr, up: LinkModel, down: LinkModel, seed: u64) -> anyhow::Result<UdpRelay> {
        use std::sync::atomic::{AtomicBool, Ordering};
        let drone_side = std::net::UdpSocket::bind("127.0.0.1:0")?;
        let ground_side = std::net::UdpSocket::bind("127.0.0.1:0")?;
        ground_side.connect(ground)?;
        for s in [&drone_side, &ground_side] {
            s.set_read_timeout(Some(std::time::Duration::from_millis(2)))?;
        }
        let addr = drone_side.local_addr()?;
        let stop = std::sync::Arc::new(AtomicBool::new(false));
        let stats = std::sync::Arc::new(std::sync::Mutex::new(RelayStats::default()));
        let (stop2, stats2) = (stop.clone(), stats.clone());
        let thread = std::thread::spawn(move || {
            let (mut upc, mut downc) = (Channel::new(up, seed), Channel::new(down, seed ^ 0xd0d0));
            let t0 = std::time::Instant::now();
            let mut drone: Option<std::net::SocketAddr> = None;
            let mut buf = vec![0u8; 2048];
            while !stop2.load(Ordering::Acquire) {
                let now = t0.elapsed().as_secs_f64();
                while let Ok((n, from)) = drone_side.recv_from(&mut buf) {
                    drone = Some(from);
                    upc.send(now, &buf[..n]);
                }
                while let Ok(n) = ground_side.recv(&mut buf) {
                    downc.send(now, &buf[..n]);
                }
                for p in upc.recv(now) {
                    let _ = ground_side.send(&p);
                }
                if let Some(d) = drone {
                    for p in downc.recv(now) {
                        let _ = drone_side.send_to(&p, d);
                    }
                }
                let mut s = stats2.lock().expect("relay stats");
                (s.up_sent, s.up_lost, s.down_sent, s.down_lost, s.bytes_up) =
                    (upc.sent, upc.lost, downc.sent, downc.lost, upc.bytes);
            }
        });
        Ok(UdpRelay { addr, stats, stop, thread: Some(thread) })
    }
}

impl Drop for UdpRelay {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
