"""flatskin: mesh-animation compression, from Python.

Read a vertex animation (a clip folder, Alembic, USD, glTF, PC2, MDD or an OBJ sequence),
encode it as a ``.fsk`` file (a Linear Blend Skinning rig fitted by flat intersection, or a
predictive position layer at high rates) and decode frames back, with numpy arrays in and out.
Everything runs in the Rust library: ``encode`` is the one encode pipeline ``flatskin encode``
runs, with the same defaults, so the same input gives the same bytes.

>>> import flatskin
>>> clip = flatskin.read("corpus/cloth-drape")
>>> data, report = flatskin.encode(clip, target_erms=0.05)
>>> for index, frame in flatskin.Decoder(data):   # frame: N x 3 float32
...     pass
"""

from __future__ import annotations

import json
import os
from typing import Any, BinaryIO, Callable, Iterator, Optional, Sequence, Tuple, Union

import numpy as np

from . import _flatskin
from ._flatskin import Error

__all__ = ["Clip", "Decoder", "Error", "StreamDecoder", "encode", "read", "__version__"]
__version__ = _flatskin.__version__

PathLike = Union[str, "os.PathLike[str]"]


def _view(data: bytes, dtype: Any, shape: Tuple[int, ...]) -> np.ndarray:
    """`data` (native-endian bytes from the library) as a read-only array of `shape`."""
    return np.frombuffer(data, dtype=dtype).reshape(shape)


def _asset(raw: dict, triangles: int) -> dict:
    """The native asset dict with its byte arrays as numpy arrays."""
    out = dict(raw)
    for key in ("face_mesh", "face_material"):
        if raw[key] is not None:
            out[key] = _view(raw[key], np.uint16, (triangles,))
    out["attributes"] = [
        {
            **a,
            "values": _view(a["values"], np.float32, (-1, a["components"])),
            "corners": _view(a["corners"], np.uint32, (triangles, 3)),
        }
        for a in raw["attributes"]
    ]
    out["materials"] = json.loads(raw["materials"]) if raw["materials"] else None
    return out


class Clip:
    """A vertex animation: N vertices over P frames with fixed triangles.

    Made by :func:`read` from a file, or from arrays by ``Clip(positions, triangles, ...)``.
    Arrays are read-only views; ``.copy()`` one to change it.
    """

    def __init__(
        self,
        positions: np.ndarray,
        triangles: np.ndarray,
        *,
        rest: Optional[np.ndarray] = None,
        fps: float = 24.0,
        start_frame: float = 1.0,
        sample_rate: float = 1.0,
        times: Optional[Sequence[float]] = None,
        uvs: Optional[dict] = None,
    ) -> None:
        """A clip from `positions` (P x N x 3) and `triangles` (T x 3 vertex indices), with
        an optional `rest` pose (N x 3; the first frame when not given), the timing (`times`:
        every frame's time in seconds, when they are uneven) and UV sets by name: each a
        T x 3 x 2 array (every triangle corner's UV) or ``(values, corners)`` (M x 2 values
        and T x 3 indices into them), in glTF's convention (origin at the image's top-left
        corner)."""
        positions = np.ascontiguousarray(positions, dtype=np.float32)
        if positions.ndim != 3 or positions.shape[2] != 3:
            raise Error(f"positions: an array of P x N x 3, not of shape {positions.shape}")
        triangles = np.ascontiguousarray(triangles, dtype=np.uint32).reshape(-1, 3)
        rest_bytes = None
        if rest is not None:
            rest_bytes = np.ascontiguousarray(rest, dtype=np.float32).reshape(-1, 3).tobytes()
        sets = []
        for name, uv in (uvs or {}).items():
            if isinstance(uv, tuple):
                values, corners = uv
            else:
                values = np.asarray(uv).reshape(-1, 2)
                corners = np.arange(len(values), dtype=np.uint32)
            values = np.ascontiguousarray(values, dtype=np.float32).reshape(-1, 2)
            corners = np.ascontiguousarray(corners, dtype=np.uint32).reshape(-1)
            if len(corners) != 3 * len(triangles):
                raise Error(f"uvs[{name!r}]: {len(corners)} corners for {len(triangles)} triangles")
            sets.append((str(name), values.tobytes(), corners.tobytes()))
        native = _flatskin.clip_from_arrays(
            positions.tobytes(),
            positions.shape[1],
            triangles.tobytes(),
            rest_bytes,
            fps,
            start_frame,
            sample_rate,
            None if times is None else [float(t) for t in times],
            sets,
        )
        self._init(native)

    @classmethod
    def _wrap(cls, native: Any) -> "Clip":
        clip = cls.__new__(cls)
        clip._init(native)
        return clip

    def _init(self, native: Any) -> None:
        self._native = native
        self._cache: dict = {}

    @property
    def vertices(self) -> int:
        """N."""
        return self._native.vertices

    @property
    def frames(self) -> int:
        """P."""
        return self._native.frames

    @property
    def positions(self) -> np.ndarray:
        """Every frame, P x N x 3 float32."""
        if "positions" not in self._cache:
            self._cache["positions"] = _view(self._native.positions(), np.float32, (self.frames, self.vertices, 3))
        return self._cache["positions"]

    @property
    def rest(self) -> np.ndarray:
        """The rest pose, N x 3 float32."""
        return _view(self._native.rest(), np.float32, (self.vertices, 3))

    @property
    def triangles(self) -> np.ndarray:
        """Triangles, T x 3 uint32."""
        return _view(self._native.triangles(), np.uint32, (-1, 3))

    @property
    def timing(self) -> dict:
        """``start_frame``, ``sample_rate``, ``fps`` and ``times`` (key times in seconds, or None)."""
        return self._native.timing()

    @property
    def fps(self) -> float:
        """Frames per second."""
        return self.timing["fps"]

    @property
    def notes(self) -> list:
        """What the reader noticed (defaults it took, what it left out): not errors."""
        return self._native.notes()

    @property
    def asset(self) -> dict:
        """What the file carries besides geometry: ``tracks`` (``name``, ``first``, ``frames``,
        ``fps`` and ``start``, or ``times``), ``meshes`` (names), ``face_mesh`` and
        ``face_material`` (T uint16, 65535: none), ``attributes`` (``name``, ``kind``: uv
        (glTF's texture coordinates, V down from the image's top), uv_up (USD's and
        Alembic's, V up from its bottom), color or normal, ``components``, ``values``: distinct values, ``corners``: T x 3
        indices into them), ``materials`` (the glTF 2.0 materials document, or None) and
        ``images`` (``name``, ``mime``, ``data`` bytes or ``uri``)."""
        return _asset(self._native.asset(), len(self.triangles))

    def __repr__(self) -> str:
        return f"<flatskin.Clip {self.vertices} vertices x {self.frames} frames>"


