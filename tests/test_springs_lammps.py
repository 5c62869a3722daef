"""Springs to ground ([[springs]]) on the LAMMPS engine and in ``deto export``: ``fix spring/self``
on one component per fix. LAMMPS' equilibrium against the Newton engine's, harmonic and
nonlinear; LAMMPS' own energy against ``Model.spring_energy`` (E = K u^2 / 2, K the per-particle
stiffness); the exported input run by plain LAMMPS; the FIRE time step with a stiff spring; the
group limit and the refusal of a spring on a held component."""

from __future__ import annotations

import json
import os
import shutil
import subprocess

import numpy as np
import pytest
import tomli_w
from conftest import beam_dict
from test_export import LMP, MPIEXEC, equilibrium_dump, lmp_c, needs_lmp

from deto_lammps.cli import main
from deto_lammps.errors import CaseError
from deto_lammps.io.dumps import read_dump
from deto_lammps.mechanics.network import bond_vectors, lengths
from deto_lammps.mechanics.potential import Potential
from deto_lammps.setup.case import case_from_dict, load_case
from deto_lammps.setup.model import build_model
from deto_lammps.setup.problem import resolve_model
from deto_lammps.solvers import make_engine
from deto_lammps.solvers.assembly import StiffnessAssembler, free_dofs
from deto_lammps.solvers.exact import NewtonEngine
from deto_lammps.solvers.lammps import engine as lammps_engine
from deto_lammps.solvers.lammps.inputs import boundary_conditions, spring_groups

# an input spring where the load acts (y, the load's direction) and an output spring on the
# right face (x: 6 particles, 0.05 kN/mm each; the roller there is held in y only)
SPRINGS = [{"select": "top-middle", "direction": "y", "stiffness": 0.5},
           {"select": "xmax", "direction": "x", "stiffness": 0.3}]


def mechanism(engine="lammps", force=-1.0, springs=SPRINGS, **sections):
    """A 12 x 6 simply supported beam with an input and an output spring, FIRE alone (no
    predictor, which would hand LAMMPS the Newton solution)."""
    solver = {"engine": engine, "ftol": 1e-8, "predictor": False, **sections.pop("solver", {})}
    return beam_dict(12, 6, force=force, springs=list(springs), solver=solver, **sections)


def both(data, chi_seed=7):
    """The model, its bond stiffness for a random design, and the Newton and LAMMPS equilibria."""
    case = case_from_dict(data)
    model = resolve_model(case)
    chi = np.random.default_rng(chi_seed).uniform(0.3, 1.0, model.lattice.n_particles)
    k = model.bond_stiffness(chi)
    newton = make_engine(case_from_dict({**data, "solver": {**data["solver"], "engine": "newton"}}), model)
    exact = newton.solve(k)
    lammps = make_engine(case, model)
    return model, k, exact, lammps


def smallest_stiffness(model, k, eq) -> float:
    """Smallest eigenvalue of the tangent stiffness on the free components at ``eq`` (springs
    included: they sit on its diagonal), kN/mm."""
    free = free_dofs(model)
    tangent = Potential(model, free, StiffnessAssembler(model, free)).tangent(eq.positions, k)
    return float(np.linalg.eigvalsh(tangent.toarray())[0])


def test_the_springs_are_spring_self_fixes_before_the_supports():
    model = resolve_model(case_from_dict(mechanism()))
    text = boundary_conditions(model)
    assert text.count("spring/self") == 2
    # one group and fix per (axis, stiffness per particle); the output spring split over the face
    x_spring = next(line for line in text.splitlines() if line.startswith("fix") and line.endswith(" x"))
    assert float(x_spring.split()[4]) == pytest.approx(0.3 / 6, rel=1e-15)
    assert "fix_modify      spring_1 energy yes" in text and "fix_modify      spring_2 energy yes" in text
    # the order of boundary_conditions' docstring: springs, then supports, then loads
    assert text.index("spring/self") < text.index("setforce") < text.index("addforce")
    assert [(a, len(p)) for a, _, p in spring_groups(model)] == [(0, 6), (1, 1)]


@pytest.mark.versions
def test_lammps_matches_newton_with_springs():
    """FIRE from rest on the harmonic law: LAMMPS' equilibrium is Newton's within what its force
    residual allows, |du| <= |f| / lambda_min of the tangent (springs in it)."""
    model, k, exact, lammps = both(mechanism())
    with lammps:
        eq = lammps.solve(k)
    u = exact.positions - model.lattice.positions
    assert np.abs(u[model.springs > 0]).min() > 1e-3  # both springs are stretched
    assert eq.residual <= 1e-8 * model.load_scale
    lam = smallest_stiffness(model, k, exact)
    du = np.linalg.norm(eq.positions - exact.positions)
    assert du <= 1.5 * eq.residual / lam
    assert np.abs(eq.positions - exact.positions).max() <= 1e-6 * np.abs(u).max()
    # without the springs the equilibrium is elsewhere: the check can tell
    plain = NewtonEngine(resolve_model(case_from_dict(mechanism(springs=[])))).solve(k)
    assert np.abs(plain.positions - exact.positions).max() > 1e3 * np.abs(eq.positions - exact.positions).max()


