//! The cotangent Laplacian of a mesh's welded surface (SPEC 8), and its sparse Cholesky factorisation
//! restricted to the free vertices, shared by the ARAP solver and the harmonic baseline.
//!
//! Welding: vertices at the same position (seams of glTF/OBJ exports, duplicates) are one node, so the
//! Laplacian does not see a cut where the file has one. Degenerate faces (repeated nodes, zero area) add
//! nothing. Edge weights ½(cot α + cot β) are clamped to at least [`WEIGHT_FLOOR`] × their mean, so obtuse
//! triangles cannot make a vertex's rotation fit indefinite.

use faer::linalg::solvers::Solve;
use faer::sparse::linalg::solvers::{Llt, SymbolicLlt};
use faer::sparse::{SparseColMat, SymbolicSparseColMat};
use faer::{Mat, Side};
use rayon::prelude::*;

use crate::mesh::{dot, norm, triangle_cross};
use crate::weld::weld;
use crate::{Mesh, Point3};

mod multilevel;

/// Nodes of one parallel task when the rows are built (fixed: the rows do not depend on it).
const ROW_BLOCK: usize = 1_024;

/// A block of rows: each row's length, and the rows' (neighbour, weight) entries one after another.
type RowBlock = (Vec<usize>, Vec<(u32, f64)>);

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
    /// Rest position of every node (the position its vertices share; f32 as read, used as f64).
    rest: Vec<Point3>,
    /// Neighbours of each node and their weights, CSR: `neighbour[start[i]..start[i + 1]]` (sorted by node)
    /// and `weight[..]` the same range.
    start: Vec<usize>,
    neighbour: Vec<u32>,
    weight: Vec<f64>,
    /// The faces that carry energy, as nodes, in input order (the spokes-and-rims energy sums over them); only
    /// kept by [`Surface::with_faces`] (24 MB at two million faces).
    faces: Vec<[u32; 3]>,
    keeps_faces: bool,
    /// Mean of the weighted Laplacian's diagonal over the nodes that lie in a face (SPEC 8's d̄).
    mean_diagonal: f64,
    /// Edge weights raised to the floor, and faces left out as degenerate (for reports and tests).
    clamped: usize,
    degenerate: usize,
}

impl Surface {
    /// Welds `mesh` and builds its clamped cotangent weights.
    ///
    /// Each node's row is assembled from the faces around it (in face order), so an edge's weight is summed in
    /// the same order from both ends and the matrix is exactly symmetric; no per-edge map or per-node list is
    /// held (a million-vertex mesh: ~50 MB of transient incidence instead of ~400 MB).
    pub fn new(mesh: &Mesh) -> Surface {
        Surface::build(mesh, false)
    }

    /// [`Surface::new`] that also keeps the faces, as the spokes-and-rims energy needs.
    pub fn with_faces(mesh: &Mesh) -> Surface {
        Surface::build(mesh, true)
    }

    /// Whether the faces are kept ([`Surface::with_faces`]).
    pub fn has_faces(&self) -> bool {
        self.keeps_faces
    }

