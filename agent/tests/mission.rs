//! The mission loop end to end on 127.0.0.1: the agent's planner, autopilot link, camera,
//! integrator and detector against the simulated MAVLink vehicle; failsafes mid-mission; the
//! whole simulated search with the shipped detector; `fly` and `sim vehicle` as processes.

mod common;

use agent::autopilot::{Autopilot, AutopilotConfig, Capture};
use agent::camera::Camera;
use agent::detect::{Detection, Detector};
use agent::fly::{FlightSetup, run};
use agent::integrate::FocalSurface;
use agent::mission::{Search, SearchConfig, StopReason};
use agent::pose::Pinhole;
use agent::preprocess::Frame;
use agent::sim::vehicle::{SimVehicle, VehicleConfig};
use proto::MissionCommand;
use proto::geo::{MissionFrame, Wgs84};
use proto::grid::{CellPriors, GridSpec};
use proto::wire::{FlightMode, Message};
use std::time::Duration;

const ORIGIN: Wgs84 = Wgs84 { lat_deg: 48.3328, lon_deg: 14.3302, alt_m: 300.0 };

/// A camera that returns flat frames: the loop's control flow without rendering.
struct FlatCamera;

impl Camera for FlatCamera {
    fn frame(&mut self, _c: &Capture) -> anyhow::Result<Frame> {
        Ok(Frame { size: 64, data: vec![0.0; 64 * 64] })
    }
    fn pinhole(&self) -> Pinhole {
        Pinhole { size: 64, f_factor: 0.95 }
    }
}

/// Sees a "person" at the centre of every integral, at the given confidence.
struct FixedDetector(f32);

impl Detector for FixedDetector {
    fn detect(&mut self, _image: &[f32], size: u32, min: f32) -> anyhow::Result<Vec<Detection>> {
        let c = size as f32 / 2.0;
        Ok(if self.0 >= min {
            vec![Detection { x: c - 4.0, y: c - 6.0, w: 8.0, h: 12.0, confidence: self.0 }]
        } else {
            vec![]
        })
    }
}

/// A [`FlatCamera`] that knows its scale, as a radiometric camera does.
struct ScaledCamera;

impl Camera for ScaledCamera {
    fn frame(&mut self, c: &Capture) -> anyhow::Result<Frame> {
        // A warm patch at the centre, so the peak channel has something above the scene.
        let mut f = FlatCamera.frame(c)?;
        for r in 28..36 {
            f.data[r * 64 + 28..r * 64 + 36].fill(80.0);
        }
        Ok(f)
    }
    fn pinhole(&self) -> Pinhole {
        FlatCamera.pinhole()
    }
    fn counts_per_k(&self) -> Option<f32> {
        Some(8.0)
    }
}

/// A [`ScaledCamera`] that knows its level too (or says it does not), as a camera radiometric
/// in absolute terms does.
struct LevelledCamera(Option<f32>);

impl Camera for LevelledCamera {
    fn frame(&mut self, c: &Capture) -> anyhow::Result<Frame> {
        ScaledCamera.frame(c)
    }
    fn pinhole(&self) -> Pinhole {
        ScaledCamera.pinhole()
    }
    fn counts_per_k(&self) -> Option<f32> {
        ScaledCamera.counts_per_k()
    }
    fn level_c(&self, _: &Capture) -> Option<f32> {
        self.0
    }
}

/// A two-channel detector that sees nothing and keeps, per call, the largest value of the
/// peak channel it was given (None: none given).
#[derive(Default)]
struct PeakProbe(Vec<Option<f32>>);

impl Detector for PeakProbe {
    fn detect(&mut self, image: &[f32], size: u32, min: f32) -> anyhow::Result<Vec<Detection>> {
        self.detect_with_peak(image, None, size, min)
    }
    fn detect_with_peak(
        &mut self,
        _: &[f32],
        peak: Option<&[f32]>,
        size: u32,
        _: f32,
    ) -> anyhow::Result<Vec<Detection>> {
        if let Some(p) = peak {
            anyhow::ensure!(p.len() == (size * size) as usize, "peak channel of {} values", p.len());
        }
        self.0.push(peak.map(|p| p.iter().copied().fold(f32::MIN, f32::max)));
        Ok(vec![])
    }
    fn takes_peak(&self) -> bool {
        true
    }
}

fn flight(cols: u16, speed: f64) -> (SimVehicle, Autopilot, FlightSetup, Search) {
    flight_with(cols, speed, 1800.0)
}

fn flight_with(cols: u16, speed: f64, endurance_s: f64) -> (SimVehicle, Autopilot, FlightSetup, Search) {
    let mut v = VehicleConfig::new(ORIGIN, [-5.0, -5.0, 35.0]);
    v.speed = speed;
    v.endurance_s = endurance_s;
    flight_of(v, cols)
}

/// A search of one row of `cols` cells from (0, 0) with the vehicle `v`.
fn flight_of(v: VehicleConfig, cols: u16) -> (SimVehicle, Autopilot, FlightSetup, Search) {
    let grid = GridSpec::new(0.0, 0.0, 30.0, 1, cols).unwrap();
    let v = SimVehicle::spawn(v, "127.0.0.1:0").unwrap();
    let mut cfg = AutopilotConfig::new(&format!("udpout:{}", v.addr));
    cfg.heartbeat_timeout = Duration::from_millis(1500);
    let ap = Autopilot::connect(cfg).unwrap();
    let mut setup = FlightSetup::new(MissionFrame::new(ORIGIN), FocalSurface::Plane(0.0));
    setup.yield_timeout = Duration::from_secs(2);
    let search =
        Search::new(&CellPriors::uniform(grid), SearchConfig { stop_after_confirmed: 0, ..Default::default() });
    (v, ap, setup, search)
}

