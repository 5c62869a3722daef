"""Scaling with the number of particles N: setup, per-iteration work outside LAMMPS, LAMMPS
cost per FIRE step, and peak memory, serial and on 2 MPI ranks.

    python benchmarks/scaling.py                     # 2D, N ~ 1e3 .. 1e6 (about 15 minutes)
    python benchmarks/scaling.py --nelx 55 173 --ranks 1
    python benchmarks/scaling.py --lattice fcc       # 3D cantilevers 3:1:1, N ~ 1e3 .. 2e5 (results/scaling_fcc)

Each size runs in its own process (peak memory per process, as the OS reports it). A design
iteration costs ``fire_step_seconds * FIRE steps + outside_seconds``; the FIRE step count of a
converged equilibrium depends on the design and tolerance (benchmarks/equilibrium.py), so it
is measured here at a fixed 200 steps. Writes scaling.csv and scaling.png with the fitted
exponents of time against N.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

FIRE_STEPS = 200


def _case(nelx: int, lattice: str):
    from deto_lammps.setup.case import case_from_dict

    if lattice == "fcc":  # a 3:1:1 cantilever: clamped x-min face, line load on the bottom edge at x-max
        nely, nelz = max(2, round(nelx / (3 * 0.866))), max(2, round(nelx / (3 * 0.8165)))
        return case_from_dict({
            "geometry": {"lattice": "fcc", "nelx": nelx, "nely": nely, "nelz": nelz},
            "supports": [{"select": "xmin", "fix": "xyz"}],
            "loads": [{"select": "xmax-ymin", "force": [0.0, -0.1, 0.0]}],
        }), nely, nelz
    nely = max(3, nelx // 3) | 1
    return case_from_dict({
        "geometry": {"nelx": nelx, "nely": nely},
        "supports": [{"select": "bottom-left", "fix": "xy"}, {"select": "bottom-right", "fix": "y"}],
        "loads": [{"select": "top-middle", "force": [0.0, -1.0]}],
    }), nely, 1


def one_point(nelx: int, lattice: str = "hex") -> dict:
    from deto_lammps.optim.filters import SensitivityFilter
    from deto_lammps.optim.loop import inverted_solid_triangles
    from deto_lammps.optim.objective import bond_energy, complementary_energy, sensitivity
    from deto_lammps.optim.oc import oc_update
    from deto_lammps.setup.problem import resolve_model
    from deto_lammps.solvers.lammps.engine import LammpsEngine
    from deto_lammps.runtime.comm import world

    case, nely, nelz = _case(nelx, lattice)
    t0 = time.perf_counter()
    model = resolve_model(case)
    filt = SensitivityFilter(model.lattice, case.filter_radius)
    model.lattice.simplices  # the inside-out check's triangles or tetrahedra, built once
    t1 = time.perf_counter()
    engine = LammpsEngine(model, ftol=1e-30, max_iterations=FIRE_STEPS)  # runs exactly FIRE_STEPS
    t2 = time.perf_counter()
    rng = np.random.default_rng(1)
    chi = np.clip(rng.normal(0.6, 0.2, model.lattice.n_particles), 1e-3, 1)
    k = model.bond_stiffness(chi)
    try:
        engine.solve(k)
    except Exception:
        pass  # the tolerance is unreachable on purpose: we time a fixed number of steps
    steps = int(engine.session.thermo("step"))  # FIRE_STEPS, times 3 with the engine's dt-halving retries
    fire = engine.timings["minimize"] / steps
    send = engine.timings["bond_coeff"]
    # the same at 5x the steps, one minimize each: the slope is the cost of a step, the rest the
    # setup of one minimize (neighbour and bond lists, and an init over every bond type on every rank)
    engine.dt = engine.last_dt  # a fixed time step: no dt-halving retries
    timed = []
    for n_steps in (FIRE_STEPS, 5 * FIRE_STEPS):
        engine.max_iterations = n_steps
        before, step_before = engine.timings["minimize"], int(engine.session.thermo("step"))
        try:
            engine.equilibrium_from(None, k, 1.0)
        except Exception:
            pass
        timed.append((int(engine.session.thermo("step")) - step_before, engine.timings["minimize"] - before))
    (s1, t1_), (s2, t2_) = timed
    fire_slope = (t2_ - t1_) / (s2 - s1)
    minimize_setup = t1_ - fire_slope * s1
    positions = engine._positions()
    t3 = time.perf_counter()
    positions = engine._positions()
    gather = time.perf_counter() - t3
    # the loop's own numpy work on this state
    t4 = time.perf_counter()
    bonds = model.lattice.bonds
    elong = np.linalg.norm(positions[bonds[:, 1]] - positions[bonds[:, 0]], axis=1) - model.lattice.diameter
    energy = bond_energy(k, elong)
    complementary_energy(model.force, positions - model.lattice.positions, energy)
    dc = filt(chi, sensitivity(chi, bonds, energy, model.p))
    oc_update(chi, dc, 0.6, 1e-3, 0.2, 0.5)
    inverted_solid_triangles(model.lattice, chi, positions)
    numpy_loop = time.perf_counter() - t4
    engine.close()
    return {
        "rank": world().Get_rank(), "lattice": lattice, "nelx": nelx, "nely": nely, "nelz": nelz,
        "n_particles": model.lattice.n_particles,
        "n_bonds": model.lattice.n_bonds,
        "setup_model_filter_s": t1 - t0, "setup_lammps_s": t2 - t1,
        "fire_steps_timed": steps, "fire_step_s": fire, "fire_step_slope_s": fire_slope,
        "minimize_setup_s": minimize_setup, "bond_coeff_s": send, "gather_s": gather, "numpy_loop_s": numpy_loop,
        "outside_s": send + gather + numpy_loop,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }


def fit(n, t):
    n, t = np.asarray(n, float), np.asarray(t, float)
    ok = (n >= 5e3) & (t > 0)
    if ok.sum() < 2:
        return float("nan")
    return float(np.polyfit(np.log(n[ok]), np.log(t[ok]), 1)[0])


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--lattice", choices=["hex", "fcc"], default="hex")
    p.add_argument("--nelx", type=int, nargs="*", help="sizes (default: N ~ 1e3 .. 1e6 in 2D, 1e3 .. 2e5 in 3D)")
    p.add_argument("--ranks", type=int, nargs="*", default=[1, 2])
    p.add_argument("--out", type=Path, help="default benchmarks/results/scaling (fcc: scaling_fcc)")
    p.add_argument("--point", type=int, help=argparse.SUPPRESS)
    p.add_argument("--result", type=Path, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.nelx is None:
        args.nelx = [55, 100, 173, 316, 548, 1000, 1732] if args.lattice == "hex" else [19, 28, 41, 60, 88, 110]
    if args.out is None:
        args.out = ROOT / "benchmarks" / "results" / ("scaling" if args.lattice == "hex" else "scaling_fcc")
    if args.point:
        result = one_point(args.point, args.lattice)
        (args.result.parent / f"{args.result.name}.rank{result['rank']}.json").write_text(json.dumps(result))
        return
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    mpiexec = Path(sys.executable).parent / "mpiexec"
    points = args.out / "points"
    points.mkdir(exist_ok=True)
    for ranks in args.ranks:
        for nelx in args.nelx:
            stem = points / f"ranks{ranks}_nelx{nelx}"
            t = time.perf_counter()
            if not Path(f"{stem}.rank0.json").exists():  # finished points are kept: re-runs resume
                cmd = [sys.executable, __file__, "--point", str(nelx), "--result", str(stem), "--lattice", args.lattice]
                if ranks > 1:
                    cmd = [str(mpiexec), "-n", str(ranks)] + cmd
                proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
            else:
                proc = subprocess.CompletedProcess([], 0, "", "")
            results = [json.loads(Path(f).read_text()) for f in sorted(points.glob(f"{stem.name}.rank*.json"))]
            if not results:
                print(f"nelx {nelx} ranks {ranks}: failed\n{proc.stderr[-2000:]}")
                continue
            r = next(x for x in results if x["rank"] == 0)
            r["ranks"] = ranks
            r["peak_rss_mb_all_ranks"] = sum(x["peak_rss_mb"] for x in results)
            r["wall_s"] = r.get("wall_s", time.perf_counter() - t)
            rows.append(r)
            print(f"ranks {ranks} N {r['n_particles']:8d}: FIRE step {1e3 * r['fire_step_s']:8.3f} ms (slope "
                  f"{1e3 * r.get('fire_step_slope_s', float('nan')):.3f} ms, minimize setup "
                  f"{r.get('minimize_setup_s', float('nan')):.3f} s), outside "
                  f"{1e3 * r['outside_s']:8.1f} ms/iteration, setup {r['setup_model_filter_s'] + r['setup_lammps_s']:6.2f}"
                  f" s, peak {r['peak_rss_mb_all_ranks']:7.0f} MB", flush=True)
    with open(args.out / "scaling.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 5), dpi=120)
    for ranks, marker in zip(sorted(set(r["ranks"] for r in rows)), "os^"):
        sel = [r for r in rows if r["ranks"] == ranks]
        n = [r["n_particles"] for r in sel]
        for key, color, label in (("fire_step_s", "C0", "LAMMPS FIRE step"),
                                  ("outside_s", "C1", "per iteration outside LAMMPS"),
                                  ("setup_model_filter_s", "C2", "setup: lattice + filter")):
            t = [r[key] for r in sel]
            ax.loglog(n, t, marker + ("-" if ranks == 1 else "--"), color=color,
                      label=f"{label}, {ranks} rank{'s' if ranks > 1 else ''} (slope {fit(n, t):.2f})")
    ax.set_xlabel("particles N")
    ax.set_ylabel("seconds")
    ax.legend(fontsize=7)
    ax.set_title(f"scaling with N, {'2D hex' if args.lattice == 'hex' else '3D fcc'} (fitted exponents for N >= 5e3)")
    fig.tight_layout()
    fig.savefig(args.out / "scaling.png")
    for ranks in sorted(set(r["ranks"] for r in rows)):
        sel = [r for r in rows if r["ranks"] == ranks]
        n = [r["n_particles"] for r in sel]
        print(f"ranks {ranks}: exponents FIRE step {fit(n, [r['fire_step_s'] for r in sel]):.2f}, outside "
              f"{fit(n, [r['outside_s'] for r in sel]):.2f}, setup {fit(n, [r['setup_model_filter_s'] for r in sel]):.2f}, "
              f"memory {fit(n, [r['peak_rss_mb_all_ranks'] for r in sel]):.2f}")
    print(args.out / "scaling.csv")


if __name__ == "__main__":
    main()
