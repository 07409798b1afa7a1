//! The cotangent Laplacian of a mesh's welded surface (SPEC 8), and its sparse Cholesky factorisation
//! restricted to the free vertices, shared by the ARAP solver and the harmonic baseline.
//!
//! Welding: vertices at the same position (seams of glTF/OBJ exports, duplicates) are one node, so the
//! Laplacian does not see a cut where the file has one. Degenerate faces (repeated nodes, zero area) add
//! nothing. Edge weights ½(cot α + cot β) are clamped to at least [`WEIGHT_FLOOR`] × their mean, so obtuse
//! triangles cannot make a vertex's rotation fit indefinite.

use std::collections::HashMap;

use faer::linalg::solvers::Solve;
use faer::sparse::linalg::solvers::{Llt, SymbolicLlt};
use faer::sparse::{SparseColMat, Triplet};
use faer::{Mat, Side};

use crate::mesh::{dot, norm, triangle_cross};
use crate::{Mesh, Point3};

/// Lower bound of an edge weight, relative to the mean edge weight of the mesh (SPEC 8's ε).
pub const WEIGHT_FLOOR: f64 = 1e-3;

/// A face whose doubled area is below this fraction of its squared edge lengths (an angle under ~1e-7 rad,
/// below what f32 coordinates resolve) carries no energy.
const DEGENERATE: f64 = 1e-7;

/// The welded surface of a mesh with clamped cotangent weights, in the mesh's own coordinates.
#[derive(Debug, Clone)]
pub struct Surface {
    /// Node of every input vertex.
    node_of: Vec<u32>,
    /// Rest position of every node (the position its vertices share), f64.
    rest: Vec<[f64; 3]>,
    /// Neighbours of each node with their weights, CSR: `neighbours[start[i]..start[i + 1]]`, sorted by node.
    start: Vec<usize>,
    neighbours: Vec<(u32, f64)>,
    /// Connected component of each node (through non-degenerate faces); isolated nodes have their own.
    component: Vec<u32>,
    /// Mean of the weighted Laplacian's diagonal over the nodes that lie in a face (SPEC 8's d̄).
    mean_diagonal: f64,
    /// Edge weights raised to the floor, and faces left out as degenerate (for reports and tests).
    clamped: usize,
    degenerate: usize,
}

impl Surface {
    /// Welds `mesh` and builds its clamped cotangent weights.
    pub fn new(mesh: &Mesh) -> Surface {
        let (node_of, rest) = weld(&mesh.vertices);
        let n = rest.len();
        // ½ cot of every corner, accumulated per unordered edge (a < b).
        let mut edges: HashMap<(u32, u32), f64> = HashMap::with_capacity(mesh.faces.len() * 2);
        let mut edge_order: Vec<(u32, u32)> = Vec::with_capacity(mesh.faces.len() * 2);
        let mut degenerate = 0;
        for f in &mesh.faces {
            let v = f.map(|i| node_of[i as usize]);
            let x = v.map(|i| rest[i as usize]);
            let double_area = norm(triangle_cross(p32(x[0]), p32(x[1]), p32(x[2])));
            let scale = dot(sub(x[1], x[0]), sub(x[1], x[0])) + dot(sub(x[2], x[0]), sub(x[2], x[0]));
            let repeated = v[0] == v[1] || v[1] == v[2] || v[0] == v[2];
            if repeated || double_area.is_nan() || double_area <= DEGENERATE * scale {
                degenerate += 1;
                continue;
            }
            for k in 0..3 {
                // The corner k faces the edge (k+1, k+2).
                let (a, b) = (v[(k + 1) % 3], v[(k + 2) % 3]);
                let cot = dot(sub(x[(k + 1) % 3], x[k]), sub(x[(k + 2) % 3], x[k])) / double_area;
                let key = (a.min(b), a.max(b));
                let w = edges.entry(key).or_insert_with(|| {
                    edge_order.push(key);
                    0.0
                });
                *w += 0.5 * cot;
            }
        }
        let mean = edge_order.iter().map(|e| edges[e].abs()).sum::<f64>() / edge_order.len().max(1) as f64;
        let floor = WEIGHT_FLOOR * mean;
        let mut clamped = 0;
        let mut lists: Vec<Vec<(u32, f64)>> = vec![Vec::new(); n];
        for e in &edge_order {
            let mut w = edges[e];
            if w.is_nan() || w < floor {
                w = floor;
                clamped += 1;
            }
            lists[e.0 as usize].push((e.1, w));
            lists[e.1 as usize].push((e.0, w));
        }
        let mut start = Vec::with_capacity(n + 1);
        let mut neighbours = Vec::with_capacity(edge_order.len() * 2);
        start.push(0);
        for list in &mut lists {
            list.sort_by_key(|&(j, _)| j);
            neighbours.extend_from_slice(list);
            start.push(neighbours.len());
        }
        let component = components(n, &start, &neighbours);
        let diagonals: Vec<f64> = (0..n)
            .map(|i| neighbours[start[i]..start[i + 1]].iter().map(|&(_, w)| w).sum::<f64>())
            .filter(|&d| d > 0.0)
            .collect();
        let mean_diagonal = diagonals.iter().sum::<f64>() / diagonals.len().max(1) as f64;
        Surface { node_of, rest, start, neighbours, component, mean_diagonal, clamped, degenerate }
    }

