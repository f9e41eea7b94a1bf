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
    r#"
CREATE TABLE missions (
    id INTEGER PRIMARY KEY,
    name TEXT NOT NULL,
    drone INTEGER NOT NULL,
    origin_lat REAL NOT NULL, origin_lon REAL NOT NULL, origin_alt REAL NOT NULL,
    grid TEXT NOT NULL,
    mode TEXT NOT NULL,
    created_at REAL NOT NULL,
    closed_at REAL
);
CREATE TABLE priors (
    mission INTEGER NOT NULL REFERENCES missions (id),
    revision INTEGER NOT NULL,
    cell_values TEXT NOT NULL,
    author TEXT NOT NULL,
    created_at REAL NOT NULL,
    uplink_seqs TEXT NOT NULL,
    superseded INTEGER NOT NULL DEFAULT 0,
    PRIMARY KEY (mission, revision)
);
CREATE TABLE commands (
    id INTEGER PRIMARY KEY,
    mission INTEGER NOT NULL REFERENCES missions (id),
    command TEXT NOT NULL,
    author TEXT NOT NULL,
    created_at REAL NOT NULL,
    seq INTEGER NOT NULL
);
CREATE TABLE uplink_outbox (
    drone INTEGER NOT NULL, seq INTEGER NOT NULL, kind TEXT NOT NULL, bytes BLOB NOT NULL,
    PRIMARY KEY (drone, seq)
);
CREATE TABLE share_links (
    id INTEGER PRIMARY KEY,
    token_hash BLOB NOT NULL UNIQUE,
    mission INTEGER NOT NULL REFERENCES missions (id),
    created_by TEXT NOT NULL,
    created_at REAL NOT NULL,
    expires_at REAL NOT NULL,
    revoked INTEGER NOT NULL DEFAULT 0
);
"#,
    r#"
CREATE TABLE enhanced (
    drone INTEGER NOT NULL, detection INTEGER NOT NULL, sample INTEGER NOT NULL,
    before_png BLOB NOT NULL,
    after_png BLOB NOT NULL,
    report TEXT NOT NULL,
    PRIMARY KEY (drone, detection, sample)
);
"#,
    // The newest reports of a drone, read for every live status event.
    "CREATE INDEX status_by_time ON status (drone, time_s, id);",
    // What the field teams found at a detection, as the operator logs it.
    r#"
CREATE TABLE field_checks (
    id INTEGER PRIMARY KEY,
    drone INTEGER NOT NULL,
    detection INTEGER NOT NULL,
    outcome TEXT NOT NULL CHECK (outcome IN ('dispatched', 'found', 'not_found')),
    note TEXT NOT NULL,
    author TEXT NOT NULL,
    created_at REAL NOT NULL,
    FOREIGN KEY (drone, detection) REFERENCES detections (drone, detection)
);
CREATE INDEX field_checks_by_detection ON field_checks (drone, detection, id);
"#,
    // Why each search of a drone ended, as it said so (`Ended` messages).
    r#"
CREATE TABLE search_ends (
    id INTEGER PRIMARY KEY,
    drone INTEGER NOT NULL,
    time_s REAL NOT NULL,
    reason TEXT NOT NULL
);
CREATE INDEX search_ends_by_time ON search_ends (drone, time_s, id);
"#,
    // Ends in the order the drone sent them: mission time starts again with every flight.
    "ALTER TABLE search_ends ADD COLUMN seq INTEGER NOT NULL DEFAULT 0;
     CREATE INDEX search_ends_by_seq ON search_ends (drone, seq);",
];

/// A search mission: its area (grid over the mission frame at `origin`) and its drone.
#[derive(Debug, Clone, Serialize, serde::Deserialize, PartialEq)]
pub struct Mission {
    pub id: i64,
    pub name: String,
    pub drone: u16,
    pub origin: proto::Wgs84,
    pub grid: proto::GridSpec,
    pub mode: proto::SearchMode,
    pub created_at: f64,
    pub closed_at: Option<f64>,
}

/// A priors revision as stored, with the uplink sequence numbers of its chunks.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct PriorsRow {
    pub revision: u32,
    pub values: Vec<f32>,
    pub author: String,
    pub created_at: f64,
    pub uplink_seqs: Vec<u32>,
    pub superseded: bool,
}

pub use proto::Outcome;

/// The longest note a field check keeps, in characters (a radio message, not a report).
pub const MAX_CHECK_NOTE: usize = 500;

/// A field check as stored.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct FieldCheck {
    pub id: i64,
    pub outcome: Outcome,
    pub note: String,
    pub author: String,
    pub created_at: f64,
}

/// An operator command as stored.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct CommandRow {
    pub id: i64,
    pub command: proto::MissionCommand,
    pub author: String,
    pub created_at: f64,
    pub seq: u32,
}

/// A share link (the token itself is shown once, at creation).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ShareRow {
    pub id: i64,
    pub mission: i64,
    pub created_by: String,
    pub created_at: f64,
    pub expires_at: f64,
    pub revoked: bool,
}

/// One look at a detection.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct SampleRow {
    pub sample: u8,
    pub verdict: String,
    pub time_s: f64,
    pub confidence: f64,
    pub east: f64,
    pub north: f64,
    pub box_w: f64,
    pub box_h: f64,
    pub frames: u8,
    pub thumbnail: bool,
    pub evidence: bool,
}

/// A drone's status report, as the path and the map use it.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct StatusRow {
    pub time_s: f64,
    pub east: f64,
    pub north: f64,
    pub up: f64,
    pub battery_pct: Option<u8>,
    pub mode: String,
    pub heading_deg: f64,
    pub cell: Option<u16>,
    pub distance_m: f64,
}

/// A search's end as the drone reported it.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct EndRow {
    /// Mission time, as [`StatusRow::time_s`].
    pub time_s: f64,
    pub reason: proto::StopReason,
}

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

/// A drone report as the API shows it.
fn status_row(s: &proto::wire::Status) -> Result<StatusRow, StoreError> {
    let p = s.position();
    Ok(StatusRow {
        time_s: proto::wire::quant::from_deciseconds(s.time_ds),
        east: p.e,
        north: p.n,
        up: p.u,
        battery_pct: (s.battery_pct != 255).then_some(s.battery_pct),
        mode: serde_json::to_value(s.mode)?.as_str().unwrap_or("?").to_string(),
        heading_deg: f64::from(s.heading) / 65536.0 * 360.0,
        cell: (s.cell != proto::CellId::NONE).then_some(s.cell),
        distance_m: f64::from(s.distance_dm) / 10.0,
    })
}

