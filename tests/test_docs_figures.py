"""The figures that the README and the guides quote for the shipped cases, checked against a run of
the current code to the digits quoted (iterations, particles, bonds, c, objectives, 0-1 values).

Each check reads the figure from the page's text, so that editing either the page or the code
without the other fails here. The quick case runs in seconds and is checked by the README's test
command; the other shipped cases take from half a minute to minutes each and are marked ``slow``
(run by .ci/run after the README's command: ``pytest -m slow tests/test_docs_figures.py``).
Times are not checked (no timed assertions): the pages label them as measured on one machine.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
GETTING_STARTED = ROOT / "docs" / "guides" / "getting-started.md"
SELECTORS = ROOT / "docs" / "guides" / "cases-and-selectors.md"
OBJECTIVES = ROOT / "docs" / "guides" / "objectives.md"
OUTPUTS = ROOT / "docs" / "guides" / "outputs.md"
NUMBER = r"[-+]?\d[\d,]*(?:\.\d+)?(?:e[-+]?\d+)?"


def agrees(value: float, quoted: str) -> bool:
    """``value`` written to the digits of ``quoted`` is ``quoted`` ('0.12449', '-6.098e-2', '1,885')."""
    quoted = quoted.replace(",", "")
    mantissa, _, exponent = quoted.lower().partition("e")
    decimals = len(mantissa.partition(".")[2]) - int(exponent or 0)
    return round(value, decimals) == round(float(quoted), decimals)


def test_agrees_reads_the_digits_quoted():
    assert agrees(0.1244866, "0.12449") and not agrees(0.1244866, "0.12448")
    assert agrees(-0.014185, "-0.0142") and not agrees(-0.014185, "-0.0140")
    assert agrees(2.99036e-3, "2.9904e-3") and agrees(807, "807") and not agrees(808, "807")
    assert agrees(17800, "17,800")


def _find(pattern: str, path: Path) -> re.Match:
    text = " ".join(path.read_text().split())  # sentences wrapped over lines read as one
    match = re.search(pattern, text)
    assert match, f"{path.relative_to(ROOT)} no longer says {pattern!r}: update this test with the page"
    return match


def _run(case_name: str, tmp_path: Path, overrides: list[str] | None = None) -> dict:
    from deto_lammps import load_case, optimize

    case = load_case(ROOT / "cases" / f"{case_name}.toml", (overrides or []) + ["output.pictures=false"])
    optimize(case, out=tmp_path / case_name)
    return json.loads((tmp_path / case_name / "summary.json").read_text())


# --- the quick case: the README, Getting started, the shipped-cases table, Outputs ----------------

@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    return _run("quick", tmp_path_factory.mktemp("quick"))


def test_readme_quick_case_figures(quick):
    m = _find(rf"`deto run cases/quick.toml` converges in (\d+) iterations \((\d+) particles, ({NUMBER}) bonds, "
              rf"c = ({NUMBER}) J", README)
    iterations, particles, bonds, c = m.groups()
    assert quick["status"] == "converged"
    assert (quick["iterations"], quick["n_particles"], quick["n_bonds"]) == (int(iterations), int(particles), int(bonds))
    assert agrees(quick["c"], c), (quick["c"], c)


def test_getting_started_quick_case_figures(quick):
    iterations, c = _find(rf"`cases/quick.toml` converges in (\d+) iterations, c = ({NUMBER}) J",
                          GETTING_STARTED).groups()
    assert quick["iterations"] == int(iterations)
    assert agrees(quick["c"], c), (quick["c"], c)


def test_outputs_guide_quick_case_bonds(quick):
    bonds = _find(r"the (\d+) bonds of the quick case", OUTPUTS).group(1)
    assert quick["n_bonds"] == int(bonds)


def _shipped_cases() -> dict[str, dict[str, str]]:
    """{case name: {'size': ..., 'figures': ...}} from the table under 'Shipped cases'."""
    section = SELECTORS.read_text().split("## Shipped cases", 1)[1].split("\n## ", 1)[0]
    rows = {}
    for line in section.splitlines():
        m = re.match(r"\| `(\w+)\.toml` \|(.*)\|(.*)\|(.*)\|$", line)
        if m:
            rows[m.group(1)] = {"size": m.group(3), "figures": m.group(4)}
    return rows


def _check_row(row: dict[str, str], summary: dict) -> None:
    """The row's first 'N iterations' and 'c = X J', and its particle or sphere count."""
    iterations = re.search(r"(\d+) iterations", row["figures"]).group(1)
    c = re.search(rf"c = ({NUMBER}) J", row["figures"]).group(1)
    size = re.search(rf"({NUMBER}) (?:particles|spheres)", row["size"]).group(1)
    assert summary["status"] == "converged"
    assert summary["iterations"] == int(iterations), (summary["iterations"], iterations)
    assert agrees(summary["c"], c), (summary["c"], c)
    assert summary["n_particles"] == int(size.replace(",", "")), (summary["n_particles"], size)


