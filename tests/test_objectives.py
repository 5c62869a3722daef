"""Objectives, constraints, springs, MMA, the density filter and projection (issue 23).

Gradients against central finite differences of the responses themselves (every bond law,
Newton and linear engines, force and displacement control) and LAMMPS's against Newton's; the
density filter's and projection's chain rule; the published OC inverter; MMA against OC; resume
bit for bit; projection's black and white; minimum volume; every refusal; summary.json and
history.csv.
"""

from __future__ import annotations

import itertools
import json
import math
import re

import numpy as np
import pytest
from conftest import beam_dict

from deto_lammps.errors import CaseError
from deto_lammps.io.history import read_history
from deto_lammps.mechanics.laws import LAW_NAMES
from deto_lammps.optim.loop import design_iteration, evaluate_all, optimisation_of
from deto_lammps.optim.projection import grey_fraction
from deto_lammps.optim.run import optimize
from deto_lammps.setup.case import case_from_dict
from deto_lammps.setup.problem import build_problem
from deto_lammps.solvers import make_engine

QUIET = {"pictures": False, "progress": False}
NONLINEAR_LAWS = [law for law in LAW_NAMES if law != "harmonic"]

# Central differences at H: the truncation error is O(H^2 u''') and the noise ~ (Newton's residual
# floor, 1e-10 of the load) / H. Measured over every law, both controls, both loads: the largest
# |FD - gradient| / max |gradient| was 4.3e-7 on Newton (h = 1e-6 gives 3e-5, 1e-5 gives 5e-6:
# noise dominated) and 3e-8 on the linear engine. A gradient without the geometric stiffness in its
# adjoint is off by 1.4e-2 at 0.5 kN (3e-4 at 0.01 kN).
H = 1e-4
FD_TOL = {"newton": 2e-6, "linear": 2e-7}


def inverter(nelx=12, nely=6, force=0.01, **sections):
    """The force inverter: pushed along x at the middle of its left side (input spring 1 kN/mm),
    its output at the middle of the right side (spring 0.1 kN/mm) should move left."""
    d = {"name": "inv", "geometry": {"nelx": nelx, "nely": nely},
         "supports": [{"select": "bottom-left", "fix": "xy"}, {"select": "top-left", "fix": "xy"}],
         "loads": [{"select": "left-mid", "force": [force, 0.0]}],
         "springs": [{"select": "left-mid", "direction": "x", "stiffness": 1.0},
                     {"select": "right-mid", "direction": "x", "stiffness": 0.1}],
         "objective": {"kind": "displacement", "select": "right-mid", "direction": "x"},
         "optimizer": {"f": 0.3}, "solver": {"engine": "newton"}}
    for k, v in sections.items():
        d.setdefault(k, {}).update(v)
    return d


def displacement_controlled(displacement=0.2, **sections):
    """The inverter with its input imposed (a support displacement at left-mid, no dead load),
    keeping the output spring."""
    d = inverter(**sections)
    del d["loads"]
    d["supports"].append({"select": "left-mid", "fix": "x", "displacement": [displacement, 0.0]})
    d["springs"] = [d["springs"][1]]
    return d


def material(law):
    return {"law": law} if law == "harmonic" else {"law": law, "a": 5.0}


def posed(d, kind):
    """The case with objective ``kind``: 'displacement' as given, or 'compliance' (springs kept)."""
    if kind == "compliance":
        d = {**d, "objective": {"kind": "compliance"}}
    return d


class Setup:
    """A case's problem, engines and optimisation, and a random design to differentiate at."""

    def __init__(self, data, seed=1):
        self.case = case_from_dict(data)
        self.problem = build_problem(self.case)
        self.engines = [make_engine(self.case, m) for m in self.problem.models]
        self.optimisation = optimisation_of(self.case, self.problem)
        self.response = self.optimisation.goals.objective
        self.rng = np.random.default_rng(seed)
        self.chi = self.rng.uniform(0.3, 0.9, self.problem.lattice.n_particles)

    def close(self):
        for e in self.engines:
            e.close()

    def evaluate(self, chi):
        return evaluate_all(self.problem, self.engines, chi)

    def value(self, chi):
        return self.response.value(self.problem, self.evaluate(chi))

    def gradient(self, chi):
        return self.response.gradient(self.problem, self.engines, self.evaluate(chi))

    def fd_error(self, chi=None, n=8):
        """max over n random particles and the one of largest |gradient| of |central difference
        - gradient|, relative to max |gradient|; and the gradient."""
        chi = self.chi if chi is None else chi
        g = self.gradient(chi)
        idx = np.r_[self.rng.choice(len(chi), n, replace=False), np.argmax(np.abs(g))]
        fd = []
        for i in idx:
            plus, minus = chi.copy(), chi.copy()
            plus[i] += H
            minus[i] -= H
            fd.append((self.value(plus) - self.value(minus)) / (2 * H))
        return float(np.max(np.abs(np.array(fd) - g[idx])) / np.max(np.abs(g))), g


