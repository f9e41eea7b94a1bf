//! Golden vectors: the exact bytes of one sealed message of every kind, committed as hex in
//! `tests/golden/vectors.txt`, so any change to the wire format is deliberate.
//! After an intended change: `AOS_UPDATE_GOLDEN=1 cargo test -p aos-proto --test golden`
//! (and bump `wire::VERSION` if old peers could no longer read the new bytes).

use proto::grid::{CellPriors, GridSpec};
use proto::mission::{MissionCommand, Param};
use proto::wire::messages::AlertInfo;
use proto::wire::*;
use proto::{CellId, DetectionId, Direction, DroneId, Enu, StopReason};
use std::path::PathBuf;

fn evidence_bundle() -> EvidenceBundle {
    EvidenceBundle {
        detection: 3,
        sample: 1,
        target_cm: [-8730, 41290, 240],
        image_size: 512,
        f_factor_milli: 950,
        roi_w: 4,
        roi_h: 4,
        frames: vec![EvidenceFrame {
            time_ds: 12300,
            position_cm: [-9000, 40000, 3500],
            rotation: [0, 32767, 0, 0],
            crop_x: 250,
            crop_y: 260,
            lo: 0.25,
            hi: 0.75,
            pixels: (0..16).map(|i| i * 16).collect(),
        }],
    }
}

fn vectors() -> Vec<(&'static str, Direction, Message)> {
    let alert = Alert::new(&AlertInfo {
        detection: DetectionId(3),
        sample: 1,
        verdict: Verdict::Confirmed,
        time_s: 1234.5,
        position: Enu::new(-87.3, 412.9, 2.4),
        confidence: 0.511,
        box_w: 21.0,
        box_h: 34.0,
        frames: 30,
        cell: Some(CellId(42)),
    })
    .unwrap();
    let crop: Vec<f32> = (0..64).map(|i| (i as f32 / 63.0).powi(2)).collect();
    let thumb = AlertThumb::quantise(DetectionId(3), 1, 8, 8, &crop).unwrap();
    let fragment = evidence_bundle().fragments().unwrap().remove(0);
    let status = Status::with_coverage(
        &Status {
            time_ds: 12345,
            east_dm: -873,
            north_dm: 4129,
            up_dm: 350,
            agl_dm: 350,
            heading: 16384,
            battery_pct: 64,
            mode: FlightMode::Scanning,
            cell: 42,
            distance_dm: 18_230,
            frames: 1_204,
            detections: 2,
            confirmed: 1,
            coverage: CoverageChunk { first_cell: 0, total_cells: 0, bits: vec![] },
        },
        &(0..20).map(|i| i < 7).collect::<Vec<_>>(),
    )
    .remove(0);
    let grid = GridSpec::new(-150.0, -90.0, 30.0, 6, 10).unwrap();
    let priors = CellPriors::new(grid, 2, (0..60).map(|i| (i % 5) as f32 * 0.25).collect()).unwrap();
    let chunk = priors::split(&priors).unwrap().remove(0);
    vec![
        ("alert", Direction::Downlink, Message::Alert(alert)),
        ("alert_thumb", Direction::Downlink, Message::AlertThumb(thumb)),
        ("evidence", Direction::Downlink, Message::Evidence(fragment)),
        ("status", Direction::Downlink, Message::Status(status)),
        ("ack_down", Direction::Downlink, Message::Ack(Ack::from_received([1, 2, 3, 4, 6, 7, 10]))),
        ("priors", Direction::Uplink, Message::Priors(chunk)),
        (
            "command",
            Direction::Uplink,
            Message::Command(MissionCommand::SetParam { param: Param::ConfirmThreshold, value: 0.1 }),
        ),
        ("command_rth", Direction::Uplink, Message::Command(MissionCommand::ReturnHome)),
        ("ack_up", Direction::Uplink, Message::Ack(Ack::from_received([1, 2, 5]))),
        // Added later, and last, so that the vectors before keep their sequence numbers.
        ("ended", Direction::Downlink, Message::Ended(Ended { time_ds: 12_400, reason: StopReason::LowBattery })),
    ]
}

fn path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/golden/vectors.txt")
}

fn key() -> MissionKey {
    MissionKey::from_bytes(core::array::from_fn(|i| i as u8))
}

fn seal_all() -> Vec<(String, Vec<u8>)> {
    vectors()
        .into_iter()
        .enumerate()
        .map(|(i, (name, dir, m))| {
            let mut s = Sealer::new(&key(), DroneId(0x0102), dir, 1000 + i as u32);
            (name.to_string(), s.seal(&m).unwrap().bytes)
        })
        .collect()
}

#[test]
fn golden_vectors_match() {
    let sealed = seal_all();
    let text: String = sealed.iter().map(|(n, b)| format!("{n} {}\n", hex::encode(b))).collect();
    if std::env::var_os("AOS_UPDATE_GOLDEN").is_some() {
        std::fs::write(path(), &text).unwrap();
    }
    let committed = std::fs::read_to_string(path()).expect("tests/golden/vectors.txt is committed");
    assert_eq!(committed, text, "the wire format changed; see the header of tests/golden.rs");
}

#[test]
fn golden_vectors_open_to_their_messages() {
    let committed = std::fs::read_to_string(path()).unwrap();
    let expected = vectors();
    assert_eq!(committed.lines().count(), expected.len());
    let kinds: std::collections::BTreeSet<_> = expected.iter().map(|(_, _, m)| m.kind()).collect();
    assert_eq!(kinds.len(), Kind::ALL.len(), "every kind has a vector");
    for (line, (name, dir, msg)) in committed.lines().zip(expected) {
        let (n, h) = line.split_once(' ').unwrap();
        assert_eq!(n, name);
        let bytes = hex::decode(h).unwrap();
        let opened = Opener::new(&key(), dir).open(&bytes).unwrap();
        assert_eq!(opened.header.drone, DroneId(0x0102));
        assert_eq!(opened.message, msg, "{name}");
    }
}

/// The golden bundle as drones sent it before bundles were compressed, bare postcard bytes:
/// a ground still reads it (and what its store kept).
#[test]
fn a_bundle_from_before_compression_still_decodes() {
    let bare = hex::decode("0301b38801948505e0038004b6070404018c60cf8c0180f104d83600feff030000f40388040000803e0000403f1000102030405060708090a0b0c0d0e0f0").unwrap();
    assert_eq!(EvidenceBundle::decode(&bare).unwrap(), evidence_bundle());
    let now = evidence_bundle().encode().unwrap();
    assert_ne!(now, bare, "bundles are compressed now");
    assert_eq!(EvidenceBundle::decode(&now).unwrap(), evidence_bundle());
}