    fn build(mesh: &Mesh, keep_faces: bool) -> Surface {
        let (node_of, rest) = weld(&mesh.vertices);
        let n = rest.len();
        let nodes = |f: &[u32; 3]| f.map(|i| node_of[i as usize]);
        // The faces that carry energy, and the faces around each node (CSR, increasing face order).
        let keep: Vec<bool> = mesh.faces.par_iter().map(|f| energy_triangle(&rest, nodes(f)).is_some()).collect();
        let degenerate = keep.iter().filter(|&&k| !k).count();
        let mut around_start = vec![0u32; n + 1];
        for (f, _) in mesh.faces.iter().zip(&keep).filter(|(_, &k)| k) {
            for v in nodes(f) {
                around_start[v as usize + 1] += 1;
            }
        }
        for i in 0..n {
            around_start[i + 1] += around_start[i];
        }
        let mut around = vec![0u32; around_start[n] as usize];
        let mut fill = around_start.clone();
        for (face, f) in mesh.faces.iter().enumerate().filter(|&(face, _)| keep[face]) {
            for v in nodes(f) {
                around[fill[v as usize] as usize] = face as u32;
                fill[v as usize] += 1;
            }
        }
        let faces: Vec<[u32; 3]> = match keep_faces {
            true => mesh.faces.iter().zip(&keep).filter(|(_, &k)| k).map(|(f, _)| nodes(f)).collect(),
            false => Vec::new(),
        };
        drop((fill, keep));
        // Rows: ½ cot of the corner facing each edge (i, j), summed over the faces around i in face order. Rows
        // are independent: built in parallel by blocks of nodes, appended in node order (the same bits as one
        // pass; a block's rows are held once more only until they are appended).
        let row_of = |i: u32, row: &mut Vec<(u32, f64)>| {
            row.clear();
            for &face in &around[around_start[i as usize] as usize..around_start[i as usize + 1] as usize] {
                let v = nodes(&mesh.faces[face as usize]);
                let Some((x, double_area)) = energy_triangle(&rest, v) else { continue };
                for k in 0..3 {
                    // The corner k faces the edge (k+1, k+2).
                    let (a, b) = (v[(k + 1) % 3], v[(k + 2) % 3]);
                    let other = if a == i {
                        b
                    } else if b == i {
                        a
                    } else {
                        continue;
                    };
                    let half = half_cotangent(&x, double_area, k);
                    match row.iter_mut().find(|(j, _)| *j == other) {
                        Some((_, w)) => *w += half,
                        None => row.push((other, 0.0 + half)),
                    }
                }
            }
            row.sort_unstable_by_key(|&(j, _)| j);
        };
        let mut start = Vec::with_capacity(n + 1);
        let mut neighbour: Vec<u32> = Vec::with_capacity(around.len());
        let mut weight: Vec<f64> = Vec::with_capacity(around.len());
        start.push(0);
        for block in (0..n).step_by(ROW_BLOCK * 16) {
            let parts: Vec<RowBlock> = (block..n.min(block + ROW_BLOCK * 16))
                .step_by(ROW_BLOCK)
                .collect::<Vec<_>>()
                .into_par_iter()
                .map(|first| {
                    let (mut lengths, mut entries, mut row) = (Vec::with_capacity(ROW_BLOCK), Vec::new(), Vec::new());
                    for i in first..n.min(first + ROW_BLOCK) {
                        row_of(i as u32, &mut row);
                        lengths.push(row.len());
                        entries.extend_from_slice(&row);
                    }
                    (lengths, entries)
                })
                .collect();
            for (lengths, entries) in parts {
                start.extend(lengths.iter().scan(neighbour.len(), |end, &l| {
                    *end += l;
                    Some(*end)
                }));
                neighbour.extend(entries.iter().map(|&(j, _)| j));
                weight.extend(entries.iter().map(|&(_, w)| w));
            }
        }
        drop((around, around_start));
        // Clamp to the floor, relative to the mean |weight| over the edges (each counted once, from its lower end).
        let (mut sum, mut edges) = (0.0f64, 0usize);
        for i in 0..n {
            for k in start[i]..start[i + 1] {
                if neighbour[k] as usize > i {
                    sum += weight[k].abs();
                    edges += 1;
                }
            }
        }
        let floor = WEIGHT_FLOOR * (sum / edges.max(1) as f64);
        let mut clamped = 0;
        for i in 0..n {
            for k in start[i]..start[i + 1] {
                if weight[k].is_nan() || weight[k] < floor {
                    weight[k] = floor;
                    clamped += usize::from(neighbour[k] as usize > i);
                }
            }
        }
        let diagonals: Vec<f64> =
            (0..n).map(|i| weight[start[i]..start[i + 1]].iter().sum::<f64>()).filter(|&d| d > 0.0).collect();
        let mean_diagonal = diagonals.iter().sum::<f64>() / diagonals.len().max(1) as f64;
        let rest = rest.iter().map(|&p| p32(p)).collect();
        Surface {
            node_of,
            rest,
            start,
            neighbour,
            weight,
            faces,
            keeps_faces: keep_faces,
            mean_diagonal,
            clamped,
            degenerate,
        }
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
        self.rest[i].map(f64::from)
    }

