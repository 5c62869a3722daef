"""Displacement control: imposed support displacements, c = F.u - U_tot, reactions."""

import numpy as np
import pytest

from deto_lammps.mechanics.laws import LAW_NAMES
from deto_lammps.mechanics.reactions import nodal_forces, support_reactions
from deto_lammps.optim.objective import complementary_energy, sensitivity
from deto_lammps.optim.run import optimize
from deto_lammps.setup.case import CaseError, case_from_dict
from deto_lammps.setup.problem import resolve_model
from deto_lammps.solvers.exact import LinearEngine, NewtonEngine
from deto_lammps.solvers.lammps.engine import LammpsEngine

TIP = {"select": "right-mid", "fix": "y"}


def cantilever(control="displacement", nelx=8, nely=5, d=-0.05, force=-0.5, law="harmonic", a=10.0, **sections):
    """Left edge held; at mid-height of the free end an imposed displacement d (mm), a dead load
    (kN), or both on different particles (mixed)."""
    supports = [{"box": [0.0, 0.6, 0.0, 20.0], "fix": "xy"}]
    data = {"name": "cantilever", "geometry": {"nelx": nelx, "nely": nely},
            "material": {"law": law} | ({} if law == "harmonic" else {"a": a}), "supports": supports}
    if control in ("displacement", "mixed"):
        supports.append(dict(TIP, displacement=[0.0, d]))
    if control == "force":
        data["loads"] = [{"select": "right-mid", "force": [0.0, force]}]
    if control == "mixed":
        data["loads"] = [{"select": "top-middle", "force": [0.3 * force, force]}]
    for key, value in sections.items():
        data.setdefault(key, {}).update(value)
    return case_from_dict(data)


def objective(model, engine, chi):
    k = model.bond_stiffness(chi)
    eq = engine.solve(k)
    energy = model.bond_energy(k, eq.elongation)
    return complementary_energy(model.force, eq.positions - model.lattice.positions, energy), energy


@pytest.mark.parametrize("law", LAW_NAMES)
@pytest.mark.parametrize("control", ["force", "displacement", "mixed"])
def test_sensitivity_matches_finite_difference_newton(rng, control, law):
    """dc/dchi_i = -(p/chi_i) sum_j U_ij holds for every control mode (envelope theorem: the imposed
    displacements do not depend on chi) and every law, against central differences of the exact
    geometrically nonlinear equilibrium, at strains where the laws are nonlinear (a delta ~ 0.3)."""
    model = resolve_model(cantilever(control, law=law, d=-0.12, force=-0.3))
    engine = NewtonEngine(model, warm_start=False)
    chi = rng.uniform(0.4, 1.0, model.lattice.n_particles)
    c, energy = objective(model, engine, chi)
    if control == "displacement":
        assert c == pytest.approx(-energy.sum(), rel=1e-12)  # no dead loads: c = -U_tot
    dc = sensitivity(chi, model.lattice.bonds, energy, model.p)
    h = 1e-4
    for i in rng.choice(len(chi), 6, replace=False):
        e = np.zeros_like(chi)
        e[i] = h
        fd = (objective(model, engine, chi + e)[0] - objective(model, engine, chi - e)[0]) / (2 * h)
        assert dc[i] == pytest.approx(fd, rel=1e-6, abs=1e-9 * np.abs(dc).max())


@pytest.mark.parametrize("law,control", [(law, "displacement") for law in LAW_NAMES]
                         + [("harmonic", "mixed"), ("tanh", "mixed"), ("exp-compression-soft", "mixed")])
