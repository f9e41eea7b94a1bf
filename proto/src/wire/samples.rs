//! The largest valid message of each kind, for size checks (`wire-sizes`), golden vectors and
//! tests on both sides of the link.

use super::*;
use crate::grid::{CellPriors, GridSpec};
use crate::ids::DetectionId;
use crate::mission::{Param, SearchMode};

/// Largest messages of every kind, each paired with the direction it travels.
pub fn worst_cases() -> Vec<(Direction, Message)> {
    let alert = Alert {
        detection: u16::MAX,
        sample: u8::MAX,
        verdict: Verdict::Rejected,
        time_ds: u32::MAX,
        east_dm: i24::MIN,
        north_dm: i24::MAX,
        up_dm: i16::MIN,
        confidence: u16::MAX,
        box_w: u16::MAX,
        box_h: u16::MAX,
        frames: u8::MAX,
        cell: u16::MAX - 1,
    };
    let ramp: Vec<f32> = (0..24 * 24).map(|i| (i as f32 * 0.37).sin()).collect();
    let thumb4 = AlertThumb::quantise(DetectionId(u16::MAX), u8::MAX, 24, 24, &ramp).expect("24x24 fits at 4 bits");
    let thumb8 = AlertThumb::quantise(DetectionId(u16::MAX), u8::MAX, 17, 17, &ramp[..289]).expect("17x17 fits");
    let count = evidence::BUNDLE_MAX_BYTES.div_ceil(evidence::FRAGMENT_DATA_MAX) as u16;
    let fragment = EvidenceFragment {
        detection: u16::MAX,
        sample: u8::MAX,
        index: count - 2,
        count,
        total_len: evidence::BUNDLE_MAX_BYTES as u32,
        data: vec![0xa5; evidence::FRAGMENT_DATA_MAX],
    };
    let telemetry = Status {
        time_ds: u32::MAX,
        east_dm: i24::MIN,
        north_dm: i24::MIN,
        up_dm: i16::MIN,
        agl_dm: u16::MAX,
        heading: u16::MAX,
        battery_pct: u8::MAX,
        mode: FlightMode::Manual,
        cell: u16::MAX,
        distance_dm: u32::MAX,
        frames: u32::MAX,
        detections: u16::MAX,
        confirmed: u16::MAX,
        coverage: CoverageChunk { first_cell: 0, total_cells: 0, bits: vec![] },
    };
    let scanned: Vec<bool> = (0..crate::grid::MAX_CELLS).map(|i| i % 3 == 0).collect();
    let status = Status::with_coverage(&telemetry, &scanned).swap_remove(1);
    let grid = GridSpec::new(-214_748_364.0, -214_748_364.0, 6553.5, 255, 257).expect("valid grid");
    let priors = CellPriors::new(grid, u32::MAX, (0..grid.cell_count()).map(|i| (i % 97) as f32).collect())
        .expect("valid priors");
    let chunk = priors::split(&priors).expect("splits").swap_remove(100);
    let command = MissionCommand::SetParam { param: Param::WindowFrames, value: f32::MAX };
    // Every varint at its widest that the ranges can reach without overflowing u32.
    let mut ack = Ack { cumulative: 1 << 28, ranges: heapless::Vec::new() };
    while ack.ranges.push(AckRange { gap: 1 << 26, len: 1 << 26 }).is_ok() {}
    assert!(ack.ranges_abs().is_some());
    vec![
        (Direction::Downlink, Message::Alert(alert)),
        (Direction::Downlink, Message::AlertThumb(thumb4)),
        (Direction::Downlink, Message::AlertThumb(thumb8)),
        (Direction::Downlink, Message::Evidence(fragment)),
        (Direction::Downlink, Message::Status(status)),
        (Direction::Downlink, Message::Ack(ack.clone())),
        (Direction::Downlink, Message::Ended(Ended { time_ds: u32::MAX, reason: crate::StopReason::NoFrames })),
        (Direction::Uplink, Message::Priors(chunk)),
        (Direction::Uplink, Message::Command(command)),
        (Direction::Uplink, Message::Command(MissionCommand::SetMode { mode: SearchMode::Bayesian })),
        (Direction::Uplink, Message::Ack(ack)),
    ]
}