#[test]
fn the_loop_scans_every_cell_and_reports() {
    let (v, ap, mut setup, mut search) = flight(2, 40.0);
    // Statuses at events only here; those between them are the next test's.
    setup.status_every_s = None;
    let mut messages = Vec::new();
    let log = run(
        &ap,
        &mut FlatCamera,
        &mut FixedDetector(0.0),
        &mut search,
        &setup,
        &mut |m| {
            messages.push(m);
            Ok(())
        },
        &mut |_, _| {},
    )
    .unwrap();
    assert_eq!(log.stop, Some(StopReason::Covered));
    assert_eq!(log.windows.len(), 2);
    // 30 frames per 30 m scan, one per metre, each with the pose CAMERA_IMAGE_CAPTURED gave.
    assert!(
        log.windows.iter().all(|w| w.frames == 30),
        "{:?}",
        log.windows.iter().map(|w| w.frames).collect::<Vec<_>>()
    );
    assert_eq!(v.captures.lock().unwrap().len(), 60);
    // Two scans of 30 m at 1 m/s, 21 m of transit there and 68 m home; the GPS path adds the
    // gust corrections.
    let truth = v.truth.lock().unwrap().distance_m;
    assert!((145.0..195.0).contains(&log.distance_m), "{} m (truth {truth} m)", log.distance_m);
    let home = v.truth.lock().unwrap().position;
    // Home is where GPS said the start was: the simulated GPS bias (1 m per axis, 1 sigma) plus
    // the 1 m arrival radius.
    assert!((home[0] + 5.0).hypot(home[1] + 5.0) < 4.5, "returned to the start: {home:?}");
    assert!((log.distance_m - truth).abs() < 0.25 * truth, "{} m (truth {truth} m)", log.distance_m);
    // And 35 s of landing at 1 m/s.
    assert!((95.0..165.0).contains(&log.time_s), "{} s", log.time_s);
    // Per aperture: the plan (in transit to the cell), the scan's start and its report; then
    // why the search ended, the flight home and its end. No detections.
    assert_eq!(messages.len(), 9);
    let ended = messages.iter().position(|m| matches!(m, proto::wire::Message::Ended(_)));
    assert_eq!(ended, Some(6), "the end's reason, once, before the flight home");
    let proto::wire::Message::Ended(e) = &messages[6] else { unreachable!() };
    assert_eq!(e.reason, StopReason::Covered);
    assert!(
        matches!(&messages[7], proto::wire::Message::Status(s) if s.mode == proto::wire::FlightMode::ReturnHome && s.time_ds >= e.time_ds)
    );
    assert!(
        messages.iter().enumerate().all(|(i, m)| i == 6 || matches!(m, proto::wire::Message::Status(_))),
        "no detections, only status"
    );
    let cells: Vec<(proto::wire::FlightMode, u16)> = messages
        .iter()
        .filter_map(|m| if let proto::wire::Message::Status(s) = m { Some((s.mode, s.cell)) } else { None })
        .collect();
    assert_eq!(cells[0].0, proto::wire::FlightMode::Transit);
    assert_eq!(cells[0].1, log.windows[0].cell.unwrap(), "the transit status names the cell flown to");
    assert_eq!(cells[1], (proto::wire::FlightMode::Scanning, cells[0].1), "then its scan begins");
}

/// The statuses a flight of flat frames and no detections sends.
fn statuses_of(ap: &Autopilot, setup: &FlightSetup, search: &mut Search) -> Vec<proto::wire::Status> {
    let mut statuses = Vec::new();
    let mut emit = |m: Message| {
        if let Message::Status(s) = m {
            statuses.push(s);
        }
        Ok(())
    };
    run(ap, &mut FlatCamera, &mut FixedDetector(0.0), search, setup, &mut emit, &mut |_, _| {}).unwrap();
    statuses
}

/// Between events the status goes out every `status_every_s` of mission time, so the team's
/// map follows the drone through transits, scans and the flight home: before, it showed the
/// drone where the flight home began until it landed, the last contact growing old.
#[test]
fn statuses_follow_the_drone_between_events() {
    let (_v, ap, setup, mut search) = flight(2, 40.0);
    assert_eq!(setup.status_every_s, Some(agent::fly::STATUS_EVERY_S));
    let statuses = statuses_of(&ap, &setup, &mut search);
    let times: Vec<f64> = statuses.iter().map(|s| f64::from(s.time_ds) / 10.0).collect();
    let gaps: Vec<f64> = times.windows(2).map(|w| w[1] - w[0]).collect();
    // One fix late at most (the simulated GPS gives 10 a second), and the time an aperture's
    // integral takes at 40x.
    let worst = gaps.iter().copied().fold(0.0, f64::max);
    assert!(worst <= agent::fly::STATUS_EVERY_S + 2.0, "a gap of {worst:.1} s: {times:?}");
    let home: Vec<f64> = statuses
        .iter()
        .filter(|s| s.mode == FlightMode::ReturnHome)
        .map(|s| (f64::from(s.east_dm) / 10.0 + 5.0).hypot(f64::from(s.north_dm) / 10.0 + 5.0))
        .collect();
    // 68 m home at 3 m/s: the flight home's start, then every 10 s on the way.
    assert!(home.len() >= 3, "{home:?}");
    let (far, over): (Vec<f64>, Vec<f64>) = home.iter().partition(|d| **d > 5.0);
    assert!(far.windows(2).all(|w| w[1] < w[0] - 10.0), "nearer home with each: {home:?}");
    // Then the 35 s of the landing over home.
    assert!(over.len() >= 3, "{home:?}");
    assert_eq!(statuses.last().unwrap().mode, FlightMode::Landed);
}

