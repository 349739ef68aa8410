r"""Fast unscented Kalman filter: pure functions, a thin class, and the filterpy reference runner.

Model (additive noise, one step of length :math:`\Delta t` between samples :math:`k-1` and :math:`k`):

.. math::

    x_k = f(x_{k-1}, \Delta t, p_k) + w_k, \qquad w_k \sim \mathcal N(0, Q_d),

    z_k = h(x_k, p_k) + v_k, \qquad v_k \sim \mathcal N(0, R),

with :math:`Q_d = Q` (``process_noise="discrete"``, filterpy's meaning) or :math:`Q_d = Q\,\Delta t`
(``process_noise="density"``, :math:`Q` a spectral density in units²/s). :math:`p_k` are per-sample
parameters (shaft angle, speed, ...) passed unchanged to ``fx`` and ``h``.

Scaled unscented transform (Van der Merwe 2004), :math:`n = n_x`, :math:`\lambda = \alpha^2(n+\kappa)-n`,
:math:`c = n + \lambda`, :math:`\sqrt{cP} = L` (lower Cholesky factor, columns :math:`L_i`):

.. math::

    \mathcal X_0 = x,\quad \mathcal X_i = x + L_i,\quad \mathcal X_{n+i} = x - L_i,

    W^m_0 = \lambda/c,\quad W^c_0 = \lambda/c + 1 - \alpha^2 + \beta,\quad W^m_i = W^c_i = 1/(2c).

Predict: :math:`\bar x = \sum W^m_i f(\mathcal X_i)` (circular mean for angle states),
:math:`\bar P = \sum W^c_i\, r(f(\mathcal X_i), \bar x)\, r(\cdot)^T + Q_d` (:math:`r` wrap-aware residual),
then the sigma points are regenerated from :math:`(\bar x, \bar P)`; the update uses those.

Update (over the gauges selected by ``mask``): :math:`\mathcal Z_i = h(\mathcal X_i)`,
:math:`\hat z = \sum W^m_i \mathcal Z_i`, :math:`S = \sum W^c_i (\mathcal Z_i-\hat z)(\cdot)^T + R`,
:math:`P_{xz} = \sum W^c_i\, r(\mathcal X_i, \bar x)(\mathcal Z_i-\hat z)^T`, :math:`K = P_{xz}S^{-1}`,
:math:`\nu = z - \hat z`, :math:`x = \bar x \oplus K\nu`, :math:`P = \bar P - K S K^T`,
:math:`\mathrm{NIS} = \nu^T S^{-1}\nu \sim \chi^2(m)` for a consistent filter.

filterpy 2.0.0 (``filterpy.kalman.UnscentedKalmanFilter``) does, per step:

1. ``predict``: sigma points from the posterior (x, P) via ``points.sigma_points`` (``scipy.linalg.cholesky``
   upper factor of ``(n+λ)P``; the UKF's own ``sqrt_fn`` is stored but never used), ``fx`` once per
   sigma point, ``unscented_transform`` with ``Q`` (``x_mean_fn``, ``residual_x``), **then regenerates**
   ``sigmas_f`` from the predicted (x, P) (second Cholesky per step; 1.4.5 kept the propagated points).
2. ``update``: ``hx`` once per regenerated sigma point, unscented transform with ``R`` (``z_mean_fn``,
   ``residual_z``), ``SI = inv(S)``, cross-covariance with ``residual_x(sigmas_f[i], x_prior)`` and
   ``residual_z(sigmas_h[i], zp)`` weighted by ``Wc``, ``K = Pxz @ SI``, ``y = residual_z(z, zp)``,
   ``x = state_add(x, K @ y)``, ``P = P - K @ S @ K.T`` (no symmetrisation, no safeguard).

With ``filterpy_compatible=True`` this module performs the same operations in the same order, batched over
sigma points (one ``fx`` and one ``h`` call per step), using Cholesky solves instead of ``inv(S)``. It
additionally symmetrises P after predict and update and replaces a failing Cholesky factor by an
eigenvalue-clipped square root (filterpy would raise); both change nothing for a healthy P beyond round-off.
With ``filterpy_compatible=False`` and the default random walk (``fx=None``) the predict is done in closed
form, :math:`\bar x = x`, :math:`\bar P = P + Q_d`, which the unscented transform reproduces exactly for a
linear ``f`` (saving one Cholesky factorisation and the transform per step). The one case where the two
differ is an angle whose sigma-point spread :math:`\sqrt{c P_{ii}}` exceeds half its period (the angle is
then effectively unknown): the transform folds the residuals, the closed form keeps :math:`P + Q_d`.

Angles (``angle_indices`` with ``angle_periods`` T) are kept in :math:`[-T/2, T/2)`: circular weighted mean of
the sigma points, residuals wrapped into :math:`[-T/2, T/2)`, and :math:`x \oplus \delta` wraps after adding.
Sigma points themselves are not wrapped (``h`` must be T-periodic in the angle, as a cage phase is).

Hooks (filterpy's constructor arguments, same names and meaning) replace the built-in arithmetic where a state
or a measurement is not a plain vector, e.g. a bearing crossing ±π: ``x_mean_fn(sigmas, Wm)`` and
``z_mean_fn(sigmas_h, Wm)`` return the mean of the (n_sigma, n) points, ``residual_x(a, b)`` /
``residual_z(a, b)`` the difference a ⊖ b, ``state_add(x, dx)`` the sum x ⊕ dx. Unlike filterpy (one sigma point
per call) residuals are called batched, ``a`` of shape (n_sigma, n) with ``b`` (n,), and once with two (n,)
vectors for the innovation: write them with ``[..., i]`` indexing, which serves both. A given hook replaces the
built-in angle handling of ``angle_indices`` for its quantity. ``z_mean_fn`` and ``residual_z`` always see all
n_z gauges (non-participating ones are dropped after the hook, so fixed column indices stay valid).

Noise: a scalar (or 0-d) R means R·I as in filterpy's ``update(z, R=r)``; a scalar Q means Q·I too (filterpy's
``predict`` would add a scalar Q to every element of P, which is never meant; :func:`run_filterpy` gives it Q·I).
Any other shape than (n, n) is refused with a ValueError.

Non-finite values: ``dpotrf`` factorises a NaN matrix without complaint, so a NaN would otherwise spread
silently. Each step tests P on entry to the predict and the arrays it has computed anyway with one
``np.isfinite(...).all()`` each (no change on finite inputs): the ``fx`` output, the prior's sigma points, the
``h`` output (gauges taking part), S, and the posterior x and P. ``settings.on_nonfinite`` decides what
happens (kinds are the keys of ``UKF.n_nonfinite``):

``"raise"`` (default) raises :class:`NonFiniteError` (a ValueError and a FloatingPointError) with a one-line
message and ``.kind``; the caller decides (the MHE's arrival update catches it and counts a skip).
``"recover"`` rejects the step: a predict whose ``fx`` output or sigma points are non-finite keeps x and
returns P + Q_d (``"fx"``, ``"sigmas"``); an update with non-finite ``h`` output, S or posterior is skipped,
the prior returned (``"hx"``, ``"S"``, ``"posterior"``). The result's ``nonfinite`` names the kinds.

A non-finite x or P given to :func:`predict` / :func:`update` (``"P"``) always raises: a stateless step has no
finite state to fall back to. The :class:`UKF` class, which keeps a copy of its last finite (x, P), restores
it under ``"recover"`` (counted, logged) and performs the step from there. Non-finite measurement entries
(``"z"``) are missing data in both modes: those gauges drop out of the update (counted, never raised).
:class:`UKF` and :func:`run_ukf` log the first occurrence of each kind through :mod:`logging`, later ones are
only counted.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Any, Callable, NamedTuple, Sequence

import numpy as np
from scipy.linalg.lapack import dpotrf, dpotrs

__all__ = [
    "NonFiniteError",
    "NONFINITE_KINDS",
    "UKFSettings",
    "UKFParams",
    "SigmaWeights",
    "PredictResult",
    "UpdateResult",
    "FilterRun",
    "UKF",
    "sigma_weights",
    "sigma_points",
    "predict",
    "update",
    "run_ukf",
    "run_filterpy",
    "wrap_residual",
    "weighted_mean",
    "nis_threshold",
]

_TWO_PI = 2.0 * math.pi
_GATES = ("off", "joint", "per_gauge")
_NOISE = ("discrete", "density")
_ON_NONFINITE = ("raise", "recover")
_log = logging.getLogger(__name__)

#: Kinds of non-finite value told apart (keys of ``UKF.n_nonfinite`` and ``FilterRun.n_nonfinite``).
NONFINITE_KINDS = ("P", "sigmas", "fx", "hx", "S", "posterior", "z")

#: What ``on_nonfinite="recover"`` does per kind (the text of the log line).
_RECOVERY = {
    "P": "x or P not finite on entry: the last finite (x, P) restored",
    "sigmas": "sigma points not finite although x and P are (overflow, or a hook's NaN): step rejected "
    "(predict: x kept, P + Q; update: skipped)",
    "fx": "fx returned non-finite values: prediction rejected, x kept, P + Q",
    "hx": "h returned non-finite values: update skipped, prior kept",
    "S": "innovation covariance S not finite (check R): update skipped, prior kept",
    "posterior": "posterior x or P not finite: update skipped, prior kept",
    "z": "non-finite measurement entries: those gauges dropped from the update",
}


class NonFiniteError(ValueError, FloatingPointError):
    """A non-finite value in the UKF (``on_nonfinite="raise"``, or a non-finite x/P given to a pure step).

    ``kind`` is one of :data:`NONFINITE_KINDS`. A ValueError so that callers catching bad-input errors (the
    MHE's arrival update) keep working; a FloatingPointError because that is what it is.
    """

    def __init__(self, kind: str, message: str):
        super().__init__(message)
        self.kind = kind


@dataclass(frozen=True)
class UKFSettings:
    """Settings of the unscented Kalman filter (hashable; change with :func:`dataclasses.replace`).

    The default sigma points, ``alpha=1, beta=2, kappa=0``, give :math:`\\lambda = 0`: the centre mean weight
    is 0 and all other weights are :math:`1/(2n)` (the cubature rule for the mean), the centre covariance
    weight is :math:`\\beta = 2 > 0`. No weight is negative, so every unscented covariance is a non-negative
    sum of outer products plus the noise and stays positive semi-definite, and a circular mean of angles is a
    proper weighted average. The popular ``alpha=1e-3`` gives :math:`W^m_0 \\approx -10^6`: the mean and
    covariance are then differences of huge terms (catastrophic cancellation) and P readily loses
    definiteness. The spread is :math:`\\sqrt{n}\\,\\sigma` per axis (2.6 σ for n = 7).
    """

    #: Merwe spread parameter α [-], > 0. Sigma points lie at ``sqrt(alpha² (n + kappa))`` σ.
    alpha: float = 1.0
    #: Merwe prior-knowledge parameter β [-]; 2 is optimal for a Gaussian prior. Adds to ``Wc[0]`` only.
    beta: float = 2.0
    #: Merwe secondary scaling κ [-]. ``n + kappa`` must stay > 0.
    kappa: float = 0.0
    #: State indices that are angles [-] (e.g. the cage phase). Empty: no angle handling at all.
    angle_indices: tuple[int, ...] = ()
    #: Period of each angle in ``angle_indices`` [rad] (same order), e.g. ``2*pi/15`` for the cage phase
    #: modulo the ball pitch of Z = 15 balls. Angles are kept in ``[-T/2, T/2)``.
    angle_periods: tuple[float, ...] = ()
    #: Meaning of ``Q`` in :func:`predict`: ``"discrete"`` adds Q as given per step [state units²]
    #: (filterpy's meaning); ``"density"`` adds ``Q * dt`` with Q a spectral density [state units² / s],
    #: which keeps the tuning independent of the sample period and its jitter.
    process_noise: str = "discrete"
    #: Innovation gate: ``"off"``; ``"joint"`` skips the whole update of a sample whose NIS exceeds the
    #: χ²(m) quantile at ``gate_probability`` (m = gauges taking part); ``"per_gauge"`` first drops each
    #: gauge whose normalised innovation ν_k²/S_kk exceeds the χ²(1) quantile, then applies the joint gate
    #: to the remaining gauges.
    gate: str = "off"
    #: Probability [-] of the χ² quantile used as gate threshold (false-rejection rate ``1 - p`` per test
    #: for a consistent filter; 0.9999 is one false rejection per 5 s at 2 kHz).
    gate_probability: float = 0.9999
    #: Mirror filterpy 2.0's order of operations exactly (sigma-point predict even for the random walk).
    #: ``False`` allows the closed-form random-walk predict (see module docstring).
    filterpy_compatible: bool = True
    #: Symmetrise P as ``(P + P.T) / 2`` after every predict and update [-].
    symmetrize: bool = True
    #: Relative eigenvalue floor [-] of the fallback square root used when Cholesky fails: eigenvalues
    #: below ``eig_floor * max eigenvalue`` are raised to it (negative ones included).
    eig_floor: float = 1e-12
    #: Non-finite sigma points, ``fx`` or ``h`` output, S or posterior: ``"raise"`` a :class:`NonFiniteError`,
    #: or ``"recover"`` by rejecting the step (module docstring). Default raise: the generic UKF is a
    #: building block whose caller knows the right recovery (the MHE catches it and counts a skip); a NaN
    #: usually means a bug in ``fx``/``h`` that should be seen. Non-finite z entries never raise.
    on_nonfinite: str = "raise"

    def __post_init__(self):
        if not self.alpha > 0:
            raise ValueError(f"alpha must be > 0, got {self.alpha}")
        object.__setattr__(self, "angle_indices", tuple(int(i) for i in self.angle_indices))
        object.__setattr__(self, "angle_periods", tuple(float(t) for t in self.angle_periods))
        if len(self.angle_indices) != len(self.angle_periods):
            raise ValueError("angle_indices and angle_periods must have the same length")
        if len(set(self.angle_indices)) != len(self.angle_indices):
            raise ValueError("angle_indices must be unique")
        if any(not t > 0 for t in self.angle_periods):
            raise ValueError("angle_periods must be > 0")
        if self.process_noise not in _NOISE:
            raise ValueError(f"process_noise must be one of {_NOISE}, got {self.process_noise!r}")
        if self.gate not in _GATES:
            raise ValueError(f"gate must be one of {_GATES}, got {self.gate!r}")
        if not 0.0 < self.gate_probability < 1.0:
            raise ValueError("gate_probability must lie in (0, 1)")
        if not 0.0 <= self.eig_floor < 1.0:
            raise ValueError("eig_floor must lie in [0, 1)")
        if self.on_nonfinite not in _ON_NONFINITE:
            raise ValueError(f"on_nonfinite must be one of {_ON_NONFINITE}, got {self.on_nonfinite!r}")


#: Alias under the name used in the design brief; the settings are hyperparameters, not model parameters
#: (``params`` in this module means the per-sample data passed to ``fx`` and ``h``).
UKFParams = UKFSettings

_DEFAULT = UKFSettings()


class SigmaWeights(NamedTuple):
    """Merwe weights for one state dimension (arrays read-only)."""

    #: Mean weights, shape (2n+1,).
    Wm: np.ndarray
    #: Covariance weights, shape (2n+1,).
    Wc: np.ndarray
    #: ``n + lambda``: sigma points use the square root of ``c * P`` [-].
    c: float
    #: Angle indices as an int array, shape (n_angles,).
    ang: np.ndarray
    #: Angle periods [rad], shape (n_angles,).
    per: np.ndarray


@lru_cache(maxsize=64)
def sigma_weights(n_x: int, settings: UKFSettings = _DEFAULT) -> SigmaWeights:
    """Merwe scaled weights for ``n_x`` states (identical formulas to filterpy's ``MerweScaledSigmaPoints``)."""
    n = int(n_x)
    lam = settings.alpha**2 * (n + settings.kappa) - n
    c = n + lam
    if not c > 0:
        raise ValueError(f"n + lambda = {c} must be > 0 (alpha={settings.alpha}, kappa={settings.kappa})")
    w = 0.5 / c
    Wm = np.full(2 * n + 1, w)
    Wc = np.full(2 * n + 1, w)
    Wm[0] = lam / c
    Wc[0] = lam / c + (1.0 - settings.alpha**2 + settings.beta)
    ang = np.asarray(settings.angle_indices, dtype=np.intp)
    if ang.size and (ang.min() < 0 or ang.max() >= n):
        raise ValueError(f"angle_indices {settings.angle_indices} out of range for n_x = {n}")
    per = np.asarray(settings.angle_periods, dtype=float)
    for a in (Wm, Wc, ang, per):
        a.flags.writeable = False
    return SigmaWeights(Wm, Wc, float(c), ang, per)


@lru_cache(maxsize=256)
def nis_threshold(probability: float, m: int) -> float:
    """χ²(m) quantile at ``probability``: the NIS gate for m gauges (cached; scipy imported on demand)."""
    from scipy.stats import chi2

    return float(chi2.ppf(probability, m))


# ----------------------------------------------------------------------------------------------- helpers
def wrap_residual(d: np.ndarray, ang: np.ndarray, per: np.ndarray) -> np.ndarray:
    """Wrap the angle columns of residuals ``d`` (..., n_x) into ``[-T/2, T/2)`` in place; returns ``d``."""
    for i, t in zip(ang.tolist(), per.tolist()):  # usually one angle: a loop over columns beats fancy indexing
        col = d[..., i]
        if col.ndim:
            col += 0.5 * t
            np.mod(col, t, out=col)
            col -= 0.5 * t
        else:
            d[..., i] = (col + 0.5 * t) % t - 0.5 * t
    return d


def weighted_mean(sig: np.ndarray, Wm: np.ndarray, ang: np.ndarray, per: np.ndarray) -> np.ndarray:
    """Weighted mean of sigma points (n_sigma, n_x); circular mean (in ``[-T/2, T/2]``) for angle columns:
    ``T/(2 pi) atan2(sum W_i sin(2 pi a_i/T), sum W_i cos(2 pi a_i/T))``."""
    m = Wm @ sig
    for i, t in zip(ang.tolist(), per.tolist()):
        k = _TWO_PI / t
        th = sig[:, i] * k
        m[i] = math.atan2(Wm @ np.sin(th), Wm @ np.cos(th)) / k
    return m


def _sqrt_fallback(A: np.ndarray, eig_floor: float) -> np.ndarray:
    """Lower square root ``V sqrt(max(w, floor))`` of the symmetric part of A (A = M M^T after clipping)."""
    A = 0.5 * (A + A.T)
    if not np.isfinite(A).all():  # a NaN factor: the caller's finiteness check downstream reports it
        return np.full_like(A, np.nan)
    w, V = np.linalg.eigh(A)
    floor = eig_floor * max(float(w[-1]), 0.0)
    return V * np.sqrt(np.maximum(w, floor))


def _chol(A: np.ndarray, eig_floor: float) -> tuple[np.ndarray, int]:
    """Lower Cholesky factor of A (LAPACK dpotrf, no input checks), or the eigenvalue-clipped fallback.

    Returns (factor, 1 if the fallback was used else 0). The fallback factor is not triangular.
    """
    L, info = dpotrf(A, lower=1, clean=1)
    if info == 0:
        return L, 0
    return _sqrt_fallback(A, eig_floor), 1


def _sym(P: np.ndarray) -> np.ndarray:
    return 0.5 * (P + P.T)


def _finite(a: np.ndarray) -> bool:
    """The one cheap check per computed array."""
    return bool(np.isfinite(a).all())


def _noise_matrix(A, n: int, name: str = "R") -> np.ndarray:
    """Noise covariance as an (n, n) float array: a scalar or 0-d ``A`` means ``A·I`` (filterpy's
    ``eye(dim_z) * R``); any other shape than (n, n) is refused (a (n,) vector would broadcast row-wise)."""
    A = np.asarray(A, dtype=float)
    if A.ndim == 0:
        return np.eye(n) * A
    if A.shape != (n, n):
        raise ValueError(f"{name} must be a scalar (meaning {name}·I) or a ({n}, {n}) matrix, got shape {A.shape}")
    return A


def _state_kind(x: np.ndarray, P: np.ndarray, fallback: str) -> str:
    """Kind of a non-finite result: "P" if the state given was already non-finite, else ``fallback``
    (evaluated on the failure path only)."""
    return "P" if not (_finite(x) and _finite(P)) else fallback


def _raise_state(stage: str):
    raise NonFiniteError("P", f"UKF {stage}: x or P is not finite on entry (a stateless step has no finite state "
                         "to fall back to; UKF(on_nonfinite='recover') restores its last finite one)")


def _sigmas_from(x: np.ndarray, P: np.ndarray, w: SigmaWeights, eig_floor: float):
    """Sigma points (2n+1, n) of (x, P) exactly as filterpy builds them; plus fallback count."""
    n = x.shape[0]
    L, nf = _chol(w.c * P, eig_floor)  # filterpy factorises (n + lambda) P, not sqrt(c) chol(P)
    Lt = L.T
    sig = np.empty((2 * n + 1, n))
    sig[0] = x
    np.add(x, Lt, out=sig[1 : n + 1])
    np.subtract(x, Lt, out=sig[n + 1 :])
    return sig, nf


# ------------------------------------------------------------------------------------------- pure steps
class PredictResult(NamedTuple):
    """Output of :func:`predict`."""

    #: Predicted (prior) mean, shape (n_x,); angles in ``[-T/2, T/2]``.
    x: np.ndarray
    #: Predicted covariance, shape (n_x, n_x).
    P: np.ndarray
    #: Sigma points of the prior (x, P), shape (2n_x+1, n_x): what :func:`update` must be given.
    sigmas: np.ndarray
    #: Number of Cholesky failures replaced by the eigenvalue-clipped square root in this call (0..2).
    n_sqrt_fallback: int
    #: Kinds of non-finite value met (:data:`NONFINITE_KINDS`); non-empty: the prediction was rejected
    #: (``on_nonfinite="recover"``): x kept, P + Q_d.
    nonfinite: tuple[str, ...] = ()


class UpdateResult(NamedTuple):
    """Output of :func:`update`. Arrays over gauges have the full size n_z; NaN where a gauge was not a
    candidate (masked or non-finite z)."""

    #: Posterior mean, shape (n_x,) (the prior mean if the sample was gated out or no gauge was usable).
    x: np.ndarray
    #: Posterior covariance, shape (n_x, n_x).
    P: np.ndarray
    #: Innovation ν = z - ẑ per gauge [strain units], shape (n_z,).
    innovation: np.ndarray
    #: Innovation covariance S [strain units²], shape (n_z, n_z).
    S: np.ndarray
    #: ν^T S^{-1} ν over the ``m`` gauges tested (after per-gauge rejection); NaN if none.
    nis: float
    #: Degrees of freedom of ``nis`` (gauges in the test) [-].
    m: int
    #: True if the NIS gate rejected the sample: x and P are then returned unchanged.
    gated: bool
    #: Gauges whose measurement changed x and P, shape (n_z,) bool (all False when gated out).
    used: np.ndarray
    #: Number of Cholesky failures of S replaced by the eigenvalue-clipped fallback (0 or 1 per factor).
    n_sqrt_fallback: int
    #: Kinds of non-finite value met (:data:`NONFINITE_KINDS`). Any but ``"z"`` (non-finite entries of z,
    #: dropped like masked gauges): the update was skipped (``on_nonfinite="recover"``) and the prior returned.
    nonfinite: tuple[str, ...] = ()


def sigma_points(x, P, settings: UKFSettings = _DEFAULT) -> tuple[np.ndarray, int]:
    """Merwe sigma points of (x, P), shape (2n+1, n), and 1 if the Cholesky fallback was used."""
    x = np.asarray(x, dtype=float)
    w = sigma_weights(x.shape[0], settings)
    return _sigmas_from(x, np.asarray(P, dtype=float), w, settings.eig_floor)


def predict(
    x,
    P,
    fx: Callable | None = None,
    Q=None,
    dt: float = 1.0,
    params: Any = None,
    *,
    settings: UKFSettings = _DEFAULT,
    x_mean_fn: Callable | None = None,
    residual_x: Callable | None = None,
) -> PredictResult:
    """Predict step (eq. above) with ``fx`` batched over sigma points.

    Parameters
    ----------
    x, P : (n_x,), (n_x, n_x)
        Posterior mean and covariance of the previous sample.
    fx : callable ``fx(sigmas (n_sigma, n_x), dt, params) -> (n_sigma, n_x)`` or None
        State transition, called once per step for all sigma points. None: random walk (identity).
    Q : (n_x, n_x) or scalar (meaning Q·I)
        Process noise, per step (``settings.process_noise="discrete"``) or per second (``"density"``).
    dt : float
        Step length [s], passed to ``fx`` and used to scale a density Q.
    params : any
        Per-sample parameters passed to ``fx``.
    x_mean_fn, residual_x : callable or None
        filterpy's hooks (module docstring): ``x_mean_fn(sigmas, Wm) -> (n_x,)``,
        ``residual_x(a (n_sigma, n_x), b (n_x,)) -> a ⊖ b``. None: built-in (circular for angle states).

    Non-finite sigma points or ``fx`` output: :class:`NonFiniteError` or, with ``on_nonfinite="recover"``,
    x kept and P + Q_d returned (``nonfinite`` names the kind). A non-finite x or P given always raises.
    """
    x = np.asarray(x, dtype=float)
    P = np.asarray(P, dtype=float)
    n = x.shape[0]
    w = sigma_weights(n, settings)
    Qd = _noise_matrix(Q, n, "Q") if Q is not None else np.zeros((n, n))
    if settings.process_noise == "density":
        Qd = Qd * dt
    floor = settings.eig_floor
    if not _finite(P):  # dpotrf reads one triangle and does not look at NaN: test P itself
        _raise_state("predict")
    if fx is None and not settings.filterpy_compatible and x_mean_fn is None and residual_x is None:
        xp = wrap_residual(x.copy(), w.ang, w.per)  # closed form of the UT for a linear f
        Pp = P + Qd
        nf = 0
    else:
        sig, nf = _sigmas_from(x, P, w, floor)  # non-finite (x, or overflow): seen in sf or sig_p below
        if fx is None:
            sf = sig
        else:
            sf = np.asarray(fx(sig, dt, params), dtype=float)
            if not _finite(sf):
                return _predict_rejected("fx", x, P, Qd, w, settings, nf, _bad_rows(sf))
        if x_mean_fn is None:
            xp = weighted_mean(sf, w.Wm, w.ang, w.per)
        else:
            xp = np.asarray(x_mean_fn(sf, w.Wm), dtype=float)
        if residual_x is None:
            d = wrap_residual(sf - xp, w.ang, w.per)
        else:
            d = np.asarray(residual_x(sf, xp), dtype=float)
        Pp = d.T @ (w.Wc[:, None] * d) + Qd
    if settings.symmetrize:
        Pp = _sym(Pp)
    sig_p, nf2 = _sigmas_from(xp, Pp, w, floor)  # filterpy 2.0 regenerates the points from the prior
    if not _finite(sig_p):  # covers a non-finite (xp, Pp) too
        return _predict_rejected("sigmas", x, P, Qd, w, settings, nf)
    return PredictResult(xp, Pp, sig_p, nf + nf2)


#: Message of a non-finite value per kind (the raised NonFiniteError's text).
_WHAT = {
    "sigmas": "sigma points not finite although x and P are (overflow of (n+lambda) P, or a hook returned NaN)",
    "fx": "fx returned non-finite values",
    "hx": "h returned non-finite values for the gauges taking part",
    "S": "the innovation covariance S is not finite (non-finite R, or overflow)",
    "posterior": "the posterior x or P is not finite (overflow in the gain)",
}


def _bad_rows(a: np.ndarray) -> str:
    """' at k of N sigma points' for an error message (failure path only)."""
    return f" at {int((~np.isfinite(a)).reshape(a.shape[0], -1).any(axis=1).sum())} of {a.shape[0]} sigma points"


def _predict_rejected(kind, x, P, Qd, w, settings, nf, detail="") -> PredictResult:
    """Recovery of a predict: x kept (angles wrapped), P + Q_d, its sigma points; or raise."""
    kind = _state_kind(x, P, kind)
    if kind == "P":
        _raise_state("predict")
    what = _WHAT[kind] + detail
    if settings.on_nonfinite == "raise":
        raise NonFiniteError(kind, f"UKF predict: {what} (on_nonfinite='raise'; 'recover' keeps x and adds Q to P)")
    xp = wrap_residual(x.copy(), w.ang, w.per)
    Pp = P + Qd
    if settings.symmetrize:
        Pp = _sym(Pp)
    sig_p, nf2 = _sigmas_from(xp, Pp, w, settings.eig_floor)
    if not _finite(sig_p):
        raise NonFiniteError(kind, f"UKF predict: {what}, and the recovery (x, P + Q) is not finite either")
    return PredictResult(xp, Pp, sig_p, nf + nf2, (kind,))


def _update_rejected(kind, x, P, sigmas, n_z, nf, kinds, settings, detail="", innov=None, S_full=None):
    """Recovery of an update: the prior returned unchanged, no gauge used; or raise."""
    if kind != "P" and not _finite(sigmas):
        kind = "sigmas"
    kind = _state_kind(x, P, kind)
    if kind == "P":
        _raise_state("update")
    if settings.on_nonfinite == "raise":
        raise NonFiniteError(kind, f"UKF update: {_WHAT[kind]}{detail} (on_nonfinite='raise'; 'recover' skips the "
                             "update)")
    if innov is None:
        innov = np.full(n_z, np.nan)
    if S_full is None:
        S_full = np.full((n_z, n_z), np.nan)
    return UpdateResult(x, P, innov, S_full, math.nan, 0, False, np.zeros(n_z, dtype=bool), nf, kinds + (kind,))


def update(
    x,
    P,
    sigmas,
    z,
    h: Callable,
    R,
    mask=None,
    params: Any = None,
    *,
    settings: UKFSettings = _DEFAULT,
    z_mean_fn: Callable | None = None,
    residual_z: Callable | None = None,
    residual_x: Callable | None = None,
    state_add: Callable | None = None,
) -> UpdateResult:
    """Measurement update with ``h`` called once for all sigma points.

    Parameters
    ----------
    x, P : (n_x,), (n_x, n_x)
        Prior mean and covariance (from :func:`predict`).
    sigmas : (2n_x+1, n_x)
        The prior's sigma points (``PredictResult.sigmas``).
    z : (n_z,)
        Measurement; non-finite entries drop out like masked gauges (``nonfinite`` then contains ``"z"``).
    h : callable ``h(sigmas (n_sigma, n_x), params) -> (n_sigma, n_z)``
        Measurement function for all gauges (columns of non-participating gauges are discarded).
    R : (n_z, n_z) or scalar (meaning R·I)
        Measurement noise covariance of all gauges.
    mask : (n_z,) bool or None
        Gauges taking part in this update (None: all). Masked gauges drop out of z, R and ẑ.
    params : any
        Per-sample parameters passed to ``h``.
    z_mean_fn, residual_z, residual_x, state_add : callable or None
        filterpy's hooks (module docstring): ``z_mean_fn(sigmas_h (n_sigma, n_z), Wm) -> (n_z,)``,
        ``residual_z(a, b)`` (a (n_sigma, n_z) or (n_z,), b (n_z,); full n_z width), ``residual_x(a, b)``,
        ``state_add(x, dx)``. None: built-in (plain for z, circular for angle states).

    Non-finite ``h`` output (gauges taking part), S or posterior: :class:`NonFiniteError` or, with
    ``on_nonfinite="recover"``, the prior returned (``nonfinite`` names the kind). A non-finite x or P given
    always raises.
    """
    x = np.asarray(x, dtype=float)
    P = np.asarray(P, dtype=float)
    z = np.asarray(z, dtype=float)
    n_z = z.shape[0]
    w = sigma_weights(x.shape[0], settings)
    R = _noise_matrix(R, n_z, "R")
    fin = np.isfinite(z)
    cand = fin.copy()
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        cand &= mask
    full = bool(cand.all())
    kinds: tuple[str, ...] = ()
    if not full:
        if not (fin.all() if mask is None else fin[mask].all()):
            kinds = ("z",)
        if not cand.any():
            nan_S = np.full((n_z, n_z), np.nan)
            return UpdateResult(x, P, np.full(n_z, np.nan), nan_S, math.nan, 0, False, cand, 0, kinds)

    Zs = np.asarray(h(sigmas, params), dtype=float)
    if full:
        Zc, zc, Rc = Zs, z, R
    else:
        Zc = Zs[:, cand]
        zc = z[cand]
        Rc = R[np.ix_(cand, cand)]
    if not _finite(Zc):
        return _update_rejected("hx", x, P, sigmas, n_z, 0, kinds, settings, _bad_rows(Zc))
    if z_mean_fn is None and residual_z is None:
        zp = w.Wm @ Zc
        dZ = Zc - zp
        nu = zc - zp
    else:  # hooks see all n_z gauges: fixed column indices (an angle gauge) stay valid under masking
        zp = w.Wm @ Zs if z_mean_fn is None else np.asarray(z_mean_fn(Zs, w.Wm), dtype=float)
        rz = np.subtract if residual_z is None else residual_z
        dZ = np.asarray(rz(Zs, zp), dtype=float)
        nu = np.asarray(rz(z, zp), dtype=float)
        if not full:
            dZ, nu = dZ[:, cand], nu[cand]
    WdZ = w.Wc[:, None] * dZ
    S = dZ.T @ WdZ + Rc
    if not _finite(S):
        return _update_rejected("S", x, P, sigmas, n_z, 0, kinds, settings)
    if residual_x is None:
        dX = wrap_residual(sigmas - x, w.ang, w.per)
    else:
        dX = np.asarray(residual_x(sigmas, x), dtype=float)
    Pxz = dX.T @ WdZ
    L, nf = _chol(S, settings.eig_floor)
    tri = nf == 0

    # Report innovation and S over the candidate gauges (full size, NaN elsewhere).
    if full:
        innov, S_full = nu, S
    else:
        innov = np.full(n_z, np.nan)
        innov[cand] = nu
        S_full = np.full((n_z, n_z), np.nan)
        S_full[np.ix_(cand, cand)] = S

    used = cand.copy()
    if settings.gate == "per_gauge":
        d2 = nu * nu / np.diagonal(S)
        keep = d2 <= nis_threshold(settings.gate_probability, 1)
        if not keep.all():
            used[np.flatnonzero(cand)[~keep]] = False
            if not keep.any():
                return UpdateResult(x, P, innov, S_full, math.nan, 0, True, used, nf, kinds)
            S = S[np.ix_(keep, keep)]
            Pxz = Pxz[:, keep]
            nu = nu[keep]
            L, nf2 = _chol(S, settings.eig_floor)
            tri = nf2 == 0
            nf += nf2

    Sinv_nu = _solve(L, tri, nu)
    nis = float(nu @ Sinv_nu)
    m = nu.shape[0]
    if settings.gate != "off" and nis > nis_threshold(settings.gate_probability, m):
        return UpdateResult(x, P, innov, S_full, nis, m, True, np.zeros(n_z, dtype=bool), nf, kinds)

    Kt = _solve(L, tri, Pxz.T)  # S K^T = Pxz^T
    K = Kt.T
    if state_add is None:
        xn = wrap_residual(x + K @ nu, w.ang, w.per)
    else:
        xn = np.asarray(state_add(x, K @ nu), dtype=float)
    Pn = P - K @ (S @ Kt)  # filterpy: P - K S K^T
    if settings.symmetrize:
        Pn = _sym(Pn)
    if not (_finite(xn) and _finite(Pn)):
        return _update_rejected("posterior", x, P, sigmas, n_z, nf, kinds, settings, "", innov, S_full)
    return UpdateResult(xn, Pn, innov, S_full, nis, m, False, used, nf, kinds)


def _solve(L: np.ndarray, tri: bool, b: np.ndarray) -> np.ndarray:
    """Solve (L L^T) y = b; L from dpotrf (tri) or the fallback square root."""
    if tri:
        y, info = dpotrs(L, b, lower=1)
        if info == 0:
            return y
    return np.linalg.lstsq(L @ L.T, b, rcond=None)[0]


# ------------------------------------------------------------------------------------------ thin class
class UKF:
    r"""Unscented Kalman filter for :math:`x_k = f(x_{k-1}, \Delta t, p_k) + w_k`, :math:`z_k = h(x_k, p_k) + v_k`.

    A thin stateful wrapper of :func:`predict` and :func:`update` (see the module docstring for the
    equations). ``h(sigmas (n_sigma, n_x), params) -> (n_sigma, n_z)``; ``fx(sigmas, dt, params)`` or None
    for a random walk. Q and R: (n, n) matrices or scalars meaning Q·I, R·I. Counters: ``n_sqrt_fallback``
    (Cholesky failures replaced by the clipped square root), ``n_gated`` (samples rejected by the NIS gate),
    ``n_steps``, ``n_nonfinite`` (dict kind -> count over :data:`NONFINITE_KINDS`).

    ``on_nonfinite`` (``"raise"`` / ``"recover"``; None: ``settings.on_nonfinite``, default ``"raise"``) decides
    what a non-finite value does (module docstring). Under ``"recover"`` the filter also survives a
    non-finite x or P (set from outside): it restores a copy of its last finite (x, P). Each kind is logged
    once per filter; raised errors are counted too. The hooks ``x_mean_fn``, ``z_mean_fn``, ``residual_x``,
    ``residual_z`` and ``state_add`` are filterpy's (module docstring).
    """

    def __init__(self, x0, P0, h, Q, R, fx=None, dt=1.0, settings: UKFSettings = _DEFAULT, *,
                 on_nonfinite: str | None = None, x_mean_fn: Callable | None = None,
                 z_mean_fn: Callable | None = None, residual_x: Callable | None = None,
                 residual_z: Callable | None = None, state_add: Callable | None = None):
        if on_nonfinite is not None:
            settings = replace(settings, on_nonfinite=on_nonfinite)
        self.x = np.array(x0, dtype=float)
        self.P = np.array(P0, dtype=float)
        n = self.x.shape[0]
        if self.P.shape != (n, n):
            raise ValueError(f"P0 must have shape ({n}, {n}), got {self.P.shape}")
        if not (_finite(self.x) and _finite(self.P)):
            raise NonFiniteError("P", "UKF: x0 or P0 is not finite")
        self.h, self.fx = h, fx
        self.Q = np.array(_noise_matrix(Q, n, "Q"))
        self.R = np.array(R, dtype=float)
        if not (self.R.ndim == 0 or (self.R.ndim == 2 and self.R.shape[0] == self.R.shape[1])):
            raise ValueError(f"R must be a scalar (meaning R·I) or a square matrix, got shape {self.R.shape}")
        if not (_finite(self.Q) and _finite(self.R)):
            raise ValueError("UKF: Q and R must be finite")
        self.dt = float(dt)
        self.settings = settings
        self.x_mean_fn, self.z_mean_fn = x_mean_fn, z_mean_fn
        self.residual_x, self.residual_z, self.state_add = residual_x, residual_z, state_add
        self.sigmas: np.ndarray | None = None
        self.x_prior = self.x.copy()
        self.P_prior = self.P.copy()
        self.n_sqrt_fallback = 0
        self.n_gated = 0
        self.n_steps = 0
        self.n_nonfinite: dict[str, int] = dict.fromkeys(NONFINITE_KINDS, 0)
        self._logged: set[str] = set()
        self._x_ok, self._P_ok = self.x.copy(), self.P.copy()  # last finite state (copies: f.P[i, j] = ...)
        self.last: UpdateResult | None = None
        sigma_weights(n, settings)  # validate angle indices early

    def _count(self, kind: str, recovered: bool) -> None:
        self.n_nonfinite[kind] += 1
        if recovered and kind not in self._logged:
            self._logged.add(kind)
            _log.log(logging.INFO if kind == "z" else logging.WARNING,
                     "UKF after %d updates: %s (counted in n_nonfinite[%r]; logged once)", self.n_steps,
                     _RECOVERY[kind], kind)

    def _guarded(self, step: Callable):
        """Run ``step()``; under "recover" a non-finite x/P restores the last finite state and runs it again."""
        try:
            return step()
        except NonFiniteError as e:
            recover = e.kind == "P" and self.settings.on_nonfinite == "recover"
            self._count(e.kind, recover)
            if not recover:
                raise
        self.x, self.P = self._x_ok.copy(), self._P_ok.copy()
        self.sigmas = None
        try:
            return step()
        except NonFiniteError as e:
            self._count(e.kind, False)
            raise

    def predict(self, params=None, dt=None) -> PredictResult:
        dt = self.dt if dt is None else dt

        def step():
            return predict(self.x, self.P, self.fx, self.Q, dt, params, settings=self.settings,
                           x_mean_fn=self.x_mean_fn, residual_x=self.residual_x)

        r = self._guarded(step)
        for k in r.nonfinite:
            self._count(k, True)
        self.x, self.P, self.sigmas = r.x, r.P, r.sigmas
        self.x_prior, self.P_prior = r.x, r.P
        self._x_ok, self._P_ok = r.x.copy(), r.P.copy()
        self.n_sqrt_fallback += r.n_sqrt_fallback
        return r

    def update(self, z, params=None, mask=None) -> UpdateResult:
        """Update with sample z. A second update without a predict in between (another sensor group of the
        same instant) regenerates the sigma points from the current (x, P); filterpy would reuse the prior's
        points, centred on the old mean."""

        def step():
            if self.sigmas is None:
                self.sigmas, nf = sigma_points(self.x, self.P, self.settings)
                self.n_sqrt_fallback += nf
            return update(self.x, self.P, self.sigmas, z, self.h, self.R, mask, params, settings=self.settings,
                          z_mean_fn=self.z_mean_fn, residual_z=self.residual_z, residual_x=self.residual_x,
                          state_add=self.state_add)

        r = self._guarded(step)
        for k in r.nonfinite:
            self._count(k, True)
        self.x, self.P = r.x, r.P
        self._x_ok, self._P_ok = r.x.copy(), r.P.copy()
        self.n_sqrt_fallback += r.n_sqrt_fallback
        self.n_gated += int(r.gated)
        self.n_steps += 1
        self.last = r
        self.sigmas = None  # stale after an update: regenerated on demand
        return r

    def step(self, z, params=None, mask=None, dt=None) -> UpdateResult:
        """One sample: predict then update with the same per-sample ``params``."""
        self.predict(params, dt)
        return self.update(z, params, mask)


# ------------------------------------------------------------------------------------------ batch runs
class FilterRun(NamedTuple):
    """Results of a run over K samples (same layout for :func:`run_ukf` and :func:`run_filterpy`)."""

    #: Posterior means, shape (K, n_x).
    x: np.ndarray
    #: Posterior covariances, shape (K, n_x, n_x).
    P: np.ndarray
    #: Prior means, shape (K, n_x).
    x_prior: np.ndarray
    #: Prior covariances, shape (K, n_x, n_x).
    P_prior: np.ndarray
    #: Innovations, shape (K, n_z) (NaN for gauges not taking part).
    innovation: np.ndarray
    #: NIS per sample, shape (K,) (NaN if no gauge was usable).
    nis: np.ndarray
    #: Gauges per sample in the NIS (its χ² degrees of freedom), shape (K,) int.
    m: np.ndarray
    #: Samples rejected by the gate, shape (K,) bool.
    gated: np.ndarray
    #: Total Cholesky fallbacks during the run.
    n_sqrt_fallback: int
    #: Non-finite values met per kind (:data:`NONFINITE_KINDS`), each a recovered step (``"z"``: a sample
    #: with non-finite entries); None for :func:`run_filterpy` (filterpy does not check).
    n_nonfinite: dict | None = None


def _per_step(seq, K):
    if seq is None:
        return [None] * K
    if len(seq) != K:
        raise ValueError(f"per-step sequence has length {len(seq)}, expected {K}")
    return seq


def _dts(dt, K):
    d = np.broadcast_to(np.asarray(dt, dtype=float), (K,))
    return d


def run_ukf(
    x0,
    P0,
    zs,
    h: Callable,
    Q,
    R,
    *,
    fx: Callable | None = None,
    dt=1.0,
    params: Sequence | None = None,
    masks=None,
    settings: UKFSettings = _DEFAULT,
    x_mean_fn: Callable | None = None,
    z_mean_fn: Callable | None = None,
    residual_x: Callable | None = None,
    residual_z: Callable | None = None,
    state_add: Callable | None = None,
) -> FilterRun:
    """Run predict/update over ``zs`` (K, n_z) starting from (x0, P0) one step before the first sample.

    ``params[k]`` is passed to ``fx`` and ``h`` at sample k; ``dt`` is a scalar or (K,) [s]; ``masks`` is
    None or (K, n_z) bool. Q, R: matrices or scalars (Q·I, R·I). Hooks as filterpy's (module docstring).
    Non-finite values follow ``settings.on_nonfinite`` (a raised :class:`NonFiniteError` names the sample);
    recovered ones are counted in ``n_nonfinite`` and each kind is logged once per run.
    """
    zs = np.asarray(zs, dtype=float)
    K, n_z = zs.shape
    x, P = np.array(x0, dtype=float), np.array(P0, dtype=float)
    n = x.shape[0]
    if not (_finite(x) and _finite(P)):
        raise NonFiniteError("P", "run_ukf: x0 or P0 is not finite")
    Q, R = _noise_matrix(Q, n, "Q"), _noise_matrix(R, n_z, "R")
    if not (_finite(Q) and _finite(R)):
        raise ValueError("run_ukf: Q and R must be finite")
    ps, dts = _per_step(params, K), _dts(dt, K)
    out = _alloc(K, n, n_z)
    nfall = 0
    counts = dict.fromkeys(NONFINITE_KINDS, 0)
    hp = dict(x_mean_fn=x_mean_fn, residual_x=residual_x)
    hu = dict(z_mean_fn=z_mean_fn, residual_z=residual_z, residual_x=residual_x, state_add=state_add)
    for k in range(K):
        try:
            pr = predict(x, P, fx, Q, dts[k], ps[k], settings=settings, **hp)
            ur = update(pr.x, pr.P, pr.sigmas, zs[k], h, R, None if masks is None else masks[k], ps[k],
                        settings=settings, **hu)
        except NonFiniteError as e:
            raise NonFiniteError(e.kind, f"run_ukf, sample {k}: {e}") from None
        x, P = ur.x, ur.P
        nfall += pr.n_sqrt_fallback + ur.n_sqrt_fallback
        for kind in pr.nonfinite + ur.nonfinite:
            if not counts[kind]:
                _log.log(logging.INFO if kind == "z" else logging.WARNING,
                         "run_ukf, sample %d: %s (counted in n_nonfinite[%r]; logged once)", k, _RECOVERY[kind], kind)
            counts[kind] += 1
        _store(out, k, pr.x, pr.P, x, P, ur.innovation, ur.nis, ur.m, ur.gated)
    return FilterRun(*out, nfall, counts)


def _alloc(K, n, n_z):
    return [
        np.empty((K, n)),
        np.empty((K, n, n)),
        np.empty((K, n)),
        np.empty((K, n, n)),
        np.full((K, n_z), np.nan),
        np.full(K, np.nan),
        np.zeros(K, dtype=int),
        np.zeros(K, dtype=bool),
    ]


def _store(out, k, xp, Pp, x, P, innov, nis, m, gated):
    out[0][k], out[1][k], out[2][k], out[3][k] = x, P, xp, Pp
    out[4][k], out[5][k], out[6][k], out[7][k] = innov, nis, m, gated


def run_filterpy(
    x0,
    P0,
    zs,
    hx: Callable,
    Q,
    R,
    *,
    fx: Callable | None = None,
    dt=1.0,
    params: Sequence | None = None,
    masks=None,
    settings: UKFSettings = _DEFAULT,
    x_mean_fn: Callable | None = None,
    z_mean_fn: Callable | None = None,
    residual_x: Callable | None = None,
    residual_z: Callable | None = None,
    state_add: Callable | None = None,
) -> FilterRun:
    """Reference run with ``filterpy.kalman.UnscentedKalmanFilter`` and the same settings.

    ``hx(x (n_x,), params) -> (n_z,)`` and ``fx(x (n_x,), dt, params) -> (n_x,)`` are called once per sigma
    point, as filterpy does (a function written with leading batch dimensions serves both this and
    :func:`run_ukf`). The loop is written out because ``batch_filter`` cannot pass per-step ``hx`` args.
    A masked or non-finite gauge is handled with a reduced z, an ``hx`` returning only the used gauges and
    the matching block of R for that step; a sample with no usable gauge calls ``update(None)``.
    Angles use filterpy's hooks: ``x_mean_fn`` (circular mean), ``residual_x`` (wrapped), ``state_add``
    (add, then wrap); sigma points are not wrapped (``subtract`` left at ``np.subtract``). Hooks given here
    are passed to filterpy instead (the same functions as for :func:`run_ukf`); on a step with a reduced z,
    ``z_mean_fn`` and ``residual_z`` are called on full-width vectors (NaN for the dropped gauges), as
    :func:`run_ukf` calls them. Scalar Q and R are given to filterpy as Q·I and R·I. Gating and the
    covariance safeguards have no filterpy counterpart: ``settings.gate`` must be ``"off"``.
    """
    from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

    if settings.gate != "off":
        raise ValueError("filterpy has no innovation gate: use settings with gate='off' for the reference")
    zs = np.asarray(zs, dtype=float)
    K, n_z = zs.shape
    x0 = np.array(x0, dtype=float)
    n = x0.shape[0]
    w = sigma_weights(n, settings)
    ang, per = w.ang, w.per
    kw = {}
    if ang.size:
        kw["x_mean_fn"] = lambda sig, Wm: weighted_mean(np.asarray(sig), Wm, ang, per)
        kw["residual_x"] = lambda a, b: wrap_residual(np.subtract(a, b), ang, per)
        kw["state_add"] = lambda a, b: wrap_residual(np.add(a, b), ang, per)
    for name, fn in (("x_mean_fn", x_mean_fn), ("residual_x", residual_x), ("state_add", state_add)):
        if fn is not None:
            kw[name] = fn
    if z_mean_fn is not None:
        kw["z_mean_fn"] = z_mean_fn
    if residual_z is not None:
        kw["residual_z"] = residual_z
    points = MerweScaledSigmaPoints(n, settings.alpha, settings.beta, settings.kappa)
    f_id = lambda s, dt_: s  # noqa: E731
    ukf = UnscentedKalmanFilter(n, n_z, float(np.ravel(dt)[0]), hx=None, fx=f_id, points=points, **kw)
    z_mean_full, residual_z_full = ukf.z_mean, ukf.residual_z
    ukf.x = x0.copy()
    ukf.P = np.array(P0, dtype=float)
    Q = _noise_matrix(Q, n, "Q")
    R = _noise_matrix(R, n_z, "R")
    ps, dts = _per_step(params, K), _dts(dt, K)
    out = _alloc(K, n, n_z)
    for k in range(K):
        p = ps[k]
        ukf.Q = Q * dts[k] if settings.process_noise == "density" else Q
        f_k = f_id if fx is None else (lambda s, dt_, p=p: fx(s, dt_, p))
        ukf.predict(dt=dts[k], fx=f_k)
        xp, Pp = ukf.x.copy(), ukf.P.copy()
        z = zs[k]
        cand = np.isfinite(z)
        if masks is not None:
            cand &= np.asarray(masks[k], dtype=bool)
        innov = np.full(n_z, np.nan)
        nis = math.nan
        ukf.z_mean, ukf.residual_z = z_mean_full, residual_z_full
        if not cand.any():
            ukf.update(None)
        elif cand.all():
            ukf.update(z, R=R, hx=lambda s, p=p: hx(s, p))
        else:
            idx = np.flatnonzero(cand)
            ukf.z_mean, ukf.residual_z = _reduced_z_hooks(z_mean_fn, residual_z, idx, n_z, residual_z_full)
            ukf.update(z[idx], R=R[np.ix_(idx, idx)], hx=lambda s, p=p, idx=idx: np.asarray(hx(s, p))[idx])
        if cand.any():
            innov[cand] = ukf.y
            nis = float(ukf.y @ ukf.SI @ ukf.y)
        _store(out, k, xp, Pp, ukf.x, ukf.P, innov, nis, int(cand.sum()), False)
    return FilterRun(*out, 0)


def _reduced_z_hooks(z_mean_fn, residual_z, idx, n_z, plain):
    """filterpy's z hooks for a step with only gauges ``idx``: embed the reduced vectors into full width
    (NaN elsewhere), call the user's hook, keep ``idx`` (so that hooks see the same columns as in run_ukf)."""

    def emb(a):
        a = np.asarray(a, dtype=float)
        e = np.full(a.shape[:-1] + (n_z,), np.nan)
        e[..., idx] = a
        return e

    zm = None if z_mean_fn is None else (lambda sig, Wm: np.asarray(z_mean_fn(emb(sig), Wm))[..., idx])
    rz = plain if residual_z is None else (lambda a, b: np.asarray(residual_z(emb(a), emb(b)))[..., idx])
    return zm, rz
