"""Particles.to_numpy: the cache's and the checkpoint's view of the particles, in id order
whatever order the device arrays hold them in (P2G sorts them by cell every few substeps)."""

import numpy as np
import pytest

from simcore.solver.state import Particles


@pytest.fixture(scope="module")
def particles_of(taichi_cpu):
    def make(ids: list[int]):
        """Particles whose device rows hold ``ids`` in that order, every field a function of
        the id (and of the row, for ``moisture``: it tells equal ids apart)."""
        p = Particles(16)
        ids = np.asarray(ids, np.int32)
        n = len(ids)
        rows = np.arange(n, dtype=np.float32)
        arrays = {
            "x": np.stack([ids, 2 * ids, 3 * ids], 1).astype(np.float32),
            "v": np.stack([-ids, ids, ids], 1).astype(np.float32),
            "c": (ids[:, None, None] * np.arange(9).reshape(1, 3, 3)).astype(np.float32),
            "mass": ids.astype(np.float32) + 0.5, "radius": ids.astype(np.float32) * 0.01,
            "moisture": rows, "phase": (ids % 3).astype(np.uint8),
            "material": (ids % 2).astype(np.uint8), "id": ids,
        }
        p.from_numpy(arrays)
        return p

    return make


def check_rows(out: dict) -> None:
    ids = out["id"].astype(np.float32)
    np.testing.assert_array_equal(out["x"], np.stack([ids, 2 * ids, 3 * ids], 1))
    np.testing.assert_array_equal(out["mass"], ids + 0.5)
    np.testing.assert_array_equal(out["c"][:, 2, 1], ids * 7)
    np.testing.assert_array_equal(out["phase"], out["id"] % 3)


@pytest.mark.parametrize("ids", [
    [7, 3, 5, 4, 6, 8],  # dense (3 .. 8), shuffled: written straight to row id - 3
    [10, 2, 40, 7],  # gaps (particles removed): sorted on the host
    [0, 1, 2, 3],  # already in order
])
def test_rows_come_out_in_id_order(particles_of, ids):
    out = particles_of(ids).to_numpy()
    np.testing.assert_array_equal(out["id"], sorted(ids))
    check_rows(out)


def test_equal_ids_keep_their_device_order(particles_of):
    """ids 0, 2, 0 span 0 .. 2, three rows, like a dense set: the export must see that row 1
    got nothing and fall back to the sort, which keeps the two 0s in device order."""
    out = particles_of([0, 2, 0]).to_numpy()
    np.testing.assert_array_equal(out["id"], [0, 0, 2])
    np.testing.assert_array_equal(out["moisture"], [0.0, 2.0, 1.0])
    check_rows(out)
