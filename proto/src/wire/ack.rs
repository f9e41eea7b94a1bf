//! Cumulative + selective acknowledgements, in both directions.

use serde::{Deserialize, Serialize};

/// Ranges an `Ack` can carry; 24 worst-case ranges keep it within an uplink (270-byte) message.
pub const MAX_ACK_RANGES: usize = 24;

/// A run of received sequence numbers above the cumulative point, delta-coded so typical acks
/// take two bytes a range: it starts `gap + 2` after the previous range's last number (at least
/// one number between them is missing) and covers `len + 1` numbers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct AckRange {
    pub gap: u32,
    pub len: u32,
}

/// "I have every sequence number up to and including `cumulative`, and these ranges above it."
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Ack {
    pub cumulative: u32,
    pub ranges: heapless::Vec<AckRange, MAX_ACK_RANGES>,
}

impl Ack {
    /// Builds an ack from every sequence number received (any order, duplicates allowed). The
    /// cumulative point is the end of the run starting at 1; ranges above it are kept from the
    /// lowest up while they fit (the rest is acknowledged by a later ack).
    pub fn from_received(received: impl IntoIterator<Item = u32>) -> Ack {
        let mut seqs: Vec<u32> = received.into_iter().filter(|s| *s > 0).collect();
        seqs.sort_unstable();
        seqs.dedup();
        let mut runs: Vec<(u32, u32)> = Vec::new();
        for s in seqs {
            match runs.last_mut() {
                Some((_, last)) if *last + 1 == s => *last = s,
                _ => runs.push((s, s)),
            }
        }
        let mut cumulative = 0;
        let mut rest = runs.as_slice();
        if let Some(((1, last), tail)) = runs.split_first() {
            cumulative = *last;
            rest = tail;
        }
        let mut ranges = heapless::Vec::new();
        let mut prev = cumulative;
        for (first, last) in rest {
            if ranges.push(AckRange { gap: first - prev - 2, len: last - first }).is_err() {
                break;
            }
            prev = *last;
        }
        Ack { cumulative, ranges }
    }

    /// The acknowledged ranges as inclusive (first, last) pairs, `None` for a malformed ack
    /// (ranges that overflow).
    pub fn ranges_abs(&self) -> Option<Vec<(u32, u32)>> {
        let mut prev = self.cumulative;
        let mut out = Vec::with_capacity(self.ranges.len());
        for r in &self.ranges {
            let first = prev.checked_add(2)?.checked_add(r.gap)?;
            let last = first.checked_add(r.len)?;
            out.push((first, last));
            prev = last;
        }
        Some(out)
    }

    /// Whether `seq` is acknowledged.
    pub fn acks(&self, seq: u32) -> bool {
        (seq >= 1 && seq <= self.cumulative)
            || self.ranges_abs().is_some_and(|r| r.iter().any(|(f, l)| (*f..=*l).contains(&seq)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cumulative_and_selective() {
        let a = Ack::from_received([3, 1, 2, 5, 6, 9, 2]);
        assert_eq!(a.cumulative, 3);
        assert_eq!(a.ranges_abs().unwrap(), vec![(5, 6), (9, 9)]);
        for s in [1, 2, 3, 5, 6, 9] {
            assert!(a.acks(s), "{s}");
        }
        for s in [0, 4, 7, 8, 10] {
            assert!(!a.acks(s), "{s}");
        }
        let none = Ack::from_received([4, 5]);
        assert_eq!(none.cumulative, 0);
        assert_eq!(none.ranges_abs().unwrap(), vec![(4, 5)]);
    }

    #[test]
    fn too_many_ranges_keeps_the_lowest() {
        let a = Ack::from_received((1..200).map(|i| i * 2));
        assert_eq!(a.ranges.len(), MAX_ACK_RANGES);
        assert!(a.acks(2) && a.acks(48) && !a.acks(50));
    }

    #[test]
    fn overflowing_ranges_are_malformed_not_a_panic() {
        let mut a = Ack { cumulative: u32::MAX - 1, ranges: heapless::Vec::new() };
        a.ranges.push(AckRange { gap: u32::MAX, len: 1 }).unwrap();
        assert_eq!(a.ranges_abs(), None);
        assert!(a.acks(5), "the cumulative part still holds");
        assert!(!a.acks(u32::MAX));
    }
}
