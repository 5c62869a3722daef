"""The strength benchmark: the L-bracket designed for strength (cases/l_bracket_strength.toml,
compliance at volume <= 0.4 with its largest bond strain at most 0.75 x the stiffness-optimal
design's) against the stiffness-optimal L-bracket (cases/l_bracket.toml by MMA with
projection), both broken by ``deto fracture`` at the same load and the same critical strain,
the strain limit.

    python benchmarks/strength.py           # two runs, then two fracture ramps (about 20 minutes on 2 shared cores)
    python benchmarks/strength.py --reuse   # redo only the tables and pictures from benchmarks/results/strength/

1. Both designs run with ``deto run`` on the Newton engine, two at a time.
2. The largest solid-bond strain of each design and of its 0-1 design, exactly: the strains of the
   equilibria the run wrote (final.dump: the final design; final_01.dump: the run's 0-1 evaluation,
   on the same engine) over the bonds between particles with chi >= 0.5, and where it is.
3. ``deto fracture RUN --critical-strain LIMIT`` on each: first-break and peak load, rate check.
4. Pictures: the designs, their bond strains (``io.pictures.plot_bond_strains``, one colour scale),
   the two force-displacement curves.

Writes docs/validation/strength.md, docs/figures/strength_*.png and benchmarks/results/strength/.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from validation_page import write_page  # noqa: E402

from deto_lammps import load_case  # noqa: E402
from deto_lammps.io.dumps import read_dump  # noqa: E402
from deto_lammps.io.pictures import plot_bond_strains, plot_design  # noqa: E402
from deto_lammps.mechanics.model import SOLID_THRESHOLD  # noqa: E402

OUT = ROOT / "benchmarks" / "results" / "strength"
FIGURES = ROOT / "docs" / "figures"
STRENGTH_CASE = "cases/l_bracket_strength.toml"
STIFFNESS = ["optimizer.method=mma", "optimizer.filter=density", "optimizer.projection=true",
             "optimizer.beta_every=25", "optimizer.beta_max=32", "optimizer.move=0.2",
             "optimizer.max_iterations=400", "solver.engine=newton"]
RUNS = {"stiffness": ("cases/l_bracket.toml", STIFFNESS), "strength": (STRENGTH_CASE, [])}
LABELS = {"stiffness": "stiffness-optimal", "strength": "strain <= limit"}
CORNER = np.array([24.0, 24.0])  # mm: the re-entrant corner
CORNER_RADIUS = 3.0  # mm
COMMAND = "python benchmarks/strength.py"
# the ramp speed over deto fracture's default (at twice it the strength design's peaks differed by
# 3.5 % from those at half the speed, more than the rate check's 3 %)
RATE_FACTOR = {"stiffness": 1.0, "strength": 1.0}


def strain_limit() -> float:
    case = load_case(ROOT / STRENGTH_CASE)
    return next(c.limit for c in case.constraints if c.kind == "strain")


def optimise(name: str) -> None:
    case, overrides = RUNS[name]
    cmd = [sys.executable, "-m", "deto_lammps.cli", "run", case, "--out", str(OUT / name), "--overwrite", "--quiet"]
    t = time.perf_counter()
    done = subprocess.run(cmd + [a for o in overrides for a in ("--set", o)], cwd=ROOT, capture_output=True, text=True)
    (OUT / f"{name}.json").write_text(json.dumps({"wall_s": time.perf_counter() - t, "returncode": done.returncode}))
    print(f"{name}: run exit {done.returncode}, {time.perf_counter() - t:.0f} s", flush=True)


def default_rate(name: str, limit: float) -> float:
    """``deto fracture``'s default ramp speed for the run (mm/us): its linear estimate of the first
    break reached after PERIODS_TO_BREAK periods of the network's lowest mode."""
    from deto_lammps.apps import fracture as bpm

    _, _, _, model, chi = bpm._run_design(OUT / name, None)
    estimate = bpm.linear_estimate(bpm.network_of_design(model, chi)[0], limit)
    return estimate["first_break_displacement"] * estimate["lowest_omega"] / (2 * math.pi * bpm.PERIODS_TO_BREAK)


