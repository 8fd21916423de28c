"""Alembic and USD out read by Blender 4.5's own importers (PyPI bpy, headless): positions
as Blender evaluates them at every frame against `flatskin decode`'s, the UV layer against
the file's, and round trips of files Blender itself wrote (.abc and .usdc) through a
lossless .fsk, back to .abc, .usda and .usdc."""

from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import flatskin  # noqa: E402
from helpers import cli, fox_walk, read_pc2  # noqa: E402


def blender_import(path: Path):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    if path.suffix == ".abc":
        assert bpy.ops.wm.alembic_import(filepath=str(path), as_background_job=False) == {"FINISHED"}
    else:
        assert bpy.ops.wm.usd_import(filepath=str(path)) == {"FINISHED"}
    meshes = [o for o in bpy.context.scene.objects if o.type == "MESH"]
    assert len(meshes) == 1, [o.name for o in meshes]
    return meshes[0]


def evaluated(ob, frame: int):
    """Blender's evaluated vertex positions, and each loop's vertex and first-UV value."""
    bpy.context.scene.frame_set(frame)
    e = ob.evaluated_get(bpy.context.evaluated_depsgraph_get())
    mesh = e.to_mesh()
    co = np.empty(3 * len(mesh.vertices), dtype=np.float32)
    mesh.vertices.foreach_get("co", co)
    loops = np.empty(len(mesh.loops), dtype=np.int32)
    mesh.loops.foreach_get("vertex_index", loops)
    uv = None
    if mesh.uv_layers:
        uv = np.empty(2 * len(mesh.loops), dtype=np.float32)
        mesh.uv_layers[0].data.foreach_get("uv", uv)
        uv = uv.reshape(-1, 2)
    e.to_mesh_clear()
    return co.reshape(-1, 3), loops, uv


def uv_by_corner(loops: np.ndarray, uv: np.ndarray, faces: int) -> dict:
    """{(face's sorted vertices, vertex): uv} for a triangle mesh's loops."""
    out = {}
    tri = loops.reshape(faces, 3)
    for f in range(faces):
        key = tuple(sorted(tri[f]))
        for c in range(3):
            out[(key, tri[f][c])] = tuple(uv[3 * f + c])
    return out


def z_up(frames: np.ndarray) -> np.ndarray:
    """Blender's Alembic importer turns Y up into Z up in the vertices: (x, y, z) -> (x, -z, y)."""
    return np.stack([frames[..., 0], -frames[..., 2], frames[..., 1]], -1)


@pytest.fixture(scope="module")
def fox(tmp_path_factory):
    return fox_walk(tmp_path_factory.mktemp("fox"), ["walk.abc", "walk.usda", "walk.usdc", "walk.pc2"])


@pytest.mark.parametrize("name", ["walk.abc", "walk.usda", "walk.usdc"])
def test_blender_plays_the_decoded_frames_with_the_files_uvs(fox, name):
    ob = blender_import(fox / name)
    expected, _, _ = read_pc2(fox / "walk.pc2")
    if name.endswith(".abc"):
        expected = z_up(expected)
    scene = bpy.context.scene
    assert scene.frame_end - scene.frame_start + 1 == len(expected)
    for k in range(len(expected)):
        co, loops, uv = evaluated(ob, scene.frame_start + k)
        assert np.array_equal(co, expected[k]), f"frame {k}"
    decoder = flatskin.Decoder(fox / "fox.fsk")
    triangles = decoder.triangles
    a = next(a for a in decoder.asset["attributes"] if a["kind"] == "uv")
    got = uv_by_corner(loops, uv, len(triangles))
    for t, tri in enumerate(triangles):
        key = tuple(sorted(tri))
        for c in range(3):
            u, v = a["values"][a["corners"][t][c]]
            assert got[(key, tri[c])] == (u, np.float32(1) - v), f"triangle {t} corner {c}"
    assert [s.name for s in ob.material_slots] == ["fox_material"]


def blender_clip(folder: Path) -> None:
    """A UV'd grid rippled by a Wave modifier over 12 frames, written by Blender's own
    Alembic and USD (.usdc) exporters."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=9, y_subdivisions=7, size=2.0)
    ob = bpy.context.active_object
    bpy.ops.object.modifier_add(type="TRIANGULATE")
    wave = ob.modifiers.new("wave", "WAVE")
    wave.height, wave.width, wave.speed = 0.3, 0.7, 0.15
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 12
    bpy.ops.wm.alembic_export(filepath=str(folder / "grid.abc"), start=1, end=12, uvs=True,
                              normals=False, face_sets=False, flatten=True)
    bpy.ops.wm.usd_export(filepath=str(folder / "grid.usdc"), export_animation=True,
                          export_normals=False, export_materials=False)


@pytest.mark.parametrize("source", ["grid.abc", "grid.usdc"])
@pytest.mark.parametrize("target", [".abc", ".usda", ".usdc"])
def test_blenders_files_round_trip_through_a_lossless_fsk(tmp_path, source, target):
    blender_clip(tmp_path)
    fsk = tmp_path / "grid.fsk"
    cli("encode", str(tmp_path / source), "-o", str(fsk), "--target-erms", "0", "-q")
    out = tmp_path / ("back" + target)
    cli("decode", str(fsk), "-o", str(out), "-q")
    # Positions bit for bit, as flatskin reads both files.
    cli("convert", str(tmp_path / source), "-o", str(tmp_path / "a.pc2"), "-q")
    cli("convert", str(out), "-o", str(tmp_path / "b.pc2"), "-q")
    a, b = read_pc2(tmp_path / "a.pc2")[0], read_pc2(tmp_path / "b.pc2")[0]
    if source.endswith(".usdc") and target == ".abc":
        # Blender's Z-up USD to Alembic's Y up: (x, y, z) -> (x, z, -y), exactly.
        a = np.stack([a[..., 0], a[..., 2], -a[..., 1]], -1)
    assert np.array_equal(a, b)
    # And as Blender evaluates both, with the UVs.
    first = blender_import(tmp_path / source)
    start = bpy.context.scene.frame_start
    was = [evaluated(first, start + k) for k in (0, 5, 11)]
    second = blender_import(out)
    now = [evaluated(second, bpy.context.scene.frame_start + k) for k in (0, 5, 11)]
    if target == ".usda":
        # Blender's USD is Z up; its Alembic Y up. The stage says the source's axis.
        up = "Z" if source.endswith(".usdc") else "Y"
        assert f'upAxis = "{up}"' in out.read_text()
    for (co0, loops0, uv0), (co1, loops1, uv1) in zip(was, now):
        # Blender's Alembic importer turns Y up into Z up in the vertices, its USD importer
        # in the object. A Z-up .fsk goes to Alembic turned to Y up, so Blender's vertices
        # come back where they were; a Y-up one to USD keeps its vertices, Y up.
        if source.endswith(".abc") and target != ".abc":
            co0 = np.stack([co0[:, 0], co0[:, 2], -co0[:, 1]], 1)
        assert np.array_equal(co0, co1)
        faces = len(loops0) // 3
        a, b = uv_by_corner(loops0, uv0, faces), uv_by_corner(loops1, uv1, faces)
        assert a.keys() == b.keys()
        # Bit for bit: a .fsk keeps Alembic's and USD's V-up UVs as they are (format 1.5).
        assert a == b
