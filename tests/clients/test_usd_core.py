"""USD out read by Pixar's own library (usd-core from PyPI): `flatskin decode X.fsk -o X.usda`
(text) and `-o X.usdc` (the binary crate form) against the frames, faces and UVs flatskin
decodes from the same file, the stage's metadata, and USD's validators (what `usdchecker`
runs); crate files written by USD itself and by flatskin round-trip through a lossless .fsk."""

from pathlib import Path

import numpy as np
import pytest

Usd = pytest.importorskip("pxr.Usd")
from pxr import Sdf, UsdGeom, UsdShade, UsdValidation, Vt  # noqa: E402

import flatskin  # noqa: E402
from helpers import REPO, cli, fox_walk, read_pc2  # noqa: E402


def validation_errors(path: Path) -> list:
    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    stage = Usd.Stage.Open(str(path))
    return [e.GetErrorAsString() for e in UsdValidation.ValidationContext(validators).Validate(stage)]


FORMS = ["usda", "usdc"]


@pytest.fixture(scope="module")
def fox(tmp_path_factory):
    return fox_walk(tmp_path_factory.mktemp("fox"), [f"walk.{form}" for form in [*FORMS, "pc2"]])


@pytest.mark.parametrize("form", FORMS)
def test_every_time_code_holds_the_decoded_frame(fox, form):
    stage = Usd.Stage.Open(str(fox / f"walk.{form}"))
    expected, start, rate = read_pc2(fox / "walk.pc2")
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/root/fox"))
    times = mesh.GetPointsAttr().GetTimeSamples()
    assert len(times) == len(expected)
    assert times == [start + k * rate for k in range(len(expected))]
    for k, t in enumerate(times):
        points = np.array(mesh.GetPointsAttr().Get(t), dtype=np.float32)
        assert np.array_equal(points, expected[k]), f"time code {t}"
        lo, hi = np.array(mesh.GetExtentAttr().Get(t), dtype=np.float32)
        assert np.array_equal(lo, expected[k].min(0)) and np.array_equal(hi, expected[k].max(0))


@pytest.mark.parametrize("form", FORMS)
def test_faces_and_uvs_are_the_files(fox, form):
    stage = Usd.Stage.Open(str(fox / f"walk.{form}"))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/root/fox"))
    decoder = flatskin.Decoder(fox / "fox.fsk")
    triangles = decoder.triangles
    assert list(mesh.GetFaceVertexCountsAttr().Get()) == [3] * len(triangles)
    assert np.array_equal(np.array(mesh.GetFaceVertexIndicesAttr().Get()), triangles.reshape(-1))
    assert mesh.GetOrientationAttr().Get() == UsdGeom.Tokens.rightHanded
    uv = next(a for a in decoder.asset["attributes"] if a["kind"] == "uv")
    st = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("st")
    assert st.GetInterpolation() == UsdGeom.Tokens.faceVarying
    corners = np.array(st.ComputeFlattened(), dtype=np.float32)
    values = uv["values"][uv["corners"].reshape(-1)]
    # glTF's V runs down from the image's top, USD's up.
    expected = np.stack([values[:, 0], np.float32(1) - values[:, 1]], 1)
    assert np.array_equal(corners, expected)


@pytest.mark.parametrize("form", FORMS)
def test_the_material_and_its_texture(fox, form):
    stage = Usd.Stage.Open(str(fox / f"walk.{form}"))
    mesh = stage.GetPrimAtPath("/root/fox")
    subsets = UsdGeom.Subset.GetAllGeomSubsets(UsdGeom.Imageable(mesh))
    assert [s.GetPrim().GetName() for s in subsets] == ["fox_material"]
    assert len(subsets[0].GetIndicesAttr().Get()) == len(flatskin.Decoder(fox / "fox.fsk").triangles)
    material, _ = UsdShade.MaterialBindingAPI(subsets[0].GetPrim()).ComputeBoundMaterial()
    shader = material.ComputeSurfaceSource()[0]
    assert shader.GetIdAttr().Get() == "UsdPreviewSurface"
    source = shader.GetInput("diffuseColor").GetConnectedSources()[0][0].source
    texture = UsdShade.Shader(source.GetPrim())
    file = texture.GetInput("file").Get()
    image = Path(file.resolvedPath)
    assert image.is_file() and image.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert image.read_bytes() == flatskin.Decoder(fox / "fox.fsk").asset["images"][0]["data"]


@pytest.mark.parametrize("form", FORMS)
def test_the_stage_metadata_is_as_written(fox, form):
    stage = Usd.Stage.Open(str(fox / f"walk.{form}"))
    # The layer is in the form its extension names: text or crate.
    assert stage.GetRootLayer().GetFileFormat().formatId == form
    _, start, rate = read_pc2(fox / "walk.pc2")
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetTimeCodesPerSecond() == 24.0
    assert stage.GetStartTimeCode() == start
    assert stage.GetEndTimeCode() == start + 17 * rate
    assert stage.GetDefaultPrim().GetPath() == Sdf.Path("/root")


@pytest.mark.parametrize("form", FORMS)
def test_usds_validators_pass(fox, form):
    assert validation_errors(fox / f"walk.{form}") == []