def test_sensitivity_matches_finite_difference_lammps(rng, law, control):
    model = resolve_model(cantilever(control, law=law, d=-0.12, force=-0.3))
    with LammpsEngine(model, min_style="cg", ftol=1e-10) as engine:
        chi = rng.uniform(0.4, 1.0, model.lattice.n_particles)
        _, energy = objective(model, engine, chi)
        dc = sensitivity(chi, model.lattice.bonds, energy, model.p)
        h = 1e-4
        for i in rng.choice(len(chi), 5, replace=False):
            e = np.zeros_like(chi)
            e[i] = h
            fd = (objective(model, engine, chi + e)[0] - objective(model, engine, chi - e)[0]) / (2 * h)
            assert dc[i] == pytest.approx(fd, rel=1e-5, abs=1e-7 * np.abs(dc).max())


@pytest.mark.parametrize("law", LAW_NAMES)
def test_lammps_matches_newton_under_displacement_control(rng, law):
    model = resolve_model(cantilever("displacement", law=law, d=-0.12))
    chi = rng.uniform(0.4, 1.0, model.lattice.n_particles)
    k = model.bond_stiffness(chi)
    exact = NewtonEngine(model).solve(k)
    with LammpsEngine(model, min_style="cg", ftol=1e-10) as engine:
        eq = engine.solve(k)
    np.testing.assert_allclose(eq.positions, exact.positions, atol=1e-8)
    held = model.fixed & (model.imposed != 0)
    np.testing.assert_allclose((eq.positions - model.lattice.positions)[held], model.imposed[held], atol=1e-12)
    np.testing.assert_allclose(support_reactions(model, k, eq), support_reactions(model, k, exact), atol=1e-7)


def test_linear_engine_under_displacement_control_is_clapeyron_and_the_small_strain_limit(rng):
    """Linear: U = 1/2 sum R.d over the imposed displacements (Clapeyron), U ~ d^2; and Newton's U/d^2
    tends to the linear one as d -> 0."""
    chi = None
    energies = {}
    for d in (-1e-2, -1e-5):
        model = resolve_model(cantilever("displacement", d=d))
        chi = rng.uniform(0.4, 1.0, model.lattice.n_particles) if chi is None else chi
        k = model.bond_stiffness(chi)
        lin = LinearEngine(model).solve(k)
        u_lin = model.bond_energy(k, lin.elongation).sum()
        r = nodal_forces(model, k, lin)
        assert u_lin == pytest.approx(0.5 * np.sum(r[model.fixed] * model.imposed[model.fixed]), rel=1e-10)
        newton = NewtonEngine(model).solve(k)
        energies[d] = (u_lin / d**2, model.bond_energy(k, newton.elongation).sum() / d**2)
    assert energies[-1e-2][0] == pytest.approx(energies[-1e-5][0], rel=1e-12)
    assert energies[-1e-5][1] == pytest.approx(energies[-1e-5][0], rel=1e-5)
    assert energies[-1e-2][1] != pytest.approx(energies[-1e-2][0], rel=1e-6)  # geometry matters at 1e-2


@pytest.mark.parametrize("engine", ["newton", "lammps"])
def test_reactions_balance_the_dead_loads(rng, engine):
    """Statics: the support reactions and the dead loads sum to zero (force and moment)."""
    model = resolve_model(cantilever("mixed", d=-0.05, force=-1.0))
    chi = rng.uniform(0.4, 1.0, model.lattice.n_particles)
    k = model.bond_stiffness(chi)
    with (NewtonEngine(model) if engine == "newton" else LammpsEngine(model, min_style="cg", ftol=1e-10)) as e:
        eq = e.solve(k)
    reactions = support_reactions(model, k, eq)
    np.testing.assert_allclose(reactions.sum(axis=0) + model.force.sum(axis=0), 0.0, atol=1e-8)
    r = nodal_forces(model, k, eq)
    total = r * model.fixed + model.force  # every external force on the deformed positions
    moment = np.sum(eq.positions[:, 0] * total[:, 1] - eq.positions[:, 1] * total[:, 0])
    assert abs(moment) < 1e-7


