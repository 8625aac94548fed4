"""``simcore bench``: the substep benchmark (substep.py) and the paper's Table 1 (paper.py)."""