    /// Neighbours of node `i` and their weights, sorted by node.
    #[inline]
    pub(crate) fn neighbours(&self, i: usize) -> impl Iterator<Item = (u32, f64)> + '_ {
        let range = self.start[i]..self.start[i + 1];
        self.neighbour[range.clone()].iter().copied().zip(self.weight[range].iter().copied())
    }

    /// Where edge (i, j) is among the neighbour entries (`None` when they are not neighbours): an index below
    /// [`Surface::entries`], for [`Surface::weight_at`] and per-entry tables.
    pub(crate) fn entry(&self, i: usize, j: u32) -> Option<usize> {
        let range = self.start[i]..self.start[i + 1];
        Some(range.start + self.neighbour[range].binary_search(&j).ok()?)
    }

    /// Number of neighbour entries (each edge twice).
    pub(crate) fn entries(&self) -> usize {
        self.neighbour.len()
    }

    /// The weight of neighbour entry `k`.
    pub(crate) fn weight_at(&self, k: usize) -> f64 {
        self.weight[k]
    }

    /// The faces that carry energy (no degenerate one), as node triples in input order; empty unless built by
    /// [`Surface::with_faces`].
    pub(crate) fn faces(&self) -> &[[u32; 3]] {
        &self.faces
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

    /// Per node, whether its connected component (through the faces that carry energy) holds a node of `mask`:
    /// a flood fill from the marked nodes (no per-node component table is kept: 4 MB at a million nodes).
    pub(crate) fn anchored_by(&self, mask: &[bool]) -> Vec<bool> {
        let mut anchored = mask.to_vec();
        let mut stack: Vec<usize> = (0..self.node_count()).filter(|&i| mask[i]).collect();
        while let Some(i) = stack.pop() {
            for &j in &self.neighbour[self.start[i]..self.start[i + 1]] {
                if !anchored[j as usize] {
                    anchored[j as usize] = true;
                    stack.push(j as usize);
                }
            }
        }
        anchored
    }

    /// Maps node values back to every input vertex, in input order.
    pub(crate) fn to_vertices(&self, nodes: &[[f64; 3]]) -> Vec<Point3> {
        self.node_of.iter().map(|&i| nodes[i as usize].map(|c| c as f32)).collect()
    }

    /// The first input vertex of each node.
    pub(crate) fn first_vertices(&self) -> Vec<u32> {
        crate::weld::first_vertices(&self.node_of, self.node_count())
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

/// How the global step's system is solved.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Solver {
    /// [`Solver::Direct`] up to [`MULTILEVEL_ABOVE`] free nodes, [`Solver::Multilevel`] above.
    #[default]
    Auto,
    /// A sparse Cholesky factorisation, exact (its fill grows faster than the node count).
    Direct,
    /// Conjugate gradients preconditioned by an aggregation multigrid K-cycle, from the last iterate, to a
    /// relative residual of 1e-6: memory in proportion to the node count, parallel (the same bits for any
    /// thread count).
    Multilevel,
}

/// Above this many free nodes [`Solver::Auto`] solves by [`Solver::Multilevel`] (a factor of ~150 MB here).
pub const MULTILEVEL_ABOVE: usize = 250_000;

/// `L_ff + shift·I` over the `unknown` nodes (SPEC 8's global step), factorised or with its multilevel
/// hierarchy, built once, with the couplings to the known nodes that move to the right-hand side.
pub(crate) struct FreeSystem {
    /// Node of each unknown, in increasing node order.
    pub unknowns: Vec<u32>,
    /// Unknown index of each node (`u32::MAX` for known nodes).
    pub index: Vec<u32>,
    method: Method,
}

enum Method {
    /// No unknowns.
    Empty,
    Direct(Llt<u32, f64>),
    /// The hierarchy below the finest level, and the shift (the finest level is read from the surface).
    Multilevel(multilevel::Multilevel, f64),
}

/// The finest level of the multilevel solve: `L_ff + shift·I` read from the surface (its diagonal summed as
/// the rows are read: no array of its own).
struct Fine<'a> {
    surface: &'a Surface,
    unknowns: &'a [u32],
    index: &'a [u32],
    shift: f64,
}