@pytest.fixture
def setup():
    made = []

    def make(data, seed=1):
        made.append(Setup(data, seed))
        return made[-1]

    yield make
    for s in made:
        s.close()


def nonlinearity(s, chi):
    """max |u - u_linear| / max |u_linear| of design ``chi``: how far the equilibrium of Setup
    ``s`` is from the small-displacement one (the same case, harmonic, on the linear engine)."""
    data = s.case.to_dict()
    data["material"] = {k: v for k, v in data["material"].items() if k not in ("law", "a")}  # its harmonic limit
    linear = Setup({**data, "solver": {"engine": "linear"}})
    try:
        x0 = s.problem.lattice.positions
        u = s.evaluate(chi).equilibria[0].positions - x0
        u_linear = linear.evaluate(chi).equilibria[0].positions - x0
        return float(np.abs(u - u_linear).max() / np.abs(u_linear).max())
    finally:
        linear.close()


# --- 1. finite differences: every law, Newton and linear, force and displacement control ------

@pytest.mark.parametrize("kind", ["displacement", "compliance"])
@pytest.mark.parametrize("law", LAW_NAMES)
@pytest.mark.parametrize("force", [0.01, 0.5])
def test_gradient_matches_finite_differences_under_force_control(setup, law, force, kind):
    data = posed(inverter(force=force, material=material(law)), kind)
    s = setup(data)
    if force == 0.5:  # nonlinear: far from the small-displacement response
        assert nonlinearity(s, s.chi) > 0.01
    err, g = s.fd_error()
    assert np.max(np.abs(g)) > 0
    assert err <= FD_TOL["newton"], f"{law}, {force} kN, {kind}: relative FD error {err:.2e}"


@pytest.mark.parametrize("kind", ["displacement", "compliance"])
@pytest.mark.parametrize("law", LAW_NAMES)
def test_gradient_matches_finite_differences_under_displacement_control(setup, law, kind):
    data = posed(displacement_controlled(0.2, material=material(law)), kind)
    s = setup(data)
    assert s.problem.model.displacement_controlled and not np.any(s.problem.model.force)
    assert nonlinearity(s, s.chi) > 0.01  # 0.2 mm is nonlinear
    err, _ = s.fd_error()
    assert err <= FD_TOL["newton"], f"{law}, {kind}: relative FD error {err:.2e}"


@pytest.mark.parametrize("kind", ["displacement", "compliance"])
@pytest.mark.parametrize("control", ["force", "displacement"])
def test_gradient_matches_finite_differences_on_the_linear_engine(setup, control, kind):
    data = inverter(solver={"engine": "linear"}) if control == "force" else \
        displacement_controlled(0.05, solver={"engine": "linear"})
    s = setup(posed(data, kind))
    err, _ = s.fd_error()
    assert err <= FD_TOL["linear"], f"{control} control, {kind}: relative FD error {err:.2e}"


def test_compliance_counts_the_springs_energy(setup):
    """c = F.u - U_bonds - U_springs: on the linear engine F.u / 2, springs included."""
    s = setup(posed(inverter(solver={"engine": "linear"}), "compliance"))
    ev = s.evaluate(s.chi)
    u = ev.equilibria[0].positions - s.problem.lattice.positions
    model = s.problem.model
    assert model.spring_energy(u) > 1e-3 * ev.c
    assert ev.c == pytest.approx(0.5 * float(np.sum(model.force * u)), rel=1e-9)
    assert ev.c == pytest.approx(float(ev.energies[0].sum()) + model.spring_energy(u), rel=1e-9)


@pytest.mark.parametrize("method", ["oc", "mma"])
def test_maximize_flips_the_sensitivity_the_update_uses(method):
    """The same design, minimised and maximised: the same objective, dc of opposite sign (to the
    bit), and the update moves u_out down in one case and up in the other."""
    steps, moved = {}, {}
    for goal in ("minimize", "maximize"):
        s = Setup(inverter(optimizer={"method": method}, objective={"goal": goal}))
        try:
            x = np.random.default_rng(4).uniform(0.2, 0.5, s.problem.lattice.n_particles)
            assert s.optimisation.goals.sense == (1.0 if goal == "minimize" else -1.0)
            steps[goal] = design_iteration(s.problem, s.engines, s.optimisation, x)
            moved[goal] = s.value(steps[goal].chi_next) - steps[goal].objective
        finally:
            s.close()
    assert steps["minimize"].objective == steps["maximize"].objective
    np.testing.assert_array_equal(steps["maximize"].dc, -steps["minimize"].dc)
    assert moved["minimize"] < 0 < moved["maximize"], moved


