//! Serde adapter for 24-bit signed integers (3 bytes, little endian). Positions in decimetres fit
//! ±838 km this way, and the two bytes saved keep an alert inside one Iridium credit. postcard has
//! no 24-bit integer, hence this small adapter.

use serde::{Deserialize, Deserializer, Serialize, Serializer, de::Error as _, ser::Error as _};

pub const MIN: i32 = -(1 << 23);
pub const MAX: i32 = (1 << 23) - 1;

pub fn serialize<S: Serializer>(v: &i32, s: S) -> Result<S::Ok, S::Error> {
    if !(MIN..=MAX).contains(v) {
        return Err(S::Error::custom("value does not fit 24 bits"));
    }
    if s.is_human_readable() {
        return v.serialize(s);
    }
    let b = v.to_le_bytes();
    [b[0], b[1], b[2]].serialize(s)
}

pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<i32, D::Error> {
    if d.is_human_readable() {
        let v = i32::deserialize(d)?;
        return if (MIN..=MAX).contains(&v) { Ok(v) } else { Err(D::Error::custom("value does not fit 24 bits")) };
    }
    let b = <[u8; 3]>::deserialize(d).map_err(|_| D::Error::custom("short 24-bit integer"))?;
    // Sign-extend from bit 23.
    Ok(i32::from_le_bytes([b[0], b[1], b[2], 0]) << 8 >> 8)
}
