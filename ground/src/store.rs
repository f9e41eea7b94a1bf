//! The ground's state in SQLite (embedded, WAL): every packet received (raw and decoded),
//! detections with every look, evidence fragments (partial bundles survive restarts) and
//! reassembled bundles, status history, link statistics, and the uplink sequence numbers.
//! A packet is committed in one transaction with everything it changes; only then is it
//! acknowledged to the drone.

use proto::DroneId;
use proto::wire::{EvidenceFragment, Kind, Message, Reassembler};
use rusqlite::{Connection, OptionalExtension, params};
use serde::Serialize;
use std::path::Path;

/// Schema migrations, applied in order; `PRAGMA user_version` records how many ran.
const MIGRATIONS: &[&str] = &[
    r#"
CREATE TABLE packets (
    id INTEGER PRIMARY KEY,
    drone INTEGER NOT NULL,
    seq INTEGER NOT NULL,
    kind TEXT NOT NULL,
    received_at REAL NOT NULL,
    transport TEXT NOT NULL,
    raw BLOB NOT NULL,
    decoded TEXT NOT NULL,
    UNIQUE (drone, seq)
);
CREATE TABLE detections (
    drone INTEGER NOT NULL,
    detection INTEGER NOT NULL,
    state TEXT NOT NULL,
    east REAL NOT NULL, north REAL NOT NULL, up REAL NOT NULL,
    confidence REAL NOT NULL,
    cell INTEGER,
    first_time_s REAL NOT NULL,
    last_time_s REAL NOT NULL,
    PRIMARY KEY (drone, detection)
);
CREATE TABLE detection_samples (
    drone INTEGER NOT NULL,
    detection INTEGER NOT NULL,
    sample INTEGER NOT NULL,
    verdict TEXT NOT NULL,
    time_s REAL NOT NULL,
    confidence REAL NOT NULL,
    east REAL NOT NULL, north REAL NOT NULL, up REAL NOT NULL,
    box_w REAL NOT NULL, box_h REAL NOT NULL,
    frames INTEGER NOT NULL,
    PRIMARY KEY (drone, detection, sample)
);
CREATE TABLE thumbnails (
    drone INTEGER NOT NULL, detection INTEGER NOT NULL, sample INTEGER NOT NULL,
    body TEXT NOT NULL,
    PRIMARY KEY (drone, detection, sample)
);
CREATE TABLE evidence_fragments (
    drone INTEGER NOT NULL, detection INTEGER NOT NULL, sample INTEGER NOT NULL,
    idx INTEGER NOT NULL, count INTEGER NOT NULL, total_len INTEGER NOT NULL,
    data BLOB NOT NULL,
    PRIMARY KEY (drone, detection, sample, idx)
);
CREATE TABLE evidence (
    drone INTEGER NOT NULL, detection INTEGER NOT NULL, sample INTEGER NOT NULL,
    bundle BLOB NOT NULL,
    PRIMARY KEY (drone, detection, sample)
);
CREATE TABLE status (
    id INTEGER PRIMARY KEY,
    drone INTEGER NOT NULL,
    time_s REAL NOT NULL,
    east REAL NOT NULL, north REAL NOT NULL, up REAL NOT NULL,
    battery_pct INTEGER NOT NULL,
    mode TEXT NOT NULL,
    body TEXT NOT NULL
);
CREATE TABLE counters (name TEXT PRIMARY KEY, value INTEGER NOT NULL);
"#,
    r#"
CREATE TABLE users (
    name TEXT PRIMARY KEY,
    role TEXT NOT NULL CHECK (role IN ('operator', 'team')),
    hash TEXT NOT NULL,
    created_at REAL NOT NULL
);
CREATE TABLE sessions (
    token_hash BLOB PRIMARY KEY,
    name TEXT NOT NULL REFERENCES users (name) ON DELETE CASCADE,
    expires_at REAL NOT NULL
);
"#,
];

/// Who may do what: operators edit priors, send commands and manage users; team members read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    Operator,
    Team,
}

impl Role {
    fn as_str(self) -> &'static str {
        match self {
            Role::Operator => "operator",
            Role::Team => "team",
        }
    }

    fn parse(s: &str) -> Option<Role> {
        match s {
            "operator" => Some(Role::Operator),
            "team" => Some(Role::Team),
            _ => None,
        }
    }
}

fn unix_now() -> f64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
}

/// Session tokens are stored hashed, so a copy of the database opens no session.
fn token_hash(token: &str) -> Vec<u8> {
    use blake2::Digest;
    blake2::Blake2s256::digest(token.as_bytes()).to_vec()
}

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("database: {0}")]
    Sql(#[from] rusqlite::Error),
    #[error("the database was written by a newer aos-ground (schema {found}, this one knows {known})")]
    TooNew { found: usize, known: usize },
    #[error("cannot encode: {0}")]
    Json(#[from] serde_json::Error),
    #[error("cannot seal: {0}")]
    Seal(String),
    #[error("{0}")]
    User(String),
}

/// What committing a packet did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Committed {
    New,
    /// (drone, seq) was already in the database.
    Duplicate,
}

