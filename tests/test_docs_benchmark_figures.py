"""The figures that the guides quote from the benchmarks, checked against the benchmarks' committed
outputs (``benchmarks/results/``) to the digits quoted.

Each check reads the figure from the page's text and the value from the results file, so that
editing either without the other fails here. Nothing is run: these tests only read files.
Derived figures (a ratio, a percentage) are computed from the file's values as the page states them.
"""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import pytest

from test_docs_figures import NUMBER, _find, agrees

ROOT = Path(__file__).resolve().parent.parent
GUIDES = ROOT / "docs" / "guides"
RESULTS = ROOT / "benchmarks" / "results"
OBJECTIVES = GUIDES / "objectives.md"
LOAD_CASES = GUIDES / "load-cases-and-passive-regions.md"


def _json(path: str) -> dict:
    return json.loads((RESULTS / path).read_text())


def _check(pairs: list[tuple[float, str]]) -> None:
    """Every (value from the file, figure from the page) pair agrees to the figure's digits."""
    wrong = [(value, quoted) for value, quoted in pairs if not agrees(value, quoted)]
    assert not wrong, f"(file, page) disagree: {wrong}"


# --- objectives.md: benchmarks/results/objectives/objectives.json ---------------------------------

@pytest.fixture(scope="module")
def objectives() -> dict:
    return _json("objectives/objectives.json")


def test_objectives_inverter_oc_cycle(objectives):
    oc = objectives["inverter"]["oc"]
    first, cycle_a, cycle_b, iterations = _find(
        rf"From u_out = \+?({NUMBER}) mm at the uniform start it inverts, then falls into a period-2 cycle at "
        rf"the move limit: ({NUMBER}) / ({NUMBER}) mm after (\d+) iterations, never meeting", OBJECTIVES).groups()
    assert oc["status"] == "max_iterations" and oc["iterations"] == int(iterations)
    _check([(oc["first_output"], first), (oc["last_outputs"][0], cycle_a), (oc["last_outputs"][1], cycle_b)])


def test_objectives_inverter_oc_against_mma_table(objectives):
    inverter = objectives["inverter"]
    oc_iterations, oc_a, oc_b = _find(
        rf"\| OC, Newton \(move 0\.1, damping 0\.3\) \| (\d+), a period-2 cycle from iteration \d+ \| "
        rf"({NUMBER}) / ({NUMBER}) \|", OBJECTIVES).groups()
    assert inverter["oc"]["iterations"] == int(oc_iterations)
    _check([(inverter["oc"]["last_outputs"][0], oc_a), (inverter["oc"]["last_outputs"][1], oc_b)])
    iterations, reported, exact, zero_one = _find(
        rf"\| MMA, Newton \| (\d+), converged \| ({NUMBER}) \| ({NUMBER}) \| ({NUMBER}) \|", OBJECTIVES).groups()
    newton = inverter["newton"]
    assert newton["status"] == "converged" and newton["iterations"] == int(iterations)
    _check([(newton["reported_output"], reported), (newton["exact_output"], exact), (newton["output_01"], zero_one)])
    iterations, reported, exact, difference, zero_one = _find(
        rf"\| MMA, LAMMPS \(default preset\) \| (\d+), converged \| ({NUMBER}) \| ({NUMBER}) \(({NUMBER}) % "
        rf"from Newton's design\) \| ({NUMBER}) \|", OBJECTIVES).groups()
    lammps = inverter["lammps"]
    assert lammps["status"] == "converged" and lammps["iterations"] == int(iterations)
    _check([(lammps["reported_output"], reported), (lammps["exact_output"], exact),
            (100 * inverter["exact_difference"], difference), (lammps["output_01"], zero_one)])


