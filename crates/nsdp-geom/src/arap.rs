//! As-rigid-as-possible deformation with an optional data term (SPEC 8): the ARAP baseline (λ = 0, start at
//! the source) and the refinement of a network prediction y (λ > 0, start at y).
//!
//!   E(x, R) = Σ_i Σ_{j∈N(i)} w_ij ‖(x_i − x_j) − R_i (p_i − p_j)‖² + λ·d̄ · Σ_i ‖x_i − y_i‖²,   x_h = t_h
//!
//! Local step: every R_i is the rotation that maximises tr(Rᵀ A_i), A_i = Σ_j w_ij (x_i − x_j)(p_i − p_j)ᵀ —
//! the sign-corrected SVD solution, found without an SVD by rotating a unit quaternion from the previous
//! iteration's rotation (Newton steps on SO(3), with the gradient step of Müller, Bender, Chentanez, Macklin
//! 2016, "A robust method to extract the rotational part of deformations", where the Hessian is not
//! positive): always a proper rotation, two or three cheap steps per node once warm (only at the nodes whose
//! R_i the global step reads: the solved ones and their neighbours). Global step: E's minimum
//! over x for these rotations. The edge sum meets every edge from both ends, so ∂E/∂x_k is
//! 4 Σ_j w_kj (x_k − x_j) − 2 Σ_j w_kj (R_k + R_j)(p_k − p_j) + 2λd̄ (x_k − y_k), a quarter of which is zero at
//! (L + ½λd̄·I) x_f = b + ½λd̄·y with L the Laplacian of the w_ij (whose mean diagonal is d̄) and
//! b_k = ½ Σ_j w_kj (R_k + R_j)(p_k − p_j) (the known nodes' terms moved to b): one Cholesky factorisation
//! per mesh, handle set and λ, reused by every iteration and every new set of targets. (SPEC 8's global
//! step, "L + λ·d̄·I", minimises its energy only with the data weight doubled; this follows the energy.)

use rayon::prelude::*;

use crate::laplacian::{energy_triangle, half_cotangent, sub, FreeSystem, Solver, Surface};
use crate::mesh::cross;
use crate::{GeomError, Point3};

type Vec3 = [f64; 3];
type Mat3 = [[f64; 3]; 3];
/// A unit quaternion (w, x, y, z).
pub type Quat = [f64; 4];

/// Most steps of one rotation fit (Newton converges in a handful once warm; a cold start far from the
/// answer takes quarter-turn steps first).
const ROTATION_STEPS: usize = 30;

/// Which edges each rotation R_i is fitted to (SPEC 8's energy kind).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Energy {
    /// The edges at i (its one-ring's spokes): Σ_i Σ_{j∈N(i)} w_ij ‖(x_i − x_j) − R_i (p_i − p_j)‖².
    #[default]
    Spokes,
    /// The three edges of every face around i (spokes and rims, libigl's default for 3-D meshes):
    /// ⅔ Σ_f Σ_{i∈f} Σ_{(j,k)∈f} c_jk ‖(x_j − x_k) − R_i (p_j − p_k)‖², c_jk the face's ½ cot facing the edge
    /// (an edge whose weight was raised to the floor shares the floor among its faces). The ⅔ makes the
    /// x-part the same Laplacian as the spokes energy, so λ means the same for both.
    SpokesAndRims,
}

impl Energy {
    /// The name in `nsdp.refine` metadata and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Energy::Spokes => "spokes",
            Energy::SpokesAndRims => "spokes-and-rims",
        }
    }

    /// The energy of a [`Energy::name`].
    pub fn from_name(name: &str) -> Option<Energy> {
        [Energy::Spokes, Energy::SpokesAndRims].into_iter().find(|e| e.name() == name)
    }
}

/// The choices of an ARAP problem besides its handles and λ.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ArapOptions {
    /// The energy kind.
    pub energy: Energy,
    /// How the global step is solved.
    pub solver: Solver,
}

