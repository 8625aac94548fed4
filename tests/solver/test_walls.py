"""Solid walls against mechanics (issue 20), at 16 cells on Taichi's CPU backend: material
leaves a wall freely (unilateral contact), a slab sliding on a floor stops after Coulomb's
v0^2 / (2 mu g), and a slab on a slope is held below its friction angle and accelerates at
g (sin theta - mu cos theta) above it. The scenes and measurements are
simcore/commands/validation/walls.py's; the 64-cell runs are the validation report's
(docs/validation.md, *Walls and friction*). Tolerances are the issue's."""

import pytest

from simcore.commands.validation import walls

pytestmark = pytest.mark.usefixtures("taichi_cpu")


@pytest.mark.parametrize("case", walls.RELEASE_CASES)
def test_material_leaves_a_wall_at_its_own_speed(tmp_path, case):
    """A sand slab on a frictionless floor, and water and sand blocks in zero gravity, moving off
    the x = 0 wall at 1 m/s keep at least 98 % of their speed over 0.1 s."""
    m = walls.release(tmp_path, case)
    assert m.value >= walls.RELEASE_FRACTION, m


@pytest.mark.parametrize("thickness", walls.SLIDE_THICKNESSES)
@pytest.mark.parametrize("mu", walls.SLIDE_MUS)
def test_sliding_slab_stops_after_coulombs_distance(tmp_path, mu, thickness):
    """A slab launched at 1 m/s along a floor of friction mu stops within 15 % of v0^2 / (2 mu g),
    whatever its thickness (the floor's load grows with it, and so does its friction)."""
    m = walls.sliding(tmp_path, mu, thickness)
    assert m.passed, m


def test_slab_on_a_gentle_slope_stays_put(tmp_path):
    """tan 20 deg < mu = 0.5: no grain moves 0.1 cell in 1 s."""
    m = walls.incline(tmp_path, walls.HELD_ANGLE)
    assert m.passed, m


def test_slab_on_a_steep_slope_accelerates_at_coulombs_rate(tmp_path):
    """tan 35 deg > mu = 0.5: it slides down at g (sin theta - mu cos theta) = 1.61 m/s^2 within 15 %."""
    m = walls.incline(tmp_path, walls.SLIDING_ANGLE)
    assert m.passed, m
