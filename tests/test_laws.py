"""Bond laws (Eq. 14-16): the functions, their LAMMPS routes, every engine, exact sensitivities,
and the limit load of laws that saturate."""

import warnings

import numpy as np
import pytest
from conftest import beam_case

from deto_lammps.mechanics.laws import LAW_NAMES, BondLaw
from deto_lammps.mechanics.stress import stress_volume
from deto_lammps.optim.objective import complementary_energy, sensitivity
from deto_lammps.optim.run import optimize
from deto_lammps.setup.case import CaseError, case_from_dict
from deto_lammps.setup.problem import resolve_model
from deto_lammps.solvers.exact import NewtonEngine
from deto_lammps.solvers.lammps.engine import LammpsEngine
from deto_lammps.solvers.path import LimitLoadError

NONLINEAR = [name for name in LAW_NAMES if name != "harmonic"]

# Taylor series of G(x) = a^2 g(x / a) to fourth order, worked out by hand from each formula:
# an independent reference for tiny |x|, where a formula that cancels would lose digits.
SERIES = {
    "harmonic": (0.0, 0.0),
    "tanh": (0.0, -1 / 12),                 # ln cosh x = x^2/2 - x^4/12
    "exp-tension-soft": (-1 / 6, 1 / 24),   # e^-x - 1 + x
    "exp-compression-soft": (1 / 6, 1 / 24),
    "sinh": (0.0, 1 / 24),                  # cosh x - 1
    "morse": (-1 / 2, 7 / 24),              # (1 - e^-x)^2 / 2
}


def lammps_engine(model, **kw):
    kw.setdefault("min_style", "fire")
    kw.setdefault("ftol", 1e-10)
    kw.setdefault("max_iterations", 400000)
    return LammpsEngine(model, **kw)


@pytest.mark.parametrize("name", LAW_NAMES)
def test_every_law_is_harmonic_at_small_strain(name):
    law = BondLaw(name, 7.0)
    zero = np.zeros(1)
    assert law.g(zero)[0] == 0 and law.dg(zero)[0] == 0 and law.d2g(zero)[0] == 1
    x = np.array([1e-9, -1e-9, 1e-6, -1e-6, 1e-4, -1e-4])
    c3, c4 = SERIES[name]
    expected = x**2 / 2 + c3 * x**3 + c4 * x**4
    np.testing.assert_allclose(law.g(x / law.a) * law.a**2, expected, rtol=1e-12)


