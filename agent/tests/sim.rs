//! Simulator: determinism, ground truth consistent with the frames, pose-error statistics,
//! occlusion in the paper's range, and clear errors for bad scene files.

use agent::dem::Dem;
use agent::pose::{CameraPose, Pinhole};
use agent::sim::flight::fly;
use agent::sim::output::{render_flight, write_flight};
use agent::sim::render::render;
use agent::sim::scene::{ForestType, ObjectKind, PersonPose, PlacedPerson, Season, TerrainConfig};
use agent::sim::{EXAMPLE_SCENE, SceneConfig, World};
use nalgebra::{Point3, Vector3};
use rand::SeedableRng;

fn small(seed: u64) -> SceneConfig {
    let mut c = SceneConfig::from_toml(EXAMPLE_SCENE).unwrap();
    c.seed = seed;
    c.flight.length_m = 4.0;
    c
}

#[test]
fn example_scene_is_valid_and_documented() {
    let c = SceneConfig::from_toml(EXAMPLE_SCENE).unwrap();
    assert_eq!(c.camera.size, 512);
    assert!((c.camera.f_factor - 0.95).abs() < 1e-12);
    assert_eq!(c.flight.altitude_agl_m, 35.0);
    assert!(EXAMPLE_SCENE.lines().filter(|l| l.contains('#')).count() > 20, "keys are explained");
}

#[test]
fn same_seed_same_frames_other_seed_other_frames() {
    let a = render_flight(&small(5), &World::generate(&small(5)).unwrap(), &|| {});
    let b = render_flight(&small(5), &World::generate(&small(5)).unwrap(), &|| {});
    let c = render_flight(&small(6), &World::generate(&small(6)).unwrap(), &|| {});
    assert_eq!(a.images.len(), 5);
    assert_eq!(a.images, b.images, "identical frames from the same scene file");
    assert_ne!(a.images, c.images);
}

#[test]
fn fully_visible_person_is_warm_where_ground_truth_says() {
    let mut c = small(11);
    c.forest.density_per_ha = 0.0;
    c.distractors.warm_rocks = 0;
    c.distractors.animals = 0;
    c.distractors.stumps = 0;
    c.distractors.sunlit_patches = 0;
    c.persons.random = 0;
    c.persons.placed = vec![PlacedPerson { at: [3.0, -12.0], pose: PersonPose::Lying, heading_deg: 40.0 }];
    c.camera.netd_k = 0.0;
    let world = World::generate(&c).unwrap();
    let flight = render_flight(&c, &world, &|| {});
    let pin = Pinhole { size: c.camera.size, f_factor: c.camera.f_factor };
    let person = &world.objects[0];
    let ground = c.temperatures.ground_c + 273.15;
    for (fr, (img, truth)) in flight.frames.iter().zip(flight.images.iter().zip(&flight.truth.frames)) {
        let s = truth.objects.iter().find(|s| s.id == person.id).expect("person in view of every frame");
        assert!(s.visibility > 0.9, "nothing occludes it: {}", s.visibility);
        let p = Point3::new(person.position[0], person.position[1], person.position[2] + person.size[2]);
        let (u, v) = pin.project(&fr.true_pose.to_camera(&p)).unwrap();
        let hottest = (-3i64..=3)
            .flat_map(|dy| (-3i64..=3).map(move |dx| (dx, dy)))
            .map(|(dx, dy)| img[((v as i64 + dy) * 512 + u as i64 + dx) as usize])
            .fold(f32::MIN, f32::max);
        assert!(f64::from(hottest) > ground + 12.0, "person at ({u:.0},{v:.0}) is {hottest} K, ground {ground} K");
    }
    assert!(flight.truth.frames.iter().all(|f| f.occlusion == 0.0));
}

#[test]
fn occluded_persons_are_reported_partly_visible_and_match_the_owner_buffer() {
    let c = small(3);
    let world = World::generate(&c).unwrap();
    let flight = render_flight(&c, &world, &|| {});
    let pin = Pinhole { size: 512, f_factor: 0.95 };
    // Re-render one frame and check the reported visibility against the owner buffer directly.
    let fr = &flight.frames[2];
    let rad = render(&world, &fr.true_pose, &pin);
    for s in &flight.truth.frames[2].objects {
        let owned = rad.owner.iter().filter(|o| **o == 2 + s.id).count();
        if s.visibility > 0.2 {
            assert!(owned > 0, "object {} is {:.2} visible but owns no pixel", s.id, s.visibility);
        }
        if owned == 0 {
            assert!(s.visibility < 0.05, "object {} owns no pixel but is {:.2} visible", s.id, s.visibility);
        }
    }
}

