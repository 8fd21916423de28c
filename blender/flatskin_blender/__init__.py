"""flatskin for Blender: File > Import > flatskin (.fsk) and File > Export > flatskin (.fsk).

Import makes a mesh object with the file's faces, UVs and materials. A rig whose handles are
rigid or similarities becomes an armature (one bone per handle, vertex groups from the
weights, an action keyed at every frame) that an animator can edit; any other file (affine
handles, a position layer) plays through a frame-change handler that decodes the frame asked
for, without writing a cache. Export encodes the active object's evaluated mesh over the
scene's frame range (modifiers and armatures applied) through the flatskin package.
"""

from __future__ import annotations


import math

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper

import flatskin

bl_info = {
    "name": "flatskin",
    "blender": (4, 2, 0),
    "category": "Import-Export",
    "description": "Import and export .fsk mesh animations",
    "location": "File > Import / Export > flatskin (.fsk)",
}

#: The custom property naming the .fsk file a handler-played object shows.
PATH_PROPERTY = "flatskin_path"

#: Open decoders by path, for the frame-change handler.
_decoders: dict = {}

#: How far from a similarity (|A^T A - s^2 I| relative to s^2) a handle may be and still
#: become a bone: f32 round-off of a fitted rigid or similarity rig.
SIMILARITY_TOLERANCE = 1e-5


def _decoder(path: str) -> flatskin.Decoder:
    d = _decoders.get(path)
    if d is None:
        d = _decoders[path] = flatskin.Decoder(path)
    return d


def _frame_index(scene: bpy.types.Scene, d: flatskin.Decoder) -> int:
    """The file's frame shown at the scene's current frame (clamped to the file)."""
    return int(min(max(scene.frame_current - int(round(d.start_frame)), 0), d.frames - 1))


@bpy.app.handlers.persistent
def _play(scene: bpy.types.Scene, *_args) -> None:
    """Frame change: every object showing a .fsk gets the frame asked for."""
    for ob in scene.objects:
        path = ob.get(PATH_PROPERTY)
        if not path or ob.type != "MESH":
            continue
        try:
            d = _decoder(path)
            frame = d.frame(_frame_index(scene, d))
        except (flatskin.Error, OSError) as e:
            print(f"flatskin: {path}: {e}")
            continue
        ob.data.vertices.foreach_set("co", np.ascontiguousarray(frame, dtype=np.float32).ravel())
        ob.data.update()


def _materials(mesh: bpy.types.Mesh, asset: dict, triangles: int) -> None:
    """The file's glTF materials as Principled BSDF materials (base colour and its texture,
    metallic, roughness), each triangle on its own."""
    doc = asset.get("materials") or {}
    images = asset.get("images") or []
    loaded = {}
    for k, m in enumerate(doc.get("materials", [])):
        mat = bpy.data.materials.new(m.get("name") or f"material {k}")
        mat.use_nodes = True
        bsdf = mat.node_tree.nodes.get("Principled BSDF")
        pbr = m.get("pbrMetallicRoughness", {})
        if bsdf is not None:
            bsdf.inputs["Base Color"].default_value = pbr.get("baseColorFactor", [1, 1, 1, 1])
            bsdf.inputs["Metallic"].default_value = pbr.get("metallicFactor", 1.0)
            bsdf.inputs["Roughness"].default_value = pbr.get("roughnessFactor", 1.0)
            texture = pbr.get("baseColorTexture")
            if texture is not None:
                source = doc.get("textures", [])[texture["index"]].get("source")
                image = _image(images, source, loaded)
                if image is not None:
                    node = mat.node_tree.nodes.new("ShaderNodeTexImage")
                    node.image = image
                    mat.node_tree.links.new(node.outputs["Color"], bsdf.inputs["Base Color"])
        mesh.materials.append(mat)
    faces = asset.get("face_material")
    if faces is not None and len(mesh.materials):
        index = np.where(faces == 65535, 0, faces).astype(np.int32)
        mesh.polygons.foreach_set("material_index", index[:triangles])


def _image(images: list, k, loaded: dict):
    """Image `k` of the file as a packed Blender image (None when external or absent)."""
    if k is None or k >= len(images) or "data" not in images[k]:
        return None
    if k not in loaded:
        img = images[k]
        image = bpy.data.images.new(img["name"] or f"image {k}", 1, 1)
        image.pack(data=img["data"], data_len=len(img["data"]))
        image.source = "FILE"
        loaded[k] = image
    return loaded[k]


