"""Bond stiffness as per-atom weights (``solver.bond_coefficients = "weights"``).

``bond_style deto LAW A weights d_deto_w`` gives the bond between atoms i and j the stiffness
K_t w_i w_j, K_t its bond type's coefficient and w a per-atom property (``fix property/atom
d_deto_w ghost yes``). Eq. 12's k_ij = k0 chi_i^p chi_j^p is of that form with w = chi^p and
K = k0, so one bond type serves every bond and no per-bond coefficient crosses from Python; a
half model's bonds in or across a symmetry plane hold a share of 1/2 (1/4 on two planes) of it,
one bond type per share, K_t = share x k0 (``BondWeights.types``).

The loop knows w = chi^p and offers it (``Engine.offer_weights``); products (K w_a) w_b with a
the end of smaller ID are then numpy's own products in ``Model.bond_stiffness`` bit for bit. A
stiffness that comes without its weights (or with weights that do not give it) has them read
back: w_a = sqrt(q_ab) sqrt(q_ac / q_bc) / sqrt(k0) on a triangle of bonds (a, b, c), q the
stiffness over the bond's share; a particle in no triangle takes w = q_ab / (k0 w_b) from a
neighbour whose weight is known, and a connected part with no triangle starts from sqrt(q / k0)
on one of its bonds (only the products matter). Every design is checked: the
products the plugin forms, (K w_a) w_b with a the end of smaller ID (numpy's own order in
``Model.bond_stiffness``), must give back each bond's stiffness to ``PRODUCT_TOLERANCE``
(a few units in the last place); a stiffness that is not of that form is refused.
"""

from __future__ import annotations

import numpy as np

from deto_lammps.mechanics.model import Model
from deto_lammps.solvers.engine import EquilibriumError

PROPERTY = "d_deto_w"
"""The per-atom property that holds the weights (``fix property/atom``)."""
PRODUCT_TOLERANCE = 1e-12
"""The largest relative difference between a bond's stiffness and K w_a w_b that is accepted."""


