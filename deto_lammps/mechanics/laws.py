"""Bond laws U_ij = k_ij g(delta_ij), delta = r - r0 (paper Eq. 14-16; Part 2, Masoero et al. 2022).

Every law is written in the dimensionless x = a delta as g(delta) = G(x) / a^2, so that
g'(delta) = G'(x) / a and g''(delta) = G''(x), with G(0) = G'(0) = 0 and G''(0) = 1: k_ij is
the small-strain bond stiffness of every law, and all laws agree at small loads. ``a`` is in
1/mm (delta in mm), k in kN/mm, energies k g in J, forces k g' in kN.

The energy of each bond is linear in k_ij, so for any law the sensitivity of the complementary
energy keeps the form dc/dchi_i = -(p / chi_i) sum_j U_ij (objective.sensitivity).

Each law also names its LAMMPS route: a bond style whose energy is one per-bond coefficient times
a shape that is fixed per case (``LammpsRoute``). harmonic and morse are LAMMPS' own styles; the
other laws run on ``bond_style deto``, a small plugin shipped with the package
(``deto_lammps/plugin/bond_deto.cpp``, built on first use by ``lammps_plugin.py``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

_LN2 = np.log(2.0)


def _exp_minus_one_plus(x: np.ndarray) -> np.ndarray:
    """exp(-x) - 1 + x, by its series where expm1(-x) + x would cancel (|x| < 1e-3)."""
    small = np.abs(x) < 1e-3
    with np.errstate(over="ignore"):
        out = np.expm1(-x) + x
    xs = x[small]
    out[small] = xs * xs * (0.5 - xs * (1 / 6 - xs * (1 / 24 - xs / 120)))
    return out


def _log_cosh(x: np.ndarray) -> np.ndarray:
    """ln cosh x: log1p(2 sinh^2(x/2)) keeps full precision near 0; |x| - ln 2 + log1p(e^-2|x|)
    does not overflow for large |x|."""
    ax = np.abs(x)
    out = np.empty_like(ax)
    small = ax < 40.0
    s = np.sinh(0.5 * x[small])
    out[small] = np.log1p(2.0 * s * s)
    out[~small] = ax[~small] - _LN2 + np.log1p(np.exp(-2.0 * ax[~small]))
    return out


def _sech2(x: np.ndarray) -> np.ndarray:
    """1 / cosh^2 x without overflow: 4 e^-2|x| / (1 + e^-2|x|)^2."""
    e = np.exp(-2.0 * np.abs(x))
    return 4.0 * e / (1.0 + e) ** 2


def _overflowing(f: Callable[[np.ndarray], np.ndarray]) -> Callable[[np.ndarray], np.ndarray]:
    """Laws that stiffen exponentially grow past the largest double at |x| ~ 710: inf, not a warning."""

    def wrapped(x):
        with np.errstate(over="ignore"):
            return f(x)

    return wrapped


@dataclass(frozen=True)
class _Shape:
    """G, G', G'' of x = a delta, and the bond force k g' can reach (per unit k, times 1/a)."""

    G: Callable[[np.ndarray], np.ndarray]
    dG: Callable[[np.ndarray], np.ndarray]
    d2G: Callable[[np.ndarray], np.ndarray]
    peak_tension: float  # max of G'(x) over x > 0 (inf: no limit)
    peak_compression: float  # max of -G'(x) over x < 0
    behaviour: str
    strength: str = ""  # the peak force in words, for messages


SHAPES: dict[str, _Shape] = {
    "harmonic": _Shape(
        G=lambda x: 0.5 * x * x, dG=lambda x: x, d2G=lambda x: np.ones_like(x),
        peak_tension=np.inf, peak_compression=np.inf, behaviour="linear",
    ),
    "tanh": _Shape(
        G=_log_cosh, dG=np.tanh, d2G=_sech2,
        peak_tension=1.0, peak_compression=1.0, behaviour="saturates at k/a in tension and compression",
        strength="k/a in tension and compression",
    ),
    "exp-tension-soft": _Shape(
        G=_overflowing(_exp_minus_one_plus), dG=_overflowing(lambda x: -np.expm1(-x)),
        d2G=_overflowing(lambda x: np.exp(-x)),
        peak_tension=1.0, peak_compression=np.inf, behaviour="saturates at k/a in tension, stiffens in compression",
        strength="k/a in tension",
    ),
    "exp-compression-soft": _Shape(
        G=_overflowing(lambda x: _exp_minus_one_plus(-x)), dG=_overflowing(np.expm1), d2G=_overflowing(np.exp),
        peak_tension=np.inf, peak_compression=1.0, behaviour="saturates at k/a in compression, stiffens in tension",
        strength="k/a in compression",
    ),
    "sinh": _Shape(
        G=_overflowing(lambda x: 2.0 * np.sinh(0.5 * x) ** 2), dG=_overflowing(np.sinh), d2G=_overflowing(np.cosh),
        peak_tension=np.inf, peak_compression=np.inf, behaviour="stiffens in tension and compression",
    ),
    "morse": _Shape(
        G=_overflowing(lambda x: 0.5 * np.expm1(-x) ** 2),
        dG=_overflowing(lambda x: -np.expm1(-x) * np.exp(-x)),
        d2G=_overflowing(lambda x: np.exp(-x) * (2.0 * np.exp(-x) - 1.0)),
        peak_tension=0.25, peak_compression=np.inf,
        behaviour="peak tension k/(4a) at delta = ln 2 / a, then softening; stiffens in compression",
        strength="k/(4a) in tension",
    ),
}

LAW_NAMES = tuple(SHAPES)


@dataclass(frozen=True)
class LammpsRoute:
    """How LAMMPS evaluates a law with one coefficient per bond type.

    ``bond_coeff TYPE scale*k_ij TAIL``: the first coefficient is ``scale`` times the bond
    stiffness (the energy is linear in it), ``tail`` the constants that follow it on every line.
    """

    bond_style: str
    scale: float
    tail: tuple[float, ...]
    plugin: bool
    """True when the style is ``bond_style deto`` from the package's plugin."""

    def coefficient(self, stiffness: np.ndarray) -> np.ndarray:
        return self.scale * stiffness


