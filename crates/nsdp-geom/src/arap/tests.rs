//! Tests of the ARAP solver (`super`): energies, rotations, handles, the data term.

use super::*;
use crate::{Mesh, Rng};

fn rotation(axis: Vec3, angle: f64) -> Mat3 {
    let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
    let (x, y, z) = (axis[0] / n, axis[1] / n, axis[2] / n);
    let (s, c) = angle.sin_cos();
    let t = 1.0 - c;
    [
        [t * x * x + c, t * x * y - s * z, t * x * z + s * y],
        [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
        [t * x * z - s * y, t * y * z + s * x, t * z * z + c],
    ]
}

#[test]
fn rotation_fit_recovers_a_rotation_and_never_a_reflection() {
    let mut rng = Rng::new(3);
    for case in 0..50 {
        let r0 = rotation([rng.next_f64() - 0.5, rng.next_f64() - 0.5, rng.next_f64() - 0.5], 3.0 * rng.next_f64());
        let mut m = [[0.0; 3]; 3]; // Σ b aᵀ with b = R0 a
        for _ in 0..6 {
            let a = [rng.next_f64() - 0.5, rng.next_f64() - 0.5, rng.next_f64() - 0.5];
            let b = mul(&r0, a);
            for r in 0..3 {
                for c in 0..3 {
                    m[r][c] += b[r] * a[c];
                }
            }
        }
        let r = quaternion_matrix(closest_rotation(&m, [1.0, 0.0, 0.0, 0.0]));
        for i in 0..3 {
            for j in 0..3 {
                assert!((r[i][j] - r0[i][j]).abs() < 1e-9, "case {case}: {r:?} vs {r0:?}");
            }
        }
        // A mirrored edge map: still a rotation (det +1).
        let mirrored = [m[0], m[1], m[2].map(|c| -c)];
        let r = quaternion_matrix(closest_rotation(&mirrored, [1.0, 0.0, 0.0, 0.0]));
        let det = r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1]) - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
            + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]);
        assert!((det - 1.0).abs() < 1e-9, "det {det}");
    }
}

