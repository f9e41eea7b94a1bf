//! Integration against the authors: their onboard integral images of `aos-open-field`, and the
//! labelled persons of the F6 line. Skips loudly when `../shared/data` is absent.

use agent::integrate::{FocalSurface, pearson};
use agent::pose::Pinhole;
use agent::preprocess::{CameraModel, Normalise, Preprocessor};
use agent::replay::{Recording, VirtualChoice, surface_from_args};
use std::path::PathBuf;

fn data() -> Option<PathBuf> {
    let d = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data");
    if d.exists() {
        Some(d)
    } else {
        eprintln!("SKIPPED: ../shared/data is absent; the replay tests need the real flights");
        None
    }
}

fn authors_result(path: &std::path::Path) -> Vec<f32> {
    image::open(path).unwrap().to_luma32f().into_raw()
}

fn open_field_correlations(surface: &FocalSurface) -> Vec<(usize, f64)> {
    let d = data().unwrap();
    let of = d.join("aos-open-field");
    let pre = Preprocessor::new(CameraModel::HdmiGrabber, Pinhole { size: 512, f_factor: 0.79 }, Normalise::None);
    (45..=70)
        .map(|k| {
            let rec = Recording::load(&of.join("images"), &of.join(format!("poses/{k}.json")), &pre).unwrap();
            let (integral, _) = rec.integrate(0..rec.frames.len(), VirtualChoice::Centre, surface).unwrap();
            let theirs = authors_result(&of.join(format!("results/0_{}.png", k - 1)));
            let ours = integral.normalised();
            (k, pearson(&ours, &theirs, |i| integral.count[i] > 0))
        })
        .collect()
}

#[test]
fn open_field_matches_the_authors_onboard_integrals_on_a_plane() {
    if data().is_none() {
        return;
    }
    let r = open_field_correlations(&FocalSurface::Plane(280.0));
    eprintln!("plane z=-280: {r:?}");
    for (k, c) in &r {
        assert!(*c >= 0.98, "window {k}: Pearson {c:.4}");
    }
}

#[test]
fn open_field_matches_the_authors_onboard_integrals_on_the_dem() {
    let Some(d) = data() else { return };
    let surface = surface_from_args(None, Some(&d.join("aos-open-field/DEM/dem.tif")), None).unwrap();
    let r = open_field_correlations(&surface);
    eprintln!("DEM: {r:?}");
    // On the DEM the early windows match to 0.99+; from K = 62 the authors' results agree better
    // with the plane (0.98+) than with this DEM (down to 0.945 at K = 70): those onboard results
    // were not focused on this DEM, so only the median is held to 0.99 here.
    let mut c: Vec<f64> = r.iter().map(|(_, c)| *c).collect();
    c.sort_by(f64::total_cmp);
    assert!(c[c.len() / 2] >= 0.99, "median Pearson on the DEM {}", c[c.len() / 2]);
    assert!(r.iter().filter(|(k, _)| *k <= 61).all(|(_, c)| *c >= 0.99), "{r:?}");
}

/// Labelled person boxes of F6 line 1 in the 512x512 view (data README's mapping).
fn f6_boxes(d: &std::path::Path) -> Vec<(f64, f64, f64, f64)> {
    agent::replay::read_f6_labels(&d.join("cvlab-f6-line1/Labels/Label1.json"))
        .unwrap()
        .iter()
        .map(|b| (f64::from(b.x), f64::from(b.y), f64::from(b.x + b.w), f64::from(b.y + b.h)))
        .collect()
}

