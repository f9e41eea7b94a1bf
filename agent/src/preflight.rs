//! The pre-flight check (`aos-agent fly --check`): what the flight needs, looked at on the
//! ground before anything moves, as a pilot's checklist. Each item passes, warns (the flight
//! can go, but the pilot should know) or fails (the flight would stop at it, or should not
//! start). Nothing here commands the vehicle.

use crate::autopilot::{Autopilot, Flavour};
use crate::fly::FlightSetup;
use proto::grid::GridSpec;
use proto::wire::{FlightMode, Status};
use serde::Serialize;
use std::time::Duration;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    Pass,
    Warn,
    Fail,
}

/// One item of the checklist.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Check {
    pub item: &'static str,
    pub verdict: Verdict,
    pub detail: String,
}

impl Check {
    pub fn new(item: &'static str, verdict: Verdict, detail: impl Into<String>) -> Check {
        Check { item, verdict, detail: detail.into() }
    }

    /// One line of the printed checklist.
    pub fn line(&self) -> String {
        let mark = match self.verdict {
            Verdict::Pass => "ok  ",
            Verdict::Warn => "WARN",
            Verdict::Fail => "FAIL",
        };
        format!("{mark} {:<10} {}", self.item, self.detail)
    }
}

/// The vehicle's items: its heartbeat, GPS, position, the search area's reach from it, its
/// battery against the reserve, and whether it stands where the flight can begin (on the
/// ground with `take_off`, or in the air). Waits up to `wait` (wall time) for the autopilot.
pub fn vehicle(ap: &Autopilot, setup: &FlightSetup, grid: &GridSpec, wait: Duration) -> Vec<Check> {
    use Verdict::{Fail, Pass, Warn};
    if let Err(e) = ap.wait_heard(wait) {
        return vec![Check::new("autopilot", Fail, format!("{e:#}"))];
    }
    // A moment more for the messages that come after the first heartbeat (GPS, battery,
    // landed state).
    std::thread::sleep(Duration::from_millis(1500).min(wait));
    let st = ap.state();
    let mut out = Vec::new();
    let flavour = match st.flavour {
        Some(Flavour::ArduPilot) => "ArduPilot",
        Some(Flavour::Px4) => "PX4",
        None => "an autopilot of unknown kind",
    };
    out.push(Check::new(
        "autopilot",
        if st.flavour.is_some() { Pass } else { Fail },
        format!("{flavour}, system {}, {} messages heard", st.system_id, st.messages),
    ));
    out.push(match st.fix_type {
        f if f >= 3 => Check::new("gps", Pass, format!("3D fix (fix type {f})")),
        f => Check::new(
            "gps",
            Fail,
            format!("fix type {f}, no 3D fix: frames would not be used, and a take-off is refused"),
        ),
    });
    let Some(pos) = st.position else {
        out.push(Check::new("position", Fail, "no position (GLOBAL_POSITION_INT) from the autopilot"));
        return out;
    };
    let here = setup.mission.to_enu(&pos.wgs84);
    out.push(Check::new(
        "position",
        Pass,
        format!(
            "{:.6}, {:.6}: {:.0} m east, {:.0} m north of the mission's origin",
            pos.wgs84.lat_deg, pos.wgs84.lon_deg, here.e, here.n
        ),
    ));
    let reach = crate::fly::farthest_m(grid, [here.e, here.n, here.u]);
    out.push(Check::new(
        "range",
        if reach <= setup.max_range_m { Pass } else { Fail },
        format!(
            "the search area reaches {:.2} km from here ([flight] max_range_m = {:.0} m)",
            reach / 1e3,
            setup.max_range_m
        ),
    ));
    let reserve = setup.battery_reserve_pct;
    out.push(match st.battery_pct {
        None => Check::new("battery", Warn, "not reported: the reserve cannot end the search"),
        Some(b) if b <= reserve => Check::new(
            "battery",
            Fail,
            format!("{b} %, at or below the reserve of {reserve} %: the search would end at once"),
        ),
        Some(b) => Check::new("battery", Pass, format!("{b} %; the search ends at {reserve} % plus the way home")),
    });
    let guided = st.flavour.is_some_and(|f| f.is_guided(st.custom_mode));
    out.push(match (ap.landed(), setup.take_off, guided) {
        (true, true, _) => Check::new("state", Pass, "on the ground: the agent arms the vehicle and takes off"),
        (true, false, _) => Check::new("state", Fail, crate::fly::ON_THE_GROUND),
        (false, _, true) => Check::new("state", Pass, "in the air, in guided mode: the search begins at once"),
        (false, _, false) => Check::new(
            "state",
            Warn,
            format!("in the air in the pilot's mode (custom_mode {}): the agent waits for guided mode", st.custom_mode),
        ),
    });
    out
}

