"""Headless test of the Blender add-on (SPEC 12), run inside Blender by blender/tests/run.sh:

    blender -b --factory-startup --python-exit-code 1 --python blender/tests/test_addon.py

It installs the add-on from a zip, builds the shipped fox from its OBJ lines, makes vertex groups of its feet
and head, moves the front-left foot in Edit Mode (on the 'nsdp target' shape key) and deforms; then moves a
hook empty instead; and checks each shape key 'nsdp' against `nsdp deform` on the same mesh and handles.
Each case runs on the `nsdp` binary and, where Blender's Python can import the package (run.sh puts it in the
user scripts' addons/modules folder), on the package too. $NSDP_BIN is the binary; the repository's
examples/fox_pose.obj is the fox.
"""

import json
import os
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import bmesh
import bpy
import numpy as np
from mathutils import Vector

REPO = Path(__file__).resolve().parents[2]
FOX = REPO / "examples" / "fox_pose.obj"
BIN = os.environ["NSDP_BIN"]
TOLERANCE = 1e-5  # mesh units (the fox is 0.7 m long); float32 offsets computed two ways differ by ~1e-8
checks = []


def check(ok, what):
    checks.append((ok, what))
    print(("ok   " if ok else "FAIL ") + what, flush=True)


def install_addon(tmp):
    archive = tmp / "nsdp_blender.zip"
    with zipfile.ZipFile(archive, "w") as z:
        for f in sorted((REPO / "blender" / "nsdp_blender").glob("*.py")):
            z.write(f, f"nsdp_blender/{f.name}")
    bpy.ops.preferences.addon_install(filepath=str(archive), overwrite=True)
    bpy.ops.preferences.addon_enable(module="nsdp_blender")
    import nsdp_blender

    return nsdp_blender


def build_fox():
    vertices, faces = [], []
    for line in FOX.read_text().splitlines():
        if line.startswith("v "):
            vertices.append([float(c) for c in line.split()[1:4]])
        elif line.startswith("f "):
            faces.append([int(c.split("/")[0]) - 1 for c in line.split()[1:]])
    mesh = bpy.data.meshes.new("fox")
    mesh.from_pydata(vertices, [], faces)
    obj = bpy.data.objects.new("fox", mesh)
    bpy.context.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    obj.select_set(True)
    return obj, np.array(vertices, dtype=np.float32)


def groups_of(v):
    """Feet (the lowest 15 % of the height; left/right by x, front/back by y on each side) and head (the 10 %
    furthest toward -y above them)."""
    low = v[:, 2] < v[:, 2].min() + 0.15 * np.ptp(v[:, 2])
    left = v[:, 0] < 0.0
    groups = {}
    for side, on_side in (("left", left), ("right", ~left)):
        feet = low & on_side
        front = v[:, 1] < v[feet, 1].mean()
        groups[f"front_{side}"] = np.flatnonzero(feet & front)
        groups[f"back_{side}"] = np.flatnonzero(feet & ~front)
    groups["head"] = np.flatnonzero((v[:, 1] < v[:, 1].min() + 0.1 * np.ptp(v[:, 1])) & ~low)
    return groups


def cli_reference(tmp, groups, offset, name):
    """`nsdp deform` on the fox with the same groups: front_left moved by `offset`, the others pinned."""
    entries = [{"vertices": groups["front_left"].tolist(), "offset": list(offset)}]
    entries += [{"vertices": idx.tolist()} for g, idx in groups.items() if g != "front_left"]
    handles, out = tmp / f"{name}.json", tmp / f"{name}.obj"
    handles.write_text(json.dumps({"space": "mesh", "handles": entries}))
    done = subprocess.run([BIN, "deform", "--mesh", FOX, "--handles", handles, "-o", out, "-q"], capture_output=True)
    assert done.returncode == 0, done.stderr
    rows = [line.split()[1:4] for line in out.read_text().splitlines() if line.startswith("v ")]
    return np.array(rows, dtype=np.float64)


def result_key(obj):
    kb = obj.data.shape_keys.key_blocks["nsdp"]
    co = np.empty(len(kb.data) * 3, dtype=np.float32)
    kb.data.foreach_get("co", co)
    return co.reshape(-1, 3).astype(np.float64), kb