@pytest.mark.parametrize("form", FORMS)
def test_a_cloth_cache_round_trips_through_usd_bit_for_bit(tmp_path, form):
    """corpus/cloth-drape (OBJ + PC2) to .usda / .usdc through a lossless .fsk, and back."""
    cli("encode", "corpus/cloth-drape", "-o", str(tmp_path / "c.fsk"), "--target-erms", "0", "-q")
    cli("decode", str(tmp_path / "c.fsk"), "-o", str(tmp_path / f"c.{form}"), "-q")
    cli("convert", str(tmp_path / f"c.{form}"), "-o", str(tmp_path / "back.pc2"), "-q")
    original, _, _ = read_pc2(REPO / "corpus" / "cloth-drape" / "frames.pc2")
    back, _, _ = read_pc2(tmp_path / "back.pc2")
    assert np.array_equal(original, back)
    stage = Usd.Stage.Open(str(tmp_path / f"c.{form}"))
    points = UsdGeom.Mesh(stage.GetPrimAtPath("/root/mesh")).GetPointsAttr()
    for k, t in enumerate(points.GetTimeSamples()):
        assert np.array_equal(np.array(points.Get(t), dtype=np.float32), original[k])
    assert validation_errors(tmp_path / f"c.{form}") == []


def test_a_crate_file_usd_wrote_round_trips_through_a_lossless_fsk(fox, tmp_path):
    """USD's own crate writer (the fox's text layer exported by Sdf as .usdc) -> a
    `--target-erms 0` .fsk -> .usdc: the points at every time code, the faces and the UVs bit
    for bit (the .fsk keeps USD's V-up UVs as they are, format 1.5)."""
    source = tmp_path / "usd_wrote.usdc"
    stage = Usd.Stage.Open(str(fox / "walk.usda"))
    # UVs with all 24 bits of their float32s, not only those glTF's flip makes.
    st = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/root/fox")).GetPrimvar("st")
    count = len(st.Get())
    uv = (np.random.default_rng(7).random((count, 2)) ** 2).astype(np.float32)
    st.Set(Vt.Vec2fArray.FromNumpy(uv))
    assert stage.GetRootLayer().Export(str(source))
    cli("encode", str(source), "-o", str(tmp_path / "s.fsk"), "--target-erms", "0", "-q")
    cli("decode", str(tmp_path / "s.fsk"), "-o", str(tmp_path / "back.usdc"), "-q")
    meshes = []
    for f in (source, tmp_path / "back.usdc"):
        stage = Usd.Stage.Open(str(f))
        meshes.append((stage, UsdGeom.Mesh(stage.GetPrimAtPath("/root/fox"))))
    (_, a), (back_stage, b) = meshes
    times = a.GetPointsAttr().GetTimeSamples()
    assert b.GetPointsAttr().GetTimeSamples() == times
    for t in times:
        assert np.array_equal(np.array(a.GetPointsAttr().Get(t)), np.array(b.GetPointsAttr().Get(t)))
    flat = lambda m: np.array(m.GetFaceVertexIndicesAttr().Get())
    assert np.array_equal(flat(a), flat(b))
    uv = [np.array(UsdGeom.PrimvarsAPI(m).GetPrimvar("st").ComputeFlattened(), dtype=np.float32) for m in (a, b)]
    # The test can fail: some V here would not survive two flips, 1 - (1 - v) in float32.
    v = uv[0][:, 1]
    assert np.any(np.float32(1) - (np.float32(1) - v) != v)
    assert np.array_equal(uv[0], uv[1])
    assert validation_errors(tmp_path / "back.usdc") == []


MAYA = REPO.parent / "shared" / "corpus" / "maya-bone-anim" / "anim.abc"


@pytest.mark.parametrize("target", ["abc", "usdc"])
def test_mayas_alembic_round_trips_through_a_lossless_fsk(tmp_path, target):
    """Maya's own Alembic (the shared corpus) -> a `--target-erms 0` .fsk -> .abc and .usdc:
    every frame bit for bit as flatskin reads both files, and, for .usdc, as USD reads it."""
    if not MAYA.exists():
        pytest.skip(f"{MAYA} is absent (the shared corpus is not beside the repository)")
    fsk, back = tmp_path / "maya.fsk", tmp_path / f"back.{target}"
    cli("encode", str(MAYA), "-o", str(fsk), "--target-erms", "0", "-q")
    cli("decode", str(fsk), "-o", str(back), "-q")
    cli("convert", str(MAYA), "-o", str(tmp_path / "a.pc2"), "-q")
    cli("convert", str(back), "-o", str(tmp_path / "b.pc2"), "-q")
    original, _, _ = read_pc2(tmp_path / "a.pc2")
    assert np.array_equal(original, read_pc2(tmp_path / "b.pc2")[0])
    if target == "usdc":
        stage = Usd.Stage.Open(str(back))
        (mesh,) = [UsdGeom.Mesh(p) for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
        points = mesh.GetPointsAttr()
        times = points.GetTimeSamples()
        assert len(times) == len(original)
        for k, t in enumerate(times):
            assert np.array_equal(np.array(points.Get(t), dtype=np.float32), original[k])
        assert validation_errors(back) == []
