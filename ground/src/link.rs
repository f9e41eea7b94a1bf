//! The ground's end of the link: packets from any transport go through one [`proto::link::Inbox`]
//! into the [`Store`]; acknowledgements (sealed for the uplink) are produced only after the
//! packet's transaction committed. Transports: UDP datagrams, and Iridium SBD through the
//! RockBLOCK web services (delivery webhook in, mobile-terminated HTTP API out).
//!
//! The uplink (operator priors and commands) goes through one [`proto::link::Sender`] per drone
//! whose unacknowledged messages live in the database (`uplink_outbox`), so a restarted ground
//! resends them; acknowledgements to the drone are sealed by the same sender, unstored. Uplink
//! sequence numbers are reserved in blocks in the database before use, so none is ever reused.

use crate::store::{Committed, Incoming, Store, StoreError};
use proto::link::{Inbox, LinkConfig, Received, Sender, Stored};
use proto::wire::{Kind, Message, MissionKey, Opener, Sealer};
use proto::{Direction, DroneId};
use serde::Serialize;
use std::collections::HashMap;

/// Uplink sequence numbers reserved in the database at a time.
const UPLINK_BLOCK: u32 = 256;

/// Where an uplink message (or a set of them, a priors revision) stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum UplinkState {
    /// Never meant for the drone (the default priors).
    Local,
    Queued,
    /// Transmitted at least once, not yet acknowledged.
    Sent,
    Acknowledged,
    /// Replaced by a newer revision before the drone acknowledged it.
    Superseded,
}

/// A drone's uplink sender and the end of its reserved sequence block.
#[derive(Debug)]
struct Uplink {
    sender: Sender,
    limit: u32,
}

/// The uplink sender's persistence: the `uplink_outbox` table.
struct SqlUplink<'a> {
    store: &'a Store,
    drone: DroneId,
}

impl proto::link::Store for SqlUplink<'_> {
    fn put(&mut self, m: &Stored) -> Result<(), String> {
        self.store.uplink_put(self.drone, m).map_err(|e| e.to_string())
    }
    fn remove(&mut self, seq: u32) -> Result<(), String> {
        self.store.uplink_remove(self.drone, seq).map_err(|e| e.to_string())
    }
}

/// What one received datagram did.
#[derive(Debug, Default)]
pub struct Outcome {
    /// Sealed packets due to drones now.
    pub out: Vec<(DroneId, Vec<u8>)>,
    /// The messages just committed (new, authentic), for live events.
    pub committed: Vec<(DroneId, Message)>,
    /// Uplink messages the drone's acknowledgement settled.
    pub settled: usize,
    /// Datagrams refused because their drone is in no mission of this station.
    pub unknown: Vec<DroneId>,
}

/// A drone that sends but is in no mission: refused, unacknowledged (so it keeps its packets
/// and resends them), and shown to the operator, who can add a mission for it.
#[derive(Debug, Clone, Copy, Serialize, Default)]
pub struct UnknownDrone {
    pub packets: u64,
    /// Seconds since its last packet.
    pub ago_s: f64,
}

/// Link statistics, as `/api/link` serves them.
#[derive(Debug, Clone, Serialize, Default)]
pub struct LinkStats {
    pub accepted: u64,
    pub duplicates: u64,
    pub rejected: proto::wire::RejectCounts,
    pub acks_sent: u64,
    /// Seconds since the last authentic packet per drone.
    pub last_contact_s: HashMap<u16, f64>,
    pub packets: Vec<(String, u64)>,
    pub evidence_bundles: u64,
    /// Uplink messages waiting for each drone's acknowledgement.
    pub uplink_pending: HashMap<u16, usize>,
    pub uplink_retransmissions: u64,
    /// Drones heard from that are in no mission, by drone.
    pub unknown_drones: HashMap<u16, UnknownDrone>,
}

