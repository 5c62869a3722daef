"""Load cases (c = sum_l w_l c_l) and passive regions (chi held at 1 or chi_min)."""

import copy
import json

import numpy as np
import pytest
from conftest import beam_dict

from deto_lammps.cli import main
from deto_lammps.io.dumps import read_dump
from deto_lammps.io.history import read_history
from deto_lammps.optim.loop import evaluate
from deto_lammps.optim.objective import sensitivity
from deto_lammps.optim.run import optimize
from deto_lammps.setup.case import CaseError, case_from_dict
from deto_lammps.setup.problem import build_problem
from deto_lammps.solvers.exact import NewtonEngine

LEFT = {"at": [4.0, 3.5], "force": [0.0, -1.0]}
RIGHT = {"at": [9.0, 3.5], "force": [0.5, -1.0]}


def two_load_dict(weights=(1.0, 1.0), loads=((LEFT,), (RIGHT,)), **sections):
    data = beam_dict(12, 5, **sections)
    del data["loads"]
    data["load_cases"] = [{"name": f"case{i}", "weight": w, "loads": copy.deepcopy(list(ld))}
                          for i, (w, ld) in enumerate(zip(weights, loads))]
    return data  # copies: a test that edits its case must not edit LEFT and RIGHT for the next


def quiet(**sections):
    base = {"output": {"progress": False, "pictures": False, "dump_every": 0, "checkpoint_every": 0}}
    base.update(sections)
    return base


def test_two_load_case_sensitivity_matches_finite_difference(rng):
    """d(w1 c1 + w2 c2)/dchi = w1 dc1 + w2 dc2 (Eq. 13 per load case), against central differences
    of the exact, geometrically nonlinear objective."""
    problem = build_problem(case_from_dict(two_load_dict(weights=(0.7, 1.3))))
    engines = [NewtonEngine(m, warm_start=False) for m in problem.models]
    p = problem.model.p
    bonds = problem.lattice.bonds

    def objective(chi):
        cs, dc = 0.0, 0.0
        for w, m, e in zip(problem.weights, problem.models, engines):
            _, energy, c_l = evaluate(m, e, chi)
            cs += w * c_l
            dc = dc + w * sensitivity(chi, bonds, energy, p)
        return cs, dc

    chi = rng.uniform(0.3, 1.0, problem.lattice.n_particles)
    _, dc = objective(chi)
    h = 1e-4
    for i in rng.choice(len(chi), 10, replace=False):
        e = np.zeros_like(chi)
        e[i] = h
        fd = (objective(chi + e)[0] - objective(chi - e)[0]) / (2 * h)
        assert dc[i] == pytest.approx(fd, rel=1e-6, abs=1e-9 * np.abs(dc).max())


@pytest.mark.parametrize("engine", ["newton", "lammps"])
def test_a_load_case_of_weight_zero_changes_nothing(engine):
    settings = quiet(solver={"engine": engine}, optimizer={"max_iterations": 25})
    single = beam_dict(12, 5, **settings)
    single["loads"] = [LEFT]
    a = optimize(case_from_dict(single))
    b = optimize(case_from_dict(two_load_dict(weights=(1.0, 0.0), **settings)))
    np.testing.assert_array_equal(a.chi, b.chi)
    assert [r["c"] for r in a.history] == [r["c"] for r in b.history]
    assert b.c_cases[0] == a.c and b.c_cases[1] > 0  # the weight-0 case is solved and reported


@pytest.mark.parametrize("engine", ["newton", "lammps"])
def test_two_identical_half_weight_load_cases_give_the_single_case(engine):
    settings = quiet(solver={"engine": engine}, optimizer={"max_iterations": 25, "damping": 0.3})
    single = beam_dict(12, 5, **settings)
    load = {"at": [7.0, 3.5], "force": [0.0, -1.0]}
    single["loads"] = [load]
    a = optimize(case_from_dict(single))
    b = optimize(case_from_dict(two_load_dict(weights=(0.5, 0.5), loads=((load,), (load,)), **settings)))
    np.testing.assert_allclose(b.chi, a.chi, rtol=0, atol=1e-12)
    np.testing.assert_allclose([r["c"] for r in b.history], [r["c"] for r in a.history], rtol=1e-12)
    assert b.c_01 == pytest.approx(a.c_01, rel=1e-12)


