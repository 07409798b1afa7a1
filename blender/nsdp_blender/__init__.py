"""nsdp for Blender (SPEC 12): deform the active mesh from vertex-group handles with Neural Shape Deformation
Priors; the result is a shape key `nsdp`.

Handles are vertex groups, each moving or pinned. A moving group's target is where you moved it in Edit Mode
on the shape key `nsdp target` ("Edit targets"), or where its hook empty carries it. The source is the mesh's
Basis shape key. Deformations run the `nsdp` Python package when Blender's Python can import it, else the
`nsdp` binary (backend.py).
"""

bl_info = {
    "name": "nsdp: Neural Shape Deformation Priors",
    "author": "the nsdp authors",
    "version": (0, 1, 0),
    "blender": (3, 4, 0),
    "location": "3D View > Sidebar > nsdp",
    "description": "Deform a mesh from vertex-group handles with a neural shape deformation prior (CPU)",
    "category": "Mesh",
}

import time

import bpy
import numpy as np
from mathutils import Matrix

from . import backend

RESULT_KEY = "nsdp"
TARGET_KEY = "nsdp target"
LIVE_INTERVAL = 0.2  # seconds between live re-deformations at most


# --- reading the mesh and its handles ---------------------------------------------------------------------------


def basis_key(obj):
    """The Basis shape key, made from the mesh if it has none."""
    if obj.data.shape_keys is None:
        obj.shape_key_add(name="Basis", from_mix=False)
    return obj.data.shape_keys.reference_key


def key_coordinates(key_block):
    co = np.empty(len(key_block.data) * 3, dtype=np.float32)
    key_block.data.foreach_get("co", co)
    return co.reshape(-1, 3)


def triangles(mesh):
    mesh.calc_loop_triangles()
    tris = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int64)
    mesh.loop_triangles.foreach_get("vertices", tris)
    return tris.reshape(-1, 3)


def group_members(obj):
    """Vertex indices of every vertex group, by group index (weight > 0)."""
    members = {g.index: [] for g in obj.vertex_groups}
    for v in obj.data.vertices:
        for g in v.groups:
            if g.weight > 0.0 and g.group in members:
                members[g.group].append(v.index)
    return members


def hook_matrix(obj, handle):
    """Where the hook empty has carried the group since it was assigned, in the mesh's local space."""
    rest = Matrix([handle.hook_rest[i * 4 : i * 4 + 4] for i in range(4)])
    world = obj.matrix_world
    return world.inverted() @ handle.hook.matrix_world @ rest.inverted() @ world


def handle_file(obj, source):
    """The handle file (SPEC 5, mesh units) of the object's handles: a pin entry per pinned group; per moving
    group one offset entry when it moved as a whole, else one target entry per vertex."""
    settings = obj.nsdp
    members = group_members(obj)
    target_key = obj.data.shape_keys.key_blocks.get(TARGET_KEY) if obj.data.shape_keys else None
    targets = key_coordinates(target_key) if target_key is not None else None
    entries = []
    for h in settings.handles:
        group = obj.vertex_groups.get(h.group)
        if group is None:
            raise backend.DeformError(f"handle {h.group!r}: the object has no such vertex group")
        indices = members[group.index]
        if not indices:
            raise backend.DeformError(f"handle {h.group!r}: the vertex group is empty")
        if h.mode == "PIN":
            entries.append({"vertices": indices})
            continue
        if h.hook is not None:
            m = np.array(hook_matrix(obj, h), dtype=np.float64)
            p = source[indices].astype(np.float64)
            moved = p @ m[:3, :3].T + m[:3, 3]
        elif targets is not None:
            moved = targets[indices].astype(np.float64)
        else:
            raise backend.DeformError(
                f"handle {h.group!r} moves but has no target: give it a hook empty, or move it in Edit Mode "
                f"after 'Edit targets'"
            )
        entries += motion_entries(indices, source[indices].astype(np.float64), moved)
    if not entries:
        raise backend.DeformError("no handles: add a vertex group as a handle")
    return {"space": "mesh", "handles": entries}


def motion_entries(indices, before, after):
    d = after - before
    offset = d.mean(axis=0)
    if np.abs(d - offset).max() <= 1e-6 * max(1.0, np.abs(before).max()):
        return [{"vertices": indices, "offset": offset.tolist()}]
    return [{"vertices": [i], "target": t.tolist()} for i, t in zip(indices, after)]


def options(settings):
    refine = None if settings.refine == "MODEL" else settings.refine.lower()
    network = settings.method == "NSDP"
    lam = settings.lambda_ if settings.use_lambda and network and refine != "none" else None
    iterations = settings.iterations if settings.use_iterations and settings.method != "HARMONIC" else None
    if refine == "none":
        iterations = None
    return backend.Options(settings.method.lower(), refine if network else None, lam, iterations)


