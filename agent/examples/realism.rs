//! Realism check of the simulator against the real F6 line: a simulated frame and the integral
//! of its 30 frames (integrated with the poses the drone knew, errors included) beside the real
//! centre frame and integral, plus statistics side by side.
//!
//! `cargo run --release -p aos-agent --example realism -- OUT_DIR`
//! writes OUT_DIR/realism.png (top: simulated, bottom: F6; left: frame, right: integral) and
//! OUT_DIR/simulated.png (the simulated half only).

use agent::integrate::{FocalSurface, Integral, VirtualView, integrate};
use agent::pose::Pinhole;
use agent::preprocess::{CameraModel, Frame, Normalise, Preprocessor, normalise};
use agent::replay::{Recording, VirtualChoice};
use agent::sim::output::{render_flight, to_counts16};
use agent::sim::scene::ObjectKind;
use agent::sim::{EXAMPLE_SCENE, SceneConfig, World};
use std::sync::Arc;

fn percentiles(v: &[f32]) -> Vec<f32> {
    let mut s: Vec<f32> = v.iter().copied().filter(|x| x.is_finite()).collect();
    s.sort_by(f32::total_cmp);
    let med = s[s.len() / 2];
    [0.01, 0.05, 0.25, 0.5, 0.75, 0.95, 0.99].iter().map(|q| s[((s.len() - 1) as f64 * q) as usize] - med).collect()
}

fn to_img(v: &[f32]) -> image::GrayImage {
    let i = Integral { size: 512, values: v.to_vec(), count: v.iter().map(|x| u16::from(x.is_finite())).collect() };
    image::GrayImage::from_raw(512, 512, i.to_u8()).expect("512x512")
}

