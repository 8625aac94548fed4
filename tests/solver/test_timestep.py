"""Adaptive substeps from the CFL number (simcore.solver.timestep.cfl_substep)."""

import math

import pytest

from simcore.solver.timestep import cfl_substep

DX, G = 0.05, 9.81
FRAME = 1 / 24


def test_a_particle_moves_at_most_cfl_cells():
    dt = cfl_substep(v_max=10.0, dx=DX, gravity=G, cfl=2.0, remaining=FRAME, min_dt=FRAME / 64)
    speed = 10.0 + math.sqrt(5 * DX * G)  # what gravity can add within one cell counts too
    assert dt == pytest.approx(2.0 * DX / speed)
    assert dt * 10.0 < 2.0 * DX


def test_never_past_the_frame_and_no_sliver():
    assert cfl_substep(0.0, DX, 0.0, 2.0, remaining=0.01, min_dt=1e-4) == 0.01
    # A step that would leave less than itself is split into two halves.
    dt = cfl_substep(v_max=2.0, dx=DX, gravity=0.0, cfl=1.0, remaining=0.04, min_dt=1e-4)
    assert dt == pytest.approx(0.02)


def test_max_substeps_bounds_the_step_from_below():
    dt = cfl_substep(v_max=1e6, dx=DX, gravity=G, cfl=2.0, remaining=FRAME, min_dt=FRAME / 64)
    assert dt == pytest.approx(FRAME / 64)