def read(
    path: PathLike,
    *,
    rest: Optional[PathLike] = None,
    animation: Optional[str] = None,
    object: Optional[str] = None,
    up: Optional[str] = None,
    swap_yz: bool = False,
    mdd_skip_rest: bool = False,
) -> Clip:
    """Reads a clip as ``flatskin encode`` reads its input: a clip folder (``mesh.obj`` with
    ``frames.pc2``, ``frames.mdd`` or ``frames/``), or a ``.pc2``, ``.mdd``, ``.abc``,
    ``.usd``/``.usda``/``.usdc``, ``.gltf``/``.glb`` file or an OBJ sequence, with an
    optional `rest` mesh (OBJ). `animation` picks a glTF animation (a name, an index or
    ``"all"``), `object` one mesh of a scene, `up` (``"y"`` or ``"z"``) the up axis wanted.
    Raises :class:`Error` with the library's message."""
    return Clip._wrap(
        _flatskin.read(
            os.fspath(path),
            None if rest is None else os.fspath(rest),
            animation,
            object,
            up,
            swap_yz,
            mdd_skip_rest,
        )
    )


def encode(
    clip: Union[Clip, np.ndarray],
    triangles: Optional[np.ndarray] = None,
    *,
    handles: Optional[int] = None,
    influences: Union[int, str, None] = None,
    transform: Optional[str] = None,
    target_erms: Optional[float] = None,
    target_bpfv: Optional[float] = None,
    max_error: Optional[float] = None,
    lossless: bool = False,
    weight_bits: Optional[int] = None,
    rest_bits: Optional[int] = None,
    matrix_bits: Optional[int] = None,
    candidates: Optional[Sequence[int]] = None,
    iterations: Optional[int] = None,
    frames_per_group: Optional[int] = None,
    fps: Optional[float] = None,
    progress: Optional[Callable[[str, str], Any]] = None,
) -> Tuple[bytes, dict]:
    """Encodes a clip as a ``.fsk`` file and returns ``(data, report)``.

    `clip` is a :class:`Clip` (from :func:`read`), or positions (P x N x 3) with their
    `triangles` (T x 3) and `fps`. The keywords are ``flatskin encode``'s options, with its
    defaults: `handles` (16; an animated asset's joints), `influences` (all, or at most K;
    ``"all"``), `transform` (``"affine"``, ``"similarity"``, ``"rigid"``); one strategy:
    automatic precision (the default), explicit `weight_bits` / `rest_bits` / `matrix_bits`,
    `lossless`, a `target_erms` or `target_bpfv` (rate control, over the handle counts of
    `candidates`), or `max_error` (percent of the diagonal, a position layer). The report is
    what ``flatskin encode --json`` prints (sizes, bpfv, decoded errors, what was chosen and
    every trial), without its wall time and memory.

    The GIL is released while encoding; `progress(kind, message)` (kind ``"note"``,
    ``"fit"`` or ``"step"``) is called from the encoding thread with the GIL held, and an
    exception it raises is raised once the encode ends. Raises :class:`Error` with the
    library's message.
    """
    if not isinstance(clip, Clip):
        if triangles is None:
            raise Error("encode(positions, triangles): the triangles are missing")
        clip = Clip(clip, triangles, fps=24.0 if fps is None else fps)
    elif triangles is not None or fps is not None:
        raise Error("encode(clip): the clip has its own triangles and timing")
    data, report = _flatskin.encode(
        clip._native,
        handles,
        None if influences is None else influences,
        transform,
        target_erms,
        target_bpfv,
        max_error,
        lossless,
        weight_bits,
        rest_bits,
        matrix_bits,
        None if candidates is None else list(candidates),
        iterations,
        frames_per_group,
        progress,
    )
    return data, json.loads(report)


