//! Round trips, size limits, tampering, replay and key separation for every message kind.

use proptest::prelude::*;
use proptest::strategy::ValueTree;
use proto::grid::{CellPriors, GridSpec};
use proto::mission::{MissionCommand, Param, SearchMode};
use proto::wire::*;
use proto::{DetectionId, Direction, DroneId};

fn key(b: u8) -> MissionKey {
    MissionKey::from_bytes([b; 32])
}

fn verdict() -> impl Strategy<Value = Verdict> {
    prop_oneof![Just(Verdict::Candidate), Just(Verdict::Confirmed), Just(Verdict::Rejected)]
}

fn alert() -> impl Strategy<Value = Alert> {
    (
        any::<(u16, u8, u32, i16, u16, u16, u16, u8, u16)>(),
        verdict(),
        -(1i32 << 23)..(1i32 << 23),
        -(1i32 << 23)..(1i32 << 23),
    )
        .prop_map(
            |((detection, sample, time_ds, up_dm, confidence, box_w, box_h, frames, cell), verdict, e, n)| Alert {
                detection,
                sample,
                verdict,
                time_ds,
                east_dm: e,
                north_dm: n,
                up_dm,
                confidence,
                box_w,
                box_h,
                frames,
                cell,
            },
        )
}

fn thumb() -> impl Strategy<Value = AlertThumb> {
    (1u8..=24, 1u8..=24, any::<u16>(), any::<u8>())
        .prop_flat_map(|(w, h, d, s)| {
            proptest::collection::vec(-1e3f32..1e3, usize::from(w) * usize::from(h)).prop_map(move |v| (w, h, d, s, v))
        })
        .prop_map(|(w, h, d, s, v)| AlertThumb::quantise(DetectionId(d), s, w, h, &v).unwrap())
}

fn bundle() -> impl Strategy<Value = EvidenceBundle> {
    (1u8..=40, 1u8..=40, 0usize..=8, any::<(u16, u8, [i32; 3])>()).prop_map(|(w, h, n, (det, sample, target))| {
        let frames = (0..n)
            .map(|i| EvidenceFrame {
                time_ds: i as u32 * 10,
                position_cm: [i as i32 * 100, -5000, 3500],
                rotation: [32767, 0, 0, i as i16],
                crop_x: 200 + i as i16,
                crop_y: -3,
                lo: 0.1,
                hi: 0.9,
                pixels: (0..usize::from(w) * usize::from(h)).map(|p| (p * 31 + i) as u8).collect(),
            })
            .collect();
        EvidenceBundle {
            detection: det,
            sample,
            target_cm: target,
            image_size: 512,
            f_factor_milli: 950,
            roi_w: w,
            roi_h: h,
            frames,
        }
    })
}

fn fragment() -> impl Strategy<Value = EvidenceFragment> {
    (bundle(), any::<prop::sample::Index>()).prop_map(|(b, i)| {
        let f = b.fragments().unwrap();
        f[i.index(f.len())].clone()
    })
}

fn mode() -> impl Strategy<Value = FlightMode> {
    prop::sample::select(vec![
        FlightMode::Idle,
        FlightMode::Transit,
        FlightMode::Scanning,
        FlightMode::Resampling,
        FlightMode::Paused,
        FlightMode::ReturnHome,
        FlightMode::Landed,
        FlightMode::Manual,
        FlightMode::TakingOff,
    ])
}

fn status() -> impl Strategy<Value = Status> {
    (
        any::<(u32, i16, u16, u16, u8, u16, u32, u32, u16, u16)>(),
        mode(),
        -(1i32 << 23)..(1i32 << 23),
        proptest::collection::vec(any::<bool>(), 0..5000),
        any::<prop::sample::Index>(),
    )
        .prop_map(|((t, up, agl, hd, bat, cell, dist, frames, det, conf), mode, e, cov, i)| {
            let tel = Status {
                time_ds: t,
                east_dm: e,
                north_dm: -e / 2,
                up_dm: up,
                agl_dm: agl,
                heading: hd,
                battery_pct: bat,
                mode,
                cell,
                distance_dm: dist,
                frames,
                detections: det,
                confirmed: conf,
                coverage: CoverageChunk { first_cell: 0, total_cells: 0, bits: vec![] },
            };
            let all = Status::with_coverage(&tel, &cov);
            all[i.index(all.len())].clone()
        })
}

