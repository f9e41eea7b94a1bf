//! Simulator speed: frames per second at 512x512 for the example scene (mixed forest, 600
//! trees/ha), rendering + sensor + ground truth, without file output.
//! `cargo bench -p aos-agent --bench sim`

mod common;
use common::median_ms;

use agent::pose::Pinhole;
use agent::sim::output::render_flight;
use agent::sim::render::render;
use agent::sim::{EXAMPLE_SCENE, SceneConfig, World};
use rand::SeedableRng;
use rand::rngs::StdRng;
use std::time::Instant;

fn main() {
    let mut cfg = SceneConfig::from_toml(EXAMPLE_SCENE).expect("example scene");
    cfg.flight.length_m = 59.0;
    cfg.flight.start = [0.0, -29.5];
    cfg.terrain = agent::sim::scene::TerrainConfig::Fractal {
        size_m: 120.0,
        resolution_m: 0.5,
        relief_m: 6.0,
        max_slope_deg: 30.0,
    };
    let t = Instant::now();
    let world = World::generate(&cfg).expect("world");
    println!("world generation: {:.1} ms ({} occluders)", t.elapsed().as_secs_f64() * 1e3, world.splats.splats.len());
    let threads = rayon::current_num_threads();
    let mut images = 0;
    let flight_ms = median_ms(|| images = render_flight(&cfg, &world, &|| {}).images.len(), 7);
    println!("flight of {images} frames, {threads} threads: median {:.0} frames/s", images as f64 / flight_ms * 1e3);
    let pin = Pinhole::FLIR_VUE_PRO;
    let frames =
        agent::sim::flight::fly(&cfg.flight, &cfg.pose_errors, &world.dem, &mut StdRng::seed_from_u64(cfg.seed));
    // Each run renders the next frame of the flight.
    let mut poses = frames.iter().map(|f| f.true_pose);
    let single_ms = median_ms(
        || drop(std::hint::black_box(render(&world, &poses.next().expect("a frame per run"), &pin))),
        frames.len(),
    );
    println!("one frame, 1 thread (render only): median {single_ms:.2} ms");
}
