//! The ground station's speed: durable ingest of alerts (one transaction per packet against
//! batched commits, SQLite WAL with synchronous=FULL), live-event fan-out latency to 100
//! browsers (SSE over HTTP on 127.0.0.1), and registration enhancement of a finding (30 frames,
//! 96x96 crops, what the drone sends by default, 64x64 and 32x32).
//!
//! `scripts/bench.sh ground`

use ground::link::LinkState;
use ground::server::{ServerConfig, start};
use ground::store::Store;
use proto::link::LinkConfig;
use proto::wire::{MissionKey, Sealer};
use proto::{Direction, DroneId};
use std::io::BufRead;
use std::time::{Duration, Instant};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn ingest(batch: usize, n: usize, run: u32) -> f64 {
    let dir = tempfile::tempdir().expect("tempdir");
    let key = MissionKey::from_bytes([2; 32]);
    let store = Store::open(&dir.path().join("g.db")).expect("store");
    let grid = proto::GridSpec::new(0.0, 0.0, 30.0, 4, 4).expect("grid");
    store
        .create_mission("bench", 1, proto::Wgs84::new(48.3, 14.3, 300.0), grid, proto::SearchMode::Adaptive)
        .expect("mission");
    let mut link = LinkState::new(key.clone(), store, LinkConfig::lte()).expect("link");
    let mut s = Sealer::new(&key, DroneId(1), Direction::Downlink, 1 + run * n as u32);
    let pkts: Vec<Vec<u8>> = (0..n).map(|i| s.seal(&agent::linksim::alert(i + 1)).expect("seal").bytes).collect();
    let t = Instant::now();
    for chunk in pkts.chunks(batch) {
        let refs: Vec<&[u8]> = chunk.iter().map(Vec::as_slice).collect();
        let o = link.receive_batch(&refs, "udp", 0.0, &|_| false).expect("commit");
        assert_eq!(o.committed.len(), refs.len(), "every alert is taken");
    }
    n as f64 / t.elapsed().as_secs_f64()
}

fn fan_out(clients: usize, events: usize) -> (f64, f64) {
    let rt = tokio::runtime::Runtime::new().expect("runtime");
    let dir = tempfile::tempdir().expect("tempdir");
    let db = dir.path().join("g.db");
    let store = Store::open(&db).expect("store");
    store.add_user("op", ground::store::Role::Operator, "operator password").expect("user");
    let grid = proto::GridSpec::new(0.0, 0.0, 30.0, 4, 4).expect("grid");
    let m = store.create_mission("bench", 1, proto::Wgs84::new(48.3, 14.3, 300.0), grid, proto::SearchMode::Adaptive);
    let id = m.expect("mission").id;
    drop(store);
    let server = rt
        .block_on(start(ServerConfig::new(db, "127.0.0.1:0".parse().expect("addr"), MissionKey::from_bytes([3; 32]))))
        .expect("server");
    let base = format!("http://{}", server.http);
    let login = ureq::post(&format!("{base}/api/login"))
        .header("Content-Type", "application/json")
        .send(r#"{"name": "op", "password": "operator password"}"#)
        .expect("login");
    let cookie = login.headers()["set-cookie"].to_str().expect("cookie").split(';').next().expect("cookie").to_string();
    let (tx, rx) = std::sync::mpsc::channel::<(usize, Instant)>();
    for _ in 0..clients {
        let r = ureq::get(&format!("{base}/api/events")).header("Cookie", &cookie).call().expect("events");
        let tx = tx.clone();
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(r.into_body().into_reader()).lines() {
                let Ok(line) = line else { return };
                if let Some(d) = line.strip_prefix("data: ")
                    && let Ok(v) = serde_json::from_str::<serde_json::Value>(d)
                    && let Some(k) = v["data"]["values"][0].as_f64()
                    && tx.send((k as usize, Instant::now())).is_err()
                {
                    return;
                }
            }
        });
    }
    std::thread::sleep(Duration::from_millis(300));
    let mut lat = Vec::new();
    for k in 1..=events {
        let sent = Instant::now();
        let body = serde_json::json!({ "values": vec![k as f64; 16] }).to_string();
        ureq::put(&format!("{base}/api/missions/{id}/priors"))
            .header("Cookie", &cookie)
            .header("Content-Type", "application/json")
            .send(&body)
            .expect("priors");
        let mut got = 0;
        while got < clients {
            let (kk, at) = rx.recv_timeout(Duration::from_secs(5)).expect("an event to every client");
            if kk == k {
                lat.push((at - sent).as_secs_f64() * 1e3);
                got += 1;
            }
        }
    }
    rt.block_on(server.stop());
    lat.sort_by(f64::total_cmp);
    (lat[lat.len() / 2], lat[(lat.len() * 99 / 100).min(lat.len() - 1)])
}

fn main() {
    const N: usize = 5_000;
    let single = median((0..3).map(|r| ingest(1, 1_000, r)).collect());
    let batched = median((0..3).map(|r| ingest(256, N, r)).collect());
    println!("ingest, one transaction per alert: {single:.0} alerts/s (median of 3 x 1,000)");
    println!("ingest, batches of 256:            {batched:.0} alerts/s (median of 3 x {N}); {:.1}x", batched / single);

    let (p50, p99) = fan_out(100, 20);
    println!("event fan-out to 100 SSE clients (a priors change, 20 events): p50 {p50:.1} ms, p99 {p99:.1} ms");

    for roi in [96u8, 64, 32] {
        let f = agent::sim::finding::finding(11, roi, 0.0, 0.0).expect("finding");
        let runs: Vec<(f64, f64, f64)> = (0..5)
            .map(|_| {
                let e = ground::enhance::enhance(&f.bundle).expect("enhance");
                (e.seconds, e.focus_before, e.focus_after)
            })
            .collect();
        let t = median(runs.iter().map(|r| r.0).collect());
        println!(
            "registration enhancement, 30 frames of {roi}x{roi}: {:.2} s median of 5 (focus {:.3} -> {:.3})",
            t, runs[0].1, runs[0].2
        );
    }
    // Under canopy the occluders are found first (a plane sweep) and left out of the searches.
    for roi in [96u8, 64] {
        let f = agent::sim::finding::finding(11, roi, 600.0, 1.0).expect("finding");
        let whole = median((0..5).map(|_| ground::enhance::enhance(&f.bundle).expect("enhance").seconds).collect());
        let pr = ground::enhance::Problem::from_bundle(&f.bundle).expect("problem");
        let find = median(
            (0..5)
                .map(|_| {
                    let t0 = std::time::Instant::now();
                    std::hint::black_box(ground::enhance::occluders::find(&pr));
                    t0.elapsed().as_secs_f64()
                })
                .collect(),
        );
        println!(
            "registration enhancement under 600 trees/ha, 30 frames of {roi}x{roi}: {whole:.2} s median of 5, of which finding the occluders {find:.2} s ({:.0} %)",
            100.0 * find / whole
        );
    }
}
