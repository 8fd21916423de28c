"""Plays a glTF file in Blender (the bpy module, Blender 4.5 LTS) and writes its evaluated mesh.

Usage: python play_gltf.py IN.glb OUT.f32

Imports IN with Blender's own glTF importer, then for every key of the first animation sets the
scene to that frame, evaluates the skinned mesh (armature modifier and all) and appends its
vertex positions in world space, converted back from Blender's Z-up to glTF's Y-up
(glTF (x, y, z) = Blender (x, z, -y)), as little-endian float32: P x N x 3. Prints one JSON
line: vertices, frames, the Blender frame range, the scene's frame rate.
"""

import json
import sys

import bpy
import numpy as np


def main(src, dst):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.gltf(filepath=src)
    # The skinned mesh (the importer adds a bone display shape, a mesh without modifiers).
    meshes = [o for o in bpy.context.scene.objects
              if o.type == "MESH" and any(m.type == "ARMATURE" for m in o.modifiers)]
    if len(meshes) != 1:
        raise SystemExit(f"expected one skinned mesh, found {len(meshes)}")
    obj = meshes[0]
    actions = list(bpy.data.actions)
    # The keys, in Blender frames (time x the scene's rate; fractional when the rates differ).
    keys = sorted({round(k.co[0], 4) for a in actions for fc in a.fcurves for k in fc.keyframe_points})
    if not keys:
        raise SystemExit("the file has no animation keys")
    scene = bpy.context.scene
    start, end, frames = keys[0], keys[-1], len(keys)
    out = []
    for key in keys:
        whole = int(np.floor(key))
        scene.frame_set(whole, subframe=key - whole)
        depsgraph = bpy.context.evaluated_depsgraph_get()
        evaluated = obj.evaluated_get(depsgraph)
        mesh = evaluated.to_mesh()
        co = np.empty(3 * len(mesh.vertices), dtype=np.float64)
        mesh.vertices.foreach_get("co", co)
        co = co.reshape(-1, 3)
        world = np.array(evaluated.matrix_world)
        co = co @ world[:3, :3].T + world[:3, 3]
        evaluated.to_mesh_clear()
        out.append(np.stack([co[:, 0], co[:, 2], -co[:, 1]], axis=1))
    data = np.stack(out).astype("<f4")
    data.tofile(dst)
    print(json.dumps({"vertices": data.shape[1], "frames": frames, "start": start, "end": end,
                      "fps": scene.render.fps, "actions": len(actions)}))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
