"""Fuzzing the command line: case files drawn from the case schema (``deto schema``) with hostile
values mixed in, through ``deto check`` and a one-iteration ``deto run``. Whatever the input, the
command ends with exit status 0, 1 or 2, says so without a traceback, and writes nothing outside
its run folder.

The cases start from a small valid beam and change a few keys, each drawn from the schema (a key
the schema lists gets fuzzed without a change here) or hostile (wrong types, NaN, inf, 1e300,
1e-300, empty strings and lists, unicode, unknown keys), so that many reach the optimiser and not
only the validation. ``DETO_FUZZ_EXAMPLES=N`` draws N cases per test instead of the few the
default suite can afford.
"""

from __future__ import annotations

import contextlib
import copy
import io
import json
import math
import os
import tempfile
from pathlib import Path

import pytest
import tomli_w
from conftest import beam_dict
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from deto_lammps.cli.dispatch import main

EXAMPLES = int(os.environ.get("DETO_FUZZ_EXAMPLES", "0") or 0)
FUZZ = settings(deadline=None, derandomize=True, database=None, print_blob=False,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much,
                                       HealthCheck.data_too_large, HealthCheck.function_scoped_fixture])

SELECTORS = ["bottom-left", "bottom-right", "bottom-middle", "top-left", "top-middle", "top-right", "left-mid",
             "right-mid", "center", "xmin", "xmax", "ymin", "ymax", "zmin", "zmax", "xmax-ymin", "xmid-ymax",
             "xmid-ymax-zmid", "xmin-xmax", "zmid", "nowhere", ""]
SELECTOR_KEYS = {"select", "at", "box", "circle", "sphere"}
FIXES = ["x", "y", "z", "xy", "xz", "yz", "xyz"]
SYMMETRY = ["x = mid", "y = mid", "z = mid", "x = 6", "x=0", "y = -3", "x = 1e300"]
# small lattices only: one design iteration of the run must take a fraction of a second
LATTICE = {"nelx": (2, 12), "nely": (1, 6), "nelz": (1, 2)}
FIRE_CAP = 3000  # minimiser iterations of a fuzzed run's one equilibrium

HOSTILE_SCALARS = [math.nan, math.inf, -math.inf, 1e300, -1e300, 1e-300, -1e-300, 0, -1, 0.0, -0.0, 2**63 - 1,
                   -(2**63), 1.5, "", " ", "..", ".", "nan", "inf", "off", "auto", "\u2603\u00e9\U0001d518\u200b",
                   "a" * 300, True, False]
HOSTILE_LISTS = [[], [[]], [{}], [math.nan, math.nan], [math.inf, 0.0], [1e300, 1e300], [1e-300, 1e-300, 1e-300],
                 [0.0, 0.0, 0.0, 0.0, 0.0, 0.0], ["x", "y"], [True, False], list(range(7))]
HOSTILE = st.one_of(st.sampled_from(HOSTILE_SCALARS), st.sampled_from(HOSTILE_LISTS), st.just({}),
                    st.dictionaries(st.sampled_from(["bogus", "select", "nelx", "f"]), st.sampled_from(HOSTILE_SCALARS),
                                    max_size=2),
                    st.floats(), st.integers(-(2**63), 2**63 - 1), st.text(max_size=12),
                    st.lists(st.floats(), max_size=7))