/// A factorised ARAP problem: one welded surface, one set of handle vertices, one λ.
pub struct Arap<'a> {
    surface: &'a Surface,
    lambda: f64,
    /// Per node: a handle (fixed at its target).
    handle: Vec<bool>,
    system: FreeSystem,
    /// The spokes-and-rims energy's per-face weights (`None` for spokes).
    rims: Option<Rims>,
}

impl<'a> Arap<'a> {
    /// Prefactors the global step for the vertices marked in `handles` (one entry per input vertex) and data
    /// weight `lambda` ≥ 0, spokes energy. With λ = 0 only components that hold a handle move; with λ > 0
    /// every node in a face is solved for (the data term anchors it).
    pub fn new(surface: &'a Surface, handles: &[bool], lambda: f64) -> Result<Arap<'a>, GeomError> {
        Arap::with_options(surface, handles, lambda, ArapOptions::default())
    }

    /// [`Arap::new`] with another energy kind or solver.
    pub fn with_options(
        surface: &'a Surface,
        handles: &[bool],
        lambda: f64,
        options: ArapOptions,
    ) -> Result<Arap<'a>, GeomError> {
        if handles.len() != surface.vertex_count() {
            return Err(GeomError::Solver(format!(
                "{} handle flags for a mesh of {} vertices",
                handles.len(),
                surface.vertex_count()
            )));
        }
        if !(lambda >= 0.0 && lambda.is_finite()) {
            return Err(GeomError::Solver(format!("the data weight λ must be a finite number ≥ 0, not {lambda}")));
        }
        if options.energy == Energy::SpokesAndRims && !surface.has_faces() {
            return Err(GeomError::Solver("the spokes-and-rims energy needs a surface built with its faces".into()));
        }
        let handle = surface.node_mask(handles);
        let anchored = surface.anchored_by(&handle);
        let unknown: Vec<bool> = (0..surface.node_count())
            .map(|i| !handle[i] && surface.in_face(i) && (lambda > 0.0 || anchored[i]))
            .collect();
        let system = FreeSystem::new(surface, &unknown, data_shift(surface, lambda), options.solver)
            .map_err(GeomError::Solver)?;
        let rims = (options.energy == Energy::SpokesAndRims).then(|| Rims::new(surface));
        Ok(Arap { surface, lambda, handle, system, rims })
    }

    /// Number of nodes solved for in the global step.
    pub fn free_nodes(&self) -> usize {
        self.system.unknowns.len()
    }

    /// The energy kind.
    pub fn energy(&self) -> Energy {
        if self.rims.is_some() {
            Energy::SpokesAndRims
        } else {
            Energy::Spokes
        }
    }

    /// For a multilevel global step: the hierarchy's depth and the conjugate-gradient iterations of the solves
    /// so far; `None` for a direct one.
    pub fn multilevel_stats(&self) -> Option<(usize, usize)> {
        self.system.multilevel_stats()
    }

    /// Runs `iterations` local/global steps and returns every input vertex's position.
    ///
    /// `targets`: one entry per input vertex, `Some` on the handle vertices given to [`Arap::new`] (copies of a
    /// welded node take the mean of their targets). `data`: the prediction y, one per input vertex, the start
    /// and (λ > 0) the data term; required when λ > 0. Without it the start is the source. The handles are put
    /// on their targets; nodes that nothing anchors keep their start.
    pub fn solve(
        &self,
        targets: &[Option<Point3>],
        data: Option<&[Point3]>,
        iterations: usize,
    ) -> Result<Vec<Point3>, GeomError> {
        self.solve_with_rotations(targets, data, iterations, &[])
    }

    /// [`Arap::solve`] with rotations seeded: `seeds` is empty or has one entry per input vertex, a unit
    /// quaternion (w, x, y, z) where the rotation R_i is known to be near (a rotating handle's, SPEC 5) and
    /// `None` where it starts at the identity (copies of a welded node: the first copy's; a seed that is not
    /// a finite non-zero quaternion is ignored). Every rotation the global step reads is still fitted in every
    /// local step; the fit only starts from its seed instead of the identity (fewer Newton steps for a large
    /// turn).
    pub fn solve_with_rotations(
        &self,
        targets: &[Option<Point3>],
        data: Option<&[Point3]>,
        iterations: usize,
        seeds: &[Option<Quat>],
    ) -> Result<Vec<Point3>, GeomError> {
        let (x, _) = self.solve_nodes(targets, data, iterations, seeds)?;
        Ok(self.surface.to_vertices(&x))
    }

