//! Handle files (SPEC 5): which vertices are dragged where, and their transfer to the encoder's point cloud.
//!
//! A file is parsed and validated on its own ([`HandleFile::parse`]); everything that needs the mesh (index
//! range, regions, spheres, conflicting motions) is checked by [`HandleFile::resolve`]. Every error names the
//! entry (`handles[3]`) and the key that is wrong.
//!
//! What depends on what (no file uses this one or one above it): parse -> file, error; resolve -> file, error,
//! rotation. The parsed file's types (file) and the error sit below both the parser and the resolver, which
//! add their `HandleFile` methods.

mod error;
mod file;
mod parse;
mod resolve;
mod rotation;

pub use error::HandleError;
pub use file::{region_names, HandleFile, Region, Space, REGION_RANGE};
pub(crate) use parse::{check_keys, kind, parse_handles, parse_space, read_json};
pub use resolve::{HandleMiss, VertexHandles};
pub use rotation::Rotation;
pub(crate) use rotation::{slerp, IDENTITY};

#[cfg(test)]
mod tests {
    use super::file::Motion;
    use super::*;
    use nsdp_geom::{Mesh, Point3, Similarity, UpAxis};

    #[test]
    fn miss_is_rms_and_max_over_the_handle_vertices_only() {
        let handles = VertexHandles::translations(vec![Some([0.0, 0.0, 0.0]), None, Some([1.0, 0.0, 0.0])]);
        let miss = handles.miss(&[[0.0, 3.0, 0.0], [9.0, 9.0, 9.0], [1.0, 0.0, 4.0]]);
        assert!((miss.rms - 12.5f32.sqrt()).abs() < 1e-6 && miss.max == 4.0 && miss.count == 2, "{miss:?}");
        let none = HandleMiss { count: 0, rms: 0.0, max: 0.0 };
        assert_eq!(VertexHandles::translations(vec![None]).miss(&[[1.0; 3]]), none);
    }

    /// 5×5×5 grid over [-0.5, 0.5]³ (spacing 0.25), vertex i = (x, y, z) with x slowest; faces are one strip.
    fn grid_mesh() -> Mesh {
        let c = |i: u32| i as f32 * 0.25 - 0.5;
        let mut vertices = Vec::new();
        for i in 0..5 {
            for j in 0..5 {
                for k in 0..5 {
                    vertices.push([c(i), c(j), c(k)]);
                }
            }
        }
        let faces = (0..123u32).map(|i| [i, i + 1, i + 2]).collect();
        Mesh { vertices, faces }
    }

    fn resolve(json: &str, mesh: &Mesh, sim: &Similarity) -> Result<VertexHandles, String> {
        HandleFile::parse(json).and_then(|h| h.resolve(mesh, sim)).map_err(|e| e.to_string())
    }

    fn selected(json: &str) -> Vec<usize> {
        let h = resolve(json, &grid_mesh(), &Similarity::identity()).unwrap();
        (0..h.targets.len()).filter(|&i| h.targets[i].is_some()).collect()
    }

    fn err(json: &str) -> String {
        resolve(json, &grid_mesh(), &Similarity::identity()).unwrap_err()
    }

    fn grid_filter(f: impl Fn(Point3) -> bool) -> Vec<usize> {
        grid_mesh().vertices.iter().enumerate().filter(|(_, &p)| f(p)).map(|(i, _)| i).collect()
    }

