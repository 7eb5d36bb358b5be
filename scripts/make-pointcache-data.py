"""Makes data/pointcache/: point caches written by Blender's own MDD and PC2 exporters.

Usage (Blender 3.4, headless; Debian's `blender` package ships both add-ons):

    blender -b --factory-startup --python scripts/make-pointcache-data.py -- [OUTDIR]

OUTDIR defaults to data/pointcache (relative to the current directory). It builds a cube
(8 vertices) moved, turned and scaled away from the origin, deforms it with a shape key whose
value goes 0 -> 1 linearly over frames 1..3, and exports it with

- `io_shape_mdd` (File > Export > MDD), its defaults but frames 1..3 at the scene's 24 fps:
  `cube.mdd` (world space, Blender's Z-up axes, frame times i / fps seconds from 0);
- `io_export_pc2` (File > Export > Pointcache), its defaults but frames 1..3:
  `cube.pc2` (object space, turned to Y-up: (x, y, z) -> (x, z, -y));
- `io_export_pc2` with world space on, "Convert to Y-up" off and a sampling of 0.5 frames:
  `cube-world-half.pc2` (5 samples at frames 1, 1.5, ..., 3).

and writes `expected.json`: for each file, the sample times Blender was set to and the
positions Blender itself evaluates there (`obj.evaluated_get(depsgraph).to_mesh()`, then the
exporter's transform, computed with mathutils), and `local`, the untransformed object-space
positions at frames 1, 2, 3, which tests/pointcache_blender.rs compares with
what rig::io::pointcache reads.
"""
import json
import math
import os
import sys

import bpy
import mathutils

argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
out = os.path.abspath(argv[0] if argv else os.path.join("data", "pointcache"))
os.makedirs(out, exist_ok=True)

for module in ("io_shape_mdd", "io_export_pc2"):
    bpy.ops.preferences.addon_enable(module=module)

scene = bpy.context.scene
for obj in list(bpy.data.objects):
    bpy.data.objects.remove(obj, do_unlink=True)
bpy.ops.mesh.primitive_cube_add(size=2.0, location=(0.5, -1.25, 2.0), rotation=(0.0, 0.0, math.radians(30.0)))
obj = bpy.context.active_object
obj.name = "Cube"
obj.scale = (1.5, 1.0, 0.75)
bpy.context.view_layer.update()

# A shape key: the top face (z > 0) grows and rises, the bottom one shifts along x.
obj.shape_key_add(name="Basis")
key = obj.shape_key_add(name="Deform")
for i, v in enumerate(key.data):
    x, y, z = v.co
    if z > 0:
        v.co = (1.4 * x, 1.4 * y, z + 0.6)
    else:
        v.co = (x + 0.3, y, z)
key.value = 0.0
key.keyframe_insert("value", frame=1)
key.value = 1.0
key.keyframe_insert("value", frame=3)
for fc in obj.data.shape_keys.animation_data.action.fcurves:
    for kp in fc.keyframe_points:
        kp.interpolation = "LINEAR"
scene.frame_start, scene.frame_end = 1, 3
fps = scene.render.fps / scene.render.fps_base

mat_x90 = mathutils.Matrix.Rotation(-math.pi / 2, 4, "X")


def positions_at(frame, space):
    """The evaluated mesh at a (fractional) frame, as the exporters transform it."""
    scene.frame_set(int(math.floor(frame)), subframe=frame - math.floor(frame))
    depsgraph = bpy.context.evaluated_depsgraph_get()
    ob = obj.evaluated_get(depsgraph)
    me = ob.to_mesh()
    if space == "world":
        me.transform(obj.matrix_world)
    elif space == "local_y_up":
        me.transform(mat_x90)
    pts = [[float(c) for c in v.co] for v in me.vertices]
    ob.to_mesh_clear()
    return pts


files = {}

bpy.ops.export_shape.mdd(filepath=os.path.join(out, "cube.mdd"), fps=fps, frame_start=1, frame_end=3)
files["cube.mdd"] = {
    "exporter": "io_shape_mdd",
    "options": {"fps": fps, "frame_start": 1, "frame_end": 3, "use_rest_frame": False},
    "space": "world",
    "frames": [1.0, 2.0, 3.0],
    "times": [i / fps for i in range(3)],
}

bpy.ops.export_shape.pc2(filepath=os.path.join(out, "cube.pc2"), range_start=1, range_end=3)
files["cube.pc2"] = {
    "exporter": "io_export_pc2",
    "options": {"range_start": 1, "range_end": 3, "sampling": "1", "world_space": False, "rot_x90": True, "apply_modifiers": True},
    "space": "local_y_up",
    "frames": [1.0, 2.0, 3.0],
    "start_frame": 1.0,
    "sample_rate": 1.0,
}

bpy.ops.export_shape.pc2(
    filepath=os.path.join(out, "cube-world-half.pc2"),
    range_start=1, range_end=3, sampling="0.5", world_space=True, rot_x90=False,
)
files["cube-world-half.pc2"] = {
    "exporter": "io_export_pc2",
    "options": {"range_start": 1, "range_end": 3, "sampling": "0.5", "world_space": True, "rot_x90": False, "apply_modifiers": True},
    "space": "world",
    "frames": [1.0, 1.5, 2.0, 2.5, 3.0],
    "start_frame": 1.0,
    "sample_rate": 0.5,
}

for name, f in files.items():
    f["positions"] = [positions_at(fr, f["space"]) for fr in f["frames"]]

doc = {
    "blender": bpy.app.version_string,
    "object": obj.name,
    "points": len(obj.data.vertices),
    "matrix_world": [list(row) for row in obj.matrix_world],
    # The evaluated mesh in object space, Blender's Z-up axes, at frames 1, 2, 3.
    "local": [positions_at(fr, "local") for fr in (1.0, 2.0, 3.0)],
    "files": files,
}
with open(os.path.join(out, "expected.json"), "w") as fh:
    json.dump(doc, fh, indent=1)
    fh.write("\n")
print("wrote", out)