/// The operator's orders are obeyed at once: the drone stops where it is, the flight's hook
/// obeys them, and the search plans again from there. Here they come as the transit to the
/// second cell begins, or as its scan begins. A pause (resumed at once) loses no cell, not even
/// the lawnmower's turn, and a scan it broke off is flown again whole; a return home flies no
/// further scan; priors do not break off a scan.
#[test]
fn orders_are_obeyed_at_once() {
    use agent::uplink::{Order, Waiting};
    use std::sync::{Arc, Mutex};
    let pause = Order::Command(MissionCommand::Pause);
    let home = Order::Command(MissionCommand::ReturnHome);
    let grid = GridSpec::new(0.0, 0.0, 30.0, 1, 3).unwrap();
    let priors = Order::Priors(CellPriors::uniform(grid));
    for (order, in_scan) in [(&pause, false), (&home, false), (&pause, true), (&home, true), (&priors, true)] {
        let (v, ap, mut setup, _) = flight(3, 40.0);
        let cfg = SearchConfig { mode: agent::plan::Mode::Predefined, stop_after_confirmed: 0, ..Default::default() };
        let mut search = Search::new(&CellPriors::uniform(grid), cfg);
        // The order that waits on the link, if one does, and how often the flight loop has
        // asked since it came: it is seen only a few seconds of fixes later (4 s in transit, 8
        // s in a scan, at 10 a second), as from over a link, mid-leg.
        let link: Arc<Mutex<(Vec<Order>, usize)>> = Arc::default();
        let l = link.clone();
        let late = if in_scan { 80 } else { 40 };
        setup.orders_waiting = Some(agent::fly::OrdersWaiting(Arc::new(move || {
            let mut l = l.lock().unwrap();
            l.1 += 1;
            if l.1 > late { Waiting::of(&l.0) } else { Waiting::Nothing }
        })));
        let (mut sent, mut scans) = (false, 0);
        let last = std::cell::Cell::new([0.0f64; 2]);
        let mut emit = |m: Message| {
            if let Message::Status(s) = &m {
                last.set([f64::from(s.east_dm) / 10.0, f64::from(s.north_dm) / 10.0]);
                if s.mode == FlightMode::Scanning && s.cell == 1 {
                    scans += 1;
                    if in_scan && !sent && scans == 1 {
                        *link.lock().unwrap() = (vec![order.clone()], 0);
                        sent = true;
                    }
                }
            }
            Ok(())
        };
        // (apertures flown, distance flown, from the last status to where the drone is) at
        // each call of the hook.
        let mut calls: Vec<(usize, f64, f64)> = Vec::new();
        let mut hook = |s: &mut Search, l: &agent::fly::FlightLog| {
            let truth = v.truth.lock().unwrap().position;
            let [e, n] = last.get();
            calls.push((l.windows.len(), l.distance_m, (truth[0] - e).hypot(truth[1] - n)));
            for o in std::mem::take(&mut link.lock().unwrap().0) {
                agent::uplink::obey(s, &o);
            }
            if !in_scan && l.windows.len() == 1 && calls.len() == 1 {
                *link.lock().unwrap() = (vec![order.clone()], 0);
            }
        };
        let log =
            run(&ap, &mut FlatCamera, &mut FixedDetector(0.0), &mut search, &setup, &mut emit, &mut hook).unwrap();
        let case = format!("{order:?} in {}", if in_scan { "a scan" } else { "transit" });
        let cells: Vec<Option<u16>> = log.windows.iter().map(|w| w.cell).collect();
        let frames: Vec<usize> = log.windows.iter().map(|w| w.frames).collect();
        if order == &priors {
            assert_eq!(calls[1].0, 2, "{case}: obeyed after the scan: {calls:?}");
            assert_eq!((cells[1], frames[1]), (Some(1), 30), "{case}: the scan flown whole");
            continue;
        }
        assert_eq!(calls[1].0, 1, "{case}: obeyed before the second aperture's end: {calls:?}");
        let flown = calls[1].1 - calls[0].1;
        // Short of the leg's end: the 21 m transit to the scan's start, or the 30 m scan.
        let short_of = if in_scan { 21.0 + 30.0 } else { 21.0 };
        assert!(flown < short_of - 5.0, "{case}: {flown:.1} m flown before the orders were obeyed");
        // A status from where it stopped (the GPS bias, 1 m per axis, and braking apart).
        assert!(calls[1].2 < 4.0, "{case}: the last status {:.1} m from the drone", calls[1].2);
        if order == &pause {
            assert_eq!(cells, [Some(0), Some(1), Some(2)], "{case}: every cell, in the lawnmower's order");
            assert_eq!(frames, [30, 30, 30], "{case}: the scan broken off is flown again whole");
            assert_eq!(log.stop, Some(StopReason::Covered), "{case}");
        } else {
            assert_eq!(cells, [Some(0)], "{case}: no scan after the order");
            assert_eq!(log.stop, Some(StopReason::Operator), "{case}");
        }
    }
}

#[test]
fn a_two_channel_detector_gets_the_peak_channel_where_the_camera_knows_its_scale() {
    for (scaled, signature) in [(true, true), (true, false), (false, true)] {
        let (_v, ap, mut setup, mut search) = flight(1, 40.0);
        if !signature {
            (setup.signature, setup.signature_absolute) = (None, None);
        }
        let mut probe = PeakProbe::default();
        let camera: &mut dyn Camera = if scaled { &mut ScaledCamera } else { &mut FlatCamera };
        run(&ap, camera, &mut probe, &mut search, &setup, &mut |_| Ok(()), &mut |_, _| {}).unwrap();
        assert!(!probe.0.is_empty(), "no window was detected in");
        for got in &probe.0 {
            match (scaled, got) {
                // 80 counts at 8 counts/K is 10 K above a scene at 0 K: 0.5 in the
                // channel's units (its scale, 20 K).
                (true, Some(max)) => assert!((0.45..=0.5001).contains(max), "peak channel max {max}"),
                (false, None) => {}
                _ => panic!("scaled camera {scaled}, signature check {signature}: peak channel {got:?}"),
            }
        }
    }
}

#[test]
fn the_check_takes_the_absolute_term_where_the_camera_gives_its_level() {
    // The confidence flight gives the same warm patch (10 K above the scene) seen by a camera
    // of `level`, with or without the absolute model in the setup. The checks' linear parts
    // only: their shape terms read where each box lies on the patch, which the flight's timing
    // moves by a pixel between runs.
    let confidence = |level: Option<f32>, absolute: bool| {
        let (_v, ap, mut setup, mut search) = flight(1, 40.0);
        for m in [&mut setup.signature, &mut setup.signature_absolute].into_iter().flatten() {
            m.shape = None;
        }
        if !absolute {
            setup.signature_absolute = None;
        }
        let camera = &mut LevelledCamera(level);
        let log =
            run(&ap, camera, &mut FixedDetector(0.5), &mut search, &setup, &mut |_| Ok(()), &mut |_, _| {}).unwrap();
        let c: Vec<f32> =
            log.windows.iter().flat_map(|w| w.detections.iter().map(|d| d.image_box.confidence)).collect();
        assert!(!c.is_empty(), "level {level:?}: no detection");
        assert!(c.iter().all(|x| (x - c[0]).abs() < 1e-6), "level {level:?}: {c:?}");
        c[0]
    };
    // At -15 °C and at +15 °C: a person's warmth only in the second. Without a level the
    // check has only the contrast.
    let (none, cold, warm) = (confidence(None, true), confidence(Some(-15.0), true), confidence(Some(15.0), true));
    assert!(warm > cold + 0.2, "cold {cold}, warm {warm}");
    assert!((none - cold).abs() > 1e-3 && (none - warm).abs() > 1e-3, "{none} {cold} {warm}");
    // Where the setup has no absolute model, the level changes nothing.
    assert!((confidence(Some(15.0), false) - none).abs() < 1e-6);
}

