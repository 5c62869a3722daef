"""A start for FIRE from Newton steps: the predictor of far-from-equilibrium solves.

FIRE carries a disturbance across the lattice at about one bond per few steps, so an
equilibrium far from its start (the first, cold one: 1e4-1e5 steps on a large model; the
early design iterations, where every chi moves by the move limit) costs steps in proportion to
the model's size. A Newton step, K du = -dPi/dx with K the tangent stiffness of the harmonic
network at the current positions (k e e^T + (k delta / r)(I - e e^T) per bond, or its axial
part alone where the whole is not positive definite), lands on the equilibrium up to the
geometric nonlinearity; from rest the first step is exactly the linear solution, and the next
ones converge quadratically. The LAMMPS engine takes up to PREDICTOR_STEPS of them, until the
residual is within a few force tolerances, and FIRE settles the rest. Each step is one sparse
factorisation (SuperLU), replicated on every MPI rank: its cost against FIRE's is measured in
benchmarks/large_2d.py and docs/performance.md. Lengths mm, forces kN, stiffness kN/mm.
"""

from __future__ import annotations

import numpy as np

from deto_lammps.mechanics.model import Model
from deto_lammps.mechanics.network import bond_vectors, gradient, lengths
from deto_lammps.solvers.assembly import StiffnessAssembler, factorize, free_dofs

PREDICTOR_STEPS = 3  # Newton steps at most: from a linear start, quadratic convergence needs two


class NewtonPredictor:
    """``predict(x, k, load)``: positions one linear step from ``x`` (N, dim) towards equilibrium
    under ``load`` x the dead loads, or None when the step would not lower the total potential."""

    def __init__(self, model: Model):
        self.model = model
        self.free = free_dofs(model)
        self.assembler = StiffnessAssembler(model, self.free)
        self.solves = 0

    def _potential(self, x: np.ndarray, k: np.ndarray, load: float):
        """Total potential (J), its gradient (N, dim) and the bond geometry at positions x."""
        model = self.model
        bonds = model.lattice.bonds
        d = bond_vectors(x, bonds)
        r = lengths(d)
        elongation = r - model.lattice.diameter
        e = d / r[:, None]
        te = model.bond_tension(k, elongation)[:, None] * e
        n = model.lattice.n_particles
        grad = gradient(bonds, te, n) - load * model.force
        u = x - model.lattice.positions
        energy = float(np.sum(model.bond_energy(k, elongation))) - load * float(np.sum(model.force * u))
        return energy, grad, e, r, elongation

    def predict(self, x: np.ndarray, k: np.ndarray, load: float, target: float = 0.0,
                max_steps: int = PREDICTOR_STEPS) -> np.ndarray | None:
        """Up to ``max_steps`` Newton steps from ``x``, until the force residual is <= ``target`` (kN)."""
        best = None
        energy, grad, e, r, elongation = self._potential(x, k, load)
        for _ in range(max_steps):
            ee = np.einsum("mi,mj->mij", e, e)
            axial = k[:, None, None] * ee
            # the tangent (its miss is quadratic in the nonlinearity), or where that is not
            # positive definite (bonds in compression) its axial part alone
            tangent = axial + (k * elongation / r)[:, None, None] * (np.eye(x.shape[1]) - ee)
            for blocks in (tangent, axial):
                trial = self._step(x, grad, blocks, k, load, energy)
                if trial is not None:
                    break
            if trial is None:
                break
            x, best = trial, trial
            energy, grad, e, r, elongation = self._potential(x, k, load)
            if float(np.linalg.norm(grad.ravel()[self.free])) <= target:
                break
        return best

    def _step(self, x, grad, blocks, k, load, energy) -> np.ndarray | None:
        try:
            du = factorize(self.assembler.matrix(blocks)).solve(-grad.ravel()[self.free])
        except RuntimeError:
            return None  # singular: a mechanism the minimiser may still hold by geometry
        self.solves += 1
        if not (np.all(np.isfinite(du)) and du @ grad.ravel()[self.free] < 0):
            return None
        trial = x.ravel().copy()
        trial[self.free] += du
        trial = trial.reshape(x.shape)
        with np.errstate(all="ignore"):
            better = self._potential(trial, k, load)[0] < energy
        return trial if better else None