/// A closed, bumpy, irregular sphere-like mesh (an icosahedron subdivided twice, radii jittered).
pub(crate) fn blob() -> Mesh {
    let t = (1.0 + 5f64.sqrt()) / 2.0;
    let mut v: Vec<Vec3> = vec![
        [-1.0, t, 0.0],
        [1.0, t, 0.0],
        [-1.0, -t, 0.0],
        [1.0, -t, 0.0],
        [0.0, -1.0, t],
        [0.0, 1.0, t],
        [0.0, -1.0, -t],
        [0.0, 1.0, -t],
        [t, 0.0, -1.0],
        [t, 0.0, 1.0],
        [-t, 0.0, -1.0],
        [-t, 0.0, 1.0],
    ];
    let mut f: Vec<[u32; 3]> = vec![
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    for _ in 0..2 {
        let mut mid = std::collections::HashMap::new();
        let mut faces = Vec::new();
        for tri in &f {
            let mut m = [0u32; 3];
            for k in 0..3 {
                let (a, b) = (tri[k].min(tri[(k + 1) % 3]), tri[k].max(tri[(k + 1) % 3]));
                m[k] = *mid.entry((a, b)).or_insert_with(|| {
                    let (p, q) = (v[a as usize], v[b as usize]);
                    v.push([(p[0] + q[0]) / 2.0, (p[1] + q[1]) / 2.0, (p[2] + q[2]) / 2.0]);
                    (v.len() - 1) as u32
                });
            }
            faces.extend([[tri[0], m[0], m[2]], [tri[1], m[1], m[0]], [tri[2], m[2], m[1]], [m[0], m[1], m[2]]]);
        }
        f = faces;
    }
    let mut rng = Rng::new(11);
    let vertices = v
        .iter()
        .map(|p| {
            let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
            let s = (0.8 + 0.4 * rng.next_f64()) / r;
            [(p[0] * s * 1.5) as f32, (p[1] * s) as f32, (p[2] * s * 0.7) as f32]
        })
        .collect();
    Mesh { vertices, faces: f }
}

fn max_distance(a: &[Point3], b: &[Point3]) -> f32 {
    a.iter().zip(b).map(|(p, q)| (0..3).map(|c| (p[c] - q[c]).powi(2)).sum::<f32>().sqrt()).fold(0.0, f32::max)
}

fn apply(r: &Mat3, shift: Vec3, p: Point3) -> Point3 {
    let q = mul(r, p.map(f64::from));
    [0, 1, 2].map(|c| (q[c] + shift[c]) as f32)
}

#[test]
fn handles_at_rest_give_the_source() {
    let mesh = blob();
    let s = Surface::new(&mesh);
    let mask: Vec<bool> = (0..mesh.vertices.len()).map(|i| i % 7 == 0).collect();
    let targets: Vec<Option<Point3>> = mesh.vertices.iter().zip(&mask).map(|(p, &m)| m.then_some(*p)).collect();
    let out = Arap::new(&s, &mask, 0.0).unwrap().solve(&targets, None, 10).unwrap();
    assert!(max_distance(&out, &mesh.vertices) < 1e-6);
    let out = harmonic_deform(&s, &targets).unwrap();
    assert!(max_distance(&out, &mesh.vertices) < 1e-6);
}

/// `mesh` moved rigidly, every fifth vertex a handle, and their targets on the moved mesh.
fn rigid_handles(mesh: &Mesh) -> (Vec<Point3>, Vec<bool>, Vec<Option<Point3>>) {
    let (r, shift) = (rotation([0.3, 1.0, -0.2], 0.6), [0.5, -0.2, 1.0]);
    let rigid: Vec<Point3> = mesh.vertices.iter().map(|&p| apply(&r, shift, p)).collect();
    let mask: Vec<bool> = (0..mesh.vertices.len()).map(|i| i % 5 == 0).collect();
    let targets: Vec<Option<Point3>> = rigid.iter().zip(&mask).map(|(p, &m)| m.then_some(*p)).collect();
    (rigid, mask, targets)
}

#[test]
fn rigid_motion_of_the_handles_gives_a_rigid_output() {
    let mesh = blob();
    let s = Surface::new(&mesh);
    let (rigid, mask, targets) = rigid_handles(&mesh);
    // Refinement of an exact prediction: rigid after one iteration.
    let arap = Arap::new(&s, &mask, 0.01).unwrap();
    assert!(max_distance(&arap.solve(&targets, Some(&rigid), 1).unwrap(), &rigid) < 1e-5);
    // The baseline from the rest pose converges to the rigid motion.
    let arap = Arap::new(&s, &mask, 0.0).unwrap();
    let out = arap.solve(&targets, None, 300).unwrap();
    assert!(max_distance(&out, &rigid) < 1e-5, "{}", max_distance(&out, &rigid));
}

/// One equilateral triangle of side 1 (every ½ cot is c = 1/(2√3)), stretched to twice its size, R_0 a half
/// turn about x and R_1 = R_2 = I. Per edge e, ‖2e − R e‖² is 1 for R = I; under R_0 it is 1 for e = p₁ − p₀
/// (on the axis) and 7 for the two others. Spokes: c·(1 + 7) at node 0 and c·(1 + 1) at nodes 1 and 2, 12c.
/// Spokes and rims: ⅔c·(1 + 7 + 7) at node 0 and ⅔c·3 at each other node, 14c.
#[test]
fn energies_match_a_hand_computed_value() {
    let h = 3f32.sqrt() / 2.0;
    let mesh = Mesh { vertices: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.5, h, 0.0]], faces: vec![[0, 1, 2]] };
    let s = Surface::with_faces(&mesh);
    let x: Vec<Vec3> = (0..3).map(|i| s.rest(i).map(|c| 2.0 * c)).collect();
    let rotations = [[0.0, 1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]];
    let c = 1.0 / (2.0 * 3f64.sqrt());
    for (energy, want) in [(Energy::Spokes, 12.0 * c), (Energy::SpokesAndRims, 14.0 * c)] {
        let options = ArapOptions { energy, ..ArapOptions::default() };
        let arap = Arap::with_options(&s, &[false; 3], 0.0, options).unwrap();
        let e = arap.total_energy(&x, &rotations, None);
        assert!((e - want).abs() < 1e-6 * want, "{energy:?}: {e} vs {want}");
    }
    // Without its faces the surface cannot serve the spokes-and-rims energy.
    let options = ArapOptions { energy: Energy::SpokesAndRims, ..ArapOptions::default() };
    assert!(Arap::with_options(&Surface::new(&mesh), &[false; 3], 0.0, options).is_err());
}

