//! Helpers shared by ground's process and browser tests: `aos-ground` as a real process on
//! ports the test picks on 127.0.0.1, and a session against its API.
// Each test binary uses its own part of these.
#![allow(dead_code)]

pub mod browser;

use proto::wire::MissionKey;
use serde_json::{Value, json};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

pub fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// `aos-ground serve` on the database, up and answering `/healthz`.
pub fn serve(db: &Path, http: u16, udp: u16, key: &MissionKey, web: Option<&Path>) -> Child {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_aos-ground"));
    cmd.args(["serve", "--db", db.to_str().unwrap(), "--listen", &format!("127.0.0.1:{http}")]).args([
        "--udp",
        &format!("127.0.0.1:{udp}"),
        "--key",
        &key.to_hex(),
    ]);
    if let Some(web) = web {
        cmd.arg("--web").arg(web);
    }
    let child = cmd.stdout(Stdio::null()).stderr(Stdio::null()).spawn().expect("aos-ground starts");
    wait_healthy(http, Duration::from_secs(20));
    child
}

pub fn wait_healthy(http: u16, limit: Duration) {
    let t = Instant::now();
    while ureq::get(&format!("http://127.0.0.1:{http}/healthz")).call().is_err() {
        assert!(t.elapsed() < limit, "aos-ground did not come up within {limit:?}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A session cookie (`name=value`) for the user.
pub fn login(http: u16, name: &str, password: &str) -> String {
    let r = ureq::post(&format!("http://127.0.0.1:{http}/api/login"))
        .header("Content-Type", "application/json")
        .send(&json!({"name": name, "password": password}).to_string())
        .unwrap();
    r.headers()["set-cookie"].to_str().unwrap().split(';').next().unwrap().to_string()
}

pub fn get(http: u16, cookie: &str, path: &str) -> Value {
    let body = ureq::get(&format!("http://127.0.0.1:{http}{path}")).header("Cookie", cookie).call().unwrap();
    serde_json::from_str(&body.into_body().read_to_string().unwrap()).unwrap()
}

/// POSTs JSON; the response's status and JSON body.
pub fn post(http: u16, cookie: &str, path: &str, body: &Value) -> (u16, Value) {
    let r = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .build()
        .new_agent()
        .post(&format!("http://127.0.0.1:{http}{path}"))
        .header("Cookie", cookie)
        .header("Content-Type", "application/json")
        .send(&body.to_string())
        .unwrap();
    let status = r.status().as_u16();
    (status, serde_json::from_str(&r.into_body().read_to_string().unwrap()).unwrap_or(Value::Null))
}