def test_reactions_match_lammps_fix_setforce(rng):
    """Our reaction of each support = minus the force LAMMPS' fix setforce removes from its group."""
    model = resolve_model(cantilever("mixed", d=-0.05, force=-1.0))
    chi = rng.uniform(0.4, 1.0, model.lattice.n_particles)
    k = model.bond_stiffness(chi)
    with LammpsEngine(model, min_style="cg", ftol=1e-10) as engine:
        eq = engine.solve(k)
        engine.session.command("run 0 post no")
        removed = {g: np.array([engine.session.global_fix(g, c) for c in range(2)])
                   for g in ("fixed_xy", "fixed_y")}
    ours = support_reactions(model, k, eq)  # supports[0] is the group fixed_xy, supports[1] fixed_y
    np.testing.assert_allclose(ours[0], -removed["fixed_xy"], atol=1e-9)
    assert ours[1][1] == pytest.approx(-removed["fixed_y"][1], abs=1e-9)


def test_optimisation_under_displacement_control_on_lammps_and_newton():
    """c = -U_tot at the imposed displacement: minimising it maximises the stored energy (the
    stiffest design). Both engines reach the same optimum; c improves on the uniform start."""
    settings = {"optimizer": {"damping": 0.3, "max_iterations": 200},
                "output": {"progress": False, "pictures": False, "dump_every": 0, "checkpoint_every": 0}}
    results = {e: optimize(cantilever("displacement", 16, 6, d=-0.1, **settings, solver={"engine": e}))
               for e in ("newton", "lammps")}
    newton, lammps = results["newton"], results["lammps"]
    assert newton.converged and lammps.converged
    assert newton.c < 0 and newton.c < 1.5 * newton.history[0]["c"]  # stored energy up by > 50 %
    assert lammps.c == pytest.approx(newton.c, rel=1e-3)
    r = newton.summary()["reactions"]
    assert r[0]["fy"] == pytest.approx(-r[1]["fy"], rel=1e-6)


@pytest.mark.parametrize("support,message", [
    ({"select": "right-mid", "fix": "y", "displacement": [0.1, -0.1]}, "does not hold x"),
    ({"select": "right-mid", "fix": "y", "displacement": [0.0]}, "supports[1].displacement"),
])
def test_bad_displacements_are_refused(support, message):
    data = {"geometry": {"nelx": 8, "nely": 5}, "supports": [{"box": [0, 0.6, 0, 20], "fix": "xy"}, support]}
    with pytest.raises(CaseError, match=message.replace("[", r"\[").replace("]", r"\]")):
        resolve_model(case_from_dict(data))


def test_two_supports_imposing_different_displacements_on_one_particle_are_refused():
    data = {"geometry": {"nelx": 8, "nely": 5},
            "supports": [{"box": [0, 0.6, 0, 20], "fix": "xy"},
                         {"select": "right-mid", "fix": "y", "displacement": [0.0, -0.1]},
                         {"select": "right-mid", "fix": "xy", "displacement": [0.0, -0.2]}]}
    with pytest.raises(CaseError, match=r"supports\[2\] and supports\[1\] both hold the y component"):
        resolve_model(case_from_dict(data))


def test_no_loads_and_no_displacement_is_refused():
    data = {"geometry": {"nelx": 8, "nely": 5}, "supports": [{"box": [0, 0.6, 0, 20], "fix": "xy"}]}
    with pytest.raises(CaseError, match="nothing loads the structure"):
        case_from_dict(data)


def test_a_lattice_with_an_internal_mechanism_under_imposed_displacement_is_refused_not_a_traceback():
    """Two particles wide, a hexagonal lattice is two triangles joined at one particle: the upper
    one turns freely about it, so the uniform design's linear stiffness is singular and the
    reaction scale of the imposed displacement has no estimate (found by tests/test_fuzz_cli.py)."""
    data = {"geometry": {"nelx": 2, "nely": 4},
            "supports": [{"select": "bottom-left", "fix": "xy", "displacement": [0.0, 1.0]},
                         {"select": "bottom-right", "fix": "y"}]}
    with pytest.raises(CaseError, match="internal mechanism"):
        resolve_model(case_from_dict(data))