def _schema() -> dict:
    """The case schema as ``deto schema`` prints it."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["schema"]) == 0
    return json.loads(out.getvalue())


SCHEMA = _schema()
# what every drawn case starts from: a small beam that runs (two supports, one load)
BASE = beam_dict(10, 4, output={"pictures": False, "zero_one": False, "dump_every": 0})


def _resolve(node: dict) -> dict:
    while "$ref" in node:
        node = SCHEMA["$defs"][node["$ref"].rsplit("/", 1)[-1]]
    return node


def _number(node: dict) -> st.SearchStrategy:
    lo = node.get("minimum", node.get("exclusiveMinimum"))
    hi = node.get("maximum", node.get("exclusiveMaximum"))
    if lo is None and hi is None:
        lo, hi = -20.0, 40.0  # coordinates and forces around a lattice of a few tens of mm
    elif hi is None:
        hi = lo + 1e3 if lo > 0 else 1e3
    elif lo is None:
        lo = hi - 1e3
    return st.floats(lo, hi, exclude_min="exclusiveMinimum" in node, exclude_max="exclusiveMaximum" in node)


def _valid(node: dict, key: str = "", leaves: bool = True) -> st.SearchStrategy:
    """Values the schema allows for ``node`` (the key it belongs to picks likely strings)."""
    node = _resolve(node)
    if "anyOf" in node:
        return st.one_of([_valid(alt, key, leaves) for alt in node["anyOf"] if alt.get("type") != "null"])
    if "enum" in node:
        return st.sampled_from(node["enum"])
    if "const" in node:
        return st.just(node["const"])
    kind = node.get("type")
    if kind == "integer":
        if key in LATTICE:
            return st.integers(*LATTICE[key])
        lo = node.get("minimum", 0)
        return st.integers(lo, node.get("maximum", lo + 20))
    if kind == "number":
        return _number(node)
    if kind == "boolean":
        return st.booleans()
    if kind == "string":
        if key == "select":
            return st.sampled_from(SELECTORS)
        if key == "fix":
            return st.sampled_from(FIXES)
        if "pattern" in node and "[xyz]" in node["pattern"]:
            return st.sampled_from(SYMMETRY)
        if "pattern" in node:
            return st.from_regex(node["pattern"], fullmatch=True).filter(lambda s: 0 < len(s) <= 40)
        return st.text(max_size=20)
    if kind == "array":
        items = node.get("items", {})
        least = node.get("minItems", 0)
        return st.lists(_inner(items, key, leaves), min_size=least, max_size=node.get("maxItems", max(least, 3)))
    if kind == "object":
        props = node.get("properties", {})
        required = set(node.get("required", []))
        chosen = sorted(SELECTOR_KEYS & set(props))
        if not leaves and chosen:  # one selector, as the case file wants (the schema cannot say so)
            return st.sampled_from(chosen).flatmap(lambda pick: st.fixed_dictionaries(
                {k: _inner(v, k, leaves) for k, v in props.items() if k in required | {pick}},
                optional={k: _inner(v, k, leaves) for k, v in props.items()
                          if k not in required | SELECTOR_KEYS}))
        return st.fixed_dictionaries({k: _inner(v, k, leaves) for k, v in props.items() if k in required},
                                     optional={k: _inner(v, k, leaves) for k, v in props.items() if k not in required})
    return HOSTILE


def _value(node: dict, key: str = "", leaves: bool = True) -> st.SearchStrategy:
    """A value for ``node``: mostly what the schema allows, one time in eight something hostile;
    with ``leaves``, so is each key of a table and each item of a list."""
    valid = _valid(node, key, leaves)
    return st.integers(0, 7).flatmap(lambda i: HOSTILE if i == 0 else valid)


def _inner(node: dict, key: str, leaves: bool) -> st.SearchStrategy:
    return _value(node, key) if leaves else _valid(node, key, leaves=False)


def _targets(leaves: bool) -> list[tuple[tuple, st.SearchStrategy]]:
    """Where a case can be changed, and what to put there: every key of the schema (a whole
    table, one key of it, one item of an array or one key of that item) and unknown keys beside
    them. Without ``leaves``, a hostile value replaces a whole change, never a part of it."""
    targets = [(("bogus",), HOSTILE)]
    for name, prop in SCHEMA["properties"].items():
        targets.append(((name,), _value(prop, name, leaves)))
        node = _resolve(prop)
        alternatives = [_resolve(alt) for alt in node.get("anyOf", [node]) if alt.get("type") != "null"]
        for alt in alternatives:
            if alt.get("type") == "object":
                targets.append(((name, "bogus"), HOSTILE))
                targets += [((name, k), _value(v, k, leaves)) for k, v in alt.get("properties", {}).items()]
            elif alt.get("type") == "array" and "$ref" in alt.get("items", {}):
                item = _resolve(alt["items"])
                for index in (0, 1, 2):  # change an item, or add one
                    targets.append(((name, index), _value(item, name, leaves)))
                    if leaves or index < len(BASE.get(name) or []):  # a key of an item the base case has
                        targets.append(((name, index, "bogus"), HOSTILE))
                        targets += [((name, index, k), _value(v, k, leaves))
                                    for k, v in item.get("properties", {}).items()]
    return targets


@st.composite
def _change(draw, targets):
    """One change (path, value); drawn by index so that a failure's report stays short."""
    path, values = targets[draw(st.integers(0, len(targets) - 1))]
    return path, draw(values)


CHANGE = _change(_targets(leaves=True))  # for deto check: hostile values anywhere
GENTLE_CHANGE = _change(_targets(leaves=False))  # for deto run: more cases get past the validation


def _apply(case: dict, path: tuple, value) -> None:
    """Put ``value`` at ``path`` (keys and list indices), making the tables and lists on the way."""
    node = case
    for i, step in enumerate(path[:-1]):
        want = list if isinstance(path[i + 1], int) else dict
        child = node[step] if (isinstance(node, dict) and step in node) or (
            isinstance(node, list) and step < len(node)) else None
        if not isinstance(child, want):
            child = want()
            if isinstance(node, list):
                step = min(step, len(node))
                node[step:step + 1] = [child]
            else:
                node[step] = child
        node = child
    last = path[-1]
    if isinstance(node, list):
        node[min(last, len(node)):min(last, len(node)) + 1] = [value]
    else:
        node[last] = value


def _apply_all(case: dict, changes: list) -> dict:
    for path, value in changes:
        _apply(case, path, value)
    return case