/// A detection as the API lists it.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct DetectionRow {
    pub drone: u16,
    pub detection: u16,
    pub state: String,
    pub east: f64,
    pub north: f64,
    pub up: f64,
    pub confidence: f64,
    pub looks: usize,
    pub evidence: bool,
}

#[derive(Debug)]
pub struct Store {
    conn: Connection,
}

fn kind_name(k: Kind) -> &'static str {
    k.name()
}

impl Store {
    pub fn open(path: &Path) -> Result<Store, StoreError> {
        let conn = Connection::open(path)?;
        conn.pragma_update(None, "journal_mode", "WAL")?;
        conn.pragma_update(None, "synchronous", "FULL")?;
        conn.busy_timeout(std::time::Duration::from_secs(5))?;
        let version: i64 = conn.pragma_query_value(None, "user_version", |r| r.get(0))?;
        let version = version.max(0) as usize;
        if version > MIGRATIONS.len() {
            return Err(StoreError::TooNew { found: version, known: MIGRATIONS.len() });
        }
        for (i, m) in MIGRATIONS.iter().enumerate().skip(version) {
            let tx = conn.unchecked_transaction()?;
            tx.execute_batch(m)?;
            tx.pragma_update(None, "user_version", (i + 1) as i64)?;
            tx.commit()?;
        }
        Ok(Store { conn })
    }

