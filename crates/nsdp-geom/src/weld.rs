//! Vertices at one position (glTF and OBJ seams: a vertex split for its UVs or normals) as one surface point.
//!
//! [`weld`] numbers the nodes, for the Laplacian's [`crate::Surface`] too; [`Welding`] is that welding for
//! everything else that must see the surface rather than the file's vertex list: handle selections by index
//! (selecting a vertex selects its copies), the `--points vertices` encoder cloud, and the l2 metric.

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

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

/// One node per distinct position (bitwise, with −0 = +0), numbered in order of first appearance.
pub(crate) fn weld(vertices: &[Point3]) -> (Vec<u32>, Vec<[f64; 3]>) {
    let key = |p: &Point3| p.map(|c| if c == 0.0 { 0u32 } else { c.to_bits() });
    let mut seen: HashMap<[u32; 3], u32, BuildHasherDefault<PositionHash>> =
        HashMap::with_capacity_and_hasher(vertices.len(), Default::default());
    let mut rest = Vec::with_capacity(vertices.len());
    let node_of = vertices
        .iter()
        .map(|p| {
            *seen.entry(key(p)).or_insert_with(|| {
                rest.push(p.map(f64::from));
                (rest.len() - 1) as u32
            })
        })
        .collect();
    (node_of, rest)
}

/// The welding map's hash of a position's bits: a folded 64 × 64 → 128-bit multiply per word. The map's keys
/// are coordinates of one mesh, not chosen by an adversary against a secret seed, and the default SipHash was a
/// third of a second of one core at a million vertices (this: well under a tenth).
#[derive(Default)]
pub(crate) struct PositionHash(u64);

impl PositionHash {
    fn mix(&mut self, word: u64) {
        let product = ((self.0 ^ word) as u128).wrapping_mul(0x9e37_79b9_7f4a_7c15);
        self.0 = (product as u64) ^ ((product >> 64) as u64);
    }
}

impl Hasher for PositionHash {
    fn write(&mut self, bytes: &[u8]) {
        for chunk in bytes.chunks(8) {
            let mut word = [0u8; 8];
            word[..chunk.len()].copy_from_slice(chunk);
            self.mix(u64::from_le_bytes(word));
        }
    }

    fn write_usize(&mut self, _length: usize) {
        // An array key hashes its (fixed) length first: nothing to mix.
    }

    fn finish(&self) -> u64 {
        self.0
    }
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
