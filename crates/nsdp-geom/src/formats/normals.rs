//! Normals for written files, carried along with the deformation.
//!
//! A normal in a file belongs to some face corners: an OBJ `vn` to the corners that name it, a glTF or PLY
//! vertex normal to the corners of its vertex. The corners of one normal form a group, and the group's
//! geometric normal is the area-weighted mean of its faces' normals, so a smooth normal is the mean around its
//! vertex, a flat one (one face's corners) its face's, and a hard edge (two normals at one position) keeps two.
//! The written normal is the file's normal turned by the smallest rotation that takes the group's rest
//! geometric normal to its deformed one: an undeformed mesh keeps its normals bit for bit, and an artist's
//! hand-set normals keep their offset from the surface. For per-vertex normals, copies of a vertex at a seam
//! whose rest normals agree are one group, so a UV seam does not show as a shading crease.

use crate::mesh::triangle_cross;
use crate::weld::weld;
use crate::Point3;

/// Cosine above which two rest normals at one position count as the same smooth normal.
const SAME_NORMAL: f32 = 0.999;

/// The unit normal of each of `groups` corner groups: `corner_group[3 f + k]` is the group of corner `k` of
/// face `f` (`u32::MAX`: none). A group whose faces have no area keeps `[0, 0, 0]` (the caller decides).
pub fn grouped_normals(vertices: &[Point3], faces: &[[u32; 3]], corner_group: &[u32], groups: usize) -> Vec<Point3> {
    assert_eq!(corner_group.len(), faces.len() * 3, "one group per face corner");
    let mut sum = vec![[0.0f64; 3]; groups];
    for (f, face) in faces.iter().enumerate() {
        let c = triangle_cross(vertices[face[0] as usize], vertices[face[1] as usize], vertices[face[2] as usize]);
        if !c.iter().all(|x| x.is_finite()) {
            continue;
        }
        for &g in &corner_group[3 * f..3 * f + 3] {
            if let Some(s) = sum.get_mut(g as usize) {
                for k in 0..3 {
                    s[k] += c[k];
                }
            }
        }
    }
    sum.iter()
        .map(|s| {
            let n = (s[0] * s[0] + s[1] * s[1] + s[2] * s[2]).sqrt();
            if n > 0.0 && n.is_finite() {
                s.map(|x| (x / n) as f32)
            } else {
                [0.0; 3]
            }
        })
        .collect()
}

/// `normals` (one per file normal; `group_of[k]` its corner group) turned with the deformation from `rest` to
/// `moved` (same faces): see the module documentation. A group with no area at rest or after keeps its normals.
pub fn carry_normals(
    rest: &[Point3],
    moved: &[Point3],
    faces: &[[u32; 3]],
    corner_group: &[u32],
    group_of: &[u32],
    normals: &[Point3],
) -> Vec<Point3> {
    assert_eq!(group_of.len(), normals.len(), "one group per normal");
    let groups = group_of.iter().filter(|&&g| g != u32::MAX).map(|&g| g as usize + 1).max().unwrap_or(0);
    let before = grouped_normals(rest, faces, corner_group, groups);
    let after = grouped_normals(moved, faces, corner_group, groups);
    normals
        .iter()
        .zip(group_of)
        .map(|(&n, &g)| match (before.get(g as usize), after.get(g as usize)) {
            (Some(&a), Some(&b)) if a != [0.0; 3] && b != [0.0; 3] => rotate(n, a, b),
            _ => n,
        })
        .collect()
}

