//! Trajectory history shared between particles: a tree of nodes with parent pointers
//! (GMapping's `TNode`). Resampling copies one pointer per particle, never a path.

use crate::geometry::Pose2;
use std::sync::Arc;

#[derive(Debug)]
pub struct PathNode {
    /// Caller's tag for the record this pose belongs to (a scan index).
    pub tag: u32,
    pub pose: Pose2,
    pub parent: Option<Arc<PathNode>>,
}

impl PathNode {
    pub fn push(parent: Option<Arc<PathNode>>, tag: u32, pose: Pose2) -> Arc<PathNode> {
        Arc::new(PathNode { tag, pose, parent })
    }

    /// The path from the root to `node`, oldest first.
    pub fn path(node: &Option<Arc<PathNode>>) -> Vec<(u32, Pose2)> {
        let mut out = Vec::new();
        let mut cur = node.as_deref();
        while let Some(n) = cur {
            out.push((n.tag, n.pose));
            cur = n.parent.as_deref();
        }
        out.reverse();
        out
    }
}

impl Drop for PathNode {
    // Dropping a long chain recursively would overflow the stack; unlink it
    // iteratively, stopping at the first node another path still holds.
    fn drop(&mut self) {
        let mut next = self.parent.take();
        while let Some(arc) = next {
            match Arc::try_unwrap(arc) {
                Ok(mut node) => next = node.parent.take(),
                Err(_) => break,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn branches_share_their_common_past() {
        let root = PathNode::push(None, 0, Pose2::IDENTITY);
        let a = PathNode::push(Some(root.clone()), 1, Pose2::new(1.0, 0.0, 0.0));
        let b1 = Some(PathNode::push(Some(a.clone()), 2, Pose2::new(2.0, 0.0, 0.0)));
        let b2 = Some(PathNode::push(Some(a.clone()), 2, Pose2::new(2.0, 1.0, 0.0)));
        assert_eq!(PathNode::path(&b1).len(), 3);
        assert_eq!(PathNode::path(&b2)[2].1.y, 1.0);
        assert_eq!(Arc::strong_count(&a), 3);
        drop(b1);
        assert_eq!(Arc::strong_count(&a), 2);
        assert_eq!(PathNode::path(&b2)[1].1.x, 1.0);
    }

    #[test]
    fn a_million_node_chain_drops_without_overflow() {
        let mut node = None;
        for i in 0..1_000_000u32 {
            node = Some(PathNode::push(node, i, Pose2::IDENTITY));
        }
        assert_eq!(node.as_ref().map(|n| n.tag), Some(999_999));
        drop(node);
    }
}
