//! The ground's end of the link: packets from any transport go through one [`proto::link::Inbox`]
//! into the [`Store`]; acknowledgements (sealed for the uplink) are produced only after the
//! packet's transaction committed. Transports: UDP datagrams, and Iridium SBD through the
//! RockBLOCK web services (delivery webhook in, mobile-terminated HTTP API out).

use crate::store::{Committed, Store, StoreError};
use proto::link::{Inbox, Received};
use proto::wire::{Message, MissionKey, Opener, Sealer};
use proto::{Direction, DroneId};
use serde::Serialize;
use std::collections::HashMap;

/// Uplink sequence numbers reserved in the database at a time.
const UPLINK_BLOCK: u32 = 64;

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
}

/// Inbox, store and uplink sealers of one mission.
#[derive(Debug)]
pub struct LinkState {
    pub store: Store,
    inbox: Inbox,
    key: MissionKey,
    uplink: HashMap<DroneId, (Sealer, u32)>,
    last_contact: HashMap<DroneId, f64>,
    acks_sent: u64,
}

impl LinkState {
    /// Opens the inbox over `store`, restoring what it committed before.
    pub fn new(key: MissionKey, store: Store) -> Result<LinkState, StoreError> {
        let mut inbox = Inbox::new(Opener::new(&key, Direction::Downlink));
        let mut by_drone: HashMap<DroneId, Vec<u32>> = HashMap::new();
        for (d, s) in store.committed()? {
            by_drone.entry(d).or_default().push(s);
        }
        for (d, seqs) in by_drone {
            inbox.restore(d, seqs);
        }
        Ok(LinkState { store, inbox, key, uplink: HashMap::new(), last_contact: HashMap::new(), acks_sent: 0 })
    }

    fn seal_uplink(&mut self, drone: DroneId, msg: &Message) -> Result<Vec<u8>, StoreError> {
        let needs = match self.uplink.get(&drone) {
            Some((s, limit)) => s.next_seq() >= *limit,
            None => true,
        };
        if needs {
            let first = self.store.reserve_uplink(drone, UPLINK_BLOCK)?;
            self.uplink.insert(drone, (Sealer::new(&self.key, drone, Direction::Uplink, first), first + UPLINK_BLOCK));
        }
        let (s, _) = self.uplink.get_mut(&drone).expect("inserted above");
        let sealed = s.seal(msg).map_err(|e| StoreError::Seal(e.to_string()))?;
        self.acks_sent += 1;
        Ok(sealed.bytes)
    }

    /// Takes one datagram; returns acknowledgements due now (drone, sealed packet).
    pub fn receive(
        &mut self,
        bytes: &[u8],
        transport: &str,
        now_s: f64,
    ) -> Result<Vec<(DroneId, Vec<u8>)>, StoreError> {
        match self.inbox.receive(bytes, now_s) {
            Received::New(o) => {
                let (drone, seq) = (o.header.drone, o.header.seq);
                self.last_contact.insert(drone, now_s);
                let c = self.store.commit(drone, seq, bytes, &o.message, transport, now_s)?;
                if c == Committed::Duplicate {
                    tracing::debug!("packet {drone:?}/{seq} was already in the database");
                }
                self.inbox.commit(drone, seq, now_s);
            }
            Received::Duplicate { drone, .. } => {
                self.last_contact.insert(drone, now_s);
            }
            Received::Rejected(e) => {
                tracing::info!("rejected a packet: {e}");
                self.store.count(&format!("rejected/{}", reject_name(&e)), 1)?;
            }
        }
        self.poll(now_s)
    }

    /// Acknowledgements that fell due.
    pub fn poll(&mut self, now_s: f64) -> Result<Vec<(DroneId, Vec<u8>)>, StoreError> {
        let acks = self.inbox.poll_acks(now_s);
        let mut out = Vec::new();
        for (d, a) in acks {
            out.push((d, self.seal_uplink(d, &Message::Ack(a))?));
        }
        Ok(out)
    }

    pub fn is_committed(&self, drone: DroneId, seq: u32) -> bool {
        self.inbox.is_committed(drone, seq)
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

/// Where mobile-terminated messages go (the RockBLOCK HTTP API, or a local stand-in).
#[derive(Debug, Clone)]
pub struct RockBlockMt {
    pub endpoint: String,
    pub username: String,
    pub password: String,
}

impl RockBlockMt {
    /// Sends one MT message; the API answers `OK,<id>` or `FAILED,<code>[,<text>]`.
    pub fn send(&self, imei: &str, data: &[u8]) -> Result<String, String> {
        let form = [
            ("imei", imei.to_string()),
            ("username", self.username.clone()),
            ("password", self.password.clone()),
            ("data", hex::encode(data)),
        ];
        let body = ureq::post(&self.endpoint)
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