#[test]
fn weak_detections_are_resampled_and_confirmed() {
    // The fixed detector sees 30 % at the integral's centre every time: each scan's look is a
    // candidate in its cell, the orthogonal re-sample holds it, so it is confirmed.
    let (_v, ap, setup, mut search) = flight(1, 40.0);
    let mut alerts = Vec::new();
    let log = run(
        &ap,
        &mut FlatCamera,
        &mut FixedDetector(0.3),
        &mut search,
        &setup,
        &mut |m| {
            if let proto::wire::Message::Alert(a) = m {
                alerts.push(a);
            }
            Ok(())
        },
        &mut |_, _| {},
    )
    .unwrap();
    assert_eq!(log.windows.len(), 2, "a scan and its re-sample");
    assert!(log.windows[1].resample);
    assert_ne!(log.windows[0].axis, log.windows[1].axis, "orthogonal");
    assert_eq!(search.candidates.len(), 1);
    assert_eq!(search.candidates[0].state, proto::wire::Verdict::Confirmed);
    assert_eq!(alerts.len(), 2);
    assert_eq!((alerts[0].sample, alerts[0].verdict), (0, proto::wire::Verdict::Candidate));
    assert_eq!((alerts[1].sample, alerts[1].verdict), (1, proto::wire::Verdict::Confirmed));
}

#[test]
fn pilot_takeover_yields_then_ends_the_flight() {
    let (v, ap, setup, mut search) = flight(3, 40.0);
    let faults = v.faults.clone();
    let log = run(&ap, &mut FlatCamera, &mut FixedDetector(0.0), &mut search, &setup, &mut |_| Ok(()), &mut |_, l| {
        if l.windows.len() == 1 {
            faults.lock().unwrap().pilot_mode = Some(5); // LOITER
        }
    })
    .unwrap();
    assert_eq!(log.stop, Some(StopReason::PilotTookOver));
    assert_eq!(log.windows.len(), 1);
    // The vehicle held position: nothing moved it after the pilot took over.
    assert!(v.truth.lock().unwrap().velocity.iter().all(|x| x.abs() < 0.2));
}

#[test]
fn pilot_takeover_then_release_resumes() {
    let (v, ap, setup, mut search) = flight(2, 40.0);
    let faults = v.faults.clone();
    let t = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(800));
        faults.lock().unwrap().pilot_mode = Some(5);
        std::thread::sleep(Duration::from_millis(700));
        faults.lock().unwrap().pilot_mode = None;
    });
    let log = run(&ap, &mut FlatCamera, &mut FixedDetector(0.0), &mut search, &setup, &mut |_| Ok(()), &mut |_, _| {})
        .unwrap();
    t.join().unwrap();
    assert_eq!(log.stop, Some(StopReason::Covered), "resumed after the pilot gave it back");
}

#[test]
fn lost_heartbeat_ends_the_flight() {
    let (v, ap, setup, mut search) = flight(3, 40.0);
    let faults = v.faults.clone();
    let log = run(&ap, &mut FlatCamera, &mut FixedDetector(0.0), &mut search, &setup, &mut |_| Ok(()), &mut |_, l| {
        if l.windows.len() == 1 {
            faults.lock().unwrap().silent = true;
        }
    })
    .unwrap();
    assert_eq!(log.stop, Some(StopReason::AutopilotLost));
    assert_eq!(log.windows.len(), 1);
}

#[test]
fn low_battery_ends_the_search_and_flies_home() {
    // 120 s of battery: the 20 % reserve is reached during the second scan.
    let (v, ap, setup, mut search) = flight_with(4, 40.0, 120.0);
    let log = run(&ap, &mut FlatCamera, &mut FixedDetector(0.0), &mut search, &setup, &mut |_| Ok(()), &mut |_, _| {})
        .unwrap();
    assert_eq!(log.stop, Some(StopReason::LowBattery));
    // A scan the reserve cut short is still integrated and logged, with fewer frames.
    let whole = log.windows.iter().filter(|w| w.frames == 30).count();
    assert!(whole < 4, "{whole} whole apertures of {}", log.windows.len());
    // The reserve (20 % of 120 s: at 96 s) is kept while flying, not only between tasks: the
    // search ends within seconds of it, cutting a scan short, instead of starting a 30 s scan
    // at 21 % and landing at 0 % (seen at 123 s before the check moved into the flight).
    let last = log.windows.last().map_or(0.0, |w| w.time_s);
    assert!(last <= 96.0 + 4.0, "the last aperture ended at {last:.1} s");
    // The loop stops at 1 m by the noisy GPS fix; the true vehicle then still coasts while it
    // brakes, further when a loaded machine is late to read the fix at 40x time (2.6 m seen once),
    // so 4 m: home, not the last scan 20-100 m away.
    let home = v.truth.lock().unwrap().position;
    assert!((home[0] + 5.0).hypot(home[1] + 5.0) < 4.0, "flew home: {home:?}");
}

/// The time limit ends the search, not the flight: the drone still flies home (it hovered
/// where the limit struck, "could not fly home", before the flight home stopped checking it).
#[test]
fn the_time_limit_ends_the_search_and_flies_home() {
    let (v, ap, mut setup, mut search) = flight(4, 40.0);
    setup.time_limit_s = Some(45.0);
    let log = run(&ap, &mut FlatCamera, &mut FixedDetector(0.0), &mut search, &setup, &mut |_| Ok(()), &mut |_, _| {})
        .unwrap();
    assert_eq!(log.stop, Some(StopReason::Operator));
    assert!(log.windows.len() < 4, "{} apertures within 45 s", log.windows.len());
    assert!(log.time_s > 45.0, "the flight home comes after the limit: {:.1} s", log.time_s);
    // As for the battery's reserve, above: home within 4 m, not where the limit struck.
    let home = v.truth.lock().unwrap().position;
    assert!((home[0] + 5.0).hypot(home[1] + 5.0) < 4.0, "flew home: {home:?}");
}

/// After the search the drone says that it flies home, and where it ends: landed there (the
/// default), or hovering over it. The team's map showed it at the last aperture, and the last
/// contact growing old, while it was home.
#[test]
fn the_last_statuses_follow_the_drone_home() {
    for land in [true, false] {
        let (v, ap, mut setup, mut search) = flight(2, 40.0);
        setup.land_at_home = land;
        let statuses = statuses_of(&ap, &setup, &mut search);
        let end = if land { FlightMode::Landed } else { FlightMode::Idle };
        let modes: Vec<FlightMode> = statuses.iter().map(|s| s.mode).collect();
        let homeward = modes.iter().position(|m| *m == FlightMode::ReturnHome).expect("a status says it flies home");
        assert!(modes[..homeward].iter().all(|m| *m != end), "{modes:?}");
        // On the way home (every `status_every_s`, the next test's), then where it ended.
        let after = &modes[homeward..];
        let ended = after.iter().position(|m| *m == end).expect("a status at the end");
        assert!(after[..ended].iter().all(|m| *m == FlightMode::ReturnHome), "{modes:?}");
        assert!(after[ended..].iter().all(|m| *m == end), "the search is over: {modes:?}");
        let last = statuses.last().unwrap();
        let (e, n) = (f64::from(last.east_dm) / 10.0, f64::from(last.north_dm) / 10.0);
        // Home is at (-5, -5), as above.
        assert!((e + 5.0).hypot(n + 5.0) < 4.0, "the last status is at home: ({e}, {n})");
        let scans = statuses.iter().filter(|s| s.mode == FlightMode::Scanning).count();
        assert!(scans >= 2, "{modes:?}");
        let z = v.truth.lock().unwrap().position[2];
        if land {
            assert!(z.abs() < 0.01, "on the ground: {z:.2} m");
            // What the GPS says of its height above the ground: its height error apart, none.
            assert!(last.agl_dm < 30, "landed at {:.1} m above the ground", f64::from(last.agl_dm) / 10.0);
            assert!(!ap.state().armed, "disarmed");
        } else {
            assert!((z - 35.0).abs() < 2.0, "hovering over home: {z:.1} m");
        }
    }
}