def _make_mesh(name: str, d: flatskin.Decoder) -> bpy.types.Mesh:
    """A mesh of the file's rest pose and faces, with its UV layers and materials."""
    mesh = bpy.data.meshes.new(name)
    triangles = d.triangles if d.triangles is not None else np.zeros((0, 3), np.uint32)
    mesh.vertices.add(d.vertices)
    mesh.vertices.foreach_set("co", np.ascontiguousarray(d.rest, dtype=np.float32).ravel())
    t = len(triangles)
    mesh.loops.add(3 * t)
    mesh.loops.foreach_set("vertex_index", triangles.astype(np.int32).ravel())
    mesh.polygons.add(t)
    mesh.polygons.foreach_set("loop_start", np.arange(0, 3 * t, 3, dtype=np.int32))
    mesh.polygons.foreach_set("loop_total", np.full(t, 3, dtype=np.int32))
    asset = d.asset
    for a in asset["attributes"]:
        if a["kind"] in ("uv", "uv_up") and t:
            layer = mesh.uv_layers.new(name=a["name"] or "UVMap")
            uv = np.array(a["values"][a["corners"].ravel()][:, :2], dtype=np.float32)
            if a["kind"] == "uv":
                # glTF's texture coordinates (origin at the image's top-left corner); Blender's
                # origin is its bottom-left, where "uv_up" (from USD or Alembic) already is.
                uv[:, 1] = 1.0 - uv[:, 1]
            layer.data.foreach_set("uv", uv.ravel())
    mesh.update(calc_edges=True)
    mesh.validate()
    _materials(mesh, asset, t)
    return mesh


def _is_similarity(m: np.ndarray) -> bool:
    """True when every matrix of `m` (... x 3 x 4) is a rotation with a uniform scale."""
    a = m[..., :3, :3].astype(np.float64)
    gram = np.einsum("...ji,...jk->...ik", a, a)
    s2 = np.trace(gram, axis1=-2, axis2=-1) / 3.0
    off = gram - s2[..., None, None] * np.eye(3)
    det = np.linalg.det(a)
    return bool(np.all(np.abs(off) <= SIMILARITY_TOLERANCE * s2[..., None, None]) and np.all(det > 0))


def _armature(context, name: str, ob: bpy.types.Object, d: flatskin.Decoder, matrices: np.ndarray) -> bpy.types.Object:
    """An armature with one bone per handle (at rest: the identity), keyed at every frame with
    the handles' matrices, deforming `ob` through vertex groups of the weights."""
    arm = bpy.data.armatures.new(name)
    arm_ob = bpy.data.objects.new(name, arm)
    context.collection.objects.link(arm_ob)
    context.view_layer.objects.active = arm_ob
    bpy.ops.object.mode_set(mode="EDIT")
    diagonal = float(np.linalg.norm(d.rest.max(0) - d.rest.min(0))) or 1.0
    for j in range(d.handles):
        b = arm.edit_bones.new(f"handle {j}")
        b.head = (0.0, 0.0, 0.0)
        b.tail = (0.0, 0.05 * diagonal, 0.0)  # along +Y, roll 0: the bone's rest is the identity
        b.roll = 0.0
    bpy.ops.object.mode_set(mode="OBJECT")
    weights = d.weights
    if isinstance(weights, tuple):
        handles, values = weights
    else:
        handles = np.tile(np.arange(d.handles, dtype=np.uint32), (d.vertices, 1))
        values = weights
    groups = [ob.vertex_groups.new(name=f"handle {j}") for j in range(d.handles)]
    for i in range(d.vertices):
        for j, w in zip(handles[i], values[i]):
            if w > 0:
                groups[int(j)].add([i], float(w), "REPLACE")
    mod = ob.modifiers.new("flatskin rig", "ARMATURE")
    mod.object = arm_ob
    arm_ob.animation_data_create()
    action = bpy.data.actions.new(f"{name} action")
    arm_ob.animation_data.action = action
    start = int(round(d.start_frame))
    for p in range(d.frames):
        for j, pb in enumerate(arm_ob.pose.bones):
            m = np.eye(4)
            m[:3, :] = matrices[p, j]
            pb.rotation_mode = "QUATERNION"
            pb.matrix_basis = _matrix(m)
            for path in ("location", "rotation_quaternion", "scale"):
                pb.keyframe_insert(path, frame=start + p)
    return arm_ob


def _matrix(m: np.ndarray):
    from mathutils import Matrix

    return Matrix(m.tolist())


