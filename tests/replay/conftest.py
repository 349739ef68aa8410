"""Test-only truth bundle for the simulator, from closed-form compliances (no FE).

Raceway compliance: the ring on an elastic foundation of ``tests/model/conftest.py`` (``ring_green``,
c_n = 1 / (EI (n²−1)²/R⁴ + k_r)) with a cos 4Ψ flange modulation; the bolt-stiffness scale s multiplies
the foundation stiffness k_r. Strain influence: the beam-on-elastic-foundation shape of the physics notes,

    G(x) = A w(z_g − z_row) e^(−β|x|) (cos βx − sin β|x|),   x = Ψ − ψ_g (wrapped),  β = β0 s^(1/4)

(β ∝ (k/EI)^(1/4) for a beam on a foundation), A = 7e-8 1/N (a 1 kN ball load under the gauge gives about
70 µε), axial weighting w = exp(−(Δz/L)²) with L chosen so the other row (17.6 mm away) contributes 20 %,
and an axial load component 0.3 × as effective as a radial one, signed with the row's side. The reduced
(estimator) strain model is the nominal gauges' influence along each row's nominal contact angle; the
estimator's ring model is the M = 6, K = 8 Fourier fit of the nominal compliance.
These numbers live only here: production code takes every strain constant from the bundle.
"""

from __future__ import annotations

import functools
import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from flexbearing.model import GaugeLayout, RaceCompliance, StrainModel, default_layout, fit_ring_model, hbu3
from flexbearing.replay import TruthModels

_spec = importlib.util.spec_from_file_location(
    "_model_conftest", Path(__file__).resolve().parents[1] / "model" / "conftest.py")
_mc = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_mc)
ring_green = _mc.ring_green

A_STRAIN = 7e-8  # [1/N]
BETA0 = 6.0  # [1/rad]
AXIAL_EFFECT = 0.3


def _race(s: float, n: int = 144) -> RaceCompliance:
    az = np.arange(n) * 2 * np.pi / n
    g = ring_green(az[None, :] - az[:, None], k_found=2e9 * s) * (1 + 0.2 * np.cos(4 * az))[:, None]
    G = np.zeros((2, n, 2, 2, n, 2))
    for r in range(2):
        for q in range(2):
            G[r, :, 0, q, :, 0] = g * (1.0 if r == q else 0.8)
            G[r, :, 1, q, :, 1] = 0.1 * g * (1.0 if r == q else 0.5)
            G[r, :, 0, q, :, 1] = G[r, :, 1, q, :, 0] = 0.05 * g
    return RaceCompliance(az, G, {"source": "tests/replay/conftest.py closed form", "bolt_scale": s})


def _strain_rz(bearing, az_g, z_g, s: float, n: int = 360) -> tuple[np.ndarray, np.ndarray]:
    az = np.arange(n) * 2 * np.pi / n
    z_rows = np.array([r.outer_groove_center_z for r in bearing.rows])
    L = abs(z_rows[0] - z_rows[1]) / math.sqrt(math.log(5.0))
    beta = BETA0 * s ** 0.25
    x = (az[:, None] - az_g[None, :] + np.pi) % (2 * np.pi) - np.pi  # (n, n_g)
    shape = np.exp(-beta * np.abs(x)) * (np.cos(beta * x) - np.sin(beta * np.abs(x)))
    G_rz = np.zeros((2, n, 2, az_g.size))
    for r in range(2):
        w = np.exp(-((z_g - z_rows[r]) / L) ** 2)
        G_rz[r, :, 0, :] = A_STRAIN * w * shape
        G_rz[r, :, 1, :] = A_STRAIN * AXIAL_EFFECT * np.sign(z_rows[r]) * w * shape
    return az, G_rz


def _nominal_direction(bearing, G_rz):
    a0 = np.array([r.free_contact_angle for r in bearing.rows])
    return G_rz[:, :, 0, :] * np.cos(a0)[:, None, None] + G_rz[:, :, 1, :] * np.sin(a0)[:, None, None]


def make_truth_models() -> TruthModels:
    bearing = hbu3()
    layout = default_layout(bearing)
    race = functools.lru_cache(maxsize=8)(_race)

    def strain(s, dpsi, dz) -> StrainModel:
        dpsi = np.asarray(dpsi, float)
        dz = np.asarray(dz, float)
        lay = GaugeLayout(layout.azimuth + dpsi, layout.z + dz, layout.row, layout.gauge_factor, layout.names)
        az, G_rz = _strain_rz(bearing, lay.azimuth, lay.z, float(s))
        return StrainModel(az, _nominal_direction(bearing, G_rz), lay, G_rz, {"bolt_scale": float(s)})

    # the estimator's reduced models: ring fit of the nominal compliance and nominal-direction influence
    nom = race(1.0)
    a0 = np.array([r.free_contact_angle for r in bearing.rows])
    Gn = nom.G
    u_ref = np.stack([Gn[r, :, 0, r, :, 0] * np.cos(a0[r]) + Gn[r, :, 1, r, :, 0] * np.sin(a0[r])
                      for r in range(2)])
    ring = fit_ring_model(nom.azimuth, nom.azimuth, u_ref, 6, 8, tuple(r.name for r in bearing.rows),
                          np.cos(a0))
    az, G_rz = _strain_rz(bearing, layout.azimuth, layout.z, 1.0)
    reduced = StrainModel(az, _nominal_direction(bearing, G_rz), layout, None, {"reduced": True})
    return TruthModels(bearing=bearing, layout=layout, race=race, strain=strain, ring=ring,
                       reduced_strain=reduced)


@pytest.fixture(scope="session")
def truth_models() -> TruthModels:
    return make_truth_models()
