import importlib.util
import os
from pathlib import Path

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


# --- the README's `pytest` leaves the slow tests to CI ---------------------------------------------
# A bare `pytest` (no test paths, no -m) deselects the tests marked `slow` and says how many; .ci/run
# runs them next with `pytest -m slow`. Naming tests (`pytest tests/test_x.py`, a node id), any -m
# expression (`-m slow`, `-m versions`, `-m "not slow"`) or DETO_ALL_TESTS=1 selects as pytest
# always does. A hook rather than `addopts = "-m 'not slow'"`: a -m on the command line replaces the
# one in addopts, so `pytest -m versions` would bring the slow tests back anyway, and
# `pytest tests/test_slurm.py` would silently deselect the file's own tests.
ALL_TESTS_VARIABLE = "DETO_ALL_TESTS"
_SLOW_LEFT_OUT = pytest.StashKey[int]()


def _leaves_slow_tests_out(config) -> bool:
    named = config.args_source == pytest.Config.ArgsSource.ARGS
    return not (named or config.option.markexpr or os.environ.get(ALL_TESTS_VARIABLE, "") not in ("", "0"))


def pytest_collection_modifyitems(config, items):
    if not _leaves_slow_tests_out(config):
        return
    slow = [item for item in items if item.get_closest_marker("slow")]
    if slow:
        config.hook.pytest_deselected(items=slow)
        items[:] = [item for item in items if not item.get_closest_marker("slow")]
    config.stash[_SLOW_LEFT_OUT] = len(slow)


def pytest_terminal_summary(terminalreporter, config):
    left_out = config.stash.get(_SLOW_LEFT_OUT, 0)
    if left_out:
        terminalreporter.write_line(
            f"{left_out} slow tests not run: CI runs them after this (.ci/run: pytest -m slow); "
            f"{ALL_TESTS_VARIABLE}=1 pytest runs every test (docs/developer/testing.md)")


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


def docs_script(name: str):
    """``docs/NAME.py`` (a build or check script, not a package module) loaded as a module."""
    path = Path(__file__).resolve().parent.parent / "docs" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"deto_docs_{name}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