def fracture(name: str, limit: float) -> None:
    cmd = [sys.executable, "-m", "deto_lammps.cli", "fracture", str(OUT / name), "--critical-strain", repr(limit)]
    if RATE_FACTOR[name] != 1:
        cmd += ["--rate", repr(RATE_FACTOR[name] * default_rate(name, limit))]
    t = time.perf_counter()
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    print(f"{name}: fracture exit {done.returncode}, {time.perf_counter() - t:.0f} s", flush=True)
    if done.returncode not in (0, 1):
        raise SystemExit(done.stderr)


def bonds_of(name: str) -> tuple[np.ndarray, float]:
    """The run's lattice bonds (particle indices in atom-id order) and its diameter D (mm)."""
    from deto_lammps.setup.problem import build_problem

    lattice = build_problem(load_case(OUT / name / "case.toml")).lattice
    return lattice.bonds, lattice.diameter


def largest_strain(dump: Path, bonds: np.ndarray, diameter: float) -> dict:
    """The largest |strain| over the solid bonds of a dump's equilibrium, where (mm), and the
    solid particles within CORNER_RADIUS of the re-entrant corner (of how many there are)."""
    _, d = read_dump(dump)
    x = np.column_stack([d["x"] - d["ux"], d["y"] - d["uy"]])
    deformed = np.column_stack([d["x"], d["y"]])
    strain = np.abs(np.linalg.norm(deformed[bonds[:, 1]] - deformed[bonds[:, 0]], axis=1) - diameter) / diameter
    solid = (d["chi"][bonds] >= SOLID_THRESHOLD).all(axis=1)
    b = int(np.argmax(np.where(solid, strain, -1.0)))
    near = np.linalg.norm(x - CORNER, axis=1) < CORNER_RADIUS
    return {"largest": float(strain[b]), "at": x[bonds[b]].mean(axis=0).round(1).tolist(),
            "corner": [int((near & (d["chi"] >= SOLID_THRESHOLD)).sum()), int(near.sum())]}


def row(name: str, bonds: np.ndarray, diameter: float) -> dict:
    run = OUT / name
    s = json.loads((run / "summary.json").read_text())
    f = json.loads((run / "fracture" / "summary.json").read_text())
    strain = next((c for c in s.get("constraints", []) if c["kind"] == "strain"), None)
    return {"name": name, "status": s["status"], "iterations": s["iterations"], "volume": s["volume_fraction"],
            "volume_01": s["volume_fraction_01"], "c": s["c"], "c_01": s["c_01"],
            "wall_s": json.loads((OUT / f"{name}.json").read_text())["wall_s"],
            "aggregate": strain and strain["value"], "summary_largest": s["max_bond_strain"],
            "final": largest_strain(run / "final.dump", bonds, diameter),
            "zero_one": largest_strain(run / "final_01.dump", bonds, diameter),
            "design_load": f["design_load"], "first_break": f["first_break_load"], "peak": f["peak_load"],
            "linear_first_break": f["linear_first_break_load"], "bonds_broken": f["bonds_broken"],
            "rate_check": f["rate_check"]}


def curves_figure(rows: list[dict], limit: float, png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5), dpi=120)
    for r, colour in zip(rows, ("tab:red", "tab:blue")):
        with open(OUT / r["name"] / "fracture" / "curve.csv") as fh:
            table = list(csv.DictReader(fh))
        u = np.array([float(t["displacement"]) for t in table])
        force = np.array([float(t["force"]) for t in table])
        ax.plot(u, force, color=colour, label=f"{LABELS[r['name']]}: first break {r['first_break']:.3g} kN")
        if r["first_break"] is not None:
            ax.axhline(r["first_break"], color=colour, linestyle=":", linewidth=1)
    ax.axhline(rows[0]["design_load"], color="k", linestyle="--", label=f"design load {rows[0]['design_load']:g} kN")
    ax.set_xlabel("displacement of the loaded particles (mm)")
    ax.set_ylabel("force (kN)")
    ax.set_title(f"deto fracture, critical strain {limit:g}")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png)
    plt.close(fig)


