"""Hertz point contact between a ball and a raceway groove (paper eq. 1).

The paper takes the load-deflection factor ``K_n`` of eq. (1), ``Q = K_n δ_n^{3/2}``, "in line with
[1]" (Harris). This module computes it from the exact elliptic-integral solution of the Hertz problem
(default) or from the Hamrock–Brewe closed-form approximations, for the inner and the outer contact of
a ball, and combines the two in series.

Curvature sums (ball body I, raceway body II; direction 1 = rolling, 2 = transverse), with
``f = r/D`` the groove conformity and ``γ = D cos α / d_m``::

    inner: Σρ = (1/D)(4 − 1/f_i + 2γ/(1−γ)),  F(ρ) = (1/f_i + 2γ/(1−γ)) / (4 − 1/f_i + 2γ/(1−γ))
    outer: Σρ = (1/D)(4 − 1/f_o − 2γ/(1+γ)),  F(ρ) = (1/f_o − 2γ/(1+γ)) / (4 − 1/f_o − 2γ/(1+γ))

The ellipticity ``κ = a/b`` solves ``F(ρ) = [(κ²+1)E(m) − 2K(m)] / [(κ²−1)E(m)]`` with the elliptic
parameter ``m = 1 − 1/κ²`` (``scipy.special.ellipk``/``ellipe`` take the parameter, not the modulus).
Then, with ``η = (1−ν_I²)/E_I + (1−ν_II²)/E_II``::

    δ* = (2K/π) (π/(2κ²E))^{1/3},   a* = (2κ²E/π)^{1/3},   b* = (2E/(πκ))^{1/3}
    K_p = 2^{3/2} / (1.5 η) · Σρ^{−1/2} · δ*^{−3/2}                      [N/m^1.5]
    a = a* (3Qη/(2Σρ))^{1/3},   b = b* (3Qη/(2Σρ))^{1/3},   p_max = 3Q/(2πab)

and the two contacts of a ball in series: ``K_n = [(1/K_i)^{2/3} + (1/K_o)^{2/3}]^{−3/2}``.
All quantities SI.
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import numpy as np

HertzMethod = Literal["exact", "hamrock-brewe"]


class Contact(NamedTuple):
    """Hertz constants of one ball–raceway contact, independent of the load."""

    #: Curvature sum Σρ [1/m].
    sum_rho: float
    #: Curvature difference F(ρ) [-].
    f_rho: float
    #: Ellipticity κ = a/b [-] (a across the groove, b along the rolling direction).
    kappa: float
    #: Dimensionless deflection δ* [-].
    delta_star: float
    #: Dimensionless semi-major axis a* [-].
    a_star: float
    #: Dimensionless semi-minor axis b* [-].
    b_star: float
    #: Elastic constant η = (1−ν_I²)/E_I + (1−ν_II²)/E_II [1/Pa].
    eta: float
    #: Load-deflection factor K_p of this contact alone, Q = K_p δ^{3/2} [N/m^1.5].
    K: float

    def semi_axes(self, Q):
        """Contact ellipse semi-axes ``(a, b)`` [m] for normal load ``Q`` [N] (array-like, Q >= 0)."""
        c = np.cbrt(3.0 * np.asarray(Q, dtype=float) * self.eta / (2.0 * self.sum_rho))
        return self.a_star * c, self.b_star * c

    def max_pressure(self, Q):
        """Maximum Hertz contact pressure ``p_max = 3Q/(2πab)`` [Pa] for normal load ``Q`` [N]."""
        Q = np.asarray(Q, dtype=float)
        a, b = self.semi_axes(Q)
        with np.errstate(invalid="ignore", divide="ignore"):
            p = np.where(Q > 0.0, 1.5 * Q / (np.pi * a * b), 0.0)
        return p


def curvature(D: float, f: float, gamma: float, inner: bool) -> tuple[float, float]:
    """Curvature sum Σρ [1/m] and difference F(ρ) [-] of a ball (diameter ``D`` [m]) in a groove.

    ``f`` is the groove conformity r/D, ``gamma = D cos α / d_m``; ``inner`` selects the inner-race
    (convex in the rolling direction) or outer-race (concave) contact.
    """
    rolling = 2.0 * gamma / (1.0 - gamma) if inner else -2.0 * gamma / (1.0 + gamma)
    sum_rho = (4.0 - 1.0 / f + rolling) / D
    f_rho = (1.0 / f + rolling) / (4.0 - 1.0 / f + rolling)
    return sum_rho, f_rho


def _f_of_kappa(kappa: float) -> float:
    from scipy.special import ellipe, ellipk  # on first use, as scipy.optimize below

    m = 1.0 - 1.0 / kappa**2
    E = ellipe(m)
    return ((kappa**2 + 1.0) * E - 2.0 * ellipk(m)) / ((kappa**2 - 1.0) * E)


def contact(
    D: float,
    f: float,
    gamma: float,
    inner: bool,
    E_ball: float,
    nu_ball: float,
    E_race: float,
    nu_race: float,
    method: HertzMethod = "exact",
) -> Contact:
    """Hertz constants of the inner (``inner=True``) or outer contact of a ball (eq. 1).

    Parameters
    ----------
    D : ball diameter [m]; f : groove conformity r/D [-], > 0.5; gamma : D cos α / d_m [-];
    E_ball, nu_ball, E_race, nu_race : Young's moduli [Pa] and Poisson's ratios [-];
    method : ``"exact"`` (elliptic integrals, default) or ``"hamrock-brewe"`` (closed forms).
    """
    if not f > 0.5:
        raise ValueError(f"groove conformity must be > 0.5, got {f}")
    sum_rho, f_rho = curvature(D, f, gamma, inner)
    eta = (1.0 - nu_ball**2) / E_ball + (1.0 - nu_race**2) / E_race
    if method == "exact":
        from scipy.optimize import brentq  # on first use: scipy.optimize costs the command line ~1 s
        from scipy.special import ellipe, ellipk

        kappa = brentq(lambda k: _f_of_kappa(k) - f_rho, 1.0 + 1e-9, 1e4, xtol=1e-14, rtol=1e-14)
        m = 1.0 - 1.0 / kappa**2
        Em, Km = float(ellipe(m)), float(ellipk(m))
    elif method == "hamrock-brewe":
        # Effective radii in the rolling (x) and transverse (y) directions.
        rolling = 2.0 * gamma / (1.0 - gamma) if inner else -2.0 * gamma / (1.0 + gamma)
        Rx = D / (2.0 + rolling)
        Ry = D / (2.0 - 1.0 / f)
        ratio = Ry / Rx
        kappa = 1.0339 * ratio**0.636
        Em = 1.0003 + 0.5968 / ratio
        Fm = 1.5277 + 0.6023 * np.log(ratio)
        # Hamrock–Brewe: δ = F [9/(2 E R) (Q/(π κ E'))²]^{1/3}; express it as δ* of the exact form:
        # δ = δ* (3Qη/(2Σρ))^{2/3} Σρ/2 with E' = 2/η and 1/R = Σρ gives δ* below.
        R = 1.0 / sum_rho
        Eprime = 2.0 / eta
        # δ(Q=1) from both expressions
        delta_hb = Fm * np.cbrt(9.0 / (2.0 * Em * R) * (1.0 / (np.pi * kappa * Eprime)) ** 2)
        delta_unit = np.cbrt(3.0 * eta / (2.0 * sum_rho)) ** 2 * sum_rho / 2.0
        Km = None
        delta_star = delta_hb / delta_unit
    else:
        raise ValueError(f"unknown Hertz method {method!r}; use 'exact' or 'hamrock-brewe'")
    if method == "exact":
        delta_star = (2.0 * Km / np.pi) * np.cbrt(np.pi / (2.0 * kappa**2 * Em))
    a_star = np.cbrt(2.0 * kappa**2 * Em / np.pi)
    b_star = np.cbrt(2.0 * Em / (np.pi * kappa))
    K = 2.0**1.5 / (1.5 * eta) * sum_rho**-0.5 * delta_star**-1.5
    return Contact(
        float(sum_rho), float(f_rho), float(kappa), float(delta_star), float(a_star),
        float(b_star), float(eta), float(K),
    )


def series(K_inner: float, K_outer: float) -> float:
    """Load-deflection factor of the inner and outer contact in series [N/m^1.5] (eq. 1).

    Both contacts carry the same Q and their approaches add: δ_n = (Q/K_i)^{2/3} + (Q/K_o)^{2/3},
    so ``K_n = [(1/K_i)^{2/3} + (1/K_o)^{2/3}]^{−3/2}``.
    """
    return float(((1.0 / K_inner) ** (2.0 / 3.0) + (1.0 / K_outer) ** (2.0 / 3.0)) ** -1.5)
