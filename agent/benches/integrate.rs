//! Integration speed: N = 30 frames at 512x512 over a DEM focal surface (the simulator's
//! terrain), full integral (from f32 frames and from frames packed to 16 bits, in turns) and
//! one incremental slide; the peak image of the thermal signature check; preprocessing of real F6 frames; and, in
//! the same run, the baseline a user would write instead: OpenCV `warpPerspective` of every
//! frame onto the virtual view for a flat plane, then averaging (scripts/bench-opencv.py).
//!
//! `scripts/bench.sh integrate` (installs opencv-python-headless into .venv first).

mod common;
use common::{alternating_ms, median_ms};

use agent::integrate::{
    FocalSurface, PackedFrame, SlidingWindow, VirtualView, integrate, integrate_into, peak_into, reaim_and_integrate,
};
use agent::pose::Pinhole;
use agent::preprocess::{CameraModel, Frame, Normalise, Preprocessor, Undistorter, read_channel};
use agent::sim::render::render;
use agent::sim::{EXAMPLE_SCENE, SceneConfig, World};
use rand::SeedableRng;
use rand::rngs::StdRng;
use std::sync::Arc;

fn main() {
    let threads = rayon::current_num_threads();
    let mut cfg = SceneConfig::from_toml(EXAMPLE_SCENE).expect("scene");
    cfg.flight.length_m = 39.0;
    cfg.flight.start = [0.0, -19.5];
    let world = World::generate(&cfg).expect("world");
    let pin = Pinhole::FLIR_VUE_PRO;
    // Seeded, so that every run integrates the same pose errors (the compass's 2-degree steps
    // decide how many groups of pixels lie along a frame row).
    let flight =
        agent::sim::flight::fly(&cfg.flight, &cfg.pose_errors, &world.dem, &mut StdRng::seed_from_u64(cfg.seed));
    let frames: Vec<Frame> =
        flight.iter().map(|f| Frame { size: 512, data: render(&world, &f.true_pose, &pin).temp_k }).collect();
    let poses: Vec<_> = flight.iter().map(|f| f.known_pose).collect();
    let surface = FocalSurface::Dem(Arc::new(world.dem.clone()));
    println!("integration, 512x512, N = 30, DEM focal surface, {threads} threads (medians)");

    let vpose = poses[14];
    let view_ms = median_ms(|| drop(VirtualView::new(vpose, pin, &surface)), 15);
    let view = VirtualView::new(vpose, pin, &surface);
    let pairs: Vec<_> = frames[..30].iter().zip(&poses[..30]).collect();
    let accum_ms = median_ms(|| drop(integrate(&view, &pairs, &pin)), 41);
    println!(
        "  full integral: {:.2} ms  (virtual view over the DEM {view_ms:.2} ms + 30 frames {accum_ms:.2} ms)",
        view_ms + accum_ms
    );
    // As the onboard pipeline runs it: the view re-aimed and the integral written in the
    // memory of the previous ones (allocating 4.5 MB afresh costs page faults, not work).
    let (mut reused, mut out) = (view.clone(), integrate(&view, &pairs, &pin));
    let rebuild_ms = median_ms(|| reused.rebuild(vpose, pin, &surface), 15);
    let into_ms = median_ms(|| integrate_into(&reused, &pairs, &pin, &mut out), 101);
    // The whole operation as the flight loop runs it, timed end to end: re-aim the view (to
    // the next window's centre pose, then back), then the 30 frames; in one pass over the
    // tiles, and in turns with it the two passes (view, then frames).
    let mut k = 0;
    let ((full_ms, full_best), (two_ms, two_best), ratio) = alternating_ms(
        |one_pass| {
            k += 1;
            // A turn's two runs aim at the same pose; from turn to turn it changes.
            let pose = poses[14 + (k / 2) % 2];
            if one_pass {
                reaim_and_integrate(&mut reused, pose, &surface, &pairs, &pin, &mut out);
            } else {
                reused.rebuild(pose, pin, &surface);
                integrate_into(&reused, &pairs, &pin, &mut out);
            }
        },
        101,
    );
    println!(
        "  full integral, memory reused: {full_ms:.2} ms, best {full_best:.2} ms  (apart: view re-aimed {rebuild_ms:.2} ms, 30 frames {into_ms:.2} ms)"
    );
    println!(
        "    against re-aiming and integrating in two passes: {two_ms:.2} ms, best {two_best:.2} ms; one pass / two, median of 101 turns: {ratio:.3}"
    );
    // The same from frames packed to 16-bit steps as they arrive, in turns with the f32 ones.
    let packed: Option<Vec<PackedFrame>> = frames[..30].iter().map(PackedFrame::new).collect();
    match packed {
        Some(packed) => {
            let pack_ms = median_ms(|| drop(PackedFrame::new(&frames[0])), 31);
            let steps: Vec<_> = packed.iter().zip(&poses[..30]).collect();
            let ((p_ms, p_best), (f_ms, f_best), ratio) = alternating_ms(
                |from_steps| {
                    k += 1;
                    let pose = poses[14 + (k / 2) % 2];
                    if from_steps {
                        reaim_and_integrate(&mut reused, pose, &surface, &steps, &pin, &mut out);
                    } else {
                        reaim_and_integrate(&mut reused, pose, &surface, &pairs, &pin, &mut out);
                    }
                },
                101,
            );
            println!(
                "  full integral, memory reused, frames packed to 16 bits: {p_ms:.2} ms, best {p_best:.2} ms (packing {pack_ms:.2} ms per frame, once as it arrives)"
            );
            println!(
                "    against the f32 frames in turns with it: {f_ms:.2} ms, best {f_best:.2} ms; packed / f32, median of 101 turns: {ratio:.3}"
            );
        }
        None => println!("  frames packed to 16 bits: NOT RUN, this CPU has no AVX-512 (frames stay f32)"),
    }
    let one_ms = median_ms(|| drop(integrate(&view, &pairs[..1], &pin)), 31);
    println!("  one frame through the view: {one_ms:.3} ms");
    // The thermal signature check's extra work per window: the peak image of the same frames
    // (in turns with the integral, on the same view), then its scene level (a median).
    let mut peak = agent::integrate::Integral::default();
    let ((peak_ms, peak_best), (int_ms, _), ratio) = alternating_ms(
        |is_peak| {
            if is_peak {
                peak_into(&reused, &pairs, &pin, &mut peak);
            } else {
                integrate_into(&reused, &pairs, &pin, &mut out);
            }
        },
        41,
    );
    let sig_ms = median_ms(|| drop(agent::signature::Signature::new(&peak, 8.0)), 15);
    println!(
        "  peak image (signature check), 30 frames: {peak_ms:.2} ms, best {peak_best:.2} ms; the integral in turns {int_ms:.2} ms; peak / integral, median of 41 turns: {ratio:.3}; scene level {sig_ms:.2} ms"
    );

    // The raster at the frames' ground sampling distance: finer adds nodes, not detail.
    let gsd = cfg.flight.altitude_agl_m / pin.focal();
    let mut win = SlidingWindow::new(30, pin, &surface, world.dem.bounds(), gsd).expect("raster");
    for i in 0..30 {
        win.push(frames[i].clone(), poses[i]);
    }
    // The frames arrive owned, as from the camera: each is copied just before its slide (warm
    // in the cache, as a frame fresh from preprocessing is), outside the timing.
    let mut slides: Vec<f64> = (0..301)
        .map(|k| {
            let j = (30 + k) % frames.len();
            let f = frames[j].clone();
            let t = std::time::Instant::now();
            let gone = win.push(f, poses[j]);
            let ms = t.elapsed().as_secs_f64() * 1e3;
            drop(gone);
            ms
        })
        .collect();
    slides.sort_by(f64::total_cmp);
    let (slide_ms, slide_best) = (slides[slides.len() / 2], slides[0]);
    let mut seen = win.render(&view);
    let render_ms = median_ms(|| win.render_into(&view, &mut seen), 31);
    println!(
        "  sliding window ({:.1} cm raster): slide (add newest + drop oldest) {slide_ms:.2} ms, best {slide_best:.2} ms, view of it {render_ms:.2} ms",
        gsd * 100.0
    );

    // Preprocessing of the real F6 frames, when the data is present.
    let f6 = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/cvlab-f6-line1/Images/1");
    if let Ok(dir) = std::fs::read_dir(&f6) {
        let mut paths: Vec<_> = dir.flatten().map(|e| e.path()).collect();
        paths.sort();
        let pre = Preprocessor::new(CameraModel::FlirVuePro, pin, Normalise::Mean);
        let load_ms = median_ms(|| drop(pre.load(&paths[0]).expect("frame")), 15);
        let (w, h, raw) = read_channel(&paths[0]).expect("frame");
        let und = Undistorter::new(CameraModel::FlirVuePro.lens().expect("lens"), pin);
        let und_ms = median_ms(|| drop(und.apply(&raw)), 31);
        let map_ms = median_ms(|| drop(Undistorter::new(CameraModel::FlirVuePro.lens().expect("lens"), pin)), 5);
        println!(
            "  preprocessing per F6 frame ({w}x{h} 16-bit TIFF): read + undistort + normalise {load_ms:.2} ms, undistort alone {und_ms:.2} ms (remap built once: {map_ms:.1} ms)"
        );
    } else {
        println!("  preprocessing: SKIPPED, ../shared/data is absent");
    }

    #[cfg(feature = "gpu")]
    match agent::gpu::GpuIntegrator::new() {
        Ok(g) => {
            let gpu_ms = median_ms(|| drop(g.integrate(&view, &pairs, &pin).expect("gpu")), 9);
            println!("  wgpu path on {}: 30 frames {gpu_ms:.2} ms (upload + dispatch + readback)", g.adapter);
        }
        Err(e) => println!("  wgpu path: {e}"),
    }

    // Baseline: OpenCV warpPerspective onto the virtual view for a plane, 30 frames, averaged.
    let plane = FocalSurface::Plane(world.dem.height(0.0, 0.0).unwrap_or(0.0));
    let pview = VirtualView::new(vpose, pin, &plane);
    let plane_ms = median_ms(|| drop(integrate(&pview, &pairs, &pin)), 15);
    let dir = std::env::temp_dir().join("aos-bench-opencv");
    std::fs::create_dir_all(&dir).expect("temp dir");
    let mut raw = Vec::with_capacity(30 * 512 * 512 * 4);
    for f in &frames[..30] {
        for v in &f.data {
            raw.extend_from_slice(&v.to_le_bytes());
        }
    }
    std::fs::write(dir.join("frames.f32"), raw).expect("write frames");
    let hs: Vec<[[f64; 3]; 3]> =
        poses[..30].iter().map(|p| agent::integrate::plane_homography(&vpose, p, &pin, &plane)).collect();
    std::fs::write(dir.join("homographies.json"), serde_json::to_string(&hs).expect("json")).expect("write");
    let python = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv-bench/bin/python");
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/bench-opencv.py");
    let out =
        std::process::Command::new(&python).arg(&script).arg(&dir).env("OMP_NUM_THREADS", threads.to_string()).output();
    match out {
        Ok(o) if o.status.success() => {
            let s = String::from_utf8_lossy(&o.stdout);
            let cv_ms: f64 = s.trim().parse().unwrap_or(f64::NAN);
            println!(
                "  plane, ours: {plane_ms:.2} ms; OpenCV warpPerspective x30 + mean: {cv_ms:.2} ms; ratio {:.1}x",
                cv_ms / plane_ms
            );
            println!(
                "  DEM, ours (full): {:.2} ms; ratio to the OpenCV plane baseline {:.1}x",
                view_ms + accum_ms,
                cv_ms / (view_ms + accum_ms)
            );
        }
        Ok(o) => println!("  OpenCV baseline failed: {}", String::from_utf8_lossy(&o.stderr).trim()),
        Err(e) => println!("  OpenCV baseline not run ({e}); run scripts/bench.sh to install it"),
    }
}