/// An argon2id hash (PHC string, random salt) of a password of at least 10 characters. It is
/// deliberately slow (tens of ms): the server computes it outside the link's lock and off the
/// async threads, then stores it with [`Store::add_user_hashed`] / [`Store::set_password_hash`].
pub fn password_hash(password: &str) -> Result<PasswordHash, StoreError> {
    use argon2::PasswordHasher;
    if password.chars().count() < 10 {
        return Err(StoreError::User("a password must have at least 10 characters".into()));
    }
    let salt = argon2::password_hash::SaltString::encode_b64(&rand::random::<[u8; 16]>())
        .map_err(|e| StoreError::User(e.to_string()))?;
    Ok(PasswordHash(
        argon2::Argon2::default()
            .hash_password(password.as_bytes(), &salt)
            .map_err(|e| StoreError::User(e.to_string()))?
            .to_string(),
    ))
}

/// A password's hash from [`password_hash`] (only it makes one, so nothing else is stored as
/// a user's hash).
#[derive(Debug, Clone)]
pub struct PasswordHash(String);

/// A user's role and password hash, as read by [`Store::credentials`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Credentials {
    role: String,
    hash: String,
}

/// The role whose password `password` is (constant-time comparison inside argon2). An
/// unknown user (`None`) is checked against a fixed hash: the answer takes as long as for a
/// known one, so timing does not tell which names exist.
pub fn verify_password(user: Option<&Credentials>, password: &str) -> Option<Role> {
    use argon2::PasswordVerifier;
    static NOBODY: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    let nobody = NOBODY.get_or_init(|| password_hash("no user has this password").expect("a long password").0);
    let (role, hash) = user.map_or((None, nobody.as_str()), |c| (Some(c.role.as_str()), c.hash.as_str()));
    let parsed = argon2::PasswordHash::new(hash).ok()?;
    let ok = argon2::Argon2::default().verify_password(password.as_bytes(), &parsed).is_ok();
    role.filter(|_| ok).and_then(Role::parse)
}

/// Session tokens are stored hashed, so a copy of the database opens no session.
fn token_hash(token: &str) -> Vec<u8> {
    use blake2::Digest;
    blake2::Blake2s256::digest(token.as_bytes()).to_vec()
}

// The wrapped errors are in the messages, not `#[from]` sources too: anyhow printed them twice.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("database: {0}")]
    Sql(rusqlite::Error),
    #[error("the database was written by a newer aos-ground (schema {found}, this one knows {known})")]
    TooNew { found: usize, known: usize },
    #[error("cannot encode: {0}")]
    Json(serde_json::Error),
    #[error("cannot seal: {0}")]
    Seal(String),
    /// A failure of the server itself (a 500 in the API).
    #[error("internal: {0}")]
    Internal(String),
    /// Bad input from a user (a 400 in the API).
    #[error("{0}")]
    User(String),
    /// The request is fine but clashes with what is stored (a 409 in the API).
    #[error("{0}")]
    Conflict(String),
}

impl From<rusqlite::Error> for StoreError {
    fn from(e: rusqlite::Error) -> Self {
        StoreError::Sql(e)
    }
}

impl From<serde_json::Error> for StoreError {
    fn from(e: serde_json::Error) -> Self {
        StoreError::Json(e)
    }
}

/// What committing a packet did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Committed {
    New,
    /// (drone, seq) was already in the database.
    Duplicate,
}

/// Evidence waiting for enhancement: (drone, detection, sample, encoded bundle).
pub type PendingEnhancement = (u16, u16, u8, Vec<u8>);
/// An enhancement: (sample, original PNG, enhanced PNG, report).
pub type EnhancedRow = (u8, Vec<u8>, Vec<u8>, serde_json::Value);