    #[test]
    fn spec_example_parses() {
        let json = r#"{ "space": "mesh", "handles": [
            { "vertices": [812, 813, 840], "offset": [0.0, 0.02, 0.10] },
            { "vertices": [12], "target": [0.31, -0.2, 0.05] },
            { "region": "head", "offset": [0.0, -0.05, 0.08] },
            { "sphere": { "center": [0.1, 0.3, -0.2], "radius": 0.04 }, "offset": [0.0, 0.0, 0.05] },
            { "region": "feet" } ] }"#;
        let h = HandleFile::parse(json).unwrap();
        assert_eq!(h.space(), Space::Mesh);
        assert_eq!(h.entries.len(), 5);
        assert_eq!(h.entries[4].motion, Motion::Pinned);
        assert_eq!(HandleFile::parse(r#"{"handles": []}"#).unwrap().space(), Space::Mesh);
    }

    #[test]
    fn region_head_is_min_y_slab() {
        assert_eq!(selected(r#"{"handles": [{"region": "head"}]}"#), grid_filter(|p| p[1] == -0.5));
    }

    #[test]
    fn region_tail_is_max_y_slab() {
        assert_eq!(selected(r#"{"handles": [{"region": "tail"}]}"#), grid_filter(|p| p[1] == 0.5));
    }

    #[test]
    fn region_feet_is_min_z_slab() {
        assert_eq!(selected(r#"{"handles": [{"region": "feet"}]}"#), grid_filter(|p| p[2] == -0.5));
    }

    #[test]
    fn region_each_foot_is_a_quadrant_of_the_feet() {
        let cases = [
            ("front-left-foot", true, true),
            ("front-right-foot", false, true),
            ("back-left-foot", true, false),
            ("back-right-foot", false, false),
        ];
        for (name, left, front) in cases {
            let want = grid_filter(|p| {
                p[2] == -0.5
                    && (if left { p[0] > 0.0 } else { p[0] < 0.0 })
                    && (if front { p[1] < 0.0 } else { p[1] > 0.0 })
            });
            assert_eq!(want.len(), 4);
            assert_eq!(selected(&format!(r#"{{"handles": [{{"region": "{name}"}}]}}"#)), want, "{name}");
        }
    }

    #[test]
    fn regions_use_the_normalised_source() {
        // The same grid in y-up input units, shifted and scaled: regions must select the same vertices.
        let grid = grid_mesh();
        let sim = Similarity::new([3.0, -1.0, 2.0], 0.5, UpAxis::Y);
        let raw = Mesh { vertices: grid.vertices.iter().map(|&p| sim.inverse(p)).collect(), faces: grid.faces.clone() };
        for name in ["head", "tail", "feet", "back-left-foot"] {
            let json = format!(r#"{{"handles": [{{"region": "{name}"}}]}}"#);
            let on_raw = HandleFile::parse(&json).unwrap().resolve(&raw, &sim).unwrap();
            let on_model = HandleFile::parse(&json).unwrap().resolve(&grid, &Similarity::identity()).unwrap();
            let sel = |h: &VertexHandles| h.targets.iter().map(|t| t.is_some()).collect::<Vec<_>>();
            assert_eq!(sel(&on_raw), sel(&on_model), "{name}");
        }
    }

    #[test]
    fn mesh_space_motions_are_mapped_to_model_space() {
        let grid = grid_mesh();
        let sim = Similarity::new([1.0, 2.0, 3.0], 2.0, UpAxis::Y);
        // Input-unit mesh whose model-space image is the grid.
        let raw = Mesh { vertices: grid.vertices.iter().map(|&p| sim.inverse(p)).collect(), faces: grid.faces.clone() };
        let v = 62; // grid centre (0, 0, 0) in model space
        let json = format!(
            r#"{{"handles": [{{"vertices": [{v}], "offset": [0.0, 0.1, 0.0]}}, {{"vertices": [0], "target": [1.0, 2.5, 3.0]}},
               {{"sphere": {{"center": [1.0, 2.0, 3.125]}}, "radius": 0.1}}]}}"#
        );
        assert!(HandleFile::parse(&json).is_err(), "radius outside sphere must be rejected");
        let json = format!(
            r#"{{"handles": [{{"vertices": [{v}], "offset": [0.0, 0.1, 0.0]}}, {{"vertices": [0], "target": [1.0, 2.5, 3.0]}},
               {{"sphere": {{"center": [1.0, 2.0, 3.125], "radius": 0.01}}, "offset": [0.0, 0.0, 0.05]}}]}}"#
        );
        let h = HandleFile::parse(&json).unwrap().resolve(&raw, &sim).unwrap();
        // y offset 0.1 in y-up input = +z 0.2 in model space.
        let t = h.targets[v].unwrap();
        assert!((t[0]).abs() < 1e-6 && t[1].abs() < 1e-6 && (t[2] - 0.2).abs() < 1e-6, "{t:?}");
        // target (1, 2.5, 3) = centre + 0.5 up → model (0, 0, 1).
        let t = h.targets[0].unwrap();
        assert!(t[0].abs() < 1e-6 && t[1].abs() < 1e-6 && (t[2] - 1.0).abs() < 1e-6, "{t:?}");
        // Sphere at input (1, 2, 3.125): model (0, -0.25, 0) = vertex (x=0, y=-0.25, z=0) = index 57,
        // radius 0.01 input = 0.02 model: that vertex only. Offset +z input = −y model ×2.
        assert_eq!(h.count(), 3);
        let t = h.targets[57].unwrap();
        assert!(t[0].abs() < 1e-6 && (t[1] + 0.35).abs() < 1e-6 && t[2].abs() < 1e-6, "{t:?}");
    }

    #[test]
    fn model_space_motions_are_used_as_given() {
        let grid = grid_mesh();
        let sim = Similarity::new([1.0, 2.0, 3.0], 2.0, UpAxis::Z);
        let raw = Mesh { vertices: grid.vertices.iter().map(|&p| sim.inverse(p)).collect(), faces: grid.faces.clone() };
        let json = r#"{"space": "model", "handles": [{"vertices": [62], "offset": [0.0, 0.1, 0.0]},
            {"sphere": {"center": [0.5, 0.5, 0.5], "radius": 0.01}, "target": [9.0, 8.0, 7.0]}]}"#;
        let h = HandleFile::parse(json).unwrap().resolve(&raw, &sim).unwrap();
        let t = h.targets[62].unwrap();
        assert!(t[0].abs() < 1e-6 && (t[1] - 0.1).abs() < 1e-6 && t[2].abs() < 1e-6, "{t:?}");
        assert_eq!(h.targets[124], Some([9.0, 8.0, 7.0]));
    }

    #[test]
    fn pinned_vertices_keep_their_model_position() {
        let h = resolve(r#"{"handles": [{"vertices": [5, 7]}]}"#, &grid_mesh(), &Similarity::identity()).unwrap();
        assert_eq!(h.targets[5], Some(grid_mesh().vertices[5]));
        assert_eq!(h.targets[6], None);
        assert_eq!(h.count(), 2);
    }

    #[test]
    fn same_motion_twice_is_allowed() {
        let json = r#"{"handles": [{"region": "head"}, {"vertices": [0]}, {"vertices": [0, 0], "offset": [0, 0, 0]}]}"#;
        assert_eq!(selected(json).len(), 25);
    }

    #[test]
    fn error_unknown_key() {
        assert!(err(r#"{"handles": [], "extra": 1}"#).contains("top level: unknown key \"extra\""));
        assert!(err(r#"{"handles": [{"vertices": [1]}, {"vertices": [1], "ofset": [0,0,0]}]}"#)
            .contains("handles[1]: unknown key \"ofset\""));
        assert!(err(r#"{"handles": [{"sphere": {"center": [0,0,0], "radius": 1, "r": 2}}]}"#)
            .contains("handles[0].sphere: unknown key \"r\""));
    }

    #[test]
    fn error_index_out_of_range() {
        let e = err(r#"{"handles": [{"vertices": [3, 125]}]}"#);
        assert!(
            e.contains("handles[0].vertices[1]: vertex index 125 is out of range (the mesh has 125 vertices)"),
            "{e}"
        );
        assert!(err(r#"{"handles": [{"vertices": [18446744073709551615]}]}"#).contains("out of range"));
        assert!(err(r#"{"handles": [{"vertices": [-1]}]}"#)
            .contains("handles[0].vertices[0]: must be a non-negative integer"));
        assert!(err(r#"{"handles": [{"vertices": [1.5]}]}"#).contains("non-negative integer"));
    }

    #[test]
    fn error_empty_selection() {
        assert!(err(r#"{"handles": [{"vertices": []}]}"#).contains("handles[0].vertices: empty selection"));
        assert!(err(r#"{"handles": [{"sphere": {"center": [0.1, 0.1, 0.1], "radius": 0.05}}]}"#)
            .contains("handles[0].sphere: selects no vertex"));
        // A flat mesh at z = 0 with all y equal: "feet" still selects (everything), a far sphere does not.
        let flat = Mesh { vertices: vec![[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]], faces: vec![[0, 1, 2]] };
        let e = resolve(r#"{"handles": [{"region": "front-left-foot"}]}"#, &flat, &Similarity::identity()).unwrap_err();
        assert!(e.contains("handles[0].region: \"front-left-foot\" selects no vertex"), "{e}");
        assert!(err(r#"{"handles": [{"offset": [0, 0, 1]}]}"#).contains("handles[0]: selects nothing"));
    }

    #[test]
    fn error_target_with_several_vertices() {
        assert!(err(r#"{"handles": [{"vertices": [1, 2], "target": [0, 0, 0]}]}"#)
            .contains("handles[0].target: a target moves a single vertex"));
        assert!(err(r#"{"handles": [{"region": "head", "target": [0, 0, 0]}]}"#).contains("this entry selects 25"));
        // One vertex selected by a sphere is fine.
        assert_eq!(
            selected(r#"{"handles": [{"sphere": {"center": [0, 0, 0], "radius": 0.1}, "target": [0, 0, 1]}]}"#),
            vec![62]
        );
    }

    #[test]
    fn error_non_finite_numbers() {
        assert!(err(r#"{"handles": [{"vertices": [1], "offset": [0, 1e39, 0]}]}"#)
            .contains("handles[0].offset: must be a list of 3 finite numbers"));
        assert!(err(r#"{"handles": [{"vertices": [1], "target": [0, 0]}]}"#)
            .contains("handles[0].target: must be a list of 3 finite numbers"));
        assert!(err(r#"{"handles": [{"vertices": [1], "offset": [0, "a", 0]}]}"#).contains("finite numbers"));
        assert!(err(r#"{"handles": [{"sphere": {"center": [0, 0, 1e300], "radius": 1}}]}"#)
            .contains("handles[0].sphere.center"));
        assert!(err(r#"{"handles": [{"sphere": {"center": [0, 0, 0], "radius": 0}}]}"#)
            .contains("handles[0].sphere.radius: must be a finite number > 0"));
        assert!(err(r#"{"handles": [{"vertices": [1], "offset": [0, NaN, 0]}]}"#).contains("invalid JSON"));
        // Finite in the file but overflowing once mapped to model space.
        let sim = Similarity::new([0.0; 3], 1e30, UpAxis::Z);
        let e = resolve(r#"{"handles": [{"vertices": [1], "offset": [0, 1e20, 0]}]}"#, &grid_mesh(), &sim).unwrap_err();
        assert!(e.contains("not finite in model space"), "{e}");
        // Finite in float32 but far beyond the mesh: the networks would overflow (found by the API fuzzer).
        let e = err(r#"{"space": "model", "handles": [{"vertices": [3], "target": [0.1, 0.2, -0.31e39]}]}"#);
        assert!(e.contains("handles[0]: the target of vertex 3 lies 3.100e38 model units"), "{e}");
        assert!(resolve(
            r#"{"space": "model", "handles": [{"vertices": [3], "target": [0, 0, 9999]}]}"#,
            &grid_mesh(),
            &Similarity::identity()
        )
        .is_ok());
    }

    #[test]
    fn error_conflicting_motions() {
        let e = err(r#"{"handles": [{"vertices": [3, 4], "offset": [0, 0, 0.1]}, {"region": "head"}]}"#);
        assert!(e.contains("vertex 3 is selected by handles[0] and handles[1] with different motions"), "{e}");
    }

    #[test]
    fn error_other_malformed_input() {
        assert!(err("not json").contains("invalid JSON"));
        assert!(err("[]").contains("top level must be a JSON object"));
        assert!(err(r#"{"space": "mesh"}"#).contains("missing key \"handles\""));
        assert!(err(r#"{"handles": {}}"#).contains("\"handles\" must be a list"));
        assert!(err(r#"{"space": "world", "handles": []}"#).contains("\"space\" must be \"mesh\" or \"model\""));
        assert!(err(r#"{"handles": [3]}"#).contains("handles[0]: must be an object"));
        assert!(err(r#"{"handles": [{"region": "nose"}]}"#).contains("unknown region \"nose\""));
        assert!(err(r#"{"handles": [{"region": "head", "vertices": [1]}]}"#).contains("give only one of"));
        assert!(err(r#"{"handles": [{"vertices": [1], "offset": [0,0,0], "target": [0,0,0]}]}"#).contains("not both"));
    }

    #[test]
    fn rotation_turns_about_the_pivot_then_adds_the_offset() {
        // Vertex 124 = (0.5, 0.5, 0.5); 90° about +z through (0.5, 0, 0): (0.5, 0.5) - (0.5, 0) = (0, 0.5) → (-0.5, 0),
        // so (0, 0, 0.5), then the offset.
        let json = r#"{"handles": [{"vertices": [124], "offset": [0.0, 0.0, 0.25],
            "rotate": {"axis": [0, 0, 2], "degrees": 90, "pivot": [0.5, 0, 0]}}]}"#;
        let h = resolve(json, &grid_mesh(), &Similarity::identity()).unwrap();
        let t = h.targets[124].unwrap();
        assert!(t[0].abs() < 1e-6 && t[1].abs() < 1e-6 && (t[2] - 0.75).abs() < 1e-6, "{t:?}");
        let r = h.rotation(124).unwrap();
        let half = std::f64::consts::FRAC_1_SQRT_2;
        assert!((r.quaternion[0] - half).abs() < 1e-12 && (r.quaternion[3] - half).abs() < 1e-12, "{r:?}");
        assert_eq!(h.rotation(0), None);
        // The default pivot is the selection's centroid: the head slab (y = -0.5) turned 180° about y stays on
        // its own slab, mirrored in x and z.
        let json = r#"{"handles": [{"region": "head", "rotate": {"axis": [0, 1, 0], "degrees": 180}}]}"#;
        let h = resolve(json, &grid_mesh(), &Similarity::identity()).unwrap();
        for (i, p) in grid_mesh().vertices.iter().enumerate().filter(|(_, p)| p[1] == -0.5) {
            let t = h.targets[i].unwrap();
            assert!((t[0] + p[0]).abs() < 1e-6 && (t[1] - p[1]).abs() < 1e-6 && (t[2] + p[2]).abs() < 1e-6, "{i}");
        }
    }

    #[test]
    fn mesh_space_rotations_are_mapped_to_model_space() {
        // y-up input: its up axis (+y) is the model's +z. A quarter turn about the input's up axis through the
        // input point of the model's origin takes model +x to model +y, as a turn about model +z does.
        let grid = grid_mesh();
        let sim = Similarity::new([1.0, 2.0, 3.0], 2.0, UpAxis::Y);
        let raw = Mesh { vertices: grid.vertices.iter().map(|&p| sim.inverse(p)).collect(), faces: grid.faces.clone() };
        let c = sim.inverse([0.0; 3]);
        let json = format!(
            r#"{{"handles": [{{"vertices": [112], "rotate": {{"axis": [0, 1, 0], "degrees": 90, "pivot": {c:?}}}}}]}}"#
        );
        let h = HandleFile::parse(&json).unwrap().resolve(&raw, &sim).unwrap();
        // Vertex 112 = model (0.5, 0, 0) → (0, 0.5, 0).
        let t = h.targets[112].unwrap();
        assert!(t[0].abs() < 1e-5 && (t[1] - 0.5).abs() < 1e-5 && t[2].abs() < 1e-5, "{t:?}");
    }

    #[test]
    fn whole_turns_resolve_as_no_rotation() {
        let plain = resolve(
            r#"{"handles": [{"region": "tail", "offset": [0, 0, 0.1]}]}"#,
            &grid_mesh(),
            &Similarity::identity(),
        );
        for d in [0, 360, -720] {
            let json = format!(
                r#"{{"handles": [{{"region": "tail", "offset": [0, 0, 0.1], "rotate": {{"axis": [1, 2, 3], "degrees": {d}}}}}]}}"#
            );
            assert_eq!(resolve(&json, &grid_mesh(), &Similarity::identity()), plain, "{d}°");
        }
    }

    #[test]
    fn error_bad_rotations() {
        assert!(err(r#"{"handles": [{"region": "head", "rotate": {"axis": [0, 0, 0], "degrees": 10}}]}"#)
            .contains("handles[0].rotate.axis: must not be zero"));
        assert!(err(r#"{"handles": [{"region": "head", "rotate": {"axis": [0, 0, 1], "degrees": 1e400}}]}"#)
            .contains("invalid JSON"));
        assert!(err(r#"{"handles": [{"region": "head", "rotate": {"axis": [0, 0, 1], "degrees": "ten"}}]}"#)
            .contains("handles[0].rotate.degrees: must be a finite number"));
        assert!(err(r#"{"handles": [{"region": "head", "rotate": {"axis": [0, 1e39, 1], "degrees": 5}}]}"#)
            .contains("handles[0].rotate.axis: must be a list of 3 finite numbers"));
        assert!(err(
            r#"{"handles": [{"region": "head", "rotate": {"axis": [0, 0, 1], "degrees": 5, "pivot": [0, 1]}}]}"#
        )
        .contains("handles[0].rotate.pivot: must be a list of 3 finite numbers"));
        assert!(err(r#"{"handles": [{"region": "head", "rotate": {"axis": [0, 0, 1]}}]}"#)
            .contains("handles[0].rotate: missing key \"degrees\""));
        assert!(err(r#"{"handles": [{"region": "head", "rotate": {"degrees": 3}}]}"#)
            .contains("handles[0].rotate: missing key \"axis\""));
        assert!(err(r#"{"handles": [{"region": "head", "rotate": {"axis": [0, 0, 1], "degrees": 3, "angle": 1}}]}"#)
            .contains("handles[0].rotate: unknown key \"angle\""));
        assert!(err(r#"{"handles": [{"region": "head", "rotate": [0, 0, 1]}]}"#)
            .contains("handles[0].rotate: must be an object"));
        assert!(err(
            r#"{"handles": [{"vertices": [3], "target": [0, 0, 0], "rotate": {"axis": [0, 0, 1], "degrees": 3}}]}"#
        )
        .contains("handles[0]: \"rotate\" turns a selection about a pivot, not with a \"target\""));
        // The same vertex turned by one entry and pinned by another.
        let e = err(
            r#"{"handles": [{"vertices": [62], "rotate": {"axis": [0, 0, 1], "degrees": 30}}, {"vertices": [62]}]}"#,
        );
        assert!(e.contains("vertex 62 is selected by handles[0] and handles[1] with different motions"), "{e}");
    }

    #[test]
    fn read_names_the_file() {
        let dir = std::env::temp_dir().join(format!("nsdp-handles-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("h.json");
        std::fs::write(&path, r#"{"handles": [{"vertices": [500]}]}"#).unwrap();
        let h = HandleFile::read(&path).unwrap();
        let e = h.resolve(&grid_mesh(), &Similarity::identity()).unwrap_err().to_string();
        assert!(e.starts_with(&path.display().to_string()) && e.contains("out of range"), "{e}");
        std::fs::write(&path, "{").unwrap();
        assert!(HandleFile::read(&path).unwrap_err().to_string().starts_with(&path.display().to_string()));
        assert!(matches!(HandleFile::read(&dir.join("missing.json")), Err(HandleError::Io { .. })));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