fn main() -> anyhow::Result<()> {
    let out = std::path::PathBuf::from(std::env::args().nth(1).unwrap_or_else(|| "target/realism".into()));
    std::fs::create_dir_all(&out)?;
    let pin = Pinhole::FLIR_VUE_PRO;

    // Simulated: the example scene (mixed forest, 600 trees/ha), 30 frames at 35 m.
    let mut cfg = SceneConfig::from_toml(EXAMPLE_SCENE).map_err(anyhow::Error::msg)?;
    cfg.forest.kind = agent::sim::scene::ForestType::Conifer; // F6 is a conifer flight
    let world = World::generate(&cfg)?;
    let flight = render_flight(&cfg, &world, &|| {});
    let counts: Vec<Vec<f32>> =
        flight.images.iter().map(|im| to_counts16(im, &cfg).into_iter().map(f32::from).collect()).collect();
    let frames: Vec<Frame> = counts
        .iter()
        .map(|c| {
            let mut d = c.clone();
            normalise(&mut d, Normalise::Mean);
            Frame { size: 512, data: d }
        })
        .collect();
    let surface = FocalSurface::Dem(Arc::new(world.dem.clone()));
    let view = VirtualView::new(flight.frames[15].known_pose, pin, &surface);
    let pairs: Vec<_> = frames.iter().zip(flight.frames.iter().map(|f| &f.known_pose)).collect();
    let sim_int = integrate(&view, &pairs, &pin);
    let sim_frame = &frames[15];
    let occlusion = flight.truth.frames.iter().map(|f| f.occlusion).sum::<f64>() / flight.truth.frames.len() as f64;
    // Person size: boxes of each person's surface points projected into the centre frame.
    let mut sim_boxes = Vec::new();
    for (o, pts) in world.objects.iter().zip(&world.object_points) {
        if o.kind != ObjectKind::Person {
            continue;
        }
        let uv: Vec<(f64, f64)> = pts
            .iter()
            .filter_map(|p| {
                let q = nalgebra::Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
                pin.project(&flight.frames[15].true_pose.to_camera(&q))
            })
            .collect();
        let (x0, x1) = uv.iter().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.0), b.max(p.0)));
        let (y0, y1) = uv.iter().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.1), b.max(p.1)));
        sim_boxes.push((x1 - x0, y1 - y0, format!("{:?} {:.0}x{:.0}", o.pose.expect("person pose"), x1 - x0, y1 - y0)));
    }

    // Real: F6 line 1, centre frame 15, plane z = 0.
    let f6 = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/cvlab-f6-line1");
    let pre = Preprocessor::new(CameraModel::FlirVuePro, pin, Normalise::None);
    let rec = Recording::load(&f6.join("Images/1"), &f6.join("Poses/1.json"), &pre)?;
    let real_frame = rec.frames[15].data.clone();
    let pre_n = Preprocessor::new(CameraModel::FlirVuePro, pin, Normalise::Mean);
    let rec_n = Recording::load(&f6.join("Images/1"), &f6.join("Poses/1.json"), &pre_n)?;
    let (real_int, _) = rec_n.integrate(0..30, VirtualChoice::Index(15), &FocalSurface::Plane(0.0))?;
    let labels: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(f6.join("Labels/Label1.json"))?)?;
    let real_boxes: Vec<(f64, f64)> = labels["Labels"]
        .as_array()
        .into_iter()
        .flatten()
        .map(|l| {
            let xs: Vec<f64> =
                l["poly"].as_array().into_iter().flatten().map(|p| p[0].as_f64().unwrap_or(0.0)).collect();
            let ys: Vec<f64> =
                l["poly"].as_array().into_iter().flatten().map(|p| p[1].as_f64().unwrap_or(0.0)).collect();
            let w = xs.iter().fold(f64::MIN, |a, b| a.max(*b)) - xs.iter().fold(f64::MAX, |a, b| a.min(*b));
            let h = ys.iter().fold(f64::MIN, |a, b| a.max(*b)) - ys.iter().fold(f64::MAX, |a, b| a.min(*b));
            (w * 538.95 / 533.637, h * 538.95 / 534.383)
        })
        .collect();

    let mut grid = image::GrayImage::new(1024 + 8, 1024 + 8);
    for (img, x, y) in [
        (to_img(&sim_frame.data), 0, 0),
        (to_img(&sim_int.values), 520, 0),
        (to_img(&real_frame), 0, 520),
        (to_img(&real_int.values), 520, 520),
    ] {
        image::imageops::overlay(&mut grid, &img, x, y);
    }
    grid.save(out.join("realism.png"))?;
    let mut half = image::GrayImage::new(1024 + 8, 512);
    image::imageops::overlay(&mut half, &to_img(&sim_frame.data), 0, 0);
    image::imageops::overlay(&mut half, &to_img(&sim_int.values), 520, 0);
    half.save(out.join("simulated.png"))?;

    let fmt = |v: &[f32]| v.iter().map(|x| format!("{x:+.0}")).collect::<Vec<_>>().join(" ");
    println!("| statistic | simulated (conifer, 600/ha) | real F6 line 1 |");
    println!("|---|---|---|");
    let sim_counts = &counts[15];
    println!(
        "| raw counts, median | {:.0} | {:.0} |",
        {
            let mut s = sim_counts.clone();
            s.sort_by(f32::total_cmp);
            s[s.len() / 2]
        },
        {
            let mut s: Vec<f32> = real_frame.iter().copied().filter(|x| x.is_finite()).collect();
            s.sort_by(f32::total_cmp);
            s[s.len() / 2]
        }
    );
    println!(
        "| frame percentiles 1/5/25/50/75/95/99 minus median (counts) | {} | {} |",
        fmt(&percentiles(sim_counts)),
        fmt(&percentiles(&real_frame))
    );
    println!(
        "| integral percentiles (counts, mean-normalised) | {} | {} |",
        fmt(&percentiles(&sim_int.values)),
        fmt(&percentiles(&real_int.values))
    );
    println!(
        "| fraction of ground visible in a single frame | {:.2} (ground truth) | n/a (no occlusion labels) |",
        1.0 - occlusion
    );
    let med = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    println!(
        "| person size at 35 m, median box w x h (px, 512 view) | {:.0} x {:.0} ({} persons: {}) | {:.0} x {:.0} ({} labels) |",
        med(sim_boxes.iter().map(|b| b.0).collect()),
        med(sim_boxes.iter().map(|b| b.1).collect()),
        sim_boxes.len(),
        sim_boxes.iter().map(|b| b.2.as_str()).collect::<Vec<_>>().join(", "),
        med(real_boxes.iter().map(|b| b.0).collect()),
        med(real_boxes.iter().map(|b| b.1).collect()),
        real_boxes.len()
    );
    println!("wrote {}", out.join("realism.png").display());
    Ok(())
}