/// Inbox, store and uplink sealers of one mission.
#[derive(Debug)]
pub struct LinkState {
    pub store: Store,
    inbox: Inbox,
    key: MissionKey,
    uplink_cfg: LinkConfig,
    uplink: HashMap<DroneId, Uplink>,
    last_contact: HashMap<DroneId, f64>,
    /// Drones some mission names, as last read from the store (missions are never deleted,
    /// so it only grows: a drone not in it is looked up again before it is refused).
    known: std::collections::HashSet<DroneId>,
    /// Packets refused and the time of the last, per drone in no mission.
    unknown: HashMap<DroneId, (u64, f64)>,
    acks_sent: u64,
}

impl LinkState {
    /// Opens the inbox over `store`, restoring what it committed before and the uplink
    /// messages still unacknowledged. `uplink_cfg` paces the uplink (its MTU at most
    /// [`proto::wire::UPLINK_MAX`]).
    pub fn new(key: MissionKey, store: Store, uplink_cfg: LinkConfig) -> Result<LinkState, StoreError> {
        let mut inbox = Inbox::new(Opener::new(&key, Direction::Downlink));
        let mut by_drone: HashMap<DroneId, Vec<u32>> = HashMap::new();
        for (d, s) in store.committed()? {
            by_drone.entry(d).or_default().push(s);
        }
        for (d, seqs) in by_drone {
            inbox.restore(d, seqs);
        }
        let mut st = LinkState {
            store,
            inbox,
            key,
            uplink_cfg,
            uplink: HashMap::new(),
            last_contact: HashMap::new(),
            known: std::collections::HashSet::new(),
            unknown: HashMap::new(),
            acks_sent: 0,
        };
        let mut pending: HashMap<DroneId, Vec<Stored>> = HashMap::new();
        for (d, m) in st.store.uplink_pending()? {
            pending.entry(d).or_default().push(m);
        }
        for (d, stored) in pending {
            let first = st.store.reserve_uplink(d, UPLINK_BLOCK)?;
            let sealer = Sealer::new(&st.key, d, Direction::Uplink, first);
            let sender = Sender::restore(sealer, st.uplink_cfg.clone(), stored);
            st.uplink.insert(d, Uplink { sender, limit: first + UPLINK_BLOCK });
        }
        Ok(st)
    }

    /// The drone's uplink sender, with sequence numbers reserved for its next message.
    fn uplink_mut(&mut self, drone: DroneId) -> Result<&mut Uplink, StoreError> {
        if !self.uplink.contains_key(&drone) {
            let first = self.store.reserve_uplink(drone, UPLINK_BLOCK)?;
            let sealer = Sealer::new(&self.key, drone, Direction::Uplink, first);
            let sender = Sender::new(sealer, self.uplink_cfg.clone());
            self.uplink.insert(drone, Uplink { sender, limit: first + UPLINK_BLOCK });
        }
        let u = self.uplink.get_mut(&drone).expect("inserted above");
        if u.sender.next_seq() >= u.limit {
            // The sealer counts on contiguously: the next block starts where this one ends.
            let first = self.store.reserve_uplink(drone, UPLINK_BLOCK)?;
            u.limit = first.max(u.sender.next_seq()) + UPLINK_BLOCK;
        }
        Ok(u)
    }

    fn seal_uplink(&mut self, drone: DroneId, msg: &Message) -> Result<Vec<u8>, StoreError> {
        let u = self.uplink_mut(drone)?;
        let bytes = u.sender.seal_unreliable(msg).map_err(|e| StoreError::Seal(e.to_string()))?;
        self.acks_sent += 1;
        Ok(bytes)
    }

    /// Queues a message for the drone (stored until it acknowledges); returns its sequence.
    pub fn queue(&mut self, drone: DroneId, msg: &Message) -> Result<u32, StoreError> {
        self.uplink_mut(drone)?;
        let u = self.uplink.get_mut(&drone).expect("created above");
        let mut db = SqlUplink { store: &self.store, drone };
        u.sender.push(msg, &mut db).map_err(|e| StoreError::Seal(e.to_string()))
    }

