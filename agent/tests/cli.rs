//! The command line refuses bad input with a reason and exit status 2, and touches no file it
//! was not asked to write.

use std::process::Command;

fn run(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_aos-agent")).args(args).output().expect("run aos-agent")
}

/// The exit status and what the command said on stderr.
fn agent(args: &[&str]) -> (i32, String) {
    let out = run(args);
    (out.status.code().unwrap_or(-1), String::from_utf8_lossy(&out.stderr).into_owned())
}

/// As [`agent`], with what it printed on both streams.
fn agent_out(args: &[&str]) -> (i32, String) {
    let out = run(args);
    let text = String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    (out.status.code().unwrap_or(-1), text)
}

#[test]
fn link_sim_keeps_an_existing_outbox() {
    let dir = tempfile::tempdir().unwrap();
    let outbox = dir.path().join("drone.outbox");
    std::fs::write(&outbox, "what a real drone left unacknowledged\n").unwrap();
    let (rc, err) = agent(&["link-sim", "--alerts", "5", "--bundles", "0", "--outbox", outbox.to_str().unwrap()]);
    assert_eq!(rc, 2, "{err}");
    assert!(err.contains("exists"), "{err}");
    assert_eq!(std::fs::read_to_string(&outbox).unwrap(), "what a real drone left unacknowledged\n");
    let (rc, err) = agent(&["link-sim", "--alerts", "5", "--delay", "NaN"]);
    assert!(rc == 2 && err.contains("--delay"), "{rc} {err}");
}

#[test]
fn a_modem_that_is_not_there_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("drone.outbox");
    let key = proto::wire::MissionKey::from_bytes([3; 32]);
    let (hex, outbox) = (key.to_hex(), path.to_str().unwrap());
    let deliver = ["deliver", "--outbox", outbox, "--key", &hex, "--sbd-port", "/dev/aos-no-such-modem"];
    let (rc, out) = agent_out(&deliver);
    assert_eq!(rc, 2, "no outbox yet: {out}");
    {
        // Empty: nothing to send, and no modem needed for it.
        let _ = agent::outbox::FileOutbox::open(&path).unwrap();
    }
    let (rc, out) = agent_out(&deliver);
    assert!(rc == 0 && out.contains("nothing unacknowledged"), "{rc} {out}");
    {
        let (mut outbox, _, next) = agent::outbox::FileOutbox::open(&path).unwrap();
        let sealer = proto::wire::Sealer::new(&key, proto::DroneId(1), proto::Direction::Downlink, next);
        let mut sender = proto::link::Sender::new(sealer, proto::link::LinkConfig::sbd());
        sender.push(&agent::linksim::alert(1), &mut outbox).unwrap();
    }
    for args in [&["modem", "--port", "/dev/aos-no-such-modem"][..], &deliver[..]] {
        let (rc, err) = agent(args);
        assert!(rc == 2 && err.contains("/dev/aos-no-such-modem"), "{args:?}: {rc} {err}");
    }
    let (rc, err) = agent(&["deliver", "--outbox", outbox, "--key", &hex]);
    assert!(rc == 2 && err.contains("--ground-udp"), "one carrier is required: {rc} {err}");
}

#[test]
fn replay_names_a_pose_that_is_no_camera_pose() {
    let dir = tempfile::tempdir().unwrap();
    let poses = dir.path().join("poses.json");
    let zero = [[0.0f64; 4]; 3];
    std::fs::write(&poses, serde_json::json!({"images": [{"imagefile": "0.png", "M3x4": zero}]}).to_string()).unwrap();
    let out = dir.path().join("out");
    let (rc, err) = agent(&[
        "replay",
        "--images",
        dir.path().to_str().unwrap(),
        "--poses",
        poses.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(rc, 2, "{err}");
    assert!(err.contains("entry 0 (0.png)") && err.contains("orthonormal"), "{err}");
    assert!(!out.exists(), "nothing is written for refused input");
}

#[test]
fn detector_settings_outside_their_range_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().to_str().unwrap();
    for (args, key) in [
        (vec!["eval", "--dataset", d, "--threshold=2"], "--threshold"),
        (vec!["eval", "--dataset", d, "--nms-iou=-1"], "NMS IoU"),
        (vec!["eval", "--dataset", d, "--nms-iou=NaN"], "NMS IoU"),
        (vec!["eval", "--f6", d, "--counts-per-k=0"], "--counts-per-k"),
        (vec!["eval", "--f6", d, "--counts-per-k=nan"], "--counts-per-k"),
        // The set's peak images are in kelvin already: a scale for it would be ignored.
        (vec!["eval", "--dataset", d, "--counts-per-k=8"], "--f6"),
        (vec!["eval", "--dataset", d, "--fit-signature", "--no-signature"], "--no-signature"),
        (vec!["replay", "--images", d, "--poses", d, "--out", d, "--threshold=-0.5"], "--threshold"),
        (vec!["replay", "--images", d, "--poses", d, "--out", d, "--detect", "--counts-per-k=-8"], "--counts-per-k"),
        (vec!["replay", "--images", d, "--poses", d, "--out", d, "--counts-per-k=8"], "--detect"),
        (vec!["replay", "--images", d, "--poses", d, "--out", d, "--detect", "--signature-model", d], "--counts-per-k"),
    ] {
        let (rc, err) = agent(&args);
        assert!(rc == 2 && err.contains(key), "{args:?}: {rc} {err}");
    }
}
