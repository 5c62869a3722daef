"""The filter's rows shared out among MPI ranks (``filters.RowWeights``): each rank builds and
holds its block of W's rows, and the filtered vectors every rank gets are the whole matrix's bit
for bit (each row sums the same entries in the same order; the Allgatherv only moves them)."""

import importlib.util
import textwrap

import numpy as np
import pytest

from test_petsc import needs_mpiexec, on_two_ranks

from deto_lammps.mechanics.lattice import hexagonal_lattice
from deto_lammps.optim.filters import (DensityFilter, RowDensityFilter, RowSensitivityFilter, SensitivityFilter,
                                       filter_weights, row_bounds, weight_rows)
from deto_lammps.runtime.comm import Serial


@pytest.mark.parametrize("rmin", [None, 1.0, 1.5, 2.6])
def test_a_block_of_rows_is_the_whole_matrix_s_bit_for_bit(rmin):
    lattice = hexagonal_lattice(23, 11)
    whole = filter_weights(lattice, rmin)
    bounds = row_bounds(lattice.n_particles, 3)
    for first, stop in zip(bounds[:-1], bounds[1:]):
        rows, expected = weight_rows(lattice, rmin, first, stop), whole[first:stop]
        assert rows.shape == expected.shape
        for a in ("indptr", "indices", "data"):
            np.testing.assert_array_equal(getattr(rows, a), getattr(expected, a))


def test_on_one_rank_the_row_filters_are_the_whole_ones(rng):
    lattice = hexagonal_lattice(17, 9)
    chi, dc = rng.uniform(1e-3, 1, lattice.n_particles), -rng.uniform(0, 2, lattice.n_particles)
    np.testing.assert_array_equal(RowSensitivityFilter(lattice, 2.1, Serial())(chi, dc),
                                  SensitivityFilter(lattice, 2.1)(chi, dc))
    density, whole = RowDensityFilter(lattice, 2.1, Serial()), DensityFilter(lattice, 2.1)
    np.testing.assert_array_equal(density(chi), whole(chi))
    np.testing.assert_array_equal(density.backward(dc), whole.backward(dc))


SCRIPT = textwrap.dedent("""
    import numpy as np
    from deto_lammps.mechanics.lattice import hexagonal_lattice
    from deto_lammps.optim.filters import DensityFilter, RowDensityFilter, RowSensitivityFilter, SensitivityFilter
    from deto_lammps.runtime.comm import world
    comm = world()
    lattice = hexagonal_lattice(41, 15)
    rng = np.random.default_rng(7)  # the same on every rank, as the loop's replicated vectors
    chi, dc = rng.uniform(1e-3, 1, lattice.n_particles), -rng.uniform(0, 2, lattice.n_particles)
    lines = []
    for rmin in (None, 1.5, 2.6):
        sensitivity, density = RowSensitivityFilter(lattice, rmin, comm), RowDensityFilter(lattice, rmin, comm)
        same = (np.array_equal(sensitivity(chi, dc), SensitivityFilter(lattice, rmin)(chi, dc))
                and np.array_equal(density(chi), DensityFilter(lattice, rmin)(chi))
                and np.array_equal(density.backward(dc), DensityFilter(lattice, rmin).backward(dc)))
        lines.append(f"{{comm.Get_rank()}} {{rmin}} {{sensitivity.weights.rows.shape[0]}} {{lattice.n_particles}} {{same}}")
    every = comm.gather("\\n".join(lines))
    if comm.Get_rank() == 0:
        print("\\n".join(every))
""")


@needs_mpiexec
@pytest.mark.skipif(importlib.util.find_spec("mpi4py") is None, reason="several MPI ranks need mpi4py (the mpi extra)")
def test_two_ranks_each_hold_half_the_rows_and_filter_as_the_whole_bit_for_bit(tmp_path):
    rows = on_two_ranks(tmp_path, "filter_rows", SCRIPT)
    assert sorted({r[0] for r in rows}) == ["0", "1"] and len(rows) == 6
    for rmin in ("None", "1.5", "2.6"):
        mine = [r for r in rows if r[1] == rmin]
        assert sum(int(r[2]) for r in mine) == int(mine[0][3])  # the rows divide between the ranks
        for _, _, local, n, same in mine:
            assert abs(int(local) - int(n) / 2) <= 1
            assert same == "True"
