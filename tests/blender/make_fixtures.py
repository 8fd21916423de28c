"""Writes the Blender-made fixtures of tests/readers.rs (Blender 4.5 LTS as the bpy module).

Usage: python make_fixtures.py OUT_DIR

Builds two small animated scenes and exports them with Blender's own writers, next to what
Blender itself evaluated at every frame (the reference a reader must reproduce):

- scene "layered": an Empty "Rig" (animated rotation, non-uniform scale) parenting a UV sphere
  "Blob" (an animated shape key, an animated location), and a cube "Box" (animated location).
  Written as blender.abc (Alembic, Ogawa), blender.usda and blender.usdc (USD, shape keys
  evaluated into point samples), and blender_morph.glb (glTF: the shape key as a morph
  target); all share the references blender.<object>.*.f32.
- scene "skinned": a subdivided cylinder "Limb" deformed by a two-bone armature with an
  animated bend, written as blender_skin.glb (glTF skin), and as blender_skel.usda with the
  USD writer's defaults (UsdSkel, which flatskin refuses).

References, little-endian float32, P x N x 3, world positions of Blender's vertices at
frames 1..P:
- <stem>.<object>.yup.f32: in Y-up coordinates, (x, y, z)_Y = (x, z, -y)_Blender: what the
  Alembic and glTF writers store;
- <stem>.<object>.zup.f32: as Blender holds them (Z up): what the USD writer stores.
fixtures.json lists vertices, frames and the frame rate of each.
"""

import json
import math
import os
import sys

import bpy
import numpy as np

FRAMES = 12


def evaluated(obj):
    depsgraph = bpy.context.evaluated_depsgraph_get()
    ev = obj.evaluated_get(depsgraph)
    mesh = ev.to_mesh()
    co = np.empty(len(mesh.vertices) * 3, dtype=np.float64)
    mesh.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3)
    m = np.array(ev.matrix_world)
    world = co @ m[:3, :3].T + m[:3, 3]
    ev.to_mesh_clear()
    return world


def record(objects):
    scene = bpy.context.scene
    frames = {o.name: [] for o in objects}
    for f in range(1, FRAMES + 1):
        scene.frame_set(f)
        for o in objects:
            frames[o.name].append(evaluated(o))
    return {k: np.stack(v) for k, v in frames.items()}


def write_refs(out, stem, frames, meta):
    for name, p in frames.items():
        yup = np.stack([p[..., 0], p[..., 2], -p[..., 1]], axis=-1)
        yup.astype("<f4").tofile(os.path.join(out, f"{stem}.{name}.yup.f32"))
        p.astype("<f4").tofile(os.path.join(out, f"{stem}.{name}.zup.f32"))
        meta[f"{stem}.{name}"] = {
            "vertices": int(p.shape[1]),
            "frames": int(p.shape[0]),
            "fps": bpy.context.scene.render.fps,
        }


