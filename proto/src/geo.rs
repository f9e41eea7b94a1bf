//! Positions: WGS84 at the edges, a mission-local ENU frame (metres) everywhere inside.

use serde::{Deserialize, Serialize};

/// A WGS84 position. Latitude and longitude in degrees (the unit every map, GPS and SAR tool
/// exchanges), altitude in metres above the WGS84 ellipsoid.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Wgs84 {
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub alt_m: f64,
}

impl Wgs84 {
    pub fn new(lat_deg: f64, lon_deg: f64, alt_m: f64) -> Self {
        Self { lat_deg, lon_deg, alt_m }
    }

    /// True for a finite position on the globe.
    pub fn is_valid(&self) -> bool {
        self.lat_deg.is_finite()
            && self.lon_deg.is_finite()
            && self.alt_m.is_finite()
            && (-90.0..=90.0).contains(&self.lat_deg)
            && (-180.0..=180.0).contains(&self.lon_deg)
    }
}

/// A point in the mission-local frame: x east, y north, z up, metres from the mission origin.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Enu {
    pub e: f64,
    pub n: f64,
    pub u: f64,
}

impl Enu {
    pub fn new(e: f64, n: f64, u: f64) -> Self {
        Self { e, n, u }
    }

    /// Horizontal distance to another point.
    pub fn distance_2d(&self, other: &Enu) -> f64 {
        (self.e - other.e).hypot(self.n - other.n)
    }
}

/// The mission-local east-north-up frame, tangent to the WGS84 ellipsoid at `origin`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MissionFrame {
    pub origin: Wgs84,
}

impl MissionFrame {
    pub fn new(origin: Wgs84) -> Self {
        Self { origin }
    }

    /// WGS84 -> mission ENU (exact ellipsoidal transform through ECEF, from `map_3d`).
    pub fn to_enu(&self, p: &Wgs84) -> Enu {
        let (e, n, u) = map_3d::geodetic2enu(
            p.lat_deg.to_radians(),
            p.lon_deg.to_radians(),
            p.alt_m,
            self.origin.lat_deg.to_radians(),
            self.origin.lon_deg.to_radians(),
            self.origin.alt_m,
            map_3d::Ellipsoid::WGS84,
        );
        Enu { e, n, u }
    }

    /// Mission ENU -> WGS84.
    pub fn to_wgs84(&self, p: &Enu) -> Wgs84 {
        let (lat, lon, alt) = map_3d::enu2geodetic(
            p.e,
            p.n,
            p.u,
            self.origin.lat_deg.to_radians(),
            self.origin.lon_deg.to_radians(),
            self.origin.alt_m,
            map_3d::Ellipsoid::WGS84,
        );
        Wgs84 { lat_deg: lat.to_degrees(), lon_deg: lon.to_degrees(), alt_m: alt }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn enu_round_trip_and_axes() {
        // The conifer test site of the paper (F6 region).
        let frame = MissionFrame::new(Wgs84::new(48.33279428, 14.33015898, 300.0));
        let p = Enu::new(1234.5, -678.9, 12.3);
        let back = frame.to_enu(&frame.to_wgs84(&p));
        assert!((back.e - p.e).abs() < 1e-6 && (back.n - p.n).abs() < 1e-6 && (back.u - p.u).abs() < 1e-6);
        // 1 km north is about 0.009 degrees of latitude, and east does not change latitude much.
        let north = frame.to_wgs84(&Enu::new(0.0, 1000.0, 0.0));
        assert!((north.lat_deg - frame.origin.lat_deg - 0.008993).abs() < 2e-5, "{north:?}");
        let east = frame.to_wgs84(&Enu::new(1000.0, 0.0, 0.0));
        assert!(east.lon_deg > frame.origin.lon_deg);
        assert!((east.lat_deg - frame.origin.lat_deg).abs() < 1e-4);
    }
}