    /// Number of input vertices.
    pub fn vertex_count(&self) -> usize {
        self.node_of.len()
    }

    /// Number of welded nodes.
    pub fn node_count(&self) -> usize {
        self.rest.len()
    }

    /// The node of input vertex `v`.
    pub fn node_of(&self, v: usize) -> usize {
        self.node_of[v] as usize
    }

    /// Edge weights that were raised to the floor (negative or tiny cotangent sums).
    pub fn clamped_weights(&self) -> usize {
        self.clamped
    }

    /// Faces left out as degenerate (repeated node or zero area).
    pub fn degenerate_faces(&self) -> usize {
        self.degenerate
    }

    /// SPEC 8's d̄: the mean diagonal of the weighted Laplacian.
    pub fn mean_diagonal(&self) -> f64 {
        self.mean_diagonal
    }

    /// The rest position of node `i`.
    pub(crate) fn rest(&self, i: usize) -> [f64; 3] {
        self.rest[i]
    }

    /// Neighbours of node `i` and their weights, sorted by node.
    pub(crate) fn neighbours(&self, i: usize) -> &[(u32, f64)] {
        &self.neighbours[self.start[i]..self.start[i + 1]]
    }

    /// Whether node `i` lies in a non-degenerate face.
    pub(crate) fn in_face(&self, i: usize) -> bool {
        self.start[i + 1] > self.start[i]
    }

    /// Per node, whether any of its vertices is marked in `vertex_mask` (one entry per input vertex).
    pub(crate) fn node_mask(&self, vertex_mask: &[bool]) -> Vec<bool> {
        let mut mask = vec![false; self.node_count()];
        for (v, &m) in vertex_mask.iter().enumerate() {
            mask[self.node_of(v)] |= m;
        }
        mask
    }

    /// Per node, whether its component holds a node of `mask`.
    pub(crate) fn anchored_by(&self, mask: &[bool]) -> Vec<bool> {
        let mut anchored_component = vec![false; self.node_count()];
        for (i, &m) in mask.iter().enumerate() {
            anchored_component[self.component[i] as usize] |= m;
        }
        (0..self.node_count()).map(|i| anchored_component[self.component[i] as usize]).collect()
    }

    /// Maps node values back to every input vertex, in input order.
    pub(crate) fn to_vertices(&self, nodes: &[[f64; 3]]) -> Vec<Point3> {
        self.node_of.iter().map(|&i| nodes[i as usize].map(|c| c as f32)).collect()
    }

    /// Node values from per-vertex values: the mean over each node's vertices.
    pub(crate) fn to_nodes(&self, vertices: &[Point3]) -> Vec<[f64; 3]> {
        let mut sum = vec![[0.0f64; 3]; self.node_count()];
        let mut count = vec![0u32; self.node_count()];
        for (v, p) in vertices.iter().enumerate() {
            let i = self.node_of(v);
            for c in 0..3 {
                sum[i][c] += p[c] as f64;
            }
            count[i] += 1;
        }
        for (s, &k) in sum.iter_mut().zip(&count) {
            if k > 1 {
                *s = s.map(|c| c / k as f64);
            }
        }
        sum
    }
}

/// `L_ff + shift·I` over the `unknown` nodes, Cholesky-factorised once (SPEC 8's global step), with the
/// couplings to the known nodes that move to the right-hand side.
pub(crate) struct FreeSystem {
    /// Node of each unknown, in increasing node order.
    pub unknowns: Vec<usize>,
    /// Unknown index of each node (`usize::MAX` for known nodes).
    pub index: Vec<usize>,
    llt: Option<Llt<usize, f64>>,
}

impl FreeSystem {
    /// Factorises the system for the nodes where `unknown` is true. Every unknown must lie in a face and, when
    /// `shift` is 0, in a component that holds a known node (otherwise the matrix is singular).
    pub fn new(surface: &Surface, unknown: &[bool], shift: f64) -> Result<FreeSystem, String> {
        let unknowns: Vec<usize> = (0..surface.node_count()).filter(|&i| unknown[i]).collect();
        let mut index = vec![usize::MAX; surface.node_count()];
        for (k, &i) in unknowns.iter().enumerate() {
            index[i] = k;
        }
        if unknowns.is_empty() {
            return Ok(FreeSystem { unknowns, index, llt: None });
        }
        let mut triplets = Vec::with_capacity(unknowns.len() * 7);
        for (k, &i) in unknowns.iter().enumerate() {
            let mut diagonal = shift;
            for &(j, w) in surface.neighbours(i) {
                diagonal += w;
                let col = index[j as usize];
                if col != usize::MAX && col < k {
                    triplets.push(Triplet::new(k, col, -w));
                }
            }
            triplets.push(Triplet::new(k, k, diagonal));
        }
        let m = unknowns.len();
        let matrix = SparseColMat::<usize, f64>::try_new_from_triplets(m, m, &triplets)
            .map_err(|e| format!("building the Laplacian: {e:?}"))?;
        let symbolic = SymbolicLlt::try_new(matrix.symbolic(), Side::Lower)
            .map_err(|e| format!("analysing the Laplacian: {e:?}"))?;
        let llt = Llt::try_new_with_symbolic(symbolic, matrix.as_ref(), Side::Lower)
            .map_err(|e| format!("factorising the Laplacian (not positive definite): {e:?}"))?;
        Ok(FreeSystem { unknowns, index, llt: Some(llt) })
    }

