"""The predictor's tangent shared between MPI ranks (solver.predictor_solver = 'schwarz'): each
part factorised alone, CG over the parts, against a direct solve of the whole and the LU's Newton
steps; in one process with several parts, and on 2 ranks under mpiexec."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse.linalg as spla
from conftest import beam_case, cantilever3d_case

from deto_lammps.runtime import memory
from deto_lammps.setup.case import CaseError, case_from_dict
from deto_lammps.setup.problem import resolve_model
from deto_lammps.solvers import predictor_solver
from deto_lammps.solvers.lammps import runtime
from deto_lammps.solvers.predictor import NewtonPredictor
from deto_lammps.solvers.schwarz import SCHWARZ_TOLERANCE, SchwarzPartition, SchwarzSolve, coordinate_bisection

MPIEXEC = Path(sys.executable).parent / "mpiexec"
HAS_MPI4PY = runtime.mpi4py_installed()


def tangent(model, k):
    predictor = NewtonPredictor(model, "schwarz")
    e = model.lattice.bond_vectors / model.lattice.diameter
    return predictor, predictor.assembler.matrix(k[:, None, None] * np.einsum("mi,mj->mij", e, e))


@pytest.mark.parametrize("n_parts", [2, 3, 5])
def test_coordinate_bisection_cuts_equal_parts_across_the_longest_extent(n_parts, rng):
    points = rng.uniform(0, 1, (1001, 2)) * [10.0, 1.0]
    labels = coordinate_bisection(points, n_parts)
    counts = np.bincount(labels, minlength=n_parts)
    assert counts.sum() == 1001 and counts.max() - counts.min() <= 1
    if n_parts == 2:  # one cut, across x: the parts do not interleave along it
        assert points[labels == 0, 0].max() <= points[labels == 1, 0].min()


@pytest.mark.parametrize(("case", "n_parts"), [(beam_case(60, 20), 2), (beam_case(60, 20), 3),
                                               (cantilever3d_case(24, 6, 5), 2)], ids=["2d-2", "2d-3", "3d-2"])
def test_the_shared_solve_is_the_direct_solution(case, n_parts, rng):
    model = resolve_model(case)
    k = model.bond_stiffness(rng.uniform(0.05, 1.0, model.lattice.n_particles))
    predictor, matrix = tangent(model, k)
    partition = predictor.partition(n_parts=n_parts)
    assert partition.n_parts == n_parts
    assert partition.largest_part() < matrix.shape[0]  # each part holds less than the whole
    assert np.array_equal(np.unique(partition.every), np.arange(matrix.shape[0]))  # and together all of it
    solve = SchwarzSolve(matrix, partition)
    rhs = model.force.ravel()[predictor.free].astype(float)
    x, exact = solve.solve(rhs), spla.spsolve(matrix.tocsc(), rhs)
    # the relative residual is <= SCHWARZ_TOLERANCE; these small tangents' condition is < 1e4
    assert np.abs(x - exact).max() <= 1e4 * SCHWARZ_TOLERANCE * np.abs(exact).max()
    assert solve.iterations[0] > 1  # the parts alone are not the whole


def test_each_part_s_block_gives_its_core_s_rows_of_the_whole_product(rng):
    """One process holding 3 parts as 3 ranks would: each part's block alone (a restricted
    assembler per part) gives A x on its core, bit for bit, and the cores together all of A x."""
    model = resolve_model(beam_case(60, 20))
    k = model.bond_stiffness(rng.uniform(0.05, 1.0, model.lattice.n_particles))
    predictor, matrix = tangent(model, k)
    every = predictor.partition(n_parts=3)
    e = model.lattice.bond_vectors / model.lattice.diameter
    x = rng.standard_normal(matrix.shape[0])
    product = np.full_like(x, np.nan)
    for r in range(3):  # what rank r holds: its part's block, and its core's share of A x
        one = SchwarzPartition.__new__(SchwarzPartition)
        one.__dict__.update(every.__dict__, parts={r: every.parts[r]}, cores={r: every.cores[r]},
                            core_in_part={r: every.core_in_part[r]}, columns=every.parts[r])
        mine = NewtonPredictor(model, "schwarz")
        mine._partition = one
        mine.assembler.restrict(one.columns)
        block = mine.assembler.matrix(mine.assembler.bonds(k[:, None, None] * np.einsum("mi,mj->mij", e, e)))
        assert block.shape == (len(one.parts[r]),) * 2 and len(one.parts[r]) < matrix.shape[0]
        solve = SchwarzSolve(block, one)
        product[every.cores[r]] = (solve._blocks[r] @ x[every.parts[r]])[every.core_in_part[r]]
    np.testing.assert_array_equal(product, matrix @ x)
    np.testing.assert_array_equal(SchwarzSolve(matrix, every)._product(x), matrix @ x)


def test_one_part_is_the_lu(rng):
    model = resolve_model(beam_case(30, 10))
    k = model.bond_stiffness(rng.uniform(0.2, 1.0, model.lattice.n_particles))
    predictor, matrix = tangent(model, k)
    solve = SchwarzSolve(matrix, SchwarzPartition(model.lattice.positions[predictor.free // 2], matrix))
    solve.solve(model.force.ravel()[predictor.free].astype(float))
    assert solve.iterations == [1]


@pytest.mark.parametrize("solver", ["schwarz", "amg"])
def test_schwarz_and_lu_take_the_same_newton_steps(rng, solver):
    """The parts' LUs (schwarz), or their multigrid hierarchies (amg on several ranks)."""
    model = resolve_model(beam_case(40, 14, force=-2.0))  # a load whose geometric nonlinearity shows
    k = model.bond_stiffness(rng.uniform(0.3, 1.0, model.lattice.n_particles))
    x0 = model.lattice.positions
    shared = NewtonPredictor(model, solver, shared=True)
    shared.partition(n_parts=3)
    by_parts = shared.predict(x0, k, 1.0, max_steps=3)
    by_lu = NewtonPredictor(model, "lu").predict(x0, k, 1.0, max_steps=3)
    assert np.abs(by_parts - by_lu).max() < 1e-9 * np.abs(by_lu - x0).max()


