//! The wall-contact descriptor shared by 2D-Striker and Panda-Striker: which of the four
//! walls the ball/puck hit first and second, as one of 17 classes.
//!
//! Class 0: no wall. Classes 1–4: only wall `w` (0 left, 1 right, 2 bottom/near, 3 top/far).
//! Classes 5–16: the ordered pair (first, second) of two different walls, enumerated
//! first-major with the first wall skipped among the seconds.

/// Number of distinct wall-contact classes.
pub const CLASS_COUNT: usize = 17;

/// Records the first two different walls touched, in order.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct WallContacts {
    first: Option<u8>,
    second: Option<u8>,
}

impl WallContacts {
    /// Notes that `wall` (0..4) is being touched now; repeated touches of the same wall
    /// and walls after the second change nothing.
    pub fn touch(&mut self, wall: u8) {
        debug_assert!(wall < 4);
        match (self.first, self.second) {
            (None, _) => self.first = Some(wall),
            (Some(first), None) if first != wall => self.second = Some(wall),
            _ => {}
        }
    }

    /// The class in `0..CLASS_COUNT`.
    pub fn class(&self) -> u8 {
        match (self.first, self.second) {
            (None, _) => 0,
            (Some(first), None) => 1 + first,
            (Some(first), Some(second)) => {
                let second_rank = if second > first { second - 1 } else { second };
                5 + first * 3 + second_rank
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn classes_are_distinct_and_cover_the_range() {
        let mut seen = std::collections::BTreeSet::new();
        seen.insert(WallContacts::default().class());
        for first in 0..4 {
            let mut single = WallContacts::default();
            single.touch(first);
            single.touch(first);
            seen.insert(single.class());
            for second in (0..4).filter(|s| *s != first) {
                let mut pair = single.clone();
                pair.touch(second);
                pair.touch((second + 1) % 4); // a third wall changes nothing
                seen.insert(pair.class());
            }
        }
        assert_eq!(seen.len(), CLASS_COUNT);
        assert_eq!(seen.iter().copied().max(), Some(CLASS_COUNT as u8 - 1));
    }
}
