//! Iridium Short Burst Data through the drone's modem (an Iridium 9602/9603, as in a RockBLOCK),
//! over its serial AT interface: one mobile-originated message of up to 340 bytes out and at
//! most one mobile-terminated message of up to 270 bytes in per session (`AT+SBDWB`,
//! `AT+SBDIX`, `AT+SBDRB`, after the Iridium ISU AT Command Reference). The ground receives the
//! drone's messages through the RockBLOCK delivery webhook and answers through the RockBLOCK MT
//! API (see `ground::link`).
//!
//! A session takes seconds to a minute and blocks the modem, so the modem runs in a thread of
//! its own and [`SbdTransport::pump`] never waits for it. A message stays in the modem's
//! buffer until a session delivered it (the modem keeps it across failed sessions, which are
//! retried with backoff). The ground's acknowledgements, priors and commands come up in
//! sessions: the modem registers for ring alerts (`AT+SBDMTA=1`, `AT+SBDREG`), announces a
//! message waiting at the gateway unasked (`SBDRING`), and the transport answers it with a
//! session (`AT+SBDIXA`) within about a second; mailbox checks between messages are the
//! fallback where rings do not come (no registration, or a ring missed). [`SimModem`] is a
//! modem in memory with its gateway, for tests and drills.

use crate::transport::Uplink;
use crate::uplink::Order;
use anyhow::{Context, Result, bail};
use proto::DroneId;
use proto::link::{Sender, Store};
use proto::wire::{DOWNLINK_MAX, MissionKey, UPLINK_MAX};
use std::collections::VecDeque;
use std::io::{ErrorKind, Read, Write};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// How long the modem may take to answer a command, and a session (`AT+SBDIX` waits for the
/// satellite: the 9603's own session timeout is about a minute).
const COMMAND_TIMEOUT: Duration = Duration::from_secs(5);
const SESSION_TIMEOUT: Duration = Duration::from_secs(90);

/// The modem's checksum of a message: the low 16 bits of the sum of its bytes, sent high byte
/// first (one line of arithmetic that the AT reference defines; no crate computes it).
pub fn checksum(data: &[u8]) -> u16 {
    data.iter().fold(0u16, |s, b| s.wrapping_add(u16::from(*b)))
}

/// What `AT+SBDIX` reports of a session.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Session {
    /// 0-4: the mobile-originated message went; 10-38 and 64-65: it did not (32: no network
    /// service, 36: try later, 17-19: the link dropped).
    pub mo_status: u8,
    pub momsn: u16,
    /// 0: no message waiting, 1: one received, 2: the mailbox check failed.
    pub mt_status: u8,
    pub mtmsn: u16,
    pub mt_length: u16,
    /// Messages still waiting at the gateway.
    pub mt_queued: u16,
}

impl Session {
    pub fn sent(&self) -> bool {
        self.mo_status <= 4
    }

    /// `+SBDIX: <MO status>, <MOMSN>, <MT status>, <MTMSN>, <MT length>, <MT queued>`.
    pub fn parse(line: &str) -> Result<Session> {
        let f: Vec<u16> = report_fields(line, "+SBDIX:")?;
        let [mo, momsn, mt, mtmsn, len, queued] = f[..] else {
            bail!("+SBDIX report with {} fields, not 6: {line:?}", f.len())
        };
        let status = |v: u16| u8::try_from(v).with_context(|| format!("+SBDIX status {v} out of range: {line:?}"));
        Ok(Session { mo_status: status(mo)?, momsn, mt_status: status(mt)?, mtmsn, mt_length: len, mt_queued: queued })
    }
}

/// The numbers of a report `PREFIX a, b, ...`.
fn report_fields<T: std::str::FromStr>(line: &str, prefix: &str) -> Result<Vec<T>> {
    let rest = line.trim().strip_prefix(prefix).with_context(|| format!("not an {prefix} report: {line:?}"))?;
    rest.split(',')
        .map(|v| v.trim().parse::<T>())
        .collect::<Result<_, _>>()
        .map_err(|_| anyhow::anyhow!("{prefix} report with a field that is not a number: {line:?}"))
}

/// What `AT+SBDREG` reports of a registration for ring alerts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Registration {
    /// 0 detached, 1 not registered, 2 registered, 3 denied, 4 unknown.
    pub status: u8,
    /// 0: none; 2-15 from the gateway (15: access denied), 16-36 from the modem (32: no
    /// network service, 36: try later, one registration a three minutes).
    pub error: u8,
}

impl Registration {
    /// `+SBDREG:<status>,<reg err>`.
    pub fn parse(line: &str) -> Result<Registration> {
        let f: Vec<u8> = report_fields(line, "+SBDREG:")?;
        let [status, error] = f[..] else { bail!("+SBDREG report with {} fields, not 2: {line:?}", f.len()) };
        Ok(Registration { status, error })
    }
}

/// What a registration status (`+SBDREG`) means.
pub fn registration_status(status: u8) -> &'static str {
    match status {
        0 => "detached",
        1 => "not registered",
        2 => "registered",
        3 => "registration denied",
        _ => "registration unknown",
    }
}

impl std::fmt::Display for Registration {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let status = registration_status(self.status);
        let why = match self.error {
            0 => "",
            15 => " (the gateway denies access)",
            17 => " (the gateway did not answer)",
            18 | 19 => " (the link dropped)",
            32 => " (no network service: no satellite in view)",
            35 => " (the modem is busy)",
            36 => " (try later: one registration a three minutes)",
            _ => " (failed)",
        };
        write!(f, "{status}, error {}{why}", self.error)
    }
}

