"""The predictor's tangent solved by PETSc (solver.predictor_solver = 'petsc': CG with GAMG, the
tangent's rows shared out between the MPI ranks): against scipy's direct solve, the LU's Newton
steps and a run's c history, on one rank and on two under mpiexec; and how ``auto`` and
``deto check`` choose it. The PETSc tests skip where petsc4py is not installed."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import scipy.sparse.linalg as spla
from conftest import beam_case, beam_toml, cantilever3d_case

from deto_lammps.io.history import read_history
from deto_lammps.solvers import memory
from deto_lammps.setup.case import CaseError, case_from_dict
from deto_lammps.setup.problem import resolve_model
from deto_lammps.solvers import predictor_solver, tangent
from deto_lammps.solvers.predictor import NewtonPredictor

MPIEXEC = Path(sys.executable).parent / "mpiexec"
NO_PETSC = "no petsc4py: pip install -e '.[petsc]' after building PETSc (docs/guides/mpi-and-clusters.md)"


def needs_petsc():
    pytest.importorskip("petsc4py", reason=NO_PETSC)


def design(model, kind: str) -> np.ndarray:
    """chi per particle: uniform 0.5, or a 0-1 design (solid bands, void 1e-3 between them)."""
    if kind == "uniform":
        return np.full(model.lattice.n_particles, 0.5)
    x = model.lattice.positions
    solid = (np.sin(x[:, 0] / 2.5) * np.cos(x[:, 1] / 2.0) > -0.3) | (x[:, 1] < 1.5) | (x[:, 1] > x[:, 1].max() - 1.5)
    return np.where(solid, 1.0, 1e-3)


CASES = {"2d": lambda: beam_case(40, 14, force=-0.5), "3d": lambda: cantilever3d_case(14, 6, 5, force=-0.05),
         # ten layers: GAMG aggregating single components (not particles) left a level's SOR a
         # zero diagonal here, and its setup failed on every design
         "3d-deep": lambda: cantilever3d_case(10, 6, 10, force=-0.05)}


@pytest.mark.parametrize("kind", ["uniform", "0-1"])
@pytest.mark.parametrize("dim", ["2d", "3d", "3d-deep"])
def test_the_petsc_solve_is_the_direct_solution(dim, kind):
    needs_petsc()
    model = resolve_model(CASES[dim]())
    k = model.bond_stiffness(design(model, kind))
    predictor = NewtonPredictor(model, "petsc")
    x0 = model.lattice.positions
    matrix = predictor.potential.tangent(x0, k)
    rhs = -predictor.potential.gradient(x0, k).ravel()[predictor.free]
    solve = predictor.factorize(matrix)
    solve.tolerance = 1e-14  # the solution, not the residual, to 1e-8
    x, exact = solve.solve(rhs), spla.spsolve(matrix.tocsc(), rhs)
    error = x - exact
    # in the energy norm: the 0-1 design's solid islands, held by void bonds 1e-12 as stiff, float
    # by ~1e-6 of the displacement in either solve (the LU's residual is 3e-13 of |b| too)
    assert np.sqrt(error @ (matrix @ error)) <= 1e-8 * np.sqrt(exact @ (matrix @ exact))
    if kind == "uniform":
        assert np.linalg.norm(error) <= 1e-8 * np.linalg.norm(exact)
    assert solve.converged == [True] and 1 < solve.iterations[0] < 100  # GAMG, not a direct solve
    assert solve.layout.local == len(rhs)  # one rank: all the rows


def test_petsc_and_lu_take_the_same_newton_steps(rng):
    needs_petsc()
    model = resolve_model(beam_case(40, 14, force=-2.0))  # a load whose geometric nonlinearity shows
    k = model.bond_stiffness(rng.uniform(0.3, 1.0, model.lattice.n_particles))
    x0 = model.lattice.positions
    by = {s: NewtonPredictor(model, s).predict(x0, k, 1.0, max_steps=3) for s in ("lu", "petsc")}
    assert np.abs(by["petsc"] - by["lu"]).max() < 1e-9 * np.abs(by["lu"] - x0).max()


def test_a_chord_step_by_petsc_is_the_lu_s(rng):
    needs_petsc()
    model = resolve_model(beam_case(30, 10, force=-1.0))
    x0 = model.lattice.positions
    k = model.bond_stiffness(rng.uniform(0.3, 1.0, model.lattice.n_particles))
    steps = {}
    for s in ("lu", "petsc"):
        predictor = NewtonPredictor(model, s)
        x = predictor.predict(x0, k, 1.0, max_steps=3)
        steps[s] = predictor.correct(x, 0.98 * k, 1.0, 0.0)  # the next design: a chord step
        assert predictor.chord_steps == 1
    assert np.abs(steps["petsc"] - steps["lu"]).max() < 1e-7 * np.abs(steps["lu"] - x0).max()


# a loose force tolerance, so that FIRE leaves the predictor's steps as they are: FIRE alone takes
# 865-4,390 steps an iteration here and ends with c 3e-5 off the predictor's history
RUN = beam_toml(40, 14, force=-0.5, name="petsc", optimizer={"max_iterations": 8}, solver={"ftol": 1e-5},
                output={"dump_every": 0, "pictures": False, "zero_one": False})


def deto_run(tmp_path, name, solver, ranks=1, text=RUN, column="c"):
    case = tmp_path / "petsc.toml"
    case.write_text(text)
    command = [sys.executable, "-m", "deto_lammps.cli", "run", str(case), "--quiet", "--out", str(tmp_path / name),
               "--set", f"solver.predictor_solver='{solver}'"]
    if ranks > 1:
        command = [str(MPIEXEC), "-n", str(ranks)] + command
    done = subprocess.run(command, capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"},
                          timeout=600)
    assert done.returncode == 1 and "did NOT converge" in done.stderr, done.stderr[-3000:]  # 8 iterations, by design
    assert "MPI routine" not in done.stderr  # PETSc ended before MPI
    history = read_history(tmp_path / name / "history.csv")
    assert history["minimizer_iterations"].max() <= 2  # the predictor's steps, FIRE one step to confirm them
    return history[column]


def test_a_short_run_by_petsc_follows_the_lu_s_c_history(tmp_path):
    needs_petsc()
    by_lu, by_petsc = deto_run(tmp_path, "lu", "lu"), deto_run(tmp_path, "petsc", "petsc")
    assert len(by_lu) == len(by_petsc) == 8
    np.testing.assert_allclose(by_petsc, by_lu, rtol=1e-9)


def test_a_mechanism_by_petsc_follows_the_lu_s_history(tmp_path):
    """An inverter (springs to ground, MMA, void bonds 1e-12 as stiff): the Newton steps of one
    equilibrium are preconditioned by the first one's hierarchy, which turned indefinite for a
    later tangent; that step is solved on its own hierarchy, not handed to FIRE (85,524 and 144,905
    FIRE steps in two iterations, the objective 4e-4 off the LU's)."""
    from test_mpi import INVERTER

    needs_petsc()
    by_lu, by_petsc = (deto_run(tmp_path, s, s, text=INVERTER, column="objective") for s in ("lu", "petsc"))
    np.testing.assert_allclose(by_petsc, by_lu, rtol=1e-7)


needs_mpiexec = pytest.mark.skipif(not MPIEXEC.exists(), reason="the lammps[mpi] wheel's mpiexec is not in this "
                                   "environment")

SCRIPT = textwrap.dedent("""
    import sys
    import numpy as np
    sys.path.insert(0, {tests!r})
    from conftest import beam_case
    from deto_lammps.setup.problem import resolve_model
    from deto_lammps.solvers.predictor import NewtonPredictor
    from deto_lammps.runtime.comm import world
    comm = world()
    model = resolve_model(beam_case(60, 20, force=-2.0))
    k = model.bond_stiffness(np.random.default_rng(3).uniform(0.2, 1.0, model.lattice.n_particles))
    x0 = model.lattice.positions
    shared = NewtonPredictor(model, "petsc")
    x = shared.predict(x0, k, 1.0, max_steps=3)
    lu = NewtonPredictor(model, "lu").predict(x0, k, 1.0, max_steps=3)
    every = comm.gather(x)
    layout = shared.layout()
    rows = comm.gather(f"{{comm.Get_rank()}} {{layout.size}} {{layout.local}} {{len(shared.free)}} "
                       f"{{np.abs(x - lu).max() / np.abs(lu - x0).max()}}")
    if comm.Get_rank() == 0:  # one writer: the ranks' lines would interleave
        same = all(np.array_equal(every[0], y) for y in every)
        for row in rows:
            print(row, same)
""")


def on_two_ranks(tmp_path, name: str, script: str) -> list[list[str]]:
    """The words of each line rank 0 prints, running ``script`` (formatted with the tests' folder)
    under ``mpiexec -n 2``."""
    path = tmp_path / f"{name}.py"
    path.write_text(script.format(tests=str(Path(__file__).parent)))
    done = subprocess.run([str(MPIEXEC), "-n", "2", sys.executable, str(path)], capture_output=True, text=True,
                          env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=300)
    assert done.returncode == 0, done.stderr
    return [line.split() for line in done.stdout.splitlines() if line.strip()]


@needs_mpiexec
def test_two_ranks_each_hold_their_rows_and_take_the_lu_s_steps_bit_for_bit_alike(tmp_path):
    needs_petsc()
    rows = sorted(on_two_ranks(tmp_path, "rows", SCRIPT))
    assert [r[0] for r in rows] == ["0", "1"]
    assert sum(int(r[2]) for r in rows) == int(rows[0][3])  # the rows divide between the ranks
    for _, size, mine, n_free, miss, same in rows:
        assert size == "2" and 0.4 * int(n_free) < int(mine) < 0.6 * int(n_free)
        assert float(miss) < 1e-9
        assert same == "True"  # every rank holds the same bits, so the replicated loop stays in step


ZERO_ONE_SCRIPT = textwrap.dedent("""
    import sys
    import numpy as np
    import scipy.sparse.linalg as spla
    sys.path.insert(0, {tests!r})
    from conftest import beam_case
    from test_petsc import design
    from deto_lammps.setup.problem import resolve_model
    from deto_lammps.solvers.predictor import NewtonPredictor
    from deto_lammps.runtime.comm import world
    comm = world()
    model = resolve_model(beam_case(60, 20, force=-2.0))
    k = model.bond_stiffness(design(model, "0-1"))
    x0 = model.lattice.positions
    shared, whole = NewtonPredictor(model, "petsc"), NewtonPredictor(model, "lu")
    mine = shared.potential.tangent(x0, k)  # this rank's rows alone
    matrix = whole.potential.tangent(x0, k)
    rhs = -whole.potential.gradient(x0, k).ravel()[whole.free]
    solve = shared.factorize(mine)
    solve.tolerance = 1e-14
    x, exact = solve.solve(rhs), spla.spsolve(matrix.tocsc(), rhs)
    error = x - exact
    relative = np.sqrt(error @ (matrix @ error)) / np.sqrt(exact @ (matrix @ exact))
    expected = matrix[:, shared.layout().rows].T.tocsr()  # the whole's columns: its rows, bit for bit
    expected.sort_indices()
    bits = all(np.array_equal(getattr(mine, a), getattr(expected, a)) for a in ("indptr", "indices", "data"))
    rows = comm.gather(f"{{mine.shape[0]}} {{matrix.shape[0]}} {{relative}} {{solve.converged[0]}} {{solve.iterations[0]}} "
                       f"{{bits and mine.format == 'csr' and len(shared.assembler.keep) < 0.7 * model.lattice.n_bonds}}")
    if comm.Get_rank() == 0:
        print("\\n".join(rows))
""")


@needs_mpiexec
def test_two_ranks_solve_a_0_1_design_s_tangent_from_their_own_rows(tmp_path):
    """The 0-1 design (solid bands, void 1e-3: bonds 1e-18 as stiff between void particles) on 2
    ranks, each assembling only its rows (the whole tangent's, bit for bit, from the bonds that
    reach them): PETSc's solve is the LU's of the whole in the energy norm."""
    needs_petsc()
    rows = on_two_ranks(tmp_path, "zero_one", ZERO_ONE_SCRIPT)
    assert len(rows) == 2 and sum(int(r[0]) for r in rows) == int(rows[0][1])  # the rows divide
    for local, n, relative, converged, iterations, own_rows in rows:
        assert 0.3 * int(n) < int(local) < 0.7 * int(n)
        assert float(relative) <= 1e-8 and converged == "True" and 1 < int(iterations) < 200
        assert own_rows == "True"  # the whole tangent's rows, bit for bit, from a pattern of those rows alone


@needs_mpiexec
def test_a_run_by_petsc_on_two_ranks_follows_one_rank_s_c_history(tmp_path):
    needs_petsc()
    one, two = deto_run(tmp_path, "one", "petsc"), deto_run(tmp_path, "two", "petsc", ranks=2)
    assert len(one) == len(two) == 8
    np.testing.assert_allclose(two, one, rtol=1e-9)


def test_petsc4py_loads_on_lammps_s_mpi_here():
    """What deto check's probe finds in this environment (PETSc built on the mpich wheel's MPI)."""
    needs_petsc()
    assert tangent.petsc_mpi_mismatch() is None


def test_mumps_where_petsc_has_it_is_the_direct_solution(rng):
    needs_petsc()
    if not tangent.has_mumps():
        pytest.skip("this PETSc has no MUMPS (the PyPI build without Fortran has not)")
    model = resolve_model(beam_case(30, 10))
    k = model.bond_stiffness(rng.uniform(0.2, 1.0, model.lattice.n_particles))
    predictor = NewtonPredictor(model, "mumps")
    matrix = predictor.potential.tangent(model.lattice.positions, k)
    rhs = model.force.ravel()[predictor.free].astype(float)
    exact = spla.spsolve(matrix.tocsc(), rhs)
    assert np.linalg.norm(predictor.factorize(matrix).solve(rhs) - exact) <= 1e-10 * np.linalg.norm(exact)


# how the solver is chosen: no PETSc needed


def _dict(nelx, nely, **solver):
    return {"name": "b", "geometry": {"nelx": nelx, "nely": nely}, "supports": [{"select": "xmin", "fix": "xy"}],
            "loads": [{"select": "xmax", "force": [0, -1]}], "solver": solver}


def test_auto_takes_petsc_on_several_ranks_where_petsc4py_is_installed(monkeypatch):
    monkeypatch.setattr(tangent, "petsc_installed", lambda: True)
    monkeypatch.setattr(tangent, "petsc_mpi_mismatch", lambda: None)
    monkeypatch.setattr(memory, "available_bytes", lambda: 1e12)
    small, big = memory.ModelSize(2_000, 6_000, 2), memory.ModelSize(201_420, 602_000, 2)
    assert memory.predictor_preference(big, 2) == ["petsc", "lu", "amg"]
    assert memory.predictor_preference(small, 2) == ["lu", "petsc", "amg"]  # an LU of it takes a few ms
    assert memory.predictor_preference(big, 1) == ["lu", "petsc", "amg"]  # one rank: PETSc where no LU fits
    assert memory.predictor_holds(big, 2) == "petsc" and memory.predictor_holds(big, 1) == "lu"
    case = case_from_dict(_dict(220, 118))
    plan = memory.plan(case, big, 2)
    assert plan.estimate.holds == "petsc" and not plan.changed
    assert memory.predictor_choice(case, plan).startswith("petsc (PETSc's CG with GAMG")
    assert "auto on 2 ranks with petsc4py installed" in memory.predictor_choice(case, plan)
    # PETSc's share divides between the ranks; the replicated model does not
    one, two, four = (memory.peak_bytes_per_rank(big, "lammps", "petsc", ranks=r) for r in (1, 2, 4))
    fire = memory.peak_bytes_per_rank(big, "lammps", "fire", ranks=4)
    assert one > two > four > fire and np.isclose(one - two, 2 * (two - four))


def test_without_petsc4py_several_ranks_say_what_installs_it(monkeypatch, capsys):
    monkeypatch.setattr(tangent, "petsc_installed", lambda: False)
    monkeypatch.setattr(memory, "available_bytes", lambda: 1e12)
    big = memory.ModelSize(201_420, 602_000, 2)
    assert memory.predictor_preference(big, 2) == ["lu", "amg"]
    case = case_from_dict(_dict(20, 8))
    why = memory.predictor_choice(case, memory.plan(case, big, 2))
    assert why.startswith("lu (SuperLU on every rank): auto on 2 ranks without petsc4py")
    assert "pip install petsc" in why
    monkeypatch.setattr("deto_lammps.solvers._SAID", [])

    class TwoRanks:  # rank 0 of 2 (the communicator is what says how many ranks share the run)
        def Get_size(self):
            return 2

        def Get_rank(self):
            return 0

        def bcast(self, value, root=0):
            return value

    assert predictor_solver(case, resolve_model(case), TwoRanks()) == "lu"
    assert "no distributed solver is installed" in capsys.readouterr().err
    for asked in ("petsc", "mumps"):
        case = case_from_dict(_dict(20, 8, predictor_solver=asked))
        with pytest.raises(CaseError, match=rf"'{asked}' needs petsc4py.*pip install petsc"):
            predictor_solver(case, resolve_model(case))


def test_the_row_layout_keeps_a_particle_s_components_together_and_gathers_the_whole():
    model = resolve_model(beam_case(30, 10))
    predictor = NewtonPredictor(model, "lu")
    particle = predictor.free // 2
    points = model.lattice.positions[particle]
    mine = {}
    for rank in range(3):
        comm = SimpleNamespace(Get_size=lambda: 3, Get_rank=lambda rank=rank: rank)
        mine[rank] = tangent.RowLayout(points, particle, comm)
    layout = mine[0]
    rows = np.concatenate([mine[r].rows for r in range(3)])
    assert np.array_equal(np.sort(rows), np.arange(len(particle)))  # every row once
    owner = np.empty(len(particle), dtype=int)
    for r in range(3):
        owner[mine[r].rows] = r
    assert all(len(set(owner[particle == p])) == 1 for p in np.unique(particle))  # a particle on one rank
    assert np.ptp(np.diff(layout.bounds)) <= 2  # equal shares, within a particle
    # the cut runs across the beam's length: each rank's particles a compact slab along x
    spans = [np.ptp(points[mine[r].rows, 0]) for r in range(3)]
    assert max(spans) < 0.5 * np.ptp(points[:, 0])
    v = np.arange(len(particle), dtype=float)
    layout.comm = SimpleNamespace(Allgatherv=lambda send, recv: recv[0].__setitem__(slice(None), v[layout.order]))
    np.testing.assert_array_equal(layout.gather(None), v)


# the LAMMPS engine's error steps and refinements without a predictor

EXACT_SCRIPT = textwrap.dedent("""
    import sys
    import numpy as np
    sys.path.insert(0, {tests!r})
    from conftest import beam_case
    from deto_lammps.setup.problem import resolve_model
    from deto_lammps.solvers import make_engine
    from deto_lammps.solvers.engine import Equilibrium, residual_step
    from deto_lammps.runtime.comm import world
    comm = world()
    case = beam_case(60, 20, force=-2.0, solver={{"predictor": False, "predictor_solver": "petsc"}})
    model = resolve_model(case)
    k = model.bond_stiffness(np.random.default_rng(3).uniform(0.2, 1.0, model.lattice.n_particles))
    with make_engine(case, model) as engine:
        built_lazily = getattr(engine, "_exact_tools", "eager") is None
        potential, free, solver = engine.exact_tangent()
        again = engine.exact_tangent()[2] is solver
        at = model.lattice.positions + 0.02 * np.random.default_rng(4).standard_normal(model.lattice.positions.shape)
        eq = Equilibrium(at, np.zeros(model.lattice.n_bonds), 0, 0.0)
        r, e = engine.error_step(k, eq)
        whole, whole_free, lu = engine._whole_tangent()
        _, exact = residual_step(whole, whole_free, k, eq, solver=lu)
        rows = potential.assembler.rows
        miss = np.abs(e - exact).max() / np.abs(exact).max()
        every = comm.gather(e)
        lines = comm.gather(f"{{comm.Get_rank()}} {{built_lazily and again}} {{type(solver).__name__ == 'SolveOnce'}} "
                            f"{{0 if rows is None else len(rows)}} {{len(free)}} {{miss}}")
    if comm.Get_rank() == 0:
        same = all(np.array_equal(every[0], y) for y in every)
        for line in lines:
            print(line, same)
""")


@needs_mpiexec
def test_without_a_predictor_two_ranks_solve_the_error_step_by_petsc_over_their_rows(tmp_path):
    """solver.predictor = false on 2 ranks: the LAMMPS engine's error step is PETSc's over the
    ranks' rows (each assembling its rows alone), built on first use, the whole LU's step to
    PETSc's tolerance, the same bits on every rank."""
    needs_petsc()
    rows = sorted(on_two_ranks(tmp_path, "exact", EXACT_SCRIPT))
    assert [r[0] for r in rows] == ["0", "1"]
    assert sum(int(r[3]) for r in rows) == int(rows[0][4])  # the rows divide between the ranks
    for _, lazily, once, mine, n_free, miss, same in rows:
        assert lazily == "True" and once == "True"
        assert 0.4 * int(n_free) < int(mine) < 0.6 * int(n_free)
        assert float(miss) < 1e-8
        assert same == "True"