def test_objectives_mma_against_oc_on_compliance(objectives):
    mma = objectives["mma"]
    assert mma["oc_status"] == mma["mma_status"] == "converged"
    c, c_01, iterations = _find(rf"\| OC \(damping 0\.5, move 0\.2\) \| ({NUMBER}) \| ({NUMBER}) \| (\d+) \|",
                                OBJECTIVES).groups()
    assert mma["oc_iterations"] == int(iterations)
    _check([(mma["oc_c"], c), (mma["oc_c_01"], c_01)])
    c, lower, c_01, iterations = _find(rf"\| MMA \(move 0\.2\) \| ({NUMBER}) \(({NUMBER}) % lower\) \| ({NUMBER}) \| "
                                       rf"(\d+) \|", OBJECTIVES).groups()
    assert mma["mma_iterations"] == int(iterations)
    _check([(mma["mma_c"], c), (100 * (1 - mma["mma_over_oc"]), lower), (mma["mma_c_01"], c_01)])
    seconds = _find(rf"in about half the iterations \(({NUMBER}) s on this machine\)", OBJECTIVES).group(1)
    _check([(mma["mma_seconds"], seconds)])


def test_objectives_cost_per_iteration(objectives):
    cost = objectives["cost"]
    m = _find(rf"The displacement objective takes ({NUMBER}) x the seconds per iteration on Newton "
              rf"\(({NUMBER}) s against ({NUMBER}) s\) and ({NUMBER}) x on LAMMPS \(({NUMBER}) s against "
              rf"({NUMBER}) s\)", OBJECTIVES)
    _check(list(zip([cost[key] for key in ("newton_ratio", "newton_displacement", "newton_compliance",
                                           "lammps_ratio", "lammps_displacement", "lammps_compliance")],
                    m.groups())))


def test_objectives_min_volume_table(objectives):
    volume = objectives["min_volume"]
    limit, density_iterations, fraction, below, iterations = _find(
        rf"\| ({NUMBER}) J \| OC at f = 0\.6 with the density filter \((\d+) iterations\) \| \*\*({NUMBER})\*\* "
        rf"\(({NUMBER}) % below 0\.6\) \| (\d+) \|", OBJECTIVES).groups()
    density = volume["density_limit"]
    assert volume["oc_density_iterations"] == int(density_iterations)
    assert density["status"] == "converged" and density["holds"] and density["iterations"] == int(iterations)
    _check([(volume["oc_density_c"], limit), (density["limit"], limit), (density["volume_fraction"], fraction),
            (100 * (1 - density["over_0.6"]), below)])
    limit, fraction, above, iterations = _find(
        rf"\| ({NUMBER}) J \| OC at f = 0\.6 with the paper's sensitivity filter \| ({NUMBER}) \(({NUMBER}) % above\) "
        rf"\| (\d+) \|", OBJECTIVES).groups()
    paper = volume["paper_limit"]
    assert paper["status"] == "converged" and paper["holds"] and paper["iterations"] == int(iterations)
    _check([(paper["limit"], limit), (objectives["mma"]["oc_c"], limit), (paper["volume_fraction"], fraction),
            (100 * (paper["over_0.6"] - 1), above)])
    stiffer = _find(rf"the sensitivity-filtered optimum has c ({NUMBER}) % below the density-filtered one",
                    OBJECTIVES).group(1)
    _check([(100 * (1 - paper["limit"] / density["limit"]), stiffer)])


def test_objectives_nonlinearity_table(objectives):
    small, large = objectives["nonlinear"]["small"], objectives["nonlinear"]["large"]
    for run, force, bold in ((small, "0.01", 1), (large, "0.3", 2)):
        cells = _find(rf"\| {force} kN \| (\d+) \| (\*\*)?({NUMBER})(\*\*)? \| (\*\*)?({NUMBER})(\*\*)? \| "
                      rf"({NUMBER}) \|", OBJECTIVES).groups()
        iterations, at_small, at_large, linear = cells[0], cells[2], cells[5], cells[7]
        assert cells[3 * bold - 2] == "**", f"the {force} kN row bolds its own force's output"
        assert run["status"] == "converged" and run["iterations"] == int(iterations)
        _check([(run["output_at_small"], at_small), (run["output_at_large"], at_large),
                (30 * run["output_at_small"], linear)])