fn priors_chunk() -> impl Strategy<Value = PriorsChunk> {
    (1u16..=255, 1u16..=255, -1e6f64..1e6, any::<prop::sample::Index>(), any::<u32>()).prop_map(
        |(rows, cols, o, i, rev)| {
            let g = GridSpec::new(o, -o, 30.0, rows, cols).unwrap();
            let values = (0..g.cell_count()).map(|c| ((c * 37) % 11) as f32 / 10.0).collect();
            let chunks = priors::split(&CellPriors::new(g, rev, values).unwrap()).unwrap();
            chunks[i.index(chunks.len())].clone()
        },
    )
}

fn command() -> impl Strategy<Value = MissionCommand> {
    prop_oneof![
        Just(MissionCommand::Start),
        Just(MissionCommand::Pause),
        Just(MissionCommand::Resume),
        Just(MissionCommand::ReturnHome),
        prop::sample::select(vec![SearchMode::Predefined, SearchMode::Adaptive, SearchMode::Bayesian])
            .prop_map(|mode| MissionCommand::SetMode { mode }),
        (prop::sample::select(vec![Param::ConfirmThreshold, Param::PathBudgetM, Param::WindowFrames]), -1e6f32..1e6)
            .prop_map(|(param, value)| MissionCommand::SetParam { param, value }),
    ]
}

fn ack() -> impl Strategy<Value = Ack> {
    proptest::collection::vec(1u32..100_000, 0..300).prop_map(Ack::from_received)
}

fn downlink() -> impl Strategy<Value = Message> {
    prop_oneof![
        alert().prop_map(Message::Alert),
        thumb().prop_map(Message::AlertThumb),
        fragment().prop_map(Message::Evidence),
        status().prop_map(Message::Status),
        ack().prop_map(Message::Ack),
    ]
}

fn uplink() -> impl Strategy<Value = Message> {
    prop_oneof![
        priors_chunk().prop_map(Message::Priors),
        command().prop_map(Message::Command),
        ack().prop_map(Message::Ack)
    ]
}

fn any_message() -> impl Strategy<Value = (Direction, Message)> {
    prop_oneof![downlink().prop_map(|m| (Direction::Downlink, m)), uplink().prop_map(|m| (Direction::Uplink, m))]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(400))]

    #[test]
    fn every_kind_round_trips_within_its_limit((dir, msg) in any_message(), drone in any::<u16>(), seq in 1u32..u32::MAX - 1) {
        let mut s = Sealer::new(&key(1), DroneId(drone), dir, seq);
        let sealed = s.seal(&msg).unwrap();
        prop_assert_eq!(sealed.seq, seq);
        prop_assert!(sealed.bytes.len() <= msg.kind().max_packet(dir));
        if let Message::Alert(_) = msg {
            prop_assert_eq!(sealed.bytes.len(), 49, "alerts have a fixed size");
        }
        let mut o = Opener::new(&key(1), dir);
        let opened = o.open(&sealed.bytes).unwrap();
        prop_assert_eq!(opened.header.drone, DroneId(drone));
        prop_assert_eq!(opened.header.seq, seq);
        prop_assert_eq!(opened.message, msg);
    }

    #[test]
    fn tampering_with_any_byte_is_rejected((dir, msg) in any_message(), pos in any::<prop::sample::Index>(), flip in 1u8..=255) {
        let sealed = Sealer::new(&key(2), DroneId(7), dir, 5).seal(&msg).unwrap();
        let mut bad = sealed.bytes.clone();
        let i = pos.index(bad.len());
        bad[i] ^= flip;
        let mut o = Opener::new(&key(2), dir);
        let r = o.open(&bad);
        prop_assert!(r.is_err(), "byte {} tampered but accepted", i);
        prop_assert_eq!(o.counts().total(), 1);
        // The original still opens: a rejected forgery must not burn its sequence number.
        prop_assert!(o.open(&sealed.bytes).is_ok());
    }

    #[test]
    fn truncation_is_rejected((dir, msg) in any_message(), cut in any::<prop::sample::Index>()) {
        let sealed = Sealer::new(&key(3), DroneId(1), dir, 1).seal(&msg).unwrap();
        let n = cut.index(sealed.bytes.len());
        let mut o = Opener::new(&key(3), dir);
        prop_assert!(o.open(&sealed.bytes[..n]).is_err());
    }

    #[test]
    fn other_mission_key_is_rejected((dir, msg) in any_message(), a in any::<[u8; 32]>(), b in any::<[u8; 32]>()) {
        prop_assume!(a != b);
        let sealed = Sealer::new(&MissionKey::from_bytes(a), DroneId(1), dir, 1).seal(&msg).unwrap();
        let mut o = Opener::new(&MissionKey::from_bytes(b), dir);
        prop_assert_eq!(o.open(&sealed.bytes), Err(OpenError::Forged));
        prop_assert_eq!(o.counts().forged, 1);
    }
}

