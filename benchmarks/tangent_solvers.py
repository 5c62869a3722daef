"""The predictor's tangent solvers on one tangent: setup and solve seconds, CG iterations and the
error against the LU, for a uniform and a 0-1 design (``solvers.tangent``).

    python benchmarks/tangent_solvers.py --nelx 300 --nely 100
    mpiexec -n 2 python benchmarks/tangent_solvers.py --nelx 300 --nely 100 --solvers petsc

On several ranks only the distributed solvers (petsc, mumps) run; rank 0 prints.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from deto_lammps.setup.case import case_from_dict
from deto_lammps.setup.problem import resolve_model
from deto_lammps.runtime.comm import world
from deto_lammps.solvers.predictor import NewtonPredictor


def beam(nelx: int, nely: int, nelz: int | None):
    geometry = {"nelx": nelx, "nely": nely} | ({"nelz": nelz, "lattice": "fcc"} if nelz else {})
    return resolve_model(case_from_dict({"name": "bench", "geometry": geometry,
                                         "supports": [{"select": "xmin", "fix": "xyz" if nelz else "xy"}],
                                         "loads": [{"select": "xmax", "force": [0, -1] + ([0] if nelz else [])}]}))


def design(model, kind: str, chi_min: float = 1e-3) -> np.ndarray:
    if kind == "uniform":
        return np.full(model.lattice.n_particles, 0.5)
    x = model.lattice.positions
    solid = (np.sin(x[:, 0] / 6.0) * np.cos(x[:, 1] / 5.0) > -0.3) | (x[:, 1] < 3) | (x[:, 1] > x[:, 1].max() - 3)
    return np.where(solid, 1.0, chi_min)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--nelx", type=int, default=300)
    parser.add_argument("--nely", type=int, default=100)
    parser.add_argument("--nelz", type=int, default=None)
    parser.add_argument("--solvers", default="lu,amg,petsc")
    args = parser.parse_args()
    model = beam(args.nelx, args.nely, args.nelz)
    solvers = [s for s in args.solvers.split(",") if world().Get_size() == 1 or s in ("petsc", "mumps")]
    for kind in ("uniform", "0-1"):
        k = model.bond_stiffness(design(model, kind))
        exact = None
        for name in solvers:
            predictor = NewtonPredictor(model, name)
            x0 = model.lattice.positions
            matrix = predictor.potential.tangent(x0, k)
            rhs = -predictor.potential.gradient(x0, k).ravel()[predictor.free]
            t0 = time.perf_counter()
            solve = predictor.factorize(matrix)
            t1 = time.perf_counter()
            du = solve.solve(rhs)
            t2 = time.perf_counter()
            if name == "lu":
                exact = du
            miss = "" if exact is None else f" error/|du| {np.linalg.norm(du - exact) / np.linalg.norm(exact):.1e}"
            iterations = getattr(solve, "iterations", None)
            if world().Get_rank() == 0:
                print(f"{kind:8s} {name:6s} ranks {world().Get_size()} unknowns {len(rhs):,}: setup {t1 - t0:.2f} s, "
                      f"solve {t2 - t1:.2f} s{'' if not iterations else f', {iterations[0]} iterations'}{miss}",
                      flush=True)


if __name__ == "__main__":
    main()
