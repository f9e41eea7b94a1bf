//! Colours readable in sunlight on a phone: a high-contrast ramp from transparent (no prior) over
//! yellow to deep red (most likely).

/// CSS colour and fill opacity for a cell whose prior is `rel` of the largest prior (0..1).
pub fn prior_fill(rel: f32) -> (String, f32) {
    if !rel.is_finite() || rel <= 0.0 {
        return ("#000000".to_string(), 0.0);
    }
    let t = rel.min(1.0);
    // Yellow (255, 230, 0) -> red (200, 0, 0).
    let r = 255.0 - 55.0 * t;
    let g = 230.0 * (1.0 - t);
    (format!("#{:02x}{:02x}00", r.round() as u8, g.round() as u8), 0.15 + 0.45 * t)
}

/// Outline of a cell: (colour, weight, dash pattern). Scanned cells get a solid dark frame, the
/// cell being scanned now a thick blue one, others a thin dashed grey.
pub fn cell_outline(scanned: bool, current: bool) -> (&'static str, f64, &'static str) {
    match (current, scanned) {
        (true, _) => ("#0050d0", 4.0, ""),
        (false, true) => ("#202020", 3.0, ""),
        (false, false) => ("#606060", 1.0, "4 4"),
    }
}

/// The home marker's ring (white inside): darker than the scanned cells' frames, which the
/// tests tell apart by colour.
pub const HOME: &str = "#101010";

/// Fill colour and radius (px) of a detection marker: red confirmed, amber candidate, grey
/// rejected; bigger with confidence, never smaller than a fingertip's target.
pub fn detection_marker(state: &str, confidence: f64) -> (&'static str, f64) {
    let colour = match state {
        "confirmed" => "#e00000",
        "rejected" => "#909090",
        _ => "#ffb000",
    };
    (colour, 9.0 + 9.0 * confidence.clamp(0.0, 1.0))
}

/// Outline (colour, weight) of a detection marker by its field check: a thick green ring once
/// the person is found, blue while a team is on its way, grey once nobody was there; black
/// before any.
pub fn detection_outline(check: Option<&str>) -> (&'static str, f64) {
    match check {
        Some("found") => ("#00a000", 6.0),
        Some("dispatched") => ("#0050d0", 5.0),
        Some("not_found") => ("#606060", 4.0),
        _ => ("#000000", 2.0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ramp_ends_and_monotone_opacity() {
        assert_eq!(prior_fill(0.0).1, 0.0);
        assert_eq!(prior_fill(f32::NAN).1, 0.0);
        assert_eq!(prior_fill(1.0).0, "#c80000");
        assert_eq!(prior_fill(1e-6).0, "#ffe600");
        assert!(prior_fill(0.2).1 < prior_fill(0.8).1);
        assert_eq!(prior_fill(5.0), prior_fill(1.0));
    }

    #[test]
    fn markers_and_outlines() {
        assert_eq!(detection_marker("confirmed", 0.5), ("#e00000", 13.5));
        assert_eq!(detection_marker("candidate", 2.0).1, 18.0);
        assert_eq!(cell_outline(true, true).0, cell_outline(false, true).0.replace("202020", "0050d0"));
        assert_ne!(cell_outline(true, false), cell_outline(false, false));
        assert_eq!(detection_outline(None), detection_outline(Some("later")));
        assert!(detection_outline(Some("found")).1 > detection_outline(None).1);
    }
}