#[test]
fn replays_are_rejected_and_counted_out_of_order_is_fine() {
    let mut s = Sealer::new(&key(4), DroneId(3), Direction::Downlink, 1);
    let msg = Message::Ack(Ack::from_received([1, 2, 3]));
    let packets: Vec<_> = (0..50).map(|_| s.seal(&msg).unwrap()).collect();
    assert_eq!(s.next_seq(), 51);
    let mut o = Opener::new(&key(4), Direction::Downlink);
    // Delivered in reverse: all fresh.
    for p in packets.iter().rev() {
        assert!(o.open(&p.bytes).is_ok(), "seq {}", p.seq);
    }
    for p in &packets {
        assert_eq!(o.open(&p.bytes), Err(OpenError::Replay { drone: DroneId(3), seq: p.seq }));
    }
    assert_eq!(o.counts().replayed, 50);
    assert_eq!(o.counts().total(), 50);
}

#[test]
fn restored_replay_state_rejects_old_packets() {
    let mut s = Sealer::new(&key(5), DroneId(9), Direction::Downlink, 10);
    let p = s.seal(&Message::Ack(Ack::from_received([]))).unwrap();
    let mut o = Opener::new(&key(5), Direction::Downlink);
    o.mark_seen(DroneId(9), 10);
    assert!(matches!(o.open(&p.bytes), Err(OpenError::Replay { seq: 10, .. })));
}

#[test]
fn the_same_seq_from_two_drones_is_not_a_replay() {
    let msg = Message::Ack(Ack::from_received([1]));
    let a = Sealer::new(&key(6), DroneId(1), Direction::Downlink, 1).seal(&msg).unwrap();
    let b = Sealer::new(&key(6), DroneId(2), Direction::Downlink, 1).seal(&msg).unwrap();
    assert_ne!(a.bytes[HEADER_LEN..], b.bytes[HEADER_LEN..], "different nonces, different ciphertext");
    let mut o = Opener::new(&key(6), Direction::Downlink);
    assert!(o.open(&a.bytes).is_ok());
    assert!(o.open(&b.bytes).is_ok());
}

#[test]
fn direction_rules() {
    let alert = Message::Alert(Alert::new(&sample_alert()).unwrap());
    assert!(matches!(
        Sealer::new(&key(7), DroneId(1), Direction::Uplink, 1).seal(&alert),
        Err(EncodeError::WrongDirection { .. })
    ));
    assert!(matches!(
        Sealer::new(&key(7), DroneId(1), Direction::Downlink, 1).seal(&Message::Command(MissionCommand::Pause)),
        Err(EncodeError::WrongDirection { .. })
    ));
    // A downlink packet fed to the drone's (uplink) opener, e.g. reflected back at it.
    let p = Sealer::new(&key(7), DroneId(1), Direction::Downlink, 1).seal(&alert).unwrap();
    let mut drone_side = Opener::new(&key(7), Direction::Uplink);
    assert!(matches!(drone_side.open(&p.bytes), Err(OpenError::WrongDirection { .. })));
    assert_eq!(drone_side.counts().wrong_direction, 1);
}

