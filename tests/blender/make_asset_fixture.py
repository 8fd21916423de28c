"""Writes the whole-asset fixture of tests/asset.rs (Blender 4.5 LTS as the bpy module).

Usage: python make_asset_fixture.py OUT_DIR

Builds a small character of two meshes with their own materials and motions, and exports it
with Blender's own writers:

- "Body": a cube whose faces use two materials, "Skin" (its base colour an image texture,
  skin.png, packed into the files that embed images) and "Cloth" (a plain colour), on the
  cube's own UV map; its action "BodyBob" moves it up and down.
- "Hat": a cone with material "Felt" and its own UV map; its action "HatSpin" turns it.

Written as asset.glb (glTF: one animation per action, images embedded), asset.abc (Alembic,
UVs, normals and face sets), asset.usda and asset.usdc (USD: primvars:st, materials, GeomSubsets), next to
asset.json: what Blender holds of it (per mesh: vertex and face counts, the distinct UV
values of its UV map, the materials its faces use; the actions and their frame ranges).
"""

import json
import os
import sys
import tempfile

import bpy
import numpy as np


def image(path):
    img = bpy.data.images.new("skin", 4, 4)
    px = np.zeros((4, 4, 4), dtype=np.float32)
    px[..., 0] = np.linspace(0.2, 1.0, 4)[None, :]
    px[..., 1] = np.linspace(0.1, 0.6, 4)[:, None]
    px[..., 2] = 0.3
    px[..., 3] = 1.0
    img.pixels = px.ravel()
    img.filepath_raw = path
    img.file_format = "PNG"
    img.save()
    img.pack()
    return img


def material(name, colour, texture=None):
    m = bpy.data.materials.new(name)
    m.use_nodes = True
    bsdf = m.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = colour
    if texture is not None:
        tex = m.node_tree.nodes.new("ShaderNodeTexImage")
        tex.image = texture
        m.node_tree.links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
    return m


def main(out):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 12
    scene.render.fps = 24
    skin = material("Skin", (1, 1, 1, 1), image(os.path.join(tempfile.mkdtemp(), "skin.png")))
    cloth = material("Cloth", (0.2, 0.3, 0.8, 1))
    felt = material("Felt", (0.7, 0.1, 0.1, 1))

    bpy.ops.mesh.primitive_cube_add(size=1.0)
    body = bpy.context.object
    body.name = body.data.name = "Body"
    body.data.materials.append(skin)
    body.data.materials.append(cloth)
    for f in body.data.polygons:
        f.material_index = 0 if f.index < 3 else 1
    body.animation_data_create()
    body.animation_data.action = bpy.data.actions.new("BodyBob")
    for frame, z in ((1, 0.0), (6, 0.4), (12, 0.0)):
        body.location = (0, 0, z)
        body.keyframe_insert("location", frame=frame)

    bpy.ops.mesh.primitive_cone_add(vertices=8, radius1=0.4, depth=0.6, location=(0, 0, 0.8))
    hat = bpy.context.object
    hat.name = hat.data.name = "Hat"
    hat.data.materials.append(felt)
    hat.animation_data_create()
    hat.animation_data.action = bpy.data.actions.new("HatSpin")
    for frame, a in ((1, 0.0), (12, 1.5)):
        hat.rotation_euler = (0, 0, a)
        hat.keyframe_insert("rotation_euler", frame=frame)

    bpy.ops.export_scene.gltf(filepath=os.path.join(out, "asset.glb"), export_format="GLB",
                              export_animation_mode="ACTIONS", export_force_sampling=True)
    bpy.ops.wm.alembic_export(filepath=os.path.join(out, "asset.abc"), start=1, end=12,
                              uvs=True, face_sets=True, normals=True)
    for ext in ("usda", "usdc"):
        bpy.ops.wm.usd_export(filepath=os.path.join(out, f"asset.{ext}"), export_animation=True,
                              export_uvmaps=True, export_materials=True, export_textures=False,
                              export_normals=False)
    meta = {"meshes": {}, "actions": {}}
    for o in (body, hat):
        uv = o.data.uv_layers.active
        meta["meshes"][o.name] = {
            "vertices": len(o.data.vertices),
            "faces": len(o.data.polygons),
            "uv": sorted({(round(d.uv[0], 5), round(d.uv[1], 5)) for d in uv.data}),
            "materials": sorted({o.data.materials[f.material_index].name for f in o.data.polygons}),
        }
    for a in bpy.data.actions:
        meta["actions"][a.name] = list(a.frame_range)
    with open(os.path.join(out, "asset.json"), "w") as f:
        json.dump(meta, f, indent=1, sort_keys=True)
        f.write("\n")


if __name__ == "__main__":
    main(sys.argv[1])