class _Rig:
    """Header, rest pose, weights, triangles and asset of a decoder's file."""

    _native: Any

    def _header(self) -> dict:
        raise NotImplementedError

    @property
    def vertices(self) -> int:
        """N."""
        return self._header()["vertices"]

    @property
    def frames(self) -> int:
        """P."""
        return self._header()["frames"]

    @property
    def handles(self) -> int:
        """h."""
        return self._header()["handles"]

    @property
    def frames_per_group(self) -> int:
        """Frames per group (the unit of streaming and seeking)."""
        return self._header()["frames_per_group"]

    @property
    def fps(self) -> float:
        """Frames per second (0 or less: unknown)."""
        return self._header()["fps"]

    @property
    def start_frame(self) -> float:
        """The first frame's number."""
        return self._header()["start_frame"]

    @property
    def sample_rate(self) -> float:
        """Frames between two samples."""
        return self._header()["sample_rate"]

    @property
    def codings(self) -> dict:
        """The codings' names: ``weights``, ``matrices``, ``rest``."""
        return self._header()["codings"]

    @property
    def up(self) -> str:
        """The axis up in the frames' coordinates: ``"Z"`` when the file says so (format
        1.5, from a Z-up source such as Blender's USD), else ``"Y"``."""
        return self._header()["up"]

    @property
    def has_position_layer(self) -> bool:
        """True when the frames are a position layer's (the rig is then what they were
        predicted from)."""
        return self._header()["has_position_layer"]

    @property
    def rest(self) -> np.ndarray:
        """The rest pose, N x 3 float32."""
        return _view(self._native.rest(), np.float32, (self.vertices, 3))

    @property
    def triangles(self) -> Optional[np.ndarray]:
        """Triangles, T x 3 uint32 (None for a file without topology)."""
        t = self._native.triangles()
        return None if t is None else _view(t, np.uint32, (-1, 3))

    @property
    def weights(self) -> Union[np.ndarray, Tuple[np.ndarray, np.ndarray]]:
        """Dense weights (N x h float32), or sparse ones as ``(handles, values)`` (N x K
        uint32 and float32, handles increasing per vertex, unused slots of weight 0)."""
        w = self._native.weights()
        if w[0] == "dense":
            return _view(w[1], np.float32, (self.vertices, self.handles))
        k = w[1]
        return _view(w[2], np.uint32, (self.vertices, k)), _view(w[3], np.float32, (self.vertices, k))

    @property
    def asset(self) -> dict:
        """The file's tracks, meshes, attributes, materials and images (see :attr:`Clip.asset`)."""
        t = self.triangles
        return _asset(self._native.asset(), 0 if t is None else len(t))