@dataclass(frozen=True)
class BondLaw:
    """A bond law: its name (``material.law``) and nonlinearity parameter ``a`` (1/mm).

    ``harmonic`` ignores ``a`` (its shape is the same for every a).
    """

    name: str = "harmonic"
    a: float = 1.0

    def __post_init__(self):
        if self.name not in SHAPES:
            raise ValueError(f"unknown bond law {self.name!r}; known: {', '.join(LAW_NAMES)}")
        if not (np.isfinite(self.a) and self.a > 0):
            raise ValueError(f"bond law parameter a must be finite and > 0, got {self.a}")

    @property
    def shape(self) -> _Shape:
        return SHAPES[self.name]

    @property
    def is_linear(self) -> bool:
        return self.name == "harmonic"

    @property
    def label(self) -> str:
        return "harmonic" if self.is_linear else f"{self.name} (a = {self.a:g} 1/mm)"

    def g(self, delta: np.ndarray) -> np.ndarray:
        """Energy per unit stiffness, mm^2 (J per kN/mm)."""
        x = self.a * np.asarray(delta, dtype=float)
        return self.shape.G(x) / self.a**2

    def dg(self, delta: np.ndarray) -> np.ndarray:
        """Bond tension per unit stiffness, mm (kN per kN/mm); positive when stretched."""
        x = self.a * np.asarray(delta, dtype=float)
        return self.shape.dG(x) / self.a

    def d2g(self, delta: np.ndarray) -> np.ndarray:
        """Tangent stiffness per unit stiffness (dimensionless); 1 at delta = 0."""
        x = self.a * np.asarray(delta, dtype=float)
        return self.shape.d2G(x)

    def energy(self, stiffness: np.ndarray, delta: np.ndarray) -> np.ndarray:
        """U_ij = k_ij g(delta_ij) per bond, J."""
        return stiffness * self.g(delta)

    def tension(self, stiffness: np.ndarray, delta: np.ndarray) -> np.ndarray:
        """T_ij = k_ij g'(delta_ij) per bond, kN, tension positive."""
        return stiffness * self.dg(delta)

    @property
    def strength(self) -> str:
        """The largest force one bond carries, in words ('' when the law never saturates)."""
        return self.shape.strength

    @property
    def saturates(self) -> bool:
        return bool(np.isfinite(self.shape.peak_tension) or np.isfinite(self.shape.peak_compression))

    def lammps_route(self, r0: float, prefer_plugin: bool = False) -> LammpsRoute:
        """The bond style and per-bond coefficient that reproduce this law exactly.

        harmonic: LAMMPS' E = K (r - r0)^2, so K = k / 2. morse: E = D0 (1 - e^{-alpha delta})^2,
        so D0 = k / (2 a^2), alpha = a. Every other law (or any law, with ``prefer_plugin``):
        ``bond_style deto LAW a`` with E = k g(delta), coefficients ``k r0``.
        """
        if not prefer_plugin and self.name == "harmonic":
            return LammpsRoute("harmonic", 0.5, (r0,), plugin=False)
        if not prefer_plugin and self.name == "morse":
            return LammpsRoute("morse", 1.0 / (2.0 * self.a**2), (self.a, r0), plugin=False)
        return LammpsRoute(f"deto {self.name} {self.a!r}", 1.0, (r0,), plugin=True)
