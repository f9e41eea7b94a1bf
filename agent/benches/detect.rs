//! Detector speed: one 512x512 integral through the shipped model on ONNX Runtime, 2 and 1
//! intra-op threads, medians; output decoding + NMS alone; and, in the same run, a simulated
//! integral's full path (normalise, infer, decode), with the window's peak channel made from
//! its peak image where the model takes one; and the thermal signature check on its detections,
//! with and without its shape term. `AOS_BENCH_BASELINE_MODEL=FILE` times another
//! model in turns with the shipped one (e.g. the earlier one-channel model). The paper's VPU
//! took 84 ms per image, a YOLOv4-tiny-sized network about 55 ms on this machine.
//!
//! `scripts/bench.sh detect`

mod common;
use common::median_ms;

use agent::detect::{Decoder, Detector, DetectorConfig, OrtDetector, Output, decode, nms};
use agent::integrate::{FocalSurface, Integral, VirtualView, integrate, peak_into};
use agent::pose::Pinhole;
use agent::signature::Signature;
use agent::sim::output::render_flight;
use agent::sim::{EXAMPLE_SCENE, SceneConfig, World};
use std::sync::Arc;

fn main() -> anyhow::Result<()> {
    let cfg = SceneConfig::from_toml(EXAMPLE_SCENE).map_err(anyhow::Error::msg)?;
    let world = World::generate(&cfg)?;
    let flight = render_flight(&cfg, &world, &|| {});
    let pin = Pinhole::FLIR_VUE_PRO;
    let frames: Vec<_> =
        flight.images.iter().map(|d| agent::preprocess::Frame { size: 512, data: d.clone() }).collect();
    let surface = FocalSurface::Dem(Arc::new(world.dem.clone()));
    let view = VirtualView::new(flight.frames[14].known_pose, pin, &surface);
    let pairs: Vec<_> = frames.iter().zip(flight.frames.iter().map(|f| &f.known_pose)).collect();
    let image = integrate(&view, &pairs, &pin).normalised();
    let mut peak = Integral::default();
    peak_into(&view, &pairs, &pin, &mut peak);
    let counts_per_k = cfg.camera.counts_per_k as f32;
    let sig = Signature::new(&peak, counts_per_k).expect("a valid peak image");
    let channel = sig.channel();
    let chan_ms = median_ms(|| drop(Signature::new(&peak, counts_per_k).expect("peak").channel()), 41);
    println!("detector on one 512x512 integral (medians of 48 runs, models in turns)");
    println!("  peak channel from the peak image (scene median, scale, clip): {chan_ms:.2} ms");
    let mut models = vec![("shipped", agent::detect::default_model())];
    if let Some(b) = std::env::var_os("AOS_BENCH_BASELINE_MODEL") {
        models.push(("baseline", b.into()));
    }
    for threads in [2, 1] {
        let mut dets = Vec::new();
        for (name, model) in &models {
            let det = OrtDetector::load(DetectorConfig { threads, model: model.clone(), ..Default::default() })?;
            dets.push((*name, det));
        }
        // In blocks, in turns: a session's worker threads spin for a while after each run,
        // which would slow the other's next run if they alternated run by run.
        let mut times = vec![Vec::new(); dets.len()];
        for _block in 0..8 {
            for ((_, det), t) in dets.iter_mut().zip(&mut times) {
                let input = det.takes_peak().then_some(&channel[..]);
                for run in 0..8 {
                    let started = std::time::Instant::now();
                    det.detect_with_peak(&image, input, 512, 0.05)?;
                    // The first two of a block are its warm-up.
                    if run >= 2 {
                        t.push(started.elapsed().as_secs_f64() * 1e3);
                    }
                }
            }
        }
        for ((name, det), t) in dets.iter_mut().zip(&mut times) {
            t.sort_by(f64::total_cmp);
            let input = det.takes_peak().then_some(&channel[..]);
            let n = det.detect_with_peak(&image, input, 512, 0.10)?.len();
            let chans = if det.takes_peak() { "integral + peak" } else { "integral" };
            println!(
                "  {name} ({chans}), {threads} thread(s): {:.2} ms per image (detections >= 10 %: {n})",
                t[t.len() / 2]
            );
        }
    }
    // The thermal signature check on what the detector hands it (every detection from its 1 %
    // floor), with and without its shape term, in turns.
    let mut det = OrtDetector::load(DetectorConfig { threads: 2, ..Default::default() })?;
    let floor = agent::signature::DETECTOR_FLOOR;
    let found = det.detect_with_peak(&image, det.takes_peak().then_some(&channel[..]), 512, floor)?;
    let levelled = sig.clone().with_level(Some(10.0));
    let full = agent::signature::SignatureModel::shipped_absolute();
    let linear = agent::signature::SignatureModel { shape: None, ..full.clone() };
    let (mut with, mut without) = (Vec::new(), Vec::new());
    for _ in 0..21 {
        for (m, t) in [(&full, &mut with), (&linear, &mut without)] {
            let started = std::time::Instant::now();
            drop(m.check(found.clone(), &levelled, 0.05));
            t.push(started.elapsed().as_secs_f64() * 1e3);
        }
    }
    with.sort_by(f64::total_cmp);
    without.sort_by(f64::total_cmp);
    println!(
        "  signature check of {} detections from {floor}: {:.3} ms with its shape term, {:.3} ms its linear part alone",
        found.len(),
        with[with.len() / 2],
        without[without.len() / 2]
    );
    // Decoding alone, on a synthetic output with many candidate peaks.
    let mut t = vec![0.0f32; 5 * 128 * 128];
    for (i, v) in t[..128 * 128].iter_mut().enumerate() {
        *v = ((i * 2_654_435_761) % 1000) as f32 / 1000.0;
    }
    let shape = vec![1, 5, 128, 128];
    let dec_ms = median_ms(
        || {
            let d = decode(Decoder::Centernet, &[Output { shape: shape.clone(), data: &t }], (512, 512), 0, 0.05)
                .expect("decode");
            drop(nms(d, 0.45));
        },
        41,
    );
    println!("  decode + NMS, worst case (a noise heatmap: every cell above 5 %): {dec_ms:.3} ms");
    Ok(())
}