/// The modem's AT interface over any byte stream (a serial port, or [`SimModem`]).
pub struct Modem<P> {
    port: P,
    pending: Vec<u8>,
    /// An `SBDRING` was read since [`Modem::take_ring`] last asked.
    rang: bool,
    command_timeout: Duration,
    session_timeout: Duration,
}

impl<P> std::fmt::Debug for Modem<P> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Modem").field("pending", &self.pending.len()).finish_non_exhaustive()
    }
}

impl<P: Read + Write> Modem<P> {
    /// Takes the modem: echo off, no hardware flow control (a RockBLOCK wired with TX/RX only),
    /// the outgoing buffer cleared.
    pub fn new(port: P) -> Result<Modem<P>> {
        Self::with_timeouts(port, COMMAND_TIMEOUT, SESSION_TIMEOUT)
    }

    /// As [`Modem::new`], waiting at most `command` for a command's answer and `session` for
    /// a session's.
    pub fn with_timeouts(port: P, command: Duration, session: Duration) -> Result<Modem<P>> {
        let mut m =
            Modem { port, pending: Vec::new(), rang: false, command_timeout: command, session_timeout: session };
        // With echo still on, the first answer holds the command itself; `command` skips it.
        m.command("ATE0", m.command_timeout).context("the modem does not answer AT commands")?;
        m.command("AT&K0", m.command_timeout)?;
        m.clear_mo()?;
        Ok(m)
    }

    /// The modem's IMEI (`AT+CGSN`): what the RockBLOCK account and the ground's MT messages
    /// name it by.
    pub fn imei(&mut self) -> Result<String> {
        let lines = self.command("AT+CGSN", self.command_timeout)?;
        let imei = lines.into_iter().find(|l| l.len() == 15 && l.bytes().all(|b| b.is_ascii_digit()));
        imei.context("AT+CGSN gave no 15-digit IMEI")
    }

    /// Signal strength, 0-5 bars (`AT+CSQ`).
    pub fn signal(&mut self) -> Result<u8> {
        let lines = self.command("AT+CSQ", self.command_timeout)?;
        let v = lines.iter().find_map(|l| l.strip_prefix("+CSQ:")).context("no +CSQ report")?;
        v.trim().parse().with_context(|| format!("+CSQ:{v}"))
    }

    /// Loads the mobile-originated buffer with `data` (`AT+SBDWB`).
    pub fn write_mo(&mut self, data: &[u8]) -> Result<()> {
        if data.is_empty() || data.len() > DOWNLINK_MAX {
            bail!("an SBD message of {} bytes: 1..{DOWNLINK_MAX}", data.len());
        }
        self.send_line(&format!("AT+SBDWB={}", data.len()))?;
        let ready = self.read_line(self.command_timeout)?;
        if ready != "READY" {
            // The size refused outright (3), or an ERROR.
            self.finish(self.command_timeout)?;
            bail!("AT+SBDWB={}: {ready:?} instead of READY", data.len());
        }
        let mut framed = data.to_vec();
        framed.extend_from_slice(&checksum(data).to_be_bytes());
        self.port.write_all(&framed).context("writing the message to the modem")?;
        self.port.flush()?;
        let status = self.read_line(self.command_timeout)?;
        self.finish(self.command_timeout)?;
        match status.as_str() {
            "0" => Ok(()),
            "1" => bail!("AT+SBDWB: the modem timed out waiting for the message"),
            "2" => bail!("AT+SBDWB: the modem's checksum differs"),
            "3" => bail!("AT+SBDWB: the modem refused the message's size"),
            other => bail!("AT+SBDWB: status {other:?}"),
        }
    }

    /// Clears the mobile-originated buffer (`AT+SBDD0`), so that a mailbox check sends nothing.
    pub fn clear_mo(&mut self) -> Result<()> {
        let lines = self.command("AT+SBDD0", self.command_timeout)?;
        match lines.first().map(String::as_str) {
            Some("0") => Ok(()),
            other => bail!("AT+SBDD0: {other:?}"),
        }
    }

    /// A session with the satellite (`AT+SBDIX`, or `AT+SBDIXA` in answer to a ring alert):
    /// sends the buffer, if loaded, and checks the mailbox. Every such session also renews the
    /// modem's registration for ring alerts.
    pub fn session(&mut self, answering_ring: bool) -> Result<Session> {
        let cmd = if answering_ring { "AT+SBDIXA" } else { "AT+SBDIX" };
        let lines = self.command(cmd, self.session_timeout)?;
        let line = lines.iter().find(|l| l.starts_with("+SBDIX:")).with_context(|| format!("{cmd} gave no report"))?;
        Session::parse(line)
    }

    /// Asks for ring alerts, so that a message the ground queues is announced (`SBDRING`) and
    /// fetched at once rather than at the next mailbox check: ring indications on
    /// (`AT+SBDMTA=1`), then a registration with the network (`AT+SBDREG`, a session of its own
    /// that moves no message). Where the registration fails (no satellite in view, or the
    /// modem's limit of one a three minutes) the indications stay on and the next `AT+SBDIX`
    /// registers.
    pub fn enable_ring_alerts(&mut self) -> Result<Registration> {
        self.command("AT+SBDMTA=1", self.command_timeout)?;
        let lines = self.command("AT+SBDREG", self.session_timeout)?;
        let line = lines.iter().find(|l| l.starts_with("+SBDREG:")).context("AT+SBDREG gave no report")?;
        let r = Registration::parse(line)?;
        if r.status != 2 {
            bail!("AT+SBDREG: {r}");
        }
        Ok(r)
    }

    /// The registration the modem holds, without a session (`AT+SBDREG?`): 0 detached, 1 not
    /// registered, 2 registered, 3 denied.
    pub fn registration(&mut self) -> Result<u8> {
        let lines = self.command("AT+SBDREG?", self.command_timeout)?;
        let v = lines.iter().find_map(|l| l.strip_prefix("+SBDREG:")).context("AT+SBDREG? gave no report")?;
        v.trim().parse().with_context(|| format!("+SBDREG:{v}"))
    }