/// A packet to commit.
#[derive(Debug, Clone, Copy)]
pub struct Incoming<'a> {
    pub drone: DroneId,
    pub seq: u32,
    pub raw: &'a [u8],
    pub msg: &'a Message,
    pub transport: &'a str,
    pub now_s: f64,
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
    pub cell: Option<u16>,
    pub first_time_s: f64,
    pub last_time_s: f64,
    /// The newest field check's outcome, if a team was sent.
    pub check: Option<Outcome>,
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
        let r = self.commit_batch(&[Incoming { drone, seq, raw, msg, transport, now_s }])?;
        Ok(r[0])
    }

    /// Commits packets, each with its effects, in one transaction: one disk sync for a burst.
    pub fn commit_batch(&mut self, items: &[Incoming]) -> Result<Vec<Committed>, StoreError> {
        let tx = self.conn.transaction()?;
        let mut out = Vec::with_capacity(items.len());
        for i in items {
            out.push(apply(&tx, i.drone, i.seq, i.raw, i.msg, i.transport, i.now_s)?);
        }
        tx.commit()?;
        Ok(out)
    }

    /// Detections of one drone (or every drone: `None`), oldest first.
    pub fn detections(&self, drone: Option<u16>) -> Result<Vec<DetectionRow>, StoreError> {
        self.detections_where(drone, None)
    }

    /// One detection.
    pub fn detection(&self, drone: u16, detection: u16) -> Result<Option<DetectionRow>, StoreError> {
        Ok(self.detections_where(Some(drone), Some(detection))?.pop())
    }

    fn detections_where(&self, drone: Option<u16>, detection: Option<u16>) -> Result<Vec<DetectionRow>, StoreError> {
        let mut st = self.conn.prepare(
            "SELECT d.drone, d.detection, d.state, d.east, d.north, d.up, d.confidence,
                    (SELECT COUNT(*) FROM detection_samples s WHERE s.drone = d.drone AND s.detection = d.detection),
                    EXISTS (SELECT 1 FROM evidence e WHERE e.drone = d.drone AND e.detection = d.detection),
                    d.cell, d.first_time_s, d.last_time_s,
                    (SELECT c.outcome FROM field_checks c WHERE c.drone = d.drone AND c.detection = d.detection
                     ORDER BY c.id DESC LIMIT 1)
             FROM detections d WHERE (?1 IS NULL OR d.drone = ?1) AND (?2 IS NULL OR d.detection = ?2)
             ORDER BY d.first_time_s, d.drone, d.detection",
        )?;
        let rows = st.query_map(params![drone, detection], |r| {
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
                cell: r.get(9)?,
                first_time_s: r.get(10)?,
                last_time_s: r.get(11)?,
                check: r.get::<_, Option<String>>(12)?.as_deref().and_then(Outcome::parse),
            })
        })?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    /// Logs what a field team found at a detection; the note is trimmed, at most
    /// [`MAX_CHECK_NOTE`] characters.
    pub fn add_field_check(
        &self,
        drone: u16,
        detection: u16,
        outcome: Outcome,
        note: &str,
        author: &str,
    ) -> Result<FieldCheck, StoreError> {
        let note = note.trim();
        if note.chars().count() > MAX_CHECK_NOTE {
            return Err(StoreError::User(format!("the note has more than {MAX_CHECK_NOTE} characters")));
        }
        if note.chars().any(|c| c.is_control() && c != '\n') {
            return Err(StoreError::User("the note holds control characters".into()));
        }
        if self.detection(drone, detection)?.is_none() {
            return Err(StoreError::User(format!("no detection {detection} of drone {drone}")));
        }
        let created_at = unix_now();
        self.conn.execute(
            "INSERT INTO field_checks (drone, detection, outcome, note, author, created_at) VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
            params![drone, detection, outcome.name(), note, author, created_at],
        )?;
        let id = self.conn.last_insert_rowid();
        Ok(FieldCheck { id, outcome, note: note.to_string(), author: author.to_string(), created_at })
    }

    /// A detection's field checks, oldest first.
    pub fn field_checks(&self, drone: u16, detection: u16) -> Result<Vec<FieldCheck>, StoreError> {
        let mut st = self.conn.prepare_cached(
            "SELECT id, outcome, note, author, created_at FROM field_checks WHERE drone = ?1 AND detection = ?2 ORDER BY id",
        )?;
        let rows = st.query_map(params![drone, detection], |r| {
            Ok((r.get(0)?, r.get::<_, String>(1)?, r.get(2)?, r.get(3)?, r.get(4)?))
        })?;
        rows.map(|row| {
            let (id, outcome, note, author, created_at) = row?;
            let outcome = Outcome::parse(&outcome)
                .ok_or_else(|| StoreError::Internal(format!("field check {id}: outcome {outcome:?}")))?;
            Ok(FieldCheck { id, outcome, note, author, created_at })
        })
        .collect()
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
        // The name first: a bad one is refused without the slow hash.
        Store::check_user_name(name)?;
        self.add_user_hashed(name, role, &password_hash(password)?)
    }

    /// A user name of 1 to 64 characters.
    pub fn check_user_name(name: &str) -> Result<(), StoreError> {
        if name.trim().is_empty() || name.len() > 64 {
            return Err(StoreError::User("a user name must be 1 to 64 characters".into()));
        }
        Ok(())
    }

    /// [`Store::add_user`] with the hash made beforehand.
    pub fn add_user_hashed(&self, name: &str, role: Role, hash: &PasswordHash) -> Result<(), StoreError> {
        Store::check_user_name(name)?;
        let n = self.conn.execute(
            "INSERT OR IGNORE INTO users VALUES (?1, ?2, ?3, ?4)",
            params![name, role.as_str(), hash.0, unix_now()],
        )?;
        if n == 0 {
            return Err(StoreError::Conflict(format!("a user named {name:?} exists")));
        }
        Ok(())
    }

    /// The drones some mission (open or closed) names: the ones whose packets are taken.
    pub fn mission_drones(&self) -> Result<std::collections::HashSet<DroneId>, StoreError> {
        let mut q = self.conn.prepare_cached("SELECT DISTINCT drone FROM missions")?;
        let rows = q.query_map([], |r| r.get::<_, u16>(0))?;
        let mut out = std::collections::HashSet::new();
        for d in rows {
            out.insert(DroneId(d?));
        }
        Ok(out)
    }

    /// Every user with role and creation time (unix seconds), by name.
    pub fn users(&self) -> Result<Vec<(String, Role, f64)>, StoreError> {
        let mut q = self.conn.prepare("SELECT name, role, created_at FROM users ORDER BY name")?;
        let rows = q.query_map([], |r| Ok((r.get::<_, String>(0)?, r.get::<_, String>(1)?, r.get(2)?)))?;
        let mut out = Vec::new();
        for row in rows {
            let (name, role, at) = row?;
            out.push((name, Role::parse(&role).unwrap_or(Role::Team), at));
        }
        Ok(out)
    }

    /// A new password for `name`; the user's sessions end (false when there is no such user).
    pub fn set_password(&self, name: &str, password: &str) -> Result<bool, StoreError> {
        self.set_password_hash(name, &password_hash(password)?)
    }

    /// [`Store::set_password`] with the hash made beforehand.
    pub fn set_password_hash(&self, name: &str, hash: &PasswordHash) -> Result<bool, StoreError> {
        let tx = self.conn.unchecked_transaction()?;
        let n = tx.execute("UPDATE users SET hash = ?2 WHERE name = ?1", params![name, hash.0])?;
        tx.execute("DELETE FROM sessions WHERE name = ?1", [name])?;
        tx.commit()?;
        Ok(n == 1)
    }

    /// Removes a user and ends their sessions (false when there is no such user). The last
    /// operator cannot be removed: nobody could manage the station any more.
    pub fn remove_user(&self, name: &str) -> Result<bool, StoreError> {
        let tx = self.conn.unchecked_transaction()?;
        let role: Option<String> =
            tx.query_row("SELECT role FROM users WHERE name = ?1", [name], |r| r.get(0)).optional()?;
        let Some(role) = role else { return Ok(false) };
        if role == Role::Operator.as_str() {
            let operators: i64 =
                tx.query_row("SELECT COUNT(*) FROM users WHERE role = 'operator'", [], |r| r.get(0))?;
            if operators <= 1 {
                return Err(StoreError::Conflict(format!("{name:?} is the last operator; add another one first")));
            }
        }
        tx.execute("DELETE FROM sessions WHERE name = ?1", [name])?;
        tx.execute("DELETE FROM users WHERE name = ?1", [name])?;
        tx.commit()?;
        Ok(true)
    }

    /// The role of `name` if `password` is right (constant-time comparison inside argon2).
    pub fn check_password(&self, name: &str, password: &str) -> Result<Option<Role>, StoreError> {
        Ok(verify_password(self.credentials(name)?.as_ref(), password))
    }

    /// What [`verify_password`] needs to check `name`'s password: a quick read, so that a
    /// caller holding a lock around the store can do the slow argon2 check after releasing it.
    pub fn credentials(&self, name: &str) -> Result<Option<Credentials>, StoreError> {
        Ok(self
            .conn
            .query_row("SELECT role, hash FROM users WHERE name = ?1", [name], |r| {
                Ok(Credentials { role: r.get(0)?, hash: r.get(1)? })
            })
            .optional()?)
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

    pub fn end_session(&self, token: &str) -> Result<(), StoreError> {
        self.conn.execute("DELETE FROM sessions WHERE token_hash = ?1", [token_hash(token)])?;
        Ok(())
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

    /// Creates a mission; its first priors revision is uniform (revision 1), queued for
    /// nothing yet (the drone starts with its own, the operator sends a revision when ready).
    pub fn create_mission(
        &self,
        name: &str,
        drone: u16,
        origin: proto::Wgs84,
        grid: proto::GridSpec,
        mode: proto::SearchMode,
    ) -> Result<Mission, StoreError> {
        if name.trim().is_empty() || name.len() > 200 {
            return Err(StoreError::User("a mission name must be 1 to 200 characters".into()));
        }
        if !origin.is_valid() {
            return Err(StoreError::User("the mission origin is not a valid WGS84 position".into()));
        }
        grid.validate().map_err(|e| StoreError::User(format!("grid: {e}")))?;
        let now = unix_now();
        let tx = self.conn.unchecked_transaction()?;
        tx.execute(
            "INSERT INTO missions (name, drone, origin_lat, origin_lon, origin_alt, grid, mode, created_at) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
            params![name, drone, origin.lat_deg, origin.lon_deg, origin.alt_m, serde_json::to_string(&grid)?, serde_json::to_value(mode)?.as_str().unwrap_or("adaptive"), now],
        )?;
        let id = tx.last_insert_rowid();
        tx.execute(
            "INSERT INTO priors VALUES (?1, 1, ?2, 'default', ?3, '[]', 0)",
            params![id, serde_json::to_string(&vec![1.0f32; grid.cell_count()])?, now],
        )?;
        tx.commit()?;
        self.mission(id)?.ok_or_else(|| StoreError::User("mission vanished".into()))
    }

    fn mission_from_row(r: &rusqlite::Row) -> rusqlite::Result<(Mission, String, String)> {
        Ok((
            Mission {
                id: r.get(0)?,
                name: r.get(1)?,
                drone: r.get(2)?,
                origin: proto::Wgs84::new(r.get(3)?, r.get(4)?, r.get(5)?),
                grid: proto::GridSpec::new(0.0, 0.0, 1.0, 1, 1).expect("placeholder grid"),
                mode: proto::SearchMode::Adaptive,
                created_at: r.get(8)?,
                closed_at: r.get(9)?,
            },
            r.get(6)?,
            r.get(7)?,
        ))
    }

    fn finish_mission((mut m, grid, mode): (Mission, String, String)) -> Result<Mission, StoreError> {
        m.grid = serde_json::from_str(&grid)?;
        m.mode = serde_json::from_value(serde_json::Value::String(mode))?;
        Ok(m)
    }

    const MISSION_COLS: &str = "id, name, drone, origin_lat, origin_lon, origin_alt, grid, mode, created_at, closed_at";

    pub fn missions(&self) -> Result<Vec<Mission>, StoreError> {
        let mut st = self.conn.prepare(&format!("SELECT {} FROM missions ORDER BY id", Self::MISSION_COLS))?;
        let rows = st.query_map([], Self::mission_from_row)?.collect::<Result<Vec<_>, _>>()?;
        rows.into_iter().map(Self::finish_mission).collect()
    }

    pub fn mission(&self, id: i64) -> Result<Option<Mission>, StoreError> {
        let row = self
            .conn
            .query_row(
                &format!("SELECT {} FROM missions WHERE id = ?1", Self::MISSION_COLS),
                [id],
                Self::mission_from_row,
            )
            .optional()?;
        row.map(Self::finish_mission).transpose()
    }

    /// The open mission a drone flies (the newest, if several).
    pub fn mission_of_drone(&self, drone: DroneId) -> Result<Option<i64>, StoreError> {
        Ok(self
            .conn
            .query_row(
                "SELECT id FROM missions WHERE drone = ?1 AND closed_at IS NULL ORDER BY id DESC LIMIT 1",
                [drone.0],
                |r| r.get(0),
            )
            .optional()?)
    }

    /// Closes a mission: its share links stop working.
    pub fn close_mission(&self, id: i64) -> Result<bool, StoreError> {
        Ok(self.conn.execute(
            "UPDATE missions SET closed_at = ?2 WHERE id = ?1 AND closed_at IS NULL",
            params![id, unix_now()],
        )? > 0)
    }

    pub fn priors_history(&self, mission: i64) -> Result<Vec<PriorsRow>, StoreError> {
        let mut st = self.conn.prepare(
            "SELECT revision, cell_values, author, created_at, uplink_seqs, superseded FROM priors WHERE mission = ?1 ORDER BY revision",
        )?;
        let rows = st
            .query_map([mission], |r| {
                Ok((
                    r.get::<_, u32>(0)?,
                    r.get::<_, String>(1)?,
                    r.get(2)?,
                    r.get(3)?,
                    r.get::<_, String>(4)?,
                    r.get(5)?,
                ))
            })?
            .collect::<Result<Vec<_>, _>>()?;
        rows.into_iter()
            .map(|(revision, values, author, created_at, seqs, superseded)| {
                Ok(PriorsRow {
                    revision,
                    values: serde_json::from_str(&values)?,
                    author,
                    created_at,
                    uplink_seqs: serde_json::from_str(&seqs)?,
                    superseded,
                })
            })
            .collect()
    }

    pub fn next_priors_revision(&self, mission: i64) -> Result<u32, StoreError> {
        Ok(self.conn.query_row(
            "SELECT COALESCE(MAX(revision), 0) + 1 FROM priors WHERE mission = ?1",
            [mission],
            |r| r.get(0),
        )?)
    }

    /// Records a priors revision and marks older ones superseded.
    pub fn add_priors(&self, mission: i64, p: &PriorsRow) -> Result<(), StoreError> {
        let tx = self.conn.unchecked_transaction()?;
        tx.execute(
            "UPDATE priors SET superseded = 1 WHERE mission = ?1 AND revision < ?2",
            params![mission, p.revision],
        )?;
        tx.execute(
            "INSERT INTO priors VALUES (?1, ?2, ?3, ?4, ?5, ?6, 0)",
            params![
                mission,
                p.revision,
                serde_json::to_string(&p.values)?,
                p.author,
                p.created_at,
                serde_json::to_string(&p.uplink_seqs)?
            ],
        )?;
        tx.commit()?;
        Ok(())
    }

    pub fn add_command(
        &self,
        mission: i64,
        c: &proto::MissionCommand,
        author: &str,
        seq: u32,
    ) -> Result<i64, StoreError> {
        self.conn.execute(
            "INSERT INTO commands (mission, command, author, created_at, seq) VALUES (?1, ?2, ?3, ?4, ?5)",
            params![mission, serde_json::to_string(c)?, author, unix_now(), seq],
        )?;
        Ok(self.conn.last_insert_rowid())
    }

    pub fn commands(&self, mission: i64) -> Result<Vec<CommandRow>, StoreError> {
        let mut st = self
            .conn
            .prepare("SELECT id, command, author, created_at, seq FROM commands WHERE mission = ?1 ORDER BY id")?;
        let rows = st
            .query_map([mission], |r| Ok((r.get(0)?, r.get::<_, String>(1)?, r.get(2)?, r.get(3)?, r.get(4)?)))?
            .collect::<Result<Vec<_>, _>>()?;
        rows.into_iter()
            .map(|(id, c, author, created_at, seq)| {
                Ok(CommandRow { id, command: serde_json::from_str(&c)?, author, created_at, seq })
            })
            .collect()
    }

    pub fn uplink_put(&self, drone: DroneId, m: &proto::link::Stored) -> Result<(), StoreError> {
        self.conn.execute(
            "INSERT OR REPLACE INTO uplink_outbox VALUES (?1, ?2, ?3, ?4)",
            params![drone.0, m.seq, m.kind.name(), m.bytes],
        )?;
        Ok(())
    }

    pub fn uplink_remove(&self, drone: DroneId, seq: u32) -> Result<(), StoreError> {
        self.conn.execute("DELETE FROM uplink_outbox WHERE drone = ?1 AND seq = ?2", params![drone.0, seq])?;
        Ok(())
    }

    /// Unacknowledged uplink messages per drone, to restore the senders after a restart.
    pub fn uplink_pending(&self) -> Result<Vec<(DroneId, proto::link::Stored)>, StoreError> {
        let mut st = self.conn.prepare("SELECT drone, seq, kind, bytes FROM uplink_outbox ORDER BY drone, seq")?;
        let rows = st
            .query_map([], |r| {
                Ok((r.get::<_, u16>(0)?, r.get::<_, u32>(1)?, r.get::<_, String>(2)?, r.get::<_, Vec<u8>>(3)?))
            })?
            .collect::<Result<Vec<_>, _>>()?;
        Ok(rows
            .into_iter()
            .filter_map(|(d, seq, kind, bytes)| {
                let kind = Kind::ALL.into_iter().find(|k| k.name() == kind)?;
                Some((DroneId(d), proto::link::Stored { seq, kind, bytes }))
            })
            .collect())
    }

    /// A share link for `mission` valid for `ttl_s` (and only while the mission is open);
    /// returns its id and token (random, 256 bits; stored hashed).
    pub fn create_share(&self, mission: i64, by: &str, ttl_s: f64) -> Result<(i64, String), StoreError> {
        let token = hex::encode(rand::random::<[u8; 32]>());
        self.conn.execute(
            "INSERT INTO share_links (token_hash, mission, created_by, created_at, expires_at) VALUES (?1, ?2, ?3, ?4, ?5)",
            params![token_hash(&token), mission, by, unix_now(), unix_now() + ttl_s],
        )?;
        Ok((self.conn.last_insert_rowid(), token))
    }

    pub fn shares(&self, mission: i64) -> Result<Vec<ShareRow>, StoreError> {
        let mut st = self.conn.prepare(
            "SELECT id, mission, created_by, created_at, expires_at, revoked FROM share_links WHERE mission = ?1 ORDER BY id",
        )?;
        let rows = st.query_map([mission], |r| {
            Ok(ShareRow {
                id: r.get(0)?,
                mission: r.get(1)?,
                created_by: r.get(2)?,
                created_at: r.get(3)?,
                expires_at: r.get(4)?,
                revoked: r.get(5)?,
            })
        })?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    pub fn revoke_share(&self, mission: i64, id: i64) -> Result<bool, StoreError> {
        Ok(self
            .conn
            .execute("UPDATE share_links SET revoked = 1 WHERE mission = ?1 AND id = ?2", params![mission, id])?
            > 0)
    }

    /// The mission a share token opens: not revoked, not expired, mission still open.
    pub fn share(&self, token: &str) -> Result<Option<i64>, StoreError> {
        Ok(self
            .conn
            .query_row(
                "SELECT s.mission FROM share_links s JOIN missions m ON m.id = s.mission
                 WHERE s.token_hash = ?1 AND s.revoked = 0 AND s.expires_at > ?2 AND m.closed_at IS NULL",
                params![token_hash(token), unix_now()],
                |r| r.get(0),
            )
            .optional()?)
    }

    /// Every look at one detection, oldest first.
    pub fn samples(&self, drone: u16, detection: u16) -> Result<Vec<SampleRow>, StoreError> {
        let mut st = self.conn.prepare(
            "SELECT s.sample, s.verdict, s.time_s, s.confidence, s.east, s.north, s.box_w, s.box_h, s.frames,
                    EXISTS (SELECT 1 FROM thumbnails t WHERE t.drone = s.drone AND t.detection = s.detection AND t.sample = s.sample),
                    EXISTS (SELECT 1 FROM evidence e WHERE e.drone = s.drone AND e.detection = s.detection AND e.sample = s.sample)
             FROM detection_samples s WHERE s.drone = ?1 AND s.detection = ?2 ORDER BY s.sample",
        )?;
        let rows = st.query_map(params![drone, detection], |r| {
            Ok(SampleRow {
                sample: r.get(0)?,
                verdict: r.get(1)?,
                time_s: r.get(2)?,
                confidence: r.get(3)?,
                east: r.get(4)?,
                north: r.get(5)?,
                box_w: r.get(6)?,
                box_h: r.get(7)?,
                frames: r.get(8)?,
                thumbnail: r.get(9)?,
                evidence: r.get(10)?,
            })
        })?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    /// The newest thumbnail of a detection (any sample), decoded.
    pub fn thumbnail(&self, drone: u16, detection: u16) -> Result<Option<proto::wire::AlertThumb>, StoreError> {
        let body: Option<String> = self
            .conn
            .query_row(
                "SELECT body FROM thumbnails WHERE drone = ?1 AND detection = ?2 ORDER BY sample DESC LIMIT 1",
                params![drone, detection],
                |r| r.get(0),
            )
            .optional()?;
        body.map(|b| serde_json::from_str(&b).map_err(StoreError::from)).transpose()
    }

    /// The newest reassembled evidence bundle of a detection.
    pub fn evidence(&self, drone: u16, detection: u16) -> Result<Option<(u8, Vec<u8>)>, StoreError> {
        Ok(self
            .conn
            .query_row(
                "SELECT sample, bundle FROM evidence WHERE drone = ?1 AND detection = ?2 ORDER BY sample DESC LIMIT 1",
                params![drone, detection],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .optional()?)
    }

    /// A drone's status reports in mission time order (the flight path), and the cells its
    /// reports say are scanned (`cells` long).
    pub fn track(&self, drone: u16, cells: usize) -> Result<(Vec<StatusRow>, Vec<bool>), StoreError> {
        let mut st = self.conn.prepare("SELECT body FROM status WHERE drone = ?1 ORDER BY time_s, id")?;
        let rows = st.query_map([drone], |r| r.get::<_, String>(0))?.collect::<Result<Vec<_>, _>>()?;
        let mut scanned = vec![false; cells];
        let mut path: Vec<StatusRow> = Vec::with_capacity(rows.len());
        for body in rows {
            let s: proto::wire::Status = serde_json::from_str(&body)?;
            if usize::from(s.coverage.total_cells) == cells {
                s.coverage.apply(&mut scanned);
            }
            // Several statuses per report when the coverage needs more than one: keep one.
            if path.last().is_some_and(|l| l.time_s == proto::wire::quant::from_deciseconds(s.time_ds)) {
                continue;
            }
            path.push(status_row(&s)?);
        }
        Ok((path, scanned))
    }

    /// The drone's newest report (in mission time) and the coverage as of the newest chunk of
    /// each part of the grid: what [`Store::track`] ends with, from the last few rows instead
    /// of all of them (it runs for every live status event).
    pub fn latest_status(&self, drone: u16, cells: usize) -> Result<Option<(StatusRow, Vec<bool>)>, StoreError> {
        const RECENT: usize = 64;
        let mut st = self
            .conn
            .prepare_cached("SELECT body FROM status WHERE drone = ?1 ORDER BY time_s DESC, id DESC LIMIT ?2")?;
        let rows = st.query_map(params![drone, RECENT as i64], |r| r.get::<_, String>(0))?;
        let mut latest = None;
        let mut scanned = vec![false; cells];
        let mut covered = vec![false; cells];
        let mut chunks = std::collections::HashSet::new();
        let mut n = 0;
        for body in rows {
            n += 1;
            let s: proto::wire::Status = serde_json::from_str(&body?)?;
            if latest.is_none() {
                latest = Some(status_row(&s)?);
            }
            // Newest first: the first chunk seen for a part of the grid is the one that counts.
            if usize::from(s.coverage.total_cells) == cells && chunks.insert(s.coverage.first_cell) {
                s.coverage.apply(&mut scanned);
                let first = usize::from(s.coverage.first_cell);
                covered.iter_mut().skip(first).take(s.coverage.bits.len() * 8).for_each(|c| *c = true);
            }
        }
        let Some(latest) = latest else { return Ok(None) };
        if n == RECENT && !covered.iter().all(|c| *c) {
            // Part of the grid was last reported longer ago: read it all.
            let (_, scanned) = self.track(drone, cells)?;
            return Ok(Some((latest, scanned)));
        }
        Ok(Some((latest, scanned)))
    }

    /// How the drone's newest search ended, if it said so: the last it sent (sequence numbers
    /// go on across flights, mission time does not).
    pub fn latest_end(&self, drone: u16) -> Result<Option<EndRow>, StoreError> {
        let row: Option<(f64, String)> = self
            .conn
            .prepare_cached(
                "SELECT time_s, reason FROM search_ends WHERE drone = ?1 ORDER BY seq DESC, id DESC LIMIT 1",
            )?
            .query_row([drone], |r| Ok((r.get(0)?, r.get(1)?)))
            .optional()?;
        let Some((time_s, reason)) = row else { return Ok(None) };
        let reason = serde_json::from_value(serde_json::Value::String(reason))?;
        Ok(Some(EndRow { time_s, reason }))
    }

    /// When each packet of `kind` from `drone` was committed: (seq, Unix seconds).
    pub fn received_at(&self, drone: DroneId, kind: &str) -> Result<Vec<(u32, f64)>, StoreError> {
        let mut st =
            self.conn.prepare("SELECT seq, received_at FROM packets WHERE drone = ?1 AND kind = ?2 ORDER BY seq")?;
        let rows = st.query_map(params![drone.0, kind], |r| Ok((r.get(0)?, r.get(1)?)))?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    /// Reassembled evidence not yet enhanced (drone, detection, sample, bundle).
    pub fn pending_enhancements(&self) -> Result<Vec<PendingEnhancement>, StoreError> {
        let mut st = self.conn.prepare(
            "SELECT e.drone, e.detection, e.sample, e.bundle FROM evidence e
             WHERE NOT EXISTS (SELECT 1 FROM enhanced h WHERE h.drone = e.drone AND h.detection = e.detection AND h.sample = e.sample)
             ORDER BY e.rowid",
        )?;
        let rows = st.query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)))?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    pub fn put_enhanced(
        &self,
        drone: u16,
        detection: u16,
        sample: u8,
        before: &[u8],
        after: &[u8],
        report: &serde_json::Value,
    ) -> Result<(), StoreError> {
        self.conn.execute(
            "INSERT OR REPLACE INTO enhanced VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
            params![drone, detection, sample, before, after, report.to_string()],
        )?;
        Ok(())
    }

    /// The newest enhancement of a detection: (sample, original PNG, enhanced PNG, report).
    pub fn enhanced(&self, drone: u16, detection: u16) -> Result<Option<EnhancedRow>, StoreError> {
        let row: Option<(u8, Vec<u8>, Vec<u8>, String)> = self
            .conn
            .query_row(
                "SELECT sample, before_png, after_png, report FROM enhanced WHERE drone = ?1 AND detection = ?2 ORDER BY sample DESC LIMIT 1",
                params![drone, detection],
                |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)),
            )
            .optional()?;
        row.map(|(s, b, a, r)| Ok((s, b, a, serde_json::from_str(&r)?))).transpose()
    }

    /// A consistent copy of the database while it is in use (SQLite's `VACUUM INTO`).
    /// The copy is written beside `to` and renamed onto it when complete, so an interrupted
    /// backup never leaves a torn file where an older good one was. `to` must not be the
    /// database itself.
    pub fn backup(&self, to: &Path) -> Result<(), StoreError> {
        if let (Ok(a), Some(Ok(b))) = (std::fs::canonicalize(to), self.conn.path().map(std::fs::canonicalize))
            && a == b
        {
            return Err(StoreError::User(format!("{} is the database itself", to.display())));
        }
        let mut part = to.as_os_str().to_owned();
        part.push(".partial");
        let part = std::path::PathBuf::from(part);
        let _ = std::fs::remove_file(&part);
        let copy = || -> Result<(), StoreError> {
            // One statement under one read snapshot (WAL: the server keeps writing). The
            // online-backup API copies in steps, and a write by another connection between
            // two steps restarts it: under steady ingest it might never end.
            let name = part.to_str().ok_or_else(|| StoreError::User(format!("{} is not UTF-8", to.display())))?;
            self.conn.execute("VACUUM INTO ?1", [name])?;
            std::fs::rename(&part, to).map_err(|e| StoreError::User(format!("cannot write {}: {e}", to.display())))
        };
        copy().inspect_err(|_| {
            let _ = std::fs::remove_file(&part);
        })
    }
}

/// One packet's rows, inside the caller's transaction.
fn apply(
    tx: &rusqlite::Transaction,
    drone: DroneId,
    seq: u32,
    raw: &[u8],
    msg: &Message,
    transport: &str,
    now_s: f64,
) -> Result<Committed, StoreError> {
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
            assemble(tx, drone, f)?;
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
        Message::Ended(e) => {
            tx.execute(
                "INSERT INTO search_ends (drone, time_s, reason, seq) VALUES (?1, ?2, ?3, ?4)",
                params![
                    drone.0,
                    proto::wire::quant::from_deciseconds(e.time_ds),
                    serde_json::to_value(e.reason)?.as_str().unwrap_or("?"),
                    seq,
                ],
            )?;
        }
        Message::Priors(_) | Message::Command(_) | Message::Ack(_) => {}
    }
    Ok(Committed::New)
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The newest report and coverage from the last rows equal what the whole path ends with,
    /// reports out of order and a grid of three coverage chunks included.
    /// A drone's status report at the origin, 35 m up, with no coverage.
    fn telemetry() -> proto::wire::Status {
        proto::wire::Status {
            time_ds: 0,
            east_dm: 0,
            north_dm: 0,
            up_dm: 350,
            agl_dm: 350,
            heading: 0,
            battery_pct: 90,
            mode: proto::wire::FlightMode::Scanning,
            cell: 0,
            distance_dm: 0,
            frames: 0,
            detections: 0,
            confirmed: 0,
            coverage: proto::wire::CoverageChunk { first_cell: 0, total_cells: 0, bits: vec![] },
        }
    }

    /// A drone's searches end in any order on the wire: the last it sent is the one the map
    /// shows (a later flight's, though its mission time starts again), a retransmission is not
    /// stored twice, another drone's is its own.
    #[test]
    fn the_newest_search_end_is_the_drones() {
        use proto::StopReason;
        let dir = tempfile::tempdir().unwrap();
        let mut s = Store::open(&dir.path().join("g.db")).unwrap();
        assert_eq!(s.latest_end(1).unwrap(), None);
        let end = |t: u32, reason| Message::Ended(proto::wire::Ended { time_ds: t, reason });
        let d = DroneId(1);
        s.commit(d, 7, b"b", &end(5000, StopReason::LowBattery), "test", 0.0).unwrap();
        s.commit(d, 3, b"a", &end(1200, StopReason::NoFrames), "test", 0.0).unwrap();
        assert_eq!(
            s.commit(d, 7, b"b", &end(5000, StopReason::LowBattery), "test", 0.0).unwrap(),
            Committed::Duplicate
        );
        s.commit(DroneId(2), 1, b"c", &end(9000, StopReason::Covered), "test", 0.0).unwrap();
        assert_eq!(s.latest_end(1).unwrap(), Some(EndRow { time_s: 500.0, reason: StopReason::LowBattery }));
        assert_eq!(s.latest_end(2).unwrap().map(|e| e.reason), Some(StopReason::Covered));
        // The next flight's end, early in its own mission time.
        s.commit(d, 9, b"d", &end(300, StopReason::Covered), "test", 0.0).unwrap();
        assert_eq!(s.latest_end(1).unwrap(), Some(EndRow { time_s: 30.0, reason: StopReason::Covered }));
        let rows: i64 = s.conn.query_row("SELECT COUNT(*) FROM search_ends WHERE drone = 1", [], |r| r.get(0)).unwrap();
        assert_eq!(rows, 3);
    }

    #[test]
    fn a_backup_while_packets_arrive_is_a_consistent_copy() {
        let dir = tempfile::tempdir().unwrap();
        let db = dir.path().join("g.db");
        let s = Store::open(&db).unwrap();
        let status = |t: u32| Message::Status(proto::wire::Status { time_ds: t, ..telemetry() });
        let total = 3000u32;
        // The server's connection writes bursts of 10 packets while the backup runs on another.
        let writer = {
            let db = db.clone();
            std::thread::spawn(move || {
                let mut w = Store::open(&db).unwrap();
                for b in 0..total / 10 {
                    let msgs: Vec<Message> = (0..10).map(|k| status(b * 10 + k)).collect();
                    let items: Vec<Incoming> = (0..10u32)
                        .map(|k| Incoming {
                            drone: DroneId(1),
                            seq: b * 10 + k + 1,
                            raw: b"packet",
                            msg: &msgs[k as usize],
                            transport: "test",
                            now_s: 0.0,
                        })
                        .collect();
                    w.commit_batch(&items).unwrap();
                }
            })
        };
        let copy = dir.path().join("copy.db");
        let mut seen = Vec::new();
        for _ in 0..200 {
            s.backup(&copy).unwrap();
            let c = Connection::open(&copy).unwrap();
            let ok: String = c.query_row("PRAGMA integrity_check", [], |r| r.get(0)).unwrap();
            assert_eq!(ok, "ok");
            let (packets, status): (u32, u32) = c
                .query_row("SELECT (SELECT COUNT(*) FROM packets), (SELECT COUNT(*) FROM status)", [], |r| {
                    Ok((r.get(0)?, r.get(1)?))
                })
                .unwrap();
            // Whole transactions only: every packet with its status row, in bursts of 10.
            assert_eq!((packets, packets % 10), (status, 0));
            seen.push(packets);
            if writer.is_finished() {
                break;
            }
        }
        writer.join().unwrap();
        assert!(seen.windows(2).all(|w| w[0] <= w[1]), "{seen:?}");
        assert!(seen.iter().any(|n| 0 < *n && *n < total), "no backup overlapped the writes: {seen:?}");
        s.backup(&copy).unwrap();
        let c = Connection::open(&copy).unwrap();
        assert_eq!(c.query_row("SELECT COUNT(*) FROM packets", [], |r| r.get::<_, u32>(0)).unwrap(), total);
        assert!(!dir.path().join("copy.db.partial").exists());
        let e = s.backup(&db).unwrap_err().to_string();
        assert!(e.contains("database itself"), "{e}");
    }

    #[test]
    fn the_latest_status_is_the_end_of_the_track() {
        let dir = tempfile::tempdir().unwrap();
        let mut s = Store::open(&dir.path().join("g.db")).unwrap();
        let cells = 5000;
        let telemetry = telemetry();
        let mut seq = 0;
        // Drone 2: 40 reports, the newest 20 with chunk 0 only (as after losses): the other
        // chunks are within the 64 newest rows. Drone 3: 100 reports, the newest 70 with chunk
        // 0 only: the whole path is read. The last two reports come out of order.
        for (drone, n, tail) in [(2u16, 40u32, 20u32), (3, 100, 70)] {
            let mut times: Vec<u32> = (1..=n).collect();
            times.swap(n as usize - 3, n as usize - 1);
            for (k, t) in times.iter().enumerate() {
                let scanned: Vec<bool> = (0..cells).map(|i| i % (n as usize + 1) < k).collect();
                let report = proto::wire::Status { time_ds: t * 10, east_dm: *t as i32 * 5, ..telemetry.clone() };
                let mut chunks = proto::wire::Status::with_coverage(&report, &scanned);
                if k as u32 >= n - tail {
                    chunks.truncate(1);
                }
                for c in chunks {
                    seq += 1;
                    let m = Message::Status(c);
                    let item =
                        Incoming { drone: DroneId(drone), seq, raw: &[], msg: &m, transport: "test", now_s: 0.0 };
                    s.commit_batch(&[item]).unwrap();
                }
            }
            let (path, scanned) = s.track(drone, cells).unwrap();
            let (last, latest_scanned) = s.latest_status(drone, cells).unwrap().unwrap();
            assert_eq!(last.time_s, f64::from(n));
            assert_eq!(last.time_s, path.last().unwrap().time_s);
            assert_eq!(latest_scanned, scanned, "drone {drone}");
            assert!(scanned.iter().any(|c| *c) && !scanned.iter().all(|c| *c));
        }
        assert!(s.latest_status(4, cells).unwrap().is_none());
    }

    #[test]
    fn passwords_are_checked_apart_from_the_store() {
        let dir = tempfile::tempdir().unwrap();
        let s = Store::open(&dir.path().join("g.db")).unwrap();
        s.add_user("team", Role::Team, "team password").unwrap();
        let before = s.credentials("team").unwrap();
        assert!(before.is_some());
        assert_eq!(verify_password(before.as_ref(), "team password"), Some(Role::Team));
        assert_eq!(verify_password(before.as_ref(), "wrong password"), None);
        assert_eq!(s.credentials("nobody").unwrap(), None);
        // The stand-in hash of unknown names opens nothing, not even with its own password.
        assert_eq!(verify_password(None, "no user has this password"), None);
        // A login checked against the old hash sees that it changed (the server refuses it).
        s.set_password("team", "a new team password").unwrap();
        assert_ne!(s.credentials("team").unwrap(), before);
    }

    #[test]
    fn the_last_operator_stays_and_password_changes_end_sessions() {
        let dir = tempfile::tempdir().unwrap();
        let s = Store::open(&dir.path().join("g.db")).unwrap();
        s.add_user("op", Role::Operator, "operator password").unwrap();
        s.add_user("team", Role::Team, "team password").unwrap();
        assert!(matches!(s.add_user("op", Role::Team, "another password"), Err(StoreError::Conflict(_))));
        assert!(matches!(s.remove_user("op"), Err(StoreError::Conflict(_))), "the last operator");
        let token = s.create_session("team", 60.0).unwrap();
        assert!(s.session(&token).unwrap().is_some());
        assert!(matches!(s.set_password("team", "short"), Err(StoreError::User(_))));
        assert!(s.session(&token).unwrap().is_some(), "a refused change ends nothing");
        assert!(s.set_password("team", "a new team password").unwrap());
        assert!(s.session(&token).unwrap().is_none());
        assert_eq!(s.check_password("team", "team password").unwrap(), None);
        assert_eq!(s.check_password("team", "a new team password").unwrap(), Some(Role::Team));
        assert!(!s.set_password("nobody", "a long password").unwrap());
        let token = s.create_session("team", 60.0).unwrap();
        assert!(s.remove_user("team").unwrap());
        assert!(s.session(&token).unwrap().is_none() && !s.remove_user("team").unwrap());
        s.add_user("op2", Role::Operator, "operator password 2").unwrap();
        assert!(s.remove_user("op").unwrap(), "not the last operator any more");
        let users = s.users().unwrap();
        assert_eq!(users.iter().map(|u| (u.0.as_str(), u.1)).collect::<Vec<_>>(), [("op2", Role::Operator)]);
    }
}