/// Each local step (rotations for fixed x) and each global step (x for fixed rotations) lowers E, so E
/// after every iteration is no higher than after the one before: for both energies, both solvers, with and
/// without the data term. A right-hand side that did not belong to the energy would break this.
#[test]
fn every_iteration_lowers_the_energy() {
    let mesh = blob();
    let s = Surface::with_faces(&mesh);
    let (r, shift) = (rotation([0.3, 1.0, -0.2], 0.9), [0.5, -0.2, 1.0]);
    let mask: Vec<bool> = (0..mesh.vertices.len()).map(|i| i % 9 == 0).collect();
    // A non-rigid target: the handles rotated and pushed outward by a varying amount.
    let targets: Vec<Option<Point3>> = mesh
        .vertices
        .iter()
        .enumerate()
        .map(|(i, &p)| mask[i].then(|| apply(&r, shift, p.map(|c| c * (1.0 + 0.3 * (i % 4) as f32)))))
        .collect();
    let y: Vec<Point3> = mesh.vertices.iter().map(|&p| apply(&r, shift, p)).collect();
    for energy in [Energy::Spokes, Energy::SpokesAndRims] {
        for solver in [Solver::Direct, Solver::Multilevel] {
            for lambda in [0.0, 0.05] {
                let arap = Arap::with_options(&s, &mask, lambda, ArapOptions { energy, solver }).unwrap();
                let data = (lambda > 0.0).then_some(&y[..]);
                let yn = data.map(|y| s.to_nodes(y));
                let mut last = f64::INFINITY;
                for k in 1..=8 {
                    let (x, q) = arap.solve_nodes(&targets, data, k, &[]).unwrap();
                    let e = arap.total_energy(&x, &q, yn.as_deref());
                    assert!(e <= last * (1.0 + 1e-9), "{energy:?} {solver:?} λ {lambda}, iteration {k}: {e} > {last}");
                    last = e;
                }
            }
        }
    }
}

#[test]
fn spokes_and_rims_converges_to_the_rigid_motion_and_solvers_agree() {
    let mesh = blob();
    let s = Surface::with_faces(&mesh);
    let (rigid, mask, targets) = rigid_handles(&mesh);
    let mut outputs = Vec::new();
    for solver in [Solver::Direct, Solver::Multilevel] {
        let options = ArapOptions { energy: Energy::SpokesAndRims, solver };
        let arap = Arap::with_options(&s, &mask, 0.0, options).unwrap();
        let out = arap.solve(&targets, None, 300).unwrap();
        // The multilevel solve stops at a relative residual of 1e-6, so its fixed point is that close (2e-5
        // on this blob of size 3), not exact.
        let tolerance = if solver == Solver::Direct { 1e-5 } else { 1e-4 };
        assert!(max_distance(&out, &rigid) < tolerance, "{solver:?}: {}", max_distance(&out, &rigid));
        assert_eq!(arap.multilevel_stats().is_some(), solver == Solver::Multilevel);
        outputs.push(arap.solve(&targets, None, 10).unwrap());
    }
    // Ten iterations from the rest pose: the multilevel solve (relative residual 1e-6) stays with the
    // exact one.
    assert!(max_distance(&outputs[0], &outputs[1]) < 1e-4, "{}", max_distance(&outputs[0], &outputs[1]));
}

