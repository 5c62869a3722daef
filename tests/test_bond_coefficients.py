"""How bond stiffness reaches LAMMPS: copied from memory by bond_style deto, or as text.

The memory route must hand LAMMPS exactly the same numbers as the text route (repr() of each
double round-trips): the same design then gives the same FIRE trajectory, step for step.
"""

import numpy as np
import pytest
from conftest import beam_case, beam_dict

from deto_lammps.setup.problem import resolve_model
from deto_lammps.solvers.lammps.engine import LammpsEngine
from deto_lammps.solvers.lammps.session import coefficient_route


@pytest.mark.versions
@pytest.mark.parametrize("law", ["harmonic", "tanh"])
def test_memory_and_text_routes_give_the_same_equilibria(rng, law):
    model = resolve_model(beam_case(10, 5, force=-0.4, material={"law": law, "a": 40.0}))
    chis = [rng.uniform(0.3, 1.0, model.lattice.n_particles) for _ in range(3)]
    runs = {}
    for route in ("text", "memory"):
        # prefer_plugin: the text route on bond_style deto too, so both evaluate the same force code
        with LammpsEngine(model, ftol=1e-9, coefficients=route, prefer_plugin=True) as engine:
            assert engine.coefficients == route and engine.session.route.plugin
            runs[route] = [engine.solve(model.bond_stiffness(chi)) for chi in chis]
            sent = engine.session.bonds_sent
        assert sent > 2 * model.lattice.n_bonds  # every design changed every bond
    for text, memory in zip(runs["text"], runs["memory"]):
        assert text.iterations == memory.iterations > 0
        np.testing.assert_array_equal(text.positions, memory.positions)


def test_memory_route_matches_lammps_own_harmonic(rng):
    """bond_style deto from memory (E = k delta^2 / 2) against LAMMPS' bond_style harmonic from
    text (E = K delta^2, K = k / 2): independent force code, the same equilibrium."""
    model = resolve_model(beam_case(10, 5, force=-0.4))
    k = model.bond_stiffness(rng.uniform(0.3, 1.0, model.lattice.n_particles))
    results = []
    for route in ("text", "memory"):
        with LammpsEngine(model, ftol=1e-10, coefficients=route) as engine:
            assert engine.session.route.plugin == (route == "memory")
            results.append(engine.solve(k).positions)
    np.testing.assert_allclose(results[0], results[1], atol=1e-9)


@pytest.mark.versions
def test_memory_route_copies_every_bond_exactly(rng):
    """The stiffness LAMMPS holds after a memory copy, read back from its data file."""
    model = resolve_model(beam_case(6, 4))
    k = model.bond_stiffness(rng.uniform(1e-3, 1.0, model.lattice.n_particles)) * np.pi
    with LammpsEngine(model, coefficients="memory") as engine:
        engine.session.send_bond_stiffness(k)
        path = engine.session.workdir / "written.data"
        engine.session.command(f"write_data {path}")
        section = path.read_text().split("Bond Coeffs")[1].split("\n\n")[1]  # after '# deto' and a blank line
        lines = section.strip().splitlines()
    assert len(lines) == model.lattice.n_bonds
    held = np.array([float(line.split()[1]) for line in lines])
    np.testing.assert_array_equal(held, k)


def test_memory_route_refuses_a_wrong_count():
    model = resolve_model(beam_case(6, 4))
    engine = LammpsEngine(model, coefficients="memory")
    values = np.ones(3)
    try:
        with pytest.raises(Exception, match="COUNT"):
            engine.session.command(f"bond_coeff * memory {values.ctypes.data} 3 1.0")
    finally:
        engine.close()


@pytest.mark.parametrize("why", ["no C++ compiler was found (tried $CXX, c++, g++, clang++)",
                                 "[Errno 30] Read-only file system: '/home/u/.cache/deto_lammps'"])
def test_auto_falls_back_to_text_without_the_plugin(monkeypatch, capsys, why):
    from deto_lammps.solvers.lammps import plugin as lammps_plugin

    def no_plugin():
        if "compiler" in why:
            raise lammps_plugin.PluginBuildError(why)
        raise OSError(why)

    monkeypatch.setattr(lammps_plugin, "resolve_plugin", no_plugin)
    assert coefficient_route("auto") == "text"
    assert why in capsys.readouterr().err
    warned: set[str] = set()  # a run's: its engines print the line once between them
    assert [coefficient_route("auto", warned) for _ in range(3)] == ["text"] * 3
    assert capsys.readouterr().err.count(why) == 1
    assert coefficient_route("auto", set()) == "text" and why in capsys.readouterr().err  # another run's
    assert coefficient_route("text") == "text"
    with pytest.raises(ValueError, match="expected one of auto, memory, text"):
        coefficient_route("binary")


def test_a_run_of_two_load_cases_says_once_that_it_falls_back_to_text(monkeypatch, capsys):
    from deto_lammps.optim.run import optimize
    from deto_lammps.setup.case import case_from_dict
    from deto_lammps.solvers.lammps import plugin as lammps_plugin

    def no_plugin():
        raise lammps_plugin.PluginBuildError("no C++ compiler was found (tried $CXX, c++, g++, clang++)")

    monkeypatch.setattr(lammps_plugin, "resolve_plugin", no_plugin)
    data = beam_dict(8, 4, solver={"engine": "lammps", "bond_coefficients": "auto"}, optimizer={"max_iterations": 1},
                     output={"progress": False, "pictures": False, "dump_every": 0, "checkpoint_every": 0,
                             "zero_one": False})
    loads = data.pop("loads")
    data["load_cases"] = [{"name": f"case{i}", "loads": loads} for i in range(2)]
    result = optimize(case_from_dict(data))
    assert len(result.c_cases) == 2
    for _ in range(2):  # a second run in the same process says it again
        assert capsys.readouterr().err.count("bond stiffness goes to LAMMPS as text") == 1
        optimize(case_from_dict(data))
