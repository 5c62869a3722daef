"""Peak memory per rank of one-iteration runs, against the estimate that ``deto check`` prints and
that refuses a run that cannot fit (deto_lammps/solvers/memory.py).

    python benchmarks/memory.py --sizes 40000 100000 --dims 2     # the 2D rows (about 10 min)
    python benchmarks/memory.py --sizes 10000 30000 --dims 3      # the 3D rows (the 3D LU: 3.3 GB, 8 min at 3e4)
    python benchmarks/memory.py --sizes 40000 --ranks 1 2
    python benchmarks/memory.py --sizes 1000000 --engines lammps --holds fire   # 1e6 particles, 1.6 GB

Each point is one ``deto run`` of cases/quick.toml (2D, nelx:nely = 3:2) or cases/beam3d.toml
(3D) scaled to about N particles, one design iteration, no pictures and no 0-1 evaluation, in its
own process (under ``mpiexec -n RANKS`` for several ranks). The peak is the largest resident set
of any one process (``ru_maxrss`` of the children: with mpiexec, of the largest rank). Writes
memory.csv in --out with the estimate and the ratio estimate / measured (the estimate must not
fall below the measurement: it is what refuses a run).
"""

from __future__ import annotations

import argparse
import csv
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def shape(n: int, dim: int) -> dict[str, int]:
    if dim == 2:  # hex: about nelx nely particles at 3:2
        nely = max(2, round((n / 1.5) ** 0.5))
        return {"nelx": max(2, round(1.5 * nely)), "nely": nely}
    side = max(2, round((n / 6.0) ** (1 / 3)))  # fcc beam 3:1:2 in nelx:nely:nelz
    return {"nelx": 3 * side, "nely": side, "nelz": 2 * side}


def measure(n: int, dim: int, engine: str, holds: str, ranks: int, out: Path) -> dict:
    from deto_lammps.solvers import memory
    from deto_lammps.setup.case import load_case

    case_file = ROOT / "cases" / ("quick.toml" if dim == 2 else "beam3d.toml")
    sets = {f"geometry.{k}": v for k, v in shape(n, dim).items()}
    sets.update({"solver.engine": engine, "optimizer.max_iterations": 1, "output.pictures": "false",
                 "output.zero_one": "false", "output.dump_every": 0})
    if engine == "lammps":  # what the predictor holds: an LU, a multigrid hierarchy, or nothing (FIRE alone)
        sets.update({"solver.predictor": "false"} if holds == "fire" else {"solver.predictor_solver": holds})
    args = [a for k, v in sets.items() for a in ("--set", f"{k}={v}")]
    case = load_case(case_file, [f"{k}={v}" for k, v in sets.items()])
    size = memory.size_of(case.geometry)
    folder = out / f"{dim}d_{engine}_{holds}_{size.n_particles}_r{ranks}"
    cmd = [sys.executable, "-m", "deto_lammps.cli", "run", str(case_file), "--out", str(folder), "--overwrite",
           "--quiet"] + args
    if ranks > 1:
        cmd = [str(Path(sys.executable).parent / "mpiexec"), "-n", str(ranks)] + cmd
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    wall = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024.0
    if peak <= before * 1024.0:
        peak = float("nan")  # a smaller run after a larger one: ru_maxrss keeps the largest (run sizes ascending)
    estimate = memory.peak_bytes_per_rank(size, engine, holds)
    row = {"dim": dim, "engine": engine, "holds": holds if engine == "lammps" else "lu", "ranks": ranks,
           "n_particles": size.n_particles, "n_bonds": size.n_bonds, "exit": done.returncode,
           "peak_mb_per_rank": round(peak / 1e6, 1), "estimate_mb": round(estimate / 1e6, 1),
           "estimate_over_measured": round(estimate / peak, 3), "wall_s": round(wall, 1)}
    print(", ".join(f"{k} {v}" for k, v in row.items()), flush=True)
    return row


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    parser.add_argument("--sizes", type=int, nargs="+", default=[40000, 100000, 200000],
                        help="particle counts (about; ascending: the OS reports the largest peak so far)")
    parser.add_argument("--dims", type=int, nargs="+", default=[2, 3], choices=[2, 3])
    parser.add_argument("--engines", nargs="+", default=["lammps", "newton"], choices=["lammps", "newton"])
    parser.add_argument("--holds", nargs="+", default=["lu", "amg", "fire"], choices=["lu", "amg", "fire"],
                        help="what the lammps engine's predictor solves with: lu, amg (solver.predictor_solver), "
                        "or fire (solver.predictor = false)")
    parser.add_argument("--ranks", type=int, nargs="+", default=[1])
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "memory")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    # ru_maxrss of the children only grows: every configuration runs its sizes ascending in a fresh process
    for dim in args.dims:
        for engine in args.engines:
            for holds in (args.holds if engine == "lammps" else ["lu"]):
                for ranks in args.ranks:
                    point = [sys.executable, __file__, "--one", str(dim), engine, holds, str(ranks), str(args.out)]
                    for n in sorted(args.sizes):
                        done = subprocess.run(point + [str(n)], capture_output=True, text=True)
                        print(done.stdout.strip() or done.stderr[-2000:], flush=True)
                        if done.returncode == 0:
                            rows.append(dict(x.split(" ", 1) for x in done.stdout.strip().split(", ")))
    with open(args.out / "memory.csv", "w", newline="") as fh:
        if rows:
            writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
    print(f"wrote {args.out / 'memory.csv'}")
    return 0


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--one":  # one point, in a process of its own
        dim, engine, holds, ranks, out, n = sys.argv[2:8]
        measure(int(n), int(dim), engine, holds, int(ranks), Path(out))
        sys.exit(0)
    sys.exit(main())