@pytest.mark.versions
def test_lammps_matches_newton_with_springs_on_a_nonlinear_law():
    """tanh (a = 10) through the bond_style deto plugin (auto: text where it cannot build)."""
    data = mechanism(force=-0.3, material={"law": "tanh", "a": 10.0}, solver={"bond_coefficients": "auto"})
    model, k, exact, lammps = both(data)
    with lammps:
        eq = lammps.solve(k)
    u = exact.positions - model.lattice.positions
    linear = NewtonEngine(resolve_model(case_from_dict(mechanism(force=-0.3)))).solve(k)
    assert np.abs(linear.positions - exact.positions).max() > 1e-3 * np.abs(u).max()  # the law matters here
    lam = smallest_stiffness(model, k, exact)  # the law's tangent at the equilibrium
    assert lam > 0
    assert np.linalg.norm(eq.positions - exact.positions) <= 1.5 * eq.residual / lam
    assert np.abs(eq.positions - exact.positions).max() <= 1e-6 * np.abs(u).max()


def test_predictor_residual_counts_the_springs():
    """The engine's own force residual (the predictor's decision) at positions off equilibrium is
    the Newton engine's gradient on the free components, springs included; at the Newton
    equilibrium it nearly vanishes (without the springs' term it would be their force)."""
    model, k, exact, lammps = both(mechanism(solver={"predictor": True}))
    potential = Potential(model)
    with lammps:
        x = exact.positions + np.random.default_rng(3).normal(0, 1e-3, exact.positions.shape)
        for at in (x, exact.positions):
            lammps.set_positions(at)
            expected = np.linalg.norm(potential.gradient(at, k)[~model.fixed])
            assert lammps.residual(k, 1.0) == pytest.approx(expected, rel=1e-9, abs=1e-12)
        springs = np.linalg.norm(model.spring_gradient(exact.positions - model.lattice.positions))
        assert lammps.residual(k, 1.0) < 1e-9 * springs


@pytest.mark.versions
def test_lammps_spring_energy_is_the_models():
    """LAMMPS' pe (bonds and every fix with fix_modify energy yes) minus the load's energy -F.x
    is the bond energy plus Model.spring_energy; each spring/self fix's own energy too. Catches
    a factor 2 in the convention (LAMMPS' spring/self holds E = K u^2 / 2)."""
    model, k, _, lammps = both(mechanism())
    with lammps:
        eq = lammps.solve(k)
        lammps.session.command("run 0 post no")
        pe = lammps.session.thermo("pe")
        fixes = [lammps.session.global_fix(f"spring_{n}") for n in range(1, len(spring_groups(model)) + 1)]
    u = eq.positions - model.lattice.positions
    springs = model.spring_energy(u)
    bonds = float(np.sum(model.bond_energy(k, eq.elongation)))
    load_energy = -float(np.sum(model.applied_force * eq.positions))  # fix addforce: -F.x, absolute x
    assert springs > 0.05 * bonds  # the springs hold a fair share
    assert sum(fixes) == pytest.approx(springs, rel=1e-10)
    assert pe - load_energy == pytest.approx(bonds + springs, rel=1e-10)


@pytest.mark.versions
def test_fire_time_step_counts_the_springs(monkeypatch):
    """A spring 20 times stiffer than the stiffest bond: FIRE converges from the time step that
    counts it, without the halving retries; from the bonds' time step alone it stalls."""
    stiff = [{"select": "top-middle", "direction": "y", "stiffness": 2000.0}]
    data = mechanism(springs=stiff, solver={"max_iterations": 20000})
    model, k, exact, lammps = both(data)
    assert model.springs.max() > 20 * k.max()
    with lammps:
        eq = lammps.solve(k)
        assert lammps.session.retries == 0
    np.testing.assert_allclose(eq.positions, exact.positions, atol=1e-6 * np.abs(exact.positions).max())
    monkeypatch.setattr(lammps_engine, "stiffest", lambda model, k_max: k_max)
    with make_engine(case_from_dict(data), model) as bonds_only:
        try:
            bonds_only.solve(k)
        except lammps_engine.EquilibriumError:
            pass
        assert bonds_only.session.retries > 0


def _exported_run(tmp_path, law="harmonic"):
    data = mechanism(force=-0.4, material={"law": law, "a": 10.0}, optimizer={"max_iterations": 6},
                     solver={"ftol": 1e-8}, output={"pictures": False})
    data["geometry"]["nelx"] = 14
    case = tmp_path / "springs.toml"
    case.write_text(tomli_w.dumps(data))
    run = tmp_path / "run"
    main(["run", str(case), "--out", str(run), "--quiet"])
    assert main(["export", str(run)]) == 0
    return run


