"""The Method of Moving Asymptotes (MMA) for  min f0(x)  s.t.  g_i(x) <= 0,  xmin <= x <= xmax.

MMA (Svanberg 1987) replaces f0 and every g_i at the current design by a convex, separable
approximation  sum_j p_j/(U_j - x_j) + q_j/(x_j - L_j) + r  whose asymptotes L < x < U move with
the history of the design: they close in when a variable oscillates and open up when it moves
steadily. Each step solves that approximate subproblem, with artificial variables y_i, z that
keep it feasible, by a primal-dual interior-point method.

Implemented by us from the equations of K. Svanberg, "The method of moving asymptotes - a new
method for structural optimization" (IJNME 24, 1987) and "MMA and GCMMA - two methods for
nonlinear optimization" (KTH, 2007): the 2007 approximation (1.001/0.001 split of the gradient and
the raa0 term), asymptote rule and bounds, a0 = 1, a_i = 0, c_i = 1000, d_i = 1. Why our own:
the project is MIT (mmapy is GPL-3; nlopt's MMA hides its state), the state is a small dataclass a
checkpoint stores so a resumed run repeats the same steps bit for bit, and the subproblem is
separable: everything per variable is elementwise, and variables couple only through sums that
go through ``reduce`` (an MPI allreduce), so x may be split across ranks.

Units-free: each step divides f0 and every g_i by its total sensitivity sum_j |d/dx_j| (xmax_j -
xmin_j), so multiplying f0 or a g_i by a positive constant does not change the steps, and takes
raa0 and the per-variable barrier relative to the average share 1/n of it; so the subproblem's
accuracy and its Newton iteration count (~25) do not depend on n. Our choices beyond the papers:
that scaling, and the global maxima the interior-point method needs taken as a 512-norm (from
sums only, so that ``reduce`` stays a plain sum).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

ALBEFA = 0.1  # the subproblem's bounds alpha, beta stay this fraction of the way off the asymptotes
RAA0 = 1e-5  # keeps p and q positive where a derivative vanishes
A0, C_ARTIFICIAL, D_ARTIFICIAL = 1.0, 1000.0, 1.0
EPSILONS = 10.0 ** -np.arange(0, 8)  # barrier parameters of the interior-point method, 1 .. 1e-7
_ARRAY_FIELDS = ("x_old1", "x_old2", "low", "upp")

Reduce = Callable[[np.ndarray], np.ndarray]


@dataclass
class MMAState:
    iteration: int = 0  # MMA steps taken so far
    x_old1: np.ndarray | None = None  # design before the last step (x^(k-1))
    x_old2: np.ndarray | None = None  # x^(k-2)
    low: np.ndarray | None = None  # lower asymptotes of the last step
    upp: np.ndarray | None = None  # upper asymptotes

    def arrays(self, prefix: str = "mma_") -> dict[str, np.ndarray]:
        """What np.savez stores: every field as an array (absent arrays omitted), so a checkpoint
        can hold it and a resumed run takes bit-for-bit the same steps."""
        out = {prefix + "iteration": np.array(self.iteration, dtype=np.int64)}
        for name in _ARRAY_FIELDS:
            if getattr(self, name) is not None:
                out[prefix + name] = np.array(getattr(self, name), dtype=float)
        return out

    @classmethod
    def from_arrays(cls, data: Mapping, prefix: str = "mma_") -> MMAState:
        """Inverse of arrays(); data is a mapping such as np.load(...)'s NpzFile or a dict; a mapping
        without the prefix's keys gives a fresh MMAState()."""
        if prefix + "iteration" not in data:
            return cls()
        stored = {n: np.array(data[prefix + n], dtype=float) for n in _ARRAY_FIELDS if prefix + n in data}
        return cls(iteration=int(data[prefix + "iteration"]), **stored)