/// The camera goes silent after the first scan: the next scan is not a look (its cell stays
/// unsearched, to be flown again), and after the second such the search ends and the drone
/// flies home and lands, rather than fly the rest of the grid blind. Before, every cell was
/// "scanned" without a frame and showed searched on the map.
#[test]
fn a_lost_camera_ends_the_search() {
    let (v, ap, setup, mut search) = flight(5, 40.0);
    let faults = v.faults.clone();
    let log = run(&ap, &mut FlatCamera, &mut FixedDetector(0.0), &mut search, &setup, &mut |_| Ok(()), &mut |_, _| {
        faults.lock().unwrap().camera_silent = true;
    })
    .unwrap();
    assert_eq!(log.stop, Some(StopReason::NoFrames));
    let frames: Vec<usize> = log.windows.iter().map(|w| w.frames).collect();
    assert_eq!(frames, [30, 0, 0], "scanned until the second aperture without frames");
    let searched: Vec<u32> = search.planner.scanned.iter().map(|n| u32::from(*n > 0)).collect();
    assert_eq!(searched.iter().sum::<u32>(), 1, "only the first cell searched: {searched:?}");
    let t = v.truth.lock().unwrap().position;
    assert!(t[2].abs() < 0.01 && (t[0] + 5.0).hypot(t[1] + 5.0) < 4.0, "landed at home: {t:?}");
}

/// A re-sample without frames is no look at its candidate: the candidate waits, neither judged
/// absent nor rejected. Before, the empty re-sample read as confidence 0 and rejected it.
#[test]
fn a_resample_without_frames_judges_nothing() {
    let (v, ap, setup, mut search) = flight(3, 40.0);
    search.cfg.resampling = agent::mission::Resampling::Immediate;
    let faults = v.faults.clone();
    let log = run(&ap, &mut FlatCamera, &mut FixedDetector(0.3), &mut search, &setup, &mut |_| Ok(()), &mut |_, _| {
        faults.lock().unwrap().camera_silent = true;
    })
    .unwrap();
    assert!(log.windows[1].resample && log.windows[1].frames == 0, "{:?}", log.windows[1]);
    let c = &search.candidates[0];
    assert_eq!((c.looks.len(), c.state), (1, proto::wire::Verdict::Candidate), "{c:?}");
}

#[test]
fn frames_without_a_fix_are_not_used() {
    let (v, ap, setup, mut search) = flight(2, 40.0);
    ap.wait_connected(Duration::from_secs(10)).unwrap();
    v.faults.lock().unwrap().fix_type = Some(2);
    let log = run(&ap, &mut FlatCamera, &mut FixedDetector(0.3), &mut search, &setup, &mut |_| Ok(()), &mut |_, _| {})
        .unwrap();
    assert_eq!(log.frames, 0);
    assert_eq!(log.frames_rejected, 60);
    assert!(search.candidates.is_empty(), "no frames, no detections");
    // Two scans without frames (the planner, from where the first ended, may take either
    // cell next), neither cell searched; then home.
    assert!(log.windows.iter().all(|w| w.frames == 0) && log.windows.len() == 2);
    assert!(search.planner.scanned.iter().all(|n| *n == 0), "{:?}", search.planner.scanned);
    assert_eq!(log.stop, Some(StopReason::NoFrames));
}

fn require_ort() -> bool {
    common::onnxruntime_or_skip("the shipped detector")
}

/// The whole simulated search with the shipped detector: rendered frames, integration over the
/// DEM, ONNX inference, re-sampling, sealed packets.
#[test]
fn demo_finds_the_hidden_person() {
    if !require_ort() {
        return;
    }
    let out = tempfile::tempdir().unwrap();
    let cfg = agent::demo::DemoConfig {
        rows: 1,
        cols: 2,
        persons: 1,
        seed: 3,
        speed: 30.0,
        // Without distractors: this checks the pipeline finds and places a person; the false
        // alerts distractors cause are the demo's and the detector's business.
        distractors: 0.0,
        search: SearchConfig { stop_after_confirmed: 0, ..SearchConfig::default() },
        out: out.path().to_path_buf(),
        ..Default::default()
    };
    let mut det = agent::detect::OrtDetector::load(agent::detect::DetectorConfig::default()).unwrap();
    let s = agent::demo::run(&cfg, &mut det, &mut |_, _| {}).unwrap();
    assert_eq!(s.stop, Some(StopReason::Covered));
    // The person is detected and geolocated within 5 m (confirmation depends on the second
    // look, which the detector does not always give a sitting person).
    let cands: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.path().join("candidates.json")).unwrap()).unwrap();
    let p = s.persons[0].position;
    let near =
        cands.as_array().unwrap().iter().any(|c| {
            (c["position"][0].as_f64().unwrap() - p[0]).hypot(c["position"][1].as_f64().unwrap() - p[1]) < 5.0
        });
    assert!(near, "no detection within 5 m of the person at {p:?}: {cands}");
    for f in ["map.png", "summary.json", "flight.json", "windows/windows.json", "windows/window-001.png"] {
        assert!(out.path().join(f).exists(), "{f}");
    }
    // Every packet opens with the mission key, and the alerts say what the search found.
    let key =
        proto::wire::MissionKey::from_hex(&std::fs::read_to_string(out.path().join("mission.key")).unwrap()).unwrap();
    let mut opener = proto::wire::Opener::new(&key, proto::Direction::Downlink);
    let mut confirmed = 0;
    let packets = std::fs::read_to_string(out.path().join("packets.hex")).unwrap();
    for line in packets.lines() {
        let opened = opener.open(&hex::decode(line).unwrap()).unwrap();
        if let proto::wire::Message::Alert(a) = opened.message
            && a.verdict == proto::wire::Verdict::Confirmed
        {
            confirmed += 1;
        }
    }
    assert_eq!(packets.lines().count(), s.messages);
    assert_eq!(
        confirmed > 0,
        s.candidates > s.rejected && cands.as_array().unwrap().iter().any(|c| c["state"] == "confirmed")
    );
}