impl multilevel::Rows for Fine<'_> {
    fn len(&self) -> usize {
        self.unknowns.len()
    }

    fn row(&self, i: usize, mut f: impl FnMut(usize, f64)) -> f64 {
        let mut diagonal = self.shift;
        for (j, w) in self.surface.neighbours(self.unknowns[i] as usize) {
            diagonal += w;
            let k = self.index[j as usize];
            if k != u32::MAX {
                f(k as usize, -w);
            }
        }
        diagonal
    }
}

impl FreeSystem {
    /// Prepares the system for the nodes where `unknown` is true. Every unknown must lie in a face and, when
    /// `shift` is 0, in a component that holds a known node (otherwise the matrix is singular).
    pub fn new(surface: &Surface, unknown: &[bool], shift: f64, solver: Solver) -> Result<FreeSystem, String> {
        // Node numbers fit in 32 bits (each vertex's node is a u32).
        let unknowns: Vec<u32> = (0..surface.node_count()).filter(|&i| unknown[i]).map(|i| i as u32).collect();
        let too_large = || format!("the Laplacian of {} free nodes is too large to factorise", unknowns.len());
        if unknowns.len() >= u32::MAX as usize {
            return Err(too_large());
        }
        let mut index = vec![u32::MAX; surface.node_count()];
        for (k, &i) in unknowns.iter().enumerate() {
            index[i as usize] = k as u32;
        }
        let multilevel = match solver {
            Solver::Auto => unknowns.len() > MULTILEVEL_ABOVE,
            Solver::Direct => false,
            Solver::Multilevel => true,
        };
        let method = if unknowns.is_empty() {
            Method::Empty
        } else if multilevel {
            let hierarchy = multilevel::Multilevel::new(&Fine { surface, unknowns: &unknowns, index: &index, shift })?;
            Method::Multilevel(hierarchy, shift)
        } else {
            Method::Direct(factorize(surface, &unknowns, &index, shift).map_err(|e| e.unwrap_or_else(too_large))?)
        };
        Ok(FreeSystem { unknowns, index, method })
    }

    /// Solves for the unknowns of `surface` (the one this system was built on): `rhs` one row per unknown
    /// (overwritten), `x` the start on entry (the multilevel solve iterates from it; the direct one does not
    /// need it), the solution on return.
    pub fn solve(&self, surface: &Surface, rhs: &mut [[f64; 3]], x: &mut [[f64; 3]]) {
        match &self.method {
            Method::Empty => {}
            Method::Direct(llt) => {
                let mut b = Mat::<f64>::from_fn(rhs.len(), 3, |r, c| rhs[r][c]);
                llt.solve_in_place(b.as_mut());
                for (r, row) in x.iter_mut().enumerate() {
                    *row = [b[(r, 0)], b[(r, 1)], b[(r, 2)]];
                }
            }
            Method::Multilevel(m, shift) => {
                let fine = Fine { surface, unknowns: &self.unknowns, index: &self.index, shift: *shift };
                m.solve(&fine, rhs, x)
            }
        }
    }

    /// Whether [`FreeSystem::solve`] iterates from the start it is given (the multilevel solve; the direct one
    /// does not read it).
    pub fn iterates_from_start(&self) -> bool {
        matches!(self.method, Method::Multilevel(..))
    }

