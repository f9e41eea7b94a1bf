//! The drone's persistent outbox: an append-only log, fsynced before a message is first sent,
//! so an agent killed at any point resends on restart everything the ground has not
//! acknowledged. A plain file rather than a database: the agent appends and rarely compacts, and
//! a line-oriented log survives power loss mid-write (a torn last line is ignored).
//!
//! Records, one per line: `P <seq> <kind> <hex>` (stored), `A <seq>` (acknowledged),
//! `H <seq>` (sequence numbers below this were handed out: a restarted sealer starts there, so a
//! nonce is never reused even after everything was acknowledged).

use anyhow::{Context, Result};
use proto::link::{Store, Stored};
use proto::wire::Kind;
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Sequence numbers reserved per `H` record (one fsync per this many messages at most).
const RESERVE: u32 = 1024;

#[derive(Debug)]
pub struct FileOutbox {
    path: PathBuf,
    file: std::fs::File,
    live: BTreeMap<u32, Stored>,
    reserved: u32,
    dead: usize,
}

impl FileOutbox {
    /// Where the outbox lives.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Opens (or creates) the outbox; returns it, what it still holds, and the first sequence
    /// number the sealer may use.
    pub fn open(path: &Path) -> Result<(FileOutbox, Vec<Stored>, u32)> {
        let (live, reserved, dead) = Self::parse(path)?;
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .with_context(|| format!("cannot open outbox {}", path.display()))?;
        let mut ob = FileOutbox { path: path.to_path_buf(), file, live, reserved, dead };
        let stored: Vec<Stored> = ob.live.values().cloned().collect();
        let next = ob.reserved;
        ob.compact()?;
        Ok((ob, stored, next))
    }

    /// What an outbox file holds and the first free sequence number, read without opening it
    /// for writing (opening compacts it): for looking into the outbox of a running agent.
    pub fn read(path: &Path) -> Result<(Vec<Stored>, u32)> {
        let (live, reserved, _) = Self::parse(path)?;
        Ok((live.into_values().collect(), reserved))
    }

    /// The live messages, the reserved sequence bound and the count of dead lines.
    fn parse(path: &Path) -> Result<(BTreeMap<u32, Stored>, u32, usize)> {
        let mut live = BTreeMap::new();
        let mut reserved = 1;
        let mut dead = 0;
        if path.exists() {
            let text = std::fs::read(path).with_context(|| format!("cannot read outbox {}", path.display()))?;
            let text = String::from_utf8_lossy(&text);
            let complete = text.rfind('\n').map_or("", |i| &text[..i]);
            for (n, line) in complete.lines().enumerate() {
                let f: Vec<&str> = line.split(' ').collect();
                let bad = || anyhow::anyhow!("outbox {} line {}: cannot parse {line:?}", path.display(), n + 1);
                match f.as_slice() {
                    ["P", seq, kind, hex] => {
                        let seq: u32 = seq.parse().map_err(|_| bad())?;
                        let kind = Kind::from_code(kind.parse().map_err(|_| bad())?).ok_or_else(bad)?;
                        let bytes = hex::decode(hex).map_err(|_| bad())?;
                        reserved = reserved.max(seq + 1);
                        live.insert(seq, Stored { seq, kind, bytes });
                    }
                    ["A", seq] => {
                        live.remove(&seq.parse::<u32>().map_err(|_| bad())?);
                        dead += 2;
                    }
                    ["H", seq] => reserved = reserved.max(seq.parse().map_err(|_| bad())?),
                    _ => return Err(bad()),
                }
            }
        }
        Ok((live, reserved, dead))
    }

    pub fn len(&self) -> usize {
        self.live.len()
    }

    pub fn is_empty(&self) -> bool {
        self.live.is_empty()
    }

    /// Rewrites the log with only what is live (atomically: a new file renamed over the old).
    fn compact(&mut self) -> Result<()> {
        let tmp = self.path.with_extension("compact");
        {
            let mut f = std::io::BufWriter::new(std::fs::File::create(&tmp)?);
            writeln!(f, "H {}", self.reserved)?;
            for m in self.live.values() {
                writeln!(f, "P {} {} {}", m.seq, m.kind as u8, hex::encode(&m.bytes))?;
            }
            f.into_inner().map_err(|e| e.into_error())?.sync_all()?;
        }
        std::fs::rename(&tmp, &self.path)?;
        if let Some(dir) = self.path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::File::open(dir)?.sync_all()?;
        }
        self.file = std::fs::OpenOptions::new().append(true).open(&self.path)?;
        self.dead = 0;
        Ok(())
    }
}

impl Store for FileOutbox {
    fn put(&mut self, m: &Stored) -> Result<(), String> {
        let mut line = String::new();
        if m.seq >= self.reserved {
            self.reserved = m.seq + RESERVE;
            line += &format!("H {}\n", self.reserved);
        }
        line += &format!("P {} {} {}\n", m.seq, m.kind as u8, hex::encode(&m.bytes));
        self.file.write_all(line.as_bytes()).and_then(|()| self.file.sync_data()).map_err(|e| e.to_string())?;
        self.live.insert(m.seq, m.clone());
        Ok(())
    }

    fn remove(&mut self, seq: u32) -> Result<(), String> {
        if self.live.remove(&seq).is_none() {
            return Ok(());
        }
        // Not fsynced: a lost removal only means one more resend after a crash.
        writeln!(self.file, "A {seq}").map_err(|e| e.to_string())?;
        self.dead += 2;
        if self.dead > 2 * self.live.len() + 4096 {
            self.compact().map_err(|e| e.to_string())?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn survives_restarts_and_never_reuses_a_sequence_number() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("outbox.log");
        let (mut ob, held, next) = FileOutbox::open(&path).unwrap();
        assert!(held.is_empty());
        assert_eq!(next, 1);
        for seq in 1..=5 {
            ob.put(&Stored { seq, kind: Kind::Alert, bytes: vec![seq as u8; 10] }).unwrap();
        }
        ob.remove(2).unwrap();
        ob.remove(4).unwrap();
        drop(ob);
        let (mut ob, held, next) = FileOutbox::open(&path).unwrap();
        assert_eq!(held.iter().map(|m| m.seq).collect::<Vec<_>>(), vec![1, 3, 5]);
        assert_eq!(held[1].bytes, vec![3; 10]);
        assert!(next > 5);
        for seq in [1, 3, 5] {
            ob.remove(seq).unwrap();
        }
        drop(ob);
        // All acknowledged: the sealer still starts above every number used.
        let (_, held, next2) = FileOutbox::open(&path).unwrap();
        assert!(held.is_empty());
        assert!(next2 >= next);
    }

    #[test]
    fn a_torn_last_line_is_ignored_and_garbage_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("outbox.log");
        std::fs::write(&path, "H 10\nP 3 1 abcd\nP 4 1 ab").unwrap();
        let (_, held, next) = FileOutbox::open(&path).unwrap();
        assert_eq!(held.len(), 1);
        assert_eq!(next, 10);
        std::fs::write(&path, "H 10\nX what\n").unwrap();
        assert!(FileOutbox::open(&path).unwrap_err().to_string().contains("line 2"));
    }
}
