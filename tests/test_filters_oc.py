import numpy as np
import pytest

from deto_lammps.mechanics.lattice import hexagonal_lattice
from deto_lammps.optim.filters import SensitivityFilter
from deto_lammps.optim.oc import oc_update


def brute_force_filter(positions, chi, dc, rmin):
    """Eq. 20 with explicit loops, the particle itself included."""
    out = np.empty_like(dc)
    for i in range(len(chi)):
        num = den = 0.0
        for k in range(len(chi)):
            r = np.linalg.norm(positions[i] - positions[k])
            if r < rmin:
                w = max(0.0, 1.0 - r / rmin)
                num += dc[k] * w * chi[k]
                den += w
        out[i] = num / (chi[i] * den)
    return out


@pytest.mark.parametrize("rmin", [1.1, 1.5, 2.0, 3.0])
def test_filter_follows_eq20(rng, rmin):
    lat = hexagonal_lattice(8, 5)
    chi = rng.uniform(1e-3, 1, lat.n_particles)
    dc = -rng.uniform(0, 2, lat.n_particles)
    filt = SensitivityFilter(lat, rmin)
    np.testing.assert_allclose(filt(chi, dc), brute_force_filter(lat.positions, chi, dc, rmin), rtol=1e-12)


@pytest.mark.parametrize("rmin", [1.5, 3.0])
def test_filter_keeps_uniform_field(rmin):
    lat = hexagonal_lattice(10, 6)
    chi = np.full(lat.n_particles, 0.4)
    dc = np.full(lat.n_particles, -3.0)
    np.testing.assert_allclose(SensitivityFilter(lat, rmin)(chi, dc), dc, rtol=1e-13)


@pytest.mark.parametrize("rmin", [None, 0.5, 1.0])
def test_filter_off_is_identity(rng, rmin):
    lat = hexagonal_lattice(10, 6)
    chi = rng.uniform(1e-3, 1, lat.n_particles)
    dc = -rng.uniform(0, 2, lat.n_particles)
    np.testing.assert_allclose(SensitivityFilter(lat, rmin)(chi, dc), dc, rtol=1e-14)


def reference_oc(chi, dc, f, chi_min, move, damping):
    """Sigmund's bisection on lambda, run to a tight relative tolerance."""
    l1, l2 = 1e-30, 1e30
    for _ in range(400):
        lmid = np.sqrt(l1 * l2)
        new = np.clip(chi * (-dc / lmid) ** damping, np.maximum(chi_min, chi - move), np.minimum(1, chi + move))
        if new.sum() > f * len(chi):
            l1 = lmid
        else:
            l2 = lmid
        if l2 / l1 - 1 < 1e-15:
            break
    return new


@pytest.mark.parametrize("f", [0.05, 0.3, 0.6, 0.95])
@pytest.mark.parametrize("move", [0.05, 0.2, 1.0])
def test_oc_constraints(rng, f, move):
    n = 500
    chi = np.clip(rng.normal(f, 0.2, n), 1e-3, 1)
    chi *= f * n / chi.sum()
    chi = np.clip(chi, 1e-3, 1)
    dc = -(10.0 ** rng.uniform(-6, 2, n))
    new = oc_update(chi, dc, f, 1e-3, move, 0.5)
    lower, upper = np.maximum(1e-3, chi - move), np.minimum(1, chi + move)
    if lower.sum() < f * n < upper.sum():
        assert abs(new.sum() - f * n) <= 1e-6
    assert np.all(new >= 1e-3) and np.all(new <= 1)
    assert np.all(np.abs(new - chi) <= move + 1e-15)
    np.testing.assert_allclose(new, reference_oc(chi, dc, f, 1e-3, move, 0.5), atol=1e-9)


def test_oc_moves_material_towards_high_sensitivity():
    chi = np.full(4, 0.5)
    new = oc_update(chi, np.array([-4.0, -1.0, -1.0, -0.25]), 0.5, 1e-3, 1.0, 0.5)
    assert new[0] > new[1] > new[3]
    assert new[1] == pytest.approx(new[2], rel=1e-14)
    assert new.sum() == pytest.approx(2.0, abs=1e-12)


def test_period_two_cycle_is_told_from_a_damped_oscillation():
    from deto_lammps.optim.oc import period_two_cycle

    n = np.arange(30)
    cycling = list(1.0 + 0.01 * (-1.0) ** n)
    assert period_two_cycle(cycling, [0.2] * 30, move=0.2)
    assert not period_two_cycle(cycling, [0.05] * 30, move=0.2)  # steps well below the move limit
    descending = list(1.0 / (1 + n))
    assert not period_two_cycle(descending, [0.2] * 30, move=0.2)
    damped = list(1.0 + 0.05 * (-0.5) ** n)
    assert not period_two_cycle(damped, list(0.2 * 0.5 ** n), move=0.2)
    assert not period_two_cycle(cycling[:5], [0.2] * 5, move=0.2)  # too short to tell


@pytest.mark.slow
def test_cantilever_cycle_is_reported_and_smaller_damping_converges():
    """docs/developer/design-notes.md, *OC damping and period-2 cycles*: with p = 2 and damping 0.5 a cantilever falls into a period-2 cycle at the
    move limit; damping 0.3 converges to a lower c."""
    from deto_lammps.optim.run import optimize
    from deto_lammps.setup.case import case_from_dict

    def cantilever(damping):
        return case_from_dict({
            "geometry": {"nelx": 30, "nely": 10},
            "supports": [{"box": [0.0, 0.6, 0.0, 20.0], "fix": "xy"}],
            "loads": [{"select": "right-mid", "force": [0.0, -1.0]}],
            "optimizer": {"max_iterations": 250, "damping": damping},
            "solver": {"engine": "newton"}, "output": {"progress": False},
        })

    cycling = optimize(cantilever(0.5))
    assert not cycling.converged and cycling.cycle_since is not None
    assert cycling.summary()["cycle_since_iteration"] == cycling.cycle_since
    damped = optimize(cantilever(0.3))
    assert damped.converged and damped.cycle_since is None
    assert damped.c < cycling.c