    /// [`Arap::solve_with_rotations`]'s node positions and the rotations of its last local step.
    fn solve_nodes(
        &self,
        targets: &[Option<Point3>],
        data: Option<&[Point3]>,
        iterations: usize,
        seeds: &[Option<Quat>],
    ) -> Result<(Vec<Vec3>, Vec<Quat>), GeomError> {
        let s = self.surface;
        let n = s.vertex_count();
        let marked: Vec<bool> = targets.iter().map(Option::is_some).collect();
        if targets.len() != n || s.node_mask(&marked) != self.handle {
            return Err(GeomError::Solver("the targets are not on the handle set the solver was built for".into()));
        }
        if data.is_some_and(|y| y.len() != n) {
            return Err(GeomError::Solver(format!("the data term needs one position per vertex ({n})")));
        }
        if self.lambda > 0.0 && data.is_none() {
            return Err(GeomError::Solver("λ > 0 needs a prediction for the data term".into()));
        }
        if !seeds.is_empty() && seeds.len() != n {
            return Err(GeomError::Solver(format!("the rotation seeds need one entry per vertex ({n})")));
        }
        let start = data.map(|y| s.to_nodes(y));
        // The data term's y (λ > 0) is read from the per-vertex prediction, not held as f64 nodes (24 MB at a
        // million).
        let y = match (data, &start) {
            (Some(vertices), Some(nodes)) if self.lambda > 0.0 => Some(NodeData::new(s, vertices, nodes)),
            _ => None,
        };
        let mut x = start.unwrap_or_else(|| (0..s.node_count()).map(|i| s.rest(i)).collect());
        for (i, t) in self.node_targets(targets).into_iter().enumerate() {
            if let Some(t) = t {
                x[i] = t;
            }
        }
        let shift = data_shift(s, self.lambda);
        let unknowns = &self.system.unknowns;
        // Buffers kept across iterations, allocated once.
        let mut rotations: Vec<Quat> = vec![[1.0, 0.0, 0.0, 0.0]; s.node_count()];
        let mut seeded = vec![false; if seeds.is_empty() { 0 } else { s.node_count() }];
        for (v, q) in seeds.iter().enumerate() {
            let usable = q.filter(|q| q.iter().map(|c| c * c).sum::<f64>().is_normal());
            if let (Some(q), false) = (usable, seeded[s.node_of(v)]) {
                (rotations[s.node_of(v)], seeded[s.node_of(v)]) = (normalized(q), true);
            }
        }
        let mut rhs: Vec<Vec3> = vec![[0.0; 3]; unknowns.len()];
        // The global step's start: x, then (for a solver that iterates from it) extrapolated from the last two
        // iterates, x + (x − x_prev), which the conjugate gradients need ~15 % fewer iterations from.
        let mut solution: Vec<Vec3> = unknowns.iter().map(|&i| x[i as usize]).collect();
        let extrapolate = self.system.iterates_from_start();
        for _ in 0..iterations {
            rotations.par_iter_mut().enumerate().filter(|&(i, _)| self.rotation_used(i)).for_each(|(i, q)| {
                let a = match &self.rims {
                    None => spokes_covariance(s, &x, i),
                    Some(rims) => rims.covariance(s, &x, i),
                };
                *q = closest_rotation(&a, *q);
            });
            rhs.par_iter_mut().zip(unknowns).for_each(|(b, &i)| {
                let i = i as usize;
                *b = match &y {
                    Some(y) => y.at(i).map(|c| shift * c),
                    None => [0.0; 3],
                };
                let known = |j: usize| self.system.index[j] == u32::MAX;
                match &self.rims {
                    None => spokes_right_side(s, &rotations, &x, known, i, b),
                    Some(rims) => {
                        let rotated = rims.rotated_edges(s, &rotations, i);
                        for c in 0..3 {
                            b[c] += rotated[c];
                        }
                        for (j, w) in s.neighbours(i).filter(|&(j, _)| known(j as usize)) {
                            for c in 0..3 {
                                b[c] += w * x[j as usize][c];
                            }
                        }
                    }
                }
            });
            self.system.solve(s, &mut rhs, &mut solution);
            for (&i, v) in unknowns.iter().zip(&mut solution) {
                let previous = std::mem::replace(&mut x[i as usize], *v);
                if extrapolate {
                    *v = [0, 1, 2].map(|c| 2.0 * v[c] - previous[c]);
                }
            }
        }
        Ok((x, rotations))
    }