    /// Drops the drone's unacknowledged uplink messages of `kind` (older priors).
    pub fn drop_uplink(&mut self, drone: DroneId, kind: Kind) -> Result<usize, StoreError> {
        let Some(u) = self.uplink.get_mut(&drone) else { return Ok(0) };
        let mut db = SqlUplink { store: &self.store, drone };
        u.sender.drop_pending(kind, &mut db).map_err(|e| StoreError::Seal(e.to_string()))
    }

    /// Where a set of uplink messages stands (all acknowledged, some not yet sent, ...).
    pub fn uplink_state(&self, drone: DroneId, seqs: &[u32]) -> UplinkState {
        if seqs.is_empty() {
            return UplinkState::Local;
        }
        let Some(u) = self.uplink.get(&drone) else { return UplinkState::Acknowledged };
        let sends: Vec<u32> = seqs.iter().filter_map(|s| u.sender.sends(*s)).collect();
        if sends.is_empty() {
            UplinkState::Acknowledged
        } else if sends.contains(&0) {
            UplinkState::Queued
        } else {
            UplinkState::Sent
        }
    }

    /// Uplink messages waiting for the drone's acknowledgement.
    pub fn uplink_pending(&self, drone: DroneId) -> usize {
        self.uplink.get(&drone).map_or(0, |u| u.sender.pending())
    }

    /// Takes one datagram; returns what is due to drones now and what was committed.
    /// `reachable` says which drones the caller has a route to.
    pub fn receive(
        &mut self,
        bytes: &[u8],
        transport: &str,
        now_s: f64,
        reachable: &dyn Fn(DroneId) -> bool,
    ) -> Result<Outcome, StoreError> {
        self.receive_batch(&[bytes], transport, now_s, reachable)
    }

    /// Takes a burst of datagrams, committed in one transaction (one disk sync), then
    /// acknowledged.
    pub fn receive_batch(
        &mut self,
        datagrams: &[&[u8]],
        transport: &str,
        now_s: f64,
        reachable: &dyn Fn(DroneId) -> bool,
    ) -> Result<Outcome, StoreError> {
        let mut outcome = Outcome::default();
        let mut fresh: Vec<(usize, proto::wire::Opened)> = Vec::new();
        for (k, bytes) in datagrams.iter().enumerate() {
            // Refused before opening, so that its sequence number is not marked as seen: once
            // a mission names the drone, the resend is accepted. (The header's drone is not yet
            // authenticated here; a forger gains nothing, the packet is refused either way.)
            if let Ok(h) = proto::wire::Header::parse(bytes)
                && !self.is_known(h.drone)?
            {
                let u = self.unknown.entry(h.drone).or_default();
                if u.0 == 0 {
                    tracing::warn!("drone {} sends but is in no mission; its packets are refused", h.drone.0);
                }
                *u = (u.0 + 1, now_s);
                self.store.count("rejected/unknown_drone", 1)?;
                outcome.unknown.push(h.drone);
                continue;
            }
            match self.inbox.receive(bytes, now_s) {
                Received::New(o) => {
                    self.last_contact.insert(o.header.drone, now_s);
                    fresh.push((k, *o));
                }
                Received::Duplicate { drone, .. } => {
                    self.last_contact.insert(drone, now_s);
                }
                Received::Rejected(e) => {
                    tracing::info!("rejected a packet: {e}");
                    self.store.count(&format!("rejected/{}", reject_name(&e)), 1)?;
                }
            }
        }
        let items: Vec<Incoming> = fresh
            .iter()
            .map(|(k, o)| Incoming {
                drone: o.header.drone,
                seq: o.header.seq,
                raw: datagrams[*k],
                msg: &o.message,
                transport,
                now_s,
            })
            .collect();
        let results = self.store.commit_batch(&items)?;
        for ((_, o), c) in fresh.into_iter().zip(results) {
            let (drone, seq) = (o.header.drone, o.header.seq);
            if let Message::Ack(a) = &o.message {
                // An ack needs no ack of its own (that would never end).
                self.inbox.commit_quiet(drone, seq);
                if c == Committed::New
                    && let Some(u) = self.uplink.get_mut(&drone)
                {
                    let mut db = SqlUplink { store: &self.store, drone };
                    outcome.settled += u.sender.on_ack(a, &mut db).map_err(|e| StoreError::Seal(e.to_string()))?;
                }
            } else {
                self.inbox.commit(drone, seq, now_s);
            }
            if c == Committed::New {
                outcome.committed.push((drone, o.message));
            } else {
                tracing::debug!("packet {drone:?}/{seq} was already in the database");
            }
        }
        outcome.out = self.poll(now_s, reachable)?;
        Ok(outcome)
    }