@pytest.mark.slow
@pytest.mark.versions
@needs_lmp
def test_exported_input_with_springs_reproduces_the_equilibrium(tmp_path):
    """deto export writes the springs (their fixes before the supports, their energy in c) and
    plain LAMMPS, from rest, finds the engine's equilibrium of that design and its c."""
    run = _exported_run(tmp_path)
    folder = run / "lammps"
    text = (folder / "in.design").read_text()
    lines = text.splitlines()
    fixes = [n for n, line in enumerate(lines) if line.startswith("fix ") and " spring/self " in line]
    supports = [n for n, line in enumerate(lines) if line.startswith("fix ") and " setforce " in line]
    assert len(fixes) == 2 and max(fixes) < min(supports)
    c, u_bonds = lmp_c(folder)
    # the engine's equilibrium of the final design, found here independently (Newton, exact)
    case = load_case(run / "case.toml", [])
    model = resolve_model(case)
    _, final = read_dump(run / "final.dump")
    k = model.bond_stiffness(final["chi"])
    exact = NewtonEngine(model).solve(k)
    u = exact.positions - model.lattice.positions
    ours = equilibrium_dump(folder)
    got = np.column_stack([ours["ux"], ours["uy"]])
    lam = smallest_stiffness(model, k, exact)
    tol = 1.5 * 1e-8 * model.load_scale / lam  # the export's ftol, from rest
    assert np.linalg.norm(got - u) <= tol
    # void particles (chi_min^p stiffness) hang on; the solid ones sit to within 1e-6 of max|u|
    solid = final["chi"] > 0.5
    assert np.abs(got - u)[solid].max() <= 1e-6 * np.abs(u).max()
    bonds = float(np.sum(model.bond_energy(k, lengths(bond_vectors(exact.positions, model.lattice.bonds)) - 1.0)))
    springs = model.spring_energy(u)
    assert springs > 0.05 * bonds
    assert u_bonds == pytest.approx(bonds, rel=1e-6)
    # c = F.u - U_bonds - U_springs, the run's c of the same design
    assert c == pytest.approx(float(np.sum(model.force * u)) - bonds - springs, rel=1e-6)
    assert c == pytest.approx(json.loads((run / "summary.json").read_text())["c"], rel=1e-6)
    if shutil.which(MPIEXEC[0]) is not None:  # the springs' fixes across two domains
        two, _ = lmp_c(folder, ranks=2)
        assert two == pytest.approx(c, rel=1e-6)


@pytest.mark.slow
@needs_lmp
def test_exported_input_with_springs_runs_on_the_sites_lmp(tmp_path):
    """The same input on Debian's LAMMPS 29 Sep 2021 (/usr/bin/lmp), where it is installed and is
    not the lmp under test already: spring/self takes its direction argument there too."""
    site = shutil.which("lmp", path="/usr/bin")
    if site is None or os.path.realpath(site) == os.path.realpath(LMP):
        pytest.skip("no other lmp at /usr/bin/lmp")
    run = _exported_run(tmp_path)
    c, _ = lmp_c(run / "lammps")
    done = subprocess.run([site, "-in", "in.design", "-log", "none"], cwd=run / "lammps", capture_output=True,
                          text=True, timeout=300, check=False, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    site_c = float(next(line for line in done.stdout.splitlines() if line.startswith("deto: c = ")).split()[3])
    assert site_c == pytest.approx(c, rel=1e-6)


def test_spring_on_a_held_component_is_refused():
    data = mechanism(springs=[SPRINGS[0], {"select": "bottom-right", "direction": "y", "stiffness": 1.0}])
    with pytest.raises(CaseError) as err:
        build_model(case_from_dict(data))
    lattice_id = int(np.flatnonzero(resolve_model(case_from_dict(mechanism())).fixed[:, 1])[-1]) + 1
    assert "springs[1]" in str(err.value) and f"atom ID {lattice_id}" in str(err.value)


def test_too_many_spring_groups_are_refused():
    """Springs take LAMMPS groups from the loads' room: 28 in 2D."""
    x = resolve_model(case_from_dict(mechanism())).lattice.positions
    row = np.flatnonzero(np.isclose(x[:, 1], np.unique(x[:, 1])[2]))[:11]  # 11 free particles of a middle row
    top = np.flatnonzero(np.isclose(x[:, 1], x[:, 1].max()))[:7]
    springs = [{"at": x[i].tolist(), "direction": c, "stiffness": 0.01 * (n + 1)}
               for c in "xy" for n, i in enumerate(row)]
    loads = [{"at": x[i].tolist(), "force": [0.0, -0.1 * (n + 1)]} for n, i in enumerate(top)]
    data = mechanism(springs=springs)
    data["loads"] = loads
    model = resolve_model(case_from_dict(data))
    assert len(spring_groups(model)) == 22
    with pytest.raises(CaseError, match=r"7 different force vectors on particles and 22 different springs .* "
                                        r"need 29 groups; LAMMPS groups allow at most 28"):
        make_engine(case_from_dict(data), model)
    # with one load fewer it fits
    data["loads"] = loads[:6]
    model = resolve_model(case_from_dict(data))
    with make_engine(case_from_dict(data), model) as engine:
        assert engine.session.input.count("spring/self") == 22