# --- 2. LAMMPS: the gradient at its equilibrium against Newton's exact one ---------------------

@pytest.mark.parametrize("control", ["force", "displacement"])
@pytest.mark.parametrize("law", LAW_NAMES)
def test_lammps_gradient_agrees_with_newtons(setup, law, control):
    """FIRE alone (no predictor, which would hand LAMMPS Newton's solution) to ftol 1e-9 at a
    nonlinear load or imposed displacement, every law. Measured: the relative gradient error
    follows the equilibrium's, <= 30 ftol (ftol 1e-7: 3e-6; 1e-8: 3e-7; 1e-9: 2e-8)."""
    ftol = 1e-9

    def data(**solver):
        if control == "force":
            return inverter(force=0.5, material=material(law), solver=solver)
        return displacement_controlled(0.2, material=material(law), solver=solver)

    newton = setup(data(engine="newton"))
    lammps = setup(data(engine="lammps", ftol=ftol, predictor=False))
    chi = newton.chi
    ev = lammps.evaluate(chi)
    eq = ev.equilibria[0]
    assert eq.iterations > 10 and eq.residual > 0 and not eq.small_displacement  # LAMMPS's own minimum
    g_lammps = lammps.response.gradient(lammps.problem, lammps.engines, ev)
    g_newton = newton.gradient(chi)
    assert nonlinearity(newton, chi) > 0.01
    err = np.max(np.abs(g_lammps - g_newton)) / np.max(np.abs(g_newton))
    assert err <= 100 * ftol, f"{law}: LAMMPS gradient off by {err:.2e} of max |gradient|"
    assert lammps.response.value(lammps.problem, ev) == pytest.approx(newton.value(chi), rel=100 * ftol)


@pytest.mark.parametrize("engine", ["newton", "lammps"])
def test_perturbed_adjoint_against_the_exact_one(setup, engine):
    """solver.adjoint = 'perturbed' (central differences of two equilibria under F +- eps L) against
    the exact tangent solve at the same design: its error is the central difference's O(eps^2)
    nonlinearity plus the equilibria's tolerance over eps, so with exact (Newton) equilibria and
    with LAMMPS at ftol 1e-9 (x 0.1 for the perturbed pair) it is small; benchmarks/adjoint.py measures it at the run's presets."""
    from deto_lammps.optim.adjoint import PerturbedAdjoint, adjoint_sensitivity, output_load
    from deto_lammps.solvers import make_engine

    s = setup(inverter(solver={"engine": engine, "ftol": 1e-9, "predictor": False}))
    ev = s.evaluate(s.chi)
    model, eq = s.problem.model, ev.equilibria[0]
    k = model.bond_stiffness(s.chi)
    load = output_load(model, s.response.particles, s.response.axis)
    exact = s.engines[0].adjoint(k, eq, load)
    perturbed = PerturbedAdjoint(s.case, model, make_engine)
    try:
        approx = perturbed.adjoint(k, eq, load)
    finally:
        perturbed.close()
    assert np.abs(exact).max() > 0
    err = np.abs(approx - exact).max() / np.abs(exact).max()
    g_exact = adjoint_sensitivity(model, s.chi, k, eq, exact)
    g_approx = adjoint_sensitivity(model, s.chi, k, eq, approx)
    g_err = np.abs(g_approx - g_exact).max() / np.abs(g_exact).max()
    assert err <= 1e-6 and g_err <= 1e-6, (err, g_err)  # measured 1.3e-7 and 3.7e-8 on both engines


# --- 3. density filter and projection: the chain rule x -> chi --------------------------------

@pytest.mark.parametrize("projection", [False, True])
@pytest.mark.parametrize("kind", ["displacement", "compliance"])
def test_density_filter_and_projection_chain_rule(setup, projection, kind):
    opt = {"filter": "density", "method": "mma"}
    if projection:
        opt |= {"projection": True, "beta": 4.0}
    data = posed(inverter(optimizer=opt), kind)
    data["passive"] = [{"circle": [3.0, 2.5, 1.2], "value": "void"}, {"box": [8.5, 10.5, 0.0, 1.5], "value": "solid"}]
    s = setup(data, seed=2)
    problem, design = s.problem, s.optimisation.design
    passive = ~problem.design
    assert problem.passive_solid.sum() > 0 and problem.passive_void.sum() > 0
    beta = 4.0
    x = s.rng.uniform(0.2, 0.9, problem.lattice.n_particles)
    chi = design.chi(x, beta)
    np.testing.assert_array_equal(chi[passive], problem.passive_chi)  # whatever x
    assert not np.allclose(chi[problem.design], x[problem.design])  # the map is not the identity
    # a sensitivity on the passive particles alone reaches no variable: their chi is fixed
    d_passive = np.where(passive, 1.0, 0.0)
    np.testing.assert_array_equal(design.backward(x, beta, d_passive, filtered=True), 0.0)

    def value(v):
        return s.value(design.chi(v, beta))

    g = design.backward(x, beta, s.gradient(chi), filtered=True)
    idx = np.r_[s.rng.choice(np.flatnonzero(problem.design), 8, replace=False),
                s.rng.choice(np.flatnonzero(passive), 4, replace=False), np.argmax(np.abs(g))]
    fd = []
    for i in idx:
        plus, minus = x.copy(), x.copy()
        plus[i] += H
        minus[i] -= H
        fd.append((value(plus) - value(minus)) / (2 * H))
    err = np.max(np.abs(np.array(fd) - g[idx])) / np.max(np.abs(g))
    assert err <= FD_TOL["newton"], f"projection {projection}, {kind}: relative FD error {err:.2e}"


