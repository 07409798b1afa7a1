//! Vertices at one position (glTF and OBJ seams: a vertex split for its UVs or normals) as one surface point.
//!
//! The Laplacian welds on its own ([`crate::Surface`]); this is the same welding for everything else that must
//! see the surface rather than the file's vertex list: handle selections by index (selecting a vertex selects
//! its copies), the `--points vertices` encoder cloud, and the l2 metric.

use crate::laplacian::weld;
use crate::Point3;

/// The copies of every vertex position of a mesh.
#[derive(Debug, Clone)]
pub struct Welding {
    node_of: Vec<u32>,
    /// Vertices of each node in index order, CSR: `members[start[n]..start[n + 1]]`.
    start: Vec<usize>,
    members: Vec<u32>,
}

impl Welding {
    /// Welds bitwise-equal positions (−0 = +0), nodes numbered in order of first appearance.
    pub fn new(vertices: &[Point3]) -> Welding {
        let (node_of, rest) = weld(vertices);
        let mut start = vec![0usize; rest.len() + 1];
        for &n in &node_of {
            start[n as usize + 1] += 1;
        }
        for i in 0..rest.len() {
            start[i + 1] += start[i];
        }
        let mut fill = start.clone();
        let mut members = vec![0u32; node_of.len()];
        for (v, &n) in node_of.iter().enumerate() {
            members[fill[n as usize]] = v as u32;
            fill[n as usize] += 1;
        }
        Welding { node_of, start, members }
    }

    /// Number of distinct positions.
    pub fn node_count(&self) -> usize {
        self.start.len() - 1
    }

    /// Whether every vertex has its own position (nothing welded).
    pub fn is_trivial(&self) -> bool {
        self.node_count() == self.node_of.len()
    }

    /// The node of vertex `v`.
    pub fn node_of(&self, v: usize) -> usize {
        self.node_of[v] as usize
    }

    /// Every vertex at `v`'s position (`v` among them), in index order.
    pub fn copies(&self, v: usize) -> &[u32] {
        let n = self.node_of(v);
        &self.members[self.start[n]..self.start[n + 1]]
    }

    /// The first vertex of every node, in node order (= index order of first appearance).
    pub fn representatives(&self) -> Vec<u32> {
        first_vertices(&self.node_of, self.node_count())
    }
}

/// The first vertex of each of `nodes` nodes, given every vertex's node (welded: [`weld`]; [`crate::Surface`]'s
/// welding too).
pub(crate) fn first_vertices(node_of: &[u32], nodes: usize) -> Vec<u32> {
    let mut first = vec![u32::MAX; nodes];
    for (v, &n) in node_of.iter().enumerate() {
        if first[n as usize] == u32::MAX {
            first[n as usize] = v as u32;
        }
    }
    first
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn copies_and_representatives() {
        let v = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [-0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]];
        let w = Welding::new(&v);
        assert_eq!(w.node_count(), 3);
        assert!(!w.is_trivial());
        assert_eq!(w.copies(2), &[0, 2]);
        assert_eq!(w.copies(1), &[1, 3]);
        assert_eq!(w.copies(4), &[4]);
        assert_eq!(w.representatives(), vec![0, 1, 4]);
        assert!(Welding::new(&v[..2]).is_trivial());
    }
}