    /// Whether the global step reads R_i: i is solved for or shares a face with a node that is (every face
    /// that carries energy has its edges in the neighbour table). The other rotations (inside a handle region,
    /// or where nothing is solved for) are not fitted: they would change nothing in the output.
    fn rotation_used(&self, i: usize) -> bool {
        let unknown = |j: usize| self.system.index[j] != u32::MAX;
        unknown(i) || self.surface.neighbours(i).any(|(j, _)| unknown(j as usize))
    }

    /// The energy E(x, R) this solver minimises at node positions `x` and rotations `rotations` (one per
    /// node): the edge sum of [`Energy`] plus SPEC 8's data term λd̄ Σ‖x_i − y_i‖² over the free nodes.
    #[cfg(test)]
    fn total_energy(&self, x: &[Vec3], rotations: &[Quat], y: Option<&[Vec3]>) -> f64 {
        let s = self.surface;
        let residual = |r: &Mat3, a: usize, b: usize| {
            let d = sub(sub(x[a], x[b]), mul(r, sub(s.rest(a), s.rest(b))));
            d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
        };
        let mut e = 0.0;
        match &self.rims {
            None => {
                for i in (0..s.node_count()).filter(|&i| s.in_face(i)) {
                    let r = quaternion_matrix(rotations[i]);
                    e += s.neighbours(i).map(|(j, w)| w * residual(&r, i, j as usize)).sum::<f64>();
                }
            }
            Some(rims) => {
                for (f, face) in s.faces().iter().enumerate() {
                    for &i in face {
                        let r = quaternion_matrix(rotations[i as usize]);
                        for k in 0..3 {
                            let (a, b) = (face[(k + 1) % 3] as usize, face[(k + 2) % 3] as usize);
                            e += 2.0 / 3.0 * rims.weight[f][k] * residual(&r, a, b);
                        }
                    }
                }
            }
        }
        if let Some(y) = y {
            let weight = self.lambda * s.mean_diagonal();
            for i in self.system.unknowns.iter().map(|&i| i as usize) {
                let d = sub(x[i], y[i]);
                e += weight * (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
            }
        }
        e
    }

    fn node_targets(&self, targets: &[Option<Point3>]) -> Vec<Option<Vec3>> {
        let s = self.surface;
        let mut sum = vec![None::<(Vec3, f64)>; s.node_count()];
        for (v, t) in targets.iter().enumerate() {
            if let Some(t) = t {
                let entry = sum[s.node_of(v)].get_or_insert(([0.0; 3], 0.0));
                entry.0 = add(entry.0, t.map(f64::from));
                entry.1 += 1.0;
            }
        }
        sum.into_iter().map(|e| e.map(|(p, k)| p.map(|c| c / k))).collect()
    }
}

/// Per-vertex values (the prediction y) read as node values, the mean over each node's vertices as
/// [`Surface::to_nodes`] computes it, without an f64 copy per node: a node whose vertices all hold the same
/// value (welded copies of one position, which the network maps alike) reads its first vertex's; the others'
/// means are kept aside.
struct NodeData<'a> {
    vertices: &'a [Point3],
    /// The first vertex of each node.
    first: Vec<u32>,
    /// The nodes whose vertices differ, increasing, with their mean.
    mixed: Vec<(u32, Vec3)>,
}