def test_a_newton_step_whose_reused_factors_stall_is_solved_on_its_own_parts(rng):
    """The later Newton steps of an equilibrium are preconditioned by the first one's parts; where
    those no longer fit the tangent (a 0-1 design whose void regions turned), CG stalls, and the
    step is solved again on factors of its own tangent: the LU's step, not a stalled iterate."""
    from types import SimpleNamespace

    model = resolve_model(beam_case(40, 14, force=-2.0))
    k = model.bond_stiffness(rng.uniform(0.3, 1.0, model.lattice.n_particles))
    x0 = model.lattice.positions
    shared = NewtonPredictor(model, "schwarz")
    shared.partition(n_parts=2)
    identity = SimpleNamespace(solve=lambda g: g)  # factors that precondition nothing: CG stalls
    stale = SimpleNamespace(factors={r: identity for r in shared.partition().parts})
    rhs = -shared.potential.gradient(x0, k).ravel()[shared.free]
    solver = shared.tangent_solver
    solver.reuse, solver.keep = stale, True
    step = solver.factor(shared.potential.tangent(x0, k)).solve(rhs)
    assert solver.reuse.factors is not stale.factors and solver.reuse.converged == [True]
    lu = NewtonPredictor(model, "lu")
    exact = lu.tangent_solver.factor(lu.potential.tangent(x0, k)).solve(rhs)
    assert np.abs(step - exact).max() < 1e-9 * np.abs(exact).max()


def test_auto_shares_the_tangent_out_on_several_ranks_once_its_lu_costs_seconds(monkeypatch):
    monkeypatch.setattr(runtime, "mpi4py_installed", lambda: True)
    big = memory.ModelSize(201_420, 602_000, 2)
    mid = memory.ModelSize(25_935, 76_000, 2)  # an LU of it takes ~0.5 s
    lu, shared = (memory.peak_bytes_per_rank(big, "lammps", h, ranks=2) for h in ("lu", "schwarz"))
    fire = memory.peak_bytes_per_rank(big, "lammps", "fire")
    # each rank holds the LU of its part only: less than the whole's, more than half of it
    assert fire < shared < lu and shared - fire > 0.5 * (lu - fire) / 2
    monkeypatch.setattr(memory, "available_bytes", lambda: 1e12)
    assert memory.predictor_holds(big, 1) == "lu"
    assert memory.predictor_holds(big, 2) == "schwarz"
    assert memory.predictor_holds(mid, 2) == "lu"
    case = case_from_dict(_dict(560, 360))
    assert memory.holds(case, big, 2) == ["schwarz", "lu", "amg", "fire"]
    assert memory.holds(case, mid, 2) == ["lu", "schwarz", "amg", "fire"]
    assert memory.holds(case, big, 1) == ["lu", "amg", "fire"]
    # where the LU on every rank would not fit, a model that prefers it takes the parts, and says so
    mid_lu, mid_shared = (memory.peak_bytes_per_rank(mid, "lammps", h, ranks=2) for h in ("lu", "schwarz"))
    monkeypatch.setattr(memory, "available_bytes", lambda: mid_lu + mid_shared)  # 2 x lu do not, 2 x parts do
    assert memory.predictor_holds(mid, 2) == "schwarz" and memory.predictor_holds(mid, 1) == "lu"
    plan = memory.plan(case_from_dict({**_dict(220, 118)}), mid, 2)
    assert plan.overrides == ("solver.predictor_solver=schwarz",) and "shared out between the ranks" in plan.note()
    monkeypatch.setattr(memory, "available_bytes", lambda: 1.5 * shared)  # not even the parts: multigrid
    assert memory.predictor_holds(big, 2) == "amg"