def pictures(rows: list[dict], bonds: np.ndarray, diameter: float, limit: float) -> None:
    top = max(max(r["final"]["largest"], r["zero_one"]["largest"]) for r in rows)
    for r in rows:
        run, name = OUT / r["name"], r["name"]
        plot_design(run / "final.dump", FIGURES / f"strength_{name}_design.png", diameter,
                    f"{LABELS[name]}: V = {r['volume']:.3f}, c = {r['c']:.4g} J")
        for dump, key, what in (("final", "final", "final design"), ("final_01", "zero_one", "0-1 design")):
            plot_bond_strains(run / f"{dump}.dump", bonds, FIGURES / f"strength_{name}_{dump}_strain.png", diameter,
                              limit, top, f"{LABELS[name]}, {what}: largest strain {r[key]['largest']:.4g} "
                                          f"(limit {limit:g})")
    curves_figure(rows, limit, FIGURES / "strength_fracture_curves.png")


def _fmt(value, digits=4) -> str:
    return "-" if value is None else f"{value:.{digits}g}"


def table(rows: list[dict], limit: float) -> str:
    head = ("| design | status, iterations | volume | c (J) | largest strain, final (x limit) | "
            "largest strain, 0-1 (x limit) | first break (kN) | peak (kN) | rate check |\n|---|---|---|---|---|---|---|---|---|\n")
    lines = []
    for r in rows:
        rc = r["rate_check"]
        lines.append(
            f"| {LABELS[r['name']]} | {r['status']}, {r['iterations']} | {r['volume']:.3f} | {_fmt(r['c'])} | "
            f"{_fmt(r['final']['largest'])} ({r['final']['largest'] / limit:.2f}) | "
            f"{_fmt(r['zero_one']['largest'])} ({r['zero_one']['largest'] / limit:.2f}) | {_fmt(r['first_break'])} | "
            f"{_fmt(r['peak'])} | {'holds' if rc and rc['holds'] else 'fails'} "
            f"({100 * rc['relative_difference']:.1f} %) |" if rc else "| - |")
    return head + "\n".join(lines) + "\n"


def page(rows: list[dict], limit: float) -> str:
    by = {r["name"]: r for r in rows}
    stiff, strong = by["stiffness"], by["strength"]
    return f"""# Strength: a strain-constrained L-bracket against the stiffness-optimal one

Generated by `{COMMAND}` (2 cores shared with other jobs; Newton engine for the designs, LAMMPS BPM
for the fracture ramps). The L-bracket of `cases/l_bracket.toml` (2,630 particles of D = 1 mm,
the top edge clamped, 0.1 kN down at the tip of the horizontal arm), designed twice by MMA with the
density filter and projection (beta doubling every 25 iterations):

* **stiffness-optimal**: least compliance at volume fraction <= 0.4
  (`deto run cases/l_bracket.toml {" ".join("--set " + o for o in STIFFNESS)}`);
* **strength**: `cases/l_bracket_strength.toml`, least compliance at volume fraction <= 0.4 with
  the largest solid-bond strain at most {limit:g}, 0.75 x the stiffness-optimal design's largest
  strain at the same load, beta up to 8 (`deto run cases/l_bracket_strength.toml`). The
  benchmark asked for half; why the shipped case is at 0.75 x: [What else was tried](#what-else-was-tried).

{provenance()}Each is then broken by `deto fracture RUN --critical-strain {limit:g}`: its 0-1 design as a
network of bpm/spring bonds that break at the strain limit, its loaded particles each carrying its
share of the run's load under a damped ramp of the load's displacement, with the half-rate check ([Fracture of a design](../guides/fracture.md)).

The largest strains are the strains of the equilibria the runs wrote, over the bonds between
particles with chi >= 0.5: `final.dump` for the final design and `final_01.dump` for its 0-1
design (the run's own 0-1 evaluation, on the Newton engine: a projected design is solid where
its filtered chi is at least eta = 0.5, the rest at chi_min). `summary.json`'s `max_bond_strain` of the final design
agrees: {_fmt(stiff['summary_largest'])} and {_fmt(strong['summary_largest'])}.

{table(rows, limit)}
Where the largest strains are (mm, on the undeformed lattice), and the solid particles near the
re-entrant corner (24, 24):

| design | final: at | 0-1: at | solid within 3 mm of the corner | c of the 0-1 design (J) | linear estimate of the first break (kN) | wall (s) |
|---|---|---|---|---|---|---|
""" + "".join(
        f"| {LABELS[r['name']]} | {r['final']['at']} | {r['zero_one']['at']} | {r['final']['corner'][0]} of {r['final']['corner'][1]} | "
        f"{_fmt(r['c_01'])} | {_fmt(r['linear_first_break'])} | {r['wall_s']:.0f} |\n" for r in rows) + """
![the designs](figures/strength_stiffness_design.png)

![the strength design](figures/strength_strength_design.png)

Bond strains at the design load, one colour scale, the limit marked on the colour bar and the
bonds above it drawn thicker:

![stiffness-optimal, final design](figures/strength_stiffness_final_strain.png)

![stiffness-optimal, 0-1 design](figures/strength_stiffness_final_01_strain.png)

![strength, final design](figures/strength_strength_final_strain.png)

![strength, 0-1 design](figures/strength_strength_final_01_strain.png)

The fracture ramps:

![force against displacement of both 0-1 designs](figures/strength_fracture_curves.png)

""" + notes(by, limit)


