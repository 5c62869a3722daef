"""The tangent's assembly (solvers/assembly.py) bond chunk by bond chunk: the same bits whatever
the chunk, and the same matrix as the sum of every bond's 2 dim x 2 dim block, on a whole model, a
half model (mirror bonds) and a model with springs to ground."""

from __future__ import annotations

import numpy as np
import pytest

import deto_lammps.solvers.assembly as assembly
from deto_lammps.setup.case import load_case
from deto_lammps.setup.problem import build_problem
from deto_lammps.solvers.assembly import StiffnessAssembler, free_dofs

CASES = ["quick.toml", "simply_supported_half.toml", "inverter.toml"]


@pytest.mark.parametrize("name", CASES)
def test_chunks_change_no_bit_and_the_blocks_add_up(name, monkeypatch):
    from pathlib import Path

    case = load_case(Path(__file__).parents[1] / "cases" / name, ["geometry.nelx=12", "geometry.nely=8"]
                     if name == "quick.toml" else [])
    model = build_problem(case).models[0]
    dim = model.lattice.dim
    rng = np.random.default_rng(3)
    blocks = rng.random((model.lattice.n_bonds, dim, dim))
    blocks += blocks.transpose(0, 2, 1)
    free = free_dofs(model)
    whole = StiffnessAssembler(model, free).matrix(blocks)
    monkeypatch.setattr(assembly, "ASSEMBLY_CHUNK", 5)
    chunked = StiffnessAssembler(model, free).matrix(blocks)
    np.testing.assert_array_equal(chunked.data, whole.data)
    np.testing.assert_array_equal(chunked.indices, whole.indices)
    # dense, bond by bond: [[B, -B], [-B, B]] on (i, j), a mirror bond's second end R x_i, springs
    n = model.lattice.n_particles
    dense = np.zeros((n * dim, n * dim))
    mirrors = model.lattice.mirrors
    signs = np.ones((len(blocks), 2 * dim)) if mirrors is None else mirrors.sign_matrix(len(blocks), dim)
    assert (mirrors is not None) == (name == "simply_supported_half.toml")
    assert (model.springs is not None) == (name == "inverter.toml")
    for m, (i, j) in enumerate(model.lattice.bonds):
        reflect = np.diag(signs[m, dim:])
        b = blocks[m]
        a, c = slice(dim * i, dim * i + dim), slice(dim * j, dim * j + dim)
        dense[a, a] += b
        dense[a, c] -= b @ reflect
        dense[c, a] -= reflect @ b
        dense[c, c] += reflect @ b @ reflect
    if model.springs is not None:
        dense[np.diag_indices_from(dense)] += model.springs.ravel()
    np.testing.assert_allclose(whole.toarray(), dense[np.ix_(free, free)], rtol=1e-13, atol=1e-13)
