//! The wgpu path computes the CPU path's integral (within 1e-3 after normalising to [0, 1]).
//! Runs on Mesa's lavapipe where no real GPU is present. Without any adapter it skips loudly,
//! unless AOS_REQUIRE_GPU is set (scripts/test.sh sets it, having installed lavapipe).
#![cfg(feature = "gpu")]

use agent::gpu::GpuIntegrator;
use agent::integrate::{FocalSurface, VirtualView, integrate};
use agent::pose::Pinhole;
use agent::preprocess::Frame;
use agent::sim::render::render;
use agent::sim::{EXAMPLE_SCENE, SceneConfig, World};
use std::sync::Arc;

fn gpu() -> Option<GpuIntegrator> {
    match GpuIntegrator::new() {
        Ok(g) => {
            eprintln!("GPU adapter: {}", g.adapter);
            Some(g)
        }
        Err(e) if std::env::var_os("AOS_REQUIRE_GPU").is_some() => panic!("AOS_REQUIRE_GPU is set but {e}"),
        Err(e) => {
            eprintln!("SKIPPED: {e}; install mesa-vulkan-drivers for lavapipe");
            None
        }
    }
}

fn compare(a: &agent::integrate::Integral, b: &agent::integrate::Integral) -> (f32, f64) {
    let (na, nb) = (a.normalised(), b.normalised());
    // Pixels where both saw the same frames: at a frame's very border one path may include a
    // sample the other (different but equally exact arithmetic, e.g. the CPU's plane
    // homography) rounds out, which changes that pixel's mean; those are counted separately.
    let both = (0..na.len()).filter(|i| a.count[*i] > 0 && a.count[*i] == b.count[*i]);
    let max = both.map(|i| (na[i] - nb[i]).abs()).fold(0.0f32, f32::max);
    let differ = a.count.iter().zip(&b.count).filter(|(x, y)| x != y).count() as f64 / a.count.len() as f64;
    (max, differ)
}

#[test]
fn gpu_matches_cpu_on_a_dem_and_a_plane() {
    let Some(g) = gpu() else { return };
    let mut cfg = SceneConfig::from_toml(EXAMPLE_SCENE).unwrap();
    cfg.flight.length_m = 29.0;
    let world = World::generate(&cfg).unwrap();
    let pin = Pinhole::FLIR_VUE_PRO;
    let flight = agent::sim::flight::fly(
        &cfg.flight,
        &cfg.pose_errors,
        &world.dem,
        &mut <rand::rngs::StdRng as rand::SeedableRng>::seed_from_u64(1),
    );
    let frames: Vec<Frame> =
        flight.iter().map(|f| Frame { size: 512, data: render(&world, &f.true_pose, &pin).temp_k }).collect();
    let pairs: Vec<_> = frames.iter().zip(flight.iter().map(|f| &f.known_pose)).collect();
    for surface in [FocalSurface::Dem(Arc::new(world.dem.clone())), FocalSurface::Plane(0.0)] {
        let view = VirtualView::new(flight[14].known_pose, pin, &surface);
        let cpu = integrate(&view, &pairs, &pin);
        let gpu = g.integrate(&view, &pairs, &pin).unwrap();
        let (max, differ) = compare(&cpu, &gpu);
        eprintln!(
            "{}: max |cpu - gpu| after normalising {max:.2e}, pixels with another count {:.4} %",
            surface.describe(),
            differ * 100.0
        );
        assert!(max <= 1e-3, "{max} (pixels with another count {differ})");
        assert!(differ <= 5e-3, "{differ}");
        assert!(cpu.valid_fraction() > 0.9);
    }
    // The comparison can tell integrals apart: frames paired with the wrong poses differ.
    let view = VirtualView::new(flight[14].known_pose, pin, &FocalSurface::Plane(0.0));
    let shuffled: Vec<_> = frames.iter().zip(flight.iter().rev().map(|f| &f.known_pose)).collect();
    let wrong = g.integrate(&view, &shuffled, &pin).unwrap();
    let (max, _) = compare(&integrate(&view, &pairs, &pin), &wrong);
    assert!(max > 0.05, "misregistered integral should differ: {max}");
    // Frames of the wrong size are an error, not a crash.
    let small = Frame { size: 64, data: vec![0.0; 64 * 64] };
    let view = VirtualView::new(flight[14].known_pose, pin, &FocalSurface::Plane(0.0));
    assert!(g.integrate(&view, &[(&small, &flight[0].known_pose)], &pin).is_err());
}