impl<'a> NodeData<'a> {
    /// `nodes` is `surface.to_nodes(vertices)`.
    fn new(surface: &Surface, vertices: &'a [Point3], nodes: &[Vec3]) -> NodeData<'a> {
        let first = surface.first_vertices();
        let mixed = (0..nodes.len())
            .filter(|&i| exact(vertices[first[i] as usize]).map(f64::to_bits) != nodes[i].map(f64::to_bits))
            .map(|i| (i as u32, nodes[i]))
            .collect();
        NodeData { vertices, first, mixed }
    }

    /// The value of node i.
    fn at(&self, i: usize) -> Vec3 {
        if !self.mixed.is_empty() {
            if let Ok(k) = self.mixed.binary_search_by_key(&(i as u32), |&(j, _)| j) {
                return self.mixed[k].1;
            }
        }
        exact(self.vertices[self.first[i] as usize])
    }
}

/// A vertex value as the node mean of equal copies: the f64 sum from 0 (so −0 reads +0 as in
/// [`Surface::to_nodes`]); k equal f32 copies sum exactly, and the division by k gives the value back.
fn exact(p: Point3) -> Vec3 {
    p.map(|c| 0.0 + f64::from(c))
}

/// The spokes-and-rims energy's weights: every face's ½ cot facing each of its edges, and the faces around
/// each node.
struct Rims {
    /// Per face of [`Surface::faces`]: the weight of the edge facing corner k, (k + 1, k + 2).
    weight: Vec<[f64; 3]>,
    /// Faces around each node, CSR: `around[start[i]..start[i + 1]]`, increasing.
    start: Vec<u32>,
    around: Vec<u32>,
}

impl Rims {
    fn new(s: &Surface) -> Rims {
        let faces = s.faces();
        let rest = |f: &[u32; 3]| energy_triangle(&f.map(|i| s.rest(i as usize)), [0, 1, 2]);
        // Each entry's unclamped sum, faces in order as the surface summed it, so that an edge whose weight
        // differs from it (bitwise) is one the floor raised; that weight is shared by its faces.
        let (mut raw, mut count) = (vec![0.0f64; s.entries()], vec![0u32; s.entries()]);
        let mut weight: Vec<[f64; 3]> = Vec::with_capacity(faces.len());
        let entries = |f: &[u32; 3], k: usize| {
            let (a, b) = (f[(k + 1) % 3], f[(k + 2) % 3]);
            (s.entry(a as usize, b).expect("face edge"), s.entry(b as usize, a).expect("face edge"))
        };
        for f in faces {
            let (x, double_area) = rest(f).expect("the surface keeps faces that carry energy");
            let half = [0, 1, 2].map(|k| half_cotangent(&x, double_area, k));
            for (k, h) in half.iter().enumerate() {
                let (ab, ba) = entries(f, k);
                for e in [ab, ba] {
                    raw[e] += h;
                    count[e] += 1;
                }
            }
            weight.push(half);
        }
        for (f, w) in faces.iter().zip(&mut weight) {
            for (k, w) in w.iter_mut().enumerate() {
                let (ab, _) = entries(f, k);
                if s.weight_at(ab).to_bits() != raw[ab].to_bits() {
                    *w = s.weight_at(ab) / count[ab] as f64;
                }
            }
        }
        drop((raw, count));
        let mut start = vec![0u32; s.node_count() + 1];
        for f in faces {
            for &v in f {
                start[v as usize + 1] += 1;
            }
        }
        for i in 0..s.node_count() {
            start[i + 1] += start[i];
        }
        let mut around = vec![0u32; start[s.node_count()] as usize];
        let mut fill = start.clone();
        for (face, f) in faces.iter().enumerate() {
            for &v in f {
                around[fill[v as usize] as usize] = face as u32;
                fill[v as usize] += 1;
            }
        }
        Rims { weight, start, around }
    }