/// `aos-agent sim vehicle` and `aos-agent fly` as separate processes, the way a user runs them:
/// the vehicle writes its true poses to a file, the agent's simulated camera renders from them.
#[test]
fn fly_command_against_the_vehicle_command() {
    if !require_ort() {
        return;
    }
    use std::io::BufRead;
    let dir = tempfile::tempdir().unwrap();
    let bin = env!("CARGO_BIN_EXE_aos-agent");
    let truth = dir.path().join("truth.jsonl");
    let mut vehicle = std::process::Command::new(bin)
        .args(["sim", "vehicle", "--listen", "127.0.0.1:0", "--start=-20,-20,35", "--speed", "30", "--duration", "120"])
        .arg("--truth")
        .arg(&truth)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    std::io::BufReader::new(vehicle.stdout.take().unwrap()).read_line(&mut line).unwrap();
    let addr = line.split_whitespace().find(|w| w.starts_with("udpout:")).unwrap().trim_end_matches(')').to_string();
    std::fs::write(
        dir.path().join("scene.toml"),
        "seed = 5\n[terrain]\nkind = \"flat\"\nsize_m = 110.0\n[persons]\nrandom = 0\n[[persons.placed]]\nat = [3.0, 2.0]\npose = \"lying\"\n",
    )
    .unwrap();
    let key = proto::wire::MissionKey::from_bytes([9; 32]).to_hex();
    // A stand-in for the ground's UDP link port: takes the live packets, acknowledges none.
    let ground = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    ground.set_read_timeout(Some(std::time::Duration::from_millis(200))).unwrap();
    let ground_addr = ground.local_addr().unwrap();
    let mission = format!(
        "[mission]\norigin = [48.3328, 14.3302, 300.0]\nout = \"flight\"\nkey = \"{key}\"\n\
         [grid]\norigin = [-15.0, -15.0]\ncell_size = 30.0\nrows = 1\ncols = 1\n\
         [search]\nstop_after_confirmed = 0\n\
         [autopilot]\naddress = \"{addr}\"\n\
         [camera]\nkind = \"sim\"\nscene = \"scene.toml\"\ntruth = \"truth.jsonl\"\n\
         [terrain]\nplane = 0.0\n\
         [link]\nkind = \"udp\"\nground = \"{ground_addr}\"\ndrain_s = 0.5\n"
    );
    let cfg = dir.path().join("mission.toml");
    std::fs::write(&cfg, mission).unwrap();
    let out = std::process::Command::new(bin).arg("fly").arg("--config").arg(&cfg).output().unwrap();
    let _ = vehicle.kill();
    let _ = vehicle.wait();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(text.contains("search ended: area covered"), "{text}");
    let cands: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("flight/candidates.json")).unwrap()).unwrap();
    let near = cands.as_array().unwrap().iter().any(|c| {
        let p = &c["position"];
        (p[0].as_f64().unwrap() - 3.0).hypot(p[1].as_f64().unwrap() - 2.0) < 5.0 && c["state"] == "confirmed"
    });
    assert!(near, "the person at (3, 2) is confirmed: {cands}");
    let packets = std::fs::read_to_string(dir.path().join("flight/packets.hex")).unwrap();
    assert!(packets.lines().count() >= 3);
    // What went over the link live: sealed with the mission's key, the same messages as the
    // log; unacknowledged, they stay in the outbox for `aos-agent deliver`.
    let mut opener =
        proto::wire::Opener::new(&proto::wire::MissionKey::from_hex(&key).unwrap(), proto::Direction::Downlink);
    let (mut buf, mut live) = ([0u8; 2048], std::collections::BTreeSet::new());
    while let Ok(n) = ground.recv(&mut buf) {
        match opener.open(&buf[..n]) {
            Ok(o) => {
                live.insert(o.header.seq);
            }
            // Unacknowledged, a packet goes again once its timeout passes: a replay here.
            Err(proto::wire::OpenError::Replay { seq, .. }) => assert!(live.contains(&seq), "a replay of {seq}"),
            Err(e) => panic!("not a sealed packet of the mission: {e:?}"),
        }
    }
    assert!(live.len() >= 3, "{live:?}");
    assert!(text.contains("unacknowledged; they stay in"), "{text}");
    let (_, held, _) = agent::outbox::FileOutbox::open(&dir.path().join("flight/outbox.log")).unwrap();
    // (A status superseded before it went is dropped from the outbox.)
    assert!(held.len() >= live.len() && held.len() <= packets.lines().count(), "{} held", held.len());

    // A modem that is not there is a clear error before take-off.
    let sbd = std::fs::read_to_string(&cfg).unwrap().replace(
        &format!("kind = \"udp\"\nground = \"{ground_addr}\""),
        "kind = \"sbd\"\nport = \"/dev/aos-no-such-modem\"",
    ) + "[flight]\nevidence_px = 32\n";
    std::fs::write(&cfg, sbd).unwrap();
    let out = std::process::Command::new(bin).arg("fly").arg("--config").arg(&cfg).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("/dev/aos-no-such-modem"), "{err}");

    // A typo in the mission file is a clear error, not a default.
    std::fs::write(&cfg, std::fs::read_to_string(&cfg).unwrap().replace("cell_size", "cellsize")).unwrap();
    let out = std::process::Command::new(bin).arg("fly").arg("--config").arg(&cfg).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("cellsize") || err.contains("cell_size"), "{err}");
}

/// A flight on a vehicle that stands on the ground, in the pilot's mode.
fn flight_from_the_ground(
    flavour: agent::autopilot::Flavour,
    endurance_s: f64,
) -> (SimVehicle, Autopilot, FlightSetup, Search) {
    let mut v = VehicleConfig::new(ORIGIN, [-5.0, -5.0, 0.0]);
    (v.flavour, v.speed, v.endurance_s, v.on_ground, v.start_guided) = (flavour, 40.0, endurance_s, true, false);
    flight_of(v, 2)
}