def preferences(context):
    addon = context.preferences.addons.get(__name__)
    return addon.preferences if addon else None


def deform_object(context, obj):
    """Deforms `obj` from its handles and writes the shape key `nsdp`; returns the backend's Result."""
    if obj.mode == "EDIT":
        obj.update_from_editmode()
    source = key_coordinates(basis_key(obj))
    handles = handle_file(obj, source)
    prefs = preferences(context)
    started = time.perf_counter()
    result = backend.deform(
        source,
        triangles(obj.data),
        handles,
        options(obj.nsdp),
        prefs.backend if prefs else "auto",
        prefs.binary if prefs else "",
    )
    key = obj.data.shape_keys.key_blocks.get(RESULT_KEY) or obj.shape_key_add(name=RESULT_KEY, from_mix=False)
    key.data.foreach_set("co", np.ascontiguousarray(result.vertices, dtype=np.float32).ravel())
    key.value = 1.0
    opts = options(obj.nsdp)
    # The method and λ of the result, on the shape keys' datablock (shape keys themselves hold no properties).
    obj.data.shape_keys[RESULT_KEY] = {
        "method": opts.method,
        "refine": opts.refine or "model",
        "lambda": -1.0 if opts.lambda_ is None else opts.lambda_,
        "iterations": -1 if opts.iterations is None else opts.iterations,
        "backend": result.backend,
    }
    s = obj.nsdp
    # Two lines in the panel: the backend and time; the handles' RMS miss before and after the refinement.
    s.last_report = (
        f"{result.backend}, {time.perf_counter() - started:.2f} s; "
        f"miss {result.miss_before[0]:.4f} → {result.miss_after[0]:.4f}"
    )
    obj.data.update()
    return result


# --- properties -------------------------------------------------------------------------------------------------


def vertex_group_items(self, context):
    obj = context.object if context else None
    if obj is None or obj.type != "MESH":
        return []
    return [(g.name, g.name, "") for g in obj.vertex_groups]


class NSDP_Handle(bpy.types.PropertyGroup):
    group: bpy.props.StringProperty(name="Vertex group")
    mode: bpy.props.EnumProperty(
        name="Mode",
        items=[("MOVE", "Moving", "The group goes to its target"), ("PIN", "Pinned", "The group stays")],
        default="MOVE",
    )
    hook: bpy.props.PointerProperty(
        name="Hook", type=bpy.types.Object, description="An empty that carries the group (optional)"
    )
    hook_rest: bpy.props.FloatVectorProperty(size=16, default=[float(i % 5 == 0) for i in range(16)])


class NSDP_Settings(bpy.types.PropertyGroup):
    handles: bpy.props.CollectionProperty(type=NSDP_Handle)
    active: bpy.props.IntProperty()
    method: bpy.props.EnumProperty(
        name="Method",
        items=[
            ("NSDP", "nsdp", "The networks, then the refinement"),
            ("ARAP", "ARAP", "The as-rigid-as-possible baseline (no network)"),
            ("HARMONIC", "Harmonic", "The harmonic baseline (no network)"),
        ],
    )
    refine: bpy.props.EnumProperty(
        name="Refine",
        items=[
            ("MODEL", "Model's refinement", "The model's refinement (nsdp deform's default)"),
            ("ARAP", "ARAP refinement", "ARAP refinement of the prediction"),
            ("NONE", "No refinement", "The network's field as it is"),
        ],
    )
    use_lambda: bpy.props.BoolProperty(name="λ", description="Override the refinement's data-term weight")
    lambda_: bpy.props.FloatProperty(name="λ", default=0.0, min=0.0)
    use_iterations: bpy.props.BoolProperty(name="Iterations", description="Override the iteration count")
    iterations: bpy.props.IntProperty(name="Iterations", default=20, min=0, max=10000)
    live: bpy.props.BoolProperty(name="Live", description="Re-deform while a hook or target moves")
    last_report: bpy.props.StringProperty()


class NSDP_Preferences(bpy.types.AddonPreferences):
    bl_idname = __name__
    backend: bpy.props.EnumProperty(
        name="Backend",
        items=[
            ("auto", "Automatic", "The Python package when importable, else the binary"),
            ("package", "Python package", "Only the nsdp Python package"),
            ("binary", "nsdp binary", "Only the nsdp binary"),
        ],
    )
    binary: bpy.props.StringProperty(name="nsdp binary", subtype="FILE_PATH", description="Default: nsdp on PATH")

    def draw(self, context):
        self.layout.prop(self, "backend")
        self.layout.prop(self, "binary")


# --- operators --------------------------------------------------------------------------------------------------