/// Whether the focal surface (the DEM, or a plane) has a height at every cell's centre.
pub fn terrain(setup: &FlightSetup, grid: &GridSpec) -> Check {
    let cells = grid.cell_count();
    let outside =
        grid.cells().filter(|c| grid.center(*c).is_none_or(|p| setup.surface.height(p.e, p.n).is_none())).count();
    if outside == 0 {
        Check::new("terrain", Verdict::Pass, format!("heights at all {cells} cells"))
    } else {
        Check::new(
            "terrain",
            Verdict::Fail,
            format!("{outside} of {cells} cells lie outside the DEM: their integrals would have no focal surface"),
        )
    }
}

/// The drone's status as it stands (landed, or idle in the air), for the ground's map before
/// the flight and to try the link with; `None` without a position.
pub fn standing(ap: &Autopilot, setup: &FlightSetup, grid: &GridSpec) -> Option<Vec<Status>> {
    let st = ap.state();
    let p = setup.mission.to_enu(&st.position?.wgs84);
    let mode = if ap.landed() { FlightMode::Landed } else { FlightMode::Idle };
    let s = crate::fly::vehicle_status(setup, &st, [p.e, p.n, p.u], grid, 0.0, mode);
    Some(Status::with_coverage(&s, &vec![false; grid.cell_count()]))
}

/// Whether the checklist lets the flight go: no item failed.
pub fn passed(checks: &[Check]) -> bool {
    checks.iter().all(|c| c.verdict != Verdict::Fail)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::integrate::FocalSurface;
    use proto::geo::{MissionFrame, Wgs84};

    #[test]
    fn a_plane_has_every_height_and_one_failure_fails_the_list() {
        let setup = FlightSetup::new(MissionFrame::new(Wgs84::new(48.3, 14.3, 300.0)), FocalSurface::Plane(0.0));
        let grid = GridSpec::new(0.0, 0.0, 30.0, 2, 3).unwrap();
        let t = terrain(&setup, &grid);
        assert_eq!((t.verdict, t.detail.as_str()), (Verdict::Pass, "heights at all 6 cells"));
        let warn = Check::new("battery", Verdict::Warn, "not reported");
        assert!(passed(&[t.clone(), warn.clone()]), "a warning lets the flight go");
        assert!(!passed(&[t, warn, Check::new("gps", Verdict::Fail, "no fix")]));
        assert_eq!(Check::new("gps", Verdict::Fail, "no fix").line(), "FAIL gps        no fix");
    }

    #[test]
    fn cells_beyond_the_dem_fail() {
        // A DEM over the first two columns of a 2 x 3 grid of 30 m cells.
        let dem = crate::dem::Dem::flat(0.0, 0.0, 60.0, 60.0, 1.0, 0.0);
        let surface = FocalSurface::Dem(std::sync::Arc::new(dem));
        let setup = FlightSetup::new(MissionFrame::new(Wgs84::new(48.3, 14.3, 300.0)), surface);
        let t = terrain(&setup, &GridSpec::new(0.0, 0.0, 30.0, 2, 3).unwrap());
        assert_eq!(t.verdict, Verdict::Fail);
        assert!(t.detail.starts_with("2 of 6 cells lie outside the DEM"), "{}", t.detail);
    }
}