/// The whole flight from the ground, with each autopilot: it takes off (the map is told, from
/// where it stands), climbs to the search height over home before it goes anywhere, searches,
/// flies home and lands there, disarmed.
#[test]
fn takes_off_searches_and_lands() {
    for flavour in [agent::autopilot::Flavour::ArduPilot, agent::autopilot::Flavour::Px4] {
        let (v, ap, mut setup, mut search) = flight_from_the_ground(flavour, 1800.0);
        setup.take_off = true;
        let mut statuses = Vec::new();
        let mut emit = |m: Message| {
            if let Message::Status(s) = m {
                statuses.push(s);
            }
            Ok(())
        };
        let log =
            run(&ap, &mut FlatCamera, &mut FixedDetector(0.0), &mut search, &setup, &mut emit, &mut |_, _| {}).unwrap();
        assert_eq!(log.stop, Some(StopReason::Covered), "{flavour:?}");
        assert!(log.windows.iter().all(|w| w.frames == 30), "{flavour:?}: both cells scanned");
        let modes: Vec<FlightMode> = statuses.iter().map(|s| s.mode).collect();
        assert_eq!(modes[0], FlightMode::TakingOff, "{flavour:?}: {modes:?}");
        assert!(statuses[0].agl_dm < 30, "{flavour:?}: from the ground, {} dm", statuses[0].agl_dm);
        let transit = modes.iter().position(|m| *m == FlightMode::Transit).unwrap();
        assert!(modes[..transit].iter().all(|m| *m == FlightMode::TakingOff), "{flavour:?}: {modes:?}");
        // At the search height over home (within the GPS errors) when it sets out.
        let s = &statuses[transit];
        let (e, n) = (f64::from(s.east_dm) / 10.0, f64::from(s.north_dm) / 10.0);
        assert!((e + 5.0).hypot(n + 5.0) < 4.0, "{flavour:?}: over home: ({e}, {n})");
        assert!((f64::from(s.agl_dm) / 10.0 - 35.0).abs() < 3.0, "{flavour:?}: {} dm", s.agl_dm);
        assert_eq!(*modes.last().unwrap(), FlightMode::Landed, "{flavour:?}: {modes:?}");
        let t = v.truth.lock().unwrap().position;
        assert!(t[2].abs() < 0.01 && (t[0] + 5.0).hypot(t[1] + 5.0) < 4.0, "{flavour:?}: landed at home: {t:?}");
        assert!(!ap.state().armed, "{flavour:?}: disarmed");
    }
}

/// A take-off at a pace nearer the autopilot's (4x, a heartbeat every quarter second), low
/// and short: the first heartbeat after the command still says the mode before it (PX4 is in
/// AUTO.TAKEOFF only from the next), which is no pilot's take-over.
#[test]
fn a_take_off_at_the_autopilots_pace() {
    for flavour in [agent::autopilot::Flavour::ArduPilot, agent::autopilot::Flavour::Px4] {
        let mut v = VehicleConfig::new(ORIGIN, [-5.0, -5.0, 0.0]);
        (v.flavour, v.speed, v.on_ground, v.start_guided) = (flavour, 4.0, true, false);
        let (_v, ap, mut setup, mut search) = flight_of(v, 1);
        (setup.take_off, setup.altitude_agl_m, setup.time_limit_s) = (true, 8.0, Some(0.0));
        let mut modes = Vec::new();
        let mut emit = |m: Message| {
            if let Message::Status(s) = m {
                modes.push(s.mode);
            }
            Ok(())
        };
        let log = run(&ap, &mut FlatCamera, &mut FixedDetector(0.0), &mut search, &setup, &mut emit, &mut |_, _| {});
        assert!(log.is_ok(), "{flavour:?}: {:#}", log.unwrap_err());
        assert_eq!(modes.first(), Some(&FlightMode::TakingOff), "{flavour:?}: {modes:?}");
        assert_eq!(modes.last(), Some(&FlightMode::Landed), "{flavour:?}: {modes:?}");
    }
}

/// The pilot takes the vehicle over mid-climb (a mode switch on the remote): the agent
/// commands nothing more, tells the map the pilot has it, and the flight ends with an error
/// that says so. Before, it waited out its 30 s for guided mode and said "not ready".
#[test]
fn the_pilot_can_take_over_a_take_off() {
    for flavour in [agent::autopilot::Flavour::ArduPilot, agent::autopilot::Flavour::Px4] {
        let (v, ap, mut setup, mut search) = flight_from_the_ground(flavour, 1800.0);
        setup.take_off = true;
        let (truth, faults) = (v.truth.clone(), v.faults.clone());
        let pilot = std::thread::spawn(move || {
            let t0 = std::time::Instant::now();
            while truth.lock().unwrap().position[2] < 10.0 && t0.elapsed() < Duration::from_secs(20) {
                std::thread::sleep(Duration::from_millis(5));
            }
            faults.lock().unwrap().pilot_mode = Some(5);
        });
        let mut modes = Vec::new();
        let mut emit = |m: Message| {
            if let Message::Status(s) = m {
                modes.push(s.mode);
            }
            Ok(())
        };
        let t0 = std::time::Instant::now();
        let e = run(&ap, &mut FlatCamera, &mut FixedDetector(0.0), &mut search, &setup, &mut emit, &mut |_, _| {})
            .unwrap_err();
        pilot.join().unwrap();
        assert!(format!("{e:#}").contains("the pilot took over during the take-off"), "{flavour:?}: {e:#}");
        assert!(t0.elapsed() < Duration::from_secs(10), "{flavour:?}: at once, not after a timeout");
        assert_eq!(modes.first(), Some(&FlightMode::TakingOff), "{flavour:?}: {modes:?}");
        assert_eq!(modes.last(), Some(&FlightMode::Manual), "{flavour:?}: {modes:?}");
        let z = v.truth.lock().unwrap().position[2];
        assert!((10.0..20.0).contains(&z), "{flavour:?}: it stopped climbing where the pilot took it, at {z:.1} m");
    }
}

/// On the ground the agent arms nothing unless the mission file lets it, nor with the battery
/// at the reserve: each a clear error, and the vehicle stays where it stands, disarmed. Before,
/// it was sent to its first aperture, which it did not fly, and the flight "stalled" minutes
/// later.
#[test]
fn on_the_ground_it_takes_off_only_when_told_and_able() {
    // 60 s of endurance: at the 20 % reserve after 48 s, which a few seconds at 40x pass.
    for (take_off, endurance_s, why) in
        [(false, 1800.0, "the vehicle is on the ground"), (true, 60.0, "at or below the reserve")]
    {
        let (v, ap, mut setup, mut search) = flight_from_the_ground(agent::autopilot::Flavour::ArduPilot, endurance_s);
        setup.take_off = take_off;
        if endurance_s < 100.0 {
            ap.wait_heard(Duration::from_secs(10)).unwrap();
            let t0 = std::time::Instant::now();
            while ap.state().battery_pct.is_none_or(|b| b > 20) {
                assert!(t0.elapsed() < Duration::from_secs(10), "the battery drains");
                std::thread::sleep(Duration::from_millis(20));
            }
        }
        let e = refused(&v, &ap, &setup, &mut search);
        assert!(e.contains(why), "{e}");
    }
}

