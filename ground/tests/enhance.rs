//! Registration enhancement on simulated evidence whose true poses are known: a person under
//! the canopy, 30 frames along a 29 m aperture at 35 m, the drone's poses off by GPS bias and
//! walk, IMU noise and a biased, quantised compass. Enhancement must sharpen the region and at
//! least halve the residual registration error of the frames.

use ground::enhance::{Correction, Problem, enhance};

fn case(seed: u64, roi: u8, density: f64, foliage: f64) -> (f64, f64, f64, f64) {
    let (e, before, after) = enhanced_case(seed, roi, density, foliage);
    (e.focus_before, e.focus_after, before, after)
}

/// A finding enhanced, with its registration error before and after.
fn enhanced_case(seed: u64, roi: u8, density: f64, foliage: f64) -> (ground::enhance::Enhanced, f64, f64) {
    let f = agent::sim::finding::finding(seed, roi, density, foliage).unwrap();
    let bundle = &f.bundle;
    assert_eq!(bundle.frames.len(), 30);
    let pr = Problem::from_bundle(bundle).unwrap();
    let e = enhance(bundle).unwrap();
    let before = f.registration_error(|i| f.flight[i].known_pose).unwrap();
    let after = f.registration_error(|i| pr.pose(i, &e.corrections[i])).unwrap();
    let zero = f.registration_error(|i| pr.pose(i, &Correction::default())).unwrap();
    assert!((zero - before).abs() < 0.01, "the bundle carries the drone's poses");
    if let Ok(dir) = std::env::var("AOS_ENHANCE_DUMP") {
        let (lo, hi) = ground::enhance::stretch(&e.before, &e.after);
        for (name, img) in [("before", &e.before), ("after", &e.after)] {
            let png = ground::enhance::png(img, e.size, lo, hi, 4).unwrap();
            std::fs::write(format!("{dir}/{name}-{seed}-{density}.png"), png).unwrap();
        }
    }
    eprintln!(
        "seed {seed} roi {roi} forest {density}/ha x{foliage}: focus {:.4} -> {:.4}, residual {:.3} -> {:.3} m, {} evaluations, {:.2} s",
        e.focus_before, e.focus_after, before, after, e.evaluations, e.seconds
    );
    (e, before, after)
}

#[test]
fn enhancement_focuses_the_finding_and_halves_the_registration_error_on_open_ground() {
    for seed in [11, 12] {
        let (fb, fa, rb, ra) = case(seed, 64, 0.0, 0.0);
        assert!(fa > fb, "seed {seed}: focus {fb} -> {fa}");
        assert!(ra <= rb / 2.0, "seed {seed}: residual registration error {rb:.3} -> {ra:.3} m");
    }
}

/// Each frame is registered to the others from the best point of a grid of shifts: on these
/// seeds the per-frame stage as it was (Nelder-Mead from zero on the focus of the whole, one
/// sweep) left the frames' own errors (0.72x, 0.81x and 0.99x of the drone's error); now they
/// fall to the person's height above the ground, about 0.06 m.
#[test]
fn each_frame_is_registered_to_the_others_on_open_ground() {
    for seed in [19, 36, 58] {
        let (fb, fa, rb, ra) = case(seed, 64, 0.0, 0.0);
        assert!(fa > fb, "seed {seed}: focus {fb} -> {fa}");
        assert!(ra <= rb / 2.0, "seed {seed}: residual registration error {rb:.3} -> {ra:.3} m");
    }
}

/// Under canopy the focus rises (strictly: keeping the drone's own poses, the fallback, would
/// fail this); the registration error is reported, not asserted in general (see
/// `ground::enhance`: under dense canopy a correction can stack fragments of the person).
#[test]
fn enhancement_under_canopy_raises_focus() {
    for (seed, density, foliage) in [(11, 300.0, 0.5), (23, 600.0, 1.0)] {
        let (fb, fa, rb, ra) = case(seed, 64, density, foliage);
        assert!(fa > fb, "seed {seed}: focus {fb} -> {fa}");
        eprintln!("seed {seed} under {density}/ha canopy: registration error {rb:.3} -> {ra:.3} m");
    }
}

/// Under dense canopy the halves of the aperture find different drifts where the agreement
/// maximum is fragments of the person stacked onto each other: the drone's poses are kept.
/// Where they agree, the correction stands: the error falls to about a third.
#[test]
fn halves_that_disagree_keep_the_drone_poses() {
    for seed in [16, 31] {
        let f = agent::sim::finding::finding(seed, 64, 600.0, 1.0).unwrap();
        let e = enhance(&f.bundle).unwrap();
        let max = ground::enhance::MAX_HALVES_GAP_MPS;
        assert!(
            e.halves_gap_mps > max && e.local_halves_gap_mps > max && e.kept_drone_poses,
            "seed {seed}: halves {} and {} m/s apart",
            e.halves_gap_mps,
            e.local_halves_gap_mps
        );
        assert!(e.corrections.iter().all(|c| *c == Correction::default()), "seed {seed}");
        assert_eq!(e.focus_after, e.focus_before);
        let (_, _, rb, ra) = case(seed, 64, 600.0, 1.0);
        assert!((ra - rb).abs() < 0.01, "seed {seed}: registration error {rb:.3} -> {ra:.3} m");
    }
    let f = agent::sim::finding::finding(23, 64, 600.0, 1.0).unwrap();
    assert!(!enhance(&f.bundle).unwrap().kept_drone_poses);
    let (_, _, rb, ra) = case(23, 64, 600.0, 1.0);
    assert!(ra <= rb / 2.0, "seed 23: registration error {rb:.3} -> {ra:.3} m");
}

