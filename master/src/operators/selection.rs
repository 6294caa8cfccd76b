//! Parent selection: uniform over the filled cells.

use rand::RngExt;

use crate::archive::GridArchive;
use crate::rng::ChaCha8Rng;

/// `count` parent cells drawn uniformly from the filled cells: without replacement when
/// there are at least `count` of them, with replacement otherwise. Empty if the archive is.
pub fn uniform_parents(archive: &GridArchive, count: usize, rng: &mut ChaCha8Rng) -> Vec<usize> {
    let filled = archive.filled_cells();
    if filled.is_empty() {
        return Vec::new();
    }
    if filled.len() >= count {
        rand::seq::index::sample(rng, filled.len(), count)
            .into_iter()
            .map(|i| filled[i])
            .collect()
    } else {
        (0..count)
            .map(|_| filled[rng.random_range(0..filled.len())])
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::{Stream, stream};

    fn archive_with(cells: usize) -> GridArchive {
        crate::archive::testing::line_archive(&vec![vec![0.0]; cells])
    }

    #[test]
    fn without_replacement_when_enough() {
        let archive = archive_with(50);
        let mut parents = uniform_parents(&archive, 50, &mut stream(1, Stream::Operator));
        parents.sort_unstable();
        assert_eq!(parents, (0..50).collect::<Vec<_>>());
    }

    #[test]
    fn with_replacement_when_too_few_and_empty_when_empty() {
        let archive = archive_with(3);
        let parents = uniform_parents(&archive, 10, &mut stream(1, Stream::Operator));
        assert_eq!(parents.len(), 10);
        assert!(parents.iter().all(|p| *p < 3));
        assert!(uniform_parents(&archive_with(0), 5, &mut stream(1, Stream::Operator)).is_empty());
    }
}
