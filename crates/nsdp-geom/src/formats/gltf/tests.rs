use ::gltf::json as gj;
use gj::accessor::Type;
use serde_json::{json, Value};

use super::animation::*;
use super::container::*;
use super::plain::*;
use super::read::*;
use super::write::*;
use crate::{Mesh, Point3};

/// A glTF under construction: JSON plus one buffer.
struct Fixture {
    doc: Value,
    b: Builder,
}

impl Fixture {
    fn new(doc: Value) -> Fixture {
        Fixture { doc, b: Builder::new(Vec::new(), 0, 0) }
    }
    fn vec3(&mut self, p: &[Point3]) -> usize {
        self.b.vec3(p, true, None)
    }
    fn indices(&mut self, ct: u32, idx: &[u32]) -> usize {
        let size = match ct {
            5121 => 1,
            5123 => 2,
            _ => 4,
        };
        let bytes: Vec<u8> = idx.iter().flat_map(|i| i.to_le_bytes()[..size].to_vec()).collect();
        let view = self.b.view(bytes, None);
        self.b.accessor(json!({ "bufferView": view, "componentType": ct, "count": idx.len(), "type": "SCALAR" }))
    }
    fn glb(self) -> Vec<u8> {
        self.b.finish(self.doc, json!({}), true).unwrap()
    }
    fn gltf(self) -> Vec<u8> {
        self.b.finish(self.doc, json!({}), false).unwrap()
    }
}

const TRI: [Point3; 3] = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
const QUAD: [Point3; 4] = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]];

fn doc(nodes: Value, meshes: Value) -> Value {
    let roots: Vec<usize> = (0..nodes.as_array().unwrap().len()).collect();
    json!({ "asset": { "version": "2.0" }, "scene": 0, "scenes": [{ "nodes": roots }], "nodes": nodes, "meshes": meshes })
}

/// One node, one mesh of the given primitives.
fn one_mesh(primitives: Value) -> Value {
    doc(json!([{ "mesh": 0 }]), json!([{ "primitives": primitives }]))
}

fn read(bytes: &[u8]) -> (Mesh, GltfSource) {
    parse(bytes, None).unwrap_or_else(|e| panic!("parse failed: {e}"))
}

fn err(bytes: &[u8]) -> String {
    let e = parse(bytes, None).expect_err("an error");
    assert!(!e.contains('\n'), "one line: {e}");
    e
}

fn close(a: &[Point3], b: &[Point3], tol: f32) {
    assert_eq!(a.len(), b.len());
    for (p, q) in a.iter().zip(b) {
        for k in 0..3 {
            assert!((p[k] - q[k]).abs() <= tol * (1.0 + q[k].abs()), "{p:?} vs {q:?}");
        }
    }
}

#[test]
fn node_trs_and_matrix_transforms_compose_and_a_mesh_used_twice_appears_twice() {
    let mut f = Fixture::new(Value::Null);
    let p = f.vec3(&TRI);
    let h = std::f64::consts::FRAC_1_SQRT_2;
    f.doc = json!({
        "asset": { "version": "2.0" }, "scene": 0, "scenes": [{ "nodes": [0] }],
        "nodes": [
            { "mesh": 0, "translation": [10, 0, 0], "rotation": [0, 0, h, h], "scale": [2, 2, 2], "children": [1] },
            { "mesh": 0, "matrix": [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 5, 1] },
        ],
        "meshes": [{ "primitives": [{ "attributes": { "POSITION": p } }] }],
    });
    let (mesh, _) = read(&f.glb());
    let expected =
        [[10.0, 0.0, 0.0], [10.0, 2.0, 0.0], [8.0, 0.0, 0.0], [10.0, 0.0, 10.0], [10.0, 2.0, 10.0], [8.0, 0.0, 10.0]];
    close(&mesh.vertices, &expected, 1e-6);
    assert_eq!(mesh.faces, vec![[0, 1, 2], [3, 4, 5]]);
}