    /// Acknowledgements that fell due, then uplink messages the budget allows, for drones the
    /// caller can reach (an unreachable drone's messages wait, unsent, for its first packet).
    pub fn poll(
        &mut self,
        now_s: f64,
        reachable: &dyn Fn(DroneId) -> bool,
    ) -> Result<Vec<(DroneId, Vec<u8>)>, StoreError> {
        let acks = self.inbox.poll_acks(now_s);
        let mut out = Vec::new();
        for (d, a) in acks {
            out.push((d, self.seal_uplink(d, &Message::Ack(a))?));
        }
        for (d, u) in &mut self.uplink {
            if !reachable(*d) {
                continue;
            }
            while let Some(pkt) = u.sender.poll_transmit(now_s) {
                out.push((*d, pkt));
            }
        }
        Ok(out)
    }

    pub fn is_committed(&self, drone: DroneId, seq: u32) -> bool {
        self.inbox.is_committed(drone, seq)
    }

    /// Whether some mission names `drone`; the store is read only for a drone not seen in one
    /// yet (a mission may have been added since, by the API or the CLI).
    fn is_known(&mut self, drone: DroneId) -> Result<bool, StoreError> {
        if !self.known.contains(&drone) {
            self.known = self.store.mission_drones()?;
        }
        Ok(self.known.contains(&drone))
    }

    pub fn stats(&self, now_s: f64) -> Result<LinkStats, StoreError> {
        Ok(LinkStats {
            accepted: self.inbox.accepted,
            duplicates: self.inbox.duplicates,
            rejected: self.inbox.rejected(),
            acks_sent: self.acks_sent,
            last_contact_s: self.last_contact.iter().map(|(d, t)| (d.0, now_s - t)).collect(),
            packets: self.store.packet_counts()?,
            evidence_bundles: self.store.evidence_count()?,
            uplink_pending: self.uplink.iter().map(|(d, u)| (d.0, u.sender.pending())).collect(),
            uplink_retransmissions: self.uplink.values().map(|u| u.sender.stats.retransmissions).sum(),
            unknown_drones: self
                .unknown
                .iter()
                .map(|(d, (packets, at))| (d.0, UnknownDrone { packets: *packets, ago_s: now_s - at }))
                .collect(),
        })
    }
}

fn reject_name(e: &proto::wire::OpenError) -> &'static str {
    use proto::wire::OpenError::*;
    match e {
        Truncated { .. } => "truncated",
        Oversize { .. } => "oversize",
        UnknownVersion(_) => "unknown_version",
        UnknownKind(_) => "unknown_kind",
        WrongDirection { .. } => "wrong_direction",
        Forged => "forged",
        Replay { .. } => "replayed",
        Malformed => "malformed",
    }
}

/// A RockBLOCK delivery (mobile-originated message), as the webhook posts it.
#[derive(Debug, Clone, serde::Deserialize)]
pub struct RockBlockDelivery {
    pub imei: String,
    #[serde(default)]
    pub serial: Option<String>,
    #[serde(default)]
    pub momsn: Option<String>,
    #[serde(default)]
    pub transmit_time: Option<String>,
    #[serde(default)]
    pub iridium_latitude: Option<String>,
    #[serde(default)]
    pub iridium_longitude: Option<String>,
    #[serde(default)]
    pub iridium_cep: Option<String>,
    /// The message, hex.
    pub data: String,
}