def layered():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, FRAMES
    scene.render.fps = 24

    rig = bpy.data.objects.new("Rig", None)
    scene.collection.objects.link(rig)
    rig.location = (0.5, 0.0, 0.2)
    rig.scale = (1.0, 1.5, 0.8)
    for f, angle in ((1, 0.0), (FRAMES, 60.0)):
        rig.rotation_euler = (math.radians(10.0), 0.0, math.radians(angle))
        rig.keyframe_insert("rotation_euler", frame=f)

    bpy.ops.mesh.primitive_uv_sphere_add(segments=12, ring_count=7, radius=1.0)
    blob = bpy.context.active_object
    blob.name = blob.data.name = "Blob"
    blob.parent = rig
    blob.shape_key_add(name="Basis")
    key = blob.shape_key_add(name="Bulge")
    for i, v in enumerate(key.data):
        x, y, z = v.co
        v.co = (x * (1.0 + 0.5 * max(z, 0.0)), y, z + 0.3 * x * x)
    for f, w in ((1, 0.0), (FRAMES // 2, 1.0), (FRAMES, 0.3)):
        key.value = w
        key.keyframe_insert("value", frame=f)
    for f, loc in ((1, (0.0, 0.0, 0.0)), (FRAMES, (0.4, -0.2, 0.6))):
        blob.location = loc
        blob.keyframe_insert("location", frame=f)

    bpy.ops.mesh.primitive_cube_add(size=0.5, location=(3.0, 0.0, 0.0))
    box = bpy.context.active_object
    box.name = box.data.name = "Box"
    for f, loc in ((1, (3.0, 0.0, 0.0)), (FRAMES, (3.0, 1.0, 0.5))):
        box.location = loc
        box.keyframe_insert("location", frame=f)
    return [blob, box]


def skinned():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, FRAMES
    scene.render.fps = 24
    # A tube of 7 rings of 10 vertices from z = 0 to 2, quads between the rings.
    ring, rings = 10, 7
    verts = [(0.3 * math.cos(2 * math.pi * k / ring), 0.3 * math.sin(2 * math.pi * k / ring),
              2.0 * r / (rings - 1)) for r in range(rings) for k in range(ring)]
    faces = [(r * ring + k, r * ring + (k + 1) % ring, (r + 1) * ring + (k + 1) % ring,
              (r + 1) * ring + k) for r in range(rings - 1) for k in range(ring)]
    data = bpy.data.meshes.new("Limb")
    data.from_pydata(verts, [], faces)
    limb = bpy.data.objects.new("Limb", data)
    scene.collection.objects.link(limb)

    arm_data = bpy.data.armatures.new("Skeleton")
    arm = bpy.data.objects.new("Skeleton", arm_data)
    scene.collection.objects.link(arm)
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    lower = arm_data.edit_bones.new("Lower")
    lower.head, lower.tail = (0, 0, 0), (0, 0, 1)
    upper = arm_data.edit_bones.new("Upper")
    upper.head, upper.tail = (0, 0, 1), (0, 0, 2)
    upper.parent = lower
    upper.use_connect = True
    bpy.ops.object.mode_set(mode="OBJECT")

    lo = limb.vertex_groups.new(name="Lower")
    up = limb.vertex_groups.new(name="Upper")
    for v in limb.data.vertices:
        t = min(max((v.co.z - 0.6) / 0.8, 0.0), 1.0)  # blend across the joint
        lo.add([v.index], 1.0 - t, "REPLACE")
        up.add([v.index], t, "REPLACE")
    mod = limb.modifiers.new("Armature", "ARMATURE")
    mod.object = arm
    limb.parent = arm

    bone = arm.pose.bones["Upper"]
    bone.rotation_mode = "XYZ"
    for f, angle in ((1, 0.0), (FRAMES // 2, 50.0), (FRAMES, 20.0)):
        bone.rotation_euler = (math.radians(angle), 0.0, 0.0)
        bone.keyframe_insert("rotation_euler", frame=f)
    for f, z in ((1, 0.0), (FRAMES, 0.5)):
        arm.location = (0.0, 0.0, z)
        arm.keyframe_insert("location", frame=f)
    return [limb]


def main(out):
    os.makedirs(out, exist_ok=True)
    meta = {}

    objects = layered()
    frames = record(objects)
    write_refs(out, "blender", frames, meta)
    bpy.ops.wm.alembic_export(
        filepath=os.path.join(out, "blender.abc"), start=1, end=FRAMES, uvs=False,
        normals=False, face_sets=False, export_hair=False, export_particles=False)
    # Shape keys and armatures as evaluated points (a point cache), not UsdSkel.
    for ext in ("usda", "usdc"):
        bpy.ops.wm.usd_export(
            filepath=os.path.join(out, f"blender.{ext}"), export_animation=True,
            export_uvmaps=False, export_normals=False, export_materials=False,
            export_shapekeys=False, export_armatures=False)
    bpy.ops.export_scene.gltf(
        filepath=os.path.join(out, "blender_morph.glb"), export_format="GLB",
        export_animations=True, export_morph=True, export_morph_normal=False,
        export_normals=False, export_texcoords=False, export_materials="NONE",
        export_apply=False)

    objects = skinned()
    frames = record(objects)
    bpy.ops.export_scene.gltf(
        filepath=os.path.join(out, "blender_skin.glb"), export_format="GLB",
        export_animations=True, export_skins=True, export_normals=False,
        export_texcoords=False, export_materials="NONE", export_apply=False)
    write_refs(out, "blender_skin", frames, meta)
    # With the USD writer's defaults the armature becomes UsdSkel, which readers must refuse
    # rather than play as a still mesh.
    bpy.ops.wm.usd_export(
        filepath=os.path.join(out, "blender_skel.usda"), export_animation=True,
        export_uvmaps=False, export_normals=False, export_materials=False)

    with open(os.path.join(out, "fixtures.json"), "w") as f:
        json.dump(meta, f, indent=1, sort_keys=True)
    print(json.dumps(meta))


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1] if "--" in sys.argv else sys.argv[1])
