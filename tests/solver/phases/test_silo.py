"""A silo draining through an opening in its floor (Beverloo's law), with water as the control.

The quarter silo of simcore/commands/validation/experiments.py (the opening in the corner of
frictionless walls, its planes of symmetry). CI drains openings of 6, 8 and 10 cells; the report
(`python -m simcore.commands.validation`, docs/validation.md) drains 6 to 16.
"""

import pytest

from simcore.commands.validation import experiments

pytestmark = pytest.mark.usefixtures("taichi_cpu")

# cells: each drains until its fill is down to 1.5 D. Three openings, not two: one drain's rate
# scatters by about 10 % with the floats' rounding (D = 8: 10.6 and 11.9 kg/s with run-time
# and with shape-specialised kernels), which two openings 8/6 apart turn into +-0.4 of the
# exponent, and 6 to 10 into +-0.2.
CI_OPENINGS = (6, 8, 10)
WATER_OPENING = 6


@pytest.fixture(scope="module")
def drains(tmp_path_factory, taichi_cpu):
    """The 6-, 8- and 10-cell openings drain until the fill is down to 1.5 D: the rate of each
    is the one over that band, as the report's (a shorter drain measures only the band's upper
    part, where the rate differs: its dependence on the height, the report's silo_height)."""
    folder = tmp_path_factory.mktemp("silo")
    return [experiments.discharge(folder, opening) for opening in CI_OPENINGS]


def test_rate_grows_as_the_opening_to_the_five_halves(drains):
    """Beverloo (3-D): the rate while the fill is above 1.5 D grows as D^2.5, fitted exponent 2.5 +- 0.3."""
    m = experiments.beverloo(drains)
    assert m.passed, m


def test_rate_does_not_depend_on_the_fill_height(drains):
    """While the fill is above 1.5 D, the rate in the upper and lower halves of that band differ by
    less than 10 % (the 6-cell opening; the report checks every opening)."""
    m = experiments.steady_rate(drains[0])
    assert m.passed, m


def test_water_drains_as_the_square_root_of_its_head(tmp_path):
    """The control: water through the same opening drains at a rate growing as sqrt(H) (Torricelli),
    fitted exponent 0.5 +- 0.1 while the head is above 1.5 D (0.43 measured: docs/validation.md)."""
    m = experiments.torricelli(experiments.discharge(tmp_path, WATER_OPENING, kind="liquid"))
    assert m.passed, m
