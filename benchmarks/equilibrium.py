"""Cost and error of one equilibrium: LAMMPS FIRE and CG, ftol 1e-3 .. 1e-9, cold and warm start.

    python benchmarks/equilibrium.py                 # 135 x 45 base case (a few minutes)
    python benchmarks/equilibrium.py --case cases/quick.toml --out /tmp/eq

Designs: the uniform start (chi = f), a mid-run design (iteration 30) and the converged one,
taken from an exact (Newton) optimisation run in-process. Warm starts begin at the exact
equilibrium of the previous design iteration, as inside a DETO run; cold starts at the
undeformed lattice. Errors are against the Newton equilibrium of the same design:
max |u - u_exact| / max |u_exact| over the solid particles (chi >= 0.5; void ones, held by
chi_min^2p k0 bonds, sit anywhere within the force tolerance) and |c / c_exact - 1|.
Minimisations are capped at --max-steps FIRE/CG steps (reported as not converged).
The designs are cached in OUT/designs.npz. Writes equilibrium.csv / .png.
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

from deto_lammps.optim.loop import evaluate
from deto_lammps.optim.run import optimize  # noqa: E402
from deto_lammps.setup.case import load_case  # noqa: E402
from deto_lammps.setup.problem import resolve_model  # noqa: E402
from deto_lammps.solvers import EquilibriumError  # noqa: E402
from deto_lammps.solvers.exact import NewtonEngine  # noqa: E402
from deto_lammps.solvers.lammps.engine import LammpsEngine  # noqa: E402

FTOLS = [1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9]


def plot(rows, designs, out, title):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(designs), figsize=(5 * len(designs), 4.4), dpi=110, sharey=True)
    for ax, design in zip(np.atleast_1d(axes), designs):
        for j, (style, start) in enumerate([(s, st) for s in ("fire", "cg") for st in ("cold", "warm")]):
            sel = [r for r in rows if r["design"] == design and r["min_style"] == style and r["start"] == start
                   and str(r["converged"]) == "True"]
            if not sel:
                continue
            ax.plot([float(r["seconds"]) for r in sel], [max(float(r["c_rel_err"]), 1e-16) for r in sel], "o-",
                    color=f"C{j}", label=f"{style} {start}: c")
            ax.plot([float(r["seconds"]) for r in sel], [max(float(r["u_rel_err"]), 1e-16) for r in sel], "x:",
                    color=f"C{j}", label=f"{style} {start}: max u (solid)")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(f"{design} design")
        ax.set_xlabel("seconds per equilibrium")
    np.atleast_1d(axes)[0].set_ylabel("relative error against Newton")
    handles = {}
    for ax in np.atleast_1d(axes):
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    fig.legend(list(handles.values()), list(handles), loc="lower center", ncol=4, fontsize=8)
    fig.suptitle(f"{title}: one equilibrium, ftol 1e-3 (left) .. 1e-9 (right); unconverged cells omitted")
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    fig.savefig(Path(out) / "equilibrium.png")


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--case", type=Path, default=ROOT / "cases" / "simply_supported.toml")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "equilibrium")
    p.add_argument("--mid", type=int, default=30, help="design iteration of the mid-run design")
    p.add_argument("--max-steps", type=int, default=200_000)
    p.add_argument("--plot-only", action="store_true", help="redraw equilibrium.png from OUT/equilibrium.csv")
    args = p.parse_args()
    if args.plot_only:
        with open(args.out / "equilibrium.csv") as fh:
            rows = list(csv.DictReader(fh))
        plot(rows, list(dict.fromkeys(r["design"] for r in rows)), args.out, args.case.stem)
        return
    args.out.mkdir(parents=True, exist_ok=True)
    case = load_case(args.case, ["solver.engine=newton", "output.zero_one=false"])
    model = resolve_model(case)

    cache = args.out / "designs.npz"
    if cache.exists():
        z = np.load(cache)
        designs = {"uniform": (None, z["uniform"]), "mid-run": (z["mid_prev_x"], z["mid_chi"]),
                   "converged": (z["conv_prev_x"], z["conv_chi"])}
    else:
        designs, last = {}, {}

        def keep(row, chi, eq):
            it = row["iteration"]
            if it == 1:
                designs["uniform"] = (None, chi.copy())
            if it in (args.mid - 1, args.mid):
                last[it] = (chi.copy(), eq.positions.copy())
            last["prev"], last["cur"] = last.get("cur"), (chi.copy(), eq.positions.copy())

        t = time.perf_counter()
        optimize(case, callback=keep)
        print(f"reference optimisation (newton): {time.perf_counter() - t:.0f} s", flush=True)
        designs["mid-run"] = (last[args.mid - 1][1], last[args.mid][0])
        designs["converged"] = (last["prev"][1], last["cur"][0])
        np.savez(cache, uniform=designs["uniform"][1], mid_prev_x=designs["mid-run"][0], mid_chi=designs["mid-run"][1],
                 conv_prev_x=designs["converged"][0], conv_chi=designs["converged"][1])

    rows = []
    newton = NewtonEngine(model, warm_start=False)
    for design, (warm_positions, chi) in designs.items():
        eq_ref, _, c_ref = evaluate(model, newton, chi)
        u_ref = eq_ref.positions - model.lattice.positions
        for min_style in ("fire", "cg"):
            for start in ("cold", "warm"):
                if start == "warm" and warm_positions is None:
                    continue
                for ftol in FTOLS:
                    engine = LammpsEngine(model, min_style=min_style, ftol=ftol, max_iterations=args.max_steps)
                    try:
                        if start == "warm":
                            engine.set_positions(warm_positions)
                        t0 = time.perf_counter()
                        try:
                            eq, _, c = evaluate(model, engine, chi)
                            ok = True
                        except EquilibriumError as err:
                            ok, c, eq = False, np.nan, None
                            print(f"  {design} {min_style} {start} {ftol:g}: {err}")
                        seconds = time.perf_counter() - t0
                    finally:
                        engine.close()
                    solid = chi >= 0.5
                    u_err = np.nan if eq is None else np.abs(eq.positions - model.lattice.positions - u_ref)[solid].max()
                    row = {
                        "design": design, "min_style": min_style, "start": start, "ftol": ftol, "converged": ok,
                        "iterations": eq.iterations if eq else "", "seconds": seconds,
                        "u_rel_err": u_err / np.abs(u_ref[chi >= 0.5]).max(), "c_rel_err": abs(c / c_ref - 1),
                    }
                    rows.append(row)
                    print(f"{design:9s} {min_style:4s} {start:4s} ftol {ftol:.0e}: it {row['iterations']!s:>7s} "
                          f"{seconds:7.3f} s  u err {row['u_rel_err']:.2e}  c err {row['c_rel_err']:.2e}", flush=True)

    with open(args.out / "equilibrium.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: f"{v:.6g}" if isinstance(v, float) else v for k, v in r.items()})

    plot(rows, list(designs), args.out, args.case.stem)
    print(args.out / "equilibrium.csv")


if __name__ == "__main__":
    main()
