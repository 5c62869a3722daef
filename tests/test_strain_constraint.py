"""The bond-strain constraint ([[constraints]] kind = "strain"): its sensitivity against central
differences (Newton, every law, force and displacement control; the linear engine) and LAMMPS's
against Newton's, its strains against a uniform bar's, void bonds that do not constrain, its
refusals, and an MMA run's summary entry and history column.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import beam_dict
from test_objectives import Setup as ObjectiveSetup

from deto_lammps.errors import CaseError
from deto_lammps.io.history import read_history
from deto_lammps.mechanics.laws import LAW_NAMES
from deto_lammps.mechanics.strain import aggregate, largest_strain, relaxed_weights
from deto_lammps.optim.responses import RESPONSES, response_of
from deto_lammps.optim.responses.strain import StrainResponse
from deto_lammps.optim.run import optimize
from deto_lammps.setup.case import case_from_dict
from deto_lammps.setup.problem import build_problem
from deto_lammps.solvers import make_engine

QUIET = {"pictures": False, "progress": False}
# Central differences at test_objectives.H = 1e-4: measured over every law and both controls, the
# largest |FD - gradient| / max |gradient| was 5.7e-7 at the default P = 24; at P = 8, 4e-7 but for
# morse under force control at its most sensitive particle: 2.6e-6, the truncation error (2.7e-4
# at H = 1e-3: it scales as H^2). A
# smaller H does not help: Newton's warm start from the last equilibrium leaves an error of its
# tolerance, which a difference at H = 1e-5 already reads as 1e-6. The linear engine: 1e-9. A
# gradient without the weight's explicit part, or with the adjoint's sign flipped, is off by O(1).
FD_TOL = {"newton": 5e-6, "linear": 2e-7}


def strained_beam(force=-0.3, law="harmonic", control="force", engine="newton", limit=0.01, **solver):
    """A short simply supported beam under a load at its top middle (or an imposed displacement
    there), MMA with the density filter, a volume and a strain constraint."""
    d = beam_dict(nelx=10, nely=4, force=force, optimizer={"method": "mma", "filter": "density", "max_iterations": 2},
                  constraints=[{"kind": "volume", "limit": 0.5}, {"kind": "strain", "limit": limit}],
                  solver={"engine": engine, **solver},
                  material={"law": law} if law == "harmonic" else {"law": law, "a": 5.0}, output=QUIET)
    if control == "displacement":
        del d["loads"]
        d["supports"].append({"select": "top-middle", "fix": "y", "displacement": [0.0, -0.1]})
    return d


class Setup(ObjectiveSetup):
    """A case's problem, engines and its strain constraint (the response differentiated), at a
    random grey design (``test_objectives.Setup``: value, gradient, fd_error at its H = 1e-4)."""

    def __init__(self, data, seed=1):
        super().__init__(data, seed)
        self.response = next(c for c in self.optimisation.goals.constraints if c.kind == "strain")


@pytest.fixture
def setup():
    """Setup(data, seed), each closed at the end of the test."""
    made: list[Setup] = []
    yield lambda data, seed=1: made.append(Setup(data, seed)) or made[-1]
    for s in made:
        s.close()


# --- 1. the sensitivity ---------------------------------------------------------------------------

@pytest.mark.parametrize("control", ["force", "displacement"])
@pytest.mark.parametrize("law", LAW_NAMES)
def test_sensitivity_matches_finite_differences_on_newton(setup, law, control):
    s = setup(strained_beam(law=law, control=control))
    err, g = s.fd_error()
    assert np.max(np.abs(g)) > 0
    assert err <= FD_TOL["newton"], f"{law}, {control} control: relative FD error {err:.2e}"


def test_sensitivity_matches_finite_differences_on_the_linear_engine(setup):
    s = setup(strained_beam(engine="linear"))
    assert s.evaluate(s.chi).equilibria[0].small_displacement
    err, _ = s.fd_error()
    assert err <= FD_TOL["linear"], f"relative FD error {err:.2e}"


# LAMMPS's own value differenced: FIRE to ftol 1e-10 leaves a relative error of ~1e-9 in the
# value, which a difference at H turns into noise of ~1e-9 / H, too much at the H = 1e-4 above;
# at H = 1e-3 the truncation error O(H^2) dominates instead (plain central differences: 1.0e-5
# harmonic, 8.7e-6 tanh, of max |gradient|), and Richardson's extrapolation of steps H and 2H,
# (4 D(H) - D(2H)) / 3, leaves 1.2e-7 and 1.3e-7 (measured). A gradient without the weight's
# explicit part, or with the adjoint's sign flipped, is off by O(1).
LAMMPS_H = 1e-3
LAMMPS_FD_TOL = 1e-5


@pytest.mark.parametrize("law", ["harmonic", "tanh"])
def test_sensitivity_matches_finite_differences_on_lammps(setup, law):
    """FIRE alone (no predictor: the equilibria are LAMMPS's own minima), the strain constraint's
    sensitivity against central differences of its value, extrapolated."""
    s = setup(strained_beam(law=law, control="displacement", engine="lammps", ftol=1e-10, predictor=False))
    chi = s.chi
    ev = s.evaluate(chi)
    assert ev.equilibria[0].iterations > 10 and not ev.equilibria[0].small_displacement
    g = s.response.gradient(s.problem, s.engines, ev)

    def difference(i, h):
        plus, minus = chi.copy(), chi.copy()
        plus[i] += h
        minus[i] -= h
        return (s.value(plus) - s.value(minus)) / (2 * h)

    idx = np.r_[s.rng.choice(len(chi), 4, replace=False), np.argmax(np.abs(g))]
    fd = np.array([(4 * difference(i, LAMMPS_H) - difference(i, 2 * LAMMPS_H)) / 3 for i in idx])
    err = float(np.max(np.abs(fd - g[idx])) / np.max(np.abs(g)))
    assert err <= LAMMPS_FD_TOL, f"{law}: relative FD error {err:.2e} on LAMMPS"


@pytest.mark.parametrize("law", ["harmonic", "morse", "tanh"])
def test_lammps_sensitivity_agrees_with_newtons(setup, law):
    """FIRE alone (no predictor, which would hand LAMMPS Newton's solution) to ftol 1e-9, against
    Newton's exact sensitivity (checked by central differences above) at the same design. A
    finite difference of LAMMPS's own value is left out: FIRE's stopping point moves with the
    design by ~ftol, which a difference at H = 1e-4 turns into noise of ftol / H. Measured: the
    relative error of the sensitivity follows the equilibrium's, ~1e-8 at ftol 1e-9."""
    ftol = 1e-9
    newton = setup(strained_beam(law=law, control="displacement"))
    lammps = setup(strained_beam(law=law, control="displacement", engine="lammps", ftol=ftol, predictor=False))
    chi = newton.chi
    ev = lammps.evaluate(chi)
    assert ev.equilibria[0].iterations > 10 and not ev.equilibria[0].small_displacement  # LAMMPS's own minimum
    g_lammps = lammps.response.gradient(lammps.problem, lammps.engines, ev)
    g_newton = newton.gradient(chi)
    err = np.max(np.abs(g_lammps - g_newton)) / np.max(np.abs(g_newton))
    assert err <= 100 * ftol, f"{law}: LAMMPS sensitivity off by {err:.2e} of max |gradient|"
    assert lammps.response.value(lammps.problem, ev) == pytest.approx(newton.value(chi), rel=100 * ftol)


# --- 2. the strains against an independent computation -------------------------------------------

def uniform_bar(strain=1e-3, nelx=9, nely=4):
    """A hexagonal bar stretched along x by ``strain``: its two end columns at each end held in x
    at the affine displacement strain (x - x_left), one particle held in y. The affine stretch
    (horizontal bonds at ``strain``, the 60-degree bonds at rest, the bar narrowing) balances
    every free particle, so it is the exact equilibrium, nonlinear geometry included."""
    def column(x, u):
        return {"box": [x - 0.1, x + 0.1, -1.0, nely + 1.0], "fix": "x", "displacement": [u, 0.0]}

    left, right = 0.5, nelx - 0.5
    return {"name": "bar", "geometry": {"nelx": nelx, "nely": nely},
            "supports": [{"at": [left, 0.0], "fix": "xy"}, column(left, 0.0), column(left + 0.5, 0.5 * strain),
                         column(right - 0.5, (right - 0.5 - left) * strain), column(right, (right - left) * strain)],
            "optimizer": {"method": "mma", "filter": "density"},
            "constraints": [{"kind": "volume", "limit": 0.5}, {"kind": "strain", "limit": 0.01}],
            "solver": {"engine": "newton"}, "output": QUIET}


@pytest.mark.parametrize("engine", ["newton", "linear"])
def test_a_uniform_bar_has_the_applied_strain_in_every_axial_bond(setup, engine):
    applied = 1e-3
    s = setup({**uniform_bar(applied), "solver": {"engine": engine}})
    lattice = s.problem.lattice
    chi = np.ones(lattice.n_particles)
    ev = s.evaluate(chi)
    d = lattice.bond_vectors
    axial = np.abs(d[:, 1]) < 1e-9
    strain = ev.equilibria[0].elongation / lattice.diameter
    assert axial.sum() > 20
    np.testing.assert_allclose(strain[axial], applied, rtol=1e-7)
    np.testing.assert_allclose(strain[~axial], 0.0, atol=1e-7 * applied)
    report = s.response.report(s.problem, ev, s.response.value(s.problem, ev), 0.01)
    assert report["largest"] == pytest.approx(applied, rel=1e-7)
    # the p-norm of n equal strains (the others 0) at weight 1: applied n^(1/P)
    assert report["value"] == pytest.approx(applied * axial.sum() ** (1 / s.response.p_norm), rel=1e-6)


# --- 3. void bonds do not constrain ---------------------------------------------------------------

def test_void_bonds_do_not_constrain():
    """Two solid bonds at strain 1e-3 and one between void particles (chi_min = 1e-3) strained
    1000 times more: the aggregate hardly notices it, its weight is 1e-6, and ``largest`` skips it."""
    bonds = np.array([[0, 1], [1, 2], [3, 4]])
    chi = np.array([1.0, 1.0, 1.0, 1e-3, 1e-3])
    elongation = np.array([1e-3, -1e-3, 1.0])
    w = relaxed_weights(chi, bonds, 1.0)
    np.testing.assert_allclose(w, [1.0, 1.0, 1e-6])
    value, _, explicit = aggregate(chi, bonds, elongation, 1.0, 8.0, 1.0)
    solid_only, _, _ = aggregate(chi[:3], bonds[:2], elongation[:2], 1.0, 8.0, 1.0)
    assert value == pytest.approx(solid_only, rel=1e-6)
    assert abs(explicit[3]) < 1e-6 * abs(explicit[0])
    assert largest_strain(elongation, chi, bonds, 0.5) == pytest.approx(1e-3)
    # the weight vanishes as either end turns void
    for c in (0.1, 0.01, 1e-4):
        assert relaxed_weights(np.array([1.0, c]), bonds[:1], 1.0)[0] == pytest.approx(c)


def test_holds_is_judged_on_the_largest_strain(setup):
    """A limit between the true largest solid-bond strain and the aggregate above it: the
    constraint holds (the aggregate over-reads), and fails just below the largest."""
    s = setup(uniform_bar(1e-3))
    ev = s.evaluate(np.ones(s.problem.lattice.n_particles))
    value = s.response.value(s.problem, ev)
    assert value > 1.1e-3  # 30 axial bonds at 1e-3: 1e-3 30^(1/24) = 1.152e-3
    assert s.response.report(s.problem, ev, value, 1.05e-3)["holds"] is True
    assert s.response.report(s.problem, ev, value, 0.99e-3)["holds"] is False


# --- 4. refusals ----------------------------------------------------------------------------------

@pytest.mark.parametrize("change,words", [
    ({"optimizer": {"method": "oc", "filter": "sensitivity"}}, "strain constraint needs optimizer.method = 'mma'"),
    ({"optimizer": {"method": "mma", "filter": "sensitivity"}}, "needs optimizer.filter = 'density'"),
    ({"solver": {"engine": "lammps", "adjoint": "perturbed"}}, "takes solver.adjoint = 'tangent'"),
    ({"constraints": [{"kind": "volume", "limit": 0.5}, {"kind": "strain"}]}, "'strain' needs its limit"),
    ({"constraints": [{"kind": "volume", "limit": 0.5}, {"kind": "strain", "limit": 0.0}]}, "greater than 0"),
    ({"constraints": [{"kind": "volume", "limit": 0.5}, {"kind": "strain", "limit": -0.01}]}, "greater than 0"),
    ({"constraints": [{"kind": "volume", "limit": 0.5, "p_norm": 8}, {"kind": "strain", "limit": 0.01}]},
     "'volume' takes no p_norm"),
    ({"constraints": [{"kind": "volume", "limit": 0.5}, {"kind": "strain", "limit": 0.01, "p_norm": 1}]},
     "p_norm"),
    ({"constraints": [{"kind": "volume", "limit": 0.5}, {"kind": "strain", "limit": 0.01, "relaxation": 3}]},
     "constraints[1].relaxation = 3 must be below material.p = 2"),
    ({"constraints": [{"kind": "volume", "limit": 0.5}, {"kind": "strain", "limit": 0.01, "load_case": "other"}]},
     "constraints[1].load_case = 'other'"),
    ({"constraints": [{"kind": "volume", "limit": 0.5}, {"kind": "strain", "limit": 0.01, "limits": 1}]},
     "limits"),
])
def test_bad_strain_constraints_are_refused(change, words):
    data = strained_beam()
    for key, value in change.items():
        data[key] = {**data[key], **value} if isinstance(value, dict) else value
    with pytest.raises(CaseError) as err:
        case_from_dict(data)
    assert words in str(err.value)


def test_a_half_model_is_refused():
    data = strained_beam()
    data["geometry"] = {**data["geometry"], "symmetry": ["x = mid"]}
    with pytest.raises(CaseError, match="geometry.symmetry takes today's problem only"):
        case_from_dict(data)


def test_the_registry_builds_the_strain_response_and_names_unknown_kinds():
    case = case_from_dict(strained_beam(limit=0.02))
    problem = build_problem(case)
    spec = case.constraint_list[1]
    response = response_of(spec, problem, problem.names, "constraints[1]")
    assert isinstance(response, StrainResponse) and RESPONSES["strain"] is StrainResponse
    assert (response.load_case, response.p_norm, response.relaxation) == (0, 24.0, 1.0)
    assert response.limit_of(case, spec) == 0.02
    with pytest.raises(ValueError, match="'bogus' is no registered response; registered: .*strain"):
        response_of(spec.model_copy(update={"kind": "bogus"}), problem, problem.names, "constraints[1]")


# --- 5. a run -------------------------------------------------------------------------------------

def test_an_mma_run_reports_the_strain_constraint(tmp_path):
    """Two MMA iterations with the strain limit active (below the uniform start's aggregate): the
    summary's entry has the aggregate, the largest solid-bond strain and holds judged on it; the
    history has its column, and the error estimates an entry for it."""
    data = strained_beam(limit=0.004)
    result = optimize(case_from_dict(data), out=tmp_path / "run")
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    entry = summary["constraints"][1]
    assert entry["kind"] == "strain" and entry["unit"] == "1" and entry["limit"] == 0.004
    assert entry["value"] > 0 and entry["largest"] > 0
    assert entry["holds"] == (entry["largest"] <= 0.004 * (1 + 1e-4))
    assert summary["max_bond_strain"] == pytest.approx(entry["largest"], rel=1e-9)  # the run's own figure
    history = read_history(tmp_path / "run" / "history.csv")
    column = history["constraint_1"]
    assert len(column) == 2 and column[0] > 0.004  # active from the start
    assert entry["value"] == pytest.approx(column[1], rel=1e-6)  # the last design's, refined
    assert result.constraints[1]["largest"] == entry["largest"]
    assert summary["error_estimates"]["constraints"][1] is not None