/// Where mobile-terminated messages go: the RockBLOCK HTTP API
/// (`https://rockblock.rock7.com/rockblock/MT`), or a stand-in.
#[derive(Debug, Clone)]
pub struct RockBlockMt {
    pub endpoint: String,
    pub username: String,
    pub password: String,
    /// Root certificates (PEM) to trust instead of the bundled public ones, for an endpoint
    /// behind a private CA.
    pub ca_pem: Option<Vec<u8>>,
}

impl RockBlockMt {
    /// Checks the endpoint before any message goes: HTTPS, or plain HTTP to this machine only
    /// (the form carries the account's password).
    pub fn check(&self) -> Result<(), String> {
        let Some((scheme, rest)) = self.endpoint.split_once("://") else {
            return Err(format!("RockBLOCK MT endpoint {:?} is not a URL", self.endpoint));
        };
        let host = rest.split(['/', '?']).next().unwrap_or("");
        let host = host.rsplit_once(':').map_or(host, |(h, p)| if p.parse::<u16>().is_ok() { h } else { host });
        let loopback = host == "localhost"
            || host.trim_matches(['[', ']']).parse::<std::net::IpAddr>().is_ok_and(|a| a.is_loopback());
        match scheme {
            "https" => Ok(()),
            "http" if loopback => Ok(()),
            "http" => Err(format!(
                "RockBLOCK MT endpoint {}: plain HTTP would send the account's password in clear; use https://",
                self.endpoint
            )),
            _ => Err(format!("RockBLOCK MT endpoint {}: only https:// (or http:// to this machine)", self.endpoint)),
        }
    }

    /// An HTTP client verifying the endpoint's certificate against the bundled public roots
    /// (Mozilla's, compiled in) or `ca_pem`.
    fn agent(&self) -> Result<ureq::Agent, String> {
        use ureq::tls::{PemItem, RootCerts, TlsConfig, TlsProvider};
        let roots = match &self.ca_pem {
            Some(pem) => {
                let certs: Vec<_> = ureq::tls::parse_pem(pem)
                    .filter_map(|i| match i {
                        Ok(PemItem::Certificate(c)) => Some(c),
                        _ => None,
                    })
                    .collect();
                if certs.is_empty() {
                    return Err("the RockBLOCK CA file holds no PEM certificate".into());
                }
                RootCerts::new_with_certs(&certs)
            }
            None => RootCerts::WebPki,
        };
        // ring: rustls marks it deprecated for lacking post-quantum key exchange, which a form
        // post to RockBLOCK does not need; aws-lc-rs (which has it) is a long C build on CI.
        #[allow(deprecated)]
        let provider = std::sync::Arc::new(rustls::crypto::ring::default_provider());
        let tls = TlsConfig::builder()
            .provider(TlsProvider::Rustls)
            .root_certs(roots)
            .unversioned_rustls_crypto_provider(provider)
            .build();
        Ok(ureq::Agent::config_builder()
            .tls_config(tls)
            .timeout_global(Some(std::time::Duration::from_secs(30)))
            .build()
            .new_agent())
    }

    /// Sends one MT message; the API answers `OK,<id>` or `FAILED,<code>[,<text>]`.
    pub fn send(&self, imei: &str, data: &[u8]) -> Result<String, String> {
        self.check()?;
        let form = [
            ("imei", imei.to_string()),
            ("username", self.username.clone()),
            ("password", self.password.clone()),
            ("data", hex::encode(data)),
        ];
        let body = self
            .agent()?
            .post(&self.endpoint)
            .send_form(form.iter().map(|(k, v)| (*k, v.as_str())))
            .map_err(|e| format!("RockBLOCK MT request to {}: {e}", self.endpoint))?
            .into_body()
            .read_to_string()
            .map_err(|e| format!("RockBLOCK MT answer: {e}"))?;
        let body = body.trim().to_string();
        if let Some(id) = body.strip_prefix("OK,") {
            Ok(id.to_string())
        } else {
            Err(format!("RockBLOCK MT refused: {body}"))
        }
    }
}