# --- 4. the published classic mechanism OC on the 40 x 20 inverter ----------------------------

@pytest.fixture(scope="module")
def inverter_oc(tmp_path_factory):
    """The classic mechanism OC (move 0.1, damping 0.3, tol 1e-2, p = 2, rmin 1.5, f = 0.3) on the
    40 x 20 inverter, 0.01 kN, Newton, 400 iterations (~35 s)."""
    out = tmp_path_factory.mktemp("inverter_oc")
    case = case_from_dict(inverter(40, 20, material={"p": 2.0},
                                   optimizer={"method": "oc", "move": 0.1, "damping": 0.3, "tol": 1e-2,
                                              "rmin": 1.5, "max_iterations": 400},
                                   output={"zero_one": False, **QUIET}))
    return optimize(case, out=out), out


@pytest.mark.slow
def test_inverter_oc_reproduces_the_published_cycle(inverter_oc):
    """Published (an independent exact code): u_out = +0.0022 mm at the uniform start; after 400
    iterations it alternates about -0.0121 / -0.0110 mm, never meeting the stop rule. The
    figures are given to 0.1 um: within half of that."""
    result, out = inverter_oc
    assert result.status == "max_iterations" and result.iterations == 400
    h = read_history(out / "history.csv")
    u = h["objective"]
    assert len(u) == 400
    assert u[0] == pytest.approx(0.0022, abs=5e-5)
    tail = u[-20:]
    assert np.all(np.diff(np.sign(np.diff(tail))) != 0), "not a period-2 alternation"
    low, high = tail[::2], tail[1::2]
    if low.mean() > high.mean():
        low, high = high, low
    np.testing.assert_allclose(low, -0.0121, atol=5e-5)
    np.testing.assert_allclose(high, -0.0110, atol=5e-5)
    assert np.all(h["max_change"][-20:] > 1e-2)
    assert result.cycle_since is not None
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "max_iterations"
    assert summary["objective"]["kind"] == "displacement" and summary["objective"]["unit"] == "mm"
    assert summary["objective"]["value"] == pytest.approx(u[-1], rel=1e-9)


# --- 5. MMA against OC ------------------------------------------------------------------------

def test_mma_matches_oc_on_the_quick_beam():
    """cases/quick.toml's beam (30 x 10, f = 0.6), Newton: MMA's final c within 0.5 % of OC's."""
    runs = {}
    for method in ("oc", "mma"):
        data = beam_dict(30, 10, force=-1.0, solver={"engine": "newton"},
                         optimizer={"f": 0.6, "rmin": 1.5, "max_iterations": 300, "method": method},
                         output={"zero_one": False, **QUIET})
        runs[method] = optimize(case_from_dict(data))
    oc, mma = runs["oc"], runs["mma"]
    why = f"OC c = {oc.c:.6g} J in {oc.iterations} iterations, MMA c = {mma.c:.6g} J in {mma.iterations}"
    assert oc.status == "converged" and mma.status == "converged", why
    assert abs(mma.c / oc.c - 1) <= 5e-3, why
    assert mma.objective["kind"] == "compliance" and mma.objective["value"] == mma.c
    assert mma.constraints[0]["kind"] == "volume" and mma.constraints[0]["holds"], mma.constraints


@pytest.mark.slow
def test_mma_inverter_converges_beyond_ocs_best(inverter_oc):
    """The same 40 x 20 inverter by MMA (move 0.1, tol 1e-2): converges, with u_out at least as
    negative as the best OC reached in its 400 iterations."""
    oc, _ = inverter_oc
    oc_best = min(row["objective"] for row in oc.history)
    case = case_from_dict(inverter(40, 20, optimizer={"method": "mma", "move": 0.1, "tol": 1e-2, "max_iterations": 400},
                                   output={"zero_one": False, **QUIET}))
    mma = optimize(case)
    u = mma.objective["value"]
    why = f"MMA: {mma.status} in {mma.iterations} iterations, u_out = {u:.6g} mm; OC's best {oc_best:.6g} mm"
    assert mma.status == "converged", why
    assert u <= oc_best, why
    assert mma.constraints[0]["holds"], mma.constraints


