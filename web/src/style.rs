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
}