    /// The multilevel hierarchy's depth and the conjugate-gradient iterations run so far (`None` for a
    /// direct solve).
    pub fn multilevel_stats(&self) -> Option<(usize, usize)> {
        match &self.method {
            Method::Multilevel(m, _) => Some((m.depth(), m.iterations())),
            _ => None,
        }
    }
}

/// The Cholesky factor of `L_ff + shift·I`; `Err(None)` when an index does not fit in 32 bits.
fn factorize(surface: &Surface, unknowns: &[u32], index: &[u32], shift: f64) -> Result<Llt<u32, f64>, Option<String>> {
    // The lower triangle, column by column: the diagonal, then the unknown neighbours below it (rows sorted,
    // as the neighbours are). 32-bit indices: half the index memory of the factor's structure.
    let mut col_ptr: Vec<u32> = Vec::with_capacity(unknowns.len() + 1);
    let mut row_idx: Vec<u32> = Vec::new();
    let mut values: Vec<f64> = Vec::new();
    col_ptr.push(0);
    for (k, i) in unknowns.iter().map(|&i| i as usize).enumerate() {
        let diagonal = surface.neighbours(i).fold(shift, |d, (_, w)| d + w);
        row_idx.push(k as u32);
        values.push(diagonal);
        for (j, w) in surface.neighbours(i) {
            let row = index[j as usize];
            if row != u32::MAX && row as usize > k {
                row_idx.push(row);
                values.push(-w);
            }
        }
        col_ptr.push(u32::try_from(row_idx.len()).map_err(|_| None)?);
    }
    let m = unknowns.len();
    let matrix = SparseColMat::new(SymbolicSparseColMat::new_checked(m, m, col_ptr, None, row_idx), values);
    let symbolic = SymbolicLlt::try_new(matrix.symbolic(), Side::Lower)
        .map_err(|e| Some(format!("analysing the Laplacian: {e:?}")))?;
    Llt::try_new_with_symbolic(symbolic, matrix.as_ref(), Side::Lower)
        .map_err(|e| Some(format!("factorising the Laplacian (not positive definite): {e:?}")))
}

/// The rest positions of a face's nodes and its doubled area, or `None` for a face that carries no energy
/// (a repeated node, or an area below [`DEGENERATE`] of its edges' scale).
pub(crate) fn energy_triangle(rest: &[[f64; 3]], v: [u32; 3]) -> Option<([[f64; 3]; 3], f64)> {
    let x = v.map(|i| rest[i as usize]);
    let double_area = norm(triangle_cross(p32(x[0]), p32(x[1]), p32(x[2])));
    let scale = dot(sub(x[1], x[0]), sub(x[1], x[0])) + dot(sub(x[2], x[0]), sub(x[2], x[0]));
    let repeated = v[0] == v[1] || v[1] == v[2] || v[0] == v[2];
    (!(repeated || double_area.is_nan() || double_area <= DEGENERATE * scale)).then_some((x, double_area))
}

/// ½ cot of corner `k` of a face with rest positions `x` and doubled area `double_area`: its share of the
/// weight of the edge facing it (k + 1, k + 2).
pub(crate) fn half_cotangent(x: &[[f64; 3]; 3], double_area: f64, k: usize) -> f64 {
    0.5 * (dot(sub(x[(k + 1) % 3], x[k]), sub(x[(k + 2) % 3], x[k])) / double_area)
}

pub(crate) fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn p32(p: [f64; 3]) -> Point3 {
    p.map(|c| c as f32)
}

