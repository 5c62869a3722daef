"""Objectives beyond stiffness, measured: MMA against OC, minimum volume, the inverter on both
engines, and what geometric nonlinearity changes in a mechanism.

    python benchmarks/objectives.py                 # everything, ~20 min (the base case three times)
    python benchmarks/objectives.py --only inverter nonlinear

* ``mma``: the base case (cases/simply_supported.toml, 135 x 45) minimising c at f = 0.6 by OC
  and by MMA on the Newton engine (exact equilibria: a difference is the optimiser's).
* ``min_volume``: cases/min_volume.toml with its limit set to OC's c at f = 0.6, of the paper's
  problem (from ``mma``) and of the same problem with the density filter: the least volume
  that meets each, against 0.6.
* ``inverter``: cases/inverter.toml by MMA on Newton and on LAMMPS; each final design evaluated
  exactly (Newton) for its output displacement.
* ``cost``: seconds per iteration of the inverter's displacement objective against c on the
  same model, by MMA, on each engine.
* ``nonlinear``: the inverter optimised at --small and at --large input force (Newton), each
  design evaluated at both forces; the output displacement against the input force of both
  designs up to --large (``apps.curves.trace``, the curve ``deto curve`` draws); pictures of the
  deformed designs at the large force.

Writes objectives.json and the pictures to --out (docs/figures with --figures).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from deto_lammps.apps.curves import trace
from deto_lammps.optim.goals import goals_of
from deto_lammps.optim.loop import evaluate_all
from deto_lammps.optim.run import optimize
from deto_lammps.setup.case import load_case
from deto_lammps.setup.problem import build_problem
from deto_lammps.solvers import make_engine

QUIET = ["output.pictures=false", "output.progress=false"]
# The inverter's rows are of plain MMA, OC and their 0-1 designs: cases/inverter.toml projects its design
UNPROJECTED = ["optimizer.filter=sensitivity", "optimizer.projection=false"]
# The base case's OC optimum on the Newton engine (``mma`` measures it again): min_volume's limit
# when run alone.
OC_BASE_C = 0.11194089297068258


def run(path, sets):
    t0 = time.perf_counter()
    r = optimize(load_case(path, [*QUIET, *sets]))
    return r, time.perf_counter() - t0


def exact_output(case_path, chi, sets=()):
    """The output displacement (mm) of design chi on the Newton engine."""
    case = load_case(case_path, [*QUIET, "solver.engine=newton", *sets])
    problem = build_problem(case)
    engines = [make_engine(case, m) for m in problem.models]
    ev = evaluate_all(problem, engines, chi)
    return goals_of(case, problem).objective.value(problem, ev)


def mma_against_oc(out: dict) -> None:
    case = ROOT / "cases" / "simply_supported.toml"
    oc, t_oc = run(case, ["solver.engine=newton"])
    mma, t_mma = run(case, ["solver.engine=newton", "optimizer.method=mma"])
    out["mma"] = {"oc_c": oc.c, "oc_iterations": oc.iterations, "oc_seconds": t_oc, "oc_status": oc.status,
                  "mma_c": mma.c, "mma_iterations": mma.iterations, "mma_seconds": t_mma, "mma_status": mma.status,
                  "mma_over_oc": mma.c / oc.c, "oc_c_01": oc.c_01, "mma_c_01": mma.c_01}
    print("mma:", json.dumps(out["mma"]), flush=True)


def min_volume(out: dict) -> None:
    """Least volume under the c of the base case's OC optimum at f = 0.6: that of the paper's
    problem (the sensitivity filter: a density-filtered design needs more material for the same
    c), and that of the same problem with the density filter, which min_volume.toml uses."""
    paper = out.get("mma", {}).get("oc_c") or OC_BASE_C
    density, t_density = run(ROOT / "cases" / "simply_supported.toml", ["solver.engine=newton",
                                                                         "optimizer.filter=density"])
    out["min_volume"] = {"oc_density_c": density.c, "oc_density_iterations": density.iterations}
    for name, limit in (("paper_limit", paper), ("density_limit", density.c)):
        r, t = run(ROOT / "cases" / "min_volume.toml", ["solver.engine=newton", f"constraints.0.limit={limit!r}"])
        v = r.objective["value"]
        out["min_volume"][name] = {"limit": limit, "c": r.c, "volume_fraction": v, "over_0.6": v / 0.6,
                                   "holds": r.constraints[0]["holds"], "iterations": r.iterations,
                                   "status": r.status, "seconds": t}
    print("min_volume:", json.dumps(out["min_volume"]), flush=True)


def inverter(out: dict) -> None:
    path = ROOT / "cases" / "inverter.toml"
    rows = {}
    for engine in ("newton", "lammps"):
        r, t = run(path, [*UNPROJECTED, f"solver.engine={engine}"])
        rows[engine] = {"status": r.status, "iterations": r.iterations, "seconds": t,
                        "reported_output": r.objective["value"], "exact_output": exact_output(path, r.chi),
                        "output_01": r.objective["value_01"]}
    rows["exact_difference"] = abs(rows["lammps"]["exact_output"] / rows["newton"]["exact_output"] - 1)
    oc, t = run(path, [*UNPROJECTED, "solver.engine=newton", "optimizer.method=oc", "optimizer.damping=0.3"])
    rows["oc"] = {"status": oc.status, "iterations": oc.iterations, "last_outputs": [h["objective"] for h in oc.history[-2:]],
                  "first_output": oc.history[0]["objective"]}
    out["inverter"] = rows
    print("inverter:", json.dumps(rows), flush=True)


def cost(out: dict, iterations: int = 40) -> None:
    """Seconds per design iteration of the inverter minimising its output displacement (an adjoint
    solve more) against the same model minimising c, both by MMA, on each engine."""
    path = ROOT / "cases" / "inverter.toml"
    rows = {}
    for engine in ("newton", "lammps"):
        for kind in ("displacement", "compliance"):
            sets = [*UNPROJECTED, f"solver.engine={engine}", f"optimizer.max_iterations={iterations}", "output.zero_one=false"]
            case = load_case(path, [*QUIET, *sets]) if kind == "displacement" else _compliance_case(path, sets)
            r = optimize(case)
            rows[f"{engine}_{kind}"] = float(np.mean([h["seconds"] for h in r.history[1:]]))
        rows[f"{engine}_ratio"] = rows[f"{engine}_displacement"] / rows[f"{engine}_compliance"]
    out["cost"] = rows
    print("cost:", json.dumps(rows), flush=True)


def _compliance_case(path, sets):
    """The inverter's model minimising c (its [objective] removed)."""
    import tomllib

    from deto_lammps.setup.case import apply_overrides, case_from_dict

    data = tomllib.loads(Path(path).read_text())
    data.pop("objective")
    return case_from_dict(apply_overrides(data, [*QUIET, *sets]))


