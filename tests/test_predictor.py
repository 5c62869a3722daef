"""The Newton predictor that starts far-from-equilibrium FIRE solves (solvers/predictor.py)."""

import numpy as np
import pytest
from conftest import beam_case

from deto_lammps.setup.problem import resolve_model
from deto_lammps.solvers.exact import LinearEngine, NewtonEngine
from deto_lammps.solvers.lammps.engine import LammpsEngine
from deto_lammps.solvers.predictor import NewtonPredictor


def test_predictor_from_the_lattice_is_the_linear_solution(rng):
    """From rest, one predictor step is K u = F on the undeformed bond directions: the linear engine."""
    model = resolve_model(beam_case(12, 5, force=-0.5))
    k = model.bond_stiffness(rng.uniform(0.2, 1.0, model.lattice.n_particles))
    predicted = NewtonPredictor(model).predict(model.lattice.positions, k, 1.0, max_steps=1)
    linear = LinearEngine(model).solve(k)
    scale = np.abs(linear.positions - model.lattice.positions).max()
    np.testing.assert_allclose(predicted, linear.positions, rtol=0, atol=1e-10 * scale)


def test_predictor_error_is_the_geometric_nonlinearity():
    """From the equilibrium of one design, a step for a changed design lands near the new
    equilibrium (the exact one, by Newton); what it misses is the geometric nonlinearity, so the
    miss relative to the distance shrinks in proportion to the load (a linear step is exact
    for small displacements: the test fails for a predictor with any other error)."""
    misses = []
    for force in (0.2, 0.05):
        rng = np.random.default_rng(7)
        model = resolve_model(beam_case(12, 5, force=-force))
        chi = rng.uniform(0.3, 1.0, model.lattice.n_particles)
        newton = NewtonEngine(model)
        old = newton.solve(model.bond_stiffness(chi)).positions
        k = model.bond_stiffness(np.clip(chi + rng.uniform(-0.2, 0.2, chi.shape), 0.1, 1.0))
        new = newton.solve(k).positions
        predicted = NewtonPredictor(model).predict(old, k, 1.0, max_steps=1)
        misses.append(np.abs(predicted - new).max() / np.abs(old - new).max())
    assert misses[0] < 0.2
    assert 0.15 < misses[1] / misses[0] < 0.35  # 1/4 for a quarter of the load


def test_predictor_steps_converge_like_newton(rng):
    """Three steps from rest reach the exact nonlinear equilibrium: the first is the linear
    solution, the next two converge quadratically."""
    model = resolve_model(beam_case(12, 5, force=-0.5))
    k = model.bond_stiffness(rng.uniform(0.3, 1.0, model.lattice.n_particles))
    exact = NewtonEngine(model).solve(k).positions
    one, three = (NewtonPredictor(model).predict(model.lattice.positions, k, 1.0, max_steps=n) for n in (1, 3))
    scale = np.abs(exact - model.lattice.positions).max()
    miss_one, miss_three = np.abs(one - exact).max(), np.abs(three - exact).max()
    assert miss_one > 1e-3 * scale
    assert miss_three < 1e-6 * scale and miss_three < 1e-3 * miss_one  # quadratic: ~miss_one^2 / scale


@pytest.mark.parametrize("fixes", [("xy", "y"), ("xy", "xy")])
def test_lammps_with_the_predictor_reaches_the_same_equilibrium_in_fewer_steps(rng, fixes):
    """At the default tolerance: FIRE only removes the geometric nonlinearity the step left."""
    model = resolve_model(beam_case(20, 7, force=-0.2, fixes=fixes))
    k = model.bond_stiffness(rng.uniform(0.2, 1.0, model.lattice.n_particles))
    exact = NewtonEngine(model).solve(k)
    runs = {}
    for predictor in (True, False):
        with LammpsEngine(model, ftol=3e-4, predictor="lu" if predictor else None) as engine:
            runs[predictor] = engine.solve(k)
            assert engine.predictions == int(predictor)
    for eq in runs.values():
        np.testing.assert_allclose(eq.positions, exact.positions, atol=5e-3 * np.abs(exact.positions - model.lattice.positions).max())
    assert runs[True].iterations < 0.5 * runs[False].iterations


def test_no_prediction_near_equilibrium_or_for_nonlinear_laws(rng):
    model = resolve_model(beam_case(12, 5, force=-0.5))
    k = model.bond_stiffness(rng.uniform(0.2, 1.0, model.lattice.n_particles))
    with LammpsEngine(model, ftol=1e-8) as engine:
        engine.solve(k)
        engine.solve(k * (1 + 1e-3))  # the residual at the start is ~1e-3 of the load: FIRE alone
        assert engine.predictions == 1
    with LammpsEngine(resolve_model(beam_case(12, 5, force=-0.5, material={"law": "tanh", "a": 40.0}))) as tanh:
        assert tanh.predictor is None


def test_the_engine_solves_with_the_predictor_it_is_given(rng):
    """The predictor is the caller's (make_engine builds the case's): the engine starts from it."""
    from deto_lammps.solvers import make_engine

    model = resolve_model(beam_case(12, 5, force=-0.5))
    k = model.bond_stiffness(rng.uniform(0.2, 1.0, model.lattice.n_particles))
    given = NewtonPredictor(model, "amg")
    with LammpsEngine(model, ftol=1e-8, predictor=given) as engine:
        engine.solve(k)
        assert engine.predictor is given and engine.predictions == 1 and given.solves > 0
    for on, solver in ((True, "amg"), (False, "lu")):
        case = beam_case(12, 5, force=-0.5, solver={"engine": "lammps", "predictor": on, "predictor_solver": solver})
        with make_engine(case, model) as engine:
            assert (engine.predictor.solver == solver) if on else engine.predictor is None