def test_shipped_cases_table_quick_row(quick):
    _check_row(_shipped_cases()["quick"], quick)


# --- what a selector picks: the README's and the guide's at = [x, y] on 45 x 15 disks ---------------

COUNTS = {"one": 1, "two": 2, "three": 3}


def _at_claims(path: Path) -> list[tuple[float, float, int]]:
    text = " ".join(path.read_text().split())
    return [(float(x), float(y), COUNTS[n]) for x, y, n in
            re.findall(rf"`at = \[({NUMBER}), ({NUMBER})\]`[^.;]*? picks (one|two|three)\b", text)]


def test_selector_examples_pick_what_the_text_says():
    from deto_lammps.mechanics.lattice import hexagonal_lattice
    from deto_lammps.setup.conditions import Selector
    from deto_lammps.setup.selectors import select_particles

    lattice = hexagonal_lattice(45, 15)
    claims = {path.name: _at_claims(path) for path in (README, SELECTORS)}
    assert all(claims.values()), f"no `at = [x, y]` ... picks N example found: {claims}"
    for name, found in claims.items():
        for x, y, count in found:
            picked = select_particles(lattice, Selector(at=[x, y]), "at")
            assert len(picked) == count, f"{name}: at = [{x}, {y}] picks {len(picked)}, the text says {count}"


def test_selector_claim_check_can_fail(tmp_path):
    page = tmp_path / "page.md"
    page.write_text("On 45 x 15 disks `at = [45, 6.495]` picks three particles.\n")
    assert _at_claims(page) == [(45.0, 6.495, 3)]


# --- the slower shipped cases ---------------------------------------------------------------------

SLOW_ROWS = sorted(name for name, row in _shipped_cases().items()
                   if name != "quick" and re.search(r"\d+ iterations", row["figures"]))


@pytest.mark.slow
@pytest.mark.parametrize("name", SLOW_ROWS)
def test_shipped_cases_table_row(name, tmp_path):
    _check_row(_shipped_cases()[name], _run(name, tmp_path))


@pytest.mark.slow
def test_objectives_inverter_figures(tmp_path):
    """The inverter without projection: its 0-1 design cuts the hinges, and the run warns."""
    m = _find(rf"Without projection \(((?:`?--set [\w.]+=\w+`? ?)+)\) the inverter's converged design has "
              rf"u_out = ({NUMBER}) mm, and its 0-1 design ({NUMBER}) mm", OBJECTIVES)
    overrides, u_out, u_01 = re.findall(r"--set ([\w.]+=\w+)", m.group(1)), m.group(2), m.group(3)
    summary = _run("inverter", tmp_path, overrides)
    assert summary["status"] == "converged"
    assert summary["zero_one"]["kept"] < 0.8 and summary["zero_one"]["warning"]
    assert agrees(summary["objective"]["value"], u_out), (summary["objective"]["value"], u_out)
    assert agrees(summary["objective"]["value_01"], u_01), (summary["objective"]["value_01"], u_01)


@pytest.mark.slow
def test_objectives_inverter_with_projection_figures(tmp_path):
    m = _find(r"`deto run cases/inverter.toml ((?:--set [\w.]+=\w+ ?)+)` converges in (\d+) iterations "
              rf".*? u_out = ({NUMBER}) mm, and a 0-1 design at ({NUMBER}) mm", OBJECTIVES)
    overrides = re.findall(r"--set ([\w.]+=\w+)", m.group(1))
    summary = _run("inverter", tmp_path, overrides)
    assert summary["status"] == "converged"
    assert summary["iterations"] == int(m.group(2)), (summary["iterations"], m.group(2))
    assert agrees(summary["objective"]["value"], m.group(3)), (summary["objective"]["value"], m.group(3))
    assert agrees(summary["objective"]["value_01"], m.group(4)), (summary["objective"]["value_01"], m.group(4))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["inverter", "gripper"])
