//! What the agent tells the ground, as sealed `proto` packets: an alert per look at a detection
//! (fits one Iridium credit), a thumbnail of the integral around it, status, and the evidence
//! bundle for registration enhancement.

use proto::wire::messages::AlertInfo;
use proto::wire::{
    Alert, AlertThumb, CoverageChunk, EncodeError, EvidenceBundle, EvidenceFrame, FlightMode, Message, Sealed, Sealer,
    Status, Verdict, quant,
};
use proto::{CellId, DetectionId, Enu};

/// Seals a batch of messages in order.
pub fn seal_all(sealer: &mut Sealer, messages: &[Message]) -> Result<Vec<Sealed>, EncodeError> {
    messages.iter().map(|m| sealer.seal(m)).collect()
}

/// A scripted detection as the paper's Fig. 5B shows it: a weak first sighting (27 %), a
/// thumbnail, status, an orthogonal re-sample that confirms it (51 %), and its evidence.
/// Used by `aos-agent packets` and the link tests until the real mission loop produces them.
pub fn scripted_detection() -> Result<Vec<Message>, EncodeError> {
    let position = Enu::new(-87.3, 412.9, 2.4);
    let first = AlertInfo {
        detection: DetectionId(1),
        sample: 0,
        verdict: Verdict::Candidate,
        time_s: 612.0,
        position,
        confidence: 0.27,
        box_w: 19.0,
        box_h: 30.0,
        frames: 30,
        cell: Some(CellId(42)),
    };
    let resample = AlertInfo { sample: 1, verdict: Verdict::Confirmed, time_s: 671.0, confidence: 0.51, ..first };
    // A warm blob on cool ground, as an integral image shows a person.
    let crop: Vec<f32> = (0..24 * 24)
        .map(|i| {
            let (x, y) = ((i % 24) as f32 - 11.5, (i / 24) as f32 - 11.5);
            0.2 + 0.7 * (-(x * x / 18.0 + y * y / 50.0)).exp()
        })
        .collect();
    let thumb = AlertThumb::quantise(first.detection, 0, 24, 24, &crop)?;
    let status = Status {
        time_ds: quant::deciseconds(672.0),
        east_dm: -900,
        north_dm: 4100,
        up_dm: 350,
        agl_dm: 350,
        heading: quant::heading(std::f64::consts::FRAC_PI_2),
        battery_pct: 71,
        mode: FlightMode::Resampling,
        cell: 42,
        distance_dm: 9_120,
        frames: 640,
        detections: 1,
        confirmed: 1,
        coverage: CoverageChunk { first_cell: 0, total_cells: 0, bits: vec![] },
    };
    let scanned: Vec<bool> = (0..80).map(|c| c < 20 || c == 42).collect();
    let bundle = EvidenceBundle {
        detection: 1,
        sample: 1,
        target_cm: [-8730, 41290, 240],
        image_size: 512,
        f_factor_milli: 950,
        roi_w: 32,
        roi_h: 32,
        frames: (0..30)
            .map(|i| EvidenceFrame {
                time_ds: quant::deciseconds(641.0 + f64::from(i)),
                position_cm: [-8730 + (i - 15) * 100, 41290, 3740],
                rotation: [0, 32767, 0, 0],
                crop_x: 240,
                crop_y: 240 - 3 * (i as i16 - 15),
                lo: 0.1,
                hi: 0.9,
                pixels: noisy_crop(i),
            })
            .collect(),
    };
    let mut out = vec![Message::Alert(Alert::new(&first)?), Message::AlertThumb(thumb)];
    out.extend(Status::with_coverage(&status, &scanned).into_iter().map(Message::Status));
    out.push(Message::Alert(Alert::new(&resample)?));
    out.extend(bundle.fragments()?.into_iter().map(Message::Evidence));
    Ok(out)
}

/// A 32 x 32 crop of frame `i` as a thermal camera gives it: the person's warm blob, moving
/// through the crop along the track, on a ground of sensor noise (seeded, so the packets are
/// the same every run; the noise also keeps the bundle from deflating to a few messages).
fn noisy_crop(i: i32) -> Vec<u8> {
    use rand::{Rng, SeedableRng};
    let mut rng = rand::rngs::StdRng::seed_from_u64(i as u64);
    let cy = 16.0 + 0.2 * f64::from(i - 15);
    (0..32 * 32)
        .map(|p| {
            let (x, y) = (f64::from(p % 32), f64::from(p / 32));
            let d2 = ((x - 16.0).powi(2) + (y - cy).powi(2)) / 20.0;
            (60.0 + 150.0 * (-d2).exp() + rng.random_range(-12.0..12.0)).round() as u8
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::wire::MissionKey;
    use proto::{Direction, DroneId};

    #[test]
    fn scripted_detection_seals_within_limits() {
        let msgs = scripted_detection().unwrap();
        let mut s = Sealer::new(&MissionKey::from_bytes([3; 32]), DroneId(1), Direction::Downlink, 1);
        let sealed = seal_all(&mut s, &msgs).unwrap();
        assert_eq!(sealed.len(), msgs.len());
        assert_eq!(sealed[0].bytes.len(), 49);
        assert!(sealed.iter().all(|p| p.bytes.len() <= 340));
        let frags: Vec<_> =
            msgs.iter().filter_map(|m| if let Message::Evidence(f) = m { Some(f) } else { None }).collect();
        // Sensor noise deflates little: about 80 fragments, against 107 bare.
        assert!((50..107).contains(&frags.len()), "{} fragments", frags.len());
        let mut r = proto::wire::evidence::Reassembler::new(frags[0]).unwrap();
        frags.iter().for_each(|f| _ = r.add(f).unwrap());
        let b = r.finish().unwrap();
        assert_eq!((b.frames.len(), b.roi_w, b.roi_h), (30, 32, 32));
    }
}
