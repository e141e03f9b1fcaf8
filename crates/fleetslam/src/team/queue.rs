//! The ordered multi-queue: every robot's scans and detections, each stream in its
//! own file order, merged by time (Cartographer's `OrderedMultiQueue` is the
//! anchor).
//!
//! Real logs have stamps that go backwards: in Intel's log 631 of 13,631 scans are
//! stamped earlier than the scan before them. A global sort by stamp would reorder a
//! robot's own scans (and the team would read scan 149 before scan 148). Here each
//! stream keeps the order it was pushed in, and the merge only chooses which
//! stream's head goes next: the one with the smallest key (stamp, then detections
//! before scans, then robot, then index). For streams whose stamps never go back
//! this is the order a global sort gives, so such data maps as before.

use std::cmp::Ordering;
use std::collections::VecDeque;

/// A stamp ordered by `f64::total_cmp` (a NaN stamp sorts last, never panics).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stamp(pub f64);

impl Eq for Stamp {}

impl PartialOrd for Stamp {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for Stamp {
    fn cmp(&self, other: &Self) -> Ordering {
        self.0.total_cmp(&other.0)
    }
}

/// What an event is; at one stamp a detection goes before a scan, so that it is
/// attached to the scan taken with it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Kind {
    Detection,
    Scan,
}

/// The merge order of two streams' heads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub struct Key {
    pub stamp: Stamp,
    pub kind: Kind,
    pub robot: usize,
    /// The scan's index in the robot's file order, or the encounter's index.
    pub index: usize,
}

/// One stream per robot and kind, each first in, first out.
#[derive(Debug, Default)]
pub struct OrderedMultiQueue {
    /// streams[2 * robot + kind]
    streams: Vec<VecDeque<Key>>,
    len: usize,
}

impl OrderedMultiQueue {
    pub fn new(robots: usize) -> Self {
        OrderedMultiQueue { streams: (0..2 * robots).map(|_| VecDeque::new()).collect(), len: 0 }
    }

    /// Appends an event to its robot's stream of its kind.
    pub fn push(&mut self, key: Key) {
        let s = 2 * key.robot + key.kind as usize;
        if s >= self.streams.len() {
            self.streams.resize_with(s + 1, VecDeque::new);
        }
        self.streams[s].push_back(key);
        self.len += 1;
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The next event: the smallest head of all streams.
    pub fn pop(&mut self) -> Option<Key> {
        let s = (0..self.streams.len()).filter(|&s| !self.streams[s].is_empty()).min_by_key(|&s| self.streams[s][0])?;
        self.len -= 1;
        self.streams[s].pop_front()
    }

    /// Every event queued, merged.
    pub fn drain(&mut self) -> impl Iterator<Item = Key> + '_ {
        std::iter::from_fn(move || self.pop())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scan(robot: usize, index: usize, stamp: f64) -> Key {
        Key { stamp: Stamp(stamp), kind: Kind::Scan, robot, index }
    }

    #[test]
    fn each_stream_keeps_its_own_order_where_stamps_go_back() {
        let mut q = OrderedMultiQueue::new(2);
        // Robot 0's third scan is stamped before its second (as in Intel's log).
        for (i, t) in [1.0, 3.0, 2.5, 4.0].into_iter().enumerate() {
            q.push(scan(0, i, t));
        }
        for (i, t) in [2.0, 2.6, 3.5].into_iter().enumerate() {
            q.push(scan(1, i, t));
        }
        q.push(Key { stamp: Stamp(3.5), kind: Kind::Detection, robot: 1, index: 0 });
        let order: Vec<(usize, usize, Kind)> = q.drain().map(|k| (k.robot, k.index, k.kind)).collect();
        assert_eq!(
            order,
            [
                (0, 0, Kind::Scan),
                (1, 0, Kind::Scan),
                (1, 1, Kind::Scan),
                (0, 1, Kind::Scan),
                (0, 2, Kind::Scan),
                (1, 0, Kind::Detection),
                (1, 2, Kind::Scan),
                (0, 3, Kind::Scan)
            ]
        );
        // Every robot's scans in file order.
        for r in 0..2 {
            let idx: Vec<usize> = order.iter().filter(|e| e.0 == r && e.2 == Kind::Scan).map(|e| e.1).collect();
            assert!(idx.windows(2).all(|w| w[0] < w[1]), "{idx:?}");
        }
        assert!(q.is_empty());
    }

    #[test]
    fn monotonic_streams_merge_as_a_global_sort() {
        let mut q = OrderedMultiQueue::new(3);
        let mut all = Vec::new();
        for r in 0..3 {
            for i in 0..20 {
                // Repeated stamps across robots and within a robot.
                let k = scan(r, i, (i / 2) as f64 * 0.1 + r as f64 * 0.03);
                q.push(k);
                all.push(k);
            }
        }
        all.sort();
        assert_eq!(q.drain().collect::<Vec<_>>(), all);
    }

    #[test]
    fn a_nan_stamp_does_not_panic() {
        let mut q = OrderedMultiQueue::new(1);
        q.push(scan(0, 0, f64::NAN));
        q.push(scan(0, 1, 1.0));
        assert_eq!(q.drain().map(|k| k.index).collect::<Vec<_>>(), [0, 1]);
    }
}
