"""The Python package against independent expectations: the CLI's bytes and decoded frames,
the PC2 and OBJ files as numpy parses them, and skinning written out in numpy."""

import io
import json
import os
import struct
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import flatskin

REPO = Path(__file__).resolve().parents[2]
CLOTH = REPO / "corpus" / "cloth-drape"
FOX_GLB = REPO / "corpus" / "fox-skinned" / "Fox.glb"


def flatskin_binary() -> Path:
    """The CLI: FLATSKIN_BIN, else the workspace's release build (built when missing)."""
    given = os.environ.get("FLATSKIN_BIN")
    if given:
        return Path(given)
    binary = REPO / "target" / "release" / "flatskin"
    if not binary.exists():
        subprocess.run(["cargo", "build", "--release", "-q", "-p", "flatskin-cli"], cwd=REPO, check=True)
    return binary


def cli(*args: str) -> str:
    done = subprocess.run([str(flatskin_binary()), *args], cwd=REPO, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return done.stdout


def read_pc2(path: Path) -> np.ndarray:
    """A PC2 file's frames (P x N x 3), parsed here from the format's definition."""
    data = path.read_bytes()
    assert data[:12] == b"POINTCACHE2\0"
    _, n, _, _, p = struct.unpack_from("<iiffi", data, 12)
    return np.frombuffer(data, dtype="<f4", offset=32, count=p * n * 3).reshape(p, n, 3)


def obj_triangles(path: Path) -> np.ndarray:
    """An OBJ's faces, fan-triangulated, 0-based."""
    out = []
    for line in path.read_text().splitlines():
        if line.startswith("f "):
            v = [int(t.split("/")[0]) - 1 for t in line.split()[1:]]
            out += [(v[0], v[k], v[k + 1]) for k in range(1, len(v) - 1)]
    return np.array(out, dtype=np.uint32)


def write_pc2(path: Path, frames: np.ndarray) -> None:
    p, n, _ = frames.shape
    head = b"POINTCACHE2\0" + struct.pack("<iiffi", 1, n, 1.0, 1.0, p)
    path.write_bytes(head + np.ascontiguousarray(frames, dtype="<f4").tobytes())


def write_obj(path: Path, positions: np.ndarray, triangles: np.ndarray) -> None:
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in positions.astype(np.float64).tolist()]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in triangles]
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def cloth_fsk(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("cli") / "cloth.fsk"
    cli("encode", str(CLOTH), "-o", str(out), "-q")
    return out


def test_read_gives_the_files_frames_and_faces():
    clip = flatskin.read(CLOTH)
    frames = read_pc2(CLOTH / "frames.pc2")
    assert clip.positions.shape == frames.shape
    assert np.array_equal(clip.positions, frames)
    assert np.array_equal(clip.triangles, obj_triangles(CLOTH / "mesh.obj"))
    assert clip.positions.dtype == np.float32 and clip.triangles.dtype == np.uint32


def test_encode_of_read_is_the_command_lines_file(cloth_fsk):
    data, report = flatskin.encode(flatskin.read(CLOTH))
    assert data == cloth_fsk.read_bytes()
    assert report["bytes"] == len(data)


def test_an_animated_asset_takes_the_command_lines_defaults(tmp_path):
    out = tmp_path / "fox.fsk"
    cli("encode", str(FOX_GLB), "-o", str(out), "-q")
    clip = flatskin.read(FOX_GLB)
    assert any("tracks" in n for n in clip.notes)
    data, report = flatskin.encode(clip)
    assert data == out.read_bytes()
    assert report["handles"] == 24
    tracks = flatskin.Decoder(data).asset["tracks"]
    assert [t["name"] for t in tracks] == ["Survey", "Walk", "Run"]


def test_the_report_is_the_command_lines(tmp_path):
    out = tmp_path / "x.fsk"
    printed = json.loads(cli("encode", str(CLOTH), "--target-erms", "0.05", "--candidates", "8,16", "-o", str(out), "--json"))
    data, report = flatskin.encode(flatskin.read(CLOTH), target_erms=0.05, candidates=[8, 16])
    assert data == out.read_bytes()
    timing = {"seconds", "fit_seconds", "decode_fps", "peak_memory_mib", "peak_anonymous_mib"}
    strip = lambda r: {k: v for k, v in r.items() if k not in timing}  # noqa: E731
    assert strip(report) == strip(printed)
    assert len(report["trials"]) > 1


def test_arrays_encode_as_the_same_clip_written_to_files(tmp_path):
    clip = flatskin.read(CLOTH)
    positions = np.array(clip.positions[:20])
    triangles = np.array(clip.triangles)
    write_pc2(tmp_path / "frames.pc2", positions)
    write_obj(tmp_path / "mesh.obj", positions[0], triangles)
    cli("encode", str(tmp_path), "-H", "8", "-o", str(tmp_path / "x.fsk"), "-q")
    data, _ = flatskin.encode(positions, triangles, handles=8, fps=24.0)
    assert data == (tmp_path / "x.fsk").read_bytes()


def test_decoded_frames_are_flatskin_decodes(cloth_fsk, tmp_path):
    cli("decode", str(cloth_fsk), "-o", str(tmp_path / "d.pc2"), "-q")
    expected = read_pc2(tmp_path / "d.pc2")
    data = cloth_fsk.read_bytes()
    for source in (cloth_fsk, str(cloth_fsk), data, io.BytesIO(data)):
        d = flatskin.Decoder(source)
        frames = [f for _, f in d]
        assert len(frames) == d.frames == len(expected)
        assert np.array_equal(np.stack(frames), expected)
    d = flatskin.Decoder(data)
    assert np.array_equal(d.frame(17), expected[17])
    assert d.next_frame_index == 18
    assert [p for p, _ in d] == list(range(18, d.frames))


def test_pushed_in_pieces_frames_come_out_as_they_arrive(cloth_fsk):
    data = cloth_fsk.read_bytes()
    whole = np.stack([f for _, f in flatskin.Decoder(data)])
    s = flatskin.StreamDecoder()
    with pytest.raises(flatskin.Error):
        s.vertices
    got, first_at = {}, None
    for at in range(0, len(data), 997):
        s.push(data[at : at + 997])
        for p, f in s.frames_ready():
            got[p] = f.copy()
            first_at = first_at or at + 997
    s.finish()
    assert s.ended or not list(s.frames_ready())
    assert first_at < len(data), "the first frame waits for the whole file"
    assert np.array_equal(np.stack([got[p] for p in range(len(got))]), whole)
    assert np.array_equal(s.rest, flatskin.Decoder(data).rest)


@pytest.mark.parametrize("options", [["-H", "12", "--lossless"], ["-H", "12", "--influences", "4"]])
def test_transforms_skin_the_rest_pose_into_the_frames(tmp_path, options):
    out = tmp_path / "r.fsk"
    cli("encode", str(CLOTH), *options, "-o", str(out), "-q")
    d = flatskin.Decoder(out)
    rest = np.hstack([d.rest.astype(np.float64), np.ones((d.vertices, 1))])
    w = d.weights
    if isinstance(w, tuple):
        handles, values = w
        dense = np.zeros((d.vertices, d.handles))
        np.add.at(dense, (np.arange(d.vertices)[:, None], handles), values)
    else:
        dense = w.astype(np.float64)
    diagonal = np.linalg.norm(d.rest.max(0) - d.rest.min(0))
    for p in (0, d.frames // 2, d.frames - 1):
        m = d.transforms(p).astype(np.float64)  # h x 3 x 4
        skinned = np.einsum("ij,jab,ib->ia", dense, m, rest)
        assert np.abs(skinned - d.frame(p)).max() <= 1e-5 * diagonal


def test_errors_carry_the_librarys_message(tmp_path, cloth_fsk):
    with pytest.raises(flatskin.Error, match="no-such-clip"):
        flatskin.read(tmp_path / "no-such-clip")
    with pytest.raises(flatskin.Error, match="not-a-file.fsk"):
        flatskin.Decoder(tmp_path / "not-a-file.fsk")
    with pytest.raises(flatskin.Error):
        flatskin.encode(flatskin.read(CLOTH), handles=8, target_erms=0.1)
    with pytest.raises(flatskin.Error):
        flatskin.encode(np.zeros((3, 4, 3)), np.array([[0, 1, 9]]))
    # A file cut inside its third frame group hands out every complete frame first, then
    # the error.
    data = cloth_fsk.read_bytes()
    whole = [f.copy() for _, f in flatskin.Decoder(data)]
    chunks = json.loads(cli("info", str(cloth_fsk), "--json"))["chunks"]
    third = [c["offset"] for c in chunks if c["type"] == "GRUP"][2]
    d = flatskin.Decoder(data[: third + 20])
    got = []
    with pytest.raises(flatskin.Error):
        for _, f in d:
            got.append(f.copy())
    assert 0 < len(got) < len(whole)
    assert all(np.array_equal(a, b) for a, b in zip(got, whole))


def test_progress_is_reported_and_the_gil_released():
    events = []
    ticks = [0]
    done = threading.Event()

    def tick():
        while not done.is_set():
            ticks[0] += 1
            time.sleep(0.001)

    t = threading.Thread(target=tick)
    t.start()
    try:
        flatskin.encode(flatskin.read(CLOTH), handles=12, progress=lambda kind, m: events.append(kind))
    finally:
        done.set()
        t.join()
    assert "fit" in events and "step" in events
    assert ticks[0] > 20, "the other thread did not run while encoding"

    def fails(kind, message):
        raise RuntimeError("stop")

    with pytest.raises(RuntimeError, match="stop"):
        flatskin.encode(flatskin.read(CLOTH), handles=8, progress=fails)


def test_the_asset_comes_through(tmp_path):
    clip = flatskin.read(FOX_GLB)
    a = clip.asset
    assert [t["name"] for t in a["tracks"]] == ["Survey", "Walk", "Run"]
    uv = [x for x in a["attributes"] if x["kind"] == "uv"][0]
    assert uv["corners"].shape == (len(clip.triangles), 3)
    assert a["materials"]["materials"]
    data, _ = flatskin.encode(clip)
    decoded = flatskin.Decoder(data).asset
    du = [x for x in decoded["attributes"] if x["kind"] == "uv"][0]
    assert np.array_equal(du["values"][du["corners"]], uv["values"][uv["corners"]])
    assert decoded["images"][0]["data"] == a["images"][0]["data"]


def test_uv_sets_given_with_arrays_come_back_from_the_file():
    clip = flatskin.read(CLOTH)
    positions, triangles = np.array(clip.positions[:12]), np.array(clip.triangles)
    rng = np.random.default_rng(7)
    per_corner = rng.random((len(triangles), 3, 2), dtype=np.float32)
    values = rng.random((50, 2), dtype=np.float32)
    corners = rng.integers(0, 50, (len(triangles), 3)).astype(np.uint32)
    given = flatskin.Clip(positions, triangles, uvs={"UVMap": per_corner, "second": (values, corners)})
    data, _ = flatskin.encode(given, handles=6)
    got = {a["name"]: a for a in flatskin.Decoder(data).asset["attributes"]}
    assert np.array_equal(got["UVMap"]["values"][got["UVMap"]["corners"]], per_corner)
    assert np.array_equal(got["second"]["values"][got["second"]["corners"]], values[corners])
    with pytest.raises(flatskin.Error, match="corners"):
        flatskin.Clip(positions, triangles, uvs={"short": per_corner[:-1]})
