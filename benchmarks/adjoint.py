"""The adjoint of a displacement objective on LAMMPS: the tangent solve against the perturbed
equilibria, both against the exact adjoint (Newton engine), for every bond law.

    python benchmarks/adjoint.py                     # cases/inverter.toml, ~3 min
    python benchmarks/adjoint.py --force 0.01 0.5 --a 20

For each law and input force: a design from --iterations MMA iterations of the Newton engine
(grey, structured), its exact equilibrium and output-displacement gradient (Newton: equilibrium
to 1e-10, tangent solve); then LAMMPS (the run's default preset) at the same design: the
gradient with solver.adjoint = 'tangent' (the exact tangent at LAMMPS's equilibrium) and with
'perturbed' (central differences of two FIRE equilibria at +- 0.1 x the force scale, ftol 0.1 x
the run's). Error: max |g - g_exact| / max |g_exact| over the particles, and over the solid ones
(chi >= 0.5; a void particle's position is held by forces of chi_min^2p k0 only, so a force
tolerance leaves it loose, and its sensitivity carries p / chi). Cost: seconds of the
adjoint alone, and over the seconds of the equilibrium it follows. Writes adjoint.csv to --out.
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from deto_lammps.mechanics.laws import LAW_NAMES
from deto_lammps.optim.goals import goals_of
from deto_lammps.optim.loop import evaluate_all, optimisation_of
from deto_lammps.optim.run import optimize
from deto_lammps.setup.case import load_case
from deto_lammps.setup.problem import build_problem
from deto_lammps.solvers import make_engine


# The measured design is the plain MMA one (the shipped inverter projects its design)
UNPROJECTED = ["optimizer.filter=sensitivity", "optimizer.projection=false"]


def case_for(path, law, a, force, engine, adjoint="tangent", iterations=20):
    sets = [f"solver.engine={engine}", f"solver.adjoint={adjoint}", f"loads.0.force=[{force}, 0.0]",
            f"optimizer.max_iterations={iterations}", "output.pictures=false", "output.zero_one=false",
            f"material.law={law}", *UNPROJECTED]
    if law != "harmonic":
        sets.append(f"material.a={a}")
    return load_case(path, sets)


def gradient(case, chi):
    """The objective's raw gradient (d/dchi, mm) at design chi, and the seconds of equilibrium and adjoint."""
    problem = build_problem(case)
    engines = [make_engine(case, m) for m in problem.models]
    optimisation = optimisation_of(case, problem)
    try:
        t0 = time.perf_counter()
        ev = evaluate_all(problem, engines, chi)
        t1 = time.perf_counter()
        g = optimisation.goals.objective.gradient(problem, optimisation.adjoints or engines, ev)
        t2 = time.perf_counter()
        # a second design next to it: the warm-started cost a run sees every iteration
        chi2 = np.clip(chi * 1.01, case.optimizer.chi_min, 1.0)
        t3 = time.perf_counter()
        ev2 = evaluate_all(problem, engines, chi2)
        t4 = time.perf_counter()
        optimisation.goals.objective.gradient(problem, optimisation.adjoints or engines, ev2)
        t5 = time.perf_counter()
        return g, goals_of(case, problem).objective.value(problem, ev), t4 - t3, t5 - t4, t1 - t0, t2 - t1
    finally:
        for e in engines:
            e.close()
        for adj in optimisation.adjoints or []:
            adj.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default=str(ROOT / "cases" / "inverter.toml"))
    ap.add_argument("--laws", nargs="+", default=LAW_NAMES)
    ap.add_argument("--force", nargs="+", type=float, default=[0.01])
    ap.add_argument("--a", type=float, default=20.0, help="nonlinearity parameter of the nonlinear laws, 1/mm")
    ap.add_argument("--iterations", type=int, default=20)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "adjoint"))
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    print(f"{'law':22s} {'F kN':>6s} {'u_out mm':>11s} {'tangent err':>12s} {'(solid)':>9s} {'perturbed err':>14s} "
          f"{'(solid)':>9s} {'t_tan/t_eq':>10s} {'t_pert/t_eq':>11s}", flush=True)
    for law in args.laws:
        for force in args.force:
            design = optimize(case_for(args.case, law, args.a, force, "newton", iterations=args.iterations))
            chi = design.chi
            exact, u, *_ = gradient(case_for(args.case, law, args.a, force, "newton"), chi)
            scale = float(np.abs(exact).max())
            solid = chi >= 0.5  # void particles' positions are fixed by forces ~ chi_min^2p k0 only
            row = {"law": law, "force": force, "a": args.a if law != "harmonic" else None, "u_out": u}
            for adjoint in ("tangent", "perturbed"):
                g, _, t_eq, t_adj, *_ = gradient(case_for(args.case, law, args.a, force, "lammps", adjoint), chi)
                row[f"{adjoint}_error"] = float(np.abs(g - exact).max()) / scale
                row[f"{adjoint}_error_solid"] = float(np.abs(g - exact)[solid].max()) / float(np.abs(exact[solid]).max())
                row[f"{adjoint}_seconds"] = t_adj
                row[f"{adjoint}_over_equilibrium"] = t_adj / max(t_eq, 1e-9)
            rows.append(row)
            print(f"{law:22s} {force:6g} {u:11.4e} {row['tangent_error']:12.2e} {row['tangent_error_solid']:9.2e} "
                  f"{row['perturbed_error']:14.2e} {row['perturbed_error_solid']:9.2e} "
                  f"{row['tangent_over_equilibrium']:10.2f} {row['perturbed_over_equilibrium']:11.2f}", flush=True)
    with open(out / "adjoint.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print(f"wrote {out / 'adjoint.csv'}")


if __name__ == "__main__":
    main()
