//! Normals for written files: recomputed from the new positions, grouped as the input's normals were.
//!
//! A normal in a file belongs to some face corners: an OBJ `vn` to the corners that name it, a glTF or PLY
//! vertex normal to the corners of its vertex. Its new value is the area-weighted mean of the deformed faces'
//! normals over those corners, so a smooth normal stays smooth, a flat one (one face's corners) stays flat, and
//! a hard edge (two normals at one position) stays hard. For per-vertex normals, copies of a vertex at a seam
//! whose rest normals agree are one group, so a UV seam does not show as a shading crease.

use std::collections::HashMap;

use crate::laplacian::weld;
use crate::mesh::triangle_cross;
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

/// Normal groups of per-vertex normals: vertices at the same position whose `rest_normals` agree share a group
/// (numbered in order of first appearance). Returns the group of every vertex and the number of groups.
pub fn vertex_normal_groups(vertices: &[Point3], rest_normals: &[Point3]) -> (Vec<u32>, usize) {
    assert_eq!(vertices.len(), rest_normals.len(), "one rest normal per vertex");
    let (node_of, _) = weld(vertices);
    let mut at_node: HashMap<u32, Vec<(u32, Point3)>> = HashMap::new();
    let mut groups = 0u32;
    let group_of = node_of
        .iter()
        .zip(rest_normals)
        .map(|(&node, &n)| {
            let n = unit(n);
            let list = at_node.entry(node).or_default();
            match list.iter().find(|(_, m)| n[0] * m[0] + n[1] * m[1] + n[2] * m[2] > SAME_NORMAL) {
                Some(&(g, _)) => g,
                None => {
                    list.push((groups, n));
                    groups += 1;
                    groups - 1
                }
            }
        })
        .collect();
    (group_of, groups as usize)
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
    fn folded() -> (Vec<Point3>, Vec<[u32; 3]>) {
        (vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]], vec![[0, 1, 2], [0, 2, 3]])
    }

    #[test]
    fn flat_and_shared_groups() {
        let (v, f) = folded();
        // Group 0: every corner (smooth); groups 1, 2: one face each (flat).
        let shared = grouped_normals(&v, &f, &[0; 6], 1);
        assert_eq!(shared, vec![[0.0, 0.0, 1.0]]);
        let flat = grouped_normals(&v, &f, &[1, 1, 1, 2, 2, 2], 3);
        assert_eq!(flat, vec![[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]);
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
