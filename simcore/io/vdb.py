"""The dust layer on disk: one OpenVDB file per frame (``dust/dust_NNNN.vdb``).

Two grids, ``density`` and ``velocity``, whose voxels are the simulation's cells (the grids,
their active voxels and their transform: docs/cache-format.md, "Dust files"). The dense arrays
go through OpenVDB's own ``copyFromArray`` / ``copyToArray`` (no per-voxel Python); files are
written atomically (``simcore.io.atomic.atomic_output``).
"""

from __future__ import annotations

import hashlib
import re
import uuid
from pathlib import Path

import numpy as np

from simcore import __version__
from simcore.io.atomic import atomic_output
from simcore.io.openvdb_shim import import_openvdb

DENSITY = "density"
VELOCITY = "velocity"
# The header's UUID (OpenVDB's io::Archive::writeHeader: magic i64, file version u32, library
# major and minor u32, has-grid-offsets char, then the UUID as 36 ASCII characters).
UUID_AT = 21
UUID_TEXT = re.compile(rb"[0-9A-Fa-f]{8}-[0-9A-Fa-f]{4}-[0-9A-Fa-f]{4}-[0-9A-Fa-f]{4}-[0-9A-Fa-f]{12}")


class DustFileError(ValueError):
    """A dust file that is missing, not a VDB, or lacks its grids (one line naming the file)."""


def write_dust(path: str | Path, density: np.ndarray, velocity: np.ndarray, origin, dx: float) -> Path:
    """Write one frame of the cloud to ``path`` atomically; return the path.

    ``density`` is (nx, ny, nz) in kg/m^3 and ``velocity`` (nx, ny, nz, 3) in m/s, both at the
    cell centres of a grid of spacing ``dx`` (m) whose min corner is ``origin`` (m, world space).
    An all-zero density writes a valid file whose two grids are empty.
    """
    density, velocity = _checked_arrays(density, velocity)
    origin, dx = _checked_placement(origin, dx)
    vdb = import_openvdb()
    transform = dust_transform(origin, dx)
    grids = [_density_grid(vdb, density, transform), _velocity_grid(vdb, density, velocity, transform)]
    with atomic_output(path) as tmp:
        vdb.write(str(tmp), grids=grids)
        _content_uuid(tmp)
    return Path(path)


def _content_uuid(path: Path) -> None:
    """Replace the random UUID OpenVDB writes into a file's header with one derived from the
    rest of the file (a name-based UUID of its SHA-256), so that the same cloud gives the same
    bytes: two deterministic bakes, or a resumed one, write identical files (docs/reliability.md,
    *Repeatable bakes*). The UUID only tells files apart (OpenVDB's delayed loading); equal
    contents sharing one is what it is for."""
    data = bytearray(path.read_bytes())
    random_id = data[UUID_AT:UUID_AT + 36]
    if not UUID_TEXT.fullmatch(random_id):  # not the layout above: leave the file as OpenVDB wrote it
        return
    data[UUID_AT:UUID_AT + 36] = b"0" * 36
    digest = hashlib.sha256(data).hexdigest()
    data[UUID_AT:UUID_AT + 36] = str(uuid.uuid5(uuid.NAMESPACE_URL, f"simcore-dust:{digest}")).encode()
    path.write_bytes(data)


def read_dust(path: str | Path, shape: tuple[int, int, int] | None = None) -> dict:
    """Read a file written by :func:`write_dust` back into dense arrays.

    Returns ``{"density": (nx, ny, nz), "velocity": (nx, ny, nz, 3), "origin": (3,), "dx": float}``
    (float32 arrays, starting at voxel (0, 0, 0)). ``shape`` is the dense extent (the domain's
    cells); by default it reaches just past the last active voxel of either grid.
    Raises :class:`DustFileError` for a missing or unreadable file or a missing grid.
    """
    path = Path(path)
    density, velocity = _read_grids(path)
    if shape is None:
        shape = _active_extent(density, velocity)
    shape = tuple(int(n) for n in shape)
    dense_density = np.zeros(shape, dtype=np.float32)
    dense_velocity = np.zeros((*shape, 3), dtype=np.float32)
    if all(shape):
        density.copyToArray(dense_density)
        velocity.copyToArray(dense_velocity)
    origin, dx = _placement(path, density.transform)
    return {DENSITY: dense_density, VELOCITY: dense_velocity, "origin": origin, "dx": dx}


def dust_transform(origin, dx: float):
    """The OpenVDB transform of a dust grid: voxel (i, j, k)'s centre at
    ``origin + (i + 0.5, j + 0.5, k + 0.5) * dx`` (see the module's docstring)."""
    transform = import_openvdb().createLinearTransform(float(dx))
    transform.postTranslate(tuple(float(o) + 0.5 * float(dx) for o in origin))
    return transform


