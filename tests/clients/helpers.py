"""What the client tests share: where the repository and the shared corpus are, the flatskin
binary, and PC2 frames as numpy."""

import os
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
FOX = REPO.parent / "shared" / "corpus" / "fox-skinned" / "Fox.glb"


def cli(*args: str) -> str:
    """Runs `flatskin ARGS` (FLATSKIN_BIN, else the release build) from the repository,
    asserting it succeeds; returns its stderr."""
    binary = os.environ.get("FLATSKIN_BIN") or str(REPO / "target" / "release" / "flatskin")
    done = subprocess.run([binary, *args], cwd=REPO, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return done.stderr


def fox_walk(folder: Path, outputs) -> Path:
    """The Fox encoded with no options (`folder/fox.fsk`) and its Walk track decoded to each
    of `outputs` (file names in `folder`); skips when the shared corpus is absent."""
    if not FOX.exists():
        pytest.skip(f"{FOX} is absent (the shared corpus is not beside the repository)")
    cli("encode", str(FOX), "-o", str(folder / "fox.fsk"), "-q")
    for out in outputs:
        cli("decode", str(folder / "fox.fsk"), "-o", str(folder / out), "--track", "Walk", "-q")
    return folder


def read_pc2(path: Path):
    """A PC2 file's frames (P x N x 3 float32), start frame and sample rate."""
    data = path.read_bytes()
    _, n, start, rate, p = struct.unpack_from("<iiffi", data, 12)
    frames = np.frombuffer(data, dtype="<f4", offset=32, count=p * n * 3).reshape(p, n, 3)
    return frames, start, rate
