"""Run inside Blender: import a glb and describe what Blender made of it, as JSON.

    blender -b --factory-startup --python tools/blender_import_check.py -- IN.glb OUT.json
"""
import json
import os
import sys

import bpy

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import blender_numpy  # noqa: E402,F401  (Debian's Blender and its NumPy)

argv = sys.argv[sys.argv.index("--") + 1:]
src, dst = argv[0], argv[1]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=src)
out = {"objects": {}, "images": {}, "actions": [], "blender": bpy.app.version_string}
for ob in bpy.data.objects:
    d = {"type": ob.type, "parent": ob.parent.name if ob.parent else None,
         "parent_bone": ob.parent_bone or None}
    if ob.type == "MESH":
        me = ob.data
        d["vertices"] = len(me.vertices)
        d["shape_keys"] = [k.name for k in me.shape_keys.key_blocks] if me.shape_keys else []
        d["materials"] = [m.name for m in me.materials if m]
        d["modifiers"] = [m.type for m in ob.modifiers]
        d["dimensions"] = list(ob.dimensions)
    if ob.type == "ARMATURE":
        d["bones"] = [b.name for b in ob.data.bones]
    out["objects"][ob.name] = d
for im in bpy.data.images:
    out["images"][im.name] = list(im.size)
out["actions"] = [a.name for a in bpy.data.actions]
with open(dst, "w") as f:
    json.dump(out, f)