/// `n` turned by the smallest rotation taking unit `a` to unit `b` (Rodrigues with v = a × b, c = a · b):
/// n c + v × n + v (v · n) / (1 + c). Equal `a` and `b` give `n` exactly; opposite ones (c ≈ −1, no unique
/// smallest rotation) flip `n`.
fn rotate(n: Point3, a: Point3, b: Point3) -> Point3 {
    if a == b {
        return n;
    }
    let [a, b, n] = [a, b, n].map(|p| p.map(f64::from));
    let v = [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
    let c = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    if c <= -1.0 + 1e-9 {
        return n.map(|x| -x as f32);
    }
    let vxn = [v[1] * n[2] - v[2] * n[1], v[2] * n[0] - v[0] * n[2], v[0] * n[1] - v[1] * n[0]];
    let vn = v[0] * n[0] + v[1] * n[1] + v[2] * n[2];
    let k = vn / (1.0 + c);
    [0, 1, 2].map(|i| (n[i] * c + vxn[i] + v[i] * k) as f32)
}

/// Normal groups of per-vertex normals: vertices at the same position whose `rest_normals` agree share a group
/// (numbered in order of first appearance). Returns the group of every vertex and the number of groups.
pub fn vertex_normal_groups(vertices: &[Point3], rest_normals: &[Point3]) -> (Vec<u32>, usize) {
    assert_eq!(vertices.len(), rest_normals.len(), "one rest normal per vertex");
    let (node_of, rest) = weld(vertices);
    // The groups at each node as a linked list: the newest first, `next` links to the one made before.
    let mut head = vec![u32::MAX; rest.len()];
    let mut next: Vec<u32> = Vec::new();
    let mut normal_of: Vec<Point3> = Vec::new();
    let group_of = node_of
        .iter()
        .zip(rest_normals)
        .map(|(&node, &n)| {
            let n = unit(n);
            let mut g = head[node as usize];
            while g != u32::MAX {
                let m = normal_of[g as usize];
                if n[0] * m[0] + n[1] * m[1] + n[2] * m[2] > SAME_NORMAL {
                    return g;
                }
                g = next[g as usize];
            }
            let new = normal_of.len() as u32;
            normal_of.push(n);
            next.push(head[node as usize]);
            head[node as usize] = new;
            new
        })
        .collect();
    (group_of, normal_of.len())
}

fn unit(n: Point3) -> Point3 {
    let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
    if l > 0.0 && l.is_finite() {
        n.map(|c| c / l)
    } else {
        [0.0; 3]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A unit square in the plane z = 0: two triangles.
    fn square() -> (Vec<Point3>, Vec<[u32; 3]>) {
        (vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]], vec![[0, 1, 2], [0, 2, 3]])
    }

    #[test]
    fn flat_and_shared_groups() {
        let (v, f) = square();
        // Group 0: every corner (smooth); groups 1, 2: one face each (flat).
        let shared = grouped_normals(&v, &f, &[0; 6], 1);
        assert_eq!(shared, vec![[0.0, 0.0, 1.0]]);
        let flat = grouped_normals(&v, &f, &[1, 1, 1, 2, 2, 2], 3);
        assert_eq!(flat, vec![[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]);
    }

    #[test]
    fn normals_turn_with_the_surface_and_stay_put_without_motion() {
        let (v, f) = square();
        let tilted = [0.3f32, -0.2, 0.927_361_8];
        let normals = vec![tilted, [0.0, 0.0, 1.0]];
        let same = carry_normals(&v, &v, &f, &[0, 0, 0, 1, 1, 1], &[0, 1], &normals);
        assert_eq!(same, normals);
        // Rotate the square 90° about x: (x, y, z) ↦ (x, −z, y), so +z ↦ −y.
        let moved: Vec<Point3> = v.iter().map(|p| [p[0], -p[2], p[1]]).collect();
        let turned = carry_normals(&v, &moved, &f, &[0, 0, 0, 1, 1, 1], &[0, 1], &normals);
        let want = [tilted[0], -tilted[2], tilted[1]];
        for k in 0..3 {
            assert!((turned[0][k] - want[k]).abs() < 1e-6, "{turned:?}");
        }
        assert!((turned[1][2]).abs() < 1e-6 && (turned[1][1] + 1.0).abs() < 1e-6, "{turned:?}");
    }

    #[test]
    fn seam_copies_with_equal_normals_share_a_group_and_hard_edges_do_not() {
        let v = vec![[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]];
        let n = vec![[0.0, 0.0, 1.0], [0.0, 0.0, 2.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]];
        let (g, count) = vertex_normal_groups(&v, &n);
        assert_eq!(g, vec![0, 0, 1, 2]);
        assert_eq!(count, 3);
    }
}
