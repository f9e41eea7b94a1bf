//! Mission-level types as the REST API, the web UI and the agent's reports use them.

use crate::geo::{Enu, Wgs84};
use crate::ids::{CellId, DetectionId, DroneId};
use serde::{Deserialize, Serialize};

/// How the drone chooses where to scan next.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SearchMode {
    /// A lawnmower of cell-centred 30 m apertures (the paper's Table 2 flights).
    Predefined,
    /// The paper's potential field (Eq. 1 and 2), scanned cells set to zero.
    Adaptive,
    /// Potential field over probabilities updated with the probability of detection.
    Bayesian,
}

/// Mission parameters the operator may change in flight.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Param {
    /// Confidence (0..1) at which a re-sampled detection counts as a confirmed person.
    ConfirmThreshold,
    /// Confidence (0..1) from which a detection is re-sampled.
    WeakThreshold,
    /// Longest path the drone may fly, metres.
    PathBudgetM,
    /// Ground speed while sampling, m/s.
    ScanSpeed,
    /// Ground speed between apertures, m/s.
    TransitSpeed,
    /// Flight height above ground, metres.
    AltitudeAgl,
    /// Frames integrated per window.
    WindowFrames,
}

/// A command from the operator to the drone. Externally tagged (`"pause"`,
/// `{"set_mode": {"mode": "adaptive"}}`) because the same serde impl feeds the compact wire
/// format, which cannot carry internally tagged enums.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MissionCommand {
    Start,
    Pause,
    Resume,
    ReturnHome,
    SetMode { mode: SearchMode },
    SetParam { param: Param, value: f32 },
}

/// An axis-aligned box in pixels of the integral image it was found in (COCO: top-left + size).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct BBox {
    pub x: f32,
    pub y: f32,
    pub w: f32,
    pub h: f32,
}

impl BBox {
    pub fn area(&self) -> f32 {
        self.w.max(0.0) * self.h.max(0.0)
    }

    /// Intersection over union, the paper's matching criterion (IoU 0.25 for AP).
    pub fn iou(&self, other: &BBox) -> f32 {
        let ix = ((self.x + self.w).min(other.x + other.w) - self.x.max(other.x)).max(0.0);
        let iy = ((self.y + self.h).min(other.y + other.h) - self.y.max(other.y)).max(0.0);
        let inter = ix * iy;
        let union = self.area() + other.area() - inter;
        if union > 0.0 { inter / union } else { 0.0 }
    }
}

/// What became of a detection after re-sampling (the paper's double check).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DetectionState {
    /// Seen at least once at >= the weak threshold, not yet double-checked.
    Candidate,
    /// Confidence rose to >= the confirm threshold after re-sampling.
    Confirmed,
    /// Confidence dropped after re-sampling.
    Rejected,
}

/// What a field team found at a detection, as the operator logs it on the ground: the drone's
/// [`DetectionState`] says what the camera saw, this what was there.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// A team is on its way.
    Dispatched,
    /// The team found the person.
    Found,
    /// The team found nobody there (a false alert, or the person moved on).
    NotFound,
}

impl Outcome {
    pub const ALL: [Outcome; 3] = [Outcome::Dispatched, Outcome::Found, Outcome::NotFound];

    /// As JSON and the ground's database spell it.
    pub fn name(self) -> &'static str {
        match self {
            Outcome::Dispatched => "dispatched",
            Outcome::Found => "found",
            Outcome::NotFound => "not_found",
        }
    }

    pub fn parse(s: &str) -> Option<Outcome> {
        Outcome::ALL.into_iter().find(|o| o.name() == s)
    }

    /// How maps and exports say it.
    pub fn label(self) -> &'static str {
        match self {
            Outcome::Dispatched => "team sent",
            Outcome::Found => "person found",
            Outcome::NotFound => "nobody there",
        }
    }
}