    /// Solves for the unknowns in place: `rhs` holds one row per unknown on entry, the solution on return.
    pub fn solve(&self, rhs: &mut [[f64; 3]]) {
        let Some(llt) = &self.llt else { return };
        let mut b = Mat::<f64>::from_fn(rhs.len(), 3, |r, c| rhs[r][c]);
        llt.solve_in_place(b.as_mut());
        for (r, row) in rhs.iter_mut().enumerate() {
            *row = [b[(r, 0)], b[(r, 1)], b[(r, 2)]];
        }
    }
}

/// One node per distinct position (bitwise, with −0 = +0), numbered in order of first appearance.
pub(crate) fn weld(vertices: &[Point3]) -> (Vec<u32>, Vec<[f64; 3]>) {
    let key = |p: &Point3| p.map(|c| if c == 0.0 { 0u32 } else { c.to_bits() });
    let mut seen: HashMap<[u32; 3], u32> = HashMap::with_capacity(vertices.len());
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

/// Connected components of the node graph: the smallest node index of each component labels it.
fn components(n: usize, start: &[usize], neighbours: &[(u32, f64)]) -> Vec<u32> {
    let mut label = vec![u32::MAX; n];
    let mut stack = Vec::new();
    for seed in 0..n {
        if label[seed] != u32::MAX {
            continue;
        }
        label[seed] = seed as u32;
        stack.push(seed);
        while let Some(i) = stack.pop() {
            for &(j, _) in &neighbours[start[i]..start[i + 1]] {
                if label[j as usize] == u32::MAX {
                    label[j as usize] = seed as u32;
                    stack.push(j as usize);
                }
            }
        }
    }
    label
}

pub(crate) fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn p32(p: [f64; 3]) -> Point3 {
    p.map(|c| c as f32)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two triangles sharing an edge, the second written with its own copies of the shared vertices (a seam).
    fn seamed_square() -> Mesh {
        let v = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0]];
        Mesh { vertices: v.to_vec(), faces: vec![[0, 1, 2], [5, 3, 4]] }
    }

    #[test]
    fn seams_are_welded_into_one_surface() {
        let s = Surface::new(&seamed_square());
        assert_eq!(s.node_count(), 4);
        assert_eq!(s.node_of(5), s.node_of(0));
        assert_eq!(s.node_of(3), s.node_of(2));
        // The diagonal is shared by both triangles; the right angles opposite it give it weight 0, raised to
        // the floor (the mean weight is (4 sides × ½ + 0) / 5 edges).
        let diagonal = s.neighbours(0).iter().find(|&&(j, _)| j as usize == s.node_of(2)).unwrap().1;
        assert!((diagonal - WEIGHT_FLOOR * 0.4).abs() < 1e-12, "{diagonal}");
        assert_eq!(s.clamped_weights(), 1);
        assert_eq!(s.component.iter().collect::<std::collections::HashSet<_>>().len(), 1);
    }

    #[test]
    fn obtuse_triangles_get_clamped_positive_weights() {
        // A flat, very obtuse pair: the long edge's cotangent sum is negative.
        let v = vec![[0.0, 0.0, 0.0], [4.0, 0.0, 0.0], [2.0, 0.2, 0.0], [2.0, -0.2, 0.0]];
        let s = Surface::new(&Mesh { vertices: v, faces: vec![[0, 1, 2], [0, 3, 1]] });
        assert!(s.clamped_weights() >= 1);
        assert!(s.neighbours.iter().all(|&(_, w)| w > 0.0));
    }

    #[test]
    fn degenerate_faces_add_nothing_and_isolated_vertices_have_no_neighbours() {
        let mut m = seamed_square();
        m.vertices.push([5.0, 5.0, 5.0]); // isolated
        m.vertices.push([2.0, 0.0, 0.0]);
        m.faces.push([1, 6, 1]); // repeated vertex
        m.faces.push([0, 1, 7]); // collinear: zero area
        let s = Surface::new(&m);
        assert_eq!(s.degenerate_faces(), 2);
        assert!(!s.in_face(s.node_of(6)));
        assert!(!s.in_face(s.node_of(7)));
        assert!(s.neighbours.iter().all(|&(_, w)| w.is_finite()));
    }
}
