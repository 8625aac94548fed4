"""The particle cache layer: binary little-endian PLY files holding one ``vertex`` element.

Each vertex is one particle with the fields of :data:`PARTICLE_DTYPE`. The files are
written atomically and byte-for-byte deterministically; :func:`read_particles` is a
strict reader for exactly this layout (use meshio or Blender for general PLY files).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from simcore.io.atomic import atomic_write_bytes

PHASE_GRANULAR = 0
PHASE_DUST = 1
PHASE_LIQUID = 2

#: One particle on disk, in file order (little-endian, packed: 41 bytes).
PARTICLE_DTYPE = np.dtype(
    [(name, "<f4") for name in ("x", "y", "z", "vx", "vy", "vz", "radius", "mass", "moisture")]
    + [("phase", "u1"), ("id", "<i4")]
)

_PLY_TYPE = {np.dtype("<f4"): "float", np.dtype("u1"): "uchar", np.dtype("<i4"): "int"}
_PROPERTY_LINES = [
    f"property {_PLY_TYPE[PARTICLE_DTYPE.fields[name][0]]} {name}" for name in PARTICLE_DTYPE.names
]
_FORMAT_LINE = "format binary_little_endian 1.0"
_VECTOR_FIELDS = {"position": ("x", "y", "z"), "velocity": ("vx", "vy", "vz")}
_SCALAR_FIELDS = ("radius", "mass", "moisture", "phase", "id")


def particles_to_array(arrays: dict) -> np.ndarray:
    """Pack the per-particle arrays into a :data:`PARTICLE_DTYPE` structured array.

    ``arrays`` holds ``position`` and ``velocity`` (N, 3) and ``radius``, ``mass``,
    ``moisture``, ``phase``, ``id`` (N,). Raises ValueError on a missing key or a bad shape.
    """
    missing = [key for key in (*_VECTOR_FIELDS, *_SCALAR_FIELDS) if key not in arrays]
    if missing:
        raise ValueError(f"particle arrays lack {', '.join(missing)}")
    position = np.asarray(arrays["position"])
    if position.ndim != 2 or position.shape[1] != 3:
        raise ValueError(f"'position' must have shape (N, 3), got {position.shape}")
    count = position.shape[0]
    out = np.empty(count, dtype=PARTICLE_DTYPE)
    for key, names in _VECTOR_FIELDS.items():
        values = np.asarray(arrays[key])
        if values.shape != (count, 3):
            raise ValueError(f"'{key}' must have shape ({count}, 3), got {values.shape}")
        for axis, name in enumerate(names):
            out[name] = values[:, axis]
    for key in _SCALAR_FIELDS:
        values = np.asarray(arrays[key])
        if values.shape != (count,):
            raise ValueError(f"'{key}' must have shape ({count},), got {values.shape}")
        out[key] = values
    return out


def _header(count: int, comment: str | None) -> bytes:
    lines = ["ply", _FORMAT_LINE]
    if comment:
        lines += [f"comment {line}".rstrip() for line in str(comment).splitlines()]
    lines += [f"element vertex {count}", *_PROPERTY_LINES, "end_header"]
    return ("\n".join(lines) + "\n").encode("ascii")


def particles_to_bytes(arrays: dict | np.ndarray, comment: str | None = None) -> bytes:
    """The complete PLY file for ``arrays`` (a dict as for :func:`particles_to_array`, or a
    :data:`PARTICLE_DTYPE` array); ``comment`` (ASCII, may span lines) goes into the header."""
    if isinstance(arrays, np.ndarray):
        if arrays.dtype != PARTICLE_DTYPE:
            raise ValueError(f"particle array has dtype {arrays.dtype}, expected PARTICLE_DTYPE")
        records = np.ascontiguousarray(arrays).reshape(-1)
    else:
        records = particles_to_array(arrays)
    return _header(len(records), comment) + records.tobytes()


def write_particles(path: str | Path, arrays: dict | np.ndarray, comment: str | None = None) -> Path:
    """Write the particles to ``path`` atomically as a binary PLY; return the path."""
    return atomic_write_bytes(path, particles_to_bytes(arrays, comment))


def read_particles(path: str | Path) -> np.ndarray:
    """Read a particle PLY written by :func:`write_particles` as a :data:`PARTICLE_DTYPE` array.

    Raises FileNotFoundError when missing and ValueError when the file is not one of ours
    (other format, other properties, extra elements, or truncated data).
    """
    path = Path(path)
    data = path.read_bytes()
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        raise ValueError(f"{path}: not a PLY file")
    lines = [line for line in data[:end].decode("ascii", "replace").split("\n")
             if line and not line.startswith(("comment", "obj_info"))]
    element = re.fullmatch(r"element vertex (\d+)", lines[2]) if len(lines) > 2 else None
    if lines[1:2] != [_FORMAT_LINE] or element is None or lines[3:] != _PROPERTY_LINES:
        raise ValueError(f"{path}: not a simcore particle PLY (unexpected header)")
    count = int(element[1])
    body = data[end + len(b"end_header\n"):]
    if len(body) != count * PARTICLE_DTYPE.itemsize:
        raise ValueError(
            f"{path}: {count} particles need {count * PARTICLE_DTYPE.itemsize} bytes, found {len(body)}"
        )
    return np.frombuffer(body, dtype=PARTICLE_DTYPE).copy()


def particles_to_dict(records: np.ndarray) -> dict:
    """The inverse of :func:`particles_to_array`: a dict of ``position``, ``velocity``, ...."""
    out = {key: np.stack([records[n] for n in names], axis=1) for key, names in _VECTOR_FIELDS.items()}
    out.update({key: records[key].copy() for key in _SCALAR_FIELDS})
    return out