#[test]
fn single_frame_occlusion_is_in_the_papers_range() {
    let mut leaf_on = 0.0;
    for (kind, seed) in [(ForestType::Conifer, 1), (ForestType::Broadleaf, 2), (ForestType::Mixed, 3)] {
        let mut c = small(seed);
        c.forest.kind = kind;
        let f = render_flight(&c, &World::generate(&c).unwrap(), &|| {});
        let occ = f.truth.frames.iter().map(|t| t.occlusion).sum::<f64>() / f.truth.frames.len() as f64;
        eprintln!("{kind:?}: occlusion {occ:.3}");
        assert!((0.5..=0.9).contains(&occ), "{kind:?}: {occ}");
        if kind == ForestType::Broadleaf {
            leaf_on = occ;
        }
    }
    let mut c = small(2);
    c.forest.kind = ForestType::Broadleaf;
    c.forest.season = Season::LeafOff;
    let f = render_flight(&c, &World::generate(&c).unwrap(), &|| {});
    let occ = f.truth.frames.iter().map(|t| t.occlusion).sum::<f64>() / f.truth.frames.len() as f64;
    assert!(occ < leaf_on - 0.2, "leaf-off {occ} vs leaf-on {leaf_on}");
}

#[test]
fn pose_errors_have_the_configured_statistics() {
    let c = SceneConfig::from_toml(EXAMPLE_SCENE).unwrap();
    let dem = Dem::flat(-100.0, -100.0, 100.0, 100.0, 1.0, 0.0);
    let mut rng = rand::rngs::StdRng::seed_from_u64(99);
    let (mut bias_x, mut heading_err, mut walk) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..600 {
        let frames = fly(&c.flight, &c.pose_errors, &dem, &mut rng);
        assert_eq!(frames.len(), 30);
        let e0 = frames[0].known_pose.position() - frames[0].true_pose.position();
        bias_x.push(e0.x);
        let e_last = frames[29].known_pose.position() - frames[29].true_pose.position();
        walk.push(e_last.x - e0.x);
        for f in &frames {
            let q = f.known_heading_deg / c.pose_errors.compass_step_deg;
            assert!((q - q.round()).abs() < 1e-9, "compass reads in 2-degree steps: {}", f.known_heading_deg);
        }
        heading_err.push(frames[0].known_heading_deg - frames[0].true_heading_deg);
    }
    let sd = |v: &[f64]| {
        let m = v.iter().sum::<f64>() / v.len() as f64;
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
    };
    let e = &c.pose_errors;
    assert!((sd(&bias_x) / e.gps_bias_m - 1.0).abs() < 0.12, "GPS bias sd {}", sd(&bias_x));
    let walk_expected = e.gps_walk_m * 29f64.sqrt();
    assert!((sd(&walk) / walk_expected - 1.0).abs() < 0.12, "walk sd {} vs {walk_expected}", sd(&walk));
    // Bias (3 deg) plus uniform quantisation (step^2 / 12).
    let expected = (e.compass_bias_deg.powi(2) + e.compass_step_deg.powi(2) / 12.0).sqrt();
    assert!((sd(&heading_err) / expected - 1.0).abs() < 0.12, "heading sd {} vs {expected}", sd(&heading_err));
}

#[test]
fn written_flight_is_in_the_aos_format() {
    let c = small(8);
    let world = World::generate(&c).unwrap();
    let mut f = render_flight(&c, &world, &|| {});
    let dir = tempfile::tempdir().unwrap();
    write_flight(&c, &mut f, dir.path()).unwrap();
    let poses: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("poses/poses.json")).unwrap()).unwrap();
    let images = poses["images"].as_array().unwrap();
    assert_eq!(images.len(), 5);
    let m: [[f64; 4]; 3] = serde_json::from_value(images[1]["M3x4"].clone()).unwrap();
    let back = CameraPose::from_aos_m3x4(&m);
    assert!((back.position() - f.frames[1].known_pose.position()).norm() < 1e-9);
    let name = images[1]["imagefile"].as_str().unwrap();
    let img = image::open(dir.path().join("images").join(name)).unwrap();
    let img = img.as_luma16().expect("16-bit like F6").clone();
    assert_eq!(img.dimensions(), (512, 512));
    let mean = img.pixels().map(|p| f64::from(p.0[0])).sum::<f64>() / (512.0 * 512.0);
    assert!((5700.0..6200.0).contains(&mean), "raw counts like the FLIR Vue Pro's: {mean}");
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("ground_truth.json")).unwrap()).unwrap();
    assert_eq!(truth["frames"].as_array().unwrap().len(), 5);
    assert!(truth["objects"].as_array().unwrap().iter().any(|o| o["kind"] == "person"));
    let again = SceneConfig::from_toml(&std::fs::read_to_string(dir.path().join("scene.toml")).unwrap()).unwrap();
    assert_eq!(again.seed, c.seed);
    let w = World::generate(&again).unwrap();
    assert_eq!(w.objects.len(), world.objects.len(), "scene.toml regenerates the world");
    assert_eq!(w.objects.iter().filter(|o| o.kind == ObjectKind::Person).count(), 3);
}