/// SPEC 8's energy written out from the mesh alone (w_ij = ½(cot α + cot β) per edge, d̄ the mean of
/// Σ_j w_ij, the data term λ·d̄·Σ‖x_i − y_i‖²), not from the solver's Laplacian: for the rotations of the
/// last local step, the global step's x minimises it over the free nodes, so its gradient there is zero.
/// With the data weight the solver had before (2λd̄ in this energy) ∂E/∂x_2[0] was 0.305.
#[test]
fn the_global_step_minimises_spec_8s_energy() {
    // A regular octahedron: every face equilateral, every weight cot 60° (none clamped).
    let vertices = vec![[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]];
    let faces = vec![[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]];
    let mesh = Mesh { vertices: [vertices, vec![[0.0, 0.0, -1.0]]].concat(), faces };
    let p: Vec<Vec3> = mesh.vertices.iter().map(|v| v.map(f64::from)).collect();
    let n = p.len();
    let mut w = vec![vec![0.0f64; n]; n];
    for f in &mesh.faces {
        for k in 0..3 {
            let (a, b, c) = (f[k] as usize, f[(k + 1) % 3] as usize, f[(k + 2) % 3] as usize);
            let (u, v) = (sub(p[a], p[c]), sub(p[b], p[c]));
            let cross = [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]];
            let half_cot = 0.5 * crate::mesh::dot(u, v) / crate::mesh::norm(cross);
            w[a][b] += half_cot;
            w[b][a] += half_cot;
        }
    }
    let d_bar = w.iter().map(|row| row.iter().sum::<f64>()).sum::<f64>() / n as f64;
    let lambda = 0.5;
    // Vertex 0 held, vertex 1 (opposite) pulled; the prediction y a smooth distortion of the source.
    let handles: Vec<bool> = (0..n).map(|i| i < 2).collect();
    let targets = [Some(mesh.vertices[0]), Some([-1.4, 0.3, 0.2]), None, None, None, None];
    let y: Vec<Point3> = mesh.vertices.iter().map(|&[a, b, c]| [a + 0.2 * b, b - 0.1 * c * c, c + 0.15 * a]).collect();
    let surface = Surface::new(&mesh);
    assert!((surface.mean_diagonal() - d_bar).abs() < 1e-9 && surface.node_count() == n);
    let arap = Arap::new(&surface, &handles, lambda).unwrap();
    let (x, rotations) = arap.solve_nodes(&targets, Some(&y), 3, &[]).unwrap();
    let y: Vec<Vec3> = y.iter().map(|v| v.map(f64::from)).collect();
    let energy = |x: &[Vec3]| {
        let mut e = 0.0;
        for i in 0..n {
            let r = quaternion_matrix(rotations[i]);
            for j in (0..n).filter(|&j| w[i][j] != 0.0) {
                let d = sub(sub(x[i], x[j]), mul(&r, sub(p[i], p[j])));
                e += w[i][j] * crate::mesh::dot(d, d);
            }
            let d = sub(x[i], y[i]);
            e += lambda * d_bar * crate::mesh::dot(d, d);
        }
        e
    };
    let h = 1e-5;
    for i in 2..n {
        for c in 0..3 {
            let moved = |by: f64| {
                let mut x = x.clone();
                x[i][c] += by;
                energy(&x)
            };
            let gradient = (moved(h) - moved(-h)) / (2.0 * h);
            assert!(gradient.abs() < 1e-6, "∂E/∂x_{i}[{c}] = {gradient}");
        }
    }
    assert!(rotations.iter().any(|q| q[0] < 0.999), "the rotations are not all the identity");
}

/// The blob's vertices above a height as one handle region moved rigidly, with a prediction for the rest.
fn capped_blob() -> (Mesh, Vec<bool>, Vec<Option<Point3>>, Vec<Point3>) {
    let mesh = blob();
    let (r, shift) = (rotation([0.3, 1.0, -0.2], 0.6), [0.5, -0.2, 1.0]);
    let mask: Vec<bool> = mesh.vertices.iter().map(|p| p[1] > 0.2).collect();
    let targets = mesh.vertices.iter().zip(&mask).map(|(&p, &m)| m.then(|| apply(&r, shift, p))).collect();
    let y = mesh.vertices.iter().map(|&p| apply(&r, shift, [p[0] * 1.1, p[1], p[2] * 0.9])).collect();
    (mesh, mask, targets, y)
}