    fn faces_around(&self, i: usize) -> &[u32] {
        &self.around[self.start[i] as usize..self.start[i + 1] as usize]
    }

    /// A_i = Σ_{f∋i} Σ_{(a,b)∈f} c_ab (x_a − x_b)(p_a − p_b)ᵀ.
    fn covariance(&self, s: &Surface, x: &[Vec3], i: usize) -> Mat3 {
        let mut a = [[0.0f64; 3]; 3];
        for &f in self.faces_around(i) {
            let face = s.faces()[f as usize];
            for k in 0..3 {
                let (p, q) = (face[(k + 1) % 3] as usize, face[(k + 2) % 3] as usize);
                accumulate(&mut a, self.weight[f as usize][k], sub(x[p], x[q]), sub(s.rest(p), s.rest(q)));
            }
        }
        a
    }

    /// The rotations' part of the global step's right-hand side at node i: Σ_{f∋i} Σ_{j∈f} ⅓ c_ij
    /// (R_a + R_b + R_c)(p_i − p_j), the face's three rotations.
    fn rotated_edges(&self, s: &Surface, rotations: &[Quat], i: usize) -> Vec3 {
        let mut b = [0.0; 3];
        for &f in self.faces_around(i) {
            let face = s.faces()[f as usize];
            // Both of the face's edges at i are turned by the same R_a + R_b + R_c: their weighted sum, once.
            let mut spokes = [0.0; 3];
            for k in 0..3 {
                let (p, q) = (face[(k + 1) % 3] as usize, face[(k + 2) % 3] as usize);
                let other = if p == i {
                    q
                } else if q == i {
                    p
                } else {
                    continue;
                };
                let e = sub(s.rest(i), s.rest(other));
                let c = self.weight[f as usize][k] / 3.0;
                for d in 0..3 {
                    spokes[d] += c * e[d];
                }
            }
            for v in face {
                b = add(b, rotate(rotations[v as usize], spokes));
            }
        }
        b
    }
}

/// A_i = Σ_j w_ij (x_i − x_j)(p_i − p_j)ᵀ of the spokes energy.
fn spokes_covariance(s: &Surface, x: &[Vec3], i: usize) -> Mat3 {
    let (pi, xi) = (s.rest(i), x[i]);
    let mut a = [[0.0f64; 3]; 3];
    for (j, w) in s.neighbours(i) {
        accumulate(&mut a, w, sub(xi, x[j as usize]), sub(pi, s.rest(j as usize)));
    }
    a
}

/// Adds the spokes energy's right-hand side at node i to `b`: Σ_j ½ w_ij (R_i + R_j)(p_i − p_j), and
/// w_ij x_j for the `known` neighbours.
fn spokes_right_side(
    s: &Surface,
    rotations: &[Quat],
    x: &[Vec3],
    known: impl Fn(usize) -> bool,
    i: usize,
    b: &mut Vec3,
) {
    // Σ_j ½ w_ij R_i e_ij = ½ R_i Σ_j w_ij e_ij: R_i once; each R_j e_ij by its quaternion rather than a stored
    // matrix per node (72 MB at a million).
    let mut spokes = [0.0; 3];
    for (j, w) in s.neighbours(i) {
        let j = j as usize;
        let e = sub(s.rest(i), s.rest(j));
        let r = rotate(rotations[j], e);
        for c in 0..3 {
            spokes[c] += w * e[c];
            b[c] += 0.5 * w * r[c];
        }
        if known(j) {
            for c in 0..3 {
                b[c] += w * x[j][c];
            }
        }
    }
    let own = rotate(rotations[i], spokes);
    for c in 0..3 {
        b[c] += 0.5 * own[c];
    }
}

/// v rotated by the unit quaternion q = (w, u): v + w t + u × t with t = 2 u × v.
fn rotate([w, ux, uy, uz]: Quat, v: Vec3) -> Vec3 {
    let u = [ux, uy, uz];
    let t = cross(u, v).map(|c| 2.0 * c);
    let ut = cross(u, t);
    [0, 1, 2].map(|k| v[k] + w * t[k] + ut[k])
}

/// The global step's shift for data weight λ: ½λd̄ (the module's derivation; SPEC 8's energy has λd̄).
fn data_shift(surface: &Surface, lambda: f64) -> f64 {
    0.5 * lambda * surface.mean_diagonal()
}

/// a += w · u vᵀ.
fn accumulate(a: &mut Mat3, w: f64, u: Vec3, v: Vec3) {
    for r in 0..3 {
        for c in 0..3 {
            a[r][c] += w * u[r] * v[c];
        }
    }
}

/// The harmonic baseline (SPEC 8): the handles' displacements spread over the free nodes so that the
/// displacement is harmonic under the same clamped Laplacian, handles exact. Components without a handle and
/// vertices in no face stay put.
pub fn harmonic_deform(surface: &Surface, targets: &[Option<Point3>]) -> Result<Vec<Point3>, GeomError> {
    if targets.len() != surface.vertex_count() {
        return Err(GeomError::Solver(format!("{} targets for {} vertices", targets.len(), surface.vertex_count())));
    }
    let marked: Vec<bool> = targets.iter().map(Option::is_some).collect();
    let arap = Arap::new(surface, &marked, 0.0)?;
    let fixed = arap.node_targets(targets);
    let displacement: Vec<Vec3> =
        fixed.iter().enumerate().map(|(i, t)| t.map_or([0.0; 3], |t| sub(t, surface.rest(i)))).collect();
    let system = &arap.system;
    // Σ_j w_ij (d_i − d_j) = 0 at every free node: the known neighbours' displacements go to the right.
    let mut rhs: Vec<Vec3> = system
        .unknowns
        .iter()
        .map(|&i| {
            let mut b = [0.0; 3];
            for (j, w) in surface.neighbours(i as usize) {
                if system.index[j as usize] == u32::MAX {
                    for c in 0..3 {
                        b[c] += w * displacement[j as usize][c];
                    }
                }
            }
            b
        })
        .collect();
    let mut d = vec![[0.0; 3]; rhs.len()];
    system.solve(surface, &mut rhs, &mut d);
    let mut x: Vec<Vec3> = (0..surface.node_count()).map(|i| add(surface.rest(i), displacement[i])).collect();
    for (i, d) in system.unknowns.iter().map(|&i| i as usize).zip(d) {
        x[i] = add(surface.rest(i), d);
    }
    Ok(surface.to_vertices(&x))
}

/// argmax over rotations R of tr(Rᵀ A), by rotating `q` by ω until ω vanishes. With M = A Rᵀ, the gradient
/// is g = Σ_k r_k × a_k (columns r_k of R, a_k of A) and the Hessian tr(M)·I − sym(M): a Newton step
/// ω = H⁻¹ g where H is positive definite (near the optimum), else Müller et al.'s step g / |tr M|.
fn closest_rotation(a: &Mat3, mut q: Quat) -> Quat {
    let size = a.iter().flatten().map(|v| v * v).sum::<f64>().sqrt();
    if size == 0.0 || !size.is_finite() {
        return q;
    }
    for _ in 0..ROTATION_STEPS {
        let r = quaternion_matrix(q);
        let mut m = [[0.0; 3]; 3]; // A Rᵀ
        for i in 0..3 {
            for j in 0..3 {
                m[i][j] = a[i][0] * r[j][0] + a[i][1] * r[j][1] + a[i][2] * r[j][2];
            }
        }
        let g = [m[2][1] - m[1][2], m[0][2] - m[2][0], m[1][0] - m[0][1]];
        let trace = m[0][0] + m[1][1] + m[2][2];
        let h = [0, 1, 2].map(|i| [0, 1, 2].map(|j| (if i == j { trace } else { 0.0 }) - 0.5 * (m[i][j] + m[j][i])));
        let newton = solve_positive(&h, g, 1e-9 * size);
        let omega = newton.unwrap_or_else(|| g.map(|c| c / (trace.abs() + 1e-9 * size)));
        let angle = (omega[0] * omega[0] + omega[1] * omega[1] + omega[2] * omega[2]).sqrt();
        if angle < 1e-13 {
            break;
        }
        // A Newton step is only trusted up to a quarter turn.
        let clamped = angle.min(std::f64::consts::FRAC_PI_2);
        let (sin, cos) = half_angle_sin_cos(clamped);
        let scale = sin / angle;
        let axis = omega.map(|c| c * scale);
        q = normalized(multiply([cos, axis[0], axis[1], axis[2]], q));
        // Newton converges quadratically: after a step this small what is left is of its square's order
        // (~1e-12), so the evaluations that would only shrink it further are skipped (a quarter of them on the
        // fox's refinement; its output is the same f32 bits).
        if newton.is_some() && angle < NEWTON_LAST_STEP {
            break;
        }
    }
    q
}

/// The Newton step of a rotation fit after which the fit stops (see `closest_rotation`).
const NEWTON_LAST_STEP: f64 = 1e-6;

/// (sin θ/2, cos θ/2); below 1e-3 by their Taylor series (errors under 3e-15 and 3e-19), which a warm fit's
/// every step is, without the libm call.
fn half_angle_sin_cos(theta: f64) -> (f64, f64) {
    if theta < 1e-3 {
        let t2 = theta * theta;
        (0.5 * theta * (1.0 - t2 / 24.0), 1.0 - t2 / 8.0)
    } else {
        (0.5 * theta).sin_cos()
    }
}

/// H⁻¹ g when the symmetric H is positive definite with every pivot above `floor`.
fn solve_positive(h: &Mat3, g: Vec3, floor: f64) -> Option<Vec3> {
    let minor = h[0][0] * h[1][1] - h[0][1] * h[1][0];
    let cof = [
        h[1][1] * h[2][2] - h[1][2] * h[2][1],
        h[1][2] * h[2][0] - h[1][0] * h[2][2],
        h[1][0] * h[2][1] - h[1][1] * h[2][0],
    ];
    let det = h[0][0] * cof[0] + h[0][1] * cof[1] + h[0][2] * cof[2];
    if !(h[0][0] > floor && minor > floor * h[0][0] && det > floor * minor) {
        return None;
    }
    let inv = [
        [cof[0], h[0][2] * h[2][1] - h[0][1] * h[2][2], h[0][1] * h[1][2] - h[0][2] * h[1][1]],
        [cof[1], h[0][0] * h[2][2] - h[0][2] * h[2][0], h[0][2] * h[1][0] - h[0][0] * h[1][2]],
        [cof[2], h[0][1] * h[2][0] - h[0][0] * h[2][1], h[0][0] * h[1][1] - h[0][1] * h[1][0]],
    ];
    let scale = 1.0 / det;
    Some([0, 1, 2].map(|i| (inv[i][0] * g[0] + inv[i][1] * g[1] + inv[i][2] * g[2]) * scale))
}

/// Hamilton product: the rotation of `p` after that of `q`.
fn multiply(p: Quat, q: Quat) -> Quat {
    [
        p[0] * q[0] - p[1] * q[1] - p[2] * q[2] - p[3] * q[3],
        p[0] * q[1] + p[1] * q[0] + p[2] * q[3] - p[3] * q[2],
        p[0] * q[2] - p[1] * q[3] + p[2] * q[0] + p[3] * q[1],
        p[0] * q[3] + p[1] * q[2] - p[2] * q[1] + p[3] * q[0],
    ]
}

fn normalized(q: Quat) -> Quat {
    let scale = 1.0 / (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    q.map(|c| c * scale)
}

/// The rotation matrix of a unit quaternion (w, x, y, z).
fn quaternion_matrix([w, x, y, z]: Quat) -> Mat3 {
    [
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
        [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
        [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)],
    ]
}

#[cfg(test)]
fn mul(r: &Mat3, e: Vec3) -> Vec3 {
    [0, 1, 2].map(|k| r[k][0] * e[0] + r[k][1] * e[1] + r[k][2] * e[2])
}

fn add(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

#[cfg(test)]
mod tests;