/// The drift prior keeps the search out of the far basins where fragments stack: on this
/// seed under 600 trees/ha the error went from 0.29 to 2.05 m without it, 0.78 m with it
/// (and the halves' check now keeps the drone's poses: 0.29 m).
#[test]
fn the_drift_prior_bounds_the_damage_under_dense_canopy() {
    let (_, _, rb, ra) = case(16, 64, 600.0, 1.0);
    assert!(ra < 1.2, "registration error {rb:.3} -> {ra:.3} m");
}

/// Along a straight aperture a drift along the track looks like focusing on another layer, so
/// it is searched over the small range the pose errors give it (the compass drifts across the
/// track). Seeds whose correction went wrong along the track with the isotropic search come
/// right: on open ground seed 15 (kept before) is halved and seed 16 (1.54x before) falls;
/// under 600 trees/ha seed 17 (1.32x before: a 0.10 m/s along-track drift found, -0.02 true)
/// no longer gets worse.
#[test]
fn the_along_track_drift_stays_small() {
    let (_, _, rb, ra) = case(15, 64, 0.0, 0.0);
    assert!(ra <= rb / 2.0, "seed 15: registration error {rb:.3} -> {ra:.3} m");
    let (_, _, rb, ra) = case(16, 64, 0.0, 0.0);
    assert!(ra < rb, "seed 16: registration error {rb:.3} -> {ra:.3} m");
    let (_, _, rb, ra) = case(17, 64, 600.0, 1.0);
    assert!(ra <= rb * 1.01, "seed 17 under canopy: registration error {rb:.3} -> {ra:.3} m");
}

/// A large true drift under canopy (a compass error of about 8°, 0.14 m/s across the track)
/// is found and kept: the error, 1.27 m with the drone's poses, is more than halved. With the
/// focus as the drift's objective, the halves each fell back to the prior and refused it.
#[test]
fn a_large_true_drift_under_canopy_is_kept() {
    let f = agent::sim::finding::finding(12, 64, 600.0, 1.0).unwrap();
    let e = enhance(&f.bundle).unwrap();
    assert!(!e.kept_drone_poses, "halves {} and {} m/s apart", e.halves_gap_mps, e.local_halves_gap_mps);
    let (_, _, rb, ra) = case(12, 64, 600.0, 1.0);
    assert!(ra <= rb / 2.0, "seed 12 under canopy: registration error {rb:.3} -> {ra:.3} m");
}

/// Under dense canopy each frame shows mostly occluders and agrees little with the others, so
/// the per-frame stage, which would fit their fragments, does not run: only the drift is
/// corrected (seed 26 under 600 trees/ha: the error falls to 0.78x). On open ground the
/// frames agree and it runs.
#[test]
fn frames_that_disagree_get_the_drift_alone() {
    let min = ground::enhance::MIN_FRAME_AGREEMENT;
    let f = agent::sim::finding::finding(26, 64, 600.0, 1.0).unwrap();
    let e = enhance(&f.bundle).unwrap();
    assert!(
        e.frame_agreement < min && !e.per_frame && !e.kept_drone_poses,
        "agreement {}, per-frame {}, kept {}",
        e.frame_agreement,
        e.per_frame,
        e.kept_drone_poses
    );
    // The drift alone: corrections linear in time.
    let times: Vec<f64> = f.bundle.frames.iter().map(|fr| f64::from(fr.time_ds) / 10.0).collect();
    let (c0, c1) = (&e.corrections[0], &e.corrections[29]);
    for (c, t) in e.corrections.iter().zip(&times) {
        let u = (t - times[0]) / (times[29] - times[0]);
        assert!((c.de - (c0.de + u * (c1.de - c0.de))).abs() < 1e-6, "{c:?} at {t} s");
        assert!((c.dn - (c0.dn + u * (c1.dn - c0.dn))).abs() < 1e-6, "{c:?} at {t} s");
    }
    let (_, _, rb, ra) = case(26, 64, 600.0, 1.0);
    assert!(ra <= rb * 0.85, "seed 26 under canopy: registration error {rb:.3} -> {ra:.3} m");
    let open = enhance(&agent::sim::finding::finding(11, 64, 0.0, 0.0).unwrap().bundle).unwrap();
    assert!(open.frame_agreement >= min && open.per_frame, "agreement {}", open.frame_agreement);
}

