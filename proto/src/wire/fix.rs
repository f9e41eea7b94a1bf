//! Fixed-width little-endian integers in the compact (postcard) encoding, plain numbers in
//! human-readable ones (JSON views of messages). Wraps `postcard::fixint::le`.

use postcard::fixint::LE;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

pub fn serialize<S, T>(v: &T, s: S) -> Result<S::Ok, S::Error>
where
    S: Serializer,
    T: Copy + Serialize,
    LE<T>: Serialize,
{
    if s.is_human_readable() { v.serialize(s) } else { postcard::fixint::le::serialize(v, s) }
}

pub fn deserialize<'de, D, T>(d: D) -> Result<T, D::Error>
where
    D: Deserializer<'de>,
    T: Deserialize<'de>,
    LE<T>: Deserialize<'de>,
{
    if d.is_human_readable() { T::deserialize(d) } else { postcard::fixint::le::deserialize(d) }
}