# --- 6. resume bit for bit with MMA and with projection ---------------------------------------

def _resume_case(max_iterations, projection):
    opt = {"method": "mma", "f": 0.5, "max_iterations": max_iterations}
    if projection:
        opt |= {"filter": "density", "projection": True, "beta": 1.0, "beta_max": 8.0, "beta_every": 4}
    return case_from_dict(beam_dict(20, 8, solver={"engine": "newton"}, optimizer=opt,
                                    output={"checkpoint_every": 1, **QUIET}))


@pytest.mark.parametrize("projection", [False, True])
def test_resume_with_mma_is_bit_for_bit(tmp_path, projection):
    """A run stopped at its cap (9) and resumed to 20 gives the uninterrupted run's history,
    chi and summary exactly; a checkpoint stripped of the update rule's state (MMA's asymptotes
    and previous designs, beta) does not, so the state is what makes it so."""
    full, cut, stripped = tmp_path / "full", tmp_path / "cut", tmp_path / "stripped"
    a = optimize(_resume_case(20, projection), out=full)
    assert optimize(_resume_case(9, projection), out=cut).status == "max_iterations"
    optimize(_resume_case(9, projection), out=stripped)
    with np.load(stripped / "checkpoint.npz") as data:
        kept = {k: data[k] for k in data.files if not k.startswith(("updater_", "mma_"))}
        assert len(kept) < len(data.files)
    np.savez(stripped / "checkpoint.npz", **kept)
    b = optimize(_resume_case(20, projection), out=cut, resume=True)
    optimize(_resume_case(20, projection), out=stripped, resume=True)
    assert a.status == b.status == "max_iterations" and a.iterations == b.iterations == 20
    ha, hb, hc = (read_history(d / "history.csv") for d in (full, cut, stripped))
    assert ha.keys() == hb.keys()
    if projection:
        assert {"beta", "grey_fraction"} <= ha.keys()
        assert ha["beta"][8] == ha["beta"][9] == 4.0  # resumed in the middle of a beta stage
    for k in ha:
        if "seconds" not in k:
            np.testing.assert_array_equal(hb[k], ha[k], err_msg=k)
    np.testing.assert_array_equal(b.chi, a.chi)
    sa, sb = (json.loads((d / "summary.json").read_text()) for d in (full, cut))
    assert sa["objective"] == sb["objective"] and sa["constraints"] == sb["constraints"] and sa["c"] == sb["c"]
    np.testing.assert_array_equal(hc["c"][:9], ha["c"][:9])
    assert not np.array_equal(hc["c"][9:], ha["c"][9:])


# --- 7. projection reaches black and white ----------------------------------------------------

@pytest.mark.slow
def test_projection_reaches_black_and_white(tmp_path):
    """A 20 x 8 beam, density filter, MMA: with projection (beta 1 -> 32, doubled every 20
    iterations or when the design meets tol) the final grey fraction is below 0.05, without it
    well above; beta doubles, and the run converges only at beta_max."""
    out = tmp_path / "proj"
    base = {"method": "mma", "f": 0.5, "filter": "density", "max_iterations": 400}
    runs = {}
    for projection in (True, False):
        opt = base | ({"projection": True, "beta": 1.0, "beta_max": 32.0, "beta_every": 20} if projection else {})
        case = case_from_dict(beam_dict(20, 8, force=-0.1, solver={"engine": "newton"}, optimizer=opt,
                                        output={"zero_one": False, **QUIET}))
        runs[projection] = optimize(case, out=out if projection else None)
    on, off = runs[True], runs[False]
    chi_min = case.optimizer.chi_min
    assert off.status == "converged" and grey_fraction(off.chi, chi_min) > 0.2
    assert on.status == "converged", on.error
    h = read_history(out / "history.csv")
    assert h["grey_fraction"][-1] == pytest.approx(grey_fraction(on.chi, chi_min), rel=1e-8)
    assert h["grey_fraction"][-1] < 0.05
    beta, change, tol = h["beta"], h["max_change"], case.optimizer.tol
    stages = [beta[0]] + [b for prev, b in itertools.pairwise(beta) if b != prev]
    assert stages == [1.0, 2.0, 4.0, 8.0, 16.0, 32.0]
    since, early = 0, 0
    for i in range(1, len(beta)):
        since += 1
        if beta[i] != beta[i - 1]:  # after beta_every iterations at one beta, or at once on meeting tol
            assert since == 20 or change[i - 1] <= tol, f"beta changed at iteration {i + 1} after {since}"
            early += since < 20
            since = 0
        elif beta[i - 1] < 32:
            assert change[i - 1] > tol, f"iteration {i}: met tol at beta {beta[i - 1]} without doubling it"
    assert early >= 1  # both rules acted in this run
    assert beta[-1] == 32.0 and change[-1] <= tol  # converged at beta_max, and only there