def mma_step(x, f0, df0, g, dg, xmin, xmax, state: MMAState, move: float = 0.5,
             reduce: Reduce | None = None, asyinit=0.5, asyincr=1.2, asydecr=0.7) -> tuple[np.ndarray, MMAState]:
    """One MMA step for  minimise f0(x)  subject to  g_i(x) <= 0 (i = 1..m),  xmin <= x <= xmax.
    x, df0, xmin, xmax: (n,); g: (m,); dg: (m, n). Returns the new x and the new state (the input
    state is not modified). move: the largest change of x per step as a fraction of (xmax - xmin).
    reduce: a function that sums a 1-D numpy array over all processes holding parts of x (MPI
    allreduce); default None = this process holds all of x. Every rank calls mma_step together with
    its own slice of x, df0, dg, xmin, xmax, state and the global f0 and g; reduce is then called
    equally often on each (the inputs are checked locally first: a refusal on one rank alone
    leaves the others waiting in reduce). f0 only enters the subproblem's constant: it is checked
    but does not change the step."""
    x, df0, g, dg, xmin, xmax = _checked_inputs(x, f0, df0, g, dg, xmin, xmax, state, move)
    total = (lambda a: a) if reduce is None else (lambda a: np.asarray(reduce(np.asarray(a, float)), float))
    span = xmax - xmin
    # Units-free: f0 and each g_i divided by its total sensitivity sum_j |derivative_j| span_j (so
    # they change by O(1) over the box, the scaling c = 1000 presumes); per-variable terms (raa0,
    # barrier) are taken relative to the average share 1/count of that sensitivity.
    sums = total(np.concatenate([[x.size], [np.abs(df0) @ span], np.abs(dg) @ span]))
    count, scale = sums[0], np.where(sums[1:] > 0, sums[1:], 1.0)
    df0, g, dg = df0 / scale[0], g / scale[1:], dg / scale[1:, None]
    low, upp = _asymptotes(x, span, state, asyinit, asyincr, asydecr)
    alpha = np.maximum.reduce([xmin, low + ALBEFA * (x - low), x - move * span])
    beta = np.minimum.reduce([xmax, upp - ALBEFA * (upp - x), x + move * span])

    def numerators(grad):  # p, q of the approximation: the gradient split by sign, 1.001 / 0.001
        up, down, floor = np.maximum(grad, 0.0), np.maximum(-grad, 0.0), RAA0 / (count * span)
        return ((upp - x) ** 2 * (1.001 * up + 0.001 * down + floor),
                (x - low) ** 2 * (0.001 * up + 1.001 * down + floor))

    p0, q0 = numerators(df0)
    p, q = numerators(dg)
    # Subproblem constraint i:  sum_j p_ij/(U_j-x_j) + q_ij/(x_j-L_j) - y_i - a_i z <= b_i, exact at x.
    b = total(p @ (1.0 / (upp - x)) + q @ (1.0 / (x - low))) - g
    x_new = _solve_subproblem(p0, q0, p, q, b, low, upp, alpha, beta, count, total)
    old2 = None if state.x_old1 is None else state.x_old1.copy()
    return x_new, MMAState(state.iteration + 1, x.copy(), old2, low, upp)


def _asymptotes(x, span, state, asyinit, asyincr, asydecr):
    """L, U: x -/+ asyinit*span in the first two steps, then widened (asyincr) where x kept its
    direction, narrowed (asydecr) where it reversed, within x -/+ [0.01, 10] span."""
    if state.iteration < 2 or any(getattr(state, n) is None for n in _ARRAY_FIELDS):
        return x - asyinit * span, x + asyinit * span
    trend = (x - state.x_old1) * (state.x_old1 - state.x_old2)
    factor = np.where(trend > 0, asyincr, np.where(trend < 0, asydecr, 1.0))
    low = np.clip(x - factor * (state.x_old1 - state.low), x - 10 * span, x - 0.01 * span)
    upp = np.clip(x + factor * (state.upp - state.x_old1), x + 0.01 * span, x + 10 * span)
    return low, upp


def _global_max(blocks, total):
    """The largest entry (>= 0) of the arrays over all ranks from sums only: the p-norm
    (sum v^p)^(1/p), p = 512, at most N^(1/512) too large (1.03 for N = 4e6 equal entries), the
    same on one process as split. To avoid overflow it is taken relative to B >= the maximum, the
    32-norm of the ranks' local maxima; entries below B/3.7 add < 1e-290 and are left out."""
    local = max(float(np.max(v, initial=0.0)) for v in blocks)
    scale = total(np.array([local]))[0]
    if scale == 0.0:
        return 0.0
    bound = scale * total(np.array([(local / scale) ** 32]))[0] ** (1 / 32)
    power_sum = 0.0
    for v in blocks:
        r = v[v > bound * 1e-290 ** (1 / 512)] / bound
        for _ in range(9):  # r**512
            np.multiply(r, r, out=r)
        power_sum += float(np.sum(r))
    return bound * total(np.array([power_sum]))[0] ** (1 / 512)