class Decoder(_Rig):
    """Decodes a ``.fsk`` file: from a path, bytes or a binary file object.

    Iterating gives ``(index, positions)`` per frame (N x 3 float32); :meth:`seek` moves to
    any frame; :meth:`transforms` gives a frame's h affine 3 x 4 matrices. Raises
    :class:`Error` (with every complete frame of a truncated file handed out first).
    """

    def __init__(self, source: Union[PathLike, bytes, bytearray, memoryview, BinaryIO], *, max_bytes: Optional[int] = None) -> None:
        """`max_bytes` bounds what the file may make the decoder allocate (1 GiB by default)."""
        if isinstance(source, (bytes, bytearray, memoryview)):
            self._native = _flatskin.PullDecoder.from_bytes(bytes(source), max_bytes)
        elif hasattr(source, "read"):
            self._native = _flatskin.PullDecoder.from_bytes(source.read(), max_bytes)
        else:
            self._native = _flatskin.PullDecoder.open(os.fspath(source), max_bytes)
        self._head = self._native.header()

    def _header(self) -> dict:
        return self._head

    def __iter__(self) -> Iterator[Tuple[int, np.ndarray]]:
        """The frames from the next one on: ``(index, N x 3 float32)``."""
        n = self.vertices
        while True:
            got = self._native.next_frame()
            if got is None:
                return
            yield got[0], _view(got[1], np.float32, (n, 3))

    def __len__(self) -> int:
        return self.frames

    @property
    def next_frame_index(self) -> int:
        """The frame iteration hands out next."""
        return self._native.next_frame_index()

    def seek(self, frame: int) -> None:
        """Makes `frame` the next frame handed out."""
        self._native.seek(frame)

    def frame(self, p: int) -> np.ndarray:
        """Frame `p`'s positions (N x 3 float32); iteration goes on after it. The next frame
        is decoded without a seek, so playing frames in order decodes each group once."""
        if p != self.next_frame_index:
            self.seek(p)
        got = self._native.next_frame()
        if got is None:
            raise Error(f"frame {p} is not in the file ({self.frames} frames)")
        return _view(got[1], np.float32, (self.vertices, 3))

    def transforms(self, p: int) -> np.ndarray:
        """Frame `p`'s h affine matrices, h x 3 x 4 float32 (the rig's; in a file with a
        position layer, those its positions were predicted from). Iteration is where it was."""
        resume = self.next_frame_index
        self.seek(p)
        got = self._native.next_matrices()
        if resume < self.frames:
            self.seek(resume)
        if got is None:
            raise Error(f"frame {p} is not in the file ({self.frames} frames)")
        return _view(got[1], np.float32, (self.handles, 3, 4))

    def __repr__(self) -> str:
        return f"<flatskin.Decoder {self.vertices} vertices x {self.frames} frames, {self.handles} handles>"


class StreamDecoder(_Rig):
    """Decodes bytes as they arrive (a download, a socket): :meth:`push` them, take out
    :meth:`frames` as their groups complete, :meth:`finish` at the end. The header, rig and
    asset properties raise :class:`Error` until they have arrived (see :attr:`has_rig`)."""

    def __init__(self, *, max_bytes: Optional[int] = None) -> None:
        self._native = _flatskin.PushDecoder(max_bytes)

    def _header(self) -> dict:
        h = self._native.header()
        if h is None:
            raise Error("the header has not arrived yet")
        return h

    @property
    def has_rig(self) -> bool:
        """True once the rest pose, weights and triangles are in."""
        return self._native.has_rig()

    @property
    def ended(self) -> bool:
        """True once every frame has been handed out."""
        return self._native.ended()

    def push(self, data: Union[bytes, bytearray, memoryview]) -> None:
        """Feeds the next bytes (any size). Raises :class:`Error` on a broken stream (frames
        before the break can still be taken out)."""
        self._native.push(bytes(data))

    def finish(self) -> None:
        """The input has ended: raises :class:`Error` when the stream stopped before its end."""
        self._native.finish()

    def frames_ready(self) -> Iterator[Tuple[int, np.ndarray]]:
        """Every frame whose group has arrived and was not handed out: ``(index, N x 3)``."""
        while True:
            got = self._native.next_frame()
            if got is None:
                return
            yield got[0], _view(got[1], np.float32, (self.vertices, 3))

    def _rig_in(self) -> None:
        if not self.has_rig:
            raise Error("the rig has not arrived yet")

    @property
    def rest(self) -> np.ndarray:
        self._rig_in()
        return super().rest

    @property
    def weights(self) -> Union[np.ndarray, Tuple[np.ndarray, np.ndarray]]:
        self._rig_in()
        return super().weights

    @property
    def triangles(self) -> Optional[np.ndarray]:
        self._rig_in()
        return super().triangles

    @property
    def asset(self) -> dict:
        self._rig_in()
        return super().asset