# --- 8. minimum volume ------------------------------------------------------------------------

def _min_volume(filter_, c_limit, f0=0.6):
    data = beam_dict(30, 10, force=-1.0, solver={"engine": "newton"},
                     optimizer={"f": f0, "method": "mma", "max_iterations": 300, "filter": filter_},
                     output={"zero_one": False, **QUIET},
                     objective={"kind": "volume"}, constraints=[{"kind": "compliance", "limit": c_limit}])
    return optimize(case_from_dict(data))


def _compliance_optimum(filter_, method="oc"):
    data = beam_dict(30, 10, force=-1.0, solver={"engine": "newton"},
                     optimizer={"f": 0.5, "max_iterations": 300, "filter": filter_, "method": method},
                     output={"zero_one": False, **QUIET})
    return optimize(case_from_dict(data))


def _check_min_volume(run, c_star):
    volume = run.objective["value"]
    why = (f"{run.status} in {run.iterations} iterations: volume {volume:.4g}, c = {run.c:.4g} J "
           f"(limit {c_star:.4g} J), {run.error}")
    assert run.status == "converged", why
    assert run.objective["kind"] == "volume" and run.objective["unit"] == "1"
    assert volume == pytest.approx(run.history[-1]["volume_fraction"], rel=1e-12)
    assert abs(volume / 0.5 - 1) <= 0.03, why
    (constraint,) = run.constraints
    assert constraint["kind"] == "compliance" and constraint["limit"] == c_star and constraint["holds"], why


@pytest.mark.slow
def test_minimum_volume_recovers_the_volume_of_a_compliance_optimum():
    """The density filter (exact sensitivities): OC's c* at f = 0.5, then min volume s.t. c <= c*
    by MMA from f = 0.6: the volume fraction comes back to 0.5."""
    oc = _compliance_optimum("density")
    assert oc.status == "converged"
    _check_min_volume(_min_volume("density", oc.c), oc.c)


def test_minimum_volume_with_the_sensitivity_filter_is_refused():
    """Eq. 20's filtered sensitivities are no gradient of c: MMA followed them to volume 0.14 and
    c = 22 J against a 0.163 J limit (Newton), so a compliance constraint under MMA needs the
    density filter; the refusal says so."""
    data = beam_dict(30, 10, solver={"engine": "newton"}, optimizer={"f": 0.6, "method": "mma"},
                     objective={"kind": "volume"}, constraints=[{"kind": "compliance", "limit": 0.2}])
    with pytest.raises(CaseError, match="needs optimizer.filter = 'density'"):
        case_from_dict(data)


# --- 9. refusals ------------------------------------------------------------------------------

def _mma(d):
    d["optimizer"]["method"] = "mma"


