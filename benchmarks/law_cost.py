"""Cost of one FIRE step for every bond law's LAMMPS route, against LAMMPS' own harmonic, in one run.

    python benchmarks/law_cost.py                     # base case lattice 135 x 45 (17,800 bonds)
    python benchmarks/law_cost.py --case cases/quick.toml --steps 20000

Each route minimises the same design (uniform chi = f, a = --a, the case's load scaled to
--load kN so no law saturates) for exactly --steps FIRE steps (ftol 0: no early stop), from the
same start, --repeat times; the best time per step is kept. Also: parsing every bond
coefficient once (the first iteration's include file). Routes: LAMMPS' harmonic and morse,
and bond_style deto (the plugin) for every law, harmonic and morse included (the plugin's own
overhead). Writes law_cost.csv.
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

from deto_lammps.mechanics.laws import LAW_NAMES  # noqa: E402
from deto_lammps.setup.case import load_case  # noqa: E402
from deto_lammps.setup.problem import resolve_model  # noqa: E402
from deto_lammps.solvers.lammps.engine import LammpsEngine  # noqa: E402


def time_route(case_path, law, a, load, steps, repeat, prefer_plugin):
    case = load_case(case_path, [f"material.law={law}", f"material.a={a}", f"loads.0.force=[0,{-load}]"])
    model = resolve_model(case)
    engine = LammpsEngine(model, ftol=1e-12, max_iterations=steps, prefer_plugin=prefer_plugin)
    try:
        k = model.bond_stiffness(np.full(model.lattice.n_particles, case.optimizer.f))
        t0 = time.perf_counter()
        engine.session.send_bond_stiffness(k)
        coeff_seconds = time.perf_counter() - t0
        engine.session.command("timestep 0.02")
        best = np.inf
        for _ in range(repeat):
            engine._place(model.lattice.positions)
            step0 = int(engine.session.thermo("step"))
            t0 = time.perf_counter()
            engine.session.command(f"minimize 0.0 0.0 {steps} {10 * steps}")
            seconds = time.perf_counter() - t0
            done = int(engine.session.thermo("step")) - step0
            best = min(best, seconds / done)
        return {"law": law, "route": engine.route.bond_style.split()[0], "plugin": engine.route.plugin,
                "bonds": model.lattice.n_bonds, "steps": done, "us_per_step": 1e6 * best,
                "coeff_parse_ms": 1e3 * coeff_seconds}
    finally:
        engine.close()


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--case", type=Path, default=ROOT / "cases" / "simply_supported.toml")
    p.add_argument("--a", type=float, default=10.0)
    p.add_argument("--load", type=float, default=0.1)
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "law_cost")
    args = p.parse_args()
    rows = [time_route(args.case, law, args.a, args.load, args.steps, args.repeat, False)
            for law in ("harmonic", "morse")]
    rows += [time_route(args.case, law, args.a, args.load, args.steps, args.repeat, True) for law in LAW_NAMES]
    base = rows[0]["us_per_step"]
    for r in rows:
        r["vs_lammps_harmonic"] = r["us_per_step"] / base
        print(f"{r['law']:22s} {('bond_style ' + r['route']):22s} {r['us_per_step']:8.1f} us/step  "
              f"x{r['vs_lammps_harmonic']:.2f}  coefficients {r['coeff_parse_ms']:.1f} ms", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "law_cost.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    print(f"wrote {args.out / 'law_cost.csv'}")


if __name__ == "__main__":
    main()
