//! Quantisation between SI values and the integers on the wire. Each function documents its
//! resolution; out-of-range values are errors or clamps as stated, never silent wrap-around.

/// Metres -> decimetres, `None` if not finite or outside the 24-bit range (±838 km).
pub fn dm24(m: f64) -> Option<i32> {
    let v = (m * 10.0).round();
    (v.is_finite() && v >= f64::from(super::i24::MIN) && v <= f64::from(super::i24::MAX)).then_some(v as i32)
}

/// Metres -> decimetres in 16 bits (±3.2 km), for heights.
pub fn dm16(m: f64) -> Option<i16> {
    let v = (m * 10.0).round();
    (v.is_finite() && v >= f64::from(i16::MIN) && v <= f64::from(i16::MAX)).then_some(v as i16)
}

/// Metres -> unsigned decimetres in 16 bits (0..6.5 km), for heights above ground and cell sizes.
pub fn udm16(m: f64) -> Option<u16> {
    let v = (m * 10.0).round();
    (v.is_finite() && v >= 0.0 && v <= f64::from(u16::MAX)).then_some(v as u16)
}

/// Metres -> decimetres in 32 bits.
pub fn dm32(m: f64) -> Option<i32> {
    let v = (m * 10.0).round();
    (v.is_finite() && v >= f64::from(i32::MIN) && v <= f64::from(i32::MAX)).then_some(v as i32)
}

pub fn from_dm(dm: i64) -> f64 {
    dm as f64 / 10.0
}

/// Mission seconds -> deciseconds (13 years fit), saturating; negative or NaN becomes 0.
pub fn deciseconds(t_s: f64) -> u32 {
    let v = (t_s * 10.0).round();
    if v.is_nan() || v <= 0.0 {
        0
    } else if v >= f64::from(u32::MAX) {
        u32::MAX
    } else {
        v as u32
    }
}

pub fn from_deciseconds(ds: u32) -> f64 {
    f64::from(ds) / 10.0
}

/// Confidence 0..1 -> 0..65535 (resolution 1.5e-5), clamped; NaN becomes 0.
pub fn confidence(c: f32) -> u16 {
    if c.is_nan() { 0 } else { (c.clamp(0.0, 1.0) * 65535.0).round() as u16 }
}

pub fn from_confidence(q: u16) -> f32 {
    f32::from(q) / 65535.0
}

/// Heading in radians (any value, wrapped to 0..2π) -> 0..65535 (resolution 0.0055 degrees).
pub fn heading(rad: f64) -> u16 {
    if !rad.is_finite() {
        return 0;
    }
    let t = rad.rem_euclid(std::f64::consts::TAU) / std::f64::consts::TAU;
    ((t * 65536.0).round() as u32 % 65536) as u16
}

pub fn from_heading(q: u16) -> f64 {
    f64::from(q) / 65536.0 * std::f64::consts::TAU
}

/// Decades of dynamic range that prior quantisation keeps below the largest prior.
pub const PRIOR_DECADES: f64 = 4.0;

/// A prior relative to the largest one (0..1) -> u8 on a log scale: 0 is exactly zero, 1..255
/// span 1e-4..1 with a ratio of 1.037 between steps (±1.8 %). The potential field compares
/// ratios of priors, so a log scale keeps small priors meaningful where a linear u8 would round
/// them to zero.
pub fn prior(rel: f32) -> u8 {
    if rel.is_nan() || rel <= 0.0 {
        return 0;
    }
    let l = (f64::from(rel.min(1.0)).log10() + PRIOR_DECADES) / PRIOR_DECADES; // 0..1
    (1.0 + (l.max(0.0) * 254.0).round()).min(255.0) as u8
}

pub fn from_prior(q: u8) -> f32 {
    if q == 0 {
        return 0.0;
    }
    10f64.powf(f64::from(q - 1) / 254.0 * PRIOR_DECADES - PRIOR_DECADES) as f32
}

/// A unit quaternion component (-1..1) -> i16 (resolution 3e-5).
pub fn unit(v: f64) -> i16 {
    if v.is_nan() { 0 } else { (v.clamp(-1.0, 1.0) * 32767.0).round() as i16 }
}

pub fn from_unit(q: i16) -> f64 {
    f64::from(q) / 32767.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_and_resolution() {
        assert_eq!(dm24(12.34), Some(123));
        assert_eq!(dm24(-838_860.8), Some(-8_388_608));
        assert_eq!(dm24(838_860.8), None);
        assert_eq!(dm24(f64::NAN), None);
        assert_eq!(dm16(-3276.8), Some(i16::MIN));
        assert_eq!(udm16(-0.1), None);
        assert_eq!(deciseconds(-5.0), 0);
        assert_eq!(deciseconds(1e12), u32::MAX);
        assert_eq!(deciseconds(12.34), 123);
        assert_eq!(confidence(0.5), 32768);
        assert_eq!(confidence(2.0), 65535);
        assert!((from_confidence(confidence(0.1234)) - 0.1234).abs() < 1e-4);
        assert_eq!(heading(-std::f64::consts::FRAC_PI_2), 49152);
        assert_eq!(heading(std::f64::consts::TAU), 0);
        assert!((from_heading(heading(1.0)) - 1.0).abs() < 1e-4);
    }

    #[test]
    fn priors_keep_ratios() {
        assert_eq!(prior(0.0), 0);
        assert_eq!(from_prior(0), 0.0);
        assert_eq!(prior(1.0), 255);
        assert!((from_prior(255) - 1.0).abs() < 1e-6);
        assert_eq!(prior(1e-9), 1, "tiny but non-zero priors stay non-zero");
        for v in [1e-4f32, 3e-3, 0.05, 0.2, 0.5, 0.77, 1.0] {
            let back = from_prior(prior(v));
            assert!((back / v - 1.0).abs() < 0.019, "{v} -> {back}");
        }
    }
}
