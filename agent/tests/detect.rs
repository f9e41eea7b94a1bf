//! The shipped detector through ONNX Runtime: on simulated integrals (persons found where the
//! labels are), on the real F6 line (the target: >= 9 of 10 persons at 10 % with at most
//! one false positive; skips loudly without `../shared/data`), the CLI's error without ONNX
//! Runtime, and the training set's determinism and resumption.

use agent::dataset::{DatasetConfig, build, read_manifest};
use agent::detect::{DetectorConfig, OrtDetector, default_model};
use agent::eval::{on_dataset, on_f6, score};
use std::path::PathBuf;

fn data() -> Option<PathBuf> {
    let d = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data");
    if d.join("cvlab-f6-line1").is_dir() {
        Some(d)
    } else {
        eprintln!("SKIPPED: ../shared/data/cvlab-f6-line1 is absent; the real-data detector test did not run");
        None
    }
}

fn detector() -> OrtDetector {
    OrtDetector::load(DetectorConfig::default())
        .expect("the shipped model loads (run scripts/setup.sh for ONNX Runtime)")
}

#[test]
fn shipped_model_finds_the_real_f6_persons() {
    let Some(d) = data() else { return };
    let mut det = detector();
    let images = on_f6(&d.join("cvlab-f6-line1"), 1, &[30], &mut det, None, None).unwrap();
    let s = score(&images.iter().collect::<Vec<_>>(), 0.10);
    eprintln!("F6 line 1, N = 30: {s:?}");
    assert_eq!(s.persons, 10);
    assert!(s.tp >= 9 && s.fp <= 1, "found {} of 10 with {} false positives at 10 %", s.tp, s.fp);
    // With an assumed scale (F6 does not give it): the peak channel and the thermal signature
    // check, as well.
    let shipped = agent::signature::SignatureModel::shipped();
    let images = on_f6(&d.join("cvlab-f6-line1"), 1, &[30], &mut det, Some(8.0), Some(&shipped)).unwrap();
    let c = score(&images.iter().collect::<Vec<_>>(), 0.10);
    eprintln!("F6 line 1, N = 30, signature check at 8 counts/K: {c:?}");
    assert!(c.tp >= 9 && c.fp <= 1, "with the check: {} of 10 with {} false positives", c.tp, c.fp);
}

