"""The half model behind the Problem's face (setup.problem.Problem: volume_weights,
reported_figure, fold_operator, reported_chi, reported_equilibria): the identity for a whole
model, the whole's figures for a half; and a nonlinear law on the Newton engine, whose mirror
bonds take any law, gives the whole's design."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from deto_lammps.optim.run import optimize
from deto_lammps.setup.case import case_from_dict
from deto_lammps.setup.problem import build_problem


def beam(planes=(), hinge=False, iterations=40, **material):
    """21 x 9 beam, 1 kN down at the top middle: hinge and roller (``hinge``) or a roller at each end."""
    return case_from_dict({
        "geometry": {"nelx": 21, "nely": 9, "symmetry": list(planes)},
        "supports": [{"select": "bottom-left", "fix": "xy" if hinge else "y"}, {"select": "bottom-right", "fix": "y"}],
        "loads": [{"select": "top-middle", "force": [0.0, -1.0]}],
        "optimizer": {"max_iterations": iterations},
        "solver": {"engine": "newton"},
        "material": material,
        "output": {"zero_one": False, "pictures": False, "dump_every": 0},
    })


def test_a_whole_model_s_face_is_the_identity():
    problem = build_problem(beam(hinge=True))
    chi = np.linspace(0.1, 1.0, problem.lattice.n_particles)
    assert problem.reported_chi(chi) is chi
    assert problem.reported_figure(0.25) == 0.25
    assert problem.whole_lattice is problem.lattice
    matrix = sp.identity(problem.lattice.n_particles, format="csr")
    assert problem.fold_operator(matrix) is matrix
    np.testing.assert_array_equal(problem.volume_weights, 1)


def test_a_half_model_s_face_gives_the_whole():
    whole, half = build_problem(beam(hinge=True)), build_problem(beam(planes=["x = 10.5"]))
    n, n_half = whole.lattice.n_particles, half.lattice.n_particles
    assert half.whole_lattice.n_particles == n and n_half < n
    assert half.reported_figure(0.25) == 0.5  # one plane: c of the whole is twice the half's
    assert half.volume_weights.sum() == n and set(np.unique(half.volume_weights)) == {1, 2}
    chi = np.linspace(0.1, 1.0, n_half)
    unfolded = half.reported_chi(chi)
    assert len(unfolded) == n
    assert half.volume_of(chi) == pytest.approx(float(np.mean(unfolded)), rel=1e-14)
    # the folded filter of a design symmetric in the whole: the whole's filter's, read on the half
    from deto_lammps.optim.filters import filter_weights

    h = filter_weights(half.whole_lattice, 1.5)
    folded = half.fold_operator(h)
    assert folded.shape == (n_half, n_half)
    in_whole = half.symmetry.in_whole
    np.testing.assert_allclose(folded @ chi, (h @ unfolded)[in_whole], rtol=1e-14)


def test_half_model_with_a_nonlinear_law_equals_the_whole_on_newton():
    law = {"law": "morse", "a": 5.0}
    whole = optimize(beam(hinge=True, iterations=8, **law))
    half = optimize(beam(planes=["x = 10.5"], iterations=8, **law))
    assert half.iterations == whole.iterations == 8
    for a, b in zip(whole.history, half.history):
        assert b["c"] == pytest.approx(a["c"], rel=1e-9)
    np.testing.assert_allclose(half.chi, whole.chi, atol=1e-7)