def test_objectives_shipped_mechanisms_keep_their_output(name, tmp_path):
    """The shipped mechanisms project their designs: their 0-1 designs keep at least 0.9 of the
    output, at the iterations and outputs the guide quotes."""
    iterations, u_out, kept = _find(rf"`deto run cases/{name}.toml` converges in (\d+) iterations, u_out = "
                                    rf"({NUMBER}) mm, and its 0-1 design keeps ({NUMBER}) of it", OBJECTIVES).groups()
    summary = _run(name, tmp_path)
    assert summary["status"] == "converged"
    assert summary["iterations"] == int(iterations), (summary["iterations"], iterations)
    assert agrees(summary["objective"]["value"], u_out), (summary["objective"]["value"], u_out)
    assert agrees(summary["zero_one"]["kept"], kept), (summary["zero_one"], kept)
    assert summary["zero_one"]["kept"] >= 0.9 and summary["zero_one"]["warning"] is None


def test_readme_base_case_figures_are_the_tables():
    """The README's base-case figures are the shipped-cases table's (which the slow test checks)."""
    particles, iterations = _find(rf"the base case, ({NUMBER}) particles: the exact optimum in (\d+) design "
                                  r"iterations", README).groups()
    row = _shipped_cases()["simply_supported"]
    assert f"{int(particles.replace(',', ''))} particles" in row["size"]
    assert f"{iterations} iterations" in row["figures"]


EXPORT = ROOT / "docs" / "guides" / "export.md"


@pytest.mark.slow
def test_export_guide_figures(tmp_path):
    """The base case's run and its exports at the run's ftol, 1e-5 and 1e-6, as export.md quotes."""
    import os
    import subprocess
    import sys

    m = _find(rf"default preset: (\d+) iterations, c = ({NUMBER}) J\) the exported input at the run's `ftol` "
              rf"\(3e-4\) prints c = ({NUMBER}) J .*?`deto export DIR --ftol 1e-5` c = ({NUMBER}) J .*?"
              rf"`--ftol 1e-6` c = ({NUMBER}) J", EXPORT)
    iterations, c_run, c_default, c_5, c_6 = m.groups()
    summary = _run("simply_supported", tmp_path)
    assert summary["iterations"] == int(iterations) and agrees(summary["c"], c_run), summary["c"]
    lmp = Path(sys.executable).parent / "lmp"
    if not lmp.exists():
        pytest.skip(f"no lmp beside {sys.executable}")
    from deto_lammps.cli import main

    for ftol, quoted in ((None, c_default), ("1e-5", c_5), ("1e-6", c_6)):
        folder = tmp_path / f"export_{ftol}"
        assert main(["export", str(tmp_path / "simply_supported"), "--out", str(folder)]
                    + (["--ftol", ftol] if ftol else [])) == 0
        done = subprocess.run([str(lmp), "-in", "in.design", "-log", "none"], cwd=folder, capture_output=True,
                              text=True, timeout=1200, env={**os.environ, "OMP_NUM_THREADS": "1"})
        c = float(re.search(r"^deto: c = (\S+) J$", done.stdout, re.M).group(1))
        assert agrees(c, quoted), (ftol, c, quoted)


LOAD_CASES = ROOT / "docs" / "guides" / "load-cases-and-passive-regions.md"


def _load_case_rows() -> dict[tuple[str, str], tuple[str, str, str]]:
    """{(case, engine): (iterations, c, c_01)} from the table under '## Measured' (a row with an empty
    case cell is the row above's case on another engine)."""
    section = LOAD_CASES.read_text().split("## Measured", 1)[1].split("\n## ", 1)[0]
    rows, case = {}, None
    for line in section.splitlines():
        m = re.match(rf"\|([^|]*)\| (\w+) \| (\d+) \| ({NUMBER}) \| ({NUMBER}) \|", line)
        if m:
            named = re.match(r"\s*`(\w+)`", m.group(1))
            case = named.group(1) if named else (m.group(1).strip() or case)
            rows[(case, m.group(2))] = m.group(3, 4, 5)
    return rows


@pytest.mark.slow
@pytest.mark.parametrize("name", ["hole_and_pads", "simply_supported"])
def test_load_cases_guide_lammps_rows(name, tmp_path):
    rows = _load_case_rows()
    assert (name, "lammps") in rows, f"{LOAD_CASES.relative_to(ROOT)} has no lammps row for {name}: {sorted(rows)}"
    iterations, c, c_01 = rows[(name, "lammps")]
    summary = _run(name, tmp_path, ["solver.engine=lammps"])
    assert summary["status"] == "converged"
    assert summary["iterations"] == int(iterations), (summary["iterations"], iterations)
    assert agrees(summary["c"], c), (summary["c"], c)
    assert agrees(summary["c_01"], c_01), (summary["c_01"], c_01)