class BondWeights:
    """How ``model``'s regular bonds (not a half model's mirror bonds, which are fixes) are
    written as per-atom weights: their bond types and the weights of a design."""

    def __init__(self, model: Model):
        lattice = model.lattice
        m, n = lattice.n_regular_bonds, lattice.n_particles
        self.k0 = float(model.k0)
        self.bonds = lattice.bonds[:m]
        share = np.ones(m) if lattice.bond_weights is None else lattice.bond_weights[:m]
        self.shares, which = np.unique(share, return_inverse=True)
        """The distinct shares of a bond a half model holds (``(1.0,)`` for a whole model)."""
        self.types = which.ravel() + 1
        """``(M,)`` each regular bond's LAMMPS bond type, 1-based (one per share)."""
        self.share = share
        self.n_particles = n
        self._plan(n)

    @property
    def type_stiffness(self) -> np.ndarray:
        """K_t of each bond type, kN/mm: the share x k0."""
        return self.shares * self.k0

    def _plan(self, n: int) -> None:
        """Which bonds give each particle's weight (the topology alone: once per model)."""
        bonds = self.bonds
        keys = bonds[:, 0].astype(np.int64) * n + bonds[:, 1]
        order = np.argsort(keys, kind="stable")
        sorted_keys = keys[order]

        def bond_of(i: np.ndarray, j: np.ndarray) -> np.ndarray:
            lo, hi = np.minimum(i, j), np.maximum(i, j)
            return order[np.searchsorted(sorted_keys, lo.astype(np.int64) * n + hi)]

        # a triangle per particle where it has one: the 3-cliques of the bond graph
        from deto_lammps.mechanics.lattice import _cliques

        triangles = _cliques(bonds, n, 3) if len(bonds) else np.zeros((0, 3), dtype=np.int64)
        known = np.zeros(n, dtype=bool)
        atoms, ab, ac, bc = [], [], [], []
        for p in range(3):
            a, b, c = triangles[:, p], triangles[:, (p + 1) % 3], triangles[:, (p + 2) % 3]
            first, at = np.unique(a, return_index=True)
            fresh = ~known[first]
            first, at = first[fresh], at[fresh]
            known[first] = True
            atoms.append(first)
            ab.append(bond_of(first, b[at]))
            ac.append(bond_of(first, c[at]))
            bc.append(bond_of(b[at], c[at]))
        self._triangle = tuple(np.concatenate(part).astype(np.int64) for part in (atoms, ab, ac, bc))
        # the rest, in rounds from a bonded neighbour already known; a connected part with no
        # triangle starts from its first particle (its own gauge: only the products matter)
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        self._rounds: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        bonded = np.zeros(n, dtype=bool)
        bonded[bonds.ravel()] = True
        if (bonded & ~known).any():
            graph = coo_matrix((np.ones(len(bonds)), (bonds[:, 0], bonds[:, 1])), shape=(n, n))
            _, part = connected_components(graph, directed=False)
            started = np.zeros(part.max() + 1, dtype=bool)
            started[part[known]] = True
            firsts = np.flatnonzero(bonded)
            firsts = firsts[np.unique(part[firsts], return_index=True)[1]]
            seeds = firsts[~started[part[firsts]]]
            if len(seeds):
                first_bond = np.full(n, -1, dtype=np.int64)
                first_bond[bonds[::-1, 1]] = np.arange(len(bonds))[::-1]
                first_bond[bonds[::-1, 0]] = np.arange(len(bonds))[::-1]
                self._rounds.append((seeds, first_bond[seeds], np.full(len(seeds), -1)))
                known[seeds] = True
        while (bonded & ~known).any():
            candidates = np.flatnonzero(known[bonds[:, 0]] != known[bonds[:, 1]])
            ends = bonds[candidates]
            new = np.where(known[ends[:, 0]], ends[:, 1], ends[:, 0])
            partner = np.where(known[ends[:, 0]], ends[:, 0], ends[:, 1])
            new, at = np.unique(new, return_index=True)
            self._rounds.append((new, candidates[at], partner[at]))
            known[new] = True

    def weights(self, bond_stiffness: np.ndarray) -> np.ndarray:
        """``(N,)`` per-atom weights w (dimensionless, chi^p for Eq. 12's stiffness) with
        (K_t w_a) w_b = each regular bond's ``bond_stiffness`` (kN/mm) to ``PRODUCT_TOLERANCE``
        relative; 1 on a particle without bonds. Raises ``EquilibriumError`` for a stiffness
        not of that form (a zero, or not a product of per-particle factors)."""
        m = len(self.bonds)
        k = np.asarray(bond_stiffness[:m], dtype=np.float64)
        q = k / self.share  # the shares are powers of two: exact
        if not np.all(q > 0):
            raise EquilibriumError("solver.bond_coefficients = 'weights' needs every bond's stiffness > 0 (Eq. 12 "
                                   "with chi >= chi_min); use 'memory' for this one")
        w = np.ones(self.n_particles)
        atoms, ab, ac, bc = self._triangle
        root_k0 = np.sqrt(self.k0)
        w[atoms] = np.sqrt(q[ab]) * np.sqrt(q[ac] / q[bc]) / root_k0
        for new, bond, partner in self._rounds:
            w[new] = np.sqrt(q[bond]) / root_k0 if partner[0] < 0 else q[bond] / (self.k0 * w[partner])
        self.check(w, q)
        return w

    def of(self, bond_stiffness: np.ndarray, offered: np.ndarray | None = None) -> np.ndarray:
        """The weights of ``bond_stiffness``: ``offered`` (``(N,)``, chi^p) where its products give
        every regular bond's stiffness exactly, else read back from the stiffness (``weights``)."""
        if offered is not None and len(offered) == self.n_particles:
            q = np.asarray(bond_stiffness[:len(self.bonds)], dtype=np.float64) / self.share
            if np.array_equal(self._products(offered), q):
                return offered
        return self.weights(bond_stiffness)

    def _products(self, w: np.ndarray) -> np.ndarray:
        i, j = self.bonds[:, 0], self.bonds[:, 1]  # i < j: the plugin's order too
        return (self.k0 * w[i]) * w[j]

    def check(self, w: np.ndarray, q: np.ndarray) -> None:
        """Refuse weights whose products the plugin forms miss a bond's stiffness over its share ``q``."""
        i, j = self.bonds[:, 0], self.bonds[:, 1]
        product = self._products(w)
        off = np.abs(product - q) / q
        worst = int(np.argmax(off)) if len(off) else 0
        if len(off) and not off[worst] <= PRODUCT_TOLERANCE:
            share = self.share[worst]
            raise EquilibriumError(
                f"solver.bond_coefficients = 'weights' needs every bond's stiffness to be k0 w_i w_j (Eq. 12, "
                f"w = chi^p), and bond ID {worst + 1} (atom IDs {i[worst] + 1} and {j[worst] + 1}) has "
                f"{q[worst] * share:.17g} kN/mm where the weights give {product[worst] * share:.17g}; use 'memory' "
                "for this stiffness")