/// The drift is the one under which the frames agree best with each other, not the sharpest
/// integral: on these open-ground seeds the focus preferred a drift that left the error at
/// 0.54x (seed 27) or was refused by the halves (seed 30, kept at 1.00x).
#[test]
fn the_drift_makes_the_frames_agree() {
    for seed in [27, 30] {
        let (_, _, rb, ra) = case(seed, 64, 0.0, 0.0);
        assert!(ra <= rb / 2.0, "seed {seed}: registration error {rb:.3} -> {ra:.3} m");
    }
}

/// Under canopy the crowns' pixels are found by parallax and left out of the searches; on open
/// ground nothing is. Seed 17 under 600 trees/ha, whose halves disagreed with every pixel in
/// (the drone's poses kept, 0.90 m), is then corrected to under half; seed 28, which rose from
/// 0.96 to 1.84 m, falls.
#[test]
fn the_canopy_is_left_out_of_the_searches() {
    use ground::enhance::occluders::Class;
    let open = enhance(&agent::sim::finding::finding(11, 64, 0.0, 0.0).unwrap().bundle).unwrap();
    assert_eq!(open.occluders, None);
    for seed in [17, 28] {
        let (e, rb, ra) = enhanced_case(seed, 64, 600.0, 1.0);
        let o = e.occluders.unwrap_or_else(|| panic!("seed {seed}: no occluders found"));
        // The simulator's crowns are colder than its ground: 50-90 % of a frame's pixels.
        assert_eq!(o.class, Class::Coldest, "seed {seed}");
        assert!(o.share > 0.3 && o.share < 0.9, "seed {seed}: {:.2} of the pixels", o.share);
        assert!(o.score >= ground::enhance::occluders::MIN_CANOPY_SCORE);
        let corrected = if seed == 17 { ra <= rb / 2.0 } else { ra < rb };
        assert!(corrected, "seed {seed} under canopy: registration error {rb:.3} -> {ra:.3} m");
    }
}

/// The occluders are whichever class parallax puts in the crowns, not the coldest by rule: with
/// the crowns at 9 °C, 3 °C above the ground, seed 14 under 600 trees/ha finds them in the
/// middle class, between the ground and the person, and its error (0.73 m, the drone's poses
/// kept with every pixel in) falls to under half. Without the occluders it is kept.
#[test]
fn a_canopy_warmer_than_the_ground_is_the_middle_class() {
    use ground::enhance::occluders::Class;
    use ground::enhance::{Options, enhance_with};
    let warm = agent::sim::finding::Conditions { canopy_c: Some(9.0), ..Default::default() };
    let f = agent::sim::finding::finding_in(14, 64, 600.0, 1.0, &warm).unwrap();
    let pr = Problem::from_bundle(&f.bundle).unwrap();
    let before = f.registration_error(|i| f.flight[i].known_pose).unwrap();
    let e = enhance(&f.bundle).unwrap();
    assert_eq!(e.occluders.map(|o| o.class), Some(Class::Middle));
    let after = f.registration_error(|i| pr.pose(i, &e.corrections[i])).unwrap();
    assert!(after <= before / 2.0, "registration error {before:.3} -> {after:.3} m");
    let all = enhance_with(&f.bundle, &Options { occluders: false, ..Default::default() }).unwrap();
    assert!(all.occluders.is_none() && all.kept_drone_poses);
}

/// Under dense canopy a frame's correlation with the others is flat and many-peaked, and the
/// per-frame shifts' prior keeps them near where the drift put each frame: on seeds 24 and 48
/// under 600 trees/ha (96 x 96, the flight's crops; 48 was held out when the weight was chosen)
/// the per-frame stage raised the error without the prior (1.40x, 1.20x) and lowers it with it.
#[test]
fn the_per_frame_prior_keeps_canopy_fragments_from_raising_the_error() {
    use ground::enhance::{Options, enhance_with};
    for seed in [24, 48] {
        let f = agent::sim::finding::finding(seed, 96, 600.0, 1.0).unwrap();
        let pr = Problem::from_bundle(&f.bundle).unwrap();
        let before = f.registration_error(|i| f.flight[i].known_pose).unwrap();
        let error = |opt: &Options| {
            let e = enhance_with(&f.bundle, opt).unwrap();
            assert!(e.per_frame && !e.kept_drone_poses, "seed {seed}: the per-frame stage was not taken");
            f.registration_error(|i| pr.pose(i, &e.corrections[i])).unwrap()
        };
        let with = error(&Options::default());
        let without = error(&Options { shift_prior_per_m2: 0.0, ..Default::default() });
        assert!(
            with < before && without > before,
            "seed {seed}: {before:.3} m -> {with:.3} with, {without:.3} without"
        );
    }
}