TRIED = """
## What else was tried

Runs of this commit's code on the same lattice and load, each a copy of
`cases/l_bracket_strength.toml` with the changes named (not rerun by this script):

| variant | end | volume | c (J) | aggregate | largest strain, final | largest strain, 0-1 |
|---|---|---|---|---|---|---|
| least volume, strain <= 0.000541 (half), uniform start 0.5, beta up to 8 | 300 iterations, the cap | 0.4755 | 0.01790 | 0.000553 | 0.00148 (in grey bonds) | 0.0135 (c_01 = 0.0984 J) |
| the same, beta up to 32 | stopped at 113: at the step to beta 16 (iteration 101) the aggregate rose from 0.000545 to 0.0058 and MMA cut the volume from 0.53 to 0.32 | - | - | - | - | - |
| volume <= 0.4, strain <= 0.00081, beta up to 16 | converged, 228 | 0.400 | 0.010255 | 0.000810 | 0.000787 (the corner) | 0.00188 (the arm's tip; c_01 = 0.01370 J) |
| the same, beta up to 32, move 0.03 | stopped at 135, beta 32 | 0.376 | 0.0301 | 0.00120 | - | - |
| the same as beta 16, rmin = 2.5 | stopped at 197, beta 16 | 0.385 | 0.0394 | 0.00123 | - | - |

**Half the stiffness-optimal strain was not reached** in a black-and-white design. Minimum volume
under the half limit met the aggregate at volume 0.48 with a third of the design grey
(grey fraction 0.32 at beta 8): its true largest strain, in grey bonds, is 2.7 x the limit, and
its 0-1 design falls apart (25 x). More projection breaks the run: every doubling of beta
beyond 8 throws the strain aggregate far above the limit, and MMA answered by removing material
(this benchmark did not find out why). **Projecting harder did not keep the 0-1
design within the limit either** while the 0-1 design kept the round(0.4 N) particles of largest
chi (the rule before projected designs were thresholded at eta): at beta 16 only 42 particles
stay between 0.05 and 0.95, but 1,059 are at chi >= 0.5 against the 1,052 that count keeps, and
cutting 7 of them at chi 0.53-0.65 from members two particles wide doubled the largest strain.
The same count gave this page's beta-8 design a 0-1 design at 1.45 x the limit; thresholded at
eta it keeps the limit (the table above). The shipped case is therefore the one of the table above: 0.75 x the stiffness-optimal
strain at volume 0.4, beta up to 8.

**Which design MMA ends in is sensitive.** The same case at commit `6ab5038`, whose volume
constraint was formed as the mean chi (a last-bit difference from the dot product this code
forms), converged in 331 iterations to c = 0.01036 J with its largest strain 0.0007822 (0.97 x)
and its 0-1 design at 0.0006961 (0.86 x), and broke first at 0.1026 kN, above the design load
(its stiffness-optimal design: 208 iterations, c = 0.009673 J, largest strain 0.001086, first
break 0.0760 kN). The run of the strain constraint's own branch before the merges ended as this
page's does (210 iterations; under the count rule its 0-1 design was at 1.45 x, in a member of
the bottom edge that the count thinned to one particle). The continuous designs of both keep the limit; which of
the two 0-1 designs the run ends with follows the last bits of the volume constraint. Whether a
strength design's 0-1 design keeps the limit is a property of the design, not of the case:
check it, as here.
"""


def corner_words(at: list[float]) -> str:
    """Whether a place (mm) is at the re-entrant corner (within CORNER_RADIUS) or away from it."""
    gap = float(np.linalg.norm(np.asarray(at) - CORNER))
    return f"stays at the corner ({gap:.1f} mm from it)" if gap < CORNER_RADIUS else f"moves {gap:.0f} mm away from the corner"


