"""The tangent's assembly (solvers/assembly.py) bond chunk by bond chunk: the same bits whatever
the chunk, and the same matrix as the sum of every bond's 2 dim x 2 dim block, on a whole model, a
half model (mirror bonds) and a model with springs to ground; its pattern, built from the particle
pairs, the same as a sort of every entry's (column, row) key gives."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

import deto_lammps.solvers.assembly as assembly
from deto_lammps.setup.case import load_case
from deto_lammps.setup.problem import build_problem
from deto_lammps.solvers.assembly import StiffnessAssembler, free_dofs

CASES = ["quick.toml", "simply_supported_half.toml", "inverter.toml"]


def _random_blocks(case, seed: int):
    """A case's model, its free components, symmetric random bond blocks and their whole tangent."""
    model = build_problem(case).models[0]
    dim = model.lattice.dim
    blocks = np.random.default_rng(seed).random((model.lattice.n_bonds, dim, dim))
    blocks += blocks.transpose(0, 2, 1)
    free = free_dofs(model)
    return model, free, blocks, StiffnessAssembler(model, free).matrix(blocks)


@pytest.mark.parametrize("name", CASES)
def test_chunks_change_no_bit_and_the_blocks_add_up(name, monkeypatch):
    from pathlib import Path

    case = load_case(Path(__file__).parents[1] / "cases" / name, ["geometry.nelx=12", "geometry.nely=8"]
                     if name == "quick.toml" else [])
    model, free, blocks, whole = _random_blocks(case, 3)
    dim = model.lattice.dim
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


