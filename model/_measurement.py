"""The estimators' measurement model: gauge strains from the inner-ring displacement and cage phase.

    h(δ_D, θ_cage) = gain ⊙ Σ_n G(row_n, ψ_n(θ_cage)) Q_n(δ_D, θ_cage) + bias

(or, with a direction-resolved strain model, Σ_n G_r Q_r,n + G_z Q_z,n: the strain follows the actual
contact angle, which moves by several degrees under moments and axial load)

with the element loads Q_n of the flexible bearing model (eqs. 1–19, M from the ring model; M = 0 rigid)
and the tabulated FE strain influence G (``_strain``). One object serves the UKF (batched over sigma
points), the MHE (as the NumPy oracle of its CasADi twin) and the observability analysis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._bearing import BallSet
from ._flexible import FlexState, flexible_state
from ._ring import RingModel
from ._strain import StrainModel


@dataclass(frozen=True, eq=False)
class StrainMeasurement:
    """Measurement model h(δ_D, cage angle) → gauge strains [m/m]."""

    #: Per-ball bearing constants.
    balls: BallSet
    #: Ring model (use ``ring.truncated(M)``; M = 0 and no uniform shape is the rigid model).
    ring: RingModel
    #: Strain influence functions of the gauges.
    strain: StrainModel

    @property
    def n_gauges(self) -> int:
        return self.strain.n_gauges

    def state(self, delta, cage_angle=0.0, *, modal0=None, max_iter: int = 50, tol: float = 1e-9) -> FlexState:
        """The flexible-model solution for ``delta`` (..., 5) and ``cage_angle`` (...) [rad]."""
        return flexible_state(self.balls, self.ring, delta, cage_angle, modal0=modal0, max_iter=max_iter, tol=tol)

    def h(self, delta, cage_angle=0.0, *, modal0=None, max_iter: int = 50, tol: float = 1e-9,
          gain=None, bias=None, dz=None) -> np.ndarray:
        """Gauge strains (..., n_gauges) [m/m]; batched over the leading axes of ``delta``/``cage_angle``."""
        fs = self.state(delta, cage_angle, modal0=modal0, max_iter=max_iter, tol=tol)
        return self.strain_of(fs.state, gain, bias, dz)

    def strain_of(self, state, gain=None, bias=None, dz=None) -> np.ndarray:
        """Gauge strains of a contact state: direction-resolved, Σ G_r Q_r + G_z Q_z, when the strain model
        has ``G_rz``, else Σ G Q with G along the nominal contact angle; ``dz`` (n_g,) [m] axial gauge
        shifts (first order, needs ``G_rz_dz``); then ``gain`` ⊙ ε + ``bias``."""
        st, sm = state, self.strain
        if sm.G_rz is None:
            if dz is not None:
                raise ValueError("gauge shifts need a direction-resolved strain model with G_rz_dz")
            return sm.strain(self.balls.row, st.azimuth, st.Q, gain, bias)
        eps = sm.strain_rz(self.balls.row, st.azimuth, st.Q_r, st.Q_z, dz)
        if gain is not None:
            eps = eps * gain
        if bias is not None:
            eps = eps + bias
        return eps

    def jacobian(self, delta, cage_angle=0.0, step=None) -> np.ndarray:
        """∂h/∂δ_D (..., n_gauges, 5) by central differences (steps 1e-8 m and 1e-8/R rad).

        ``cage_angle`` is a scalar or has the leading shape of ``delta`` (one cage angle for all rows).
        """
        delta = np.asarray(delta, float)
        if step is None:
            r = float(np.mean(self.balls.R_i))
            step = np.array([1e-8, 1e-8, 1e-8, 1e-8 / r, 1e-8 / r])
        E = np.eye(5) * step
        d = delta[..., None, None, :] + np.stack([E, -E])  # (..., 2, 5, 5)
        cage = np.asarray(cage_angle, float)[..., None, None]
        y = self.h(d, cage)  # (..., 2, 5, n_g)
        return np.swapaxes((y[..., 0, :, :] - y[..., 1, :, :]) / (2 * step[:, None]), -1, -2)