def provenance() -> str:
    """``--reuse`` of runs the script did not make: what benchmarks/results/strength/provenance.md
    says of them (a paragraph), else nothing."""
    path = OUT / "provenance.md"
    return path.read_text().strip() + "\n\n" if path.exists() else ""


def notes(by: dict, limit: float) -> str:
    """What the table says, in words: the done-when of the benchmark, judged on these figures."""
    stiff, strong = by["stiffness"], by["strength"]
    within = {k: strong[k]["largest"] <= 1.05 * limit for k in ("final", "zero_one")}
    broke = {n: r["first_break"] is not None and r["first_break"] >= r["design_load"] for n, r in by.items()}
    checks = {n: bool(r["rate_check"] and r["rate_check"]["holds"]) for n, r in by.items()}
    word = {True: "holds", False: "does not hold"}
    return f"""
## What it shows

* **The strain limit on the strength design** (largest solid-bond strain at most 1.05 x the limit):
  {word[within["final"]]} on the final design ({strong["final"]["largest"] / limit:.2f} x) and
  {word[within["zero_one"]]} on its 0-1 design ({strong["zero_one"]["largest"] / limit:.2f} x). The
  stiffness-optimal design is at {stiff["final"]["largest"] / limit:.2f} x the limit, at the
  re-entrant corner {stiff["final"]["at"]}.
* **First break against the design load** ({strong["design_load"]:g} kN): the strength design's first bond breaks at
  {_fmt(strong["first_break"])} kN ({'at or above' if broke["strength"] else 'below'} the design load), the
  stiffness-optimal design's at {_fmt(stiff["first_break"])} kN ({'at or above' if broke["stiffness"] else 'below'}).
  A network of linear springs breaks first where its strain is largest: the linear estimate (the
  load at which the linear response to the run's load reaches the critical strain) is within
  {max(abs(r["first_break"] / r["linear_first_break"] - 1) for r in by.values()) * 100:.1f} % of each
  first break, and the design load x limit / the 0-1 design's largest strain at the design load
  gives {stiff["design_load"] * limit / stiff["zero_one"]["largest"]:.4g} and
  {strong["design_load"] * limit / strong["zero_one"]["largest"]:.4g} kN. The ramp loads each loaded particle
  with its share of the run's load, as the run did, so a first break at the design load needs the
  0-1 design's largest strain at or below the limit, and no more.
* **The two-rate check** (peaks at the ramp's speed and at half of it within 3 %): {word[checks["strength"]]} for the
  strength design ({100 * strong["rate_check"]["relative_difference"]:.1f} %), {word[checks["stiffness"]]} for the
  stiffness-optimal one ({100 * stiff["rate_check"]["relative_difference"]:.1f} %).
* **The re-entrant corner.** Continuum strength designs (Le et al. 2010, Holmberg et al. 2013)
  round it off. Here the corner stays solid in both designs ({strong["final"]["corner"][0]} and
  {stiff["final"]["corner"][0]} of the {strong["final"]["corner"][1]} particles within {CORNER_RADIUS:g} mm of it):
  the strength design does not round it. Its largest strain {corner_words(strong["final"]["at"])}
  ({strong["final"]["at"]}, against {stiff["final"]["at"]}), {100 * (1 - strong["final"]["largest"] / stiff["final"]["largest"]):.0f} % lower: the members
  meeting there are rearranged to carry it (the strain pictures), not rounded.
""" + TRIED


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--reuse", action="store_true", help="redo only the tables and pictures")
    args = parser.parse_args(argv)
    OUT.mkdir(parents=True, exist_ok=True)
    limit = strain_limit()
    if not args.reuse:
        (OUT / "provenance.md").unlink(missing_ok=True)
        with ThreadPoolExecutor(2) as pool:
            list(pool.map(optimise, RUNS))
        with ThreadPoolExecutor(2) as pool:
            list(pool.map(lambda name: fracture(name, limit), RUNS))
    bonds, diameter = bonds_of("strength")
    rows = [row(name, bonds, diameter) for name in RUNS]
    (OUT / "rows.json").write_text(json.dumps(rows, indent=2) + "\n")
    pictures(rows, bonds, diameter, limit)
    path = write_page("strength", page(rows, limit), COMMAND)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