def nonlinear(out: dict, small: float, large: float, figures: Path) -> None:
    path = ROOT / "cases" / "inverter.toml"
    designs, rows = {}, {}
    for name, force in (("small", small), ("large", large)):
        r, t = run(path, [*UNPROJECTED, "solver.engine=newton", f"loads.0.force=[{force!r}, 0.0]"])
        designs[name] = r.chi
        rows[name] = {"force": force, "status": r.status, "iterations": r.iterations, "seconds": t}
    for name, chi in designs.items():
        for at, force in (("small", small), ("large", large)):
            rows[name][f"output_at_{at}"] = exact_output(path, chi, [f"loads.0.force=[{force!r}, 0.0]"])
    curves = {}
    case = load_case(path, [*QUIET, "solver.engine=newton", f"loads.0.force=[{large!r}, 0.0]"])
    problem = build_problem(case)
    response = goals_of(case, problem).objective
    for name, chi in designs.items():
        engine = make_engine(case, problem.model)
        curve = trace(engine, problem.model, chi, large, 20, output=(response.particles, response.axis))
        curves[name] = [(row["reaction"], row["output_displacement"]) for row in curve.rows]
        rows[name]["curve_ended"] = curve.ended
        final = engine.equilibrium_from(None, problem.model.bond_stiffness(chi), 1.0)
        rows[name]["positions_large"] = final.positions
    out["nonlinear"] = {k: {kk: vv for kk, vv in v.items() if kk != "positions_large"} for k, v in rows.items()}
    out["nonlinear"]["curves"] = curves
    print("nonlinear:", json.dumps(out["nonlinear"]["small"]), json.dumps(out["nonlinear"]["large"]), flush=True)
    plot_nonlinear(problem, designs, rows, curves, small, large, figures)


def plot_nonlinear(problem, designs, rows, curves, small, large, figures: Path) -> None:
    from deto_lammps.io.pictures import plt

    figures.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6.5, 4.2), dpi=120)
    for name, points in curves.items():
        f, u = np.array(points).T
        ax.plot(f, u, "o-", ms=3, label=f"optimised at {rows[name]['force']:g} kN")
    ax.set_xlabel("input force (kN)")
    ax.set_ylabel("output displacement (mm)")
    ax.set_title("inverter: output against input force", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(figures / "inverter_nonlinear_curves.png")
    plt.close(fig)
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6), dpi=120)
    for ax, (name, chi) in zip(axes, designs.items()):
        x = rows[name]["positions_large"]
        ax.scatter(*problem.lattice.positions.T, s=6, c="0.85", lw=0)
        ax.scatter(x[:, 0], x[:, 1], s=9, c=chi, cmap="Greys", vmin=0, vmax=1, lw=0)
        ax.set_aspect("equal")
        ax.set_title(f"optimised at {rows[name]['force']:g} kN, deformed at {large:g} kN: "
                     f"u_out = {rows[name]['output_at_large']:.3g} mm", fontsize=9)
    fig.tight_layout()
    fig.savefig(figures / "inverter_nonlinear_deformed.png")
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", choices=["mma", "min_volume", "inverter", "cost", "nonlinear"],
                    default=["mma", "min_volume", "inverter", "cost", "nonlinear"])
    ap.add_argument("--small", type=float, default=0.01, help="small input force, kN")
    ap.add_argument("--large", type=float, default=0.3, help="large input force, kN (optimised at 1 kN a design snaps through and the run stops)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "objectives"))
    ap.add_argument("--figures", action="store_true", help="write the pictures to docs/figures")
    args = ap.parse_args()
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    results: dict = {}
    if "mma" in args.only:
        mma_against_oc(results)
    if "min_volume" in args.only:
        min_volume(results)
    if "inverter" in args.only:
        inverter(results)
    if "cost" in args.only:
        cost(results)
    if "nonlinear" in args.only:
        nonlinear(results, args.small, args.large, ROOT / "docs" / "figures" if args.figures else out_dir)
    (out_dir / "objectives.json").write_text(json.dumps(results, indent=1, default=float) + "\n")
    print(f"wrote {out_dir / 'objectives.json'}")


if __name__ == "__main__":
    main()