def test_objectives_nonlinearity_sentences(objectives):
    small, large = objectives["nonlinear"]["small"], objectives["nonlinear"]["large"]
    less = _find(rf"The small-force design\*\* behaves nearly linearly\. At 0\.3 kN it gives ({NUMBER}) % less "
                 r"than linear scaling", OBJECTIVES).group(1)
    share, times = _find(rf"At 0\.01 kN it gives only ({NUMBER}) % of the other design's output, and at 0\.3 kN "
                         rf"({NUMBER}) times its own linear extrapolation", OBJECTIVES).groups()
    apart = _find(rf"At 0\.3 kN the two designs differ by ({NUMBER}) %, and the small-force one is the better",
                  OBJECTIVES).group(1)
    assert small["output_at_large"] < large["output_at_large"] < 0  # the small-force one moves further
    _check([(100 * (1 - small["output_at_large"] / (30 * small["output_at_small"])), less),
            (100 * large["output_at_small"] / small["output_at_small"], share),
            (large["output_at_large"] / (30 * large["output_at_small"]), times),
            (100 * (small["output_at_large"] / large["output_at_large"] - 1), apart)])


# --- objectives.md: the adjoint table, benchmarks/results/adjoint/adjoint.csv ---------------------

ADJOINT_COLUMNS = ("tangent_error", "tangent_error_solid", "tangent_over_equilibrium",
                   "perturbed_error", "perturbed_error_solid", "perturbed_over_equilibrium")


def _adjoint_rows() -> list[dict[str, str]]:
    with open(RESULTS / "adjoint" / "adjoint.csv", newline="") as f:
        return [row for row in csv.DictReader(f) if float(row["force"]) == 0.01]


@pytest.mark.parametrize("law", [row["law"] for row in _adjoint_rows()])
def test_objectives_adjoint_table_row(law):
    row = next(row for row in _adjoint_rows() if row["law"] == law)
    assert "0.01 kN" in _find(r"Measured by `python benchmarks/adjoint\.py` on `cases/inverter\.toml` \(([^;]*);",
                              OBJECTIVES).group(1)
    cells = _find(rf"\| {law} \| ({NUMBER}) \| ({NUMBER}) \| ({NUMBER}) x \| ({NUMBER}) \| ({NUMBER}) \| "
                  rf"({NUMBER}) x \|", OBJECTIVES).groups()
    _check([(float(row[column]), quoted) for column, quoted in zip(ADJOINT_COLUMNS, cells)])


def test_objectives_adjoint_table_has_every_law_measured():
    text = OBJECTIVES.read_text()
    table = [line.split("|")[1].strip() for line in text.splitlines()
             if line.startswith("| ") and line.count("|") == 8 and " x |" in line]
    assert table == [row["law"] for row in _adjoint_rows()]


# --- load-cases-and-passive-regions.md: benchmarks/results/load_cases/cross.json ------------------

def test_load_cases_cross_evaluation():
    cross = _json("load_cases/cross.json")
    m = _find(rf"they differ in ({NUMBER}) % of the particles, and each is much worse under the other's objective "
              rf"\(exact engine\): the design for both loads at once scores ({NUMBER}) J on the two load cases "
              rf"\(\+({NUMBER}) % over ({NUMBER}) J\), the two-load-case design ({NUMBER}) J on the loads together "
              rf"\(\+({NUMBER}) % over ({NUMBER}) J\)", LOAD_CASES)
    differ, together_on_cases, worse_a, cases_on_cases, cases_on_together, worse_b, together_on_together = m.groups()
    a = cross["two_loads_together under two_load_cases"]["c"]
    own_a = cross["two_load_cases under two_load_cases"]["c"]
    b = cross["two_load_cases under two_loads_together"]["c"]
    own_b = cross["two_loads_together under two_loads_together"]["c"]
    _check([(100 * cross["fraction_differing"], differ), (a, together_on_cases), (100 * (a / own_a - 1), worse_a),
            (own_a, cases_on_cases), (b, cases_on_together), (100 * (b / own_b - 1), worse_b),
            (own_b, together_on_together)])