def deform_and_compare(addon, obj, reference, what):
    prefs = bpy.context.preferences.addons["nsdp_blender"].preferences
    backends = ["binary"] + (["package"] if addon.backend.package_available() else [])
    for b in backends:
        prefs.backend = b
        assert bpy.ops.nsdp.deform() == {"FINISHED"}
        got, kb = result_key(obj)
        diff = np.abs(got - reference).max()
        props = obj.data.shape_keys["nsdp"]
        check(diff < TOLERANCE and props["backend"] == b, f"{what}, {b}: shape key vs nsdp deform, max |d| = {diff:.2e}")
        check(kb.value == 1.0 and props["method"] == "nsdp", f"{what}, {b}: key 'nsdp' at 1.0 with its method")
        print(f"      {obj.nsdp.last_report}", flush=True)
    return backends


def main():
    tmp = Path(tempfile.mkdtemp(prefix="nsdp-blender-test-"))
    addon = install_addon(tmp)
    print(f"package importable in Blender's Python {sys.version.split()[0]}: {addon.backend.package_available()}")
    bpy.ops.object.select_all(action="SELECT")
    bpy.ops.object.delete()
    obj, source = build_fox()
    groups = groups_of(source)
    check(all(len(g) > 10 for g in groups.values()), f"groups: {', '.join(f'{k} {len(g)}' for k, g in groups.items())}")
    for name, idx in groups.items():
        obj.vertex_groups.new(name=name).add(idx.tolist(), 1.0, "REPLACE")
        obj.vertex_groups.active = obj.vertex_groups[name]
        bpy.ops.nsdp.add_handle(mode="MOVE" if name == "front_left" else "PIN")

    # 1. Move the front-left foot in Edit Mode on the target key, as a user does with G.
    offset = (0.0, -0.06, 0.09)
    assert bpy.ops.nsdp.edit_targets() == {"FINISHED"} and obj.mode == "EDIT"
    bm = bmesh.from_edit_mesh(obj.data)
    bm.verts.ensure_lookup_table()
    for i in groups["front_left"]:
        bm.verts[i].co += Vector(offset)
    bmesh.update_edit_mesh(obj.data)
    bpy.ops.object.mode_set(mode="OBJECT")
    reference = cli_reference(tmp, groups, offset, "edit")
    check(np.abs(reference - source).max() > 0.05, "the reference deformation moves the foot")
    deform_and_compare(addon, obj, reference, "Edit Mode target")
    basis = obj.data.shape_keys.reference_key
    co = np.empty(len(basis.data) * 3, dtype=np.float32)
    basis.data.foreach_get("co", co)
    check(np.array_equal(co.reshape(-1, 3), source), "the Basis (the source) is untouched")

    # 2. A hook empty carries the foot instead (the target key no longer counts for it).
    obj.nsdp.active = 0
    assert bpy.ops.nsdp.add_hook() == {"FINISHED"}
    hook = obj.nsdp.handles[0].hook
    hook_offset = (0.0, 0.05, 0.12)
    hook.location = hook.location + Vector(hook_offset)
    bpy.context.view_layer.update()
    reference = cli_reference(tmp, groups, hook_offset, "hook")
    deform_and_compare(addon, obj, reference, "hook empty")

    # 3. Live: moving the hook re-deforms through the add-on's timer (called here: no event loop in -b).
    obj.nsdp.live = True
    live_offset = (0.0, -0.03, 0.05)
    hook.location = hook.location + Vector(live_offset) - Vector(hook_offset)
    bpy.context.view_layer.update()
    addon.live_handler(bpy.context.scene)
    addon.live_run()
    got, _ = result_key(obj)
    diff = np.abs(got - cli_reference(tmp, groups, live_offset, "live")).max()
    check(diff < TOLERANCE, f"live: the moved hook re-deformed the key, max |d| = {diff:.2e}")

    # 4. A refused deformation reports nsdp's message and leaves the key as it was.
    obj.nsdp.live = False
    obj.vertex_groups.new(name="empty")
    obj.nsdp.handles.add().group = "empty"
    before, _ = result_key(obj)
    try:
        result = bpy.ops.nsdp.deform()
    except RuntimeError as e:  # reports of ERROR level raise in background mode
        result = str(e)
    check("the vertex group is empty" in str(result), f"an empty group is refused: {str(result).strip()}")
    check(np.array_equal(result_key(obj)[0], before), "the refused deformation left the key alone")

    if os.environ.get("NSDP_BLENDER_SAVE"):
        obj.nsdp.handles.remove(len(obj.nsdp.handles) - 1)
        bpy.ops.wm.save_as_mainfile(filepath=os.environ["NSDP_BLENDER_SAVE"])
    failed = [w for ok, w in checks if not ok]
    print(f"{len(checks) - len(failed)} of {len(checks)} checks passed")
    if failed:
        sys.exit(1)


try:
    main()
except Exception:
    import traceback

    traceback.print_exc()
    sys.exit(1)