/// Contrast of a box: (mean inside - mean of a ring around it) / std of the ring.
fn box_contrast(img: &[f32], b: (f64, f64, f64, f64)) -> f64 {
    let (mut inside, mut ring) = (Vec::new(), Vec::new());
    let m = 12.0;
    for y in ((b.1 - m).max(0.0) as usize)..((b.3 + m).min(511.0) as usize) {
        for x in ((b.0 - m).max(0.0) as usize)..((b.2 + m).min(511.0) as usize) {
            let v = f64::from(img[y * 512 + x]);
            if !v.is_finite() {
                continue;
            }
            let (xf, yf) = (x as f64 + 0.5, y as f64 + 0.5);
            if xf >= b.0 && xf <= b.2 && yf >= b.1 && yf <= b.3 { inside.push(v) } else { ring.push(v) }
        }
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (mi, mr) = (mean(&inside), mean(&ring));
    let sd = (ring.iter().map(|v| (v - mr).powi(2)).sum::<f64>() / ring.len() as f64).sqrt();
    (mi - mr) / sd.max(1e-9)
}

/// Line 1 of flight F6 as the authors preprocess it (FLIR Vue Pro, mean-normalised).
fn f6_line1(d: &std::path::Path) -> Recording {
    let f6 = d.join("cvlab-f6-line1");
    let pre = Preprocessor::new(CameraModel::FlirVuePro, Pinhole::FLIR_VUE_PRO, Normalise::Mean);
    Recording::load(&f6.join("Images/1"), &f6.join("Poses/1.json"), &pre).unwrap()
}

#[test]
fn f6_persons_stand_out_in_the_integral_more_than_in_the_centre_frame() {
    let Some(d) = data() else { return };
    let rec = f6_line1(&d);
    assert_eq!(rec.frames.len(), 30);
    assert_eq!(rec.names[15], "20191108_104707.tiff", "the labelled centre frame");
    let (integral, _) = rec.integrate(0..30, VirtualChoice::Index(15), &FocalSurface::Plane(0.0)).unwrap();
    let (single, _) = rec.integrate(15..16, VirtualChoice::Index(0), &FocalSurface::Plane(0.0)).unwrap();
    let boxes = f6_boxes(&d);
    assert_eq!(boxes.len(), 10);
    let mut ratios: Vec<f64> =
        boxes.iter().map(|b| box_contrast(&integral.values, *b) / box_contrast(&single.values, *b).max(0.05)).collect();
    let integral_c: Vec<f64> = boxes.iter().map(|b| box_contrast(&integral.values, *b)).collect();
    let single_c: Vec<f64> = boxes.iter().map(|b| box_contrast(&single.values, *b)).collect();
    eprintln!("contrast integral {integral_c:.2?}\ncontrast single   {single_c:.2?}\nratios {ratios:.2?}");
    ratios.sort_by(f64::total_cmp);
    let median = ratios[5];
    eprintln!("median contrast ratio integral / centre frame: {median:.2}");
    assert!(median >= 4.0, "median ratio {median} (measured 8.5 when written)");
    assert!(integral_c.iter().all(|c| *c > 1.5), "every person stands out in the integral: {integral_c:?}");
}

#[test]
fn f0_layout_with_string_numbers_and_png_frames_replays() {
    let Some(d) = data() else { return };
    let f0 = d.join("aos-f0-first30");
    let pre = Preprocessor::new(CameraModel::Undistorted, Pinhole::FLIR_VUE_PRO, Normalise::Mean);
    // The pose file names .tiff frames that exist as .png, with numbers written as strings.
    let rec = Recording::load(&f0.join("images_ldr"), &f0.join("poses/poses_first30.json"), &pre).unwrap();
    assert_eq!(rec.frames.len(), 30);
    assert!(rec.poses.iter().all(|p| p.position().z > 20.0), "cameras above the ground plane");
    let (integral, report) = rec.integrate(0..30, VirtualChoice::Centre, &FocalSurface::Plane(0.0)).unwrap();
    assert_eq!(report.virtual_image, rec.names[14]);
    assert!(integral.valid_fraction() > 0.9, "{}", integral.valid_fraction());
    assert!(integral.count.iter().any(|c| *c >= 20), "most frames overlap the centre view");
}

#[test]
fn f6_windows_integrated_incrementally_match_the_direct_method() {
    let Some(d) = data() else { return };
    let rec = f6_line1(&d);
    let surface = FocalSurface::Plane(0.0);
    let mut seen = Vec::new();
    rec.integrate_sliding(10, VirtualChoice::Centre, &surface, |slid, report| {
        let (direct, want) = rec.integrate(report.window - 10..report.window, VirtualChoice::Centre, &surface)?;
        assert_eq!((report.frames, &report.virtual_image), (10, &want.virtual_image));
        let r = pearson(&slid.values, &direct.values, |i| slid.count[i] > 0 && direct.count[i] > 0);
        seen.push((report.window, r, report.valid_fraction - want.valid_fraction));
        Ok(())
    })
    .unwrap();
    eprintln!("window, correlation, valid fraction sliding - direct: {seen:.5?}");
    assert_eq!(seen.iter().map(|s| s.0).collect::<Vec<_>>(), (10..=30).collect::<Vec<_>>());
    // Measured 0.9997-0.9998 when written; the direct windows one frame off (same virtual
    // camera) correlate only 0.988-0.995 with these, so a window that slid wrong fails.
    assert!(seen.iter().all(|s| s.1 > 0.999 && s.2.abs() < 0.005), "{seen:.5?}");
}
