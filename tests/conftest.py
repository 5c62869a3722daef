import numpy as np
import pytest
import tomli_w

from deto_lammps.setup.case import case_from_dict


@pytest.hookimpl(wrapper=True)
def pytest_runtest_call(item):
    """A test of a law that needs bond_style deto skips, saying why, where the LAMMPS under test
    is older than the plugin's tested range (Debian's 29 Sep 2021); it fails everywhere else."""
    try:
        return (yield)
    except Exception as err:
        from deto_lammps.solvers.lammps.build import current_build
        from deto_lammps.solvers.lammps.plugin import PLUGIN_TESTED_SINCE, PluginBuildError

        if isinstance(err, PluginBuildError) and current_build().version < PLUGIN_TESTED_SINCE:
            pytest.skip(str(err).split(";")[0])
        raise


def beam_dict(nelx=12, nely=5, force=-1.0, fixes=("xy", "y"), **sections):
    """A small simply supported beam: supports at the bottom corners, load at the top middle."""
    data = {
        "name": "test_beam",
        "geometry": {"nelx": nelx, "nely": nely, "D": 1.0},
        "supports": [
            {"select": "bottom-left", "fix": fixes[0]},
            {"select": "bottom-right", "fix": fixes[1]},
        ],
        "loads": [{"select": "top-middle", "force": [0.0, force]}],
    }
    for key, value in sections.items():
        if isinstance(value, dict):
            data.setdefault(key, {}).update(value)
        else:
            data[key] = value
    return data


def beam_case(nelx=12, nely=5, force=-1.0, fixes=("xy", "y"), **sections):
    return case_from_dict(beam_dict(nelx, nely, force, fixes, **sections))


def beam_toml(nelx=12, nely=5, force=-1.0, **sections):
    """The same beam as a case file's text."""
    return tomli_w.dumps(beam_dict(nelx, nely, force, **sections))


@pytest.fixture
def rng():
    return np.random.default_rng(20221)


def cantilever3d_dict(nelx=8, nely=4, nelz=3, force=-1.0, **sections):
    """A small 3D (fcc) cantilever: the x-min face clamped, a line load down along the bottom edge
    of the x-max face."""
    data = {
        "name": "test_cantilever3d",
        "geometry": {"lattice": "fcc", "nelx": nelx, "nely": nely, "nelz": nelz, "D": 1.0},
        "supports": [{"select": "xmin", "fix": "xyz"}],
        "loads": [{"select": "xmax-ymin", "force": [0.0, force, 0.0]}],
    }
    for key, value in sections.items():
        if isinstance(value, dict):
            data.setdefault(key, {}).update(value)
        else:
            data[key] = value
    return data


def cantilever3d_case(nelx=8, nely=4, nelz=3, force=-1.0, **sections):
    return case_from_dict(cantilever3d_dict(nelx, nely, nelz, force, **sections))