REFUSALS = {
    "displacement without direction": (lambda d: d["objective"].pop("direction"),
                                       ["objective", "direction", "'x', 'y' or 'z'"]),
    "displacement without selector": (lambda d: d["objective"].pop("select"),
                                      ["objective", "select, at, box, circle or sphere"]),
    "compliance with direction": (lambda d: d.update(objective={"kind": "compliance", "direction": "x"}),
                                  ["objective", "'compliance' takes no direction", "kind = 'displacement'"]),
    "compliance with goal maximize": (lambda d: d.update(objective={"kind": "compliance", "goal": "maximize"}),
                                      ["objective", "takes no goal"]),
    "volume objective by OC": (lambda d: d.update(objective={"kind": "volume"},
                                                  constraints=[{"kind": "compliance", "limit": 1.0}]),
                               ["optimizer.method = 'oc'", "optimizer.method = 'mma'"]),
    "volume objective without compliance constraint": (
        lambda d: (d.update(objective={"kind": "volume"}), _mma(d)),
        ["objective.kind = 'volume'", "kind = 'compliance'"]),
    "volume objective with a volume constraint": (
        lambda d: (d.update(objective={"kind": "volume"}, constraints=[{"kind": "compliance", "limit": 1.0},
                                                                     {"kind": "volume"}]), _mma(d)),
        ["constraints", "volume constraint", "limit the compliance"]),
    "two volume constraints": (lambda d: (d.update(constraints=[{"kind": "volume"}, {"kind": "volume"}]), _mma(d)),
                               ["constraints", "2 volume constraints", "at most one"]),
    "compliance constraint without limit": (
        lambda d: (d.update(constraints=[{"kind": "volume"}, {"kind": "compliance"}]), _mma(d)),
        ["constraints[1]", "limit"]),
    "volume limit 1": (lambda d: (d["optimizer"].pop("f"), d.update(constraints=[{"kind": "volume", "limit": 1.0}])),
                       ["constraints[0]", "limit", "< 1"]),
    "volume limit 1.5": (lambda d: (d["optimizer"].pop("f"), d.update(constraints=[{"kind": "volume", "limit": 1.5}])),
                         ["constraints[0]", "limit", "< 1"]),
    "volume limit at chi_min": (lambda d: (d["optimizer"].pop("f"),
                                           d.update(constraints=[{"kind": "volume", "limit": 5e-4}])),
                                ["constraints[0].limit", "optimizer.chi_min"]),
    "volume constraint with load_case": (lambda d: d.update(constraints=[{"kind": "volume", "load_case": "load"}]),
                                         ["constraints[0]", "load_case"]),
    "objective load_case unknown": (lambda d: d["objective"].update(load_case="nope"),
                                    ["objective.load_case = 'nope'", "the load cases are load"]),
    "constraint load_case unknown": (
        lambda d: (d.update(constraints=[{"kind": "volume"}, {"kind": "compliance", "limit": 1.0,
                                                               "load_case": "nope"}]), _mma(d)),
        ["constraints[1].load_case = 'nope'", "the load cases are load"]),
    "projection without density filter": (lambda d: d["optimizer"].update(projection=True),
                                          ["optimizer", "projection", "filter = 'density'"]),
    "beta_max below beta": (lambda d: d["optimizer"].update(filter="density", projection=True, beta=8.0, beta_max=4.0),
                            ["optimizer", "beta_max", ">= beta"]),
    "unknown method": (lambda d: d["optimizer"].update(method="sqp"), ["optimizer.method", "'oc' or 'mma'"]),
    "unknown filter": (lambda d: d["optimizer"].update(filter="gauss"), ["optimizer.filter", "'sensitivity' or 'density'"]),
    "eta 1": (lambda d: d["optimizer"].update(filter="density", projection=True, eta=1.0), ["optimizer.eta", "less than 1"]),
    "beta_every 0": (lambda d: d["optimizer"].update(filter="density", projection=True, beta_every=0),
                     ["optimizer.beta_every", "greater than or equal to 1"]),
    "unknown objective kind": (lambda d: d["objective"].update(kind="stress"),
                               ["objective.kind", "'compliance', 'displacement' or 'volume'"]),
    "unknown goal": (lambda d: d["objective"].update(goal="up"), ["objective.goal", "'minimize' or 'maximize'"]),
    "unknown constraint kind": (lambda d: d.update(constraints=[{"kind": "stress", "limit": 1.0}]),
                                ["constraints[0].kind", "'volume', 'compliance' or 'strain'"]),
    "objective direction z in 2D": (lambda d: d["objective"].update(direction="z"),
                                    ["objective.direction = 'z'", "2D", "'x' or 'y'"]),
    "objective sphere in 2D": (lambda d: (d["objective"].pop("select"), d["objective"].update(sphere=[1, 1, 1, 1])),
                               ["objective.sphere", "circle"]),
    "spring direction z in 2D": (lambda d: d["springs"][1].update(direction="z"),
                                 ["springs[1].direction = 'z'", "2D", "'x' or 'y'"]),
    "spring without direction": (lambda d: d["springs"][1].pop("direction"), ["springs[1].direction", "missing"]),
    "spring stiffness 0": (lambda d: d["springs"][0].update(stiffness=0.0), ["springs[0].stiffness", "greater than 0"]),
    "symmetry with a mechanism": (lambda d: d["geometry"].update(symmetry=["y = mid"]),
                                  ["geometry.symmetry", "no springs", "whole structure"]),
    "optimizer.f and volume limit differ": (lambda d: d.update(constraints=[{"kind": "volume", "limit": 0.4}]),
                                            ["constraints[0].limit = 0.4", "optimizer.f = 0.3", "give one"]),
}


@pytest.mark.parametrize("name", REFUSALS)
def test_refusals_name_the_key_and_what_is_allowed(name):
    modify, words = REFUSALS[name]
    data = inverter()
    modify(data)
    with pytest.raises(CaseError) as err:
        case_from_dict(data)
    for word in words:
        assert word in str(err.value), f"{name}: {word!r} not in {err.value}"


def test_refusals_when_the_model_is_built():
    """A spring on a component a support holds (build_problem), and output particles that
    select nothing (when the goals are resolved)."""
    data = inverter()
    data["springs"].append({"select": "bottom-left", "direction": "y", "stiffness": 1.0})
    case = case_from_dict(data)
    with pytest.raises(CaseError, match=r"springs\[2\] acts on the y component of atom ID 1, which a support holds"):
        build_problem(case)
    for key, modify in (("springs[1].box", lambda d: d["springs"][1]),
                        ("objective.box", lambda d: d["objective"])):
        data = inverter()
        section = modify(data)
        section.pop("select")
        section["box"] = [100.0, 101.0, 100.0, 101.0]
        case = case_from_dict(data)
        with pytest.raises(CaseError, match=re.escape(key) + ".*selects no particle"):
            optimisation_of(case, build_problem(case))