    /// Whether a ring alert came since the last call: read between commands within `wait`, or
    /// seen while a command was answered.
    pub fn take_ring(&mut self, wait: Duration) -> Result<bool> {
        let deadline = Instant::now() + wait;
        loop {
            // Complete lines only: a line cut short waits for the rest at the next call.
            while let Some(other) = self.pending_line() {
                tracing::debug!("the SBD modem said {other:?} unasked");
            }
            if Instant::now() >= deadline || !self.fill_until(deadline)? {
                break;
            }
        }
        Ok(std::mem::take(&mut self.rang))
    }

    /// The mobile-terminated message a session received (`AT+SBDRB`).
    pub fn read_mt(&mut self) -> Result<Vec<u8>> {
        self.send_line("AT+SBDRB")?;
        // What is left of the last answer's line end; the length's high byte is 0 or 1.
        let deadline = Instant::now() + self.command_timeout;
        loop {
            while self.pending.first().is_some_and(|b| *b == b'\r' || *b == b'\n') {
                self.pending.remove(0);
            }
            // A ring alert may come unasked before the answer; the length's high byte is
            // never 'S'.
            const RING: &[u8] = b"SBDRING";
            if self.pending.starts_with(RING)
                && self.pending.get(RING.len()).is_some_and(|b| *b == b'\r' || *b == b'\n')
            {
                self.pending.drain(..RING.len());
                self.rang = true;
                continue;
            }
            if !self.pending.is_empty() {
                break;
            }
            self.fill(deadline)?;
        }
        let mut head = [0u8; 2];
        self.read_exact(&mut head, self.command_timeout)?;
        let n = usize::from(u16::from_be_bytes(head));
        if n > UPLINK_MAX {
            bail!("AT+SBDRB: a message of {n} bytes, more than the {UPLINK_MAX} an SBD message holds");
        }
        let mut body = vec![0u8; n + 2];
        self.read_exact(&mut body, self.command_timeout)?;
        let sum = u16::from_be_bytes([body[n], body[n + 1]]);
        body.truncate(n);
        self.finish(self.command_timeout)?;
        if sum != checksum(&body) {
            bail!("AT+SBDRB: the message's checksum differs ({sum:#06x} against {:#06x})", checksum(&body));
        }
        Ok(body)
    }

    /// Sends `cmd` and returns the lines up to `OK` (an `ERROR` is an error), the echo skipped.
    fn command(&mut self, cmd: &str, timeout: Duration) -> Result<Vec<String>> {
        self.send_line(cmd)?;
        let deadline = Instant::now() + timeout;
        let mut lines = Vec::new();
        loop {
            let line = self.read_line(deadline.saturating_duration_since(Instant::now()))?;
            match line.as_str() {
                "OK" => return Ok(lines),
                "ERROR" => bail!("{cmd}: ERROR"),
                l if l == cmd => {}
                _ => lines.push(line),
            }
        }
    }

    /// Reads to the `OK` that ends a command answered in parts.
    fn finish(&mut self, timeout: Duration) -> Result<()> {
        let deadline = Instant::now() + timeout;
        loop {
            match self.read_line(deadline.saturating_duration_since(Instant::now()))?.as_str() {
                "OK" => return Ok(()),
                "ERROR" => bail!("the modem answered ERROR"),
                _ => {}
            }
        }
    }

    fn send_line(&mut self, cmd: &str) -> Result<()> {
        self.port.write_all(format!("{cmd}\r").as_bytes()).with_context(|| format!("writing {cmd} to the modem"))?;
        self.port.flush()?;
        Ok(())
    }

    /// The next non-empty line (CR/LF stripped), but for ring alerts: the modem announces a
    /// waiting message unasked ("SBDRING", where ring alerts are enabled), which is noted for
    /// [`Modem::take_ring`].
    fn read_line(&mut self, timeout: Duration) -> Result<String> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(text) = self.pending_line() {
                return Ok(text);
            }
            self.fill(deadline)?;
        }
    }

    /// The next complete non-empty line read so far (CR/LF stripped); a ring alert among them
    /// is noted for [`Modem::take_ring`] and passed over.
    fn pending_line(&mut self) -> Option<String> {
        while let Some(end) = self.pending.iter().position(|b| *b == b'\n' || *b == b'\r') {
            let line: Vec<u8> = self.pending.drain(..=end).collect();
            let text = String::from_utf8_lossy(&line).trim().to_string();
            if text == "SBDRING" {
                self.rang = true;
            } else if !text.is_empty() {
                return Some(text);
            }
        }
        None
    }

    fn read_exact(&mut self, out: &mut [u8], timeout: Duration) -> Result<()> {
        let deadline = Instant::now() + timeout;
        while self.pending.len() < out.len() {
            self.fill(deadline)?;
        }
        out.copy_from_slice(&self.pending[..out.len()]);
        self.pending.drain(..out.len());
        Ok(())
    }

    fn fill(&mut self, deadline: Instant) -> Result<()> {
        if !self.fill_until(deadline)? {
            bail!("the modem did not answer in time");
        }
        Ok(())
    }

    /// Reads what the modem sends next; false where nothing came by `deadline`.
    fn fill_until(&mut self, deadline: Instant) -> Result<bool> {
        let mut buf = [0u8; 512];
        loop {
            match self.port.read(&mut buf) {
                Ok(0) => bail!("the modem's port closed"),
                Ok(n) => {
                    self.pending.extend_from_slice(&buf[..n]);
                    return Ok(true);
                }
                Err(e) if matches!(e.kind(), ErrorKind::TimedOut | ErrorKind::WouldBlock | ErrorKind::Interrupted) => {
                    if Instant::now() >= deadline {
                        return Ok(false);
                    }
                    // A serial port's read waits for its own timeout; an empty stream in memory
                    // returns at once.
                    std::thread::sleep(Duration::from_millis(1));
                }
                Err(e) => return Err(e).context("reading from the modem"),
            }
        }
    }
}

