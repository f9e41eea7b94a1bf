//! Simulator speed: frames per second at 512x512 for the example scene (mixed forest, 600
//! trees/ha), rendering + sensor + ground truth, without file output.
//! `cargo bench -p aos-agent --bench sim`

use agent::pose::Pinhole;
use agent::sim::output::render_flight;
use agent::sim::render::render;
use agent::sim::{EXAMPLE_SCENE, SceneConfig, World};
use rand::SeedableRng;
use rand::rngs::StdRng;
use std::time::Instant;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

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
    let runs: Vec<f64> = (0..7)
        .map(|_| {
            let t = Instant::now();
            let f = render_flight(&cfg, &world, &|| {});
            f.images.len() as f64 / t.elapsed().as_secs_f64()
        })
        .collect();
    println!("flight of 60 frames, {threads} threads: median {:.0} frames/s", median(runs));
    let pin = Pinhole::FLIR_VUE_PRO;
    let frames =
        agent::sim::flight::fly(&cfg.flight, &cfg.pose_errors, &world.dem, &mut StdRng::seed_from_u64(cfg.seed));
    let single: Vec<f64> = frames
        .iter()
        .map(|f| {
            let t = Instant::now();
            std::hint::black_box(render(&world, &f.true_pose, &pin));
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    println!("one frame, 1 thread (render only): median {:.2} ms", median(single));
}
