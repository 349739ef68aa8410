"""Ball kinematics: cage speed and ball positions (inner ring rotating, outer ring fixed).

Without slip the cage (and every ball centre) turns at

    ω_c / ω_shaft = (1 − γ) / 2,    γ = D cos α / d_m

(pure rolling of a ball of diameter D on the inner raceway at the contact angle α). The ratio moves with
the *operating* contact angle, hence with the load: for the HBU3 0.4222 at the nominal 36°, 0.4227 at the
Table 1 geometry's 36.5° and 0.4238 at the preloaded 37.6°. The cage also slips. A cage-ratio error of
0.2 % moves the balls by 0.2 % × 0.42 × 1000 rpm × 360° ≈ 5°/s, i.e. a whole ball spacing (24°) in
under 5 s: ball positions must be tracked (estimated), not dead-reckoned from the shaft angle. Because
the ball configuration repeats every 2π/Z, only the cage phase modulo the ball spacing matters.
"""

from __future__ import annotations

import numpy as np

from ._bearing import BallSet, Row
from ._rigid import BallState


def cage_ratio(row: Row, alpha) -> np.ndarray:
    """Cage-to-shaft speed ratio (1 − γ)/2 for operating contact angle(s) ``alpha`` [rad]."""
    gamma = row.ball_diameter * np.cos(np.asarray(alpha, float)) / row.pitch_diameter
    return 0.5 * (1.0 - gamma)


def nominal_cage_ratio(row: Row) -> float:
    """Cage ratio at the row's free contact angle (unloaded, no preload shift)."""
    return float(cage_ratio(row, row.free_contact_angle))


def loaded_cage_ratio(balls: BallSet, state: BallState) -> np.ndarray:
    """Load-dependent cage ratio per row (..., n_rows): at the load-weighted mean operating angle.

    The cage is driven by the loaded balls; with no ball loaded it falls back to the free contact angle.
    """
    out = []
    for k, row in enumerate(balls.bearing.rows):
        sl = slice(balls.offsets[k], balls.offsets[k + 1])
        Q = state.Q[..., sl]
        a = np.abs(state.alpha[..., sl])
        w = Q.sum(axis=-1)
        mean_a = np.where(w > 0, (Q * a).sum(axis=-1) / np.where(w > 0, w, 1.0), abs(row.free_contact_angle))
        out.append(cage_ratio(row, mean_a))
    return np.stack(out, axis=-1)


def ball_spacing(row: Row) -> float:
    """Angular ball spacing 2π/Z [rad]: the period of the ball configuration."""
    return 2.0 * np.pi / row.n_balls


def bpfo(row: Row, alpha=None) -> float:
    """Ball pass frequency on the outer ring per shaft revolution, Z (1 − γ)/2 [-]."""
    a = row.free_contact_angle if alpha is None else alpha
    return float(row.n_balls * cage_ratio(row, a))


def integrate_cage(t, shaft_speed, ratio, slip=0.0, angle0=0.0) -> np.ndarray:
    """Cage angle [rad] at times ``t`` [s] by trapezoidal integration of ratio·(1 + slip)·ω_shaft.

    ``shaft_speed`` [rad/s], ``ratio`` [-] and ``slip`` [-] (relative cage-speed deviation) are arrays on
    ``t`` or scalars.
    """
    t = np.asarray(t, float)
    rate = np.broadcast_to(np.asarray(ratio) * (1.0 + np.asarray(slip)) * np.asarray(shaft_speed), t.shape)
    ang = np.empty_like(t)
    ang[0] = angle0
    ang[1:] = angle0 + np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(t))
    return ang