class ImportFlatskin(bpy.types.Operator, ImportHelper):
    """Import a .fsk mesh animation"""

    bl_idname = "import_scene.flatskin"
    bl_label = "Import flatskin"
    bl_options = {"REGISTER", "UNDO"}
    filename_ext = ".fsk"
    filter_glob: StringProperty(default="*.fsk", options={"HIDDEN"})
    up_axis: EnumProperty(
        name="Up axis",
        items=[
            ("FILE", "As the file says", "The file's up axis: Z when it says so (from a Z-up source such as Blender's USD), else Y"),
            ("Y", "Y up", "The file is Y up (glTF, Alembic, most caches): the objects turn to Blender's Z up"),
            ("Z", "Z up", "The file is Z up: the objects keep its coordinates"),
        ],
        default="FILE",
    )
    rig: EnumProperty(
        name="Rig",
        items=[
            ("AUTO", "Automatic", "An armature when every handle is rigid or a similarity, else played"),
            ("PLAYED", "Played", "Decode each frame as the scene asks (no armature)"),
        ],
        default="AUTO",
    )

    def execute(self, context):
        try:
            d = flatskin.Decoder(self.filepath)
        except flatskin.Error as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        name = bpy.path.display_name_from_filepath(self.filepath)
        ob = bpy.data.objects.new(name, _make_mesh(name, d))
        context.collection.objects.link(ob)
        scene = context.scene
        start = int(round(d.start_frame))
        scene.frame_start, scene.frame_end = start, start + d.frames - 1
        if d.fps > 0:
            scene.render.fps, scene.render.fps_base = max(1, round(d.fps)), max(1, round(d.fps)) / d.fps
        matrices = None
        if self.rig == "AUTO" and not d.has_position_layer:
            matrices = np.stack([d.transforms(p) for p in range(d.frames)])
            if not _is_similarity(matrices):
                matrices = None
        # The vertices keep the file's coordinates; the object turns Y up into Z up.
        up = d.up if self.up_axis == "FILE" else self.up_axis
        turn = (math.pi / 2, 0.0, 0.0) if up == "Y" else (0.0, 0.0, 0.0)
        ob.rotation_euler = turn
        if matrices is not None:
            arm_ob = _armature(context, f"{name} rig", ob, d, matrices)
            arm_ob.rotation_euler = turn
            self.report({"INFO"}, f"{name}: {d.handles} bones, {d.frames} frames")
        else:
            ob[PATH_PROPERTY] = bpy.path.abspath(self.filepath)
            _decoders.pop(ob[PATH_PROPERTY], None)
            _play(scene)
            self.report({"INFO"}, f"{name}: {d.frames} frames, played from the file")
        context.view_layer.objects.active = ob
        ob.select_set(True)
        return {"FINISHED"}


def evaluated_frames(context, ob: bpy.types.Object, y_up: bool = False):
    """The object's evaluated vertex positions in world space over the scene's frame range
    (P x N x 3), its triangles and UV layers (see `_corner_uvs`), as Blender draws them (modifiers, armatures and the
    object's transform applied); turned from Blender's Z up to Y up (`(x, y, z) -> (x, z,
    -y)`) when `y_up`."""
    scene = context.scene
    frames, triangles, uvs = [], None, {}
    for f in range(scene.frame_start, scene.frame_end + 1):
        scene.frame_set(f)
        evaluated = ob.evaluated_get(context.evaluated_depsgraph_get())
        mesh = evaluated.to_mesh()
        co = np.empty(3 * len(mesh.vertices), dtype=np.float32)
        mesh.vertices.foreach_get("co", co)
        if triangles is None:
            mesh.calc_loop_triangles()
            triangles = np.empty(3 * len(mesh.loop_triangles), dtype=np.int32)
            mesh.loop_triangles.foreach_get("vertices", triangles)
            uvs = _corner_uvs(mesh)
        elif len(co) != frames[0].size:
            evaluated.to_mesh_clear()
            raise flatskin.Error(f"{ob.name}: the vertex count changes at frame {f}")
        world = np.array(evaluated.matrix_world, dtype=np.float64)
        evaluated.to_mesh_clear()
        co = co.reshape(-1, 3).astype(np.float64) @ world[:3, :3].T + world[:3, 3]
        if y_up:
            co = np.stack([co[:, 0], co[:, 2], -co[:, 1]], axis=1)
        frames.append(co.astype(np.float32))
    return np.stack(frames), triangles.reshape(-1, 3).astype(np.uint32), uvs


