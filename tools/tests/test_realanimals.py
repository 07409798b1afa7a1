"""tools/realanimals: the glTF skin baker on a generated file with a known answer, and the real-animal pairs
on ../shared/animals (skipped where that folder is absent)."""

import json
import struct

import numpy as np
import pytest

from realanimals import RealAnimals, VAL_REAL
from realanimals.bake import GLTF_TO_MODEL, Animal, slerp
from realanimals.dataset import DEFAULT_ROOT, animal_files, subdivide, tilt_matrix

# ---------------------------------------------------------------------------------------------------------
# a two-bone strip along glTF +z (forward), bent 90 degrees at the child joint by its one clip


def _glb(path, duplicate=False):
    """A GLB: 3 quads along +z (8 vertices; `duplicate` adds a copy of the last quad's 4 vertices as a second
    primitive, as a seam would), joint 0 'Root' at the origin, joint 1 'Head' at z = 2 (its vertices z >= 2),
    and a clip turning joint 1 from 0 to 90 degrees about x over one second (LINEAR)."""
    xs, zs = [-0.1, 0.1], [0.0, 1.0, 2.0, 3.0]
    pos = np.array([[x, 0.0, z] for z in zs for x in xs], np.float32)
    quads = [[0, 1, 3, 2], [2, 3, 5, 4], [4, 5, 7, 6]]
    tri = np.array([[a, b, c] for a, b, c, d in quads] + [[a, c, d] for a, b, c, d in quads], np.uint16)
    joints = np.array([[0 if p[2] < 2 else 1, 0, 0, 0] for p in pos], np.uint8)
    weights = np.array([[1, 0, 0, 0]] * len(pos), np.float32)
    ibm = np.stack([np.eye(4), np.linalg.inv(_translate([0, 0, 2]))]).astype(np.float32)
    ibm_cm = np.ascontiguousarray(ibm.transpose(0, 2, 1))          # column-major, as glTF stores matrices
    times = np.array([0.0, 1.0], np.float32)
    s = np.sin(np.pi / 4)
    rots = np.array([[0, 0, 0, 1], [s, 0, 0, s]], np.float32)
    blobs = [pos, tri, joints, weights, ibm_cm, times, rots]
    if duplicate:
        blobs += [pos[4:8].copy(), np.array([[0, 1, 3], [0, 3, 2]], np.uint16), joints[4:8].copy(), weights[4:8].copy()]
    data, views = b"", []
    for b in blobs:
        raw = b.tobytes()
        views.append({"buffer": 0, "byteOffset": len(data), "byteLength": len(raw)})
        data += raw + b"\0" * (-len(raw) % 4)
    acc = lambda v, ctype, count, kind: {"bufferView": v, "componentType": ctype, "count": count, "type": kind}
    accessors = [acc(0, 5126, 8, "VEC3"), acc(1, 5123, 18, "SCALAR"), acc(2, 5121, 8, "VEC4"),
                 acc(3, 5126, 8, "VEC4"), acc(4, 5126, 2, "MAT4"), acc(5, 5126, 2, "SCALAR"),
                 acc(6, 5126, 2, "VEC4")]
    prims = [{"attributes": {"POSITION": 0, "JOINTS_0": 2, "WEIGHTS_0": 3}, "indices": 1}]
    if duplicate:
        accessors += [acc(7, 5126, 4, "VEC3"), acc(8, 5123, 6, "SCALAR"), acc(9, 5121, 4, "VEC4"),
                      acc(10, 5126, 4, "VEC4")]
        prims.append({"attributes": {"POSITION": 7, "JOINTS_0": 9, "WEIGHTS_0": 10}, "indices": 8})
    doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0, 2]}],
           "nodes": [{"name": "Root", "children": [1]}, {"name": "Head", "translation": [0, 0, 2]},
                     {"name": "body", "mesh": 0, "skin": 0}],
           "meshes": [{"primitives": prims}], "skins": [{"joints": [0, 1], "inverseBindMatrices": 4}],
           "animations": [{"name": "Bend", "samplers": [{"input": 5, "output": 6, "interpolation": "LINEAR"}],
                           "channels": [{"sampler": 0, "target": {"node": 1, "path": "rotation"}}]}],
           "accessors": accessors, "bufferViews": views, "buffers": [{"byteLength": len(data)}]}
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    body = struct.pack("<II", len(js), 0x4E4F534A) + js + struct.pack("<II", len(data), 0x004E4942) + data
    path.write_bytes(struct.pack("<III", 0x46546C67, 2, 12 + len(body)) + body)
    return pos.astype(np.float64)


def _translate(t):
    m = np.eye(4)
    m[:3, 3] = t
    return m


def _bent(pos, degrees):
    """The strip with the vertices at z >= 2 turned by `degrees` about the x axis through z = 2 (glTF axes)."""
    a = np.radians(degrees)
    rot = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    out = pos.copy()
    head = pos[:, 2] >= 2
    out[head] = (pos[head] - [0, 0, 2]) @ rot.T + [0, 0, 2]
    return out