#[test]
fn simulated_set_is_deterministic_resumable_and_the_model_finds_its_persons() {
    let cfg = DatasetConfig {
        seed: 77,
        scenes: 2,
        windows: vec![1, 30],
        samples_per_scene: 0,
        augment: false,
        relabel: false,
        distractors: 1.0,
        groups: 0.0,
    };
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    let ma = build(&cfg, a.path(), &|_| {}).unwrap();
    build(&cfg, b.path(), &|_| {}).unwrap();
    assert_eq!(ma.samples.len(), 4);
    for s in &ma.samples {
        let (x, y) = (std::fs::read(a.path().join(&s.image)).unwrap(), std::fs::read(b.path().join(&s.image)).unwrap());
        assert!(x == y, "{} differs between two runs with one seed", s.image);
        let labels = std::fs::read_to_string(a.path().join(&s.label)).unwrap();
        assert_eq!(labels.lines().count(), s.persons.len());
        // The counts for the support rule: how many of the window's frames saw each pixel.
        let counts = image::open(a.path().join(s.counts.as_ref().expect("counts kept"))).unwrap().into_luma8();
        assert_eq!(counts.dimensions(), (512, 512));
        let max = *counts.as_raw().iter().max().unwrap();
        assert!(usize::from(max) == s.frames, "{}: {max} frames at most, window of {}", s.image, s.frames);
        // The peak image for the signature check: valid exactly where the counts are, and
        // warmer than the frames' means somewhere.
        let (size, kelvin) = agent::dataset::read_peaks(&a.path().join(s.peaks.as_ref().expect("peaks kept"))).unwrap();
        assert_eq!(size, 512);
        assert!(kelvin.iter().zip(counts.as_raw()).all(|(k, c)| k.is_finite() == (*c > 0)), "{}", s.image);
        assert!(kelvin.iter().any(|k| *k > 1.0), "{}: no pixel warmer than its frame's mean", s.image);
    }
    // Resume: a scene whose record is gone is rebuilt identically, the other is kept.
    let first = a.path().join("scenes/s00000.json");
    let kept = std::fs::read(&first).unwrap();
    std::fs::remove_file(&first).unwrap();
    std::fs::remove_file(a.path().join(&ma.samples[0].image)).unwrap();
    let resumed = std::sync::atomic::AtomicUsize::new(0);
    build(&cfg, a.path(), &|done| {
        if done {
            resumed.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        }
    })
    .unwrap();
    assert_eq!(resumed.into_inner(), 1);
    assert_eq!(std::fs::read(&first).unwrap(), kept);
    assert_eq!(
        std::fs::read(a.path().join(&ma.samples[0].image)).unwrap(),
        std::fs::read(b.path().join(&ma.samples[0].image)).unwrap()
    );
    assert_eq!(read_manifest(a.path()).unwrap().samples.len(), 4);
    // Resuming with other draws would mix two kinds of scene: refused, nothing rewritten.
    let record = std::fs::read(a.path().join("set.json")).unwrap();
    for other in [
        DatasetConfig { seed: 78, ..cfg.clone() },
        DatasetConfig { distractors: 2.0, ..cfg.clone() },
        DatasetConfig { groups: 0.4, ..cfg.clone() },
        DatasetConfig { windows: vec![1, 20], ..cfg.clone() },
    ] {
        let e = build(&other, a.path(), &|_| panic!("no scene may be built")).unwrap_err().to_string();
        assert!(e.contains("resuming would mix"), "{e}");
    }
    assert_eq!(std::fs::read(a.path().join("set.json")).unwrap(), record);
    // More scenes of the same draws extend a set.
    assert_eq!(build(&DatasetConfig { scenes: 3, ..cfg.clone() }, b.path(), &|_| {}).unwrap().samples.len(), 6);
    // The distractors in view are placed as the persons are, inside the image.
    let placed: Vec<_> = ma.samples.iter().flat_map(|s| &s.distractors).collect();
    let kinds: std::collections::HashSet<_> = placed.iter().map(|d| d.kind).collect();
    assert!(kinds.len() >= 2, "the scenes' distractors in view: {placed:?}");
    for d in &placed {
        assert!(
            d.w > 0.0 && d.h > 0.0 && d.x >= 0.0 && d.y >= 0.0 && d.x + d.w <= 512.0 && d.y + d.h <= 512.0,
            "{d:?}"
        );
    }

    // The shipped model on these (unseen) scenes: at N = 30 it finds most labelled persons.
    let mut det = detector();
    let images = on_dataset(a.path(), &mut det, 0.0, None, true).unwrap();
    let n30: Vec<_> = images.iter().filter(|i| i.frames == 30).collect();
    let s = score(&n30, 0.10);
    eprintln!("simulated N = 30: {s:?}");
    assert!(s.persons > 0, "the seed should place persons in view");
    assert!(s.tp * 2 >= s.persons, "found {} of {} persons", s.tp, s.persons);
    assert!(images.iter().any(|i| !i.distractors.is_empty()), "eval carries the distractors");
    // With the thermal signature check: confidences rescored, persons still found.
    let shipped = agent::signature::SignatureModel::shipped();
    let checked = on_dataset(a.path(), &mut det, 0.0, Some(&shipped), true).unwrap();
    let c = score(&checked.iter().filter(|i| i.frames == 30).collect::<Vec<_>>(), 0.10);
    eprintln!("simulated N = 30 with the signature check: {c:?}");
    assert!(c.tp * 2 >= c.persons, "with the check found {} of {} persons", c.tp, c.persons);
    let conf = |e: &[agent::eval::Evaluated]| e.iter().flat_map(|i| i.found.iter().map(|d| d.confidence)).sum::<f32>();
    assert!((conf(&checked) - conf(&images)).abs() > 1e-3, "the check changed no confidence");
    // What `models/check.py` trains the check's shape term on: a header, then one line per
    // sample with every detection the check saw, labelled and measured.
    let dump = a.path().join("dump.jsonl");
    let n = agent::eval::dump_detections(a.path(), &mut det, 0.0, &shipped, &dump).unwrap();
    let text = std::fs::read_to_string(&dump).unwrap();
    let lines: Vec<serde_json::Value> = text.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let columns = lines[0]["columns"].as_array().unwrap();
    assert_eq!(columns.len(), 7 + agent::signature::SHAPE_INPUTS.len());
    assert_eq!(lines[0]["model"]["w_conf"], serde_json::json!(shipped.w_conf));
    assert_eq!(lines.len(), 1 + ma.samples.len());
    let rows: Vec<&serde_json::Value> = lines[1..].iter().flat_map(|l| l["dets"].as_array().unwrap()).collect();
    assert_eq!(rows.len(), n);
    assert!(rows.iter().all(|r| r.as_array().unwrap().len() == columns.len()));
    let persons = rows.iter().filter(|r| r[5] == serde_json::json!(1.0)).count();
    assert!(persons > 0 && persons < n, "{persons} of {n} detections on persons");
    // The logit of the linear part, where the box could be measured, and a sensible shape.
    assert!(rows.iter().any(|r| r[6].is_f64() && r[14].as_f64().is_some_and(|e| e >= 1.0)));
    // The shipped model takes the peak image as its second channel; without it (a camera of
    // unknown scale) it still finds persons, from the integral alone.
    use agent::detect::Detector;
    assert!(det.takes_peak(), "the shipped model has the peak channel");
    let blind = on_dataset(a.path(), &mut det, 0.0, None, false).unwrap();
    let b = score(&blind.iter().filter(|i| i.frames == 30).collect::<Vec<_>>(), 0.10);
    eprintln!("simulated N = 30 without the peak channel: {b:?}");
    assert!(b.tp * 2 >= b.persons, "without the peak channel found {} of {} persons", b.tp, b.persons);
    assert!((conf(&blind) - conf(&images)).abs() > 1e-3, "the peak channel changed no confidence");
}

#[test]
fn cli_names_the_missing_onnx_runtime_and_the_fix() {
    let f6 = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/cvlab-f6-line1");
    let out = tempfile::tempdir().unwrap();
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_aos-agent"))
        .args(["eval", "--f6"])
        .arg(&f6)
        .env("ORT_DYLIB_PATH", "/nonexistent/libonnxruntime.so")
        .current_dir(out.path())
        .output()
        .unwrap();
    assert_eq!(run.status.code(), Some(2));
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(err.contains("ORT_DYLIB_PATH") && err.contains("onnxruntime"), "{err}");
    // And a missing model is named too.
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_aos-agent"))
        .args(["eval", "--f6"])
        .arg(&f6)
        .args(["--model", "/nonexistent/model.onnx"])
        .output()
        .unwrap();
    assert_eq!(run.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&run.stderr).contains("/nonexistent/model.onnx"));
    assert!(default_model().is_file(), "the shipped model is committed at {}", default_model().display());
}