#[test]
fn primitives_then_meshes_in_scene_order_depth_first() {
    let mut f = Fixture::new(Value::Null);
    let a = f.vec3(&[[1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [1.0, 0.0, 1.0]]);
    let b = f.vec3(&[[2.0, 0.0, 0.0], [2.0, 1.0, 0.0], [2.0, 0.0, 1.0]]);
    let c = f.vec3(&[[3.0, 0.0, 0.0], [3.0, 1.0, 0.0], [3.0, 0.0, 1.0]]);
    let d = f.vec3(&[[4.0, 0.0, 0.0], [4.0, 1.0, 0.0], [4.0, 0.0, 1.0]]);
    // Scene roots [2, 0]; node 2 has child 1; so: node 2 (mesh 1: c), node 1 (mesh 2: d), node 0 (mesh 0: a, b).
    f.doc = json!({
        "asset": { "version": "2.0" }, "scenes": [{ "nodes": [2, 0] }],
        "nodes": [{ "mesh": 0 }, { "mesh": 2 }, { "mesh": 1, "children": [1] }],
        "meshes": [
            { "primitives": [{ "attributes": { "POSITION": a } }, { "attributes": { "POSITION": b } }] },
            { "primitives": [{ "attributes": { "POSITION": c } }] },
            { "primitives": [{ "attributes": { "POSITION": d } }] },
        ],
    });
    let (mesh, _) = read(&f.gltf());
    let xs: Vec<f32> = mesh.vertices.iter().step_by(3).map(|v| v[0]).collect();
    assert_eq!(xs, vec![3.0, 4.0, 1.0, 2.0]);
    assert_eq!(mesh.faces, vec![[0, 1, 2], [3, 4, 5], [6, 7, 8], [9, 10, 11]]);
}

#[test]
fn non_indexed_and_u8_u16_u32_indices() {
    for ct in [0, 5121, 5123, 5125] {
        let mut f = Fixture::new(Value::Null);
        let p = f.vec3(&QUAD);
        let mut prim = json!({ "attributes": { "POSITION": p } });
        if ct != 0 {
            prim["indices"] = json!(f.indices(ct, &[0, 1, 2, 0, 2, 3]));
        }
        f.doc = one_mesh(json!([prim]));
        let (mesh, _) = read(&f.glb());
        assert_eq!(mesh.vertices, QUAD.to_vec());
        let faces = if ct == 0 { vec![[0, 1, 2]] } else { vec![[0, 1, 2], [0, 2, 3]] };
        assert_eq!(mesh.faces, faces, "componentType {ct}");
    }
}

#[test]
fn interleaved_views_and_quantized_positions() {
    let mut f = Fixture::new(Value::Null);
    // POSITION and NORMAL interleaved, stride 24.
    let bytes: Vec<u8> =
        TRI.iter().flat_map(|p| [*p, [0.0, 0.0, 1.0]]).flatten().flat_map(|x: f32| x.to_le_bytes()).collect();
    let v = f.b.view(bytes, None);
    f.b.views[v]["byteStride"] = json!(24);
    let p = f.b.accessor(json!({ "bufferView": v, "componentType": FLOAT, "count": 3, "type": "VEC3" }));
    let n =
        f.b.accessor(json!({ "bufferView": v, "byteOffset": 12, "componentType": FLOAT, "count": 3, "type": "VEC3" }));
    // Normalized u16 positions (KHR_mesh_quantization), stride 8 (padded).
    let q: Vec<u8> =
        [[0u16, 0, 0, 0], [65535, 0, 0, 0], [0, 65535, 0, 0]].iter().flatten().flat_map(|x| x.to_le_bytes()).collect();
    let qv = f.b.view(q, None);
    f.b.views[qv]["byteStride"] = json!(8);
    let qa = f
        .b
        .accessor(json!({ "bufferView": qv, "componentType": 5123, "normalized": true, "count": 3, "type": "VEC3" }));
    f.doc = one_mesh(json!([{ "attributes": { "POSITION": p, "NORMAL": n } }, { "attributes": { "POSITION": qa } }]));
    f.doc["extensionsUsed"] = json!(["KHR_mesh_quantization"]);
    f.doc["extensionsRequired"] = json!(["KHR_mesh_quantization"]);
    let (mesh, source) = read(&f.glb());
    close(&mesh.vertices, &[TRI, TRI].concat(), 1e-6);
    assert_eq!(source.rest_normals[..3], [[0.0, 0.0, 1.0]; 3]);
    assert_eq!(source.rest_normals[3..], [[0.0; 3]; 3]);
}

#[test]
fn sparse_accessors_substitute_elements() {
    let mut f = Fixture::new(Value::Null);
    let base = f.vec3(&TRI);
    let iv = f.b.view(1u16.to_le_bytes(), None);
    let vv = f.b.view([5.0f32, 6.0, 7.0].iter().flat_map(|x| x.to_le_bytes()), None);
    let sparse =
        json!({ "count": 1, "indices": { "bufferView": iv, "componentType": 5123 }, "values": { "bufferView": vv } });
    f.b.accessors[base]["sparse"] = sparse.clone();
    // Without a bufferView: zeros, then the sparse values.
    let zero = f.b.accessor(json!({ "componentType": FLOAT, "count": 3, "type": "VEC3", "sparse": sparse }));
    f.doc = one_mesh(json!([{ "attributes": { "POSITION": base } }, { "attributes": { "POSITION": zero } }]));
    let (mesh, _) = read(&f.glb());
    let expected = [TRI[0], [5.0, 6.0, 7.0], TRI[2], [0.0; 3], [5.0, 6.0, 7.0], [0.0; 3]];
    assert_eq!(mesh.vertices, expected.to_vec());
}

#[test]
fn skinned_node_keeps_its_bind_pose_and_singular_nodes_are_left_out() {
    let mut f = Fixture::new(Value::Null);
    let p = f.vec3(&TRI);
    f.doc = doc(
        json!([
            { "mesh": 0, "skin": 0, "translation": [5, 5, 5] },
            { "translation": [1, 0, 0] },
            { "mesh": 0, "scale": [0, 0, 0] },
        ]),
        json!([{ "primitives": [{ "attributes": { "POSITION": p } }] }]),
    );
    f.doc["skins"] = json!([{ "joints": [1] }]);
    let (mesh, source) = read(&f.glb());
    assert_eq!(mesh.vertices, TRI.to_vec());
    assert_eq!(source.instances.len(), 1);
}

#[test]
fn strips_and_fans_become_triangles() {
    let mut f = Fixture::new(Value::Null);
    let p = f.vec3(&QUAD);
    let strip = f.indices(5123, &[0, 1, 3, 2]);
    f.doc = one_mesh(json!([
        { "attributes": { "POSITION": p }, "indices": strip, "mode": 5 },
        { "attributes": { "POSITION": p }, "mode": 6 },
        { "attributes": { "POSITION": p }, "mode": 1 },
    ]));
    let (mesh, source) = read(&f.glb());
    assert_eq!(mesh.vertices.len(), 8, "the LINES primitive is skipped");
    assert_eq!(source.instances.len(), 2);
    assert_eq!(mesh.faces, vec![[0, 1, 3], [1, 2, 3], [5, 6, 4], [6, 7, 4]]);
}

/// A textured, skinned, animated fixture with extensions, extras and unknown keys; the mesh is on a
/// rotated, translated, scaled node and has NORMAL and TEXCOORD_0.
#[test]
fn an_animation_of_a_gltf_keeps_the_file_and_adds_targets_per_instance() {
    let (mesh, source) = read(&rich());
    // The two instances of the quad (a moved node and a skinned one) move differently in each frame.
    let frames: Vec<Vec<Point3>> =
        (1..=3).map(|i| mesh.vertices.iter().map(|p| [p[0], p[1], p[2] + i as f32 * 0.1]).collect()).collect();
    let bytes = write_like_animated(&source, &mesh, &frames, 12.0).unwrap();
    let (again, out) = read(&bytes);
    close(&again.vertices, &mesh.vertices, 1e-6);
    let j = &out.json;
    assert_eq!(j["materials"], source.json["materials"], "materials kept");
    assert_eq!(j["skins"], source.json["skins"], "skins kept");
    let animations = j["animations"].as_array().unwrap();
    assert_eq!(animations.len(), 2, "the file's animation and nsdp's");
    assert_eq!(animations[0]["name"], "turn");
    assert_eq!(animations[1]["name"], "nsdp");
    let nodes: Vec<u64> =
        animations[1]["channels"].as_array().unwrap().iter().map(|c| c["target"]["node"].as_u64().unwrap()).collect();
    assert_eq!(nodes, vec![0, 2], "one weights channel per deformed node");
    for node in [0usize, 2] {
        let m = j["nodes"][node]["mesh"].as_u64().unwrap() as usize;
        assert_eq!(j["meshes"][m]["primitives"][0]["targets"].as_array().unwrap().len(), 3);
        assert_eq!(j["meshes"][m]["weights"], json!([0.0, 0.0, 0.0]));
    }
    // A mesh that already has morph targets is refused: its weights would change meaning.
    let morphed = write_morph_animation(&mesh, &frames, 12.0);
    let (m2, s2) = read(&morphed);
    let e = write_like_animated(&s2, &m2, &frames, 12.0).unwrap_err();
    assert!(e.contains("already has morph targets"), "{e}");
}

#[test]
fn a_glb_holds_data_uri_images_in_its_binary_chunk() {
    let (mesh, mut source) = read(&rich());
    let png = [0x89u8, b'P', b'N', b'G', 13, 10, 26, 10];
    source.json["images"][0] = json!({ "uri": format!("data:image/png;base64,{}", base64_encode(&png)) });
    let (_, out) = read(&write_like(&source, &mesh, &mesh.vertices, true).unwrap());
    let image = &out.json["images"][0];
    assert!(image.get("uri").is_none(), "{image}");
    assert_eq!(image["mimeType"], "image/png");
    let view = &out.json["bufferViews"][image["bufferView"].as_u64().unwrap() as usize];
    let start = view["byteOffset"].as_u64().unwrap() as usize;
    assert_eq!(&out.buffers[0][start..start + png.len()], &png);
    // A .gltf output keeps the data URI as it was.
    let (_, text) = read(&write_like(&source, &mesh, &mesh.vertices, false).unwrap());
    assert_eq!(text.json["images"][0], source.json["images"][0]);
}

fn rich() -> Vec<u8> {
    let mut f = Fixture::new(Value::Null);
    let p = f.vec3(&QUAD);
    let n = f.b.vec3(&[[0.0, 0.0, 1.0]; 4], false, None);
    let uv_view = f.b.view([0.0f32; 8].iter().flat_map(|x| x.to_le_bytes()), None);
    let uv = f.b.accessor(json!({ "bufferView": uv_view, "componentType": FLOAT, "count": 4, "type": "VEC2" }));
    let idx = f.indices(5123, &[0, 1, 2, 0, 2, 3]);
    let joints_view = f.b.view([0u8; 16], None);
    let joints = f.b.accessor(json!({ "bufferView": joints_view, "componentType": 5121, "count": 4, "type": "VEC4" }));
    let weights_view = f.b.view([[1.0f32, 0.0, 0.0, 0.0]; 4].iter().flatten().flat_map(|x| x.to_le_bytes()), None);
    let weights =
        f.b.accessor(json!({ "bufferView": weights_view, "componentType": FLOAT, "count": 4, "type": "VEC4" }));
    let times = f.b.scalars(&[0.0, 1.0], true);
    let rot_view = f.b.view([0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0].iter().flat_map(|x| x.to_le_bytes()), None);
    let rots = f.b.accessor(json!({ "bufferView": rot_view, "componentType": FLOAT, "count": 2, "type": "VEC4" }));
    f.doc = json!({
        "asset": { "version": "2.0", "generator": "test" },
        "extensionsUsed": ["KHR_materials_unlit", "VENDOR_thing"],
        "extensionsRequired": ["KHR_materials_unlit"],
        "scene": 0,
        "scenes": [{ "nodes": [0, 1, 2], "extras": { "s": 1 } }],
        "nodes": [
            { "name": "body", "mesh": 0, "translation": [1, 2, 3], "rotation": [0, 0.6, 0, 0.8], "scale": [2, 2, 2],
              "extras": { "tag": "n0" }, "extensions": { "VENDOR_thing": { "x": 1 } } },
            { "name": "joint" },
            { "name": "skinned", "mesh": 0, "skin": 0 },
        ],
        "meshes": [{ "name": "quad", "primitives": [{
            "attributes": { "POSITION": p, "NORMAL": n, "TEXCOORD_0": uv, "JOINTS_0": joints, "WEIGHTS_0": weights },
            "indices": idx, "material": 0,
            "extras": { "prim": true } }] }],
        "materials": [{ "name": "skin", "pbrMetallicRoughness": { "baseColorTexture": { "index": 0 } },
                        "extensions": { "KHR_materials_unlit": {} } }],
        "textures": [{ "source": 0 }],
        "images": [{ "uri": "textures/skin.png" }],
        "skins": [{ "joints": [1], "name": "rig" }],
        "animations": [{ "name": "turn", "samplers": [{ "input": times, "output": rots }],
                         "channels": [{ "sampler": 0, "target": { "node": 1, "path": "rotation" } }] }],
        "extras": { "author": "me" },
        "unknownKey": [1, 2, 3],
    });
    f.glb()
}

const KEPT: &[&str] = &[
    "asset",
    "extensionsUsed",
    "extensionsRequired",
    "scene",
    "scenes",
    "materials",
    "textures",
    "images",
    "skins",
    "animations",
    "extras",
    "unknownKey",
];

#[test]
fn write_like_rest_round_trips_and_keeps_everything_else() {
    let input = rich();
    let (mesh, source) = read(&input);
    assert_eq!(mesh.vertices.len(), 8);
    for glb in [true, false] {
        let out = write_like(&source, &mesh, &mesh.vertices, glb).unwrap();
        assert_eq!(out.starts_with(GLB_MAGIC), glb);
        let (again, source2) = read(&out);
        close(&again.vertices, &mesh.vertices, 1e-6);
        assert_eq!(again.faces, mesh.faces);
        close(&source2.rest_normals, &source.rest_normals, 1e-6);
        for key in KEPT {
            assert_eq!(source2.json[key], source.json[key], "{key}");
        }
        let (n0, n1) = (&source.json["nodes"], &source2.json["nodes"]);
        assert_eq!(n0[0], n1[0]);
        assert_eq!(n0[1], n1[1]);
        assert_eq!(n1[2]["mesh"], json!(1), "the second instance has its own mesh copy");
        let prim = &source2.json["meshes"][1]["primitives"][0];
        assert_eq!(prim["material"], json!(0));
        assert_eq!(prim["extras"], json!({ "prim": true }));
        assert_eq!(
            prim["attributes"]["TEXCOORD_0"],
            source.json["meshes"][0]["primitives"][0]["attributes"]["TEXCOORD_0"]
        );
        assert_eq!(source2.json["buffers"].as_array().unwrap().len(), 1);
        // And back the other way: GLB → .gltf → GLB.
        let (m3, _) = read(&write_like(&source2, &again, &again.vertices, !glb).unwrap());
        close(&m3.vertices, &mesh.vertices, 1e-6);
    }
}

#[test]
fn write_like_moves_each_instance_and_rotates_normals() {
    let (mesh, source) = read(&rich());
    // Rotate the whole (world-space) mesh 90° about x: normals (0, 0, 1)·R = (0, -1, 0) in world.
    let rot = |v: &Point3| [v[0], -v[2], v[1]];
    let mut moved: Vec<Point3> = mesh.vertices.iter().map(rot).collect();
    moved[7][0] += 0.5; // the skinned instance on its own
    let (again, source2) = read(&write_like(&source, &mesh, &moved, true).unwrap());
    close(&again.vertices, &moved, 1e-5);
    for (n, r) in source2.rest_normals.iter().zip(&source.rest_normals).take(4) {
        close(&[*n], &[rot(r)], 1e-5);
    }
    assert_eq!(source2.json["meshes"].as_array().unwrap().len(), 2);
}

#[test]
fn plain_and_morph_animation_parse_back() {
    let mesh = Mesh { vertices: QUAD.to_vec(), faces: vec![[0, 1, 2], [0, 2, 3]] };
    for glb in [true, false] {
        let (again, source) = read(&write_plain(&mesh, glb));
        assert_eq!(again, mesh);
        assert_eq!(source.rest_normals, vec![[0.0, 0.0, 1.0]; 4]);
    }
    let empty = Mesh { vertices: Vec::new(), faces: Vec::new() };
    assert!(err(&write_plain(&empty, true)).contains("no triangle primitives"));
    assert!(err(&write_morph_animation(&empty, &[], 24.0)).contains("no triangle primitives"));
    assert_eq!(read(&write_morph_animation(&mesh, &[], 24.0)).0, mesh);
    let frames: Vec<Vec<Point3>> =
        (1..=3).map(|i| QUAD.iter().map(|p| [p[0], p[1], i as f32 * p[0]]).collect()).collect();
    let bytes = write_morph_animation(&mesh, &frames, 24.0);
    let (again, source) = read(&bytes);
    assert_eq!(again, mesh);
    let j = &source.json;
    assert_eq!(j["meshes"][0]["primitives"][0]["targets"].as_array().unwrap().len(), 3);
    assert_eq!(j["meshes"][0]["weights"], json!([0.0, 0.0, 0.0]));
    assert_eq!(j["meshes"][0]["extras"]["targetNames"], json!(["frame_0000", "frame_0001", "frame_0002"]));
    let anim = &j["animations"][0];
    assert_eq!(anim["samplers"][0]["interpolation"], "STEP");
    assert_eq!(anim["channels"][0]["target"], json!({ "node": 0, "path": "weights" }));
    let root: gj::Root = serde_json::from_value(j.clone()).unwrap();
    let d = Doc { root: &root, value: j, buffers: &source.buffers, json_len: 0 };
    let at = |k: &str| anim["samplers"][0][k].as_u64().unwrap() as usize;
    let times = d.read(at("input"), &[Type::Scalar], "").unwrap().values;
    assert_eq!(times, vec![0.0, (1.0f32 / 24.0) as f64, (2.0f32 / 24.0) as f64]);
    let weights = d.read(at("output"), &[Type::Scalar], "").unwrap().values;
    assert_eq!(weights, vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
    let target = j["meshes"][0]["primitives"][0]["targets"][2]["POSITION"].as_u64().unwrap() as usize;
    let d2 = d.read(target, &[Type::Vec3], "").unwrap().values;
    assert_eq!(d2, vec![0.0, 0.0, 0.0, 0.0, 0.0, 3.0, 0.0, 0.0, 3.0, 0.0, 0.0, 0.0]);
}

#[test]
fn external_buffers_resolve_against_base() {
    let mut f = Fixture::new(Value::Null);
    let p = f.vec3(&TRI);
    f.doc = one_mesh(json!([{ "attributes": { "POSITION": p } }]));
    let gltf = f.gltf();
    let mut doc: Value = serde_json::from_slice(&gltf).unwrap();
    let bin = decode_data_uri(doc["buffers"][0]["uri"].as_str().unwrap()).unwrap();
    let dir = std::env::temp_dir().join(format!("nsdp-gltf-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("my data.bin"), &bin).unwrap();
    doc["buffers"][0]["uri"] = json!("my%20data.bin");
    let text = serde_json::to_vec(&doc).unwrap();
    let (mesh, _) = parse(&text, Some(&dir)).unwrap();
    assert_eq!(mesh.vertices, TRI.to_vec());
    assert!(err(&text).contains("no folder"));
    doc["buffers"][0]["uri"] = json!("https://example.com/a.bin");
    assert!(parse(&serde_json::to_vec(&doc).unwrap(), Some(&dir)).unwrap_err().contains("not a relative file path"));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn base64_round_trips() {
    for n in 0..10 {
        let bytes: Vec<u8> = (0..n).map(|i| (i * 37 + 11) as u8).collect();
        assert_eq!(base64_decode(&base64_encode(&bytes)).unwrap(), bytes);
    }
    assert_eq!(base64_encode(b"glTF"), "Z2xURg==");
}

fn simple() -> Fixture {
    let mut f = Fixture::new(Value::Null);
    let p = f.vec3(&TRI);
    f.doc = one_mesh(json!([{ "attributes": { "POSITION": p } }]));
    f
}

#[test]
fn container_errors() {
    let glb = simple().glb();
    assert!(err(b"PLY\n").contains("magic"));
    let mut v = glb.clone();
    v[4] = 1;
    assert!(err(&v).contains("GLB version 1"));
    let mut v = glb.clone();
    v[8..12].copy_from_slice(&(glb.len() as u32 + 4).to_le_bytes());
    assert!(err(&v).contains("GLB header says"));
    let mut v = glb.clone();
    v[12..16].copy_from_slice(&(glb.len() as u32).to_le_bytes());
    assert!(err(&v).contains("chunk at byte 12"));
    assert!(err(&glb[..10]).contains("truncated"));
    assert!(err(b"{ \"asset\": ").contains("malformed glTF JSON"));
    assert!(err(b"{ \"asset\": { \"version\": \"1.0\" } }").contains("glTF version 1.0"));
    assert!(err(b"{}").contains("asset"));
}

/// `simple()`'s JSON edited by `edit`, as a GLB.
fn edited(edit: impl FnOnce(&mut Value)) -> Vec<u8> {
    let glb = simple().glb();
    let (json, bin) = split_container(&glb).unwrap();
    let mut doc: Value = serde_json::from_slice(json).unwrap();
    edit(&mut doc);
    glb_bytes(&serde_json::to_vec(&doc).unwrap(), bin.unwrap()).unwrap()
}

#[test]
fn document_errors_name_the_problem() {
    let cases: Vec<(Vec<u8>, &str)> = vec![
        (edited(|d| d["scene"] = json!(3)), "invalid glTF: scene"),
        (edited(|d| d.as_object_mut().unwrap().retain(|k, _| k != "scenes" && k != "scene")), "no scene"),
        (edited(|d| d["extensionsRequired"] = json!(["KHR_draco_mesh_compression"])), "KHR_draco_mesh_compression"),
        (edited(|d| d["extensionsUsed"] = json!(["EXT_meshopt_compression"])), "EXT_meshopt_compression"),
        (edited(|d| d["meshes"][0]["primitives"][0]["mode"] = json!(0)), "no triangle primitives"),
        (edited(|d| d["meshes"][0]["primitives"][0]["attributes"]["POSITION"] = json!(7)), "POSITION accessor 7"),
        (edited(|d| d["accessors"][0]["count"] = json!(4)), "runs past bufferView"),
        (edited(|d| d["accessors"][0]["byteOffset"] = json!(4)), "runs past bufferView"),
        (edited(|d| d["bufferViews"][0]["byteLength"] = json!(400)), "runs past buffer 0"),
        (edited(|d| d["buffers"] = json!([{ "byteLength": 400 }])), "byteLength says 400"),
        (edited(|d| d["accessors"][0]["type"] = json!("VEC2")), "expected VEC3"),
        (edited(|d| d["nodes"][0]["children"] = json!([0])), "reached twice"),
        (edited(|d| d["nodes"][0]["rotation"] = json!([0, 0, 0, 0])), "rotation"),
        (edited(|d| d["buffers"] = json!([{ "byteLength": 36, "uri": "data:,abc" }])), "not base64"),
    ];
    for (bytes, want) in cases {
        let e = err(&bytes);
        assert!(e.contains(want), "{e:?} should say {want:?}");
    }
}

#[test]
fn index_and_value_errors_name_mesh_and_primitive() {
    let mut f = Fixture::new(Value::Null);
    let p = f.vec3(&TRI);
    let i = f.indices(5125, &[0, 1, 3]);
    f.doc = one_mesh(json!([{ "attributes": { "POSITION": p }, "indices": i }]));
    f.doc["meshes"][0]["name"] = json!("fox");
    let e = err(&f.glb());
    assert!(e.contains("mesh 0 (\"fox\") primitive 0: index 3 out of range"), "{e}");

    let mut f = Fixture::new(Value::Null);
    let view =
        f.b.view([0.0f32, 0.0, 0.0, f32::NAN, 0.0, 0.0, 1.0, 1.0, 0.0].iter().flat_map(|x| x.to_le_bytes()), None);
    let p = f.b.accessor(json!({ "bufferView": view, "componentType": FLOAT, "count": 3, "type": "VEC3" }));
    f.doc = one_mesh(json!([{ "attributes": { "POSITION": p } }]));
    assert!(err(&f.glb()).contains("POSITION element 1 is not finite"));
}

#[test]
fn mutated_and_truncated_files_never_panic() {
    for input in [rich(), simple().gltf()] {
        for cut in (0..input.len()).step_by(7) {
            let _ = parse(&input[..cut], None);
        }
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        for _ in 0..3000 {
            let mut v = input.clone();
            for _ in 0..3 {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                let at = (state % v.len() as u64) as usize;
                v[at] = (state >> 32) as u8;
            }
            if let Ok((mesh, source)) = parse(&v, None) {
                let _ = write_like(&source, &mesh, &mesh.vertices, true);
            }
        }
    }
}

#[test]
fn draco_fallback_is_read_and_its_extension_dropped_on_write() {
    let with_fallback = edited(|d| {
        d["extensionsUsed"] = json!([DRACO]);
        d["meshes"][0]["primitives"][0]["extensions"] =
            json!({ DRACO: { "bufferView": 0, "attributes": { "POSITION": 0 } } });
    });
    let (mesh, source) = read(&with_fallback);
    assert_eq!(mesh.vertices, TRI.to_vec());
    let (_, again) = read(&write_like(&source, &mesh, &mesh.vertices, true).unwrap());
    assert_eq!(again.json["meshes"][0]["primitives"][0].get("extensions"), None);
    assert_eq!(again.json["extensionsUsed"], json!([]));
    let compressed_only = edited(|d| {
        d["extensionsUsed"] = json!([DRACO]);
        d["meshes"][0]["primitives"][0]["extensions"] =
            json!({ DRACO: { "bufferView": 0, "attributes": { "POSITION": 0 } } });
        d["accessors"][0].as_object_mut().unwrap().remove("bufferView");
    });
    assert!(err(&compressed_only).contains("compressed with KHR_draco_mesh_compression"));
}

/// Numbers of the rich fixture's JSON replaced by hostile ones (indices, offsets, counts, strides out of
/// range): errors, never a panic.
#[test]
fn hostile_numbers_never_panic() {
    let glb = rich();
    let (json, bin) = split_container(&glb).unwrap();
    let doc: Value = serde_json::from_slice(json).unwrap();
    /// JSON pointers of every number in `v`.
    fn numbers(v: &Value, at: String, out: &mut Vec<String>) {
        match v {
            Value::Number(_) => out.push(at),
            Value::Array(a) => a.iter().enumerate().for_each(|(i, x)| numbers(x, format!("{at}/{i}"), out)),
            Value::Object(o) => o.iter().for_each(|(k, x)| numbers(x, format!("{at}/{k}"), out)),
            _ => {}
        }
    }
    let mut slots = Vec::new();
    numbers(&doc, String::new(), &mut slots);
    let hostile =
        [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 7.0, 13.0, 255.0, 65535.0, 4294967295.0, 1e19, -1.0, 0.5, 5126.0, 5121.0];
    let iterations = std::env::var("NSDP_GLTF_FUZZ").ok().and_then(|n| n.parse().ok()).unwrap_or(3000);
    let mut state = 0x2545_F491_4F6C_DD1Du64;
    let mut next = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let mut parsed = 0;
    for _ in 0..iterations {
        let mut d = doc.clone();
        for _ in 0..1 + next() % 3 {
            let slot = &slots[(next() % slots.len() as u64) as usize];
            let x: f64 = hostile[(next() % hostile.len() as u64) as usize];
            let x = match x {
                x if x.fract() == 0.0 && x >= 0.0 => json!(x as u64),
                x if x.fract() == 0.0 => json!(x as i64),
                x => json!(x),
            };
            *d.pointer_mut(slot).unwrap() = x;
        }
        let bytes = glb_bytes(&serde_json::to_vec(&d).unwrap(), bin.unwrap()).unwrap();
        if let Ok((mesh, source)) = parse(&bytes, None) {
            parsed += 1;
            let moved: Vec<Point3> = mesh.vertices.iter().map(|v| [v[0] + 1.0, v[1], v[2]]).collect();
            let _ = write_like(&source, &mesh, &moved, true).map(|out| parse(&out, None).map(|_| ()));
        }
    }
    eprintln!("{parsed} of {iterations} hostile files parsed");
    assert!(parsed > iterations / 10 && parsed < iterations, "{parsed} of {iterations} parsed");
}

/// Writes sample outputs for checks outside Rust (`tools/gltf_check.mjs`: the Khronos glTF-Validator and
/// three.js's GLTFLoader): `NSDP_GLTF_SAMPLES=DIR cargo test -p nsdp-geom -- --ignored write_gltf_samples`.
#[test]
#[ignore]
fn write_gltf_samples() {
    let dir = std::path::PathBuf::from(std::env::var("NSDP_GLTF_SAMPLES").expect("NSDP_GLTF_SAMPLES=DIR"));
    std::fs::create_dir_all(&dir).unwrap();
    let (mesh, source) = read(&rich());
    let moved: Vec<Point3> = mesh.vertices.iter().map(|v| [v[0], -v[2], v[1] + 0.25 * v[0]]).collect();
    std::fs::write(dir.join("rich_in.glb"), rich()).unwrap();
    // The 1×1 PNG the rich fixture's relative image URI names.
    let png = "iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAYAAAAfFcSJAAAADUlEQVR42mNkYPhfDwAChwGA60e6kgAAAABJRU5ErkJggg==";
    std::fs::create_dir_all(dir.join("textures")).unwrap();
    std::fs::write(dir.join("textures/skin.png"), base64_decode(png).unwrap()).unwrap();
    std::fs::write(dir.join("rich_moved.glb"), write_like(&source, &mesh, &moved, true).unwrap()).unwrap();
    std::fs::write(dir.join("rich_moved.gltf"), write_like(&source, &mesh, &moved, false).unwrap()).unwrap();
    let quad = Mesh { vertices: QUAD.to_vec(), faces: vec![[0, 1, 2], [0, 2, 3]] };
    std::fs::write(dir.join("plain.glb"), write_plain(&quad, true)).unwrap();
    std::fs::write(dir.join("plain.gltf"), write_plain(&quad, false)).unwrap();
    let frames: Vec<Vec<Point3>> =
        (1..=4).map(|i| QUAD.iter().map(|p| [p[0], p[1], i as f32 * 0.1 * p[0]]).collect()).collect();
    std::fs::write(dir.join("morph.glb"), write_morph_animation(&quad, &frames, 12.0)).unwrap();
}

/// Reads every `.glb`/`.gltf` in `NSDP_GLTF_FOREIGN` (e.g. from `tools/gltf_three_export.mjs`), checks the
/// rest round trip and writes a sheared copy of each to `NSDP_GLTF_FOREIGN/out/` for tools/gltf_check.mjs.
#[test]
#[ignore]
fn parses_foreign_files() {
    let dir = std::path::PathBuf::from(std::env::var("NSDP_GLTF_FOREIGN").expect("NSDP_GLTF_FOREIGN=DIR"));
    std::fs::create_dir_all(dir.join("out")).unwrap();
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        let Some(ext) = path.extension().and_then(|e| e.to_str()).filter(|e| *e == "glb" || *e == "gltf") else {
            continue;
        };
        let (mesh, source) = parse(&std::fs::read(&path).unwrap(), Some(&dir)).unwrap();
        println!("{}: {} vertices, {} faces", path.display(), mesh.vertices.len(), mesh.faces.len());
        let (again, _) = read(&write_like(&source, &mesh, &mesh.vertices, ext == "glb").unwrap());
        close(&again.vertices, &mesh.vertices, 1e-5);
        let sheared: Vec<Point3> = mesh.vertices.iter().map(|v| [v[0] + 0.5 * v[1], v[1], v[2]]).collect();
        let bounds = |k: usize| {
            let xs = sheared.iter().map(|v| v[k]);
            (xs.clone().fold(f32::INFINITY, f32::min), xs.fold(f32::NEG_INFINITY, f32::max))
        };
        println!("  sheared world bounds: x {:?} y {:?} z {:?}", bounds(0), bounds(1), bounds(2));
        let bytes = write_like(&source, &mesh, &sheared, ext == "glb").unwrap();
        close(&read(&bytes).0.vertices, &sheared, 1e-5);
        std::fs::write(dir.join("out").join(path.file_name().unwrap()), bytes).unwrap();
    }
}