#[test]
fn rotations_inside_a_handle_region_are_not_fitted_and_change_nothing() {
    let (mesh, mask, targets, y) = capped_blob();
    let s = Surface::new(&mesh);
    for lambda in [0.0, 0.05] {
        let arap = Arap::new(&s, &mask, lambda).unwrap();
        let data = (lambda > 0.0).then_some(&y[..]);
        let (x, rotations) = arap.solve_nodes(&targets, data, 5, &[]).unwrap();
        let inside: Vec<usize> = (0..s.node_count()).filter(|&i| !arap.rotation_used(i)).collect();
        assert!(inside.len() > 10 && inside.len() < s.node_count() / 2, "{} nodes inside", inside.len());
        for &i in &inside {
            assert!(mask[i] && s.neighbours(i).all(|(j, _)| mask[j as usize]), "node {i}");
            assert_eq!(rotations[i], [1.0, 0.0, 0.0, 0.0]);
        }
        assert!((0..s.node_count()).filter(|&i| !mask[i]).all(|i| rotations[i][0] < 1.0));
        // Any rotation there gives the same output bits.
        let seeds: Vec<Option<Quat>> =
            (0..mesh.vertices.len()).map(|v| inside.contains(&s.node_of(v)).then_some([0.2, 0.9, -0.3, 0.1])).collect();
        let (seeded, _) = arap.solve_nodes(&targets, data, 5, &seeds).unwrap();
        assert!(x.iter().zip(&seeded).all(|(a, b)| a.map(f64::to_bits) == b.map(f64::to_bits)));
    }
}

/// The multilevel refinement (its global step started from x + (x − x_prev) and stopped at a relative
/// residual of 1e-6) stays with the direct one, and gives the same bits at one and two threads.
#[test]
fn multilevel_refinement_follows_the_direct_one_at_any_thread_count() {
    let (mesh, mask, targets, y) = capped_blob();
    let s = Surface::new(&mesh);
    for lambda in [0.0, 1e-4, 0.05] {
        let data = (lambda > 0.0).then_some(&y[..]);
        let solve = |solver, threads| {
            let arap = Arap::with_options(&s, &mask, lambda, ArapOptions { solver, ..ArapOptions::default() }).unwrap();
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| arap.solve(&targets, data, 20).unwrap())
        };
        let direct = solve(Solver::Direct, 1);
        let one = solve(Solver::Multilevel, 1);
        let two = solve(Solver::Multilevel, 2);
        assert!(one.iter().zip(&two).all(|(a, b)| a.map(f32::to_bits) == b.map(f32::to_bits)), "λ {lambda}");
        assert!(max_distance(&one, &direct) < 2e-5, "λ {lambda}: {}", max_distance(&one, &direct));
    }
}

/// The data term's node values are the node means of [`Surface::to_nodes`], bit for bit: welded copies that
/// agree (−0 among them), copies that differ.
#[test]
fn node_data_reads_the_node_means() {
    let v = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0]];
    let mesh = Mesh { vertices: v.to_vec(), faces: vec![[0, 1, 2], [5, 3, 4]] };
    let s = Surface::new(&mesh);
    // Vertices 0 and 5 are one node and agree; 2 and 3 are one node and differ.
    let values =
        vec![[-0.0, 0.1, 0.7], [0.3, -0.0, 1e-8], [0.2, 0.4, 0.6], [0.25, 0.4, 0.6], [1.0, 2.0, 3.0], [-0.0, 0.1, 0.7]];
    let nodes = s.to_nodes(&values);
    let data = NodeData::new(&s, &values, &nodes);
    assert_eq!(data.mixed.len(), 1);
    for (i, node) in nodes.iter().enumerate() {
        assert_eq!(data.at(i).map(f64::to_bits), node.map(f64::to_bits), "node {i}");
    }
}