#[test]
fn unknown_version_kind_and_oversize_are_typed() {
    let p = Sealer::new(&key(8), DroneId(1), Direction::Downlink, 1)
        .seal(&Message::Alert(Alert::new(&sample_alert()).unwrap()))
        .unwrap();
    let mut o = Opener::new(&key(8), Direction::Downlink);
    let mut v = p.bytes.clone();
    v[0] = 2;
    assert_eq!(o.open(&v), Err(OpenError::UnknownVersion(2)));
    let mut k = p.bytes.clone();
    k[1] = 0x55;
    assert_eq!(o.open(&k), Err(OpenError::UnknownKind(0x55)));
    assert_eq!(o.open(&vec![1u8; 341]), Err(OpenError::Oversize { len: 341, max: 340 }));
    // An "alert" longer than an alert can be is refused before any crypto.
    let mut long = p.bytes.clone();
    long.extend_from_slice(&[0; 10]);
    assert!(matches!(o.open(&long), Err(OpenError::Oversize { max: 50, .. })));
    assert_eq!(o.open(&p.bytes[..10]), Err(OpenError::Truncated { len: 10 }));
    let c = o.counts();
    assert_eq!((c.unknown_version, c.unknown_kind, c.oversize, c.truncated), (1, 1, 2, 1));
}

#[test]
fn sequence_numbers_never_repeat_or_wrap() {
    let mut s = Sealer::new(&key(9), DroneId(1), Direction::Downlink, u32::MAX - 2);
    let m = Message::Ack(Ack::from_received([]));
    assert_eq!(s.seal(&m).unwrap().seq, u32::MAX - 2);
    assert_eq!(s.seal(&m).unwrap().seq, u32::MAX - 1);
    assert_eq!(s.seal(&m), Err(EncodeError::SequenceExhausted));
    assert_eq!(Sealer::new(&key(9), DroneId(1), Direction::Downlink, 0).next_seq(), 1, "0 is reserved");
}

#[test]
fn oversized_messages_are_refused_not_truncated() {
    let mut bad = samples::worst_cases()
        .into_iter()
        .find_map(|(_, m)| if let Message::AlertThumb(t) = m { Some(t) } else { None })
        .unwrap();
    bad.pixels.extend_from_slice(&[0; 40]);
    let r = Sealer::new(&key(1), DroneId(1), Direction::Downlink, 1).seal(&Message::AlertThumb(bad));
    assert!(matches!(r, Err(EncodeError::TooLarge { max: 340, .. })), "{r:?}");
    assert!(AlertThumb::quantise(DetectionId(1), 0, 25, 25, &[0.0; 625]).is_err(), "25x25 does not fit");
}

#[test]
fn worst_cases_fit_their_limits() {
    for (dir, m) in samples::worst_cases() {
        let sealed = Sealer::new(&key(1), DroneId(u16::MAX), dir, u32::MAX - 1).seal(&m).unwrap();
        assert!(sealed.bytes.len() <= m.kind().max_packet(dir), "{:?}", m.kind());
    }
}

fn sample_alert() -> proto::wire::messages::AlertInfo {
    proto::wire::messages::AlertInfo {
        detection: DetectionId(12),
        sample: 1,
        verdict: Verdict::Confirmed,
        time_s: 754.3,
        position: proto::Enu::new(-123.45, 678.91, 3.2),
        confidence: 0.51,
        box_w: 18.0,
        box_h: 31.0,
        frames: 30,
        cell: Some(proto::CellId(17)),
    }
}

#[test]
fn alert_si_round_trip() {
    let a = Alert::new(&sample_alert()).unwrap();
    let back = a.info();
    let want = sample_alert();
    assert!((back.position.e - want.position.e).abs() <= 0.05);
    assert!((back.position.n - want.position.n).abs() <= 0.05);
    assert!((back.time_s - want.time_s).abs() < 0.05);
    assert!((back.confidence - want.confidence).abs() < 1e-4);
    assert_eq!((back.detection, back.sample, back.cell, back.frames), (want.detection, 1, want.cell, 30));
    let mut far = sample_alert();
    far.position.e = 1e6;
    assert!(Alert::new(&far).is_err(), "1000 km east does not fit and must not wrap");
}

