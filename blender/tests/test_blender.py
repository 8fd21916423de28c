"""The add-on in headless Blender 4.5 (PyPI bpy): imports checked against flatskin decode's
frames as Blender evaluates them, an armature's own deformation against the file, and an
export of an object animated here against Blender's evaluated frames."""

import os
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "blender"))
import flatskin  # noqa: E402
import flatskin_blender  # noqa: E402


def flatskin_binary() -> str:
    return os.environ.get("FLATSKIN_BIN") or str(REPO / "target" / "release" / "flatskin")


def cli(*args: str) -> None:
    done = subprocess.run([flatskin_binary(), *args], cwd=REPO, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


def read_pc2(path: Path) -> np.ndarray:
    data = path.read_bytes()
    _, n, _, _, p = struct.unpack_from("<iiffi", data, 12)
    return np.frombuffer(data, dtype="<f4", offset=32, count=p * n * 3).reshape(p, n, 3)


@pytest.fixture(autouse=True)
def empty_scene():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    flatskin_blender.register()
    yield
    flatskin_blender.unregister()


def evaluated(ob) -> np.ndarray:
    """The object's vertex positions as Blender evaluates them at the current frame."""
    e = ob.evaluated_get(bpy.context.evaluated_depsgraph_get())
    mesh = e.to_mesh()
    co = np.empty(3 * len(mesh.vertices), dtype=np.float32)
    mesh.vertices.foreach_get("co", co)
    e.to_mesh_clear()
    return co.reshape(-1, 3)


def imported(path: Path):
    assert bpy.ops.import_scene.flatskin(filepath=str(path)) == {"FINISHED"}
    meshes = [o for o in bpy.context.scene.objects if o.type == "MESH"]
    assert len(meshes) == 1
    return meshes[0]


def frames_agree(ob, expected: np.ndarray, start: int) -> float:
    """The largest distance, over a few frames, between Blender's and the file's positions,
    as a share of the diagonal."""
    diagonal = np.linalg.norm(expected[0].max(0) - expected[0].min(0))
    worst = 0.0
    for p in sorted({0, 1, len(expected) // 2, len(expected) - 1}):
        bpy.context.scene.frame_set(start + p)
        worst = max(worst, float(np.abs(evaluated(ob) - expected[p]).max()) / diagonal)
    return worst


def test_an_affine_rig_plays_the_files_frames(tmp_path):
    fsk = tmp_path / "cloth.fsk"
    cli("encode", "corpus/cloth-drape", "-o", str(fsk), "-q")
    cli("decode", str(fsk), "-o", str(tmp_path / "cloth.pc2"), "-q")
    ob = imported(fsk)
    assert not [o for o in bpy.context.scene.objects if o.type == "ARMATURE"]
    start = bpy.context.scene.frame_start
    assert bpy.context.scene.frame_end - start + 1 == 41
    assert frames_agree(ob, read_pc2(tmp_path / "cloth.pc2"), start) <= 1e-5


@pytest.mark.parametrize("transform", ["rigid", "similarity"])
def test_a_rigid_rig_is_an_armature_that_deforms_as_the_file(tmp_path, transform):
    fsk = tmp_path / "fox.fsk"
    cli("encode", "corpus/fox-skinned", "-H", "24", "--influences", "4", "--transform", transform, "--lossless", "-o", str(fsk), "-q")
    cli("decode", str(fsk), "-o", str(tmp_path / "fox.pc2"), "-q")
    ob = imported(fsk)
    arms = [o for o in bpy.context.scene.objects if o.type == "ARMATURE"]
    assert len(arms) == 1 and len(arms[0].data.bones) == 24
    assert ob.modifiers[0].type == "ARMATURE" and len(ob.vertex_groups) == 24
    assert flatskin_blender.PATH_PROPERTY not in ob
    start = bpy.context.scene.frame_start
    assert frames_agree(ob, read_pc2(tmp_path / "fox.pc2"), start) <= 1e-5


def test_an_asset_imports_with_its_uvs_and_materials(tmp_path):
    fsk = tmp_path / "fox.fsk"
    cli("encode", "corpus/fox-skinned/Fox.glb", "-o", str(fsk), "-q")
    ob = imported(fsk)
    d = flatskin.Decoder(fsk)
    uv = [a for a in d.asset["attributes"] if a["kind"] == "uv"][0]
    layer = ob.data.uv_layers[0]
    got = np.empty(2 * len(layer.data), dtype=np.float32)
    layer.data.foreach_get("uv", got)
    # glTF's texture coordinates (origin top-left) in Blender's (origin bottom-left).
    want = uv["values"][uv["corners"].ravel()][:, :2] * [1, -1] + [0, 1]
    assert np.array_equal(got.reshape(-1, 2), want.astype(np.float32))
    # Y up turned to Blender's Z up by the object, the vertices as the file has them.
    assert tuple(ob.rotation_euler) == pytest.approx((np.pi / 2, 0, 0))
    assert len(ob.data.materials) == len(d.asset["materials"]["materials"])
    nodes = ob.data.materials[0].node_tree.nodes
    assert any(n.type == "TEX_IMAGE" and n.image is not None for n in nodes)


def test_uvs_from_blenders_usd_import_as_blender_wrote_them(tmp_path):
    """A UV'd grid written by Blender's own USD exporter, encoded, and imported with the
    add-on: its UV layer has the grid's UVs bit for bit (the .fsk keeps USD's V-up UVs as they
    are, `uv_up`, and the add-on takes them as they are: Blender's V runs up too)."""
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=9, y_subdivisions=7, size=2.0)
    grid = bpy.context.active_object
    bpy.ops.object.modifier_add(type="TRIANGULATE")
    bpy.ops.object.modifier_add(type="WAVE")
    wrote = {tuple(np.float32(x) for x in d.uv) for d in grid.data.uv_layers[0].data}
    # The test can fail: some V here would not survive 1 - (1 - v) in float32.
    one = np.float32(1)
    assert any(one - (one - v) != v for _, v in wrote)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 6
    usd = tmp_path / "grid.usdc"
    bpy.ops.wm.usd_export(filepath=str(usd), export_animation=True, export_normals=False,
                          export_materials=False)
    fsk = tmp_path / "grid.fsk"
    cli("encode", str(usd), "-o", str(fsk), "--target-erms", "0", "-q")
    (uv,) = [a for a in flatskin.Decoder(fsk).asset["attributes"] if a["kind"].startswith("uv")]
    assert uv["kind"] == "uv_up"
    for o in list(bpy.data.objects):
        bpy.data.objects.remove(o)
    ob = imported(fsk)
    got = {tuple(np.float32(x) for x in d.uv) for d in ob.data.uv_layers[0].data}
    assert got == wrote
    # Blender's USD is Z up, and the file says so (format 1.5): the object is not turned.
    assert flatskin.Decoder(fsk).up == "Z"
    assert tuple(ob.rotation_euler) == (0.0, 0.0, 0.0)


def test_an_object_animated_here_exports_as_blender_evaluates_it(tmp_path):
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=24, y_subdivisions=24, size=2.0)
    ob = bpy.context.active_object
    wave = ob.modifiers.new("wave", "WAVE")
    wave.height, wave.width, wave.speed = 0.3, 0.8, 0.1
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 30
    expected = []
    for f in range(1, 31):
        scene.frame_set(f)
        expected.append(evaluated(ob))
    # Written Y up: Blender's (x, y, z) is the file's (x, z, -y).
    expected = np.stack(expected)[:, :, [0, 2, 1]] * [1, 1, -1]
    expected = expected.astype(np.float32)
    out = tmp_path / "wave.fsk"
    assert bpy.ops.export_scene.flatskin(filepath=str(out), strategy="LOSSLESS", handles=12) == {"FINISHED"}
    d = flatskin.Decoder(out)
    assert (d.frames, d.vertices) == expected.shape[:2]
    decoded = np.stack([f for _, f in d])
    # The file holds a fitted rig: its error against Blender's frames is the fit's, which the
    # report measured against the frames it was given; measured here against Blender's own.
    diagonal = np.linalg.norm(expected[0].max(0) - expected[0].min(0))
    # E_RMS = 1000 |A - A'|_F / (sqrt(3 N P) d / 2), d the rest pose's diagonal (ALGORITHM.md).
    erms = 1000 * np.linalg.norm(decoded - expected) / (np.sqrt(expected.size) * diagonal / 2)
    # The same frames with the grid's UVs, encoded here: the same error.
    mesh = ob.evaluated_get(bpy.context.evaluated_depsgraph_get()).to_mesh()
    mesh.calc_loop_triangles()
    loops = np.array([list(t.loops) for t in mesh.loop_triangles])
    uv = np.array([tuple(l.uv) for l in mesh.uv_layers.active.data], dtype=np.float32)[loops]
    uv[..., 1] = 1 - uv[..., 1]  # glTF's origin is the image's top-left corner
    clip = flatskin.Clip(expected, d.triangles, fps=24.0, uvs={mesh.uv_layers.active.name: uv})
    data, report = flatskin.encode(clip, handles=12, lossless=True)
    assert abs(erms - report["erms"]) <= 1e-3 * max(report["erms"], 1e-6)
    assert np.array_equal(d.triangles, flatskin.Decoder(data).triangles)
    # The exported file's UVs are the grid's, corner by corner.
    (got,) = [a for a in d.asset["attributes"] if a["kind"] == "uv"]
    assert np.array_equal(got["values"][got["corners"]], uv)


INSTALL = """
import sys, bpy
r = bpy.ops.extensions.package_install_files(filepath=sys.argv[-2], repo="user_default", enable_on_install=True)
assert r == {"FINISHED"}, r
assert bpy.ops.import_scene.flatskin(filepath=sys.argv[-1]) == {"FINISHED"}
print("imported", [o.name for o in bpy.context.scene.objects if o.type == "MESH"])
"""


def test_the_extension_zip_installs_in_blender_and_imports(tmp_path):
    built = subprocess.run([sys.executable, str(REPO / "blender" / "build.py")], capture_output=True, text=True)
    assert built.returncode == 0, built.stderr
    zip_path = built.stdout.split(":")[0]
    fsk = tmp_path / "cloth.fsk"
    cli("encode", "corpus/cloth-drape", "-o", str(fsk), "-q")
    script = tmp_path / "install.py"
    script.write_text(INSTALL)
    # A home of its own: the user's Blender preferences and extensions stay untouched.
    env = {**os.environ, "HOME": str(tmp_path / "home")}
    done = subprocess.run([sys.executable, str(script), zip_path, str(fsk)], capture_output=True, text=True, env=env)
    assert done.returncode == 0 and "'cloth']" in done.stdout, done.stdout + done.stderr
    assert (tmp_path / "home" / ".config" / "blender").is_dir()
