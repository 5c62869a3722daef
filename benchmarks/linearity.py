"""Where a nonlinear bond law gives the harmonic answer: the threshold of the run's linearity check.

    python benchmarks/linearity.py                    # quick.toml's beam at 30 x 10 and 60 x 20, ~2 min
    python benchmarks/linearity.py --sizes 135x45 --laws exp-tension-soft morse --a 1 2 5   # base case, ~12 min
    python benchmarks/linearity.py --case cases/cantilever_displacement.toml --sizes case --a 0.3 1 3

Every run is on the exact Newton engine (deterministic: a difference is the law's, not a
minimiser's noise). For each lattice: the harmonic run, then every nonlinear law at each --a
(1/mm). Per run, from its ``law_note`` (``optim.linearity``): the largest a|r - r0| over the solid
bonds (x_solid) and over all bonds (x_all, the note's) and the law's tension deviation at each; the optimum
c against the harmonic run's (|dc|/c); the particles where the 0-1 designs differ (d01); the
seconds in equilibria over harmonic's (time, as noisy as the machine). Also one Newton step's cost
over harmonic's (state, tangent, factorisation, solve). A run that fails (a limit load) prints
why. The last lines, per deviation: the smallest at which |dc|/c exceeded --tol or a 0-1 design
differed by more than 1 %, and the worst |dc|/c and d01 at deviations within
``linearity.THRESHOLD``. Writes linearity.csv to --out.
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

from deto_lammps.mechanics.laws import LAW_NAMES, BondLaw  # noqa: E402
from deto_lammps.optim.linearity import THRESHOLD, deviation  # noqa: E402
from deto_lammps.optim.run import optimize  # noqa: E402
from deto_lammps.setup.case import load_case  # noqa: E402
from deto_lammps.setup.problem import resolve_model  # noqa: E402
from deto_lammps.solvers.assembly import factorize  # noqa: E402
from deto_lammps.solvers.exact import NewtonEngine  # noqa: E402

NONLINEAR = [n for n in LAW_NAMES if n != "harmonic"]


def case_of(path: Path, size: str, law: str, a: float):
    """The case on the Newton engine, resized to ``size`` (NELXxNELY; 'case': as it is)."""
    resize = [] if size == "case" else [f"geometry.nelx={size.split('x')[0]}", f"geometry.nely={size.split('x')[1]}"]
    return load_case(path, ["solver.engine='newton'", "output.progress=false", "optimizer.max_iterations=2000",
                            f"material.law='{law}'", f"material.a={a}", *resize])


def run(path: Path, size: str, law: str, a: float):
    """The optimisation, and the seconds its equilibria took."""
    r = optimize(case_of(path, size, law, a))
    return r, sum(row["minimizer_seconds"] for row in r.history)


def newton_step_seconds(path: Path, size: str, law: str, repeat: int = 30) -> float:
    """Best time of one full Newton step (state, tangent, factorisation, solve) of the uniform
    design chi = f on the lattice, s: what a Newton iteration costs apart from its count."""
    case = case_of(path, size, law, 1.0)
    model = resolve_model(case)
    engine = NewtonEngine(model)
    k = model.bond_stiffness(np.full(model.lattice.n_particles, case.optimizer.f))
    x = model.lattice.positions
    potential = engine.potential
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        state = potential.state(x, k)
        factorize(potential.tangent_of(potential.local(state.geometry))).solve(-state.gradient.ravel()[engine.free])
        best = min(best, time.perf_counter() - t0)
    return best


def _num(value) -> float:
    return np.inf if value is None else value


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--case", type=Path, default=ROOT / "cases" / "quick.toml")
    p.add_argument("--sizes", nargs="+", default=["30x10", "60x20"], help="lattices NELXxNELY, or 'case'")
    p.add_argument("--a", nargs="+", type=float, default=[0.3, 1, 2, 5, 10, 20, 50])
    p.add_argument("--laws", nargs="+", default=NONLINEAR, choices=NONLINEAR)
    p.add_argument("--tol", type=float, default=1e-3, help="the agreement in c the threshold is for")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "linearity")
    args = p.parse_args()
    rows = []
    for size in args.sizes:
        step = {law: newton_step_seconds(args.case, size, law) for law in ["harmonic"] + args.laws}
        print(f"{size}: one Newton step over harmonic's ({1e3 * step['harmonic']:.1f} ms): "
              + ", ".join(f"{law} {step[law] / step['harmonic']:.2f}" for law in args.laws), flush=True)
        ref, ref_seconds = run(args.case, size, "harmonic", 1.0)
        print(f"{size}: harmonic c = {ref.c:.6g} J, {ref.iterations} iterations, N = {len(ref.chi)}, "
              f"equilibria {ref_seconds:.1f} s", flush=True)
        print(f"{'law':21s} {'a':>5s} {'x_solid':>8s} {'dev':>9s} {'x_all':>7s} {'dev_all':>9s} {'|dc|/c':>9s} "
              f"{'d01':>4s} {'its':>4s} {'time':>5s}", flush=True)
        for law in args.laws:
            for a in args.a:
                r, seconds = run(args.case, size, law, a)
                if r.error or not np.isfinite(r.c):
                    print(f"{law:21s} {a:5g} failed: {r.error}"[:160], flush=True)
                    continue
                n = r.law_note
                row = {"size": size, "law": law, "a": a, "x_solid": n["max_a_elongation_solid"],
                       "dev_solid": deviation(BondLaw(law, a), n["max_a_elongation_solid"]),
                       "x_all": n["max_a_elongation"], "dev_all": _num(n["deviation"]),
                       "rel_dc": abs(r.c / ref.c - 1), "rel_dc01": abs(r.c_01 / ref.c_01 - 1) if r.c_01 else np.nan,
                       "d01": int(np.sum(r.chi_01 != ref.chi_01)) if r.chi_01 is not None else -1,
                       "max_dchi": float(np.abs(r.chi - ref.chi).max()), "iterations": r.iterations,
                       "status": r.status, "newton_step_cost": step[law] / step["harmonic"],
                       "equilibria_time": seconds / ref_seconds, "n": len(r.chi)}
                rows.append(row)
                print(f"{law:21s} {a:5g} {row['x_solid']:8.4f} {row['dev_solid']:9.2e} {row['x_all']:7.3f} "
                      f"{row['dev_all']:9.2e} {row['rel_dc']:9.2e} {row['d01']:4d} {r.iterations:4d} "
                      f"{row['equilibria_time']:5.2f}" + ("" if r.status == "converged" else f" {r.status}"),
                      flush=True)
    for key in ("dev_all", "dev_solid"):
        bad = min((r[key] for r in rows if r["rel_dc"] > args.tol), default=np.inf)
        moved = min((r[key] for r in rows if r["d01"] > 0.01 * r["n"]), default=np.inf)
        within = [r for r in rows if r[key] <= THRESHOLD]
        print(f"{key}: |dc|/c first beyond {args.tol:g} at deviation {bad:.3g}, a 0-1 design first > 1 % different "
              f"at {moved:.3g}; at deviation <= {THRESHOLD:g} ({len(within)} runs): |dc|/c <= "
              f"{max((r['rel_dc'] for r in within), default=0):.2e}, 0-1 designs within "
              f"{max((r['d01'] for r in within), default=0)} particles")
    if rows:
        args.out.mkdir(parents=True, exist_ok=True)
        with open(args.out / "linearity.csv", "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
        print(f"wrote {args.out / 'linearity.csv'}")


if __name__ == "__main__":
    main()