def test_lammps_and_newton_agree_on_every_load_case():
    settings = quiet(optimizer={"max_iterations": 1}, output={"progress": False, "pictures": False,
                                                              "dump_every": 0, "zero_one": False})
    results = {}
    for engine in ("newton", "lammps"):
        s = dict(settings, solver={"engine": engine, "ftol": 1e-7})
        results[engine] = optimize(case_from_dict(two_load_dict(weights=(0.3, 2.0), **s)))
    newton, lammps = results["newton"], results["lammps"]
    np.testing.assert_allclose(lammps.c_cases, newton.c_cases, rtol=1e-6)
    assert newton.c == pytest.approx(0.3 * newton.c_cases[0] + 2.0 * newton.c_cases[1], rel=1e-14)
    assert newton.c_cases[0] != pytest.approx(newton.c_cases[1], rel=1e-2)  # the two cases really differ


def test_run_folder_of_two_load_cases(tmp_path):
    data = two_load_dict(optimizer={"max_iterations": 15, "damping": 0.3},
                         output={"dump_every": 5, "pictures": True, "stress": True})
    import tomli_w

    case_file = tmp_path / "two.toml"
    case_file.write_text(tomli_w.dumps(data))
    out = tmp_path / "run"
    assert main(["run", str(case_file), "--out", str(out), "--quiet"]) == 0  # converges within its 15 iterations
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["status"], summary["error"]) == ("converged", None) and summary["iterations"] < 15
    cases = summary["load_cases"]
    assert [c["name"] for c in cases] == ["case0", "case1"]
    assert summary["c"] == pytest.approx(sum(c["weight"] * c["c"] for c in cases), rel=1e-12)
    assert summary["c_01"] == pytest.approx(sum(c["weight"] * c["c_01"] for c in cases), rel=1e-12)
    history = read_history(out / "history.csv")
    np.testing.assert_allclose(history["c"], history["c_case0"] + history["c_case1"], rtol=1e-9)
    _, first = read_dump(out / "final.dump")
    for name in ("case0", "case1"):
        _, own = read_dump(out / f"final.{name}.dump")
        np.testing.assert_array_equal(own["chi"], first["chi"])
        np.testing.assert_allclose(own["ux"], first[f"ux_{name}"], atol=1e-9)
        np.testing.assert_allclose(own["uy"], first[f"uy_{name}"], atol=1e-9)
        assert "s_vm" in own
        assert (out / f"final_01.{name}.dump").exists()
    assert not np.allclose(first["uy_case0"], first["uy_case1"])
    assert (out / "deformed.png").exists() and (out / "lammps.case1.log").exists()
    _, types = read_dump(out / "final.dump")
    assert np.sum(types["type"] == 3) >= 2  # loaded in either load case


def test_resume_with_two_load_cases_continues_each_equilibrium(tmp_path):
    import tomli_w

    case_file = tmp_path / "two.toml"
    case_file.write_text(tomli_w.dumps(two_load_dict(optimizer={"damping": 0.3},
                                                     output={"pictures": False, "checkpoint_every": 5})))
    full, cut = tmp_path / "full", tmp_path / "cut"
    # the full run converges before its cap of 20 (at 12); the cut one stops at 8 and its resume converges where it did
    assert main(["run", str(case_file), "--out", str(full), "--quiet", "--set", "optimizer.max_iterations=20"]) == 0
    assert main(["run", str(case_file), "--out", str(cut), "--quiet", "--set", "optimizer.max_iterations=8"]) == 1
    with np.load(cut / "checkpoint.npz") as data:
        assert data["positions"].shape[0] == 2
    assert main(["run", "--resume", str(cut), "--quiet", "--set", "optimizer.max_iterations=20"]) == 0
    assert (json.loads((cut / "summary.json").read_text())["iterations"]
            == json.loads((full / "summary.json").read_text())["iterations"])
    ha, hb = read_history(cut / "history.csv"), read_history(full / "history.csv")
    np.testing.assert_array_equal(ha["c_case1"], hb["c_case1"])
    np.testing.assert_array_equal(ha["c"], hb["c"])