/// The modem's serial port (reads wait at most 200 ms, then [`Modem`] polls to its deadline).
pub fn open_port(path: &str, baud: u32) -> Result<Box<dyn serialport::SerialPort>> {
    serialport::new(path, baud)
        .timeout(Duration::from_millis(200))
        .open()
        .with_context(|| format!("cannot open the SBD modem's port {path}"))
}

/// When the transport starts sessions.
#[derive(Debug, Clone, Copy)]
pub struct SbdConfig {
    /// Mailbox checks while nothing is to be sent (the ground's acks and orders come up only in
    /// a session), seconds.
    pub mailbox_check_s: f64,
    /// First wait after a failed session, doubled per failure up to `retry_max_s`.
    pub retry_s: f64,
    pub retry_max_s: f64,
    /// Register for ring alerts ([`Modem::enable_ring_alerts`]): a message the ground queues
    /// is then fetched within about a second of the modem's announcing it, not at the next
    /// mailbox check.
    pub ring_alerts: bool,
}

impl Default for SbdConfig {
    fn default() -> Self {
        // A failed session most often means no satellite in view: the 9603 asks for a few
        // seconds to minutes (status 36: three minutes).
        SbdConfig { mailbox_check_s: 60.0, retry_s: 20.0, retry_max_s: 300.0, ring_alerts: true }
    }
}

/// How often the modem's thread, while idle, reads the port for a ring alert, and how long
/// it waits there each time (a serial port's own read timeout may hold it longer).
const RING_POLL: Duration = Duration::from_millis(500);
const RING_READ: Duration = Duration::from_millis(20);

/// A session for the modem's thread: the message to send, if any, and whether it answers a
/// ring alert.
#[derive(Debug)]
struct Job {
    data: Option<Vec<u8>>,
    answering_ring: bool,
}

/// What the modem's thread did with a job, or heard between them.
#[derive(Debug)]
enum Outcome {
    Session {
        session: Session,
        mt: Option<Vec<u8>>,
    },
    Failed(String),
    /// The modem announced a message waiting at the gateway.
    Ring,
    /// The registration for ring alerts, at the start.
    Registered(Result<Registration, String>),
}

/// Counts of what the transport did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SbdStats {
    pub sessions: u64,
    pub failed_sessions: u64,
    /// Mobile-originated messages delivered, and mobile-terminated ones received.
    pub sent: u64,
    pub received: u64,
    /// Ring alerts heard, and whether the registration for them succeeded at the start.
    pub rings: u64,
    pub ring_alerts_registered: bool,
}

/// The drone's link over Iridium SBD.
#[derive(Debug)]
pub struct SbdTransport {
    jobs: mpsc::Sender<Job>,
    outcomes: mpsc::Receiver<Outcome>,
    busy: bool,
    /// A ring alert not yet answered by a session.
    ring: bool,
    /// The message in the modem's buffer until a session delivered it.
    loaded: Option<Vec<u8>>,
    /// Acknowledgements owed to the ground for its orders, ahead of the sender's messages.
    acks_out: VecDeque<Vec<u8>>,
    uplink: Uplink,
    cfg: SbdConfig,
    next_session_s: f64,
    failures: u32,
    mt_queued: u16,
    pub stats: SbdStats,
}

impl SbdTransport {
    /// The modem on serial port `path` (a RockBLOCK: 19,200 baud).
    pub fn open(path: &str, baud: u32, key: &MissionKey, cfg: SbdConfig) -> Result<SbdTransport> {
        Self::with_port(open_port(path, baud)?, key, cfg).with_context(|| format!("the SBD modem on {path}"))
    }