def mesh_object(context):
    obj = context.object
    return obj if obj is not None and obj.type == "MESH" else None


class NSDP_OT_add_handle(bpy.types.Operator):
    """Add the active vertex group as a handle"""

    bl_idname = "nsdp.add_handle"
    bl_label = "Add handle"
    bl_options = {"REGISTER", "UNDO"}
    mode: bpy.props.EnumProperty(items=[("MOVE", "Moving", ""), ("PIN", "Pinned", "")], default="MOVE")

    @classmethod
    def poll(cls, context):
        obj = mesh_object(context)
        return obj is not None and obj.vertex_groups.active is not None

    def execute(self, context):
        obj = context.object
        name = obj.vertex_groups.active.name
        if any(h.group == name for h in obj.nsdp.handles):
            self.report({"WARNING"}, f"{name} is a handle already")
            return {"CANCELLED"}
        h = obj.nsdp.handles.add()
        h.group, h.mode = name, self.mode
        obj.nsdp.active = len(obj.nsdp.handles) - 1
        return {"FINISHED"}


class OnMesh:
    """Operators on the active mesh: available when the active object is one."""

    @classmethod
    def poll(cls, context):
        return mesh_object(context) is not None


class OnSelectedHandle:
    """Operators on the selected handle: available when the active mesh has one."""

    @classmethod
    def poll(cls, context):
        obj = mesh_object(context)
        return obj is not None and 0 <= obj.nsdp.active < len(obj.nsdp.handles)


class NSDP_OT_remove_handle(OnSelectedHandle, bpy.types.Operator):
    """Remove the selected handle"""

    bl_idname = "nsdp.remove_handle"
    bl_label = "Remove handle"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        s = context.object.nsdp
        s.handles.remove(s.active)
        s.active = max(0, s.active - 1)
        return {"FINISHED"}


class NSDP_OT_add_hook(OnSelectedHandle, bpy.types.Operator):
    """Add an empty at the selected handle's group; moving it moves the group's target"""

    bl_idname = "nsdp.add_hook"
    bl_label = "Add hook empty"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        obj = context.object
        h = obj.nsdp.handles[obj.nsdp.active]
        group = obj.vertex_groups.get(h.group)
        indices = group_members(obj).get(group.index, []) if group else []
        if not indices:
            self.report({"ERROR"}, f"{h.group}: no such vertex group, or it is empty")
            return {"CANCELLED"}
        centre = key_coordinates(basis_key(obj))[indices].mean(axis=0)
        empty = bpy.data.objects.new(f"nsdp hook {h.group}", None)
        empty.empty_display_type, empty.empty_display_size = "SPHERE", 0.03
        empty.matrix_world = obj.matrix_world @ Matrix.Translation(centre.tolist())
        context.collection.objects.link(empty)
        assign_hook(h, empty)
        return {"FINISHED"}


def assign_hook(handle, empty):
    """Makes `empty` the handle's hook, its current place the group's rest."""
    handle.hook = empty
    handle.hook_rest = [c for row in empty.matrix_world for c in row]


class NSDP_OT_edit_targets(OnMesh, bpy.types.Operator):
    """Edit the handles' targets: the shape key 'nsdp target' becomes active in Edit Mode; move the groups there"""

    bl_idname = "nsdp.edit_targets"
    bl_label = "Edit targets"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        obj = context.object
        basis_key(obj)
        keys = obj.data.shape_keys.key_blocks
        if TARGET_KEY not in keys:
            obj.shape_key_add(name=TARGET_KEY, from_mix=False)
        obj.active_shape_key_index = keys.find(TARGET_KEY)
        if obj.mode != "EDIT":
            bpy.ops.object.mode_set(mode="EDIT")
        return {"FINISHED"}


class NSDP_OT_deform(OnMesh, bpy.types.Operator):
    """Deform the mesh from its handles; the result is the shape key 'nsdp'"""

    bl_idname = "nsdp.deform"
    bl_label = "Deform"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        try:
            deform_object(context, context.object)
        except backend.DeformError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        self.report({"INFO"}, context.object.nsdp.last_report)
        return {"FINISHED"}


# --- live -------------------------------------------------------------------------------------------------------

_live = {"signatures": {}, "scheduled": False, "last": 0.0}


def live_signature(obj):
    """What a live deformation depends on: hook matrices and the target key's coordinates."""
    parts = [tuple(c for row in h.hook.matrix_world for c in row) for h in obj.nsdp.handles if h.hook]
    keys = obj.data.shape_keys
    if keys and TARGET_KEY in keys.key_blocks and obj.mode != "EDIT":
        parts.append(key_coordinates(keys.key_blocks[TARGET_KEY]).tobytes())
    parts.append(tuple((h.group, h.mode) for h in obj.nsdp.handles))
    return hash(tuple(parts))