#[cfg(test)]
mod tests {
    use std::collections::HashMap;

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
        let diagonal = s.neighbours(0).find(|&(j, _)| j as usize == s.node_of(2)).unwrap().1;
        assert!((diagonal - WEIGHT_FLOOR * 0.4).abs() < 1e-12, "{diagonal}");
        assert_eq!(s.clamped_weights(), 1);
        // One component: a mark on one node anchors every node.
        let one: Vec<bool> = (0..s.node_count()).map(|i| i == 0).collect();
        assert!(s.anchored_by(&one).iter().all(|&a| a));
    }

    #[test]
    fn obtuse_triangles_get_clamped_positive_weights() {
        // A flat, very obtuse pair: the long edge's cotangent sum is negative.
        let v = vec![[0.0, 0.0, 0.0], [4.0, 0.0, 0.0], [2.0, 0.2, 0.0], [2.0, -0.2, 0.0]];
        let s = Surface::new(&Mesh { vertices: v, faces: vec![[0, 1, 2], [0, 3, 1]] });
        assert!(s.clamped_weights() >= 1);
        assert!(s.weight.iter().all(|&w| w > 0.0));
    }

    /// A bumpy, irregular grid: every edge's weight is the same bits from both of its ends, and equals the sum
    /// of the half-cotangents of the corners facing it, faces taken in order. The large grid's rows are built
    /// by many blocks over several rounds ([`ROW_BLOCK`]).
    #[test]
    fn weights_are_exactly_symmetric_sums_of_half_cotangents() {
        check_weights(7, 5);
        let (w, h) = (181, 101);
        assert!(w * h > 16 * ROW_BLOCK as u32 + ROW_BLOCK as u32);
        check_weights(w, h);
    }

    fn check_weights(w: u32, h: u32) {
        let mut vertices = Vec::new();
        for y in 0..h {
            for x in 0..w {
                let (fx, fy) = (x as f32 + 0.3 * ((x * 7 + y * 3) % 5) as f32 / 5.0, y as f32 * 0.8);
                vertices.push([fx, fy, 0.2 * ((x * y) % 3) as f32]);
            }
        }
        let mut faces = Vec::new();
        for y in 0..h - 1 {
            for x in 0..w - 1 {
                let (a, b, c, d) = (y * w + x, y * w + x + 1, (y + 1) * w + x, (y + 1) * w + x + 1);
                faces.push(if (x + y) % 2 == 0 { [a, b, d] } else { [a, b, c] });
                faces.push(if (x + y) % 2 == 0 { [a, d, c] } else { [b, d, c] });
            }
        }
        let mesh = Mesh { vertices, faces };
        let s = Surface::new(&mesh);
        let mut expected: HashMap<(u32, u32), f64> = HashMap::new();
        let rest: Vec<[f64; 3]> = (0..s.node_count()).map(|i| s.rest(i)).collect();
        for f in &mesh.faces {
            let (x, double_area) = energy_triangle(&rest, *f).unwrap();
            for k in 0..3 {
                let (a, b) = (f[(k + 1) % 3], f[(k + 2) % 3]);
                let cot = dot(sub(x[(k + 1) % 3], x[k]), sub(x[(k + 2) % 3], x[k])) / double_area;
                *expected.entry((a.min(b), a.max(b))).or_insert(0.0) += 0.5 * cot;
            }
        }
        let floor = WEIGHT_FLOOR * expected.values().map(|w| w.abs()).sum::<f64>() / expected.len() as f64;
        for i in 0..s.node_count() {
            for (j, w) in s.neighbours(i) {
                let back = s.neighbours(j as usize).find(|&(k, _)| k as usize == i).unwrap().1;
                assert_eq!(w.to_bits(), back.to_bits(), "edge {i}-{j}");
                let sum = expected[&((i as u32).min(j), (i as u32).max(j))];
                let want = if sum < floor { floor } else { sum };
                assert!((w - want).abs() <= 1e-12 * want.abs().max(1.0), "edge {i}-{j}: {w} vs {want}");
            }
        }
        assert_eq!(s.neighbours(0).count(), 2 + usize::from(expected.contains_key(&(0, w + 1))));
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
        assert!(s.weight.iter().all(|w| w.is_finite()));
    }
}