    /// Every (drone, seq) committed, to restore the inbox after a restart.
    pub fn committed(&self) -> Result<Vec<(DroneId, u32)>, StoreError> {
        let mut st = self.conn.prepare("SELECT drone, seq FROM packets")?;
        let rows = st.query_map([], |r| Ok((DroneId(r.get(0)?), r.get(1)?)))?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    /// Commits a packet and its effects in one transaction.
    pub fn commit(
        &mut self,
        drone: DroneId,
        seq: u32,
        raw: &[u8],
        msg: &Message,
        transport: &str,
        now_s: f64,
    ) -> Result<Committed, StoreError> {
        let tx = self.conn.transaction()?;
        let exists: Option<i64> = tx
            .query_row("SELECT id FROM packets WHERE drone = ?1 AND seq = ?2", params![drone.0, seq], |r| r.get(0))
            .optional()?;
        if exists.is_some() {
            return Ok(Committed::Duplicate);
        }
        tx.execute(
            "INSERT INTO packets (drone, seq, kind, received_at, transport, raw, decoded) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
            params![drone.0, seq, kind_name(msg.kind()), now_s, transport, raw, serde_json::to_string(msg)?],
        )?;
        match msg {
            Message::Alert(a) => {
                let i = a.info();
                let verdict = serde_json::to_value(i.verdict)?.as_str().unwrap_or("candidate").to_string();
                tx.execute(
                    "INSERT OR REPLACE INTO detection_samples VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12)",
                    params![
                        drone.0,
                        i.detection.0,
                        i.sample,
                        verdict,
                        i.time_s,
                        f64::from(i.confidence),
                        i.position.e,
                        i.position.n,
                        i.position.u,
                        f64::from(i.box_w),
                        f64::from(i.box_h),
                        i.frames
                    ],
                )?;
                // The detection follows its newest look (samples may arrive in any order).
                tx.execute(
                    "INSERT INTO detections VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?9)
                     ON CONFLICT (drone, detection) DO UPDATE SET
                       state = CASE WHEN excluded.last_time_s >= last_time_s THEN excluded.state ELSE state END,
                       east = CASE WHEN excluded.last_time_s >= last_time_s THEN excluded.east ELSE east END,
                       north = CASE WHEN excluded.last_time_s >= last_time_s THEN excluded.north ELSE north END,
                       up = CASE WHEN excluded.last_time_s >= last_time_s THEN excluded.up ELSE up END,
                       confidence = CASE WHEN excluded.last_time_s >= last_time_s THEN excluded.confidence ELSE confidence END,
                       first_time_s = MIN(first_time_s, excluded.first_time_s),
                       last_time_s = MAX(last_time_s, excluded.last_time_s)",
                    params![
                        drone.0,
                        i.detection.0,
                        verdict,
                        i.position.e,
                        i.position.n,
                        i.position.u,
                        f64::from(i.confidence),
                        i.cell.map(|c| c.0),
                        i.time_s
                    ],
                )?;
            }
            Message::AlertThumb(t) => {
                tx.execute(
                    "INSERT OR REPLACE INTO thumbnails VALUES (?1, ?2, ?3, ?4)",
                    params![drone.0, t.detection, t.sample, serde_json::to_string(t)?],
                )?;
            }
            Message::Evidence(f) => {
                tx.execute(
                    "INSERT OR IGNORE INTO evidence_fragments VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
                    params![drone.0, f.detection, f.sample, f.index, f.count, f.total_len, f.data],
                )?;
                assemble(&tx, drone, f)?;
            }
            Message::Status(s) => {
                let q = proto::wire::quant::from_dm;
                tx.execute(
                    "INSERT INTO status (drone, time_s, east, north, up, battery_pct, mode, body) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
                    params![
                        drone.0,
                        proto::wire::quant::from_deciseconds(s.time_ds),
                        q(s.east_dm.into()),
                        q(s.north_dm.into()),
                        q(s.up_dm.into()),
                        s.battery_pct,
                        serde_json::to_value(s.mode)?.as_str().unwrap_or("?"),
                        serde_json::to_string(s)?
                    ],
                )?;
            }
            Message::Priors(_) | Message::Command(_) | Message::Ack(_) => {}
        }
        tx.commit()?;
        Ok(Committed::New)
    }

    pub fn detections(&self) -> Result<Vec<DetectionRow>, StoreError> {
        let mut st = self.conn.prepare(
            "SELECT d.drone, d.detection, d.state, d.east, d.north, d.up, d.confidence,
                    (SELECT COUNT(*) FROM detection_samples s WHERE s.drone = d.drone AND s.detection = d.detection),
                    EXISTS (SELECT 1 FROM evidence e WHERE e.drone = d.drone AND e.detection = d.detection)
             FROM detections d ORDER BY d.first_time_s, d.drone, d.detection",
        )?;
        let rows = st.query_map([], |r| {
            Ok(DetectionRow {
                drone: r.get(0)?,
                detection: r.get(1)?,
                state: r.get(2)?,
                east: r.get(3)?,
                north: r.get(4)?,
                up: r.get(5)?,
                confidence: r.get(6)?,
                looks: r.get::<_, i64>(7)? as usize,
                evidence: r.get(8)?,
            })
        })?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    /// Packets committed per kind.
    pub fn packet_counts(&self) -> Result<Vec<(String, u64)>, StoreError> {
        let mut st = self.conn.prepare("SELECT kind, COUNT(*) FROM packets GROUP BY kind ORDER BY kind")?;
        let rows = st.query_map([], |r| Ok((r.get(0)?, r.get::<_, i64>(1)? as u64)))?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    pub fn evidence_count(&self) -> Result<u64, StoreError> {
        Ok(self.conn.query_row("SELECT COUNT(*) FROM evidence", [], |r| r.get::<_, i64>(0))? as u64)
    }

    /// Adds to a persistent counter (link statistics).
    pub fn count(&self, name: &str, by: u64) -> Result<(), StoreError> {
        self.conn.execute(
            "INSERT INTO counters VALUES (?1, ?2) ON CONFLICT (name) DO UPDATE SET value = value + excluded.value",
            params![name, by as i64],
        )?;
        Ok(())
    }

    pub fn counters(&self) -> Result<Vec<(String, u64)>, StoreError> {
        let mut st = self.conn.prepare("SELECT name, value FROM counters ORDER BY name")?;
        let rows = st.query_map([], |r| Ok((r.get(0)?, r.get::<_, i64>(1)? as u64)))?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    /// Reserves uplink sequence numbers for `drone` (persisted before use, so a restarted
    /// ground never reuses one); returns the first of `n`.
    pub fn reserve_uplink(&self, drone: DroneId, n: u32) -> Result<u32, StoreError> {
        let name = format!("uplink_next_seq/{}", drone.0);
        let tx = self.conn.unchecked_transaction()?;
        let cur: Option<i64> =
            tx.query_row("SELECT value FROM counters WHERE name = ?1", [&name], |r| r.get(0)).optional()?;
        let first = cur.unwrap_or(1).max(1) as u32;
        tx.execute(
            "INSERT INTO counters VALUES (?1, ?2) ON CONFLICT (name) DO UPDATE SET value = excluded.value",
            params![name, i64::from(first + n)],
        )?;
        tx.commit()?;
        Ok(first)
    }

    /// Adds a user with an argon2id password hash. Names are unique.
    pub fn add_user(&self, name: &str, role: Role, password: &str) -> Result<(), StoreError> {
        use argon2::PasswordHasher;
        if name.trim().is_empty() || name.len() > 64 {
            return Err(StoreError::User("a user name must be 1 to 64 characters".into()));
        }
        if password.chars().count() < 10 {
            return Err(StoreError::User("a password must have at least 10 characters".into()));
        }
        let salt = argon2::password_hash::SaltString::encode_b64(&rand::random::<[u8; 16]>())
            .map_err(|e| StoreError::User(e.to_string()))?;
        let hash = argon2::Argon2::default()
            .hash_password(password.as_bytes(), &salt)
            .map_err(|e| StoreError::User(e.to_string()))?
            .to_string();
        let n = self.conn.execute(
            "INSERT OR IGNORE INTO users VALUES (?1, ?2, ?3, ?4)",
            params![name, role.as_str(), hash, unix_now()],
        )?;
        if n == 0 {
            return Err(StoreError::User(format!("a user named {name:?} exists")));
        }
        Ok(())
    }

    /// The role of `name` if `password` is right (constant-time comparison inside argon2).
    pub fn check_password(&self, name: &str, password: &str) -> Result<Option<Role>, StoreError> {
        use argon2::PasswordVerifier;
        let row: Option<(String, String)> = self
            .conn
            .query_row("SELECT role, hash FROM users WHERE name = ?1", [name], |r| Ok((r.get(0)?, r.get(1)?)))
            .optional()?;
        let Some((role, hash)) = row else { return Ok(None) };
        let Ok(parsed) = argon2::PasswordHash::new(&hash) else { return Ok(None) };
        Ok(argon2::Argon2::default()
            .verify_password(password.as_bytes(), &parsed)
            .is_ok()
            .then(|| Role::parse(&role))
            .flatten())
    }

    pub fn has_users(&self) -> Result<bool, StoreError> {
        Ok(self.conn.query_row("SELECT EXISTS (SELECT 1 FROM users)", [], |r| r.get(0))?)
    }

    /// A new session for `name`; returns its token (random, 256 bits).
    pub fn create_session(&self, name: &str, ttl_s: f64) -> Result<String, StoreError> {
        let token = hex::encode(rand::random::<[u8; 32]>());
        self.conn.execute("DELETE FROM sessions WHERE expires_at < ?1", [unix_now()])?;
        self.conn.execute(
            "INSERT INTO sessions VALUES (?1, ?2, ?3)",
            params![token_hash(&token), name, unix_now() + ttl_s],
        )?;
        Ok(token)
    }

    /// The user and role of a live session.
    pub fn session(&self, token: &str) -> Result<Option<(String, Role)>, StoreError> {
        let row: Option<(String, String)> = self
            .conn
            .query_row(
                "SELECT u.name, u.role FROM sessions s JOIN users u ON u.name = s.name WHERE s.token_hash = ?1 AND s.expires_at > ?2",
                params![token_hash(token), unix_now()],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .optional()?;
        Ok(row.and_then(|(n, r)| Role::parse(&r).map(|r| (n, r))))
    }

    /// A consistent copy of the database while it is in use (SQLite's online backup).
    pub fn backup(&self, to: &Path) -> Result<(), StoreError> {
        let mut dst = Connection::open(to)?;
        let b = rusqlite::backup::Backup::new(&self.conn, &mut dst)?;
        b.run_to_completion(256, std::time::Duration::from_millis(5), None)?;
        Ok(())
    }
}

/// Reassembles a bundle once all its fragments are stored.
fn assemble(tx: &rusqlite::Transaction, drone: DroneId, f: &EvidenceFragment) -> Result<(), StoreError> {
    let have: i64 = tx.query_row(
        "SELECT COUNT(*) FROM evidence_fragments WHERE drone = ?1 AND detection = ?2 AND sample = ?3",
        params![drone.0, f.detection, f.sample],
        |r| r.get(0),
    )?;
    if have < i64::from(f.count) {
        return Ok(());
    }
    let mut st = tx.prepare(
        "SELECT idx, count, total_len, data FROM evidence_fragments WHERE drone = ?1 AND detection = ?2 AND sample = ?3 ORDER BY idx",
    )?;
    let frags: Vec<EvidenceFragment> = st
        .query_map(params![drone.0, f.detection, f.sample], |r| {
            Ok(EvidenceFragment {
                detection: f.detection,
                sample: f.sample,
                index: r.get(0)?,
                count: r.get(1)?,
                total_len: r.get(2)?,
                data: r.get(3)?,
            })
        })?
        .collect::<Result<_, _>>()?;
    let Some(first) = frags.first() else { return Ok(()) };
    let Ok(mut r) = Reassembler::new(first) else { return Ok(()) };
    for fr in &frags {
        if r.add(fr).is_err() {
            // Inconsistent fragments (a sender bug): kept as they are, never assembled.
            return Ok(());
        }
    }
    if let Ok(bundle) = r.finish()
        && let Ok(bytes) = bundle.encode()
    {
        tx.execute(
            "INSERT OR REPLACE INTO evidence VALUES (?1, ?2, ?3, ?4)",
            params![drone.0, f.detection, f.sample, bytes],
        )?;
    }
    Ok(())
}
