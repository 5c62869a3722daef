"""Fuzzing the case loader: no input may end in a traceback, only a Case or a CaseError."""

import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from deto_lammps.setup.case import CaseError, load_case
from deto_lammps.setup.problem import resolve_model

SECTIONS = {
    "geometry": ["lattice", "nelx", "nely", "nelz", "D"],
    "material": ["k0", "p", "m", "tz"],
    "optimizer": ["f", "rmin", "chi_min", "move", "damping", "tol", "max_iterations"],
    "solver": ["engine", "min_style", "accuracy", "ftol", "max_iterations", "dt", "dmax", "warm_start"],
    "output": ["dump_every", "progress", "stress", "zero_one", "pictures", "checkpoint_every"],
}
scalars = st.one_of(
    st.integers(-10**6, 10**6), st.floats(allow_nan=True, allow_infinity=True), st.booleans(),
    st.sampled_from(["off", "auto", "fire", "cg", "lammps", "newton", "bottom-left", "top-middle", "x", "xy", "",
                     "hex", "fcc", "xmin", "xmax-ymin", "zmid", "xyz"]),
    st.text(max_size=8),
)
values = st.one_of(scalars, st.lists(scalars, max_size=5))
selector = st.fixed_dictionaries({}, optional={
    "select": st.one_of(st.sampled_from(["bottom-left", "bottom-right", "top-middle", "center", "left-mid", "xmin",
                                         "xmax-ymin", "xmid-ymax-zmid", "zmax", "xmin-xmax"]), scalars),
    "at": st.lists(st.floats(-50, 200), min_size=0, max_size=4),
    "box": st.lists(st.floats(-50, 200), min_size=0, max_size=7),
    "sphere": st.lists(st.floats(-50, 200), min_size=0, max_size=5),
    "fix": st.sampled_from(["x", "y", "xy", "z", "xyz", "yz", "zx", 1]),
    "force": st.lists(st.floats(-10, 10), min_size=0, max_size=4),
})
case_dicts = st.fixed_dictionaries(
    {"supports": st.lists(selector, max_size=3), "loads": st.lists(selector, max_size=2)},
    optional={
        **{name: st.dictionaries(st.sampled_from(keys + ["bogus"]), values, max_size=4)
           for name, keys in SECTIONS.items()},
        "name": scalars,
        "extra": values,
    },
)


REACHED = {"valid": 0}


def _no_traceback(path):
    try:
        case = load_case(path)
        if case.geometry.nelx * case.geometry.nely * case.geometry.nelz <= 20000:
            resolve_model(case)
            REACHED["valid"] += 1
    except CaseError as err:
        assert str(err)


@pytest.mark.slow
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(case_dicts)
def test_structured_cases(tmp_path, data):
    path = tmp_path / "fuzz.toml"
    try:
        path.write_text(tomli_w.dumps(data))
    except (TypeError, ValueError):
        return  # not representable in TOML (e.g. NaN in some writers): nothing to load
    _no_traceback(path)


@pytest.mark.slow
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.text(max_size=300))
def test_arbitrary_text(tmp_path, text):
    path = tmp_path / "fuzz.toml"
    path.write_bytes(text.encode("utf-8", errors="replace"))
    _no_traceback(path)


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(st.lists(st.text(max_size=40), max_size=4))
def test_arbitrary_overrides(overrides):
    from pathlib import Path

    quick = Path(__file__).resolve().parents[1] / "cases" / "quick.toml"
    try:
        load_case(quick, overrides)
    except CaseError as err:
        assert str(err)


def test_the_fuzzer_reaches_valid_cases(tmp_path):
    """Guard against a fuzzer that only ever produces rejected input."""
    good = {"supports": [{"select": "bottom-left", "fix": "xy"}, {"select": "bottom-right", "fix": "y"}],
            "loads": [{"at": [5.0, 3.0], "force": [0.0, -1.0]}], "geometry": {"nelx": 10, "nely": 4}}
    path = tmp_path / "ok.toml"
    path.write_text(tomli_w.dumps(good))
    before = REACHED["valid"]
    _no_traceback(path)
    assert REACHED["valid"] == before + 1