# --- passive regions ---------------------------------------------------------------------------

PASSIVE = [{"box": [4.0, 8.0, 3.0, 4.0], "value": "solid"}, {"circle": [6.0, 1.5, 1.2], "value": "void"}]


@pytest.mark.parametrize("engine", ["newton", "lammps"])
def test_passive_particles_keep_their_value_and_the_volume_counts_them(engine):
    case = case_from_dict(beam_dict(12, 5, passive=PASSIVE, **quiet(solver={"engine": engine},
                                                                     optimizer={"max_iterations": 40})))
    problem = build_problem(case)
    solid, void = problem.passive_solid, problem.passive_void
    assert solid.sum() >= 4 and void.sum() >= 3
    seen = []
    result = optimize(case, callback=lambda row, chi, eq: seen.append(chi.copy()))
    n, f = problem.lattice.n_particles, case.optimizer.f
    for chi in seen + [result.chi]:
        assert np.all(chi[solid] == 1.0) and np.all(chi[void] == case.optimizer.chi_min)
        assert chi.sum() == pytest.approx(f * n, rel=1e-9)  # sum over all N, passive included
    assert np.all(result.chi_01[solid] == 1.0) and np.all(result.chi_01[void] == case.optimizer.chi_min)
    assert np.sum(result.chi_01 == 1.0) == round(f * n)
    s = result.summary()
    assert s["n_passive_solid"] == solid.sum() and s["n_passive_void"] == void.sum()
    assert s["volume_fraction"] == pytest.approx(f, rel=1e-9)
    design = ~(solid | void)
    assert s["volume_fraction_design"] == pytest.approx(
        (f * n - solid.sum() - case.optimizer.chi_min * void.sum()) / design.sum(), rel=1e-9)
    # the design variables moved: the passive ones are the only fixed ones
    assert np.ptp(result.chi[design]) > 0.5


def test_a_solid_passive_region_carries_load_that_its_neighbours_would_not():
    """The passive solid pad stays at chi = 1 although the optimum without it leaves it void:
    c with the pad at a place the optimiser empties is higher than without (a constraint costs)."""
    settings = quiet(optimizer={"max_iterations": 100, "damping": 0.3}, solver={"engine": "linear"})
    free = optimize(case_from_dict(beam_dict(12, 5, **settings)))
    emptied = int(np.argmin(free.chi))
    assert free.converged and free.chi[emptied] < 0.01
    x = free.model.lattice.positions[emptied]
    pad = [{"circle": [float(x[0]), float(x[1]), 1.1], "value": "solid"}]
    held = optimize(case_from_dict(beam_dict(12, 5, passive=pad, **settings)))
    assert held.converged and held.chi[emptied] == 1.0
    print(free.c, held.c)
    assert held.c > 1.01 * free.c


@pytest.mark.parametrize("passive,message", [
    ([{"box": [0, 12, 0, 3.5], "value": "solid"}], "passive solid alone holds"),
    ([{"box": [0, 12, 0, 2.0], "value": "void"}], "supports[0] holds"),
    ([{"circle": [6.0, 3.9, 0.8], "value": "void"}], "loads[0] acts on"),
    ([{"box": [2, 6, 1, 3], "value": "solid"}, {"circle": [4, 2, 1], "value": "void"}], "overlap"),
    ([{"box": [0.9, 12, 0.8, 3.5], "value": "void"}], "even every design particle at chi = 1"),
    ([{"circle": [6, 2, 0], "value": "void"}], "radius > 0"),
    ([{"circle": [60, 2, 1], "value": "void"}], "selects no particle"),
    ([{"circle": [6, 2, 1], "value": "hollow"}], "passive[0].value"),
])
def test_impossible_passive_regions_are_refused(passive, message):
    with pytest.raises(CaseError, match=message.replace("[", r"\[").replace("]", r"\]")):
        build_problem(case_from_dict(beam_dict(12, 5, passive=passive)))


