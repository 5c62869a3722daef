"""The exact engine on the loading path: a solve from rest that strains a solid bond beyond
PATH_CHECK_STRAIN is followed in increments and says so; a curve that ends on a Newton stall says
stall, never snap-back."""

import numpy as np
import pytest
from conftest import cantilever3d_case
from test_displacement_control import cantilever

from deto_lammps.apps.curves import trace
from deto_lammps.setup.problem import build_problem, resolve_model
from deto_lammps.solvers.engine import EquilibriumError
from deto_lammps.solvers.exact import PATH_CHECK_STRAIN, NewtonEngine
from deto_lammps.solvers.path import LimitLoadError, largest_solid_strain


def fcc_cantilever(load: float):
    """The 12 x 4 x 4 FCC cantilever at its uniform start chi = 0.3 under ``load`` kN: its model
    and bond stiffness."""
    case = cantilever3d_case(12, 4, 4, force=-load, optimizer={"f": 0.3})
    model = resolve_model(case)
    return model, model.bond_stiffness(build_problem(case).initial_chi())


def followed_in(model, k, steps: int):
    """The equilibrium at the full load with the load raised in ``steps`` equal increments, each
    Newton solve started from the last (an independent route along the path)."""
    newton, x = NewtonEngine(model), model.lattice.positions
    for s in np.linspace(1.0 / steps, 1.0, steps):
        eq = newton.equilibrium_from(x, k, float(s))
        x = eq.positions
    return eq


def test_a_solve_from_rest_off_the_path_is_followed_in_increments_and_says_so():
    """At 0.2 kN (below the limit point near 0.34 kN, so the path is unique) Newton in one go from
    rest lands 0.74 mm from the path state, at 21.9 % strain; the engine follows the load instead,
    ends on the state 40 increments reach, and reports it."""
    model, k = fcc_cantilever(0.2)
    rest = NewtonEngine(model).equilibrium_from(model.lattice.positions, k, 1.0)
    path = followed_in(model, k, 40)
    assert np.abs(rest.positions - path.positions).max() > 0.5  # the case still shows what is tested
    engine = NewtonEngine(model)
    eq = engine.solve(k)
    assert np.abs(eq.positions - path.positions).max() < 1e-6
    assert eq.route == "followed"
    assert "lay off the path" in eq.route_note and "21.9 %" in eq.route_note, eq.route_note
    assert engine.new_warnings() == [eq.route_note] and engine.new_warnings() == []


def test_a_small_strain_solve_stays_direct():
    model, k = fcc_cantilever(0.05)
    eq = NewtonEngine(model).solve(k)
    assert largest_solid_strain(model, k, eq) < PATH_CHECK_STRAIN
    assert eq.route == "direct" and eq.route_note is None


def test_the_1_kn_cantilever_is_not_left_on_the_43_percent_state():
    """At 1 kN Newton from rest lands on a 42.8 % state, 4.3 mm from the 52 % one that the load
    followed (and LAMMPS) reach; the engine follows the load through the snap-through near 0.36
    kN to where a solid bond passes 50 %, and says so instead of returning the 43 % state."""
    model, k = fcc_cantilever(1.0)
    rest = NewtonEngine(model).equilibrium_from(model.lattice.positions, k, 1.0)
    assert largest_solid_strain(model, k, rest) == pytest.approx(0.428, abs=5e-3)
    with pytest.raises(LimitLoadError) as err:
        NewtonEngine(model).solve(k)
    text = str(err.value)
    assert "the solve from rest strained a solid bond 42.8 %" in text, text
    assert "past the 50 %" in text and "snap-through" in text, text


class StallsBeyond:
    """The Newton engine, made to stall (not converge) beyond ``scale`` of the load."""

    path_gives_up = True

    def __init__(self, model, scale: float):
        self.newton, self.scale = NewtonEngine(model), scale

    def equilibrium_from(self, start, k, load, path=False):
        if load > self.scale:
            raise EquilibriumError("Newton stalled at |f| = 1.4e-06 kN after 16 iterations (no halving of the "
                                   "residual in 15): no equilibrium near this state")
        return self.newton.equilibrium_from(start, k, load, path)

    def error_step(self, *args, **kwargs):
        return self.newton.error_step(*args, **kwargs)


@pytest.mark.parametrize("control", ["displacement", "force"])
def test_a_stall_on_a_stiff_curve_is_reported_as_a_stall_not_a_snap_back(rng, control):
    model = resolve_model(cantilever(control, 10, 5, d=-0.6, force=-0.3))
    chi = rng.uniform(0.5, 1.0, model.lattice.n_particles)
    curve = trace(StallsBeyond(model, 0.5), model, chi, 0.6 if control == "displacement" else 0.3, 6)
    assert curve.ended_by == "stall" and curve.summary()["ended_by"] == "stall"
    assert "a stall" in curve.ended and "no snap-back was seen" in curve.ended, curve.ended
    assert "jumps to another branch" not in curve.ended
    assert curve.rows[-1]["scale"] == pytest.approx(0.5)