    /// The modem on any byte stream; checks that it answers before returning.
    pub fn with_port<P: Read + Write + Send + 'static>(
        port: P,
        key: &MissionKey,
        cfg: SbdConfig,
    ) -> Result<SbdTransport> {
        let mut modem = Modem::new(port)?;
        let (jobs, job_rx) = mpsc::channel::<Job>();
        let (done, outcomes) = mpsc::channel();
        let rings = cfg.ring_alerts;
        std::thread::Builder::new().name("sbd-modem".into()).spawn(move || {
            if rings {
                let r = modem.enable_ring_alerts().map_err(|e| format!("{e:#}"));
                if done.send(Outcome::Registered(r)).is_err() {
                    return;
                }
            }
            // Said once while the port keeps failing between sessions.
            let mut port_error = false;
            // Ends when the transport is dropped (its end of the channel closes).
            loop {
                let job = match job_rx.recv_timeout(RING_POLL) {
                    Ok(job) => job,
                    Err(mpsc::RecvTimeoutError::Timeout) => {
                        match modem.take_ring(RING_READ) {
                            Ok(rang) => {
                                port_error = false;
                                if rang && done.send(Outcome::Ring).is_err() {
                                    return;
                                }
                            }
                            Err(e) if !port_error => {
                                port_error = true;
                                tracing::warn!("the SBD modem between sessions: {e:#}");
                            }
                            Err(_) => {}
                        }
                        continue;
                    }
                    Err(mpsc::RecvTimeoutError::Disconnected) => return,
                };
                let r = (|| -> Result<(Session, Option<Vec<u8>>)> {
                    if let Some(data) = &job.data {
                        modem.write_mo(data)?;
                    }
                    let s = modem.session(job.answering_ring)?;
                    if s.sent() && job.data.is_some() {
                        // Sent: a later mailbox check must not send it again.
                        modem.clear_mo()?;
                    }
                    let mt = if s.mt_status == 1 { Some(modem.read_mt()?) } else { None };
                    Ok((s, mt))
                })();
                // A ring heard while the modem answered is for a message this session did
                // not bring (if it brought one, `mt_queued` tells of any more).
                let rang = modem.take_ring(Duration::ZERO).unwrap_or(false);
                let (out, ring_again) = match r {
                    Ok((session, mt)) => {
                        let again = rang && session.mt_status != 1;
                        (Outcome::Session { session, mt }, again)
                    }
                    Err(e) => (Outcome::Failed(format!("{e:#}")), rang),
                };
                if done.send(out).is_err() || (ring_again && done.send(Outcome::Ring).is_err()) {
                    return;
                }
            }
        })?;
        Ok(SbdTransport {
            jobs,
            outcomes,
            busy: false,
            ring: false,
            loaded: None,
            acks_out: VecDeque::new(),
            uplink: Uplink::new(key),
            cfg,
            next_session_s: 0.0,
            failures: 0,
            mt_queued: 0,
            stats: SbdStats::default(),
        })
    }

    /// Takes what the last session brought, and starts the next one when it is due: with the
    /// next message (an ack owed first, else what the sender allows at `now_s`), or a mailbox
    /// check. Returns how many of the sender's messages were settled. Never waits for the modem.
    pub fn pump(&mut self, drone: DroneId, sender: &mut Sender, store: &mut dyn Store, now_s: f64) -> Result<usize> {
        let mut settled = 0;
        loop {
            let out = match self.outcomes.try_recv() {
                Ok(out) => out,
                Err(mpsc::TryRecvError::Empty) => break,
                Err(mpsc::TryRecvError::Disconnected) => bail!("the SBD modem's thread has stopped"),
            };
            let ended = match out {
                Outcome::Ring => {
                    self.stats.rings += 1;
                    self.ring = true;
                    continue;
                }
                Outcome::Registered(Ok(r)) => {
                    self.stats.ring_alerts_registered = true;
                    tracing::info!("SBD ring alerts on ({r})");
                    continue;
                }
                Outcome::Registered(Err(e)) => {
                    tracing::warn!(
                        "SBD ring alerts not registered ({e}): the ground's messages come up at the mailbox checks, every {:.0} s, until a session registers",
                        self.cfg.mailbox_check_s
                    );
                    continue;
                }
                Outcome::Failed(e) => Err(e),
                Outcome::Session { session, mt } => Ok((session, mt)),
            };
            self.busy = false;
            self.stats.sessions += 1;
            let (session, mt) = match ended {
                Ok(s) => s,
                Err(e) => {
                    self.failed(now_s, &e);
                    continue;
                }
            };
            if let Some(bytes) = mt {
                self.stats.received += 1;
                settled += self.uplink.receive(&bytes, drone, sender, store, now_s)?;
            }
            self.mt_queued = session.mt_queued;
            if session.sent() {
                if self.loaded.is_some() {
                    // The number the RockBLOCK portal and the ground's webhook name it by.
                    tracing::debug!(momsn = session.momsn, "SBD message delivered");
                }
                self.stats.sent += u64::from(self.loaded.take().is_some());
                self.failures = 0;
                self.next_session_s = now_s;
            } else {
                self.failed(now_s, &format!("MO status {}", session.mo_status));
            }
        }
        self.acks_out.extend(self.uplink.acks_due(sender, now_s)?);
        // A ring alert says the satellite is in view: it does not wait out a failure's backoff.
        if self.busy || (now_s < self.next_session_s && !self.ring) {
            return Ok(settled);
        }
        if self.loaded.is_none() {
            self.loaded = self.acks_out.pop_front().or_else(|| sender.poll_transmit(now_s));
        }
        if self.loaded.as_ref().is_some_and(|d| d.len() > DOWNLINK_MAX) {
            // Only from an outbox filled for a wider link: it stays there, unacknowledged, for
            // `aos-agent deliver` over UDP; the link goes on with the rest.
            let n = self.loaded.take().map_or(0, |d| d.len());
            tracing::error!("a {n}-byte packet cannot go over SBD (at most {DOWNLINK_MAX}); it stays in the outbox");
        }
        if let Some(data) = &self.loaded {
            self.start(Some(data.clone()))?;
        } else if self.ring || self.mt_queued > 0 || now_s >= self.next_session_s + self.cfg.mailbox_check_s {
            self.start(None)?;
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

    fn start(&mut self, data: Option<Vec<u8>>) -> Result<()> {
        let job = Job { data, answering_ring: std::mem::take(&mut self.ring) };
        self.jobs.send(job).map_err(|_| anyhow::anyhow!("the SBD modem's thread has stopped"))?;
        self.busy = true;
        Ok(())
    }

    fn failed(&mut self, now_s: f64, why: &str) {
        self.stats.failed_sessions += 1;
        let wait = (self.cfg.retry_s * 2f64.powi(self.failures.min(16) as i32)).min(self.cfg.retry_max_s);
        self.failures += 1;
        tracing::warn!("SBD session failed ({why}); the next in {wait:.0} s");
        // The mailbox check counts from here too.
        self.next_session_s = now_s + wait;
    }
}

/// The Iridium side of a [`SimModem`]: what reached the gateway, what waits for the drone,
/// and whether the sky is clear.
#[derive(Default)]
pub struct Gateway {
    /// Mobile-originated messages delivered, with their MOMSN.
    pub delivered: Vec<(u16, Vec<u8>)>,
    /// Mobile-terminated messages waiting for the drone's next session.
    pub waiting: VecDeque<Vec<u8>>,
    /// Sessions still to fail with status 32 (no network service).
    pub outage_sessions: u32,
    /// Beyond those, the chance that a session finds no satellite, and its generator.
    pub sky: Option<(f64, rand::rngs::StdRng)>,
    /// How long a session or a registration takes, wall time (a 9603's: 5-20 s; none in
    /// tests).
    pub session_time: Duration,
    /// Ring alerts for the modem to announce before its next answer.
    pub rings: u32,
    /// The modem's IMEI.
    pub imei: String,
    /// Called with each delivered message (a drill forwards it to the ground's webhook).
    #[allow(clippy::type_complexity)]
    pub on_delivery: Option<Box<dyn FnMut(u16, &[u8]) + Send>>,
    momsn: u16,
    mtmsn: u16,
}

impl Gateway {
    /// Whether the next session finds no satellite.
    fn clouded(&mut self) -> bool {
        if self.outage_sessions > 0 {
            self.outage_sessions -= 1;
            return true;
        }
        self.sky.as_mut().is_some_and(|(p, rng)| rand::Rng::random_bool(rng, p.clamp(0.0, 1.0)))
    }
}

impl std::fmt::Debug for Gateway {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Gateway")
            .field("delivered", &self.delivered.len())
            .field("waiting", &self.waiting.len())
            .field("outage_sessions", &self.outage_sessions)
            .finish_non_exhaustive()
    }
}

