//! The agent's MAVLink autopilot against the simulated vehicle over UDP on 127.0.0.1: flying to
//! targets, camera captures, the failsafes, both autopilot conventions; and interop with the
//! third-party pymavlink implementation.

use agent::autopilot::{Autopilot, AutopilotConfig, Flavour, Health};
use agent::sim::vehicle::{SimVehicle, VehicleConfig};
use proto::geo::{Enu, MissionFrame, Wgs84};
use std::time::{Duration, Instant};

const ORIGIN: Wgs84 = Wgs84 { lat_deg: 48.3328, lon_deg: 14.3302, alt_m: 300.0 };

fn vehicle(flavour: Flavour, speed: f64) -> SimVehicle {
    let mut cfg = VehicleConfig::new(ORIGIN, [0.0, 0.0, 35.0]);
    cfg.flavour = flavour;
    cfg.speed = speed;
    cfg.errors.gps_bias_m = 0.0;
    cfg.errors.gps_walk_m = 0.0;
    cfg.errors.height_m = 0.0;
    SimVehicle::spawn(cfg, "127.0.0.1:0").unwrap()
}

fn connect(v: &SimVehicle) -> Autopilot {
    let mut cfg = AutopilotConfig::new(&format!("udpout:{}", v.addr));
    cfg.heartbeat_timeout = Duration::from_millis(1500);
    let ap = Autopilot::connect(cfg).unwrap();
    ap.wait_ready(Duration::from_secs(10)).unwrap();
    ap
}