def test_rest_pose_is_the_bind_pose_in_model_axes_head_to_minus_y(tmp_path):
    pos = _glb(tmp_path / "strip.glb")
    animal = Animal.load(tmp_path / "strip.glb")
    rest = animal.rest()
    np.testing.assert_allclose(rest, pos @ GLTF_TO_MODEL.T, atol=1e-6)
    assert rest[:, 1].argmin() in (6, 7)      # the head joint's end (glTF z = 3) is at model -y
    assert animal.faces.shape == (6, 3) and animal.n_vertices == 8
    assert [c.name for c in animal.clips] == ["Bend"] and animal.clips[0].duration == pytest.approx(1.0)


@pytest.mark.parametrize("t, degrees", [(0.0, 0.0), (0.5, 45.0), (1.0, 90.0), (2.0, 90.0)])
def test_a_clip_turns_the_skinned_vertices_by_the_slerped_joint_rotation(tmp_path, t, degrees):
    pos = _glb(tmp_path / "strip.glb")
    animal = Animal.load(tmp_path / "strip.glb")
    np.testing.assert_allclose(animal.pose(0, t), _bent(pos, degrees) @ GLTF_TO_MODEL.T, atol=1e-5)


def test_vertices_at_one_position_are_welded_and_repeated_faces_dropped(tmp_path):
    pos = _glb(tmp_path / "seam.glb", duplicate=True)
    animal = Animal.load(tmp_path / "seam.glb")
    assert animal.n_vertices == 8 and len(animal.faces) == 6
    np.testing.assert_allclose(animal.pose(0, 1.0), _bent(pos, 90.0) @ GLTF_TO_MODEL.T, atol=1e-5)


def test_slerp_keeps_unit_length_and_takes_the_short_arc():
    q0, q1 = np.array([0, 0, 0, 1.0]), -np.array([np.sin(0.5), 0, 0, np.cos(0.5)])
    mid = slerp(q0, q1, 0.5)
    assert np.linalg.norm(mid) == pytest.approx(1.0)
    np.testing.assert_allclose(mid, [np.sin(0.25), 0, 0, np.cos(0.25)], atol=1e-12)


def test_subdivision_keeps_the_surface_and_quadruples_the_faces():
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.5]], float)
    faces = np.array([[0, 1, 2], [1, 3, 2]])
    lift, new = subdivide(faces, 4)
    assert new.shape == (8, 3) and lift.shape == (4 + 5, 4)
    sub = lift @ verts
    area = lambda v, f: 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1).sum()
    assert area(sub, new) == pytest.approx(area(verts, faces))
    np.testing.assert_allclose(sub[:4], verts)


def test_tilt_is_a_small_rotation_about_a_horizontal_axis():
    rng = np.random.default_rng(0)
    for _ in range(20):
        r = tilt_matrix(rng, 4.0)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.degrees(np.arccos(np.clip(r[2, 2], -1, 1))) <= 12.0 + 1e-9


# ---------------------------------------------------------------------------------------------------------
# the real animals (../shared/animals)

@pytest.fixture(scope="module")
def root():
    if not DEFAULT_ROOT.is_dir():
        pytest.skip(f"real animals not found at {DEFAULT_ROOT}")
    return DEFAULT_ROOT


def test_val_real_holds_whole_species_out_of_training(root):
    train, val = RealAnimals("train", root), RealAnimals("val-real", root)
    assert set(train.files).isdisjoint(val.files)
    assert sorted(train.files + val.files) == animal_files(root)
    assert sorted(val.files) == sorted(VAL_REAL)
    assert not any("fox" in f.lower() for f in train.files)


def test_real_pairs_are_deterministic_and_in_model_space(root):
    from synthquad.space import surface_centroid
    train = RealAnimals("train", root)
    a = [train.sample_pair(np.random.default_rng([7, k])) for k in range(6)]
    b = [RealAnimals("train", root).sample_pair(np.random.default_rng([7, k])) for k in range(6)]
    for p, q in zip(a, b):
        assert p.identity == q.identity and p.times == q.times
        np.testing.assert_array_equal(p.source, q.source)
        np.testing.assert_array_equal(p.target, q.target)
        assert p.source.shape == p.target.shape == p.canonical.shape and p.faces.max() < len(p.source)
        np.testing.assert_allclose(surface_centroid(p.canonical.astype(float), p.faces), 0, atol=1e-5)
        assert p.regions["head"].any() and p.regions["feet"].any()


def test_val_real_pairs_are_unaugmented_animals_at_their_own_density(root):
    val = RealAnimals("val-real", root)
    rng = np.random.default_rng(0)
    counts = {name: Animal.load(root / f).n_vertices for name, f in zip(val.identities, val.files)}
    for _ in range(5):
        p = val.sample_pair(rng)
        assert len(p.source) == counts[p.identity]