@pytest.mark.parametrize("name", LAW_NAMES)
def test_derivatives_are_consistent(name):
    """g' and g'' against central differences of g and g' over |a delta| up to 3."""
    law = BondLaw(name, 40.0)
    delta = np.linspace(-3, 3, 61) / law.a
    h = 1e-6 / law.a
    np.testing.assert_allclose(law.dg(delta), (law.g(delta + h) - law.g(delta - h)) / (2 * h),
                               rtol=1e-6, atol=1e-9 / law.a)
    np.testing.assert_allclose(law.d2g(delta), (law.dg(delta + h) - law.dg(delta - h)) / (2 * h),
                               rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("name", LAW_NAMES)
def test_no_overflow_warnings_and_finite_where_the_law_is(name):
    law = BondLaw(name, 1000.0)
    delta = np.array([-0.9, -0.5, 0.5, 3.0])  # |a delta| up to 3000
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        g, dg, d2g = law.g(delta), law.dg(delta), law.d2g(delta)
    shape = law.shape
    # a law that saturates one way stays finite that way, however far
    if np.isfinite(shape.peak_tension):
        assert np.all(np.isfinite([g[2:], dg[2:], d2g[2:]]))
        assert np.all(np.abs(dg[2:]) <= shape.peak_tension / law.a * (1 + 1e-12))
    if np.isfinite(shape.peak_compression):
        assert np.all(np.isfinite([g[:2], dg[:2], d2g[:2]]))
        assert np.all(np.abs(dg[:2]) <= shape.peak_compression / law.a * (1 + 1e-12))
    assert not np.any(np.isnan(np.concatenate([g, dg, d2g])))


def test_morse_peak_is_where_the_issue_says():
    law = BondLaw("morse", 40.0)
    delta = np.linspace(0, 0.1, 200001)
    f = law.dg(delta)
    assert delta[np.argmax(f)] == pytest.approx(np.log(2) / 40, abs=1e-6)
    assert f.max() * 100 == pytest.approx(100 / (4 * 40), rel=1e-9)


def test_case_keys_for_laws_are_validated():
    base = {"supports": [{"select": "bottom-left", "fix": "xy"}, {"select": "bottom-right", "fix": "y"}],
            "loads": [{"select": "top-middle", "force": [0, -1.0]}]}
    with pytest.raises(CaseError, match=r"material.*law 'tanh' needs its nonlinearity parameter a"):
        case_from_dict({**base, "material": {"law": "tanh"}})
    with pytest.raises(CaseError, match=r"material.law.*'harmonic'.*'morse'"):
        case_from_dict({**base, "material": {"law": "cubic", "a": 1.0}})
    with pytest.raises(CaseError, match=r"material.a"):
        case_from_dict({**base, "material": {"law": "tanh", "a": -2.0}})
    with pytest.raises(CaseError, match=r"solver.engine = 'linear' solves the small-displacement harmonic model"):
        case_from_dict({**base, "material": {"law": "sinh", "a": 2.0}, "solver": {"engine": "linear"}})
    case = case_from_dict({**base, "material": {"law": "tanh", "a": 10}})
    assert case.material.bond_law == BondLaw("tanh", 10.0) and case.load_steps == 10
    assert case_from_dict(base).load_steps == 1


# --- exact solutions: a chain of bonds in series carries the end load in every bond ----------

def chain_model(n, force, law):
    case = case_from_dict({
        "geometry": {"nelx": n, "nely": 1},
        "material": {"law": law, "a": 40.0},
        "supports": [{"select": "bottom-left", "fix": "xy"}, {"box": [0, n, 0, 1], "fix": "y"}],
        "loads": [{"select": "bottom-right", "force": [force, 0.0]}],
    })
    return resolve_model(case)


def chain_elongation(law: BondLaw, k: np.ndarray, force: float) -> np.ndarray:
    """k g'(delta) = F solved for delta in closed form (the branch through delta = 0)."""
    y, a = force / k, law.a
    return {
        "harmonic": lambda: y,
        "tanh": lambda: np.arctanh(a * y) / a,
        "exp-tension-soft": lambda: -np.log1p(-a * y) / a,
        "exp-compression-soft": lambda: np.log1p(a * y) / a,
        "sinh": lambda: np.arcsinh(a * y) / a,
        "morse": lambda: -np.log(0.5 * (1 + np.sqrt(1 - 4 * a * y))) / a,
    }[law.name]()


@pytest.mark.parametrize("force", [0.3, -0.3])
@pytest.mark.parametrize("name", LAW_NAMES)
@pytest.mark.parametrize("engine", ["newton", "lammps"])
def test_chain_in_series_matches_the_closed_form(rng, name, engine, force):
    model = chain_model(6, force, name)
    k = rng.uniform(60, 100, model.lattice.n_bonds)  # below every law's strength: 0.3 kN < 60 / (4 x 40)
    solver = NewtonEngine(model) if engine == "newton" else lammps_engine(model)
    try:
        eq = solver.solve(k)
    finally:
        if engine == "lammps":
            solver.close()
    expected = chain_elongation(model.law, k, force)
    assert abs(model.law.a * expected).max() > 0.1  # far from linear
    # each engine stops at a force residual (Newton 1e-10 F, FIRE 1e-10 F): over a tangent
    # k g'' >= ~10 kN/mm that leaves elongations ~1e-11 F / 10 off, i.e. ~1e-9 relative
    tol = 1e-9 if engine == "newton" else 1e-7
    np.testing.assert_allclose(eq.elongation, expected, rtol=tol, atol=tol * np.abs(expected).max())
    u_end = expected.sum()
    c = complementary_energy(model.force, eq.positions - model.lattice.positions, model.bond_energy(k, eq.elongation))
    assert c == pytest.approx(force * u_end - np.sum(model.law.energy(k, expected)), rel=10 * tol)


@pytest.mark.parametrize("engine", ["newton", "lammps"])
def test_chain_beyond_its_strength_reports_the_exact_limit_load(rng, engine):
    """A tanh chain carries at most min(k)/a: pulled with more, both engines must stop with a
    bracket around that limit, not report an equilibrium."""
    model = chain_model(6, 3.0, "tanh")
    k = rng.uniform(40, 100, model.lattice.n_bonds)
    limit = k.min() / model.law.a / 3.0  # as a fraction of the 3 kN load
    solver = NewtonEngine(model) if engine == "newton" else lammps_engine(model, ftol=1e-8)
    try:
        with pytest.raises(LimitLoadError) as err:
            solver.solve(k)
    finally:
        if engine == "lammps":
            solver.close()
    assert err.value.reached <= limit * (1 + 1e-6) and err.value.failed >= limit * (1 - 1e-3)
    assert err.value.failed - err.value.reached <= 1 / (8 * 16) + 1e-12  # 8 increments, halved 4 times
    message = str(err.value)
    assert "tanh (a = 40 1/mm)" in message and "of the 3 kN load" in message and "material.a" in message


# --- LAMMPS routes against each other and against numpy --------------------------------------

@pytest.mark.versions
@pytest.mark.parametrize("name", ["harmonic", "morse"])
def test_plugin_reproduces_lammps_own_styles(rng, name):
    """bond_style deto and LAMMPS' harmonic / morse give the same equilibrium: the plugin is
    checked against code it shares nothing with."""
    model = resolve_model(beam_case(8, 4, force=-0.3, material={"law": name, "a": 40.0}))
    k = model.bond_stiffness(rng.uniform(0.5, 1.0, model.lattice.n_particles))
    results = []
    for prefer_plugin in (False, True):
        with lammps_engine(model, prefer_plugin=prefer_plugin, coefficients="memory" if prefer_plugin else "text") as engine:
            assert engine.session.route.plugin == prefer_plugin
            results.append(engine.solve(k))
    np.testing.assert_allclose(results[0].positions, results[1].positions, atol=1e-9)


NONLINEAR_LOADS = {"harmonic": 1.0, "tanh": 0.8, "exp-tension-soft": 0.8, "exp-compression-soft": 0.6,
                   "sinh": 1.5, "morse": 0.3}
"""kN on the 8 x 4 beam below, a = 40: each law's c differs from the harmonic c by > 5 %."""


def _beam(name, rng):
    model = resolve_model(beam_case(8, 4, force=-NONLINEAR_LOADS[name], material={"law": name, "a": 40.0}))
    chi = np.random.default_rng(20221).uniform(0.5, 1.0, model.lattice.n_particles)
    return model, chi


def _c(model, engine, chi):
    k = model.bond_stiffness(chi)
    eq = engine.solve(k)
    energy = model.bond_energy(k, eq.elongation)
    return complementary_energy(model.force, eq.positions - model.lattice.positions, energy), energy, eq


@pytest.mark.versions
@pytest.mark.parametrize("name", NONLINEAR)
def test_lammps_matches_newton_and_the_law_matters(rng, name):
    model, chi = _beam(name, rng)
    harmonic = resolve_model(beam_case(8, 4, force=-NONLINEAR_LOADS[name]))
    c_h = _c(harmonic, NewtonEngine(harmonic), chi)[0]
    c_n, _, eq_n = _c(model, NewtonEngine(model), chi)
    assert abs(c_n / c_h - 1) > 0.05
    with lammps_engine(model) as engine:
        c_l, _, eq_l = _c(model, engine, chi)
        s_lammps = engine.lammps_stress_volume()
    assert c_l == pytest.approx(c_n, rel=1e-8)
    np.testing.assert_allclose(eq_l.positions, eq_n.positions, atol=1e-8)
    # stress with the law's force (Eq. 17): numpy on Newton's state against LAMMPS' stress/atom
    k = model.bond_stiffness(chi)
    s_numpy = stress_volume(eq_n.positions, model.lattice.bonds, model.bond_tension(k, eq_n.elongation))
    np.testing.assert_allclose(s_lammps, s_numpy, atol=1e-6 * np.abs(s_numpy).max())
    s_linear = stress_volume(eq_n.positions, model.lattice.bonds, k * eq_n.elongation)
    assert np.abs(s_linear - s_numpy).max() > 1e-3 * np.abs(s_numpy).max()


@pytest.mark.parametrize("name", NONLINEAR)
@pytest.mark.parametrize("engine", ["newton", "lammps"])
def test_sensitivity_matches_finite_difference(rng, name, engine):
    """Eq. 16, dc/dchi_i = -(p/chi_i) sum_j U_ij, against central differences of c."""
    model, chi = _beam(name, rng)
    solver = NewtonEngine(model) if engine == "newton" else lammps_engine(model, min_style="cg")
    try:
        _, energy, _ = _c(model, solver, chi)
        dc = sensitivity(chi, model.lattice.bonds, energy, model.p)
        h = 1e-4
        picked = np.random.default_rng(7).choice(len(chi), 6, replace=False)
        for i in picked:
            e = np.zeros_like(chi)
            e[i] = h
            fd = (_c(model, solver, chi + e)[0] - _c(model, solver, chi - e)[0]) / (2 * h)
            assert dc[i] == pytest.approx(fd, rel=1e-5, abs=1e-7 * np.abs(dc).max())
    finally:
        if engine == "lammps":
            solver.close()


def test_tiny_load_reproduces_the_harmonic_optimum():
    """At 1e-5 kN every law is linear to ~1e-5: the same design as the harmonic law."""
    common = {"optimizer": {"max_iterations": 30}, "output": {"progress": False},
              "solver": {"engine": "newton"}}
    reference = optimize(beam_case(16, 6, force=-1e-5, **common))
    for name in NONLINEAR:
        result = optimize(beam_case(16, 6, force=-1e-5, material={"law": name, "a": 10.0}, **common))
        assert result.c == pytest.approx(reference.c, rel=1e-4)
        np.testing.assert_allclose(result.chi, reference.chi, atol=1e-3)


def test_saturating_design_beyond_its_limit_stops_with_a_clear_message(tmp_path):
    """tanh, a = 40 at 1 kN on the quick beam: the uniform start saturates near 0.6^4 100/40 kN
    per bond. The run must stop on the first design, name the law, a, the load and the limit."""
    from pathlib import Path

    from deto_lammps.setup.case import load_case

    root = Path(__file__).resolve().parents[1]
    for engine in ("lammps", "newton"):
        case = load_case(root / "cases" / "quick.toml", ["material.law=tanh", "material.a=40", f"solver.engine={engine}",
                                                       "output.progress=false"])
        result = optimize(case, out=tmp_path / engine)
        assert not result.converged and result.iterations == 0
        assert "design iteration 1: no equilibrium on the loading path" in result.error
        assert "tanh (a = 40 1/mm)" in result.error and "of the 1 kN load" in result.error


@pytest.mark.parametrize("name", LAW_NAMES)
def test_lammps_bond_energy_and_forces_match_numpy(rng, name):
    """Energy and forces of every route at a random strained state (|a delta| up to ~2)
    against laws.py: the plugin's formulas are written independently of numpy's."""
    model = resolve_model(beam_case(6, 3, force=-0.1, material={"law": name, "a": 40.0}))
    k = rng.uniform(10, 100, model.lattice.n_bonds)
    x = model.lattice.positions + rng.uniform(-0.02, 0.02, model.lattice.positions.shape)
    with lammps_engine(model) as engine:
        engine.session.send_bond_stiffness(k)
        engine.session.place(x)
        engine.session.command("thermo_style custom step pe ebond\nthermo_modify norm no")
        engine.session.command("run 0 post no")
        ebond = engine.session.thermo("ebond")
        f = engine.session.forces()
    bonds = model.lattice.bonds
    d = x[bonds[:, 1]] - x[bonds[:, 0]]
    r = np.hypot(*d.T)
    delta = r - model.lattice.diameter
    assert np.abs(model.law.a * delta).max() > 1.0
    assert ebond == pytest.approx(np.sum(model.law.energy(k, delta)), rel=1e-12)
    t = (model.law.tension(k, delta) / r)[:, None] * d  # pulls atom 0 towards atom 1 when stretched
    n = model.lattice.n_particles
    expected = np.column_stack([np.bincount(bonds[:, 0], t[:, c], n) - np.bincount(bonds[:, 1], t[:, c], n)
                                for c in range(2)])
    free = ~model.fixed.any(axis=1) & ~(model.force != 0).any(axis=1)  # no fix acts on these atoms
    np.testing.assert_allclose(f[free], expected[free], rtol=1e-10, atol=1e-12 * np.abs(expected).max())