def _subproblem_start(alpha, beta, count, c):
    """The interior-point start of ``_solve_subproblem``: x mid-way between its bounds, its
    multipliers xsi, eta from the distances to them (over count), and the packed w (y, lam, s,
    z, zet at 1, mu at max(1, c / 2))."""
    m = len(c)
    x0 = 0.5 * (alpha + beta)
    v = (x0, np.maximum(1.0, 1 / (x0 - alpha)) / count, np.maximum(1.0, 1 / (beta - x0)) / count)
    w = np.concatenate([np.ones(m), np.ones(m), np.maximum(1.0, c / 2), np.ones(m), [1.0, 1.0]])
    return v, w


def _solve_subproblem(p0, q0, p, q, b, low, upp, alpha, beta, count, total):
    """Primal-dual interior-point (Newton) solution of the KKT conditions of the MMA subproblem,
    relaxed by eps -> 0. The per-variable unknowns x, xsi, eta (xsi, eta: multipliers of
    alpha <= x <= beta) are arrays over n; the global ones y, lam, mu, s (m each; mu, s: multipliers
    of y >= 0 and slacks), z, zet are packed into one vector w. Eliminating the per-variable
    unknowns from the Newton system leaves an (m+1) x (m+1) system for lam, z. Per-variable
    residuals are O(1/count) (see mma_step), so their barrier is eps/count and they are weighted
    by count in the stopping test and the residual norm: the iteration count does not grow with n."""
    m = len(b)
    a, c, d = np.zeros(m), np.full(m, C_ARTIFICIAL), np.full(m, D_ARTIFICIAL)

    def unpack(w):
        return (*w[:4 * m].reshape(4, m), w[4 * m], w[4 * m + 1])  # y, lam, mu, s, z, zet

    def residuals(v, w, eps):
        """Per-variable residuals (times count), global ones, and the norm of both."""
        x, xsi, eta = v
        y, lam, mu, s, z, zet = unpack(w)
        ux, xl, eps_x = upp - x, x - low, eps / count
        res_n = [count * r for r in ((p0 + lam @ p) / (ux * ux) - (q0 + lam @ q) / (xl * xl) - xsi + eta,
                                     xsi * (x - alpha) - eps_x, eta * (beta - x) - eps_x)]
        sums = total(np.concatenate([p @ (1 / ux) + q @ (1 / xl), [sum(r @ r for r in res_n)]]))
        res_m = np.concatenate([c + d * y - lam - mu, sums[:m] - a * z - y + s - b, mu * y - eps,
                                lam * s - eps, [A0 - zet - a @ lam, zet * z - eps]])
        return res_n, res_m, np.sqrt(sums[m] / count + res_m @ res_m)

    def newton_step(v, w, eps):
        x, xsi, eta = v
        y, lam, mu, s, z, zet = unpack(w)
        ux, xl, xa, bx, eps_x = upp - x, x - low, x - alpha, beta - x, eps / count
        ux2, xl2 = ux * ux, xl * xl
        plam, qlam = p0 + lam @ p, q0 + lam @ q
        del_x = plam / ux2 - qlam / xl2 - eps_x / xa + eps_x / bx
        diag_x = 2 * (plam / (ux2 * ux) + qlam / (xl2 * xl)) + xsi / xa + eta / bx
        grad_g = p / ux2 - q / xl2  # d(constraint_i)/dx_j, (m, n)
        scaled = grad_g / diag_x
        sums = total(np.concatenate([p @ (1 / ux) + q @ (1 / xl), scaled @ del_x, (scaled @ grad_g.T).ravel()]))
        gvec, g_del_x, g_d_g = sums[:m], sums[m:2 * m], sums[2 * m:].reshape(m, m)
        del_y = c + d * y - lam - eps / y
        del_z = A0 - a @ lam - eps / z
        del_lam = gvec - a * z - y - b + eps / lam
        diag_y = d + mu / y
        matrix = np.zeros((m + 1, m + 1))
        matrix[:m, :m] = g_d_g + np.diag(s / lam + 1 / diag_y)
        matrix[:m, m] = matrix[m, :m] = a
        matrix[m, m] = -zet / z
        solution = np.linalg.solve(matrix, np.concatenate([del_lam + del_y / diag_y - g_del_x, [del_z]]))
        d_lam, d_z = solution[:m], solution[m]
        d_x = -(del_x + d_lam @ grad_g) / diag_x
        d_y = (d_lam - del_y) / diag_y
        dv = (d_x, -xsi + (eps_x - xsi * d_x) / xa, -eta + (eps_x + eta * d_x) / bx)
        dw = np.concatenate([d_y, d_lam, -mu + (eps - mu * d_y) / y, -s + (eps - s * d_lam) / lam,
                             [d_z, -zet + (eps - zet * d_z) / z]])
        # Largest step keeping x - alpha, beta - x and every multiplier positive (1.01: not onto 0).
        shrink = (-d_x / xa, d_x / bx, -dv[1] / xsi, -dv[2] / eta)
        largest = max(_global_max(shrink, total), np.max(-dw / w, initial=0.0))
        return dv, dw, 1.0 / max(1.0, 1.01 * largest)

    v, w = _subproblem_start(alpha, beta, count, c)
    for eps in EPSILONS:
        res_n, res_m, norm = residuals(v, w, eps)
        for _ in range(200):
            if max(_global_max([np.abs(r) for r in res_n], total), np.max(np.abs(res_m))) <= 0.9 * eps:
                break
            dv, dw, step = newton_step(v, w, eps)
            for _ in range(50):  # halve the step until the residual norm does not grow
                v_try = tuple(u + step * du for u, du in zip(v, dv))
                w_try = w + step * dw
                res_n, res_m, norm_try = residuals(v_try, w_try, eps)
                if norm_try <= norm:
                    break
                step /= 2
            else:
                # no step lowers the residual: a round-off floor above 0.9 eps, where halving on
                # would cost many residuals per eps for nothing; take what there is
                res_n, res_m, norm = residuals(v, w, eps)
                break
            v, w, norm = v_try, w_try, norm_try
    return v[0].copy()


