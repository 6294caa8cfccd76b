//! The dispatcher's queue of chunks waiting for a worker, with the number of policies they
//! hold kept as they come and go, so that `pump` can read the backlog in O(1) on every
//! result (a sweep queues thousands of chunks).

use std::collections::VecDeque;

/// Chunk ids in dispatch order, each with its policy count.
#[derive(Debug, Default)]
pub(super) struct ChunkQueue {
    ids: VecDeque<(u64, u32)>,
    policies: usize,
}

impl ChunkQueue {
    /// Queues `id` (of `count` policies) last.
    pub fn push_back(&mut self, id: u64, count: u32) {
        self.ids.push_back((id, count));
        self.policies += count as usize;
    }

    /// Queues `id` (of `count` policies) first.
    pub fn push_front(&mut self, id: u64, count: u32) {
        self.ids.push_front((id, count));
        self.policies += count as usize;
    }

    /// Puts `id` back at `position` (where [`Self::remove`] took it from).
    pub fn insert(&mut self, position: usize, id: u64, count: u32) {
        self.ids.insert(position, (id, count));
        self.policies += count as usize;
    }

    /// Takes the chunk at `position` off the queue: its id and policy count.
    pub fn remove(&mut self, position: usize) -> Option<(u64, u32)> {
        let taken = self.ids.remove(position)?;
        self.policies -= taken.1 as usize;
        Some(taken)
    }

    /// Keeps only the chunks whose id passes `keep`.
    pub fn retain(&mut self, mut keep: impl FnMut(u64) -> bool) {
        let mut dropped = 0;
        self.ids.retain(|&(id, count)| {
            let kept = keep(id);
            if !kept {
                dropped += count as usize;
            }
            kept
        });
        self.policies -= dropped;
    }

    /// The ids in dispatch order.
    pub fn iter(&self) -> impl Iterator<Item = u64> + '_ {
        self.ids.iter().map(|&(id, _)| id)
    }

    /// Chunks queued.
    pub fn len(&self) -> usize {
        self.ids.len()
    }

    /// Whether nothing waits.
    pub fn is_empty(&self) -> bool {
        self.ids.is_empty()
    }

    /// Policies in the queued chunks.
    pub fn policies(&self) -> usize {
        self.policies
    }
}

#[cfg(test)]
mod tests {
    use super::ChunkQueue;

    #[test]
    fn the_policy_count_follows_every_change() {
        let mut queue = ChunkQueue::default();
        queue.push_back(1, 10);
        queue.push_back(2, 5);
        queue.push_front(3, 7);
        assert_eq!(queue.iter().collect::<Vec<_>>(), [3, 1, 2]);
        assert_eq!(queue.policies(), 22);
        assert_eq!(queue.remove(1), Some((1, 10)));
        assert_eq!(queue.policies(), 12);
        queue.insert(1, 1, 10);
        assert_eq!(queue.iter().collect::<Vec<_>>(), [3, 1, 2]);
        queue.retain(|id| id != 3);
        assert_eq!((queue.len(), queue.policies()), (2, 15));
        assert_eq!(queue.remove(5), None);
        queue.retain(|_| false);
        assert!(queue.is_empty());
        assert_eq!(queue.policies(), 0);
    }
}