@pytest.mark.parametrize("change,message", [
    (lambda d: d.update(loads=[LEFT]), "not both"),
    (lambda d: d.pop("load_cases"), "not neither"),
    (lambda d: d["load_cases"][1].update(name="case0"), "repeated: case0"),
    (lambda d: [lc.update(weight=0.0) for lc in d["load_cases"]], "every weight is 0"),
    (lambda d: d["load_cases"][0].update(weight=-1.0), "load_cases[0].weight"),
    (lambda d: d["load_cases"][0].update(name="left case"), "load_cases[0].name"),
    (lambda d: d["load_cases"][0].update(loads=[]), "case0 has no"),
    (lambda d: d["load_cases"][1]["loads"][0].update(box=[50.0, 60.0, 0.0, 1.0]) or d["load_cases"][1]["loads"][0].pop("at"),
     "load_cases[1].loads[0].box"),
])
def test_bad_load_cases_are_refused(change, message):
    data = two_load_dict()
    change(data)
    with pytest.raises(CaseError, match=message.replace("[", r"\[").replace("]", r"\]")):
        build_problem(case_from_dict(data))


# --- load cases with their own support displacements ------------------------------------------

def cantilever_cases(displacements, weights=None, engine="linear", **sections):
    from test_displacement_control import cantilever

    data = cantilever("force", 12, 5, solver={"engine": engine}, **quiet(optimizer={"max_iterations": 20,
                                                                                    "damping": 0.3}), **sections).to_dict()
    del data["loads"]
    data["supports"].append({"select": "right-mid", "fix": "y"})
    data["load_cases"] = [{"name": f"d{i}", "weight": (weights or [1.0] * len(displacements))[i],
                           "displacements": [{"support": 1, "displacement": [0.0, d]}]}
                          for i, d in enumerate(displacements)]
    return data


def test_load_cases_impose_their_own_support_displacements():
    """A tip pushed down in one load case and up in the other: the small-displacement energies are
    the same (U is quadratic in d), so two half-weight cases give the single displacement-controlled
    design; each load case's own tip displacement is in its own dump."""
    two = optimize(case_from_dict(cantilever_cases([-0.1, 0.1], [0.5, 0.5])))
    for row in two.history:
        assert row["c_d0"] == pytest.approx(row["c_d1"], rel=1e-9)
    single_data = cantilever_cases([-0.1])
    single = optimize(case_from_dict(single_data))
    np.testing.assert_allclose(two.chi, single.chi, atol=1e-8)
    assert two.c == pytest.approx(single.c, rel=1e-9)
    problem = build_problem(case_from_dict(cantilever_cases([-0.1, 0.1])))
    tip = problem.models[0].fixed[:, 1] & (problem.models[0].imposed[:, 1] != 0)
    assert problem.models[0].imposed[tip, 1][0] == -0.1 and problem.models[1].imposed[tip, 1][0] == 0.1
    assert case_from_dict(cantilever_cases([-0.1, 0.8])).load_steps == 4  # 0.8 mm in steps of 0.25 D


@pytest.mark.parametrize("change,message", [
    (lambda d: d["load_cases"][0]["displacements"][0].update(support=5), "load_cases[0].displacements[0].support = 5"),
    (lambda d: d["load_cases"][1]["displacements"][0].update(displacement=[0.1, 0.0]), "does not hold x"),
    (lambda d: d["load_cases"][1].update(displacements=[]), "d1 has no [[load_cases.loads]] and no support displacement"),
])
def test_bad_load_case_displacements_are_refused(change, message):
    data = cantilever_cases([-0.1, 0.1])
    change(data)
    with pytest.raises(CaseError, match=message.replace("[", r"\[").replace("]", r"\]")):
        build_problem(case_from_dict(data))
