//! The drone's link transports: UDP datagrams to the ground (direct radio or LTE), or Iridium
//! SBD through the modem's serial AT interface ([`crate::sbd`]), which reaches the ground via
//! the RockBLOCK webhook (see `ground::link`). The sender ([`proto::link::Sender`]) decides
//! what goes when; a transport moves the bytes and feeds the ground's acknowledgements back;
//! [`Link`] joins them to the outbox for the flight loop (`aos-agent fly`'s `[link]`, the demo).
//!
//! The uplink comes back the same way: the ground's acknowledgements, and the operator's
//! priors and commands, which the drone commits (exactly once, commands in order, the newest
//! priors revision only) and acknowledges in turn; [`UdpTransport::take_orders`] hands them to
//! the mission loop.

use crate::uplink::Order;
use anyhow::{Context, Result};
use proto::link::{Inbox, Received, Sender, Store};
use proto::wire::{Message, MissionKey, Opener, PriorsAssembler};
use proto::{Direction, DroneId};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::net::{SocketAddr, UdpSocket};

/// What comes up from the ground, whatever carried it: acknowledgements settle the sender,
/// priors and commands are committed (exactly once) and queued as orders.
#[derive(Debug)]
pub struct Uplink {
    inbox: Inbox,
    priors: PriorsAssembler,
    orders: Vec<Order>,
    /// Acknowledgements from the ground taken.
    pub acks: u64,
}

impl Uplink {
    pub fn new(key: &MissionKey) -> Uplink {
        Uplink {
            inbox: Inbox::new(Opener::new(key, Direction::Uplink)),
            priors: PriorsAssembler::new(),
            orders: Vec::new(),
            acks: 0,
        }
    }

    /// Takes one uplink packet for `drone`; returns how many of the sender's messages it settled.
    pub fn receive(
        &mut self,
        bytes: &[u8],
        drone: DroneId,
        sender: &mut Sender,
        store: &mut dyn Store,
        now_s: f64,
    ) -> Result<usize> {
        let Received::New(o) = self.inbox.receive(bytes, now_s) else { return Ok(0) };
        if o.header.drone != drone {
            return Ok(0);
        }
        let seq = o.header.seq;
        let mut settled = 0;
        match &o.message {
            Message::Ack(a) => {
                self.acks += 1;
                settled += sender.on_ack(a, store)?;
                self.inbox.commit_quiet(drone, seq);
            }
            Message::Priors(c) => {
                match self.priors.add(c) {
                    Ok(Some(p)) => self.orders.push(Order::Priors(p)),
                    Ok(None) => {}
                    Err(e) => tracing::warn!("uplinked priors: {e}"),
                }
                self.inbox.commit(drone, seq, now_s);
            }
            Message::Command(c) => {
                self.orders.push(Order::Command(*c));
                self.inbox.commit(drone, seq, now_s);
            }
            other => tracing::warn!("unexpected {:?} on the uplink", other.kind()),
        }
        Ok(settled)
    }

    /// The acknowledgements the drone owes the ground for its orders, sealed (not stored: a
    /// lost one is sent again when the ground retransmits).
    pub fn acks_due(&mut self, sender: &mut Sender, now_s: f64) -> Result<Vec<Vec<u8>>> {
        self.inbox.poll_acks(now_s).into_iter().map(|(_, a)| Ok(sender.seal_unreliable(&Message::Ack(a))?)).collect()
    }

    /// Priors and commands from the operator that arrived since the last call, in order.
    pub fn take_orders(&mut self) -> Vec<Order> {
        std::mem::take(&mut self.orders)
    }

    /// What orders wait to be taken.
    pub fn waiting(&self) -> crate::uplink::Waiting {
        crate::uplink::Waiting::of(&self.orders)
    }

    /// Uplink packets taken (authentic and new), duplicates, and rejections.
    pub fn counts(&self) -> (u64, u64, u64) {
        (self.inbox.accepted, self.inbox.duplicates, self.inbox.rejected().total())
    }
}

