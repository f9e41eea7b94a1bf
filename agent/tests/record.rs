//! The rerun recording. Without the `rerun` feature (as CI builds) asking for one fails with
//! how to get it; with it (`cargo test -p aos-agent --features rerun --test record`), two
//! apertures of a search are written to an `.rrd` file the rerun viewer opens.

use agent::record::Recorder;

#[cfg(not(feature = "rerun"))]
#[test]
fn without_the_feature_it_says_how_to_get_it() {
    let dir = tempfile::tempdir().unwrap();
    let why = Recorder::to_file(&dir.path().join("m.rrd")).unwrap_err().to_string();
    assert!(why.contains("--features rerun"), "{why}");
    assert!(!dir.path().join("m.rrd").exists());
}

#[cfg(feature = "rerun")]
#[test]
fn apertures_go_into_an_rrd_file() {
    use agent::detect::Detection;
    use agent::integrate::Integral;
    use agent::mission::{Search, SearchConfig};
    use agent::preprocess::Frame;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.rrd");
    let rec = Recorder::to_file(&path).unwrap();
    let grid = proto::GridSpec::new(-45.0, -45.0, 30.0, 3, 3).unwrap();
    let search = Search::new(&proto::CellPriors::uniform(grid), SearchConfig::default());
    let frame = Frame { size: 64, data: (0..64 * 64).map(|i| 290.0 + (i % 64) as f32 * 0.1).collect() };
    let integral = Integral { size: 64, values: frame.data.clone(), count: vec![30; 64 * 64] };
    let boxes = [Detection { x: 10.0, y: 12.0, w: 8.0, h: 6.0, confidence: 0.4 }];
    let flown = [[0.0, 0.0, 35.0], [10.0, 0.0, 35.0], [20.0, 5.0, 35.0]];
    let mut sizes = Vec::new();
    for index in 1..=2 {
        let a = agent::record::Aperture {
            index,
            time_s: index as f64 * 30.0,
            centre_frame: Some(&frame),
            integral: Some(&integral),
            boxes: &boxes,
            path: &flown,
        };
        rec.aperture(&a, &search).unwrap();
        rec.flush().unwrap();
        sizes.push(std::fs::metadata(&path).unwrap().len());
    }
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(&bytes[..4], b"RRF2", "an rrd file");
    // Two 64 x 64 images per aperture at least.
    assert!(sizes[0] > 2 * 64 * 64 && sizes[1] > sizes[0] + 2 * 64 * 64, "{sizes:?}");
}