fn wait_for(what: &str, limit: Duration, mut f: impl FnMut() -> bool) {
    let t = Instant::now();
    while !f() {
        assert!(t.elapsed() < limit, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn enu(ap: &Autopilot) -> Enu {
    MissionFrame::new(ORIGIN).to_enu(&ap.state().position.unwrap().wgs84)
}

fn fly_and_capture(flavour: Flavour) {
    let v = vehicle(flavour, 10.0);
    let ap = connect(&v);
    assert_eq!(ap.state().flavour, Some(flavour));
    let frame = MissionFrame::new(ORIGIN);
    let target = frame.to_wgs84(&Enu::new(20.0, -10.0, 40.0));
    ap.goto(target, 4.0).unwrap();
    let mut top_speed = 0.0f64;
    wait_for("arrival", Duration::from_secs(20), || {
        let t = *v.truth.lock().unwrap();
        top_speed = top_speed.max(t.velocity[0].hypot(t.velocity[1]));
        let p = enu(&ap);
        (p.e - 20.0).hypot(p.n + 10.0) < 0.8 && (p.u - 40.0).abs() < 0.8
    });
    // The commanded speed is the controller's limit, and the path is close to straight.
    assert!((3.5..=4.0 + 1e-9).contains(&top_speed), "top speed {top_speed} m/s");
    let flown = v.truth.lock().unwrap().distance_m;
    assert!((20f64.hypot(10.0) - 1.0..26.0).contains(&flown), "flew {flown} m");
    let seq = ap.trigger().unwrap();
    wait_for("capture", Duration::from_secs(5), || !ap.state().captures.is_empty());
    let caps = ap.take_captures();
    assert_eq!(caps.len(), 1);
    assert_eq!(caps[0].image_index, seq);
    assert!(caps[0].ok && caps[0].fix_ok);
    let pose = agent::fly::capture_pose(&frame, &caps[0]);
    let truth = v.captures.lock().unwrap()[&seq];
    let d = (pose.position() - truth.true_pose.position()).norm();
    // 1e-7 degrees (1.1 cm) and millimetres on the wire.
    assert!(d < 0.02, "with zero GPS error the known and true positions agree ({d} m apart)");
}

/// MAV_CMD_NAV_LAND: the vehicle goes down where it is, touches its ground, disarms, and says
/// it has landed (EXTENDED_SYS_STATE), in the mode of either autopilot's own landing.
#[test]
fn lands_where_it_is() {
    for flavour in [Flavour::ArduPilot, Flavour::Px4] {
        let v = vehicle(flavour, 20.0);
        let ap = connect(&v);
        wait_for("the landed state", Duration::from_secs(5), || ap.state().landed_state.is_some());
        assert!(!ap.landed(), "{flavour:?}: in the air");
        // Refused while the pilot has the vehicle, and said so.
        v.faults.lock().unwrap().pilot_mode = Some(5);
        let refused = ap.land().unwrap_err().to_string();
        assert!(refused.contains("refused to land"), "{flavour:?}: {refused}");
        v.faults.lock().unwrap().pilot_mode = None;
        let before = enu(&ap);
        ap.land().unwrap();
        wait_for("the landing", Duration::from_secs(10), || ap.landed());
        let t = *v.truth.lock().unwrap();
        assert!(t.position[2].abs() < 0.01, "{flavour:?}: on the ground: {:?}", t.position);
        let moved = (t.position[0] - before.e).hypot(t.position[1] - before.n);
        assert!(moved < 1.0, "{flavour:?}: where it was, {moved:.2} m off");
        // Disarmed after touching down, in the autopilot's landing mode.
        wait_for("disarmed", Duration::from_secs(5), || !ap.state().armed);
        assert_eq!(ap.state().custom_mode, flavour.land_mode(), "{flavour:?}");
    }
}

/// From the ground in the pilot's mode: a take-off refused is an error that says which step,
/// and one accepted climbs straight up to the height above where it stood, in each autopilot's
/// altitude convention (ArduPilot above home, PX4 above mean sea level: mixed up, ArduPilot
/// would be sent 332 m up and PX4 to 20 m above the sea, under the ground at 312 m), then holds
/// in a mode that takes position targets.
#[test]
fn takes_off_from_the_ground() {
    for flavour in [Flavour::ArduPilot, Flavour::Px4] {
        let mut cfg = VehicleConfig::new(ORIGIN, [3.0, -2.0, 12.0]);
        (cfg.flavour, cfg.speed, cfg.on_ground, cfg.start_guided) = (flavour, 20.0, true, false);
        cfg.errors.gps_bias_m = 0.0;
        cfg.errors.gps_walk_m = 0.0;
        cfg.errors.height_m = 0.0;
        let v = SimVehicle::spawn(cfg, "127.0.0.1:0").unwrap();
        let ap = Autopilot::connect(AutopilotConfig::new(&format!("udpout:{}", v.addr))).unwrap();
        ap.wait_heard(Duration::from_secs(10)).unwrap();
        wait_for("the landed state", Duration::from_secs(5), || ap.state().landed_state.is_some());
        assert!(ap.landed() && !ap.state().armed, "{flavour:?}: on the ground, disarmed");
        assert!(matches!(ap.health(), Health::NotGuided { .. }), "{flavour:?}: the pilot's mode");
        v.faults.lock().unwrap().fix_type = Some(1);
        wait_for("no fix", Duration::from_secs(5), || ap.state().fix_type < 3);
        let e = ap.take_off(20.0).unwrap_err().to_string();
        assert!(e.contains("no 3D GPS fix"), "{flavour:?}: {e}");
        {
            let mut f = v.faults.lock().unwrap();
            (f.fix_type, f.pilot_mode) = (None, Some(5));
        }
        wait_for("the fix", Duration::from_secs(5), || ap.state().fix_type >= 3);
        let e = ap.take_off(20.0).unwrap_err().to_string();
        let step = if flavour == Flavour::ArduPilot { "did not switch to GUIDED" } else { "refused to take off" };
        assert!(e.contains(step), "{flavour:?}: {e}");
        assert_eq!(v.truth.lock().unwrap().position, [3.0, -2.0, 12.0], "{flavour:?}: still on the ground");
        v.faults.lock().unwrap().pilot_mode = None;
        ap.take_off(20.0).unwrap();
        wait_for("the climb", Duration::from_secs(10), || {
            ap.state().position.is_some_and(|p| p.relative_alt_m > 19.5) && ap.health() == Health::Ok
        });
        std::thread::sleep(Duration::from_millis(500));
        let t = *v.truth.lock().unwrap();
        let h = t.position[2] - 12.0;
        assert!((h - 20.0).abs() < 0.3, "{flavour:?}: {h:.2} m above the ground");
        let drift = (t.position[0] - 3.0).hypot(t.position[1] + 2.0);
        assert!(drift < 1.0, "{flavour:?}: straight up, {drift:.2} m off");
        assert!(ap.state().armed && !ap.landed(), "{flavour:?}");
        // And it takes targets from there.
        let target = MissionFrame::new(ORIGIN).to_wgs84(&Enu::new(13.0, -2.0, 32.0));
        ap.goto(target, 4.0).unwrap();
        wait_for("the first leg", Duration::from_secs(10), || (enu(&ap).e - 13.0).abs() < 0.8);
    }
}

#[test]
fn ardupilot_flies_to_targets_and_reports_captures() {
    fly_and_capture(Flavour::ArduPilot);
}

#[test]
fn px4_flies_with_reposition_commands() {
    fly_and_capture(Flavour::Px4);
}

#[test]
fn failsafes_stop_commanding() {
    let v = vehicle(Flavour::ArduPilot, 5.0);
    let ap = connect(&v);
    assert_eq!(ap.health(), Health::Ok);

    // The pilot flips to LOITER: the agent must yield and refuse to command.
    v.faults.lock().unwrap().pilot_mode = Some(5);
    wait_for("not guided", Duration::from_secs(5), || matches!(ap.health(), Health::NotGuided { custom_mode: 5 }));
    assert!(ap.goto(ORIGIN, 3.0).is_err());
    v.faults.lock().unwrap().pilot_mode = None;
    wait_for("guided again", Duration::from_secs(5), || ap.health() == Health::Ok);

    // No 3D fix: captures are marked unusable.
    v.faults.lock().unwrap().fix_type = Some(1);
    wait_for("no fix", Duration::from_secs(5), || ap.health() == Health::NoFix);
    ap.trigger().unwrap();
    wait_for("capture", Duration::from_secs(5), || !ap.state().captures.is_empty());
    assert!(!ap.take_captures()[0].fix_ok);
    v.faults.lock().unwrap().fix_type = None;

    // Radio silence: heartbeat lost after the timeout, and no more commands.
    wait_for("fix back", Duration::from_secs(5), || ap.health() == Health::Ok);
    v.faults.lock().unwrap().silent = true;
    wait_for("heartbeat lost", Duration::from_secs(5), || matches!(ap.health(), Health::HeartbeatLost(_)));
    assert!(ap.goto(ORIGIN, 3.0).is_err());
}

#[test]
fn request_guided_switches_a_vehicle_in_another_mode() {
    for flavour in [Flavour::ArduPilot, Flavour::Px4] {
        let mut cfg = VehicleConfig::new(ORIGIN, [0.0, 0.0, 35.0]);
        cfg.flavour = flavour;
        cfg.start_guided = false;
        cfg.speed = 5.0;
        let v = SimVehicle::spawn(cfg, "127.0.0.1:0").unwrap();
        let ap = Autopilot::connect(AutopilotConfig::new(&format!("udpout:{}", v.addr))).unwrap();
        wait_for("heartbeat", Duration::from_secs(5), || matches!(ap.health(), Health::NotGuided { .. }));
        ap.request_guided().unwrap();
        wait_for("guided", Duration::from_secs(5), || ap.health() == Health::Ok);
    }
}

/// pymavlink (PyPI, installed by scripts/setup.sh) drives the simulated vehicle and decodes the
/// agent's own messages: both ends of ours interoperate with a third-party MAVLink 2 stack.
#[test]
fn pymavlink_interoperates_with_vehicle_and_agent() {
    let python = std::env::var("AOS_PYTHON").unwrap_or_else(|_| {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv/bin/python");
        root.to_string_lossy().into_owned()
    });
    let has = std::process::Command::new(&python).args(["-c", "import pymavlink"]).status();
    if !has.is_ok_and(|s| s.success()) {
        if std::env::var_os("CI").is_some() || std::env::var_os("AOS_REQUIRE_GPU").is_some() {
            panic!("pymavlink is missing from {python}: run scripts/setup.sh");
        }
        eprintln!("SKIPPED: pymavlink not installed in {python} (scripts/setup.sh installs it)");
        return;
    }
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/pymavlink_interop.py");

    // 1. pymavlink as the ground station / companion: drive our vehicle.
    let v = vehicle(Flavour::ArduPilot, 10.0);
    let out = std::process::Command::new(&python)
        .arg(&script)
        .args(["drive", &format!("udpout:{}", v.addr)])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "pymavlink drive failed: {text}\n{}", String::from_utf8_lossy(&out.stderr));
    let r: serde_json::Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    assert_eq!(r["autopilot"], 3, "MAV_AUTOPILOT_ARDUPILOTMEGA");
    assert!(r["moved_m"].as_f64().unwrap() > 5.0, "{r}");
    assert_eq!(r["captured"], 7, "CAMERA_IMAGE_CAPTURED carries the requested index");

    // 2. pymavlink as the autopilot: it listens, our agent sends heartbeat, setpoints, trigger.
    let port = std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let mut child = std::process::Command::new(&python)
        .arg(&script)
        .args(["listen", &format!("udpin:127.0.0.1:{port}")])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(800));
    let ap = Autopilot::connect(AutopilotConfig::new(&format!("udpout:127.0.0.1:{port}"))).unwrap();
    wait_for("fake autopilot heartbeat", Duration::from_secs(10), || ap.health() == Health::Ok);
    ap.goto(Wgs84::new(48.3329, 14.3303, 335.0), 3.0).unwrap();
    ap.trigger().unwrap();
    let t = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if t.elapsed() > Duration::from_secs(20) {
            child.kill().unwrap();
            panic!("pymavlink listener did not finish");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut text = String::new();
    std::io::Read::read_to_string(child.stdout.as_mut().unwrap(), &mut text).unwrap();
    assert!(status.success(), "pymavlink listen failed: {text}");
    let r: serde_json::Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    assert_eq!(r["heartbeat_type"], 18, "MAV_TYPE_ONBOARD_CONTROLLER");
    assert!((r["target_lat"].as_f64().unwrap() - 48.3329).abs() < 1e-6, "{r}");
    assert!((r["target_alt"].as_f64().unwrap() - 335.0).abs() < 1e-3, "{r}");
    assert_eq!(r["capture_command"], 2000, "MAV_CMD_IMAGE_START_CAPTURE");
    assert_eq!(r["speed"], 3.0, "MAV_CMD_DO_CHANGE_SPEED param2");
}
