//! The link: alerts sealed and opened per second (ChaCha20-Poly1305 + postcard, one core), and
//! bytes on the wire per delivered alert through the whole delivery over the emulator at 0 %
//! and 30 % loss (retransmissions included, acks excluded), against the alert's own size; and
//! the evidence bundles of simulated findings: their bytes compressed against bare, and the
//! time to compress one on a core.
//!
//! `scripts/bench.sh link`

mod common;
use common::median_ms;

use agent::linksim::{LinkModel, LinkSimConfig, run};
use proto::link::LinkConfig;
use proto::wire::{Alert, Message, MissionKey, Opener, Sealer, Verdict};
use proto::{DetectionId, Direction, DroneId, Enu};

fn main() {
    let key = MissionKey::from_bytes([1; 32]);
    let msg = Message::Alert(
        Alert::new(&proto::wire::messages::AlertInfo {
            detection: DetectionId(7),
            sample: 0,
            verdict: Verdict::Candidate,
            time_s: 612.0,
            position: Enu::new(-87.3, 412.9, 2.4),
            confidence: 0.27,
            box_w: 19.0,
            box_h: 30.0,
            frames: 30,
            cell: None,
        })
        .expect("alert"),
    );
    const N: usize = 20_000;
    let mut seq = 1;
    let seal_ms = median_ms(
        || {
            let mut s = Sealer::new(&key, DroneId(1), Direction::Downlink, seq);
            for _ in 0..N {
                std::hint::black_box(s.seal(&msg).expect("seal"));
            }
            seq += N as u32;
        },
        11,
    );
    let mut s = Sealer::new(&key, DroneId(1), Direction::Downlink, 1);
    let packets: Vec<Vec<u8>> = (0..N).map(|_| s.seal(&msg).expect("seal").bytes).collect();
    let open_ms = median_ms(
        || {
            let mut o = Opener::with_window(&key, Direction::Downlink, N as u32 + 64);
            for p in &packets {
                std::hint::black_box(o.open(p).expect("open"));
            }
        },
        11,
    );
    println!("alerts ({} bytes sealed), medians of 11 runs of {N}:", packets[0].len());
    println!("  seal  {:>10.0} /s", N as f64 / (seal_ms / 1e3));
    println!("  open  {:>10.0} /s", N as f64 / (open_ms / 1e3));
    println!("  seal + open {:>6.0} /s", N as f64 / ((seal_ms + open_ms) / 1e3));

    println!("evidence of a simulated finding (30 frames), bytes compressed / bare, fragments, encode median of 11:");
    for (density, foliage, name) in [(0.0, 0.0, "open ground"), (600.0, 1.0, "600 trees/ha")] {
        for px in [32u8, 64, 96] {
            let f = agent::sim::finding::finding(11, px, density, foliage).expect("finding");
            let b = &f.bundle;
            let bytes = b.encode().expect("encode");
            let bare = miniz_oxide::inflate::decompress_to_vec_zlib(&bytes).expect("a zlib stream").len();
            let ms = median_ms(|| _ = std::hint::black_box(b.encode().expect("encode")), 11);
            println!(
                "  {name:<13} {px} px: {:>7} / {:>7} bytes ({:.2}x), {:>3} fragments (bare {:>3}), {ms:.1} ms",
                bytes.len(),
                bare,
                bare as f64 / bytes.len() as f64,
                bytes.len().div_ceil(proto::wire::evidence::FRAGMENT_DATA_MAX),
                bare.div_ceil(proto::wire::evidence::FRAGMENT_DATA_MAX),
            );
        }
    }

    println!("bytes on the wire per delivered alert (1000 alerts, 20 evidence bundles, 4 kB/s link):");
    for (loss, outage) in [(0.0, false), (0.3, false), (0.3, true)] {
        let cfg = LinkSimConfig {
            seed: 1,
            alerts: 1000,
            bundles: 20,
            model: LinkModel {
                loss,
                dup: if loss > 0.0 { 0.1 } else { 0.0 },
                reorder: loss > 0.0,
                rate_bytes_per_s: 4000.0,
                mtu: 1200,
                outages: if outage { vec![(100.0, 700.0)] } else { vec![] },
                ..LinkModel::default()
            },
            link: LinkConfig { rate_bytes_per_s: 4000.0, burst_bytes: 4000.0, ..LinkConfig::lte() },
            alert_interval_s: 1.0,
            restart_at_s: None,
            outbox: None,
            max_time_s: 86_400.0,
        };
        let r = run(&cfg).expect("link-sim");
        println!(
            "  loss {:>3.0} %{}: {:.1} bytes ({:.2}x the {}-byte alert), {}",
            loss * 100.0,
            if outage { " + 600 s outage" } else { "" },
            r.bytes_per_alert,
            r.bytes_per_alert / r.alert_size as f64,
            r.alert_size,
            r.line()
        );
    }
}