#[test]
fn bad_scene_files_say_which_key_and_why() {
    let e = SceneConfig::from_toml("seed = 1\n[forest]\ndensity = 5\n").unwrap_err();
    assert!(e.contains("density"), "{e}");
    let e = SceneConfig::from_toml("seed = 1\n[forest]\nkind = \"palm\"\n").unwrap_err();
    assert!(e.contains("palm") && e.contains("conifer"), "{e}");
    let e = SceneConfig::from_toml("seed = 1\n[camera]\nbit_depth = 12\n").unwrap_err();
    assert!(e.contains("camera.bit_depth"), "{e}");
    let e = SceneConfig::from_toml("[forest]\n").unwrap_err();
    assert!(e.contains("seed"), "{e}");
    let mut c = small(1);
    c.persons.placed = vec![PlacedPerson { at: [500.0, 0.0], pose: PersonPose::Sitting, heading_deg: 0.0 }];
    assert!(World::generate(&c).unwrap_err().to_string().contains("outside the terrain"));
    c.terrain = TerrainConfig::Geotiff { path: "/nonexistent.tif".into(), centre: [0.0, 0.0] };
    assert!(World::generate(&c).unwrap_err().to_string().contains("/nonexistent.tif"));
    // Sizes that would not fit in memory are refused before anything is allocated.
    c.persons.placed.clear();
    c.terrain = TerrainConfig::Flat { size_m: 100_000.0 };
    let e = World::generate(&c).unwrap_err().to_string();
    assert!(e.contains("terrain.size_m"), "{e}");
    (c.terrain, c.forest.density_per_ha) = (TerrainConfig::Flat { size_m: 5000.0 }, 3000.0);
    let e = World::generate(&c).unwrap_err().to_string();
    assert!(e.contains("trees") && e.contains("smaller area"), "{e}");
    c.terrain = TerrainConfig::Fractal { size_m: 90.0, resolution_m: 1e-4, relief_m: 1.0, max_slope_deg: 30.0 };
    let e = format!("{:#}", anyhow::Error::from(World::generate(&c).unwrap_err()));
    assert!(e.contains("coarser") && e.matches("bad terrain parameters").count() == 1, "{e}");
}

#[test]
fn terrain_slopes_and_frames_follow_the_dem() {
    let c = small(4);
    let world = World::generate(&c).unwrap();
    assert!(world.dem.max_gradient() <= 30f64.to_radians().tan() + 1e-6);
    let f = fly(&c.flight, &c.pose_errors, &world.dem, &mut rand::rngs::StdRng::seed_from_u64(1));
    let mid = f[2].true_pose.position();
    let agl = mid.z - world.dem.height(mid.x, mid.y).unwrap();
    assert!((agl - 35.0).abs() < 3.0, "about 35 m above ground: {agl}");
    let step = f[1].true_pose.position() - f[0].true_pose.position();
    assert!((step - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-9, "1 m per frame northwards");
}

#[test]
fn grouped_persons_lie_beside_the_one_before() {
    let persons = |c: &SceneConfig| -> Vec<[f64; 3]> {
        World::generate(c)
            .unwrap()
            .objects
            .iter()
            .filter(|o| o.kind == ObjectKind::Person)
            .map(|o| o.position)
            .collect()
    };
    let mut c = small(9);
    c.persons.random = 6;
    let apart = persons(&c);
    c.persons.grouped = 1.0;
    let grouped = persons(&c);
    assert_eq!(grouped.len(), 6);
    for pair in grouped.windows(2) {
        let d = (pair[1][0] - pair[0][0]).hypot(pair[1][1] - pair[0][1]);
        assert!((0.5..1.5).contains(&d), "a grouped person {d} m from the one before");
    }
    // Placed independently, six persons along a 4 m line within 12 m of it are not all that close.
    let far = apart.windows(2).filter(|p| (p[1][0] - p[0][0]).hypot(p[1][1] - p[0][1]) >= 1.5).count();
    assert!(far > 0, "{apart:?}");
    c.persons.grouped = 1.5;
    assert!(World::generate(&c).unwrap_err().to_string().contains("persons.grouped"));
}
