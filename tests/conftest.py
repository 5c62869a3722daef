import numpy as np
import pytest

from deto_lammps.case import case_from_dict


def beam_case(nelx=12, nely=5, force=-1.0, supports=("xy", "y"), **sections):
    """A small simply supported beam: supports at the bottom corners, load at the top middle."""
    data = {
        "name": "test_beam",
        "geometry": {"nelx": nelx, "nely": nely, "D": 1.0},
        "supports": [
            {"select": "bottom-left", "fix": supports[0]},
            {"select": "bottom-right", "fix": supports[1]},
        ],
        "loads": [{"select": "top-middle", "force": [0.0, force]}],
    }
    for key, value in sections.items():
        data.setdefault(key, {}).update(value)
    return case_from_dict(data)


@pytest.fixture
def rng():
    return np.random.default_rng(20221)