def _case(changes: list) -> dict:
    return _apply_all(copy.deepcopy(BASE), changes)


def _override(change) -> str | None:
    """A change as a ``--set KEY=VALUE`` (None where TOML has no inline form for it)."""
    path, value = change
    try:
        text = tomli_w.dumps({"v": value})
    except (TypeError, ValueError):
        return None
    if not text.startswith("v = ") or text.count("\n") != 1:
        return None
    return ".".join(str(p) for p in path) + "=" + text[4:].strip()


def _listing(folder: Path) -> set[str]:
    return {str(p) for p in folder.rglob("*")}


def _deto(args: list[str]) -> tuple[int, str]:
    """``deto ARGS`` in this process: exit status and stderr. An exception is a bug: it propagates."""
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            code = main(args)
        except SystemExit as exit_:  # argparse's usage errors
            code = exit_.code
    return code, err.getvalue()


@contextlib.contextmanager
def _inside(folder: Path):
    before = os.getcwd()
    os.chdir(folder)
    try:
        yield
    finally:
        os.chdir(before)


def _command(case: dict, overrides: list, command: str) -> int:
    """Write the case, run ``command`` on it in a fresh folder, and check what it leaves."""
    try:
        text = tomli_w.dumps(case)
    except (TypeError, ValueError):
        return -1  # not representable in TOML (e.g. a nested empty list): no case file to give
    sets = [arg for change in overrides if (o := _override(change)) for arg in ("--set", o)]
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        (root / "fuzz.toml").write_text(text, encoding="utf-8")
        out = root / "out"
        if command == "check":
            args = ["check", "fuzz.toml", "--no-picture", *sets]
        else:
            args = ["run", "fuzz.toml", "--out", str(out), "--quiet", *sets,
                    "--set", "optimizer.max_iterations=1", "--set", "output.pictures=false",
                    "--set", "output.zero_one=false"]
        here = Path.cwd()  # the test's own, in case a command writes where it was started from
        before = _listing(root) | {str(p) for p in here.iterdir()}
        with _inside(root):
            code, err = _deto(args)
        assert code in (0, 1, 2), f"exit status {code}: {err}"
        assert "Traceback" not in err, err
        assert "internal error" not in err, err
        after = _listing(root) | {str(p) for p in here.iterdir()}
        created = {p for p in after - before if not p.startswith(str(out))}
        assert not created, f"files outside the run folder: {sorted(created)}"
    return code


REACHED = {"run": 0, "ran": 0}


@settings(FUZZ, max_examples=EXAMPLES or 100)
@given(st.lists(CHANGE, max_size=4), st.lists(CHANGE, max_size=1))
def test_check_ends_in_an_exit_status(changes, overrides):
    case = _case(changes)
    _command(case, overrides, "check")


def _for_a_run(changes: list) -> list:
    """Keep a one-iteration run quick: small lattices (the strategy already draws them), few
    equilibrium iterations and load steps. Each such change stays in the check's fuzzing."""
    quick = []
    for path, value in changes:
        key = path[-1]
        if key in LATTICE and isinstance(value, int) and not isinstance(value, bool) and value > LATTICE[key][1]:
            continue  # a large lattice is the check's (and the memory estimate's) to refuse
        if key in ("max_iterations", "load_steps", "beta_every") and isinstance(value, int) and value > 50:
            continue
        if path == ("geometry",) and isinstance(value, dict):
            value = {k: v for k, v in value.items()
                     if not (k in LATTICE and isinstance(v, int) and v > LATTICE[k][1])}
        quick.append((path, value))
    return quick


@settings(FUZZ, max_examples=EXAMPLES or 50)
@given(st.lists(GENTLE_CHANGE, max_size=3))
def test_run_ends_in_an_exit_status(changes):
    case = _case(_for_a_run(changes))
    solver = case.setdefault("solver", {})
    if isinstance(solver, dict) and type(solver.get("max_iterations", FIRE_CAP + 1)) is int \
            and solver.get("max_iterations", FIRE_CAP + 1) > FIRE_CAP:
        solver["max_iterations"] = FIRE_CAP  # an equilibrium that never meets a tiny ftol stops soon
    code = _command(case, [], "run")
    REACHED["run"] += 1
    REACHED["ran"] += code in (0, 1)


def test_the_run_fuzzer_reaches_the_optimiser():
    """Guard against a fuzzer whose every case is refused: the unchanged base case runs, and so
    did some of the drawn ones."""
    assert _command(_case([]), [], "run") == 1  # one iteration does not converge
    if REACHED["run"]:
        assert REACHED["ran"] > 0, REACHED
    else:
        pytest.skip("the run fuzzer did not run in this session")


@pytest.mark.parametrize("changes, code", [
    ([(("material", "k0"), 5e-324)], 2),  # no finite FIRE time step: a message, not a ZeroDivisionError
])
def test_cases_the_fuzzer_found(changes, code):
    assert _command(_case(changes), [], "run") == code
