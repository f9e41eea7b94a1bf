//! Detector speed: one 512x512 integral through the shipped model on ONNX Runtime, 2 and 1
//! intra-op threads, medians; output decoding + NMS alone; and, in the same run, a simulated
//! integral's full path (normalise, infer, decode). The paper's VPU took 84 ms per image, a
//! YOLOv4-tiny-sized network about 55 ms on this machine.
//!
//! `scripts/bench.sh detect`

mod common;
use common::median_ms;

use agent::detect::{Decoder, Detector, DetectorConfig, OrtDetector, Output, decode, nms};
use agent::integrate::{FocalSurface, VirtualView, integrate};
use agent::pose::Pinhole;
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
    println!("detector on one 512x512 integral (shipped model, medians of 41 runs)");
    for threads in [2, 1] {
        let mut det = OrtDetector::load(DetectorConfig { threads, ..Default::default() })?;
        for _ in 0..5 {
            det.detect(&image, 512, 0.05)?;
        }
        let ms = median_ms(|| drop(det.detect(&image, 512, 0.05).expect("inference")), 41);
        let n = det.detect(&image, 512, 0.10)?.len();
        println!("  {threads} thread(s): {ms:.2} ms per image (detections >= 10 %: {n})");
    }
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
