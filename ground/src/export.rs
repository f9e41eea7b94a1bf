//! Exports of a mission for other SAR tools: GeoJSON (web maps, QGIS, CalTopo), KML (Google
//! Earth, ATAK) and GPX (handheld GPS units and phone navigation apps): the detections as
//! points/waypoints, the drone's path as a line/track, the search area as a polygon.
//!
//! The XML is written directly: two small fixed schemas whose every value is escaped here,
//! where an XML or GPX crate would add three dependencies for a dozen elements.

use crate::store::{DetectionRow, Mission, StatusRow};
use proto::{Enu, MissionFrame, Wgs84};
use serde_json::{Value, json};
use std::fmt::Write;

fn wgs(m: &Mission, e: f64, n: f64, u: f64) -> Wgs84 {
    MissionFrame::new(m.origin).to_wgs84(&Enu::new(e, n, u))
}

/// The search area's corners, closed (south-west first, counter-clockwise).
fn area(m: &Mission) -> Vec<Wgs84> {
    let g = &m.grid;
    let (w, h) = g.extent();
    let (e0, n0) = (g.origin_e, g.origin_n);
    [(e0, n0), (e0 + w, n0), (e0 + w, n0 + h), (e0, n0 + h), (e0, n0)]
        .iter()
        .map(|(e, n)| wgs(m, *e, *n, 0.0))
        .collect()
}

/// A detection's name: the drone's verdict, and what the field team found where one went.
fn label(d: &DetectionRow) -> String {
    let check = d.check.map(|c| format!(", {}", c.label())).unwrap_or_default();
    format!("{} {}-{} ({:.0} %){check}", d.state, d.drone, d.detection, d.confidence * 100.0)
}

/// RFC 7946 GeoJSON (longitude first).
pub fn geojson(m: &Mission, dets: &[DetectionRow], path: &[StatusRow]) -> String {
    let mut features: Vec<Value> = Vec::new();
    features.push(json!({
        "type": "Feature",
        "geometry": { "type": "Polygon", "coordinates": [area(m).iter().map(|p| [p.lon_deg, p.lat_deg]).collect::<Vec<_>>()] },
        "properties": { "kind": "search_area", "mission": m.id, "name": m.name },
    }));
    if path.len() >= 2 {
        let line: Vec<[f64; 3]> = path
            .iter()
            .map(|s| {
                let p = wgs(m, s.east, s.north, s.up);
                [p.lon_deg, p.lat_deg, p.alt_m]
            })
            .collect();
        features.push(json!({
            "type": "Feature",
            "geometry": { "type": "LineString", "coordinates": line },
            "properties": { "kind": "flight_path", "drone": m.drone },
        }));
    }
    for d in dets {
        let p = wgs(m, d.east, d.north, d.up);
        features.push(json!({
            "type": "Feature",
            "geometry": { "type": "Point", "coordinates": [p.lon_deg, p.lat_deg, p.alt_m] },
            "properties": {
                "kind": "detection", "name": label(d), "state": d.state, "confidence": d.confidence,
                "drone": d.drone, "detection": d.detection, "looks": d.looks, "time_s": d.last_time_s,
                "check": d.check,
            },
        }));
    }
    json!({ "type": "FeatureCollection", "features": features }).to_string()
}

/// Escapes text for XML content and attribute values.
fn esc(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&apos;"),
            c if (c as u32) < 0x20 && !matches!(c, '\t' | '\n' | '\r') => {}
            c => o.push(c),
        }
    }
    o
}

/// KML 2.2: detections as placemarks (confirmed red, others amber), path and area as lines.
pub fn kml(m: &Mission, dets: &[DetectionRow], path: &[StatusRow]) -> String {
    let mut k = String::new();
    let _ = write!(
        k,
        r#"<?xml version="1.0" encoding="UTF-8"?>
<kml xmlns="http://www.opengis.net/kml/2.2"><Document><name>{}</name>
<Style id="confirmed"><IconStyle><color>ff0000ff</color></IconStyle></Style>
<Style id="candidate"><IconStyle><color>ff00aaff</color></IconStyle></Style>
<Style id="rejected"><IconStyle><color>ff888888</color></IconStyle></Style>
"#,
        esc(&m.name)
    );
    let coords = |pts: &[Wgs84]| {
        pts.iter().map(|p| format!("{:.7},{:.7},{:.1}", p.lon_deg, p.lat_deg, p.alt_m)).collect::<Vec<_>>().join(" ")
    };
    let _ = writeln!(
        k,
        "<Placemark><name>search area</name><LineString><coordinates>{}</coordinates></LineString></Placemark>",
        coords(&area(m))
    );
    if path.len() >= 2 {
        let pts: Vec<Wgs84> = path.iter().map(|s| wgs(m, s.east, s.north, s.up)).collect();
        let _ = writeln!(
            k,
            "<Placemark><name>flight path</name><LineString><altitudeMode>absolute</altitudeMode><coordinates>{}</coordinates></LineString></Placemark>",
            coords(&pts)
        );
    }
    for d in dets {
        let p = wgs(m, d.east, d.north, d.up);
        let style = match d.state.as_str() {
            "confirmed" | "rejected" => d.state.as_str(),
            _ => "candidate",
        };
        let _ = writeln!(
            k,
            "<Placemark><name>{}</name><styleUrl>#{style}</styleUrl><description>{} looks, mission time {:.0} s</description><Point><coordinates>{:.7},{:.7},{:.1}</coordinates></Point></Placemark>",
            esc(&label(d)),
            d.looks,
            d.last_time_s,
            p.lon_deg,
            p.lat_deg,
            p.alt_m
        );
    }
    k.push_str("</Document></kml>\n");
    k
}

/// GPX 1.1: detections as waypoints, the path as a track.
pub fn gpx(m: &Mission, dets: &[DetectionRow], path: &[StatusRow]) -> String {
    let mut g = String::new();
    let _ = write!(
        g,
        r#"<?xml version="1.0" encoding="UTF-8"?>
<gpx version="1.1" creator="aos-sar" xmlns="http://www.topografix.com/GPX/1/1"><metadata><name>{}</name></metadata>
"#,
        esc(&m.name)
    );
    for d in dets {
        let p = wgs(m, d.east, d.north, d.up);
        let _ = writeln!(
            g,
            "<wpt lat=\"{:.7}\" lon=\"{:.7}\"><ele>{:.1}</ele><name>{}</name><desc>{} looks, confidence {:.2}</desc><sym>{}</sym></wpt>",
            p.lat_deg,
            p.lon_deg,
            p.alt_m,
            esc(&label(d)),
            d.looks,
            d.confidence,
            if d.state == "confirmed" { "Flag, Red" } else { "Flag, Blue" }
        );
    }
    if path.len() >= 2 {
        g.push_str("<trk><name>flight path</name><trkseg>\n");
        for s in path {
            let p = wgs(m, s.east, s.north, s.up);
            let _ = writeln!(
                g,
                "<trkpt lat=\"{:.7}\" lon=\"{:.7}\"><ele>{:.1}</ele></trkpt>",
                p.lat_deg, p.lon_deg, p.alt_m
            );
        }
        g.push_str("</trkseg></trk>\n");
    }
    g.push_str("</gpx>\n");
    g
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escapes_markup() {
        assert_eq!(esc("a<b & \"c\"\u{1}"), "a&lt;b &amp; &quot;c&quot;");
    }
}
