"""One run on 1 and on several MPI ranks, one after the other: peak memory per rank, wall time,
seconds per design iteration and the c history's agreement (issue 22's measure).

    python benchmarks/ranks.py                                   # 201,420 particles, 3 iterations, 1 and 2 ranks (~4 min)
    python benchmarks/ranks.py --nelx 200 --nely 130 --iterations 5
    python benchmarks/ranks.py --several lu                      # 2 ranks with the LU on every rank
    python benchmarks/ranks.py --nelx 300 --nely 200 --iterations 25 --set output.zero_one=false  # chord steps (~3 min)
    python benchmarks/ranks.py --case cases/cantilever3d.toml --nelx 150 --nely 58 --nelz 13 --set output.zero_one=false
    python benchmarks/ranks.py --weak --case cases/simply_supported.toml --iterations 1 --set solver.predictor=false \
        --set output.zero_one=false                              # weak scaling: 2N particles on 2 ranks (nelx 792, nely 509)

``--weak``: the model on R ranks has R times the particles of the first (``nelx``, ``nely`` and
``nelz`` scaled by R^(1/dim), rounded), so that "of 1 rank's" compares the memory per rank of
weak scaling (at most 1.1 x is the aim with the predictor off).

Each run is ``deto run cases/quick.toml`` (or ``--case``) scaled to nelx x nely (x nelz) (default settings otherwise: the
0-1 evaluation included, pictures off; on several ranks ``solver.predictor_solver = --several``,
by default ``auto``), in its own process tree (under ``mpiexec -n RANKS`` for
several ranks). The peak is the largest resident set of any one process (``ru_maxrss`` of the
children: with mpiexec, of the largest rank). "In LAMMPS / predictor / rest" splits the wall time
by summary.json's ``engine_seconds``: ``minimize`` and ``bond_coeff``, the Newton predictor, and
everything else (setup, the loop's numpy work, outputs). Never run two of these side by side: the ranks
share the machine's cores. Writes ranks.csv and prints a Markdown table to paste.
"""

from __future__ import annotations

import argparse
import csv
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def weak_size(args, ranks: int) -> tuple[int, int, int]:
    """nelx, nely, nelz for ``ranks`` ranks: the first's, or with ``--weak`` scaled so that the
    particles grow with the ranks (each of the dim lengths by ranks^(1/dim))."""
    if not args.weak or ranks == args.ranks[0]:
        return args.nelx, args.nely, args.nelz
    scale = (ranks / args.ranks[0]) ** (1.0 / (3 if args.nelz else 2))
    return round(args.nelx * scale), round(args.nely * scale), round(args.nelz * scale) if args.nelz else 0


def run(ranks: int, args, out: Path) -> dict:
    folder = out / f"r{ranks}"
    nelx, nely, nelz = weak_size(args, ranks)
    sets = [f"geometry.nelx={nelx}", f"geometry.nely={nely}",
            *([f"geometry.nelz={nelz}"] if nelz else []),
            f"optimizer.max_iterations={args.iterations}", "output.pictures=false", *args.set]
    if ranks > 1:
        sets.append(f"solver.predictor_solver={args.several}")
    cmd = [sys.executable, "-m", "deto_lammps.cli", "run", str(args.case.resolve()), "--out", str(folder),
           "--overwrite", "--quiet"] + [a for s in sets for a in ("--set", s)]
    if ranks > 1:
        cmd = [str(Path(sys.executable).parent / "mpiexec"), "-n", str(ranks)] + cmd
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss  # this process ran this one run alone
    if done.returncode not in (0, 1):  # 1: not converged within the iterations asked, by design
        raise SystemExit(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr[-2000:]}")
    from deto_lammps.io.history import read_history

    history = read_history(folder / "history.csv")
    summary = json.loads((folder / "summary.json").read_text())
    return {"ranks": ranks, "particles": summary.get("n_particles"), "wall_s": round(wall, 1),
            "peak_gb": round(peak * 1024 / 1e9, 3),
            "iteration_s": [round(float(s), 2) for s in history["seconds"]], "c": [float(c) for c in history["c"]],
            "c_01": summary.get("c_01"), "engine_seconds": summary.get("engine_seconds")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--nelx", type=int, default=560)
    parser.add_argument("--nely", type=int, default=360)
    parser.add_argument("--nelz", type=int, default=0, help="3D cases: elements across z (default: the case's)")
    parser.add_argument("--case", type=Path, default=ROOT / "cases" / "quick.toml")
    parser.add_argument("--iterations", type=int, default=3)
    parser.add_argument("--ranks", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--weak", action="store_true", help="R ranks run R times the first run's particles")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="passed to deto run")
    parser.add_argument("--several", default="auto", choices=["auto", "petsc", "mumps", "lu", "amg"],
                        help="solver.predictor_solver on several ranks (default: auto)")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "ranks")
    parser.add_argument("--one", type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    if args.one:  # a point in a process of its own, so that ru_maxrss is this run's alone
        print(json.dumps(run(args.one, args, args.out)))
        return
    rows = []
    for ranks in args.ranks:  # one after the other: never side by side
        point = [sys.executable, __file__, "--one", str(ranks), "--nelx", str(args.nelx), "--nely", str(args.nely),
                 "--nelz", str(args.nelz), "--case", str(args.case), "--iterations", str(args.iterations),
                 "--out", str(args.out), "--several", args.several, "--ranks", *map(str, args.ranks)]
        point += ["--weak"] if args.weak else []
        point += [a for s in args.set for a in ("--set", s)]
        done = subprocess.run(point, capture_output=True, text=True)
        if done.returncode != 0:
            raise SystemExit(done.stderr[-2000:])
        rows.append(json.loads(done.stdout.strip().splitlines()[-1]))
        print(f"{ranks} rank(s): {rows[-1]['wall_s']} s, peak {rows[-1]['peak_gb']} GB per rank", file=sys.stderr)
    first = rows[0]
    with open(args.out / "ranks.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(first) + ["c_rel_diff"])
        writer.writeheader()
        for row in rows:
            diff = max(abs(a / b - 1.0) for a, b in zip(row["c"], first["c"]))
            writer.writerow(row | {"c_rel_diff": f"{diff:.2g}"})
    print("| ranks | peak per rank | of 1 rank's | wall | of 1 rank's | s per design iteration | in LAMMPS / predictor / rest | c history vs 1 rank |")
    print("|---|---|---|---|---|---|---|---|")
    for row in rows:
        diff = max(abs(a / b - 1.0) for a, b in zip(row["c"], first["c"]))
        spent = row.get("engine_seconds") or {}
        inside, predict = spent.get("minimize", 0.0) + spent.get("bond_coeff", 0.0), spent.get("predict", 0.0)
        shares = f"{inside:.1f} / {predict:.1f} / {row['wall_s'] - inside - predict:.1f} s"
        print(f"| {row['ranks']} | {row['peak_gb']} GB | {row['peak_gb'] / first['peak_gb']:.2f} | {row['wall_s']} s | "
              f"{row['wall_s'] / first['wall_s']:.2f} | {' / '.join(map(str, row['iteration_s']))} | {shares} | {diff:.1g} |")


if __name__ == "__main__":
    main()