/// UDP to the ground, with optional seeded loss in each direction (link drills and tests).
#[derive(Debug)]
pub struct UdpTransport {
    sock: UdpSocket,
    uplink: Uplink,
    pub drop_out: f64,
    pub drop_in: f64,
    rng: StdRng,
    pub sent: u64,
}

impl UdpTransport {
    pub fn connect(ground: SocketAddr, key: &MissionKey) -> Result<UdpTransport> {
        let sock = UdpSocket::bind("0.0.0.0:0").context("cannot bind a UDP socket")?;
        sock.connect(ground).with_context(|| format!("cannot reach the ground at {ground}"))?;
        sock.set_nonblocking(true)?;
        Ok(UdpTransport {
            sock,
            uplink: Uplink::new(key),
            drop_out: 0.0,
            drop_in: 0.0,
            rng: StdRng::seed_from_u64(0x11d),
            sent: 0,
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
        let mut settled = self.read_acks(drone, sender, store, now_s)?;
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
        settled += self.read_acks(drone, sender, store, now_s)?;
        // Acknowledge the operator's orders (acks are not stored: a lost one is sent again
        // when the ground retransmits).
        for pkt in self.uplink.acks_due(sender, now_s)? {
            self.sent += 1;
            if !self.rng.random_bool(self.drop_out.clamp(0.0, 1.0)) {
                let _ = self.sock.send(&pkt);
            }
        }
        Ok(settled)
    }

    /// Priors and commands from the operator that arrived since the last call, in order.
    pub fn take_orders(&mut self) -> Vec<Order> {
        self.uplink.take_orders()
    }

    pub fn waiting(&self) -> crate::uplink::Waiting {
        self.uplink.waiting()
    }

    /// Uplink packets taken (authentic and new), duplicates, and rejections.
    pub fn uplink_counts(&self) -> (u64, u64, u64) {
        self.uplink.counts()
    }

    /// Acknowledgements from the ground taken.
    pub fn acks(&self) -> u64 {
        self.uplink.acks
    }

    fn read_acks(&mut self, drone: DroneId, sender: &mut Sender, store: &mut dyn Store, now_s: f64) -> Result<usize> {
        let mut settled = 0;
        let mut buf = [0u8; 2048];
        loop {
            match self.sock.recv(&mut buf) {
                Ok(n) => {
                    if self.rng.random_bool(self.drop_in.clamp(0.0, 1.0)) {
                        continue;
                    }
                    settled += self.uplink.receive(&buf[..n], drone, sender, store, now_s)?;
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => break,
                Err(e) => return Err(e).context("udp receive"),
            }
        }
        Ok(settled)
    }
}

/// What [`deliver_outbox`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Delivery {
    /// Unacknowledged messages the outbox held.
    pub held: usize,
    /// Of those, acknowledged by the ground now.
    pub acknowledged: usize,
}

/// Resends everything an outbox file holds unacknowledged (a drone's after a crash, a reboot or
/// a landing out of range) to the ground through `carrier` under `cfg` ([`delivery_config`]),
/// until the ground has acknowledged all of it or `timeout_s` passed; what is still
/// unacknowledged stays in the outbox for the next try. `progress(acknowledged, held)` is
/// called as acknowledgements come.
pub fn deliver_outbox(
    path: &std::path::Path,
    key: &MissionKey,
    carrier: Carrier,
    cfg: proto::link::LinkConfig,
    timeout_s: f64,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<Delivery> {
    let (held, _) = crate::outbox::FileOutbox::read(path)?;
    let n = held.len();
    let Some(first) = held.first() else { return Ok(Delivery { held: 0, acknowledged: 0 }) };
    // The messages are sealed already: their header names the drone the acks are for.
    let drone = proto::wire::Header::parse(&first.bytes)
        .map_err(|e| anyhow::anyhow!("outbox {}: a message with a bad header: {e}", path.display()))?
        .drone;
    let mut link = Link::open(path, key, drone, cfg, carrier)?;
    let left = link.drain_with(timeout_s, &mut |pending| progress(n - pending, n))?;
    Ok(Delivery { held: n, acknowledged: n - left })
}

/// The link's budget for [`deliver_outbox`]: over UDP the ground is near (the drone has
/// landed by it), so retransmissions come quickly; over SBD one message per session.
pub fn delivery_config(carrier: &Carrier) -> proto::link::LinkConfig {
    match carrier {
        Carrier::Udp(_) => proto::link::LinkConfig { rto_s: 1.0, rto_max_s: 8.0, ..proto::link::LinkConfig::lte() },
        Carrier::Sbd(_) => proto::link::LinkConfig::sbd(),
    }
}

/// What carries the drone's packets to the ground.
#[derive(Debug)]
pub enum Carrier {
    Udp(UdpTransport),
    Sbd(crate::sbd::SbdTransport),
}

impl Carrier {
    fn pump(&mut self, drone: DroneId, sender: &mut Sender, store: &mut dyn Store, now_s: f64) -> Result<usize> {
        match self {
            Carrier::Udp(t) => t.pump(drone, sender, store, now_s),
            Carrier::Sbd(t) => t.pump(drone, sender, store, now_s),
        }
    }

    fn take_orders(&mut self) -> Vec<Order> {
        match self {
            Carrier::Udp(t) => t.take_orders(),
            Carrier::Sbd(t) => t.take_orders(),
        }
    }

    fn waiting(&self) -> crate::uplink::Waiting {
        match self {
            Carrier::Udp(t) => t.waiting(),
            Carrier::Sbd(t) => t.waiting(),
        }
    }
}

/// The drone's end of the link in flight: every message is stored in the outbox before it is
/// sent (so none is lost to a crash or a landing out of range: `aos-agent deliver` sends what
/// is left), the sender decides what goes when, the carrier moves it, the operator's orders come
/// back.
#[derive(Debug)]
pub struct Link {
    pub sender: Sender,
    pub outbox: crate::outbox::FileOutbox,
    pub carrier: Carrier,
    pub drone: DroneId,
    t0: std::time::Instant,
    /// The last status pushed: what [`Link::report_mode`] says again with another mode.
    last_status: Option<proto::wire::Status>,
}

impl Link {
    /// Opens (or resumes) the outbox at `path`; sequence numbers go on from what it holds.
    pub fn open(
        path: &std::path::Path,
        key: &MissionKey,
        drone: DroneId,
        cfg: proto::link::LinkConfig,
        carrier: Carrier,
    ) -> Result<Link> {
        let (outbox, held, next) = crate::outbox::FileOutbox::open(path)?;
        let sender = Sender::restore(proto::wire::Sealer::new(key, drone, Direction::Downlink, next), cfg, held);
        Ok(Link { sender, outbox, carrier, drone, t0: std::time::Instant::now(), last_status: None })
    }

    /// Stores and queues `m`; returns its sequence number.
    pub fn push(&mut self, m: &Message) -> Result<u32> {
        let seq = self.sender.push(m, &mut self.outbox)?;
        if let Message::Status(s) = m {
            self.last_status = Some(s.clone());
        }
        Ok(seq)
    }

    /// Says again what the last status said, with `mode`, `later_s` seconds of mission time
    /// after it, with the battery as it is now where known: where the drone holds while the
    /// operator has paused the search (the flight loop, waiting, sends nothing else). None
    /// before any status.
    pub fn report_mode(
        &mut self,
        mode: proto::wire::FlightMode,
        later_s: f64,
        battery_pct: Option<u8>,
    ) -> Result<Option<u32>> {
        let Some(mut s) = self.last_status.clone() else { return Ok(None) };
        s.mode = mode;
        s.time_ds = s.time_ds.saturating_add(proto::wire::quant::deciseconds(later_s));
        s.battery_pct = battery_pct.unwrap_or(s.battery_pct);
        self.push(&Message::Status(s)).map(Some)
    }

    /// Moves what is due; returns how many messages the ground acknowledged meanwhile.
    pub fn pump(&mut self) -> Result<usize> {
        self.carrier.pump(self.drone, &mut self.sender, &mut self.outbox, self.t0.elapsed().as_secs_f64())
    }

    pub fn take_orders(&mut self) -> Vec<Order> {
        self.carrier.take_orders()
    }

    /// What orders of the operator's wait to be taken.
    pub fn waiting(&self) -> crate::uplink::Waiting {
        self.carrier.waiting()
    }

    /// Pumps until the ground has acknowledged everything or `timeout_s` passed; returns how
    /// many messages are still unacknowledged (they stay in the outbox).
    pub fn drain(&mut self, timeout_s: f64) -> Result<usize> {
        self.drain_with(timeout_s, &mut |_| {})
    }

    /// As [`Link::drain`], telling `progress` how many are unacknowledged after each pump.
    pub fn drain_with(&mut self, timeout_s: f64, progress: &mut dyn FnMut(usize)) -> Result<usize> {
        let t = std::time::Instant::now();
        while self.sender.pending() > 0 && t.elapsed().as_secs_f64() < timeout_s {
            self.pump()?;
            progress(self.sender.pending());
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        Ok(self.sender.pending())
    }
}

/// Obeys the orders `take` hands over; while the operator holds the search paused, keeps at it
/// until a resume, a return home, or `grounded` (the battery reserve or the autopilot's loss;
/// the vehicle holds its last setpoint meanwhile). `holding` is called on every turn of a
/// pause, with `true` on its first, so that the ground hears of it and of the drone as it
/// holds.
fn obey_orders(
    take: &mut dyn FnMut() -> Vec<Order>,
    search: &mut crate::mission::Search,
    grounded: &dyn Fn() -> bool,
    holding: &mut dyn FnMut(bool),
) {
    use crate::mission::Applied;
    let mut paused = false;
    loop {
        let mut began = false;
        for order in take() {
            match crate::uplink::obey(search, &order) {
                Applied::Pause => {
                    began |= !paused;
                    paused = true;
                }
                Applied::Resume | Applied::ReturnHome => (paused, began) = (false, false),
                Applied::Done | Applied::Refused(_) => {}
            }
        }
        if paused {
            holding(began);
        }
        if !paused || grounded() {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

/// When a pause's statuses are due: at its start, then every `every_s` of the autopilot's
/// clock, so that the map keeps the drone's contact and battery fresh through a long hold
/// (it flags a contact older than two minutes).
#[derive(Debug)]
struct HoldReports {
    every_s: Option<f64>,
    /// The autopilot's clock at the last report, ms.
    last_ms: Option<u32>,
}

impl HoldReports {
    /// Whether a status is due at `now_ms` (the autopilot's clock, where it gives one), and
    /// how long after the last one, seconds (0 at the pause's start: the flight loop's status
    /// went out just before it).
    fn due(&mut self, began: bool, now_ms: Option<u32>) -> Option<f64> {
        let later_s = match (began, self.last_ms, now_ms) {
            (true, _, _) => 0.0,
            (false, Some(a), Some(b)) => f64::from(b.saturating_sub(a)) / 1e3,
            _ => return None,
        };
        if !began && self.every_s.is_none_or(|e| later_s < e) {
            return None;
        }
        self.last_ms = now_ms;
        Some(later_s)
    }
}

/// A [`Link`] pumped by a thread of its own, so that packets move while the flight loop
/// integrates and detects (it visits the link once an aperture): retransmissions, acks, SBD
/// sessions and mailbox checks keep their pace. Stopped when dropped or [`Pumped::stop`]ped.
#[derive(Debug)]
pub struct Pumped {
    /// Always there but in `stop`, which takes it out.
    link: Option<std::sync::Arc<std::sync::Mutex<Link>>>,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Pumped {
    /// How often the thread pumps.
    const PERIOD: std::time::Duration = std::time::Duration::from_millis(20);

    pub fn start(link: Link) -> Result<Pumped> {
        let link = std::sync::Arc::new(std::sync::Mutex::new(link));
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (l, s) = (link.clone(), stop.clone());
        let thread = std::thread::Builder::new().name("link".into()).spawn(move || {
            while !s.load(std::sync::atomic::Ordering::Relaxed) {
                // A poisoned lock means the flight loop panicked: nothing left to serve.
                let Ok(mut link) = l.lock() else { return };
                if let Err(e) = link.pump() {
                    tracing::warn!("link: {e:#}");
                }
                drop(link);
                std::thread::sleep(Self::PERIOD);
            }
        })?;
        Ok(Pumped { link: Some(link), stop, thread: Some(thread) })
    }

    /// `f` with the link (the pump thread waits meanwhile).
    pub fn with<R>(&self, f: impl FnOnce(&mut Link) -> R) -> R {
        let link = self.link.as_ref().expect("the link until stop");
        f(&mut link.lock().unwrap_or_else(std::sync::PoisonError::into_inner))
    }

    /// What orders wait, for the flight loop (`fly::FlightSetup::orders_waiting`). Nothing
    /// while the link's thread holds the link: the flight loop does not wait on it, and asks
    /// again with the next fix. It holds the link weakly, so that [`Pumped::stop`] still gets
    /// it back; after that, nothing.
    pub fn waiter(&self) -> crate::fly::OrdersWaiting {
        use crate::uplink::Waiting;
        let link = std::sync::Arc::downgrade(self.link.as_ref().expect("the link until stop"));
        crate::fly::OrdersWaiting(std::sync::Arc::new(move || {
            link.upgrade().and_then(|l| l.try_lock().ok().map(|l| l.waiting())).unwrap_or(Waiting::Nothing)
        }))
    }

    /// The flight loop's turn at the link: obeys the operator's orders (`obey_orders`); while
    /// paused, reports so at once and then every `status_every_s` (as in flight,
    /// `fly::FlightSetup::status_every_s`); the thread moves the packets.
    pub fn serve(
        &self,
        search: &mut crate::mission::Search,
        ap: &crate::autopilot::Autopilot,
        reserve_pct: u8,
        status_every_s: Option<f64>,
    ) {
        let grounded = || {
            ap.state().battery_pct.is_some_and(|b| b <= reserve_pct)
                || matches!(ap.health(), crate::autopilot::Health::HeartbeatLost(_))
        };
        let mut due = HoldReports { every_s: status_every_s, last_ms: None };
        let mut holding = |began: bool| {
            let st = ap.state();
            let Some(later_s) = due.due(began, st.position.map(|p| p.time_boot_ms)) else { return };
            if let Err(e) = self.with(|l| l.report_mode(proto::wire::FlightMode::Paused, later_s, st.battery_pct)) {
                tracing::warn!("the pause's status was not stored: {e:#}");
            }
        };
        obey_orders(&mut || self.with(Link::take_orders), search, &grounded, &mut holding);
    }

    /// Stops the thread and hands the link back (for [`Link::drain`] after the flight).
    pub fn stop(mut self) -> Link {
        self.halt();
        let link = self.link.take().expect("the link until stop");
        // The thread has ended: this is the only reference left.
        let m = std::sync::Arc::into_inner(link).expect("the link thread has ended");
        m.into_inner().unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    fn halt(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for Pumped {
    fn drop(&mut self) {
        self.halt();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Between the flight loop's visits the thread moves the packets: what is pushed reaches
    /// the ground's socket with no pump called, and the link comes back whole.
    /// A drone's link over UDP to a socket standing for the ground, its outbox in `dir`.
    fn udp_link(dir: &tempfile::TempDir, key: &MissionKey) -> (UdpSocket, Link) {
        let ground = UdpSocket::bind("127.0.0.1:0").unwrap();
        ground.set_read_timeout(Some(std::time::Duration::from_millis(100))).unwrap();
        let udp = UdpTransport::connect(ground.local_addr().unwrap(), key).unwrap();
        let cfg = proto::link::LinkConfig::lte();
        let link = Link::open(&dir.path().join("outbox.log"), key, DroneId(2), cfg, Carrier::Udp(udp)).unwrap();
        (ground, link)
    }

    #[test]
    fn a_pumped_link_sends_between_the_flight_loops_visits() {
        let dir = tempfile::tempdir().unwrap();
        let key = MissionKey::from_bytes([5; 32]);
        let (ground, link) = udp_link(&dir, &key);
        let pumped = Pumped::start(link).unwrap();
        for i in 0..3 {
            pumped.with(|l| l.push(&crate::linksim::alert(i))).unwrap();
        }
        let mut opener = Opener::new(&key, Direction::Downlink);
        let (mut seqs, mut buf, mut drone) = (std::collections::BTreeSet::new(), [0u8; 2048], None);
        let t0 = std::time::Instant::now();
        while seqs.len() < 3 {
            assert!(t0.elapsed() < std::time::Duration::from_secs(5), "only {seqs:?} arrived");
            if let Ok((n, from)) = ground.recv_from(&mut buf) {
                seqs.insert(opener.open(&buf[..n]).unwrap().header.seq);
                drone = Some(from);
            }
        }
        // An order from the ground: the flight loop's waiter sees it between visits, and a
        // visit takes it.
        let waiting = pumped.waiter();
        assert_eq!((waiting.0)(), crate::uplink::Waiting::Nothing);
        let mut sealer = proto::wire::Sealer::new(&key, DroneId(2), Direction::Uplink, 1);
        let pause = sealer.seal(&Message::Command(proto::MissionCommand::Pause)).unwrap().bytes;
        ground.send_to(&pause, drone.unwrap()).unwrap();
        let t1 = std::time::Instant::now();
        while (waiting.0)() != crate::uplink::Waiting::Urgent {
            assert!(t1.elapsed() < std::time::Duration::from_secs(5), "the order is not seen waiting");
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        let orders = pumped.with(Link::take_orders);
        assert!(matches!(orders[..], [Order::Command(proto::MissionCommand::Pause)]), "{orders:?}");
        assert_eq!((waiting.0)(), crate::uplink::Waiting::Nothing, "taken");
        // The waiter does not keep the link from the flight's end.
        let link = pumped.stop();
        assert_eq!(link.sender.pending(), 3, "nothing acknowledged, all held");
        assert_eq!((waiting.0)(), crate::uplink::Waiting::Nothing);
    }

    /// A pause is announced once however often it is ordered, and the wait ends with the
    /// resume, or when the drone is grounded.
    #[test]
    fn a_pause_is_announced_once_and_held_until_a_resume() {
        use proto::MissionCommand as C;
        let grid = proto::GridSpec::new(0.0, 0.0, 30.0, 2, 2).unwrap();
        for (orders, ends_grounded) in [
            (vec![vec![C::Pause], vec![C::Pause], vec![], vec![], vec![C::Resume]], false),
            (vec![vec![C::Pause], vec![], vec![]], true),
        ] {
            let mut search =
                crate::mission::Search::new(&proto::CellPriors::uniform(grid), crate::mission::SearchConfig::default());
            let mut queue: std::collections::VecDeque<Vec<Order>> =
                orders.into_iter().map(|o| o.into_iter().map(Order::Command).collect()).collect();
            let takes = std::cell::Cell::new(0);
            let mut take = || {
                takes.set(takes.get() + 1);
                queue.pop_front().unwrap_or_default()
            };
            // Grounded once the orders have run out (and, as a bound, after 100 visits).
            let grounded = || takes.get() >= if ends_grounded { 3 } else { 100 };
            let mut turns = Vec::new();
            obey_orders(&mut take, &mut search, &grounded, &mut |began| turns.push(began));
            assert_eq!(turns.iter().filter(|b| **b).count(), 1, "one pause announced: {turns:?}");
            assert!(turns[0], "at its start: {turns:?}");
            let held = if ends_grounded { 3 } else { 4 };
            assert_eq!(turns.len(), held, "every turn of the pause: {turns:?}");
            assert_eq!(takes.get(), if ends_grounded { 3 } else { 5 }, "held until the resume or the ground");
        }
    }

    /// While paused the ground hears where the drone holds: the last status again, its mode
    /// Paused; before any status there is nothing to say.
    #[test]
    fn a_pause_reports_the_last_status_again() {
        let dir = tempfile::tempdir().unwrap();
        let key = MissionKey::from_bytes([5; 32]);
        let (_ground, mut link) = udp_link(&dir, &key);
        assert_eq!(link.report_mode(proto::wire::FlightMode::Paused, 0.0, None).unwrap(), None);
        let status = proto::wire::Status {
            time_ds: 1234,
            east_dm: -400,
            north_dm: 250,
            up_dm: 350,
            agl_dm: 350,
            heading: 16_000,
            battery_pct: 64,
            mode: proto::wire::FlightMode::Scanning,
            cell: 3,
            distance_dm: 5000,
            frames: 300,
            detections: 2,
            confirmed: 1,
            coverage: proto::wire::CoverageChunk { first_cell: 0, total_cells: 0, bits: vec![] },
        };
        link.push(&Message::Status(status.clone())).unwrap();
        link.push(&crate::linksim::alert(1)).unwrap();
        let seq = link.report_mode(proto::wire::FlightMode::Paused, 0.0, None).unwrap().expect("a status to say again");
        let mut opener = Opener::new(&key, Direction::Downlink);
        let mut said =
            |link: &Link, seq: u32| match opener.open(link.sender.stored(seq).expect("queued")).unwrap().message {
                Message::Status(s) => s,
                other => panic!("not a status: {other:?}"),
            };
        let paused = proto::wire::Status { mode: proto::wire::FlightMode::Paused, ..status };
        assert_eq!(said(&link, seq), paused);
        // Held on: a minute later, the battery lower.
        let seq = link.report_mode(proto::wire::FlightMode::Paused, 60.0, Some(58)).unwrap().unwrap();
        assert_eq!(said(&link, seq), proto::wire::Status { time_ds: 1834, battery_pct: 58, ..paused });
    }

    /// A pause reports at its start, then every `every_s` of the autopilot's clock, not more
    /// often; without a period, or without the clock, only at its start.
    #[test]
    fn a_long_pause_reports_on_the_autopilots_clock() {
        let mut due = HoldReports { every_s: Some(10.0), last_ms: None };
        assert_eq!(due.due(false, Some(1_000)), None, "not before the pause's start");
        assert_eq!(due.due(true, Some(1_000)), Some(0.0));
        assert_eq!(due.due(false, Some(10_999)), None);
        assert_eq!(due.due(false, Some(11_000)), Some(10.0));
        assert_eq!(due.due(false, Some(15_000)), None);
        assert_eq!(due.due(false, None), None, "no clock, no report");
        assert_eq!(due.due(false, Some(23_500)), Some(12.5));
        // A pause after a resume starts afresh.
        assert_eq!(due.due(true, Some(90_000)), Some(0.0));
        assert_eq!(due.due(false, Some(95_000)), None);
        let mut once = HoldReports { every_s: None, last_ms: None };
        assert_eq!(once.due(true, Some(0)), Some(0.0));
        assert_eq!(once.due(false, Some(600_000)), None);
    }
}