# -- writing --------------------------------------------------------------------------------------
def _checked_arrays(density, velocity) -> tuple[np.ndarray, np.ndarray]:
    """C-contiguous float32 copies of the arrays; ValueError for a wrong shape or a non-finite value."""
    density = np.ascontiguousarray(density, dtype=np.float32)
    velocity = np.ascontiguousarray(velocity, dtype=np.float32)
    if density.ndim != 3:
        raise ValueError(f"dust density must be a 3-D array (nx, ny, nz); got shape {density.shape}")
    if velocity.shape != (*density.shape, 3):
        raise ValueError(f"dust velocity must have shape {(*density.shape, 3)} to match the density; "
                         f"got {velocity.shape}")
    for name, values in ((DENSITY, density), (VELOCITY, velocity)):
        bad = np.count_nonzero(~np.isfinite(values))
        if bad:
            raise ValueError(f"dust {name} has {bad} non-finite values (NaN or infinite)")
    return density, velocity


def _checked_placement(origin, dx) -> tuple[tuple[float, float, float], float]:
    origin = tuple(float(o) for o in np.asarray(origin, dtype=np.float64).reshape(-1))
    if len(origin) != 3 or not all(np.isfinite(origin)):
        raise ValueError(f"dust origin must be 3 finite numbers (m); got {origin}")
    if not (np.isfinite(dx) and dx > 0):
        raise ValueError(f"dust voxel size dx must be a positive number (m); got {dx}")
    return origin, float(dx)


def _density_grid(vdb, density: np.ndarray, transform):
    """The fog-volume density grid: active exactly where the density is not zero."""
    grid = vdb.FloatGrid(0.0)
    grid.copyFromArray(density, tolerance=0.0)
    grid.prune()
    grid.gridClass = vdb.GridClass.FOG_VOLUME
    return _named(grid, DENSITY, transform)


def _velocity_grid(vdb, density: np.ndarray, velocity: np.ndarray, transform):
    """The velocity grid: active only inside the cloud (density > 0)."""
    inside = np.where((density > 0.0)[..., None], velocity, np.float32(0.0))
    grid = vdb.Vec3SGrid((0.0, 0.0, 0.0))
    grid.copyFromArray(inside, tolerance=(0.0, 0.0, 0.0))
    grid.prune(tolerance=(0.0, 0.0, 0.0))  # the binding's default tolerance is not a vector
    return _named(grid, VELOCITY, transform)


def _named(grid, name: str, transform):
    grid.name = name
    grid.transform = transform
    grid.creator = f"simcore {__version__}"
    return grid


# -- reading --------------------------------------------------------------------------------------
def _read_grids(path: Path):
    """The file's density and velocity grids; DustFileError naming the file otherwise."""
    if not path.is_file():
        raise DustFileError(f"dust file not found: {path}")
    vdb = import_openvdb()
    try:
        grids, _ = vdb.readAll(str(path))
    except (OSError, RuntimeError, LookupError, ValueError) as exc:  # what OpenVDB raises for bad files
        raise DustFileError(f"{path} is not a readable OpenVDB file: {exc}") from None
    by_name = {grid.name: grid for grid in grids}
    found = ", ".join(f"{g.name} ({type(g).__name__})" for g in grids) or "none"
    wanted = ((DENSITY, vdb.FloatGrid), (VELOCITY, vdb.Vec3SGrid))
    for name, kind in wanted:
        if not isinstance(by_name.get(name), kind):
            raise DustFileError(f"{path} has no {kind.__name__} named {name!r} (grids: {found})")
    return by_name[DENSITY], by_name[VELOCITY]


def _active_extent(*grids) -> tuple[int, int, int]:
    """One past the largest active voxel index of the grids, per axis (0 when all are empty)."""
    extent = [0, 0, 0]
    for grid in grids:
        if grid.activeVoxelCount():
            _, high = grid.evalActiveVoxelBoundingBox()
            extent = [max(e, h + 1) for e, h in zip(extent, high)]
    return tuple(extent)


def _placement(path: Path, transform) -> tuple[np.ndarray, float]:
    """The ``origin`` (min corner of voxel (0, 0, 0)) and uniform voxel size of a transform."""
    size = transform.voxelSize()
    if not np.allclose(size, size[0], rtol=1e-9, atol=0.0):
        raise DustFileError(f"{path} has non-uniform voxels {tuple(size)}; simcore writes cubic ones")
    dx = float(size[0])
    origin = np.asarray(transform.indexToWorld((0.0, 0.0, 0.0)), dtype=np.float64) - 0.5 * dx
    return origin, dx
