//! `aos-agent fly --check`, the pre-flight checklist, as a pilot runs it before a flight: against
//! a simulated vehicle and a ground that acknowledges, it passes and moves nothing; against a
//! vehicle on the ground without a GPS fix, with the search area out of range and no take-off
//! allowed, it names each failed item and exits with status 2.

mod common;

use agent::sim::vehicle::{SimVehicle, VehicleConfig};
use proto::geo::Wgs84;
use proto::wire::MissionKey;
use std::net::UdpSocket;
use std::sync::Arc;
use std::sync::atomic::Ordering;

const ORIGIN: Wgs84 = Wgs84 { lat_deg: 48.3328, lon_deg: 14.3302, alt_m: 300.0 };

/// `aos-agent fly --check` with a mission over a 1 x 2 grid whose south-west corner is
/// `grid_origin`; returns the exit status, stdout, stderr and the written checklist.
fn check(
    dir: &std::path::Path,
    autopilot: std::net::SocketAddr,
    ground: std::net::SocketAddr,
    key: &MissionKey,
    grid_origin: [f64; 2],
) -> (Option<i32>, String, String, serde_json::Value) {
    std::fs::write(
        dir.join("scene.toml"),
        "seed = 5\n[terrain]\nkind = \"flat\"\nsize_m = 110.0\n[persons]\nrandom = 0\n",
    )
    .unwrap();
    let mission = format!(
        "[mission]\norigin = [48.3328, 14.3302, 300.0]\nout = \"flight\"\nkey = \"{}\"\n\
         [grid]\norigin = [{}, {}]\ncell_size = 30.0\nrows = 1\ncols = 2\n\
         [autopilot]\naddress = \"udpout:{}\"\n\
         [camera]\nkind = \"sim\"\nscene = \"scene.toml\"\ntruth = \"truth.jsonl\"\n\
         [terrain]\nplane = 0.0\n\
         [link]\nkind = \"udp\"\nground = \"{ground}\"\n",
        key.to_hex(),
        grid_origin[0],
        grid_origin[1],
        autopilot
    );
    let cfg = dir.join("mission.toml");
    std::fs::write(&cfg, mission).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_aos-agent"))
        .args(["fly", "--check", "--config"])
        .arg(&cfg)
        .output()
        .unwrap();
    let list = std::fs::read_to_string(dir.join("flight/preflight.json"))
        .map_or(serde_json::Value::Null, |t| serde_json::from_str(&t).unwrap());
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
        list,
    )
}

#[test]
fn the_checklist_passes_a_ready_drone_and_moves_nothing() {
    if !common::onnxruntime_or_skip("the checklist's detector item") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let key = MissionKey::from_bytes([3; 32]);
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    let addr = sock.local_addr().unwrap();
    let g = Arc::new(common::Ground::default());
    let rx = common::ground(sock, key.clone(), g.clone());
    let v = SimVehicle::spawn(VehicleConfig::new(ORIGIN, [-5.0, -5.0, 35.0]), "127.0.0.1:0").unwrap();
    let (code, out, err, list) = check(dir.path(), v.addr, addr, &key, [-15.0, -15.0]);
    assert_eq!(code, Some(0), "{out}{err}");
    eprintln!("{out}");
    for line in [
        "ok   autopilot  ArduPilot, system 1",
        "ok   gps        3D fix",
        "ok   range      the search area reaches 0.05 km from here",
        "ok   state      in the air, in guided mode",
        "ok   terrain    heights at all 2 cells",
        "ok   detector   one 512 x 512 inference in",
        &format!("ok   link       the ground at {addr} acknowledged the drone's status"),
        "pre-flight check passed: 9 items, 0 warnings",
    ] {
        assert!(out.contains(line), "no {line:?} in\n{out}");
    }
    let items: Vec<&str> = list.as_array().unwrap().iter().map(|c| c["item"].as_str().unwrap()).collect();
    assert_eq!(items, ["autopilot", "gps", "position", "range", "battery", "state", "terrain", "detector", "link"]);
    assert!(list.as_array().unwrap().iter().all(|c| c["verdict"] == "pass"), "{list}");
    assert!(!g.committed.lock().unwrap().is_empty(), "the ground has the drone's status");
    let t = *v.truth.lock().unwrap();
    assert!(t.target.is_none(), "nothing commanded the vehicle: {t:?}");
    assert!(v.captures.lock().unwrap().is_empty(), "no image taken");
    g.stop.store(true, Ordering::Relaxed);
    rx.join().unwrap();
}

#[test]
fn the_checklist_names_what_stops_a_flight() {
    if !common::onnxruntime_or_skip("the checklist's detector item") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let key = MissionKey::from_bytes([4; 32]);
    // A ground that hears nothing: the link item only warns.
    let deaf = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut cfg = VehicleConfig::new(ORIGIN, [-5.0, -5.0, 0.0]);
    (cfg.on_ground, cfg.start_guided) = (true, false);
    let v = SimVehicle::spawn(cfg, "127.0.0.1:0").unwrap();
    v.faults.lock().unwrap().fix_type = Some(1);
    // The grid's origin mistyped by a digit: 5 km away.
    let (code, out, err, list) = check(dir.path(), v.addr, deaf.local_addr().unwrap(), &key, [5000.0, -15.0]);
    assert_eq!(code, Some(2), "{out}{err}");
    eprintln!("{out}{err}");
    for line in [
        "FAIL gps        fix type 1, no 3D fix",
        "FAIL range      the search area reaches 5.07 km from here ([flight] max_range_m = 3000 m)",
        "FAIL state      on the ground: take off first, or let the agent do it ([flight] take_off = true)",
        "WARN link       no acknowledgement from the ground",
    ] {
        assert!(out.contains(line), "no {line:?} in\n{out}");
    }
    assert!(err.contains("pre-flight check failed: gps, range, state"), "{err}");
    assert_eq!(list.as_array().unwrap().iter().filter(|c| c["verdict"] == "fail").count(), 3, "{list}");
    let t = *v.truth.lock().unwrap();
    assert!(t.target.is_none() && t.position[2] == 0.0, "nothing commanded, still on the ground: {t:?}");
}

#[test]
fn the_checklist_without_an_autopilot() {
    if !common::onnxruntime_or_skip("the checklist's detector item") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    // Nothing answers on either port.
    let (autopilot, ground) = (UdpSocket::bind("127.0.0.1:0").unwrap(), UdpSocket::bind("127.0.0.1:0").unwrap());
    let key = MissionKey::from_bytes([6; 32]);
    let (code, out, err, list) =
        check(dir.path(), autopilot.local_addr().unwrap(), ground.local_addr().unwrap(), &key, [-15.0, -15.0]);
    assert_eq!(code, Some(2), "{out}{err}");
    assert!(
        out.contains("FAIL autopilot  autopilot at udpout:127.0.0.1:") && out.contains("not ready after 10s"),
        "{out}"
    );
    // What does not need the vehicle is still checked.
    let items: Vec<&str> = list.as_array().unwrap().iter().map(|c| c["item"].as_str().unwrap()).collect();
    assert_eq!(items, ["autopilot", "terrain", "detector", "link"], "{list}");
    assert!(out.contains("WARN link       no position to report"), "{out}");
    assert!(err.contains("pre-flight check failed: autopilot"), "{err}");
}