#[test]
fn evidence_reassembles_in_any_order_and_reports_missing() {
    let mut runner = proptest::test_runner::TestRunner::deterministic();
    for _ in 0..20 {
        let b = bundle().new_tree(&mut runner).unwrap().current();
        let mut frags = b.fragments().unwrap();
        frags.reverse();
        let mut r = Reassembler::new(&frags[0]).unwrap();
        if frags.len() > 2 {
            assert!(!r.is_complete());
            assert!(r.missing().len() == frags.len() - 1);
            assert!(matches!(r.finish(), Err(evidence::EvidenceError::Incomplete { .. })));
        }
        for f in frags.iter().chain(frags.iter()) {
            r.add(f).unwrap();
        }
        assert!(r.missing().is_empty());
        assert_eq!(r.finish().unwrap(), b);
    }
}

#[test]
fn evidence_rejects_conflicts_and_strangers() {
    let b = EvidenceBundle {
        detection: 1,
        sample: 0,
        target_cm: [0, 0, 0],
        image_size: 512,
        f_factor_milli: 950,
        roi_w: 64,
        roi_h: 64,
        frames: (0..3)
            .map(|i| EvidenceFrame {
                time_ds: i,
                position_cm: [0; 3],
                rotation: [32767, 0, 0, 0],
                crop_x: 0,
                crop_y: 0,
                lo: 0.0,
                hi: 1.0,
                // Noise (xorshift), so the bundle does not deflate to a handful of fragments.
                pixels: (0..4096)
                    .scan(0x9e37_79b9u32 + i, |x, _| {
                        *x ^= *x << 13;
                        *x ^= *x >> 17;
                        *x ^= *x << 5;
                        Some((*x >> 24) as u8)
                    })
                    .collect(),
            })
            .collect(),
    };
    let frags = b.fragments().unwrap();
    assert!(frags.len() > 40, "{} fragments", frags.len());
    let mut r = Reassembler::new(&frags[3]).unwrap();
    let mut evil = frags[3].clone();
    evil.data[0] ^= 1;
    assert_eq!(r.add(&evil), Err(evidence::EvidenceError::Conflict(3)));
    let mut other = frags[4].clone();
    other.detection = 2;
    assert!(matches!(r.add(&other), Err(evidence::EvidenceError::OtherBundle { .. })));
    let mut short = frags[5].clone();
    short.data.pop();
    assert!(matches!(r.add(&short), Err(evidence::EvidenceError::BadFragment { .. })));
    let mut huge = frags[5].clone();
    huge.total_len = u32::MAX;
    assert!(Reassembler::new(&huge).is_err(), "a claimed 4 GiB bundle allocates nothing");
}

#[test]
fn coverage_splits_and_applies() {
    let cells: Vec<bool> = (0..5000).map(|i| i % 7 == 0 || i > 4990).collect();
    let tel = samples::worst_cases()
        .into_iter()
        .find_map(|(_, m)| if let Message::Status(s) = m { Some(s) } else { None })
        .unwrap();
    let parts = Status::with_coverage(&tel, &cells);
    assert_eq!(parts.len(), 3);
    let mut back = vec![false; 5000];
    for p in parts.iter().rev() {
        p.coverage.apply(&mut back);
    }
    assert_eq!(back, cells);
}

/// A zlib stream that inflates past the bundle limit, or a damaged one, is an error, not an
/// allocation or a panic.
#[test]
fn evidence_that_inflates_too_far_or_is_damaged_is_refused() {
    let bomb = miniz_oxide::deflate::compress_to_vec_zlib(&vec![0u8; evidence::BUNDLE_MAX_BYTES + 1], 9);
    assert!(bomb.len() < 4096, "a small stream");
    assert!(EvidenceBundle::decode(&bomb).is_err());
    let mut runner = proptest::test_runner::TestRunner::deterministic();
    let b = bundle().new_tree(&mut runner).unwrap().current();
    let good = b.encode().unwrap();
    assert_eq!(EvidenceBundle::decode(&good).unwrap(), b);
    for at in [2, good.len() / 2, good.len() - 1] {
        let mut bad = good.clone();
        bad[at] ^= 0x5a;
        assert!(EvidenceBundle::decode(&bad).is_err(), "byte {at} changed");
    }
}