def _pattern_by_sorting_every_entry(model, free):
    """The pattern as a sort of all the entries' (column, row) keys gives it: (keep, slot, indices,
    indptr, spring slots), entries in the order (bond, end a, component c, end b, component d)."""
    bonds, dim = model.lattice.bonds, model.lattice.dim
    dof = (dim * bonds[:, :, None] + np.arange(dim)).reshape(len(bonds), 2 * dim)
    reduced = np.full(dim * model.lattice.n_particles, -1)
    reduced[free] = np.arange(len(free))
    rows, cols = reduced[np.repeat(dof, 2 * dim, axis=1).ravel()], reduced[np.tile(dof, (1, 2 * dim)).ravel()]
    keep = (rows >= 0) & (cols >= 0)
    n = len(free)
    unique, slot = np.unique(cols[keep].astype(np.int64) * n + rows[keep], return_inverse=True)
    springs = None
    if model.springs is not None:
        on = np.flatnonzero(model.springs.ravel()[free] > 0)
        springs = np.searchsorted(unique, on.astype(np.int64) * n + on)
    return keep, slot, unique % n, np.searchsorted(unique // n, np.arange(n + 1)), springs


@pytest.mark.parametrize("name", [*CASES, "l_bracket.toml", "cantilever3d.toml"])
def test_the_pattern_from_particle_pairs_is_the_entry_sort_s(name, monkeypatch):
    from pathlib import Path

    model = build_problem(load_case(Path(__file__).parents[1] / "cases" / name)).models[0]
    free = free_dofs(model)
    keep, slot, indices, indptr, springs = _pattern_by_sorting_every_entry(model, free)
    for chunk in (assembly.ASSEMBLY_CHUNK, 3):
        monkeypatch.setattr(assembly, "ASSEMBLY_CHUNK", chunk)
        built = StiffnessAssembler(model, free)
        np.testing.assert_array_equal(built.keep.ravel(), keep)
        np.testing.assert_array_equal(built.slot, slot)
        np.testing.assert_array_equal(built.indices, indices)
        np.testing.assert_array_equal(built.indptr, indptr)
        assert (springs is None) == (built.spring_slots is None)
        if springs is not None:
            np.testing.assert_array_equal(built.spring_slots, springs)


@pytest.mark.parametrize("name", [*CASES, "cantilever3d.toml"])
def test_a_restricted_pattern_assembles_the_same_bits_in_the_rows_it_keeps(name, monkeypatch):
    """What one MPI rank holds of the distributed tangent (``StiffnessAssembler(model, free, rows)``):
    some rows of the whole tangent, every column, bit for bit, from the blocks of the bonds that
    reach them alone."""
    from pathlib import Path

    model, free, blocks, whole = _random_blocks(load_case(Path(__file__).parents[1] / "cases" / name), 5)
    dim = model.lattice.dim
    rng = np.random.default_rng(6)
    # a band of particles (the first third by x) and a scattered set, each its own restriction
    x = model.lattice.positions[free // dim, 0]
    for columns in (np.flatnonzero(x < np.quantile(x, 0.34)), np.sort(rng.choice(len(free), len(free) // 3, False))):
        monkeypatch.setattr(assembly, "ASSEMBLY_CHUNK", 7)  # the slots across chunks
        part = StiffnessAssembler(model, free, columns)
        assert 0 < len(part.active) < model.lattice.n_bonds
        reached = np.zeros(len(free), dtype=bool)
        reached[columns] = True
        reduced = np.full(dim * model.lattice.n_particles, -1)
        reduced[free] = np.arange(len(free))
        dofs = reduced[(dim * model.lattice.bonds[:, :, None] + np.arange(dim)).reshape(len(blocks), -1)]
        touches = ((dofs >= 0) & reached[np.maximum(dofs, 0)]).any(axis=1)
        np.testing.assert_array_equal(part.active, np.flatnonzero(touches))  # exactly the bonds that reach them
        mine = part.matrix(part.bonds(blocks))
        # the whole's columns, bit for bit, read as rows: its rows up to the order in which a
        # mirror bond's four blocks add into an entry of a particle bonded to its own image
        expected = whole[:, columns].T.tocsr()
        expected.sort_indices()
        assert mine.shape == (len(columns), len(free)) and mine.format == "csr"
        np.testing.assert_array_equal(mine.indptr, expected.indptr)
        np.testing.assert_array_equal(mine.indices, expected.indices)
        np.testing.assert_array_equal(mine.data, expected.data)
        rows = whole.tocsr()[columns]
        rows.sort_indices()
        np.testing.assert_allclose(mine.data, rows.data, rtol=0, atol=1e-14 * abs(whole).max())
        with pytest.raises(ValueError, match="bond blocks for a pattern of"):
            part.matrix(blocks)


@pytest.mark.parametrize("name", ["inverter.toml", "simply_supported_half.toml", "cantilever3d.toml"])
def test_two_ranks_rows_built_apart_make_the_whole_tangent_s_rows(name):
    """The rows of two ranks (``RowLayout``'s bisection: a particle's components together), each
    pattern built from its rows alone: together the whole tangent's rows, pattern and bits (springs
    in 2D, mirror bonds, 3D), and each built in about its share of the whole's memory: no array of
    the whole pattern on the way (building the whole and cutting it peaked above the whole's)."""
    import tracemalloc
    from pathlib import Path

    from deto_lammps.solvers.tangent import RowLayout

    class Ranks:  # what RowLayout asks of an mpi4py communicator
        def __init__(self, rank):
            self.rank = rank

        def Get_size(self):
            return 2

        def Get_rank(self):
            return self.rank

    model, free, blocks, whole = _random_blocks(load_case(Path(__file__).parents[1] / "cases" / name), 7)
    dim = model.lattice.dim
    tracemalloc.start()
    StiffnessAssembler(model, free)
    whole_peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    particle = free // dim
    stacked = []
    for rank in (0, 1):
        layout = RowLayout(model.lattice.positions[particle], particle, Ranks(rank), component=free % dim, dim=dim)
        tracemalloc.start()
        part = StiffnessAssembler(model, free, layout.rows)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert peak < 0.7 * whole_peak
        assert part.rows is layout.rows or np.array_equal(part.rows, layout.rows)
        mine = part.matrix(part.bonds(blocks))
        expected = whole[:, layout.rows].T.tocsr()  # the whole's columns: its rows, bit for bit
        expected.sort_indices()
        np.testing.assert_array_equal(mine.indptr, expected.indptr)
        np.testing.assert_array_equal(mine.indices, expected.indices)
        np.testing.assert_array_equal(mine.data, expected.data)
        pattern = part.pattern()
        assert pattern.format == "csr" and pattern.shape == expected.shape
        np.testing.assert_array_equal(pattern.indices, expected.indices)
        stacked.append((layout.rows, mine))
    order = np.concatenate([rows for rows, _ in stacked])
    np.testing.assert_array_equal(np.sort(order), np.arange(len(free)))  # the ranks' rows divide the whole
    rows = whole.tocsr()[order]
    rows.sort_indices()
    together = sp.vstack([mine for _, mine in stacked]).tocsr()
    together.sort_indices()
    np.testing.assert_array_equal(together.indices, rows.indices)
    np.testing.assert_allclose(together.data, rows.data, rtol=0, atol=1e-14 * abs(whole).max())


def test_rows_must_be_sorted_free_components():
    from pathlib import Path

    model = build_problem(load_case(Path(__file__).parents[1] / "cases" / "inverter.toml")).models[0]
    free = free_dofs(model)
    for rows in ([3, 2], [1, 1], [-1, 4], [0, len(free)]):
        with pytest.raises(ValueError, match="sorted distinct indices"):
            StiffnessAssembler(model, free, np.array(rows))
    assert StiffnessAssembler(model, free, np.arange(len(free))).rows is None  # every row: the whole, CSC
