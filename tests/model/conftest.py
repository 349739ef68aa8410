"""Shared fixtures: closed-form compliances of a ring on an elastic foundation (physics notes).

c_n = 1 / (EI (n²−1)²/R⁴ + k_r) for n ≥ 1 and c_0 = 1 / (EA/R² + k_r), per unit line load; a point load
Q at Ψ gives u(ψ) = Q/(πR) [c_0/2 + Σ c_n cos n(ψ − Ψ)]. A cos 4Ψ modulation stands for a flange, so
the fit has Ψ-dependence to resolve. These are independent of the FE and let the model tests run fast.
"""

import numpy as np
import pytest


def ring_green(delta, R=0.042, h=0.006, L=0.03, k_found=2e9, n_max=40, E=206e9):
    I = L * h**3 / 12
    kr = k_found / (2 * np.pi * R)
    g = np.zeros_like(delta, dtype=float)
    for n in range(n_max + 1):
        stiff = E * I * (n * n - 1) ** 2 / R**4 if n >= 1 else E * L * h / R**2
        c = 1.0 / (stiff + kr) / (np.pi * R)
        g += (0.5 if n == 0 else 1.0) * c * np.cos(n * delta)
    return g


@pytest.fixture(scope="session")
def foundation_u_ref():
    """(load_azimuth, profile_azimuth, u_ref (2, 72, 120)) at the Table 2 grids, per unit normal load at 36°."""
    Psi = np.radians(np.arange(0, 360, 5.0))
    psi = np.radians(np.arange(0, 360, 3.0))
    mod = 1 + 0.2 * np.cos(4 * Psi)
    u = ring_green(psi[None, :] - Psi[:, None]) * mod[:, None] * np.cos(np.radians(36))
    return Psi, psi, np.stack([u, 0.9 * u])


@pytest.fixture(scope="session")
def foundation_race():
    """A direction-resolved raceway compliance (2 rows, 144 azimuths) from the same closed form."""
    from flexbearing.model import RaceCompliance

    n = 144
    az = np.arange(n) * 2 * np.pi / n
    g = ring_green(az[None, :] - az[:, None]) * (1 + 0.2 * np.cos(4 * az))[:, None]
    G = np.zeros((2, n, 2, 2, n, 2))
    for r in range(2):
        for s in range(2):
            G[r, :, 0, s, :, 0] = g * (1.0 if r == s else 0.8)
            G[r, :, 1, s, :, 1] = 0.1 * g * (1.0 if r == s else 0.5)
            G[r, :, 0, s, :, 1] = G[r, :, 1, s, :, 0] = 0.05 * g
    return RaceCompliance(az, G)
