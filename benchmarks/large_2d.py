"""Whole optimisations of the base case scaled up to 1e5 particles, on MPI ranks.

    python benchmarks/large_2d.py                          # N ~ 700 .. 1e5 on 2 ranks (about an hour here)
    python benchmarks/large_2d.py --nelx 45 135 --ranks 1  # a quick look

The simply supported beam of cases/simply_supported.toml (3:1, hinge and roller, 1 kN at the
top middle) at nelx x nelx/3 particles, with the filter radius scaled with the beam (rmin =
1.5 mm x nelx / 135, at least the base case's 1.5 mm), so that the larger sizes converge to the
same topology and the FIRE steps
per equilibrium measure the cost of the method, not of a finer design. Each size is one
``deto run`` (under ``mpiexec -n RANKS``): its history gives the FIRE steps of every
equilibrium, the time in the engine (predictor, coefficients, ``minimize``) and the whole iteration. Finished sizes are kept
(re-runs resume). Writes large_2d.csv, large_2d.json and large_2d.png in --out with the fitted
exponents of FIRE steps per equilibrium and design iterations against N.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

BASE_NELX, BASE_RMIN = 135, 1.5
ENDED = ("converged", "max_iterations")


def run_size(nelx: int, ranks: int, out: Path, extra: list[str]) -> Path:
    folder = out / f"nelx{nelx}_ranks{ranks}"
    if (folder / "summary.json").exists() and json.loads((folder / "summary.json").read_text())["status"] in ENDED:
        return folder  # a run that ended (converged or at the cap) is kept: never overwrite hours of work
    nely = round(nelx / 3)
    sets = [f"geometry.nelx={nelx}", f"geometry.nely={nely}", f"optimizer.rmin={max(BASE_RMIN, BASE_RMIN * nelx / BASE_NELX)!r}",
            "optimizer.max_iterations=3000", "output.dump_every=0", *extra]
    cmd = [sys.executable, "-m", "deto_lammps.cli", "run", str(ROOT / "cases" / "simply_supported.toml"),
           "--out", str(folder), "--overwrite"]
    for s in sets:
        cmd += ["--set", s]
    if ranks > 1:
        cmd = [str(Path(sys.executable).parent / "mpiexec"), "-n", str(ranks)] + cmd
    t = time.perf_counter()
    log = out / f"nelx{nelx}_ranks{ranks}.log"
    with open(log, "w") as fh:
        proc = subprocess.run(cmd, stdout=fh, stderr=subprocess.STDOUT, env={**os.environ, "OMP_NUM_THREADS": "1"})
    print(f"nelx {nelx} on {ranks} rank(s): exit {proc.returncode} after {time.perf_counter() - t:.0f} s (log {log})",
          flush=True)
    return folder


def measure(folder: Path, nelx: int, ranks: int) -> dict:
    summary = json.loads((folder / "summary.json").read_text())
    with open(folder / "history.csv") as fh:
        rows = list(csv.DictReader(fh))
    steps = np.array([int(r["minimizer_iterations"]) for r in rows])
    inside = np.array([float(r["minimizer_seconds"]) for r in rows])
    whole = np.array([float(r["seconds"]) for r in rows])
    return {
        "nelx": nelx, "nely": round(nelx / 3), "ranks": ranks, "n_particles": summary["n_particles"],
        "n_bonds": summary["n_bonds"], "status": summary["status"], "converged": summary["converged"],
        "iterations": summary["iterations"], "c": summary["c"], "c_01": summary.get("c_01"),
        "wall_s": summary["wall_seconds"], "fire_steps": int(steps.sum()), "cold_steps": int(steps[0]),
        "warm_steps_mean": float(steps[1:].mean()) if len(steps) > 1 else float("nan"),
        "warm_steps_median": float(np.median(steps[1:])) if len(steps) > 1 else float("nan"),
        "iterations_s": float(whole.sum()), "minimize_s": float(inside.sum()),
        "outside_engine_share": float(1 - inside.sum() / whole.sum()),
        "engine_s_per_iteration": float(inside.mean()),
        "loop_s_per_iteration": float(whole.mean()),
    }


def fit(n, y) -> float:
    n, y = np.asarray(n, float), np.asarray(y, float)
    ok = np.isfinite(y) & (y > 0)
    return float(np.polyfit(np.log(n[ok]), np.log(y[ok]), 1)[0]) if ok.sum() >= 2 else float("nan")


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--nelx", type=int, nargs="*", default=[45, 135, 270, 548])
    p.add_argument("--ranks", type=int, default=2)
    p.add_argument("--set", dest="overrides", action="append", default=[], help="more case overrides, e.g. solver.ftol=1e-4")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "large_2d")
    p.add_argument("--plot-only", action="store_true", help="redraw large_2d.png from large_2d.json in --out")
    args = p.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    if args.plot_only:
        plot(json.loads((args.out / "large_2d.json").read_text())["rows"], args.out, args.ranks)
        return
    rows = []
    for nelx in args.nelx:
        folder = run_size(nelx, args.ranks, args.out, args.overrides)
        if not (folder / "summary.json").exists():
            print(f"nelx {nelx}: no summary (see the log)")
            continue
        r = measure(folder, nelx, args.ranks)
        rows.append(r)
        print(f"N {r['n_particles']:7d}: {r['iterations']} iterations ({r['status']}), c = {r['c']:.7g} J, "
              f"{r['wall_s']:.0f} s, cold {r['cold_steps']} FIRE steps, warm mean {r['warm_steps_mean']:.0f}, "
              f"{r['loop_s_per_iteration']:.3f} s per iteration, outside the engine {100 * r['outside_engine_share']:.1f} %", flush=True)
    if not rows:
        return
    with open(args.out / "large_2d.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    n = [r["n_particles"] for r in rows]
    fits = {"warm_steps_mean_vs_N": fit(n, [r["warm_steps_mean"] for r in rows]),
            "cold_steps_vs_N": fit(n, [r["cold_steps"] for r in rows]),
            "iterations_vs_N": fit(n, [r["iterations"] for r in rows]),
            "fire_steps_total_vs_N": fit(n, [r["fire_steps"] for r in rows]),
            "wall_vs_N": fit(n, [r["wall_s"] for r in rows])}
    (args.out / "large_2d.json").write_text(json.dumps({"rows": rows, "exponents": fits}, indent=1))
    print("exponents against N: " + ", ".join(f"{k} {v:.2f}" for k, v in fits.items()))
    plot(rows, args.out, args.ranks)


def plot(rows: list[dict], out: Path, ranks: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = [r["n_particles"] for r in rows]
    per_iteration = [r["iterations_s"] / r["iterations"] for r in rows]
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for key, label, mark in (("warm_steps_mean", "FIRE steps per equilibrium (mean)", "o-"),
                             ("iterations", "design iterations", "s-")):
        ax[0].loglog(n, [r[key] for r in rows], mark, label=f"{label}, N^{fit(n, [r[key] for r in rows]):.2f}")
    ax[0].set_xlabel("particles N")
    ax[0].legend()
    ax[1].loglog(n, [r["wall_s"] for r in rows], "o-", label=f"wall time (s), N^{fit(n, [r['wall_s'] for r in rows]):.2f}")
    ax[1].loglog(n, per_iteration, "s-", label=f"s per design iteration, N^{fit(n, per_iteration):.2f}")
    ax[1].set_xlabel("particles N")
    ax[1].legend()
    ax[1].set_title(f"base case scaled, {ranks} MPI rank(s)")
    fig.tight_layout()
    fig.savefig(out / "large_2d.png", dpi=120)


if __name__ == "__main__":
    main()
