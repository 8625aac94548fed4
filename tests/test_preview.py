"""scenes/render_preview.py renders a tiny fake cache to a PNG (Blender in a subprocess)."""

from __future__ import annotations

import importlib.util
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest

from simcore.io import manifest as mf
from simcore.io.ply import write_particles

SCRIPT = Path(__file__).resolve().parents[1] / "scenes" / "render_preview.py"

pytestmark = pytest.mark.skipif(importlib.util.find_spec("bpy") is None, reason="needs bpy (Blender as a module)")


def make_cache(folder: Path, frame: int = 1, count: int = 300) -> Path:
    """A manifest and one particle frame: a block of particles in the lower half of a 1 m box."""
    rng = np.random.default_rng(2)
    position = rng.uniform((0.2, 0.2, 0.02), (0.8, 0.8, 0.5), (count, 3))
    write_particles(mf.layer_path(folder, "particles", frame), {
        "position": position,
        "velocity": rng.normal(0, 1, (count, 3)),
        "radius": np.full(count, 0.02),
        "mass": np.full(count, 1e-3),
        "moisture": np.zeros(count),
        "phase": np.zeros(count),
        "id": np.arange(count),
    })
    mf.write_manifest(folder, {
        "fps": 24.0, "frame_start": 1, "frame_end": frame, "frames_completed": frame, "last_frame": frame,
        "domain": {"min": [0, 0, 0], "max": [1, 1, 1], "dx": 0.05, "shape": [20, 20, 20]},
        "layers": {"particles": mf.LAYERS["particles"]},
    })
    return folder


def read_png(path: Path) -> np.ndarray:
    """Decode an 8-bit non-interlaced RGB/RGBA PNG into (height, width, channels) uint8."""
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    offset, chunks = 8, {}
    while offset < len(data):
        (length,), kind = struct.unpack(">I", data[offset:offset + 4]), data[offset + 4:offset + 8]
        chunks.setdefault(kind, []).append(data[offset + 8:offset + 8 + length])
        offset += 12 + length
    width, height, depth, color, _, _, interlace = struct.unpack(">IIBBBBB", chunks[b"IHDR"][0])
    assert (depth, interlace) == (8, 0) and color in (2, 6), "expected 8-bit RGB(A)"
    channels = 3 if color == 2 else 4
    raw = np.frombuffer(zlib.decompress(b"".join(chunks[b"IDAT"])), np.uint8).reshape(height, -1)
    image = np.zeros((height, width * channels), np.int32)
    for y in range(height):
        kind, line = raw[y, 0], raw[y, 1:].astype(np.int32)
        above = image[y - 1] if y else np.zeros_like(line)
        if kind in (0, 2):
            image[y] = (line + (above if kind == 2 else 0)) % 256
            continue
        row = image[y]  # Sub, Average and Paeth depend on the left neighbour: go pixel by pixel
        for x in range(line.size):
            left = row[x - channels] if x >= channels else 0
            corner = above[x - channels] if x >= channels else 0
            if kind == 1:
                guess = left
            elif kind == 3:
                guess = (left + above[x]) // 2
            else:
                p = left + above[x] - corner
                guess = min((abs(p - left), 0, left), (abs(p - above[x]), 1, above[x]),
                            (abs(p - corner), 2, corner))[2]
            row[x] = (line[x] + guess) % 256
    return image.reshape(height, width, channels).astype(np.uint8)


def run_preview(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=120)


def test_render_preview_writes_a_png(tmp_path):
    cache = make_cache(tmp_path / "cache", frame=3)
    output = tmp_path / "out" / "preview.png"
    proc = run_preview(str(cache), "--frame", "3", "--output", str(output), "--resolution", "160x90",
                       "--samples", "4")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip().splitlines()[-1] == str(output)
    image = read_png(output)
    assert image.shape[:2] == (90, 160)
    rgb = image[..., :3].reshape(-1, 3).astype(int)
    assert len(np.unique(rgb, axis=0)) > 50 and rgb.std(axis=0).max() > 10
    blue = rgb[:, 2] - rgb[:, 0]  # the water-blue particles show up as strongly blue pixels
    assert (blue > 60).sum() > 100


@pytest.mark.parametrize("frame, message", [("9", "frame 9 is not in the cache"), (None, "no simcore cache")])
def test_render_preview_reports_missing_inputs(tmp_path, frame, message):
    cache = make_cache(tmp_path / "cache") if frame else tmp_path / "nothing"
    args = [str(cache), "--output", str(tmp_path / "x.png")] + (["--frame", frame] if frame else [])
    proc = run_preview(*args)
    assert proc.returncode == 1
    assert message in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "x.png").exists()