# --- bond-laws.md: the threshold tables, benchmarks/results/linearity/ -----------------------------

BOND_LAWS = GUIDES / "bond-laws.md"


def _linearity(path: str) -> dict[tuple[str, float], dict[str, str]]:
    with open(RESULTS / "linearity" / path, newline="") as f:
        return {(row["size"], row["law"], float(row["a"])): row for row in csv.DictReader(f)}


def _table_rows(path: Path, first_cell: str, cells: int) -> list[list[str]]:
    """The rows of ``path``'s tables whose first cell matches ``first_cell``, with ``cells`` cells."""
    rows = [[cell.strip().strip("`*") for cell in line.strip().strip("|").split("|")]
            for line in path.read_text().splitlines() if line.startswith("|")]
    return [row for row in rows if len(row) == cells and re.fullmatch(first_cell, row[0])]


def test_bond_laws_quick_beam_table():
    _find(r"The beam of `cases/quick\.toml`, 1190 particles \(60 x 20\) and 295 \(30 x 10\):", BOND_LAWS)
    note = _linearity("linearity.csv")
    rows = _table_rows(BOND_LAWS, r"tanh|exp-tension-soft|exp-compression-soft|sinh|morse", 10)
    assert len(rows) == 18, rows
    pairs = []
    for law, a, *cells in rows:
        for size, (x, deviation, dc, differs) in (("60x20", cells[:4]), ("30x10", cells[4:])):
            row = note[(size, law, float(a))]
            pairs += [(float(row["x_all"]), x), (float(row["dev_all"]), deviation), (float(row["rel_dc"]), dc),
                      (float(row["d01"]), differs)]
    assert {int(row["n"]) for row in note.values() if row["size"] == "60x20"} == {1190}
    assert {int(row["n"]) for row in note.values() if row["size"] == "30x10"} == {295}
    _check(pairs)


def test_bond_laws_base_case_and_cantilever_table():
    base, cantilever = _linearity("base_case/linearity.csv"), _linearity("cantilever_displacement/linearity.csv")
    particles, harmonic, cantilever_particles, cantilever_harmonic = _find(
        r"The base case \(135 x 45, (\d+) particles; harmonic: (\d+) design iterations\) and the "
        r"displacement-controlled cantilever \(`cases/cantilever_displacement\.toml`, (\d+) particles; "
        r"harmonic: (\d+)\)", BOND_LAWS).groups()
    assert {int(row["n"]) for row in base.values()} == {int(particles)}
    assert {int(row["n"]) for row in cantilever.values()} == {int(cantilever_particles)}
    # harmonic is the reference; its iteration count is what the laws that keep its path run
    assert str(harmonic) in {row["iterations"] for row in base.values()}
    assert str(cantilever_harmonic) in {row["iterations"] for row in cantilever.values()}
    rows = _table_rows(BOND_LAWS, r"base|cantilever", 9)
    assert len(rows) == 12, rows
    pairs = []
    for case, law, a, x, deviation, solid, dc, differs, iterations in rows:
        note, size = (base, "135x45") if case == "base" else (cantilever, "case")
        row = note[(size, law, float(a))]
        count, _, share = differs.partition(" (")
        pairs += [(float(row["x_all"]), x), (float(row["dev_all"]), deviation), (float(row["dev_solid"]), solid),
                  (float(row["rel_dc"]), dc), (float(row["d01"]), count), (float(row["iterations"]), iterations)]
        if share:
            pairs.append((100 * float(row["d01"]) / float(row["n"]), share.removesuffix(" %)")))
    _check(pairs)
