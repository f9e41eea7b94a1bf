//! `aos-ground demo --link sbd`: the whole mission over the drone's Iridium SBD driver, a
//! simulated 9603 and gateway, the ground's RockBLOCK webhook and its MT API (ring alerts
//! bring the ground's acks and the operator's priors up). Needs ONNX Runtime for the demo's detector: skips loudly
//! without it, fails instead where it must run (CI, `AOS_REQUIRE_BROWSER`).

mod common;
use common::browser::or_skip;
use std::time::{Duration, Instant};

#[test]
fn the_demo_over_iridium_sbd() {
    let ready = agent::detect::onnxruntime_path().map_err(|e| format!("the demo's detector needs ONNX Runtime: {e:#}"));
    if or_skip(ready).is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let http = common::free_port();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_aos-ground"))
        .args(["demo", "--link", "sbd", "--listen", &format!("127.0.0.1:{http}"), "--speed", "40", "--duration", "80"])
        .arg("--out")
        .arg(dir.path())
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("aos-ground demo starts");
    let t0 = Instant::now();
    // The demo's lines, read on a thread so that a silent demo cannot hang the test.
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        use std::io::BufRead;
        for line in std::io::BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let mut out = Vec::new();
    let (name, password) = loop {
        let line = rx.recv_timeout(Duration::from_secs(30)).expect("the demo prints its operator within 30 s");
        out.push(line.clone());
        if let Some(rest) = line.strip_prefix("operator: ") {
            let (n, p) = rest.split_once(" password: ").expect("operator: NAME password: PASS");
            break (n.to_string(), p.to_string());
        }
    };
    // The operator's priors go up through the MT API and the drone acknowledges them.
    let cookie = common::login(http, &name, &password);
    let mission = common::get(http, &cookie, "/api/missions")[0]["id"].as_i64().unwrap();
    let r = ureq::put(&format!("http://127.0.0.1:{http}/api/missions/{mission}/priors"))
        .header("Cookie", &cookie)
        .header("Content-Type", "application/json")
        .send(&serde_json::json!({ "values": [0.1, 0.1, 0.1, 0.1, 1.0, 0.1, 0.1, 0.1, 0.1] }).to_string())
        .unwrap();
    assert_eq!(r.status(), 202);
    let acked = loop {
        let p = common::get(http, &cookie, &format!("/api/missions/{mission}/priors"));
        if p["current"]["uplink"] == "acknowledged" {
            break t0.elapsed();
        }
        assert!(t0.elapsed() < Duration::from_secs(60), "the drone never acknowledged the priors over SBD: {p}");
        std::thread::sleep(Duration::from_millis(100));
    };
    println!("priors acknowledged over SBD {:.1} s after the demo started", acked.as_secs_f64());
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if t0.elapsed() > Duration::from_secs(150) {
            let _ = child.kill();
            panic!("the demo did not end within 150 s of its 80 s --duration");
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    out.extend(rx.try_iter());
    let out = out.join("\n");
    assert!(status.success(), "{status}: {out}");
    assert!(out.contains("link: Iridium SBD"), "{out}");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("agent/demo-summary.json")).unwrap()).unwrap();
    let (sent, delivered) = (summary["alerts_sent"].as_u64().unwrap(), summary["alerts_delivered"].as_u64().unwrap());
    println!("{summary}");
    assert!(sent >= 1 && delivered == sent, "{summary}");
    // Everything the ground holds came through its RockBLOCK webhook, evidence included.
    let db = rusqlite::Connection::open(dir.path().join("ground.db")).unwrap();
    let by: Vec<(String, String, i64)> = db
        .prepare("SELECT transport, kind, count(*) FROM packets GROUP BY 1, 2")
        .unwrap()
        .query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)))
        .unwrap()
        .map(Result::unwrap)
        .collect();
    assert!(by.iter().all(|(t, _, _)| t == "rockblock"), "{by:?}");
    assert!(by.iter().any(|(_, k, _)| k == "Evidence"), "{by:?}");
    // And why the search ended, said on the console too.
    assert!(by.iter().any(|(_, k, n)| k == "Ended" && *n == 1), "{by:?}");
    assert!(out.contains("search ended: "), "{out}");
}

/// Crops wider than an SBD drone sends are refused before anything starts.
#[test]
fn the_sbd_demo_refuses_wide_evidence() {
    let dir = tempfile::tempdir().unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_aos-ground"))
        // A second at most, should the check be gone.
        .args(["demo", "--link", "sbd", "--evidence-px", "64", "--listen", "127.0.0.1:0", "--duration", "1"])
        .arg("--out")
        .arg(dir.path())
        .stdin(std::process::Stdio::null())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("--evidence-px 32"), "{err}");
}