/// A 9603 in memory: answers the AT commands [`Modem`] uses, as the AT reference specifies
/// them, with its buffers and a [`Gateway`] behind it.
#[derive(Debug)]
pub struct SimModem {
    gateway: Arc<Mutex<Gateway>>,
    echo: bool,
    input: Vec<u8>,
    /// Bytes still expected for `AT+SBDWB` (message and checksum).
    binary: Option<usize>,
    mo: Option<Vec<u8>>,
    mt: Option<Vec<u8>>,
    output: VecDeque<u8>,
    /// Ring indications on (`AT+SBDMTA`), the registration they need (`AT+SBDREG` or any
    /// session), and how many of the gateway's waiting messages were announced.
    mta: bool,
    registered: bool,
    announced: usize,
}

impl SimModem {
    /// A modem (echo on, as after power-up) and its gateway.
    pub fn new() -> (SimModem, Arc<Mutex<Gateway>>) {
        let g = Arc::new(Mutex::new(Gateway { imei: "300234060000001".into(), ..Gateway::default() }));
        let m = SimModem {
            gateway: g.clone(),
            echo: true,
            input: Vec::new(),
            binary: None,
            mo: None,
            mt: None,
            output: VecDeque::new(),
            mta: false,
            registered: false,
            announced: 0,
        };
        (m, g)
    }

    /// A session's time, outside the gateway's lock (the ground queues messages meanwhile).
    fn wait_for_the_satellite(&self) {
        let t = self.gateway.lock().expect("gateway").session_time;
        if !t.is_zero() {
            std::thread::sleep(t);
        }
    }

    fn say(&mut self, text: &str) {
        self.output.extend(format!("\r\n{text}\r\n").bytes());
    }

    fn execute(&mut self, cmd: &str) {
        if self.echo {
            self.output.extend(format!("{cmd}\r").bytes());
        }
        let rings = std::mem::take(&mut self.gateway.lock().expect("gateway").rings);
        for _ in 0..rings {
            self.say("SBDRING");
        }
        match cmd {
            "AT" | "AT&K0" => self.say("OK"),
            "ATE0" => {
                self.echo = false;
                self.say("OK");
            }
            "AT+CGSN" => {
                let imei = self.gateway.lock().expect("gateway").imei.clone();
                self.say(&imei);
                self.say("OK");
            }
            "AT+CSQ" => {
                let bars = if self.gateway.lock().expect("gateway").outage_sessions > 0 { 0 } else { 5 };
                self.say(&format!("+CSQ:{bars}"));
                self.say("OK");
            }
            "AT+SBDD0" => {
                self.mo = None;
                self.say("0");
                self.say("OK");
            }
            "AT+SBDMTA=0" | "AT+SBDMTA=1" => {
                self.mta = cmd.ends_with('1');
                self.say("OK");
            }
            "AT+SBDMTA?" => {
                self.say(&format!("+SBDMTA:{}", u8::from(self.mta)));
                self.say("OK");
            }
            "AT+SBDREG" => {
                self.wait_for_the_satellite();
                let mut g = self.gateway.lock().expect("gateway");
                let error = if g.clouded() {
                    32
                } else {
                    self.registered = true;
                    0
                };
                drop(g);
                self.say(&format!("+SBDREG:{},{error}", if self.registered { 2 } else { 0 }));
                self.say("OK");
            }
            "AT+SBDREG?" => {
                self.say(&format!("+SBDREG:{}", if self.registered { 2 } else { 0 }));
                self.say("OK");
            }
            "AT+SBDIX" | "AT+SBDIXA" => {
                self.wait_for_the_satellite();
                let mut g = self.gateway.lock().expect("gateway");
                if g.clouded() {
                    let (momsn, mtmsn) = (g.momsn, g.mtmsn);
                    drop(g);
                    self.say(&format!("+SBDIX: 32, {momsn}, 2, {mtmsn}, 0, 0"));
                    self.say("OK");
                    return;
                }
                if let Some(m) = self.mo.clone() {
                    g.momsn = g.momsn.wrapping_add(1);
                    let n = g.momsn;
                    g.delivered.push((n, m.clone()));
                    // Outside the lock: the receiver may queue an answer meanwhile.
                    let mut deliver = g.on_delivery.take();
                    drop(g);
                    if let Some(f) = deliver.as_mut() {
                        f(n, &m);
                    }
                    g = self.gateway.lock().expect("gateway");
                    g.on_delivery = deliver;
                }
                let mt = g.waiting.pop_front();
                let mt_status = if mt.is_some() { 1 } else { 0 };
                if mt.is_some() {
                    g.mtmsn = g.mtmsn.wrapping_add(1);
                }
                let len = mt.as_ref().map_or(0, Vec::len);
                let line = format!("+SBDIX: 0, {}, {mt_status}, {}, {len}, {}", g.momsn, g.mtmsn, g.waiting.len());
                // A session registers the modem too.
                self.registered = true;
                self.announced = self.announced.min(g.waiting.len());
                drop(g);
                if mt.is_some() {
                    self.mt = mt;
                }
                self.say(&line);
                self.say("OK");
            }
            "AT+SBDRB" => {
                let m = self.mt.clone().unwrap_or_default();
                self.output.extend((m.len() as u16).to_be_bytes());
                self.output.extend(&m);
                self.output.extend(checksum(&m).to_be_bytes());
                self.say("OK");
            }
            c if c.starts_with("AT+SBDWB=") => match c["AT+SBDWB=".len()..].parse::<usize>() {
                Ok(n) if (1..=DOWNLINK_MAX).contains(&n) => {
                    self.binary = Some(n + 2);
                    self.say("READY");
                }
                _ => {
                    self.say("3");
                    self.say("OK");
                }
            },
            _ => self.say("ERROR"),
        }
    }
}

