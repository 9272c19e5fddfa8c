"""Run inside Blender: import a glb, play one of its animations alone, and report how far each
mesh has moved from its rest pose at the given times, as JSON.

    blender -b --factory-startup --python tools/blender_play_check.py -- IN.glb ANIMATION OUT.json T1 T2 ...

Blender's glTF importer puts every animation on NLA tracks named after it; this plays the one
named ANIMATION as the active action of every owner that has it (objects, armatures, shape
keys), mutes all tracks, and leaves owners without it unanimated (so an animation that keys no
joint moves no bone). Per mesh object and time: the largest distance (metres, world space)
of its evaluated vertices from the rest pose's; per owner: whether the animation keys it.
"""
import json
import os
import sys

import bpy
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import blender_numpy  # noqa: E402,F401  (Debian's Blender and its NumPy)

argv = sys.argv[sys.argv.index("--") + 1:]
src, anim, dst, times = argv[0], argv[1], argv[2], [float(t) for t in argv[3:]]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=src)
scene = bpy.context.scene
fps = scene.render.fps / scene.render.fps_base


def owners():
    for ob in bpy.data.objects:
        yield ob.name, ob
        keys = getattr(ob.data, "shape_keys", None)
        if keys is not None:
            yield f"{ob.name}:shape_keys", keys


keyed = {}
for name, owner in owners():
    ad = owner.animation_data
    if ad is None:
        continue
    action = None
    for track in ad.nla_tracks:
        track.mute = True
        if track.name == anim and track.strips:
            action = track.strips[0].action
    ad.action = action
    keyed[name] = action is not None


def positions():
    dg = bpy.context.evaluated_depsgraph_get()
    out = {}
    for ob in bpy.data.objects:
        if ob.type != "MESH":
            continue
        ev = ob.evaluated_get(dg)
        me = ev.to_mesh()
        co = np.array([ev.matrix_world @ v.co for v in me.vertices])
        ev.to_mesh_clear()
        out[ob.name] = co
    return out


scene.frame_set(0)
rest = positions()
moved = {}
for t in times:
    scene.frame_set(int(round(t * fps)))
    now = positions()
    moved[str(t)] = {n: float(np.linalg.norm(now[n] - rest[n], axis=1).max()) for n in rest}
with open(dst, "w") as f:
    json.dump({"keyed": keyed, "moved": moved, "fps": fps, "blender": bpy.app.version_string}, f)