/// Why a search ended; the drone says so once on the downlink ([`crate::wire::Ended`]) so that
/// the command post knows why it comes home (a camera fault reads differently from a covered
/// area). New reasons go last: the wire numbers them in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// As many persons confirmed as the mission asked for.
    Confirmed,
    /// The flight budget (distance or apertures) is spent.
    Budget,
    /// Every cell worth a look was scanned.
    Covered,
    /// The autopilot link was lost (heartbeats stopped).
    AutopilotLost,
    /// The pilot took the vehicle out of guided mode and kept it.
    PilotTookOver,
    /// The operator ended it (command or time limit).
    Operator,
    /// The battery reached the reserve needed to fly home.
    LowBattery,
    /// Too few usable frames for several apertures in a row (captures not reported or not
    /// read, or taken without a GPS fix): the drone flies home rather than search blind.
    NoFrames,
    /// The vehicle did not fly a leg: it refused or ignored its targets (no progress), or did
    /// not arrive in time.
    Stalled,
}

impl StopReason {
    /// How maps and logs say it, after "search ended: ".
    pub fn label(self) -> &'static str {
        match self {
            StopReason::Confirmed => "persons confirmed",
            StopReason::Budget => "flight budget spent",
            StopReason::Covered => "area covered",
            StopReason::AutopilotLost => "autopilot link lost",
            StopReason::PilotTookOver => "pilot took over",
            StopReason::Operator => "the operator's order or time limit",
            StopReason::LowBattery => "battery at its reserve",
            StopReason::NoFrames => "no usable camera frames",
            StopReason::Stalled => "vehicle would not fly its leg",
        }
    }

    /// Whether the team should look at the drone now: it ended for a fault, not its task.
    pub fn is_fault(self) -> bool {
        matches!(self, StopReason::AutopilotLost | StopReason::NoFrames | StopReason::Stalled)
    }
}

/// One look at a detection: the first sighting is sample 0, each re-sample counts up.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DetectionSample {
    pub sample: u8,
    /// Seconds since the mission started.
    pub time_s: f64,
    pub confidence: f32,
    pub bbox: BBox,
    /// Number of frames integrated into the image the detection was made in.
    pub frames: u8,
}

/// A detection with its history, as the ground station stores and serves it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Detection {
    pub id: DetectionId,
    pub drone: DroneId,
    pub state: DetectionState,
    pub cell: Option<CellId>,
    /// Where the person is, in the mission frame (metres) and in WGS84.
    pub position: Enu,
    pub wgs84: Wgs84,
    pub samples: Vec<DetectionSample>,
}

impl Detection {
    /// Confidence of the latest look.
    pub fn confidence(&self) -> Option<f32> {
        self.samples.last().map(|s| s.confidence)
    }
}

#[cfg(test)]
mod tests {

    #[test]
    fn outcomes_are_spelt_as_serde_spells_them() {
        for o in Outcome::ALL {
            assert_eq!(serde_json::to_value(o).unwrap(), o.name());
            assert_eq!(Outcome::parse(o.name()), Some(o));
        }
        assert_eq!(Outcome::parse("maybe"), None);
    }
    use super::*;

    #[test]
    fn iou() {
        let a = BBox { x: 0.0, y: 0.0, w: 10.0, h: 10.0 };
        let b = BBox { x: 5.0, y: 0.0, w: 10.0, h: 10.0 };
        assert!((a.iou(&b) - 50.0 / 150.0).abs() < 1e-6);
        assert_eq!(a.iou(&BBox { x: 20.0, y: 20.0, w: 1.0, h: 1.0 }), 0.0);
        assert_eq!(a.iou(&a), 1.0);
    }

    #[test]
    fn api_json_shapes() {
        let c = MissionCommand::SetMode { mode: SearchMode::Adaptive };
        assert_eq!(serde_json::to_string(&c).unwrap(), r#"{"set_mode":{"mode":"adaptive"}}"#);
        let back: MissionCommand = serde_json::from_str(r#""return_home""#).unwrap();
        assert_eq!(back, MissionCommand::ReturnHome);
        assert!(serde_json::from_str::<MissionCommand>(r#""self_destruct""#).is_err());
        let s = serde_json::to_string(&DetectionState::Confirmed).unwrap();
        assert_eq!(s, r#""confirmed""#);
    }
}