impl Write for SimModem {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.input.extend_from_slice(buf);
        loop {
            if let Some(n) = self.binary {
                if self.input.len() < n {
                    break;
                }
                let framed: Vec<u8> = self.input.drain(..n).collect();
                self.binary = None;
                let (data, sum) = framed.split_at(n - 2);
                if u16::from_be_bytes([sum[0], sum[1]]) == checksum(data) {
                    self.mo = Some(data.to_vec());
                    self.say("0");
                } else {
                    self.say("2");
                }
                self.say("OK");
                continue;
            }
            let Some(end) = self.input.iter().position(|b| *b == b'\r') else { break };
            let line: Vec<u8> = self.input.drain(..=end).collect();
            let cmd = String::from_utf8_lossy(&line).trim().to_string();
            if !cmd.is_empty() {
                self.execute(&cmd);
            }
        }
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Read for SimModem {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        // Between answers, a message new at the gateway is announced where ring alerts are on
        // and registered, as the gateway rings a registered modem.
        if self.output.is_empty() && self.mta && self.registered {
            let waiting = self.gateway.lock().expect("gateway").waiting.len();
            if waiting > self.announced {
                self.announced = waiting;
                self.say("SBDRING");
            }
        }
        if self.output.is_empty() {
            // As a serial port whose read timed out.
            return Err(ErrorKind::TimedOut.into());
        }
        let n = buf.len().min(self.output.len());
        for (b, o) in buf.iter_mut().zip(self.output.drain(..n)) {
            *b = o;
        }
        Ok(n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn checksum_is_the_low_16_bits_of_the_sum() {
        assert_eq!(checksum(b"hello"), 0x0214);
        assert_eq!(checksum(&[0xff; 300]), (300u32 * 255 % 65536) as u16);
        assert_eq!(checksum(&[]), 0);
    }

    #[test]
    fn sbdix_reports_parse_and_bad_ones_are_errors() {
        let s = Session::parse("+SBDIX: 0, 12, 1, 3, 270, 2").unwrap();
        assert_eq!(s, Session { mo_status: 0, momsn: 12, mt_status: 1, mtmsn: 3, mt_length: 270, mt_queued: 2 });
        assert!(s.sent());
        assert!(!Session::parse("+SBDIX: 32, 12, 2, 3, 0, 0").unwrap().sent());
        for bad in
            ["+SBDIX: 0, 1, 0", "+SBDIX: a, 1, 0, 0, 0, 0", "+SBDI: 0, 1, 0, 0, 0, 0", "+SBDIX: 300, 1, 0, 0, 0, 0"]
        {
            assert!(Session::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn a_message_goes_out_and_one_comes_back_through_the_at_commands() {
        let (sim, gw) = SimModem::new();
        let mut m = Modem::new(sim).unwrap();
        assert_eq!(m.signal().unwrap(), 5);
        assert_eq!(m.imei().unwrap(), "300234060000001");
        gw.lock().unwrap().waiting.push_back(vec![7; 270]);
        // A ring alert, unasked, before the answer to AT+SBDWB is not taken for it.
        gw.lock().unwrap().rings = 1;
        m.write_mo(&[1, 2, 3]).unwrap();
        let s = m.session(false).unwrap();
        assert!(s.sent() && s.mt_status == 1 && s.mt_length == 270 && s.mt_queued == 0, "{s:?}");
        assert_eq!(m.read_mt().unwrap(), vec![7; 270]);
        assert_eq!(gw.lock().unwrap().delivered, vec![(1, vec![1, 2, 3])]);
        // Cleared, a mailbox check sends nothing again.
        m.clear_mo().unwrap();
        assert_eq!(m.session(false).unwrap().mt_status, 0);
        assert_eq!(gw.lock().unwrap().delivered.len(), 1);
        // Too large for SBD, refused before the modem sees it; the modem refuses a size itself.
        assert!(m.write_mo(&[0; 341]).unwrap_err().to_string().contains("1..340"));
        assert!(m.write_mo(&[]).is_err());
        m.send_line("AT+SBDWB=400").unwrap();
        assert_eq!(m.read_line(COMMAND_TIMEOUT).unwrap(), "3");
        m.finish(COMMAND_TIMEOUT).unwrap();
        assert!(m.command("AT+NOPE", COMMAND_TIMEOUT).unwrap_err().to_string().contains("ERROR"));
    }

    #[test]
    fn sbdreg_reports_parse_and_say_what_failed() {
        let r = Registration::parse("+SBDREG:2,0").unwrap();
        assert_eq!(r, Registration { status: 2, error: 0 });
        let r = Registration::parse("+SBDREG: 0, 36").unwrap();
        assert!(r.to_string().contains("detached") && r.to_string().contains("three minutes"), "{r}");
        for bad in ["+SBDREG:2", "+SBDREG:a,0", "+SBDIX:2,0", "+SBDREG:2,0,1"] {
            assert!(Registration::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn ring_alerts_are_registered_announced_and_taken_even_before_a_binary_answer() {
        let (sim, gw) = SimModem::new();
        let mut m = Modem::new(sim).unwrap();
        // Not registered, no ring: a message waits unannounced.
        assert_eq!(m.registration().unwrap(), 0);
        gw.lock().unwrap().waiting.push_back(vec![1; 10]);
        assert!(!m.take_ring(Duration::from_millis(5)).unwrap());
        // No satellite: the registration fails and says why.
        gw.lock().unwrap().outage_sessions = 1;
        let e = m.enable_ring_alerts().unwrap_err().to_string();
        assert!(e.contains("no satellite"), "{e}");
        assert_eq!(m.enable_ring_alerts().unwrap(), Registration { status: 2, error: 0 });
        assert_eq!(m.registration().unwrap(), 2);
        // What waits is announced once, between commands.
        assert!(m.take_ring(Duration::from_millis(5)).unwrap());
        assert!(!m.take_ring(Duration::from_millis(5)).unwrap());
        let s = m.session(true).unwrap();
        assert_eq!((s.mt_status, s.mt_queued), (1, 0), "{s:?}");
        // A ring just before AT+SBDRB's binary answer is not read as the message's length.
        gw.lock().unwrap().rings = 1;
        assert_eq!(m.read_mt().unwrap(), vec![1; 10]);
        assert!(m.take_ring(Duration::ZERO).unwrap());
        // A message queued later rings again.
        gw.lock().unwrap().waiting.push_back(vec![2; 3]);
        assert!(m.take_ring(Duration::from_millis(5)).unwrap());
    }

    /// The transport fetches a message the ground queued as soon as the modem rings, with no
    /// mailbox check due for an hour; without ring alerts it waits for that check.
    #[test]
    fn a_ring_alert_brings_the_grounds_message_up_before_the_mailbox_check() {
        use proto::Direction;
        use proto::wire::{Message, Sealer};
        let key = MissionKey::from_bytes([3; 32]);
        let drone = DroneId(2);
        let order = Sealer::new(&key, drone, Direction::Uplink, 1)
            .seal(&Message::Command(proto::MissionCommand::Pause))
            .unwrap()
            .bytes;
        let hourly = |ring_alerts| SbdConfig { mailbox_check_s: 3600.0, ring_alerts, ..SbdConfig::default() };
        let run = |ring_alerts: bool, outage: u32, wait: Duration| {
            let (sim, gw) = SimModem::new();
            gw.lock().unwrap().outage_sessions = outage;
            let mut sbd = SbdTransport::with_port(sim, &key, hourly(ring_alerts)).unwrap();
            let mut sender =
                Sender::new(Sealer::new(&key, drone, Direction::Downlink, 1), proto::link::LinkConfig::sbd());
            let mut store = proto::link::MemoryStore;
            let t0 = Instant::now();
            let mut queued = false;
            let mut orders = Vec::new();
            while t0.elapsed() < wait && orders.is_empty() {
                let now = t0.elapsed().as_secs_f64();
                sbd.pump(drone, &mut sender, &mut store, now).unwrap();
                // Queued once the registration had its chance (or failed).
                if !queued && (sbd.stats.ring_alerts_registered || !ring_alerts || outage > 0) {
                    gw.lock().unwrap().waiting.push_back(order.clone());
                    queued = true;
                }
                orders = sbd.take_orders();
                std::thread::sleep(Duration::from_millis(5));
            }
            (orders, t0.elapsed(), sbd.stats)
        };
        let (orders, took, stats) = run(true, 0, Duration::from_secs(10));
        assert!(
            matches!(orders[..], [Order::Command(proto::MissionCommand::Pause)]),
            "{orders:?} after {took:?}: {stats:?}"
        );
        assert!(stats.ring_alerts_registered && stats.rings >= 1 && stats.sessions == 1, "{stats:?}");
        let (orders, _, stats) = run(false, 0, Duration::from_millis(1500));
        assert!(orders.is_empty() && stats.sessions == 0 && stats.rings == 0, "{orders:?} {stats:?}");
        // The registration failed (no satellite): no ring, and a warning; the next session
        // would register.
        let (orders, _, stats) = run(true, 1, Duration::from_millis(1500));
        assert!(orders.is_empty() && !stats.ring_alerts_registered && stats.rings == 0, "{orders:?} {stats:?}");
    }

    #[test]
    fn a_modem_that_does_not_answer_is_a_clear_error() {
        struct Mute;
        impl Read for Mute {
            fn read(&mut self, _: &mut [u8]) -> std::io::Result<usize> {
                Err(ErrorKind::TimedOut.into())
            }
        }
        impl Write for Mute {
            fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
                Ok(b.len())
            }
            fn flush(&mut self) -> std::io::Result<()> {
                Ok(())
            }
        }
        let t = Duration::from_millis(50);
        let e = Modem::with_timeouts(Mute, t, t).err().unwrap();
        assert!(format!("{e:#}").contains("does not answer"), "{e:#}");
    }
}