def test_without_mpi4py_several_ranks_keep_the_lu_and_asking_for_the_parts_says_what_to_install(monkeypatch):
    monkeypatch.setattr(runtime, "mpi4py_installed", lambda: False)
    big = memory.ModelSize(201_420, 602_000, 2)
    assert memory.predictor_preference(big, 2) == ["lu", "amg"]
    monkeypatch.setenv("PMI_SIZE", "2")
    case = case_from_dict({**_dict(20, 8), "solver": {"predictor_solver": "schwarz"}})
    with pytest.raises(CaseError, match=r"needs mpi4py: pip install 'deto_lammps\[mpi\]'"):
        predictor_solver(case, resolve_model(case))


def _dict(nelx, nely):
    return {"name": "b", "geometry": {"nelx": nelx, "nely": nely}, "supports": [{"select": "xmin", "fix": "xy"}],
            "loads": [{"select": "xmax", "force": [0, -1]}]}


SCRIPT = textwrap.dedent("""
    import sys
    import numpy as np
    sys.path.insert(0, {tests!r})
    from conftest import beam_case
    from deto_lammps.setup.problem import resolve_model
    from deto_lammps.solvers.lammps.runtime import world_comm
    from deto_lammps.solvers.predictor import NewtonPredictor
    comm = world_comm()
    model = resolve_model(beam_case(60, 20, force=-2.0))
    k = model.bond_stiffness(np.random.default_rng(3).uniform(0.2, 1.0, model.lattice.n_particles))
    x0 = model.lattice.positions
    shared = NewtonPredictor(model, {solver!r})
    assert shared.shared
    x = shared.predict(x0, k, 1.0, max_steps=3)
    lu = NewtonPredictor(model, "lu").predict(x0, k, 1.0, max_steps=3)
    every = comm.gather(x)
    part = shared._partition
    rows = comm.gather(f"{{comm.Get_rank()}} {{part.n_parts}} {{len(part.parts[comm.Get_rank()])}} {{len(shared.free)}} "
                       f"{{np.abs(x - lu).max() / np.abs(lu - x0).max()}}")
    if comm.Get_rank() == 0:  # one writer: the ranks' lines would interleave
        same = all(np.array_equal(every[0], y) for y in every)
        for row in rows:
            print(row, same)
""")


@pytest.mark.skipif(not MPIEXEC.exists(), reason="the lammps[mpi] wheel's mpiexec is not in this environment")
@pytest.mark.skipif(not HAS_MPI4PY, reason="no mpi4py: pip install -e '.[mpi]' (.ci/run does)")
@pytest.mark.parametrize("solver", ["schwarz", "amg"])
def test_two_ranks_each_factorise_their_part_and_take_the_lu_s_steps_bit_for_bit_alike(tmp_path, solver):
    """Each rank its part's LU (schwarz) or multigrid hierarchy (amg)."""
    script = tmp_path / "shared.py"
    script.write_text(SCRIPT.format(tests=str(Path(__file__).parent), solver=solver))
    done = subprocess.run([str(MPIEXEC), "-n", "2", sys.executable, str(script)], capture_output=True, text=True,
                          env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=300)
    assert done.returncode == 0, done.stderr
    rows = sorted(line.split() for line in done.stdout.splitlines() if line.strip())
    assert [r[0] for r in rows] == ["0", "1"]
    for _, n_parts, mine, n_free, miss, same in rows:
        assert n_parts == "2" and int(mine) < int(n_free)  # each rank factorised only its part
        assert float(miss) < 1e-9
        assert same == "True"  # every rank holds the same bits, so the replicated loop stays in step


def test_preconditioned_cg_solves_and_gives_up_on_a_stagnating_system():
    from deto_lammps.solvers.schwarz import SCHWARZ_MAX_ITERATIONS, SCHWARZ_STAGNATION, preconditioned_cg

    rng = np.random.default_rng(5)
    q, _ = np.linalg.qr(rng.standard_normal((60, 60)))
    b = rng.standard_normal(60)
    # well conditioned (eigenvalues 1 .. 100), Jacobi-preconditioned: to the tolerance, against numpy
    a = q @ np.diag(np.linspace(1.0, 100.0, 60)) @ q.T
    x, steps, converged = preconditioned_cg(a, b, lambda g: g / np.diag(a), 1e-12)
    assert steps < 60 and converged
    np.testing.assert_allclose(x, np.linalg.solve(a, b), rtol=1e-9)
    # eigenvalues 1 .. 1e18 without a preconditioner: no tenfold fall for SCHWARZ_STAGNATION steps
    a = q @ np.diag(np.logspace(0.0, 18.0, 60)) @ q.T
    x, steps, converged = preconditioned_cg(a, b, lambda g: g, 1e-14)
    assert SCHWARZ_STAGNATION <= steps < SCHWARZ_MAX_ITERATIONS and not converged
    assert 0.5 * x @ a @ x - b @ x < 0.0  # the potential fell below its value at x = 0