def test_same_volume_fraction_twice_is_accepted():
    data = inverter()
    data["constraints"] = [{"kind": "volume", "limit": 0.3}]
    assert case_from_dict(data).volume_fraction == 0.3
    data = inverter()
    data["optimizer"].pop("f")
    data["constraints"] = [{"kind": "volume", "limit": 0.35}]
    case = case_from_dict(data)
    assert case.volume_fraction == 0.35 and build_problem(case).volume_fraction == 0.35


# --- 10. summary.json and history.csv ---------------------------------------------------------

def test_default_case_summary_and_history(tmp_path):
    out = tmp_path / "default"
    data = beam_dict(12, 5, solver={"engine": "newton"}, optimizer={"max_iterations": 6}, output=QUIET)
    optimize(case_from_dict(data), out=out)
    summary = json.loads((out / "summary.json").read_text())
    obj = summary["objective"]
    assert (obj["kind"], obj["goal"], obj["unit"]) == ("compliance", "minimize", "J")
    assert obj["value"] == summary["c"] and obj["value_01"] == summary["c_01"]
    (volume,) = summary["constraints"]
    assert (volume["kind"], volume["load_case"], volume["unit"], volume["limit"]) == ("volume", None, "1", 0.6)
    assert volume["holds"] is True and volume["value"] == pytest.approx(0.6, rel=1e-9)
    h = read_history(out / "history.csv")
    assert "objective" not in h and not any(k.startswith(("constraint_", "beta", "grey")) for k in h)
    assert len(h["c"]) == summary["iterations"] == 6


def test_posed_case_history_columns(tmp_path):
    """A mechanism by MMA with a volume and two compliance constraints (one it cannot meet):
    history.csv has objective, constraint_0 (the volume fraction), constraint_1 and _2 (c);
    summary.json lists all three, the last one not holding."""
    out = tmp_path / "posed"
    data = inverter(optimizer={"method": "mma", "max_iterations": 5, "filter": "density"},
                    output={"zero_one": True, **QUIET})
    data["optimizer"].pop("f")
    data["constraints"] = [{"kind": "volume", "limit": 0.3}, {"kind": "compliance", "limit": 1.0, "load_case": "load"},
                           {"kind": "compliance", "limit": 1e-9}]
    result = optimize(case_from_dict(data), out=out)
    h = read_history(out / "history.csv")
    assert {"objective", "constraint_0", "constraint_1", "constraint_2"} <= h.keys()
    assert "constraint_3" not in h and "beta" not in h
    np.testing.assert_allclose(h["constraint_0"], h["volume_fraction"], rtol=1e-9)
    np.testing.assert_allclose(h["constraint_1"], h["c"], rtol=1e-9)
    np.testing.assert_allclose(h["constraint_2"], h["c"], rtol=1e-9)
    summary = json.loads((out / "summary.json").read_text())
    obj = summary["objective"]
    assert (obj["kind"], obj["unit"], obj["direction"], obj["load_case"]) == ("displacement", "mm", "x", "load")
    assert obj["value"] == pytest.approx(h["objective"][-1], rel=1e-9)
    assert obj["value_01"] is not None and math.isfinite(obj["value_01"])
    kinds = [(c["kind"], c["load_case"], c["limit"], c["unit"]) for c in summary["constraints"]]
    assert kinds == [("volume", None, 0.3, "1"), ("compliance", "load", 1.0, "J"), ("compliance", None, 1e-9, "J")]
    assert summary["constraints"][1]["value"] == pytest.approx(h["c"][-1], rel=1e-9)
    assert summary["constraints"][1]["holds"] is True and summary["constraints"][2]["holds"] is False  # c ~ 1e-5 J
    assert result.objective == obj


@pytest.mark.parametrize("optimizer", [{}, {"f": 0.45}])
def test_a_case_with_its_own_volume_limit_reads_back_from_its_case_file(optimizer):
    """The run folder's case.toml (``Case.to_dict``) is what --resume and --continue read: a volume
    constraint with its own limit and the default optimizer.f written beside it would refuse
    itself (the two set the volume fraction)."""
    data = beam_dict(12, 6)
    data["optimizer"] = {**data.get("optimizer", {}), **optimizer, "method": "mma"}
    data["constraints"] = [{"kind": "volume", "limit": 0.45}]
    case = case_from_dict(data)
    again = case_from_dict(case.to_dict())
    assert again.volume_fraction == case.volume_fraction == 0.45
    assert again.to_dict() == case.to_dict()