/// The error of a flight from the ground that must not begin: no status sent, nothing armed,
/// the vehicle where it stood.
fn refused(v: &SimVehicle, ap: &Autopilot, setup: &FlightSetup, search: &mut Search) -> String {
    let mut sent = 0;
    let mut emit = |_| {
        sent += 1;
        Ok(())
    };
    let e = run(ap, &mut FlatCamera, &mut FixedDetector(0.0), search, setup, &mut emit, &mut |_, _| {}).unwrap_err();
    assert_eq!(sent, 0, "no status of a flight that did not begin");
    assert_eq!(v.truth.lock().unwrap().position, [-5.0, -5.0, 0.0]);
    assert!(!ap.state().armed);
    format!("{e:#}")
}

/// A search area farther off than `max_range_m` (a mistyped origin) is refused before the
/// flight begins: nothing armed, nothing sent.
#[test]
fn a_search_area_out_of_range_is_refused() {
    let (v, ap, mut setup, _) = flight_from_the_ground(agent::autopilot::Flavour::ArduPilot, 1800.0);
    setup.take_off = true;
    let grid = GridSpec::new(4000.0, 0.0, 30.0, 1, 2).unwrap();
    let mut search = Search::new(&CellPriors::uniform(grid), SearchConfig::default());
    let e = refused(&v, &ap, &setup, &mut search);
    assert!(e.contains("reaches 4.1 km from the drone"), "{e}");
}

/// The search ends with battery enough for the way home, not at the bare reserve: from a
/// search area 300 m off, on a 10-minute battery, the flight home and the landing take about a
/// fifth of it. Before, the drone left at the 20 % reserve and landed on an empty battery.
#[test]
fn the_reserve_counts_the_way_home() {
    let mut v = VehicleConfig::new(ORIGIN, [-5.0, -5.0, 35.0]);
    (v.speed, v.endurance_s) = (40.0, 600.0);
    let (v, ap, setup, _) = flight_of(v, 1);
    // More cells than the battery searches either way.
    let grid = GridSpec::new(300.0, 0.0, 30.0, 2, 6).unwrap();
    let mut search =
        Search::new(&CellPriors::uniform(grid), SearchConfig { stop_after_confirmed: 0, ..Default::default() });
    let mut reserves = Vec::new();
    let log = run(&ap, &mut FlatCamera, &mut FixedDetector(0.0), &mut search, &setup, &mut |_| Ok(()), &mut |_, l| {
        reserves.push(l.reserve_pct)
    })
    .unwrap();
    assert_eq!(log.stop, Some(StopReason::LowBattery), "{:?}", log.stop);
    let left = log.battery_pct.unwrap();
    assert!(left >= setup.battery_reserve_pct - 2, "landed with {left} % against a reserve of 20 %");
    let t = v.truth.lock().unwrap().position;
    // The GPS's walk over a longer flight than the others' adds to their 4 m.
    assert!(t[2].abs() < 0.01 && (t[0] + 5.0).hypot(t[1] + 5.0) < 6.0, "landed at home: {t:?}");
    // What the hook's pauses hold to: the reserve and the way home from the area.
    assert!(reserves.iter().any(|r| *r > 30), "{reserves:?}");
}

/// Flies `(sim, ap, setup, search)` with `fault` set on the vehicle from the first aperture's
/// end on; returns the log, the search's end as reported, and how long after the fault it came
/// (mission time, s).
fn ended_after_fault(
    (sim, ap, setup, mut search): (SimVehicle, Autopilot, FlightSetup, Search),
    fault: fn(&mut agent::sim::vehicle::Faults),
) -> (agent::fly::FlightLog, proto::wire::Ended, f64) {
    let faults = sim.faults.clone();
    let (mut from, mut ended) = (None, None);
    let log = run(
        &ap,
        &mut FlatCamera,
        &mut FixedDetector(0.0),
        &mut search,
        &setup,
        &mut |m| {
            if let Message::Ended(e) = m {
                ended = Some(e);
            }
            Ok(())
        },
        &mut |_, log| {
            from.get_or_insert(log.time_s);
            fault(&mut faults.lock().unwrap());
        },
    )
    .unwrap();
    let e = ended.expect("the search's end is reported");
    let after = proto::wire::quant::from_deciseconds(e.time_ds) - from.expect("an aperture was flown");
    (log, e, after)
}

/// A vehicle beyond its fence that will not fly to a target ends the search soon after, not
/// after the leg's time budget of hovering (twice its flight time plus 60 s), and says why: it
/// would not fly its leg, a fault, not a lost link. PX4 answers every DO_REPOSITION with DENIED
/// (three refusals over 3 s end the leg); ArduPilot's guided target has no answer, and is given
/// up once the vehicle came no nearer for 20 s.
#[test]
fn a_vehicle_that_will_not_fly_ends_the_search_soon() {
    use agent::autopilot::Flavour;
    for (flavour, within_s) in [(Flavour::Px4, 50.0), (Flavour::ArduPilot, 45.0)] {
        let mut v = VehicleConfig::new(ORIGIN, [-5.0, -5.0, 35.0]);
        (v.flavour, v.speed) = (flavour, 40.0);
        let (log, e, after) = ended_after_fault(flight_of(v, 3), |f| f.refuse_setpoints = true);
        assert_eq!((log.stop, e.reason), (Some(StopReason::Stalled), StopReason::Stalled), "{flavour:?}");
        assert!(e.reason.is_fault());
        assert_eq!(log.windows.len(), 1, "{flavour:?}: the first cell scanned, the leg to the next given up");
        eprintln!("{flavour:?} refusing its targets: the search ended {after:.1} s of mission time after");
        assert!(after < within_s, "{flavour:?}: ended {after:.0} s of mission time after the targets were refused");
    }
}

/// A camera that answers its capture commands with a refusal: the search ends as for a silent
/// one (two apertures without frames), but without hovering for images that will not come
/// after each (3 s of wall time, 120 s of mission time at this speed-up).
#[test]
fn a_refusing_camera_is_not_waited_for() {
    let (log, e, after) = ended_after_fault(flight(5, 40.0), |f| f.camera_refuses = true);
    assert_eq!((log.stop, e.reason), (Some(StopReason::NoFrames), StopReason::NoFrames));
    let frames: Vec<usize> = log.windows.iter().map(|w| w.frames).collect();
    assert_eq!(frames, [30, 0, 0]);
    eprintln!("refusing camera: the search ended {after:.1} s of mission time after the refusals began");
    assert!(after < 120.0, "ended {after:.0} s of mission time after the refusals began");
}