def _corner_uvs(mesh: bpy.types.Mesh) -> dict:
    """Every UV layer's UV at each corner of the loop triangles (T x 3 x 2), in glTF's
    convention (origin top-left: V flipped from Blender's)."""
    loops = np.empty(3 * len(mesh.loop_triangles), dtype=np.int32)
    mesh.loop_triangles.foreach_get("loops", loops)
    out = {}
    for layer in mesh.uv_layers:
        uv = np.empty(2 * len(layer.data), dtype=np.float32)
        layer.data.foreach_get("uv", uv)
        corner = uv.reshape(-1, 2)[loops]
        corner[:, 1] = 1.0 - corner[:, 1]
        out[layer.name] = corner.reshape(-1, 3, 2)
    return out


class ExportFlatskin(bpy.types.Operator, ExportHelper):
    """Export the active object's animation over the scene's frame range as .fsk"""

    bl_idname = "export_scene.flatskin"
    bl_label = "Export flatskin"
    filename_ext = ".fsk"
    filter_glob: StringProperty(default="*.fsk", options={"HIDDEN"})
    strategy: EnumProperty(
        name="Spend bits",
        items=[
            ("AUTOMATIC", "Automatic", "A fitted rig at the automatic precision"),
            ("TARGET_ERMS", "Target error", "The smallest file within an E_RMS"),
            ("TARGET_BPFV", "Target rate", "The lowest error within bits per vertex per frame"),
            ("LOSSLESS", "Lossless rig", "A fitted rig in float32"),
        ],
        default="AUTOMATIC",
    )
    target_erms: FloatProperty(name="E_RMS", default=0.05, min=1e-6)
    target_bpfv: FloatProperty(name="bpfv", default=4.0, min=0.1)
    handles: IntProperty(name="Handles", default=0, min=0, description="0: the default (16)")
    up_axis: EnumProperty(
        name="Up axis",
        items=[
            ("Y", "Y up", "Write Y up (as glTF and Alembic are, and as the importer reads by default)"),
            ("Z", "Z up", "Write Blender's coordinates as they are"),
        ],
        default="Y",
    )

    def execute(self, context):
        ob = context.active_object
        if ob is None or ob.type != "MESH":
            self.report({"ERROR"}, "select a mesh object to export")
            return {"CANCELLED"}
        current = context.scene.frame_current
        try:
            positions, triangles, uvs = evaluated_frames(context, ob, y_up=self.up_axis == "Y")
            scene = context.scene
            options = {"handles": self.handles or None}
            if self.strategy == "TARGET_ERMS":
                options = {"target_erms": self.target_erms}
            elif self.strategy == "TARGET_BPFV":
                options = {"target_bpfv": self.target_bpfv}
            elif self.strategy == "LOSSLESS":
                options["lossless"] = True
            fps = scene.render.fps / scene.render.fps_base
            clip = flatskin.Clip(positions, triangles, fps=fps, start_frame=float(scene.frame_start), uvs=uvs)
            data, report = flatskin.encode(clip, **options)
        except flatskin.Error as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        finally:
            context.scene.frame_set(current)
        with open(self.filepath, "wb") as f:
            f.write(data)
        self.report({"INFO"}, f"{self.filepath}: {report['bytes']} bytes, {report['bpfv']:.2f} bpfv, E_RMS {report['erms']:.4f}")
        return {"FINISHED"}


def _menu_import(self, context):
    self.layout.operator(ImportFlatskin.bl_idname, text="flatskin (.fsk)")


def _menu_export(self, context):
    self.layout.operator(ExportFlatskin.bl_idname, text="flatskin (.fsk)")


def register():
    bpy.utils.register_class(ImportFlatskin)
    bpy.utils.register_class(ExportFlatskin)
    bpy.types.TOPBAR_MT_file_import.append(_menu_import)
    bpy.types.TOPBAR_MT_file_export.append(_menu_export)
    if _play not in bpy.app.handlers.frame_change_post:
        bpy.app.handlers.frame_change_post.append(_play)


def unregister():
    if _play in bpy.app.handlers.frame_change_post:
        bpy.app.handlers.frame_change_post.remove(_play)
    bpy.types.TOPBAR_MT_file_export.remove(_menu_export)
    bpy.types.TOPBAR_MT_file_import.remove(_menu_import)
    bpy.utils.unregister_class(ExportFlatskin)
    bpy.utils.unregister_class(ImportFlatskin)
    _decoders.clear()
