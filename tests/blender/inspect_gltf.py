"""What Blender's glTF importer (the bpy module, Blender 4.5 LTS) sees of a file's asset.

Usage: python inspect_gltf.py IN.glb

Imports IN with Blender's own glTF importer and prints one JSON line: the meshes (name, the
distinct UV values of each UV layer, as Blender stores them, rounded to 1e-6), the materials
(name, whether a base colour image texture feeds their shader), the images (their pixel size)
and the actions (name, keyframe count).
"""

import json
import sys

import bpy


def main(src):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.gltf(filepath=src)
    meshes = []
    for o in bpy.context.scene.objects:
        if o.type != "MESH" or not any(m.type == "ARMATURE" for m in o.modifiers):
            continue
        uvs = {}
        for layer in o.data.uv_layers:
            uvs[layer.name] = sorted({(round(d.uv[0], 6), round(d.uv[1], 6)) for d in layer.data})
        meshes.append({"name": o.name, "uv": uvs,
                       "materials": [s.material.name for s in o.material_slots if s.material]})
    materials = []
    for m in bpy.data.materials:
        textured = bool(m.use_nodes) and any(n.type == "TEX_IMAGE" and n.image for n in m.node_tree.nodes)
        materials.append({"name": m.name, "textured": textured})
    images = [{"name": i.name, "size": list(i.size)} for i in bpy.data.images]
    actions = [{"name": a.name, "keys": max((len(fc.keyframe_points) for fc in a.fcurves), default=0)}
               for a in bpy.data.actions]
    print(json.dumps({"meshes": meshes, "materials": materials, "images": images, "actions": actions}))


if __name__ == "__main__":
    main(sys.argv[1])