def _checked_inputs(x, f0, df0, g, dg, xmin, xmax, state, move):
    x = np.asarray(x, dtype=float)
    if x.ndim != 1:
        raise ValueError(f"x must be 1-D (n,), got shape {x.shape}")
    g = np.atleast_1d(np.asarray(g, dtype=float))
    n, m = x.shape[0], g.shape[0]
    if g.ndim != 1 or m == 0:
        raise ValueError(f"g must be 1-D with at least one constraint (m >= 1), got shape {g.shape}")
    arrays = {"x": x, "df0": df0, "g": g, "dg": np.atleast_2d(np.asarray(dg, dtype=float)),
              "xmin": xmin, "xmax": xmax, **{n_: getattr(state, n_) for n_ in _ARRAY_FIELDS}}
    expected = {"g": (m,), "dg": (m, n)}
    for name, value in arrays.items():
        if value is None:
            continue
        value = arrays[name] = np.asarray(value, dtype=float)
        shape = expected.get(name, (n,))
        if value.shape != shape:
            what = f"state.{name}" if name in _ARRAY_FIELDS else name
            raise ValueError(f"{what} has shape {value.shape}, expected {shape} (n = {n} from x, m = {m} from g)")
        if not np.all(np.isfinite(value)):
            raise ValueError(f"{name} has non-finite values")
    if not np.isfinite(f0):
        raise ValueError(f"f0 must be finite, got {f0}")
    if not 0 < move:
        raise ValueError(f"move must be positive, got {move}")
    xmin, xmax = arrays["xmin"], arrays["xmax"]
    if np.any(xmin >= xmax):
        j = int(np.argmax(xmin >= xmax))
        raise ValueError(f"xmin must be < xmax for every variable (fix equal ones outside MMA): "
                         f"xmin[{j}] = {xmin[j]}, xmax[{j}] = {xmax[j]}")
    if np.any((x < xmin) | (x > xmax)):
        raise ValueError("x must lie within [xmin, xmax]")
    return x, arrays["df0"], g, arrays["dg"], xmin, xmax