def _design_pair(rng, force=-0.2, spread=0.01):
    """A beam, a design's exact equilibrium and a nearby design (a later design iteration's change)."""
    model = resolve_model(beam_case(20, 7, force=force))
    chi = rng.uniform(0.3, 1.0, model.lattice.n_particles)
    newton = NewtonEngine(model)
    old = newton.solve(model.bond_stiffness(chi)).positions
    k = model.bond_stiffness(np.clip(chi + rng.uniform(-spread, spread, chi.shape), 0.1, 1.0))
    return model, chi, old, k, newton.solve(k).positions


def test_a_chord_step_on_an_older_factorisation_lands_near_the_new_equilibrium(rng):
    """Factorised for one design, a chord step for the next one removes most of the distance to
    its exact equilibrium (a Newton step on a slightly wrong tangent), and a fresh factorisation
    follows after CHORD_REFRESH steps."""
    from deto_lammps.solvers import predictor as module

    model, chi, old, k, new = _design_pair(rng)
    predictor = NewtonPredictor(model)
    predictor.correct(old, model.bond_stiffness(chi) * (1 + 1e-3), 1.0, 0.0)  # factorises for the old design
    assert predictor.factorizations == 1
    stepped = predictor.correct(old, k, 1.0, 0.0)
    assert predictor.factorizations == 1 and predictor.chord_steps == 2
    assert np.abs(stepped - new).max() < 0.1 * np.abs(old - new).max()
    for _ in range(module.CHORD_REFRESH):
        predictor.correct(old, k, 1.0, 0.0)
    assert predictor.factorizations == 2


def test_a_chord_step_that_would_move_too_far_is_refused(rng):
    """Past the move bound (a tangent factorised for another design can point anywhere where the
    stiffness changed by orders of magnitude) no step is taken, on the tangent nor on its axial
    part; within it the same step is taken."""
    model, chi, old, k, new = _design_pair(rng)
    distance = np.abs(old - new).max() / model.lattice.diameter
    predictor = NewtonPredictor(model, chord_max_move=0.5 * distance)
    assert predictor.correct(old, k, 1.0, 0.0) is None
    assert predictor.factorizations == 2 and predictor.chord_steps == 0  # the tangent, then its axial part
    assert NewtonPredictor(model, chord_max_move=2 * distance).correct(old, k, 1.0, 0.0) is not None


def test_the_chord_state_of_a_checkpoint_gives_the_same_steps(rng):
    """Restored from ``chord_state`` (what checkpoint.npz keeps), a new predictor refactorises the
    same matrix and takes bit for bit the same chord step as the one that went on."""
    model, chi, old, k, new = _design_pair(rng)
    going_on = NewtonPredictor(model)
    going_on.correct(old, model.bond_stiffness(chi) * (1 + 1e-3), 1.0, 0.0)
    going_on.commit()
    restored = NewtonPredictor(model)
    restored.restore_chord_state({name: np.array(value) for name, value in going_on.chord_state().items()})
    np.testing.assert_array_equal(restored.correct(old, k, 1.0, 0.0), going_on.correct(old, k, 1.0, 0.0))
    assert restored.factorizations == 1


def test_lammps_with_chord_steps_stops_closer_to_the_exact_equilibrium(rng):
    """A warm solve of the next design, near enough for no Newton prediction: with the chord step
    FIRE starts so near the exact equilibrium that it ends far nearer than FIRE alone at the same
    tolerance, in a fraction of the steps (measured: 1 step and 4e-8 to 6e-6 mm against 210 and 1e-4 mm)."""
    model, chi, old, k, new = _design_pair(rng, spread=0.003)  # a start FIRE alone takes ~200 steps from
    runs = {}
    for chord in (True, False):
        with LammpsEngine(model, ftol=3e-4, chord_steps=chord) as engine:
            engine.solve(model.bond_stiffness(chi))
            runs[chord] = engine.solve(k)
    miss = {chord: np.abs(eq.positions - new).max() for chord, eq in runs.items()}
    assert miss[True] < 0.1 * miss[False]
    assert runs[True].iterations < 0.1 * runs[False].iterations


def test_newton_steps_finish_a_minimisation_that_fire_left_on_its_cap(rng):
    """FIRE capped at 20 steps cannot reach a tight tolerance from a nearby design's equilibrium;
    the engine then takes line-searched Newton steps from where FIRE stopped (``_rescue``) and
    the equilibrium is the exact one. FIRE alone, with the same cap, fails (the test's control)."""
    from deto_lammps.solvers import EquilibriumError

    model, chi, old, k, new = _design_pair(rng, spread=0.003)
    scale = np.abs(new - model.lattice.positions).max()
    with LammpsEngine(model, ftol=1e-10, chord_steps=False) as warm:  # the previous design's state
        warm.solve(model.bond_stiffness(chi))
        start = warm.session.positions()
    with LammpsEngine(model, ftol=1e-10, max_iterations=20, chord_steps=False) as engine:
        engine.set_positions(start)
        rescues = engine.session.rescues
        eq = engine.equilibrium_from(None, k, 1.0)
        assert engine.session.rescues == rescues + 1 and engine.predictions == 0
    assert eq.residual <= 1e-10 * model.load_scale
    np.testing.assert_allclose(eq.positions, new, rtol=0, atol=1e-7 * scale)
    with LammpsEngine(model, ftol=1e-10, max_iterations=20, predictor=None) as fire_alone:
        fire_alone.set_positions(start)
        with pytest.raises(EquilibriumError, match="stopped after"):
            fire_alone.equilibrium_from(None, k, 1.0)