def live_objects():
    return [o for o in bpy.data.objects if o.type == "MESH" and o.nsdp.live and len(o.nsdp.handles)]


def live_run():
    """The timer: re-deforms the live objects whose targets changed; the newest state wins, at most every
    LIVE_INTERVAL seconds."""
    _live["scheduled"] = False
    for obj in live_objects():
        signature = live_signature(obj)
        if _live["signatures"].get(obj.name) == signature:
            continue
        _live["signatures"][obj.name] = signature
        try:
            deform_object(bpy.context, obj)
        except backend.DeformError as e:
            obj.nsdp.last_report = f"error: {e}"
    _live["last"] = time.perf_counter()
    return None


def live_handler(scene, depsgraph=None):
    if _live["scheduled"] or not live_objects():
        return
    _live["scheduled"] = True
    wait = max(0.0, LIVE_INTERVAL - (time.perf_counter() - _live["last"]))
    bpy.app.timers.register(live_run, first_interval=wait)


# --- panel ------------------------------------------------------------------------------------------------------


class NSDP_UL_handles(bpy.types.UIList):
    def draw_item(self, context, layout, data, item, icon, active_data, active_propname):
        moving = item.mode == "MOVE"
        layout.label(text=item.group, icon="ORIENTATION_VIEW" if moving else "PINNED")
        if moving:
            layout.label(text="", icon="EMPTY_AXIS" if item.hook else "EDITMODE_HLT")


class NSDP_PT_panel(bpy.types.Panel):
    bl_label = "nsdp"
    bl_idname = "NSDP_PT_panel"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "nsdp"

    def draw(self, context):
        layout = self.layout
        obj = mesh_object(context)
        if obj is None:
            layout.label(text="Select a mesh")
            return
        s = obj.nsdp
        prefs = preferences(context)
        try:
            used = backend.choose(prefs.backend if prefs else "auto", prefs.binary if prefs else "")
            layout.label(text=f"{obj.name}, {len(obj.data.vertices)} vertices", icon="MESH_DATA")
            layout.label(text="Python package" if used == "package" else "nsdp binary", icon="SETTINGS")
        except backend.DeformError as e:
            layout.label(text=str(e), icon="ERROR")
        row = layout.row()
        row.template_list("NSDP_UL_handles", "", s, "handles", s, "active", rows=4)
        col = row.column(align=True)
        col.operator("nsdp.add_handle", icon="ADD", text="").mode = "MOVE"
        col.operator("nsdp.add_handle", icon="PINNED", text="").mode = "PIN"
        col.operator("nsdp.remove_handle", icon="REMOVE", text="")
        if 0 <= s.active < len(s.handles):
            h = s.handles[s.active]
            layout.prop(h, "mode", expand=True)
            if h.mode == "MOVE":
                row = layout.row(align=True)
                row.prop(h, "hook", text="")
                row.operator("nsdp.add_hook", text="", icon="EMPTY_AXIS")
        layout.operator("nsdp.edit_targets", icon="EDITMODE_HLT")
        layout.prop(s, "method", text="")
        if s.method == "NSDP":
            layout.prop(s, "refine", text="")
        row = layout.row(align=True)
        row.prop(s, "use_lambda", text="")
        sub = row.row()
        sub.enabled = s.use_lambda
        sub.prop(s, "lambda_")
        row = layout.row(align=True)
        row.prop(s, "use_iterations", text="")
        sub = row.row()
        sub.enabled = s.use_iterations
        sub.prop(s, "iterations")
        row = layout.row(align=True)
        row.scale_y = 1.4
        row.operator("nsdp.deform", icon="MOD_SIMPLEDEFORM")
        row.prop(s, "live", toggle=True, icon="PLAY")
        for i, line in enumerate(s.last_report.split("; ") if s.last_report else []):
            layout.label(text=line, icon="INFO" if i == 0 else "BLANK1")


CLASSES = (
    NSDP_Handle,
    NSDP_Settings,
    NSDP_Preferences,
    NSDP_OT_add_handle,
    NSDP_OT_remove_handle,
    NSDP_OT_add_hook,
    NSDP_OT_edit_targets,
    NSDP_OT_deform,
    NSDP_UL_handles,
    NSDP_PT_panel,
)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Object.nsdp = bpy.props.PointerProperty(type=NSDP_Settings)
    bpy.app.handlers.depsgraph_update_post.append(live_handler)


def unregister():
    if live_handler in bpy.app.handlers.depsgraph_update_post:
        bpy.app.handlers.depsgraph_update_post.remove(live_handler)
    del bpy.types.Object.nsdp
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
