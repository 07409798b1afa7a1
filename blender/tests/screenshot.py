"""Screenshot of the add-on's panel and a deformed fox in Blender's own UI (docs/blender.png). Run by
blender/tests/screenshot.sh under a virtual display: opens the .blend that test_addon.py saved, carries the
front-left foot's hook empty up and forward, deforms with the panel's Deform, shows the panel (in the Item
tab: see show_panel_in_item_tab), saves the window and quits."""

import os

import bpy
from mathutils import Euler, Matrix, Vector

OUT = os.environ["NSDP_SCREENSHOT"]
LIFT = Vector((0.0, -0.08, 0.13))  # the hook's offset from where it was made, metres
bpy.ops.preferences.addon_enable(module="nsdp_blender")


def view3d():
    for area in bpy.context.window.screen.areas:
        if area.type == "VIEW_3D":
            return area


def setup():
    obj = bpy.data.objects["fox"]
    for o in bpy.context.view_layer.objects:
        o.select_set(o is obj)
    bpy.context.view_layer.objects.active = obj
    h = obj.nsdp.handles[0]
    rest = Matrix([h.hook_rest[i * 4 : i * 4 + 4] for i in range(4)])
    h.hook.matrix_world = Matrix.Translation(LIFT) @ rest
    bpy.context.view_layer.update()
    obj.nsdp.active = 0
    bpy.ops.nsdp.deform()
    obj.active_shape_key_index = obj.data.shape_keys.key_blocks.find("nsdp")
    area = view3d()
    space = area.spaces.active
    space.show_region_ui = True
    space.shading.type = "SOLID"
    r3d = space.region_3d
    r3d.view_perspective = "PERSP"
    r3d.view_location = Vector((0.0, -0.05, 0.28))
    r3d.view_rotation = Euler((1.25, 0.0, -2.0)).to_quaternion()
    r3d.view_distance = 1.5
    return None


def show_panel_in_item_tab():
    """Blender 3.4 cannot switch the sidebar's tab from a script (and simulated clicks on it did not take), so
    for the picture the add-on's panel is drawn in the Item tab, which the sidebar opens on, below the
    Transform panel: the same class, its category changed."""
    import nsdp_blender

    bpy.utils.unregister_class(nsdp_blender.NSDP_PT_panel)
    nsdp_blender.NSDP_PT_panel.bl_category = "Item"
    bpy.utils.register_class(nsdp_blender.NSDP_PT_panel)
    return None


def shoot():
    bpy.ops.screen.screenshot(filepath=OUT)
    print("saved", OUT, flush=True)
    bpy.ops.wm.quit_blender()


bpy.app.timers.register(setup, first_interval=0.5)
bpy.app.timers.register(show_panel_in_item_tab, first_interval=3.5)
bpy.app.timers.register(shoot, first_interval=6.0)
