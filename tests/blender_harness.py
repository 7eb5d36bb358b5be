"""The Blender side of tests/blender.rs: poses the rig that an exported script built and writes
the evaluated mesh.

    blender -b -Y --factory-startup --python-exit-code 1 --python rig.py \
        --python tests/blender_harness.py -- POSES.json OUT.json

POSES.json: {"poses": [[theta_0, ..., theta_{D-1}], ...]} in radians, the rig's pose order.
For each pose it sets the DOF channels (rotation_euler) of the primary pose bones, lets the
depsgraph evaluate the drivers and the Armature modifier (view_layer.update), and reads the
evaluated mesh's vertex positions in the mesh's own space (the rig's coordinates, in the vertex
order the script built: the rig's). OUT.json: {"blender": version, "positions": [[x, y, z, ...]
per pose], "channels": [[[dt_x, ..., w_z] per helper] per pose], "drivers": n, "invalid": [...],
"not_simple": [...], "autoexec_fail": bool, "info": the script's record}.
"""
import json
import sys

import bpy

poses_path, out_path = sys.argv[sys.argv.index("--") + 1 :]
with open(poses_path) as f:
    poses = json.load(f)["poses"]

arms = [o for o in bpy.data.objects if o.type == "ARMATURE" and "helperbones" in o]
if len(arms) != 1:
    raise SystemExit("expected one helperbones armature, found %d" % len(arms))
arm = arms[0]
info = json.loads(arm["helperbones"])
body = bpy.data.objects[info["mesh"]]
channels = ("dt_x", "dt_y", "dt_z", "w_x", "w_y", "w_z")

# Every driver must be valid and, when scripted, a simple expression (run without Python).
invalid, not_simple = [], []
for fc in arm.animation_data.drivers:
    where = "%s[%d]" % (fc.data_path, fc.array_index)
    if not (fc.driver.is_valid and fc.is_valid):
        invalid.append(where)
    if fc.driver.type == "SCRIPTED" and not fc.driver.is_simple_expression:
        not_simple.append(where + ": " + fc.driver.expression)

positions, helper_channels = [], []
count = len(body.data.vertices)
for pose in poses:
    for name in {d["joint"] for d in info["dofs"]}:
        arm.pose.bones[name].rotation_euler = (0.0, 0.0, 0.0)
    for d, value in zip(info["dofs"], pose):
        arm.pose.bones[d["joint"]].rotation_euler[d["axis"]] = value
    bpy.context.view_layer.update()
    depsgraph = bpy.context.evaluated_depsgraph_get()
    evaluated = body.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    if len(mesh.vertices) != count:
        raise SystemExit("evaluated mesh has %d vertices, not %d" % (len(mesh.vertices), count))
    co = [0.0] * (3 * count)
    mesh.vertices.foreach_get("co", co)
    evaluated.to_mesh_clear()
    positions.append(co)
    pose_bones = arm.evaluated_get(depsgraph).pose.bones
    helper_channels.append([[float(pose_bones[h][c]) for c in channels] for h in info["helpers"]])

with open(out_path, "w") as f:
    json.dump(
        {
            "blender": bpy.app.version_string,
            "positions": positions,
            "channels": helper_channels,
            "drivers": len(arm.animation_data.drivers),
            "invalid": invalid,
            "not_simple": not_simple,
            "autoexec_fail": bool(bpy.app.autoexec_fail),
            "info": info,
        },
        f,
    )
print("harness: %d poses, %d vertices, %d drivers" % (len(poses), count, len(arm.animation_data.drivers)))
