"""An exact DETO loop written from the paper's equations alone: the yardstick of benchmarks/side_by_side.py.

    python benchmarks/reference_loop.py                         # base case, prints c and iterations
    python benchmarks/reference_loop.py --case cases/quick.toml --out /tmp/ref.json

Textbook and independent of the package's loop, solvers, filter and OC: full Newton on the
geometrically nonlinear harmonic network (tangent assembled from COO triplets, ``spsolve``,
backtracking on the total potential, residual <= 1e-10 |F|, or a round-off floor below 1e-6 |F|), warm-started from the last
equilibrium; c = F.u - U (Eq. 9), dc_i = -(p / chi_i) sum_j U_ij (Eq. 13), the sensitivity filter
of Eq. 20 and OC of Eq. 5 by bisection on log(lambda). Only the lattice, supports and loads come
from the package (``resolve_model``), so both sides solve the same model. Harmonic bonds, one
load case, no passive regions. Units: mm, kN, J.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.spatial import cKDTree

ROOT = Path(__file__).resolve().parents[1]


def potential(x, x0, bonds, k, r0, force):
    d = x[bonds[:, 1]] - x[bonds[:, 0]]
    r = np.linalg.norm(d, axis=1)
    delta = r - r0
    e = d / r[:, None]
    t = (k * delta)[:, None] * e
    grad = np.zeros_like(x)
    np.add.at(grad, bonds[:, 1], t)
    np.subtract.at(grad, bonds[:, 0], t)
    grad -= force
    energy = 0.5 * np.sum(k * delta**2) - np.sum(force * (x - x0))
    return energy, grad, e, r, delta


def tangent(x, bonds, k, e, r, delta, free):
    n, dim = x.shape
    ee = np.einsum("mi,mj->mij", e, e)
    block = k[:, None, None] * ee + (k * delta / r)[:, None, None] * (np.eye(dim) - ee)
    i = dim * bonds[:, 0, None] + np.arange(dim)
    j = dim * bonds[:, 1, None] + np.arange(dim)
    rows, cols, vals = [], [], []
    for a, b, s in ((i, i, 1), (j, j, 1), (i, j, -1), (j, i, -1)):
        rows.append(np.repeat(a, dim, axis=1).ravel())
        cols.append(np.tile(b, (1, dim)).ravel())
        vals.append(s * block.reshape(len(k), -1))
    K = sp.coo_matrix((np.concatenate(vals).ravel(), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(n * dim, n * dim)).tocsc()
    return K[free][:, free]


def equilibrium(x, x0, bonds, k, r0, force, free, tol):
    energy, grad, e, r, delta = potential(x, x0, bonds, k, r0, force)
    previous = np.inf
    for _ in range(100):
        res = grad.ravel()[free]
        norm = np.linalg.norm(res)
        # designs with a 1e12 stiffness contrast meet a round-off floor above 1e-10 |F|
        if norm <= tol or (norm > 0.5 * previous and norm <= 1e4 * tol):
            return x, delta
        previous = norm
        du = spla.spsolve(tangent(x, bonds, k, e, r, delta, free), -res, permc_spec="MMD_AT_PLUS_A")
        step = 1.0
        while True:
            trial = x.copy().ravel()
            trial[free] += step * du
            trial = trial.reshape(x.shape)
            out = potential(trial, x0, bonds, k, r0, force)
            if out[0] <= energy or step < 1e-6:
                break
            step /= 2
        x = trial
        energy, grad, e, r, delta = out
    raise RuntimeError("Newton did not converge")


def oc(chi, dc, f, chi_min, move, damping):
    lower = np.maximum(chi_min, chi - move)
    upper = np.minimum(1.0, chi + move)
    drive = np.maximum(-dc, 0.0)
    lo, hi = np.log(drive[drive > 0].min()) - 60, np.log(drive.max()) + 60
    for _ in range(200):  # bisection on log(lambda) to round-off
        mid = 0.5 * (lo + hi)
        new = np.clip(chi * (drive / np.exp(mid)) ** damping, lower, upper)
        if new.sum() > f * len(chi):
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-14:
            break
    return np.clip(chi * (drive / np.exp(0.5 * (lo + hi))) ** damping, lower, upper)


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--case", type=Path, default=ROOT / "cases" / "simply_supported.toml")
    p.add_argument("--out", type=Path, help="write c, iterations, seconds and chi (JSON)")
    args = p.parse_args()
    sys.path.insert(0, str(ROOT))
    from deto_lammps.setup.case import load_case
    from deto_lammps.setup.problem import resolve_model

    case = load_case(args.case)
    model = resolve_model(case)
    opt, mat = case.optimizer, case.material
    t0 = time.perf_counter()
    x0 = model.lattice.positions.copy()
    bonds, r0 = model.lattice.bonds, model.lattice.diameter
    force = model.force
    free = np.flatnonzero(~model.fixed.ravel())
    tol = 1e-10 * np.abs(force).max()
    n = len(x0)
    pairs = cKDTree(x0).query_pairs(opt.rmin, output_type="ndarray")
    w = 1 - np.linalg.norm(x0[pairs[:, 0]] - x0[pairs[:, 1]], axis=1) / opt.rmin
    H = sp.csr_matrix((np.r_[w, w, np.ones(n)], (np.r_[pairs[:, 0], pairs[:, 1], np.arange(n)],
                                                   np.r_[pairs[:, 1], pairs[:, 0], np.arange(n)])), shape=(n, n))
    Hs = np.asarray(H.sum(axis=1)).ravel()
    chi = np.full(n, opt.f)
    x = x0.copy()
    for it in range(1, opt.max_iterations + 1):
        k = mat.k0 * (chi[bonds[:, 0]] * chi[bonds[:, 1]]) ** mat.p
        x, delta = equilibrium(x, x0, bonds, k, r0, force, free, tol)
        energy = 0.5 * k * delta**2
        c = float(np.sum(force * (x - x0)) - energy.sum())
        per_particle = np.bincount(bonds[:, 0], energy, n) + np.bincount(bonds[:, 1], energy, n)
        dc = -mat.p * per_particle / chi
        dc = (H @ (chi * dc)) / (chi * Hs)
        new = oc(chi, dc, opt.f, opt.chi_min, opt.move, opt.damping)
        change = float(np.abs(new - chi).max())
        chi = new
        if change <= opt.tol:
            break
    seconds = time.perf_counter() - t0
    print(f"reference loop: {it} iterations, c {c:.7f} J, {seconds:.1f} s")
    if args.out:
        args.out.write_text(json.dumps({"iterations": it, "c": c, "seconds": seconds, "chi": chi.tolist()}))


if __name__ == "__main__":
    main()
