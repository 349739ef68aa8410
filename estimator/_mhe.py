r"""Moving-horizon estimator (MHE) over a generic CasADi measurement model, with a filter-updated arrival cost.

Model (random walk, additive noise; sample index :math:`t = 0, 1, \dots`, interval :math:`\Delta t_t` between
samples :math:`t-1` and :math:`t`):

.. math::

    x_t = x_{t-1} + w_t, \qquad w_t \sim \mathcal N(0, Q_{d,t}),\qquad
    y_t = h(x_t, p_t) + v_t, \qquad v_t \sim \mathcal N(0, R),

with :math:`Q_{d,t} = Q\,\Delta t_t` (``process_noise="density"``, :math:`Q` in units²/s) or :math:`Q_{d,t} = Q`
(``"discrete"``). The initial ``(x0, P0)`` is the estimate *one step before the first sample*, as in
:func:`flexbearing.estimator._ukf.run_ukf`: the prior of sample 0 is :math:`(x_0, P_0 + Q_{d,0})`.

Window problem solved at sample :math:`t` (window index :math:`j = 0..N-1` is sample :math:`s_j = t-N+1+j`;
**the measurement** :math:`y_j` **is taken at the state** :math:`x_j`, both of sample :math:`s_j`, so the last
state :math:`x_{N-1}` is the current state and is fitted to the current measurement :math:`y_{N-1} = y_t`):

.. math::

    \min_{x_0..x_{N-1}}\;
    \sum_{j=0}^{N-1} \sum_{i=1}^{m} \rho\big(e_{j,i}\big)
    + \tfrac12 \sum_{j=0}^{N-2} \lVert x_{j+1}-x_j\rVert^2_{Q_{d,s_{j+1}}^{-1}}
    + \tfrac12 \lVert x_{a}-\bar x_0\rVert^2_{\bar P_0^{-1}},
    \qquad e_j = W_j\,\big(\mu_j \odot (y_j - h(x_j, p_j))\big),

    \text{s.t.}\quad x_{lo} \le x_j \le x_{up},

where :math:`\mu_j \in \{0,1\}^m` is the gauge mask, :math:`W_j` whitens :math:`R` restricted to the unmasked
gauges (:math:`W_j^T W_j = ` the zero-padded :math:`(R_{\mu\mu})^{-1}`, so a masked gauge drops out exactly,
also for a full R), :math:`\rho(e) = e^2/2` (quadratic) or the Huber loss
:math:`\rho(e) = e^2/2` for :math:`|e|\le c`, :math:`c|e| - c^2/2` otherwise, on the *normalised* residuals.
:math:`(\bar x_0, \bar P_0)` is the arrival (prior) mean and covariance of the window's first real sample;
:math:`x_a` is that sample's state: :math:`x_a = x_0` once :math:`t \ge N-1`; while fewer than N samples have
arrived the window is padded at the front with states without measurements (their process terms are kept,
which makes them equal to :math:`x_a` at zero cost, so the marginal of the real states is unchanged) and the
arrival term sits at window index :math:`N-1-t` (a 0/1 selector parameter). Everything that changes between
solves (measurements, masks, :math:`p_j`, :math:`\bar x_0`, the Cholesky whitening of :math:`\bar P_0^{-1}`,
:math:`W_j`, the process whitening, the selector) is an NLP *parameter*: the NLP is built once.

Hessian: Gauss–Newton in residual form, :math:`H = J^T \Omega J` over the stacked residuals
:math:`(e, \text{process}, \text{arrival})`, with :math:`\Omega = I` except the Huber weights
:math:`\omega_i = \min(1, c/|e_i|)` (iteratively reweighted least squares; positive semi-definite; the gradient
is exact, so the converged minimiser is the exact Huber-MHE minimiser). Given to ``sqpmethod`` (QP solver
``qrqp``) through ``hess_lag`` and to Ipopt through ``hess_lag`` (upper triangle) unless
``ipopt_hessian`` selects ``"exact"`` or ``"limited-memory"``.

Arrival-cost update (filtering form, exact on the linear-Gaussian case). When the window's first sample moves
from :math:`t_a` to :math:`t_a + S`, the arrival :math:`(\bar x_0, \bar P_0)` (prior of sample :math:`t_a`) is
propagated through the leaving samples :math:`s = t_a..t_a+S-1` by *update with* :math:`y_s`, *then predict*
(:math:`P \leftarrow P + Q_{d,s+1}`), with the UKF of :mod:`._ukf` (``arrival="ukf"``) or an EKF linearised at
the last window's smoothed estimate :math:`\hat x_{s|t-S}` of that sample (``arrival="ekf"``; at the arrival
mean when no smoothed estimate exists). The result is the one-step prediction of sample :math:`t_a + S` given
all measurements before it: exactly the Kalman prior when h is linear (the unscented transform and the
linearisation are exact there). The window cost is then the exact negative log-posterior of the window states
given *all* data (the prior summarises the discarded samples exactly and nothing is counted twice), so its
minimiser's last state is the Kalman filter's :math:`x_{t|t}` and the last diagonal block of the inverse
Hessian its :math:`P_{t|t}`. The "smoothing" variant (old window's smoothed estimate at the new first sample
with the filter covariance) is *not* exact: the smoothed mean already contains the measurements that stay in
the window, which are then counted twice.

Covariance of the latest state: the last :math:`n\times n` block of :math:`H^{-1}` (the marginal covariance of
the Laplace approximation), computed from the banded Cholesky factor :math:`H = U^T U` of the block-tridiagonal
Hessian as :math:`(U_{N-1}^T U_{N-1})^{-1}` (:math:`U_{N-1}` the last diagonal block), without forming
:math:`H^{-1}`. Active bounds are ignored by it.

Streaming (:class:`MHE`): an estimate at every sample; the NLP is solved at samples :math:`t = 0, S, 2S,
\dots`; between solves the last solution is held (random-walk prediction: same mean, covariance
:math:`+\,Q_{d}` per sample). Warm start: primal from the previous solution shifted by the samples elapsed
(new samples repeat the last state), bound multipliers shifted the same way (new ones 0). ``"gn-rti"`` takes
one Gauss–Newton SQP iteration per update from that warm start (real-time iteration); ``"gn-sqp"`` and
``"ipopt"`` iterate to convergence. A solve whose status is not a success (for ``"gn-rti"``: the one iteration
did not complete) or whose solution is not finite is a *failure*: the output is then the arrival filter run
forward over the window to the current sample (the held previous estimate with grown covariance if even that
is not finite), the sample is flagged and counted, and the run continues; the next solve is warm-started from
the last good solution.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable, NamedTuple, Sequence

import casadi as ca
import numpy as np
from scipy.linalg import cholesky_banded
from scipy.linalg.lapack import dtrtri

from ._ukf import UKFSettings, sigma_points, update as ukf_update

__all__ = [
    "MHESettings",
    "MHEEstimate",
    "MHESummary",
    "MHERun",
    "MHE",
    "run_mhe",
    "whitening",
]

_SOLVERS = ("gn-rti", "gn-sqp", "ipopt")
_ARRIVAL = ("ukf", "ekf")
_NOISE = ("density", "discrete")
_IPOPT_HESS = ("gauss-newton", "exact", "limited-memory")
_GOOD = {"Solve_Succeeded", "Solved_To_Acceptable_Level"}


def _ro(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class MHESettings:
    """Settings of the moving-horizon estimator (change with :func:`dataclasses.replace`).

    ``Q`` and ``R`` are mandatory; they are stored as read-only float arrays (hence ``eq=False``: settings
    compare by identity).
    """

    #: Process-noise matrix, (n_x, n_x): a spectral density [state units² / s] for ``process_noise="density"``
    #: (per-sample covariance ``Q * dt``), or the per-sample covariance [state units²] for ``"discrete"``.
    #: Mandatory; must be positive definite (the random-walk cost needs ``Q_d^{-1}``).
    Q: Any = None
    #: Measurement-noise covariance of all gauges, (m, m) [strain units²]. Mandatory; positive definite.
    R: Any = None
    #: Meaning of ``Q``: ``"density"`` (units²/s, the note's recommendation: tuning independent of the sample
    #: period and its jitter) or ``"discrete"`` (units² per sample).
    process_noise: str = "density"
    #: Default sample period [s] (2 kHz); overridden per sample by ``MHE.step(..., dt=)``.
    dt: float = 5e-4
    #: Window length N [samples], >= 1: the states x_0..x_{N-1} of the last N samples.
    N: int = 20
    #: Stride S [samples], >= 1: the NLP is solved every S samples (at t = 0, S, 2S, ...); between solves the
    #: last solution is held with growing covariance.
    S: int = 1
    #: NLP solver: ``"gn-rti"`` (Gauss–Newton SQP, ``sqpmethod`` + ``qrqp``, one iteration per update from the
    #: shifted previous solution), ``"gn-sqp"`` (the same iterated to convergence), ``"ipopt"``.
    solver: str = "gn-rti"
    #: Maximum iterations [-] for ``"gn-sqp"`` and ``"ipopt"`` (``"gn-rti"`` always does exactly one).
    #: Reaching it counts as a solver failure.
    max_iter: int = 50
    #: Convergence tolerance [-]: ``tol_du`` (stationarity, in units of the whitened cost's gradient) of
    #: ``sqpmethod`` for ``"gn-sqp"``; Ipopt's ``tol`` for ``"ipopt"``.
    tol: float = 1e-10
    #: Minimum SQP step [state units] (``sqpmethod``'s ``min_step_size``): a ``"gn-sqp"`` solve that stops
    #: because the step fell below it (status ``Search_Direction_Becomes_Too_Small``) counts as converged;
    #: with nonzero residuals the absolute stationarity ``tol`` can sit below the round-off of the gradient.
    min_step: float = 1e-10
    #: Primal-feasibility tolerance [-] of ``sqpmethod`` (``tol_pr``; only bounds here) and Ipopt's
    #: ``constr_viol_tol``.
    tol_pr: float = 1e-10
    #: Huber threshold c on the normalised (whitened) measurement residuals [-] (e.g. 1.345 for 95 %
    #: efficiency under Gaussian noise); None: quadratic cost. Robust to outliers. For a full R the whitening
    #: mixes gauges (Cholesky order), so the loss acts per whitened component, per gauge for a diagonal R.
    huber: float | None = None
    #: Huber threshold on the whitened process residuals W_q (x_{j+1} − x_j) [-]; None: quadratic. A robust
    #: process cost lets the window place a jump (a load step) where the data demand it instead of smearing
    #: it over the random walk; the IRLS weights also enter the GN covariance and, as an inflated Q, the
    #: arrival update of the interval.
    huber_process: float | None = None
    #: Lower state bounds, (n_x,) [state units] or None (unbounded). ``-inf`` entries allowed.
    lower: Any = None
    #: Upper state bounds, (n_x,) [state units] or None.
    upper: Any = None
    #: Arrival-cost update through the samples leaving the window: ``"ukf"`` (sigma points of :mod:`._ukf`)
    #: or ``"ekf"`` (linearised at the last window's smoothed estimate of each leaving sample).
    arrival: str = "ukf"
    #: Sigma-point settings of the arrival UKF (and of the failure fallback filter). The default uses the
    #: closed-form random-walk predict. Angle states are not wrap-aware in the NLP.
    ukf: UKFSettings = field(default_factory=lambda: UKFSettings(filterpy_compatible=False))
    #: Hessian for Ipopt: ``"gauss-newton"`` (the residual-form GN Hessian via ``hess_lag``; PSD, robust),
    #: ``"exact"`` (CasADi's exact Lagrangian Hessian), ``"limited-memory"`` (L-BFGS).
    ipopt_hessian: str = "gauss-newton"
    #: Warm-start the primal from the previous solution shifted by the elapsed samples (new samples repeat
    #: the last state). False: cold start, every window state initialised at the arrival mean x̄_0 (and zero
    #: multipliers); for tests and diagnosis (``"gn-rti"`` then relies on one step from that guess).
    warm_start: bool = True
    #: Pass the shifted bound multipliers ``lam_x0`` as dual warm start (sqpmethod uses them; Ipopt with
    #: ``warm_start_init_point``). Only meaningful with bounds.
    warm_start_duals: bool = True
    #: Build the NLP in CasADi SX (inlined, faster) when h can be evaluated symbolically with SX; otherwise
    #: (or if False) MX.
    use_sx: bool = True
    #: Extra options merged into the ``nlpsol`` options dict (e.g. ``{"jit": True}``), unknown keys rejected
    #: by CasADi.
    nlp_options: Any = None
    #: With a ``relinearize`` callback (:class:`MHE`): ``"gn-sqp"``/``"ipopt"`` re-solve after relinearising
    #: at their solution until no window state moves by more than ``relin_tol`` [state units; scalar or (n_x,)] ...
    relin_tol: Any = 1e-6
    #: ... or ``relin_max`` re-solves were made (then the solve counts as failed).
    relin_max: int = 20
    #: Diagonal weights: ``R``, ``Q`` (and every per-sample ``R`` given to :meth:`MHE.step`) are diagonal, so
    #: the measurement and process whitening enter the NLP as vectors (m and n parameters per sample instead of
    #: m² and n²; the symbolic Gauss–Newton Hessian shrinks by about n for n states). Checked at construction.
    diagonal_weights: bool = False

    def __post_init__(self):
        if self.Q is None or self.R is None:
            raise ValueError("MHESettings: Q and R are mandatory")
        Q, R = _ro(self.Q), _ro(self.R)
        if Q.ndim != 2 or Q.shape[0] != Q.shape[1] or R.ndim != 2 or R.shape[0] != R.shape[1]:
            raise ValueError("Q and R must be square matrices")
        for name, A in (("Q", Q), ("R", R)):
            try:
                np.linalg.cholesky(A)
            except np.linalg.LinAlgError:
                raise ValueError(f"{name} must be symmetric positive definite") from None
        object.__setattr__(self, "Q", Q)
        object.__setattr__(self, "R", R)
        if self.process_noise not in _NOISE:
            raise ValueError(f"process_noise must be one of {_NOISE}, got {self.process_noise!r}")
        if self.solver not in _SOLVERS:
            raise ValueError(f"solver must be one of {_SOLVERS}, got {self.solver!r}")
        if self.arrival not in _ARRIVAL:
            raise ValueError(f"arrival must be one of {_ARRIVAL}, got {self.arrival!r}")
        if self.ipopt_hessian not in _IPOPT_HESS:
            raise ValueError(f"ipopt_hessian must be one of {_IPOPT_HESS}, got {self.ipopt_hessian!r}")
        if int(self.N) < 1 or int(self.S) < 1:
            raise ValueError("N and S must be >= 1")
        object.__setattr__(self, "N", int(self.N))
        object.__setattr__(self, "S", int(self.S))
        if int(self.max_iter) < 0:
            raise ValueError("max_iter must be >= 0")
        if not self.dt > 0:
            raise ValueError("dt must be > 0")
        if self.huber is not None and not self.huber > 0:
            raise ValueError("huber threshold must be > 0 or None")
        if self.huber_process is not None and not self.huber_process > 0:
            raise ValueError("huber_process threshold must be > 0 or None")
        n = Q.shape[0]
        for name in ("lower", "upper"):
            b = getattr(self, name)
            if b is not None:
                b = _ro(np.broadcast_to(np.asarray(b, dtype=float), (n,)))
                object.__setattr__(self, name, b)
        if self.lower is not None and self.upper is not None and np.any(self.lower > self.upper):
            raise ValueError("lower > upper")
        if self.diagonal_weights and (np.any(Q != np.diag(np.diag(Q))) or np.any(R != np.diag(np.diag(R)))):
            raise ValueError("diagonal_weights needs diagonal Q and R")

    @property
    def n_x(self) -> int:
        return int(self.Q.shape[0])

    @property
    def n_z(self) -> int:
        return int(self.R.shape[0])


class MHEEstimate(NamedTuple):
    """Output of :meth:`MHE.step` for one sample."""

    #: Estimate of the current state x_t, (n_x,).
    x: np.ndarray
    #: Its covariance, (n_x, n_x).
    P: np.ndarray
    #: True if the NLP was solved at this sample (False: held since the last solve).
    solved: bool
    #: True if the solve at this sample failed (the output is then the filter fallback).
    failed: bool
    #: Solver return status ("" when not solved at this sample).
    status: str
    #: Solver iterations at this sample (0 when not solved).
    iterations: int
    #: Wall time of this sample's update [ms] (arrival update + NLP + covariance; ~0 when held).
    ms: float


class MHESummary(NamedTuple):
    """Counters of a run (see :meth:`MHE.summary`)."""

    #: Samples processed.
    n_steps: int
    #: NLP solves.
    n_solves: int
    #: Failed solves (flagged samples).
    n_failed: int
    #: Sample indices of the failed solves.
    failed_samples: tuple
    #: Median / 99th percentile / mean wall time per update (solve samples only) [ms].
    ms_median: float
    ms_p99: float
    ms_mean: float
    #: Median time spent inside ``nlpsol`` per update [ms].
    ms_solver_median: float
    #: Arrival updates whose filter step was skipped because it produced non-finite values.
    n_arrival_skipped: int


class MHERun(NamedTuple):
    """Results of :func:`run_mhe` over K samples."""

    #: Estimates, (K, n_x).
    x: np.ndarray
    #: Covariances, (K, n_x, n_x).
    P: np.ndarray
    #: Solved at the sample, (K,) bool.
    solved: np.ndarray
    #: Solve failed at the sample, (K,) bool.
    failed: np.ndarray
    #: Solver iterations, (K,) int.
    iterations: np.ndarray
    #: Wall time per sample [ms], (K,).
    ms: np.ndarray
    #: Run counters.
    summary: MHESummary


def whitening(R: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Whitening matrix W (m, m) of R restricted to the gauges in ``mask``: ``W.T @ W`` equals
    ``(R[mask][:, mask])^{-1}`` on the masked block and 0 elsewhere (``W = L^{-1}``, ``R_mm = L L^T``)."""
    m = R.shape[0]
    W = np.zeros((m, m))
    idx = np.flatnonzero(mask)
    if idx.size:
        L = np.linalg.cholesky(R[np.ix_(idx, idx)])
        W[np.ix_(idx, idx)] = _tri_inv(L, lower=True)
    return W


def _tri_inv(T: np.ndarray, lower: bool) -> np.ndarray:
    """Inverse of a triangular matrix (LAPACK dtrtri; scipy's ``solve_triangular`` measured 8 ms for 5×5 on
    the shared 2-core machine, dtrtri 12 µs)."""
    Ti, info = dtrtri(np.asarray(T, dtype=float), lower=int(lower))
    if info != 0:
        raise np.linalg.LinAlgError(f"singular triangular factor (dtrtri info {info})")
    return Ti


def _inv_chol_upper(P: np.ndarray) -> np.ndarray:
    """A with A^T A = P^{-1}: A = L^{-1} for P = L L^T (P symmetrised first)."""
    L = np.linalg.cholesky(0.5 * (P + P.T))
    return _tri_inv(L, lower=True)


# ---------------------------------------------------------------------------------------- NLP building
def _robust(e, c, Sym):
    """Cost Σ ρ(e) of whitened residuals ``e`` and the IRLS weights ω (GN Hessian): ρ(e) = e²/2 for
    ``c`` None, else Huber with threshold c (ω = min(1, c/|e|))."""
    if c is None or e.shape[0] == 0:
        return 0.5 * ca.sumsqr(e), Sym.ones(e.shape[0])
    c = float(c)
    a = ca.fabs(e)
    return (ca.sum1(ca.if_else(a <= c, 0.5 * e**2, c * a - 0.5 * c * c)),
            ca.if_else(a <= c, 1.0, c / ca.fmax(a, c)))


class _Problem:
    """The window NLP, built once: solver, GN-Hessian function and the parameter layout."""

    def __init__(self, h: ca.Function, st: MHESettings):
        n, m, N = st.n_x, st.n_z, st.N
        if h.n_in() != 2 or h.n_out() < 1:
            raise ValueError("h must be a casadi.Function h(x, p) -> y")
        if h.size_in(0) != (n, 1):
            raise ValueError(f"h's first input must be ({n}, 1), got {h.size_in(0)}")
        if h.size_out(0) != (m, 1):
            raise ValueError(f"h's output must be ({m}, 1), got {h.size_out(0)}")
        self.n, self.m, self.N = n, m, N
        self.n_p = n_p = h.size1_in(1) * h.size2_in(1)
        Sym = ca.SX
        if st.use_sx:
            try:
                h(ca.SX.sym("x", n), ca.SX.sym("p", h.sparsity_in(1)))
            except Exception:
                Sym = ca.MX
        else:
            Sym = ca.MX
        self.sym = Sym
        w = Sym.sym("w", n * N)
        X = ca.reshape(w, n, N)
        # parameters (column-major blocks)
        dg = bool(st.diagonal_weights)
        self.diagonal = dg
        sizes = dict(Y=m * N, M=m * N, Pk=n_p * N, xbar=n, Wa=n * n, sel=N,
                     Wq=(n if dg else n * n) * max(N - 1, 0), Wy=(m if dg else m * m) * N)
        self.layout = {}
        off = 0
        for k, s in sizes.items():
            self.layout[k] = (off, off + s)
            off += s
        self.n_par = off
        p = Sym.sym("p", off)
        blk = lambda k: p[self.layout[k][0] : self.layout[k][1]]  # noqa: E731
        Y = ca.reshape(blk("Y"), m, N)
        M = ca.reshape(blk("M"), m, N)
        Pk = ca.reshape(blk("Pk"), n_p, N) if n_p else Sym(0, N)
        xbar = blk("xbar")
        Wa = ca.reshape(blk("Wa"), n, n)
        sel = blk("sel")
        Wq = blk("Wq")
        Wy = blk("Wy")
        hN = h.map(N) if N > 1 else h
        Yh = hN(X, Pk)
        if isinstance(Yh, (list, tuple)):
            Yh = Yh[0]
        e_meas = []
        for j in range(N):
            if dg:
                e_meas.append(Wy[j * m : (j + 1) * m] * M[:, j] * (Y[:, j] - Yh[:, j]))
                continue
            Wj = ca.reshape(Wy[j * m * m : (j + 1) * m * m], m, m)
            e_meas.append(ca.mtimes(Wj, M[:, j] * (Y[:, j] - Yh[:, j])))
        e_meas = ca.vertcat(*e_meas)
        e_proc = []
        for j in range(N - 1):
            if dg:
                e_proc.append(Wq[j * n : (j + 1) * n] * (X[:, j + 1] - X[:, j]))
                continue
            Wj = ca.reshape(Wq[j * n * n : (j + 1) * n * n], n, n)
            e_proc.append(ca.mtimes(Wj, X[:, j + 1] - X[:, j]))
        e_proc = ca.vertcat(*e_proc) if e_proc else Sym(0, 1)
        e_arr = ca.vertcat(*[sel[j] * ca.mtimes(Wa, X[:, j] - xbar) for j in range(N)])
        f_meas, om = _robust(e_meas, st.huber, Sym)
        f_proc, om_p = _robust(e_proc, st.huber_process, Sym)
        self.proc_weights = ca.Function("proc_weights", [w, p], [om_p], ["x", "p"], ["w"])
        f = f_meas + f_proc + 0.5 * ca.sumsqr(e_arr)
        Jm = ca.jacobian(e_meas, w)
        Jp = ca.jacobian(e_proc, w)
        Ja = ca.jacobian(e_arr, w)
        Hgn = (ca.mtimes(Jm.T, ca.mtimes(ca.diag(om), Jm)) + ca.mtimes(Jp.T, ca.mtimes(ca.diag(om_p), Jp))
               + ca.mtimes(Ja.T, Ja))
        Hgn = 0.5 * (Hgn + Hgn.T)  # structurally and numerically symmetric
        self.hess = ca.Function("gn_hess", [w, p], [Hgn], ["x", "p"], ["H"])
        # upper band of the block-tridiagonal GN Hessian in LAPACK upper banded storage ab[u + r - c, c],
        # column-major, evaluated through a zero-copy buffer (converting the sparse Nn x Nn DM to numpy
        # cost ~3.7 ms at N = 50)
        u = 2 * n - 1
        nN = n * N
        band = []
        for col in range(nN):
            for k in range(u + 1):
                r = col - u + k
                band.append(Hgn[r, col] if r >= 0 else Sym(0))
        self.band_u = u
        self.hess_band = ca.Function("gn_hess_band", [w, p], [ca.densify(ca.vertcat(*band))], ["x", "p"], ["ab"])
        self._band_buf = self.hess_band.buffer()
        self._band_x = np.zeros(nN)
        self._band_p = np.zeros(self.n_par)
        self._band_out = np.zeros((nN, u + 1))  # row c holds column c of ab
        buf = self._band_buf[0]
        buf.set_arg(0, memoryview(self._band_x))
        buf.set_arg(1, memoryview(self._band_p))
        buf.set_res(0, memoryview(self._band_out))
        self.cost = ca.Function("cost", [w, p], [f], ["x", "p"], ["f"])
        lam_f = Sym.sym("lam_f")
        lam_g = Sym.sym("lam_g", 0)
        nlp = {"x": w, "p": p, "f": f}
        common = {"print_time": False, "show_eval_warnings": False, "error_on_fail": False}
        if st.solver in ("gn-rti", "gn-sqp"):
            hl = ca.Function(
                "nlp_hess_l", [w, p, lam_f, lam_g], [lam_f * Hgn], ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"]
            )
            opts = dict(
                common,
                qpsol="qrqp",
                hess_lag=hl,
                print_header=False,
                print_iteration=False,
                print_status=False,
                max_iter=1 if st.solver == "gn-rti" else int(st.max_iter),
                tol_du=float(st.tol),
                tol_pr=float(st.tol_pr),
                min_step_size=float(st.min_step),
                qpsol_options={"print_iter": False, "print_header": False, "print_info": False, "error_on_fail": False},
            )
            if st.solver == "gn-rti":
                opts["min_iter"] = 1
            plugin = "sqpmethod"
        else:
            ip = {
                "print_level": 0,
                "sb": "yes",
                "max_iter": int(st.max_iter),
                "tol": float(st.tol),
                "constr_viol_tol": float(st.tol_pr),
            }
            opts = dict(common)
            if st.ipopt_hessian == "gauss-newton":
                opts["hess_lag"] = ca.Function(
                    "nlp_hess_l",
                    [w, p, lam_f, lam_g],
                    [ca.triu(lam_f * Hgn)],
                    ["x", "p", "lam_f", "lam_g"],
                    ["hess_gamma_x_x"],
                )
            elif st.ipopt_hessian == "limited-memory":
                ip["hessian_approximation"] = "limited-memory"
            has_bounds = st.lower is not None or st.upper is not None
            if st.warm_start_duals and has_bounds:
                ip.update(warm_start_init_point="yes", warm_start_bound_push=1e-9, warm_start_mult_bound_push=1e-9)
                ip.update(mu_init=1e-6)
            opts["ipopt"] = ip
            plugin = "ipopt"
        if st.nlp_options:
            opts.update(dict(st.nlp_options))
        self.solver = ca.nlpsol("mhe", plugin, nlp, opts)
        lo = -np.inf * np.ones(n) if st.lower is None else np.asarray(st.lower)
        up = np.inf * np.ones(n) if st.upper is None else np.asarray(st.upper)
        self.lbx = np.tile(lo, N)
        self.ubx = np.tile(up, N)
        self.jac_h = h.factory("h_jac", h.name_in(), [h.name_out(0), f"jac:{h.name_out(0)}:{h.name_in(0)}"])


# ------------------------------------------------------------------------------------------ estimator
class _Sample(NamedTuple):
    y: np.ndarray  # (m,), non-finite replaced by 0
    mask: np.ndarray  # (m,) bool, False for masked or non-finite
    p: np.ndarray  # (n_p,)
    Wy: np.ndarray  # (m, m) whitening of R on the mask
    Qd: np.ndarray  # (n, n) process covariance of the interval ending at this sample
    Wq: np.ndarray  # (n, n) its whitening
    R: np.ndarray | None = None  # (m, m) this sample's measurement covariance, None: settings.R


class MHE:
    r"""Streaming moving-horizon estimator for :math:`x_t = x_{t-1} + w_t`, :math:`y_t = h(x_t, p_t) + v_t`.

    See the module docstring for the window problem, the arrival update and the covariance.

    Parameters
    ----------
    h : casadi.Function ``h(x (n_x,), p (n_p,)) -> y (m,)``
        Measurement model (strain of each gauge); ``p`` are per-sample model parameters (ball positions,
        cage angle, ...). Built into the NLP once (mapped over the window).
    settings : MHESettings
    x0, P0 : (n_x,), (n_x, n_x)
        Estimate one step before the first sample (as for the UKF).
    relinearize : callable ``(X (k, n_x), Pk (k, n_p)) -> Pk_new (k, n_p)``, optional
        For an ``h`` that is a local model (e.g. a tangent of an implicit model, exact in value and
        Jacobian at a linearisation point carried in ``p``): called before every solve with the window's
        real samples' initial guesses and parameters; returns their parameters linearised there, which
        replace the stored ones (also for the arrival update). One Gauss–Newton iteration (``"gn-rti"``)
        then equals one iteration on the exact model; ``"gn-sqp"`` and ``"ipopt"`` relinearise at their
        solution and re-solve until it stops moving (``relin_tol``, ``relin_max``), which converges to a
        stationary point of the exact model's window cost.
    h_jac : callable ``(x (n_x,), p (n_p,)) -> (y (m,), H (m, n_x))``, optional
        NumPy evaluation of h and its Jacobian (the same function as ``h``), used by the EKF arrival update
        and the Huber weights instead of calling CasADi per sample.

    Counters: ``n_steps``, ``n_solves``, ``n_failed``, ``failed_samples``, ``ms`` (per solve), see
    :meth:`summary`.
    """

    def __init__(self, h: ca.Function, settings: MHESettings, x0, P0, relinearize=None, h_jac=None):
        self.settings = st = settings
        self.relinearize = relinearize
        self.h_jac = h_jac
        self._relin_tol = np.broadcast_to(np.asarray(st.relin_tol, dtype=float), (st.n_x,))
        self.h = h
        self.problem = pb = _Problem(h, st)
        n, m, N = pb.n, pb.m, pb.N
        self.n, self.m, self.N, self.n_p = n, m, N, pb.n_p
        x0 = np.array(x0, dtype=float).reshape(n)
        P0 = np.array(P0, dtype=float).reshape(n, n)
        self._Wq_dens = _inv_chol_upper(st.Q)  # for density: Wq = this / sqrt(dt)
        self._Wy_cache: dict[bytes, np.ndarray] = {}
        hm = h.map(2 * n + 1)
        n_p = pb.n_p

        def h_np(sig, p):
            pp = np.zeros((n_p, 1)) if n_p == 0 else np.asarray(p, dtype=float).reshape(n_p, 1)
            return np.asarray(hm(sig.T, pp)).T

        self._h_np = h_np
        # arrival: prior of sample self._ta; the first sample's prior is (x0, P0 + Qd_0), formed on arrival
        self._x_init, self._P_init = x0, P0
        self._xa: np.ndarray | None = None
        self._Pa: np.ndarray | None = None
        self._ta = 0
        self._buf: deque[_Sample] = deque()  # samples self._ta .. t
        self.t = -1
        # last solution
        self._X: np.ndarray | None = None  # (N, n) window states of the last good solve
        self._lam: np.ndarray | None = None
        self._t_sol = -1  # sample of the last good solve (its last window state)
        self._x_out, self._P_out = x0.copy(), P0.copy()  # current output (held between solves)
        self._t_out = -1
        # counters
        self.n_steps = 0
        self.n_solves = 0
        self.n_failed = 0
        self.n_arrival_skipped = 0
        self.n_relin_cycles = 0
        self.failed_samples: list[int] = []
        self.ms: list[float] = []
        self.ms_solver: list[float] = []
        self.last_stats: dict = {}

    # ----------------------------------------------------------------------------- per-sample helpers
    def _Wy(self, mask: np.ndarray) -> np.ndarray:
        key = mask.tobytes()
        W = self._Wy_cache.get(key)
        if W is None:
            W = whitening(self.settings.R, mask)
            W.flags.writeable = False
            self._Wy_cache[key] = W
        return W

    def _Qd(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        st = self.settings
        if st.process_noise == "density":
            return st.Q * dt, self._Wq_dens / math.sqrt(dt)
        return st.Q, self._Wq_dens

    # ---------------------------------------------------------------------------------------- arrival
    def _filter_step(self, x, P, smp: _Sample, x_lin=None, method=None, count=True):
        """Measurement update of (x, P) (prior of the sample) with ``smp``; returns the posterior, or the
        prior unchanged (and counts it) if the update is not finite."""
        method = method or self.settings.arrival
        if not smp.mask.any():
            return x, P
        try:
            R = self._huber_R(smp, x if x_lin is None else x_lin)
            if method == "ukf":
                sig, _ = sigma_points(x, P, self.settings.ukf)
                r = ukf_update(x, P, sig, smp.y, self._h_np, R, smp.mask, smp.p, settings=self.settings.ukf)
                xn, Pn = r.x, r.P
            else:
                xl = x if x_lin is None else x_lin
                if self.h_jac is not None:
                    yl, Hj = self.h_jac(xl, smp.p)
                else:
                    yl, Hj = self.problem.jac_h(xl, smp.p if self.n_p else np.zeros((0, 1)))
                    yl = yl.full().ravel()
                    Hj = Hj.full()
                idx = smp.mask
                Hm = Hj[idx]
                Rm = R[np.ix_(idx, idx)]
                yp = yl[idx] + Hm @ (x - xl)
                S = Hm @ P @ Hm.T + Rm
                K = np.linalg.solve(S, Hm @ P).T
                xn = x + K @ (smp.y[idx] - yp)
                IKH = np.eye(self.n) - K @ Hm
                Pn = IKH @ P @ IKH.T + K @ Rm @ K.T
                Pn = 0.5 * (Pn + Pn.T)
        except (np.linalg.LinAlgError, RuntimeError, ValueError):
            xn = Pn = None
        if xn is None or not (np.all(np.isfinite(xn)) and np.all(np.isfinite(Pn))):
            self.n_arrival_skipped += int(count)
            return x, P
        return xn, Pn

    def _huber_R(self, smp: _Sample, x_ref: np.ndarray) -> np.ndarray:
        """R for a filter update of ``smp``: R itself (quadratic cost), or with Huber the equivalent Gaussian of
        the IRLS weights ω = min(1, c/|e|) of the whitened residuals e at ``x_ref`` (the smoothed estimate of the
        sample when available): on the gauges used, R_eff = (W^T diag(ω) W)^{-1} (= R where all ω = 1), so an
        outlier down-weighted in the window is not fed at full weight into the arrival cost."""
        R = self.settings.R if smp.R is None else smp.R
        c = self.settings.huber
        if c is None:
            return R
        if self.h_jac is not None:
            yh = self.h_jac(x_ref, smp.p)[0]
        else:
            yh = np.asarray(self.h(x_ref, smp.p if self.n_p else np.zeros((0, 1)))).ravel()
        e = smp.Wy @ (smp.y - yh)
        idx = np.flatnonzero(smp.mask)
        om = np.minimum(1.0, c / np.maximum(np.abs(e[idx]), 1e-300))
        if not np.all(np.isfinite(om)) or np.all(om == 1.0):
            return R
        Wm = smp.Wy[np.ix_(idx, idx)]
        Reff = R.copy()
        Reff[np.ix_(idx, idx)] = np.linalg.inv(Wm.T @ (om[:, None] * Wm))
        return Reff

    def _smoothed(self, s: int):
        """Last good window's estimate of sample s, or None."""
        if self._X is None:
            return None
        j = self.N - 1 - (self._t_sol - s)
        if 0 <= j < self.N and s >= 0:
            return self._X[j]
        return None

    def _Q_interval(self, s: int, nxt: _Sample) -> np.ndarray:
        """Process covariance of the interval s -> s+1 for the arrival predict: Q_d, or with a robust process
        cost the Gaussian equivalent of its IRLS weights at the last window's solution,
        (W_qᵀ diag(ω) W_q)⁻¹ (= Q_d where ω = 1)."""
        c = self.settings.huber_process
        if c is None:
            return nxt.Qd
        a, b = self._smoothed(s), self._smoothed(s + 1)
        if a is None or b is None:
            return nxt.Qd
        e = nxt.Wq @ (b - a)
        om = np.minimum(1.0, c / np.maximum(np.abs(e), 1e-300))
        if np.all(om == 1.0):
            return nxt.Qd
        return np.linalg.inv(nxt.Wq.T @ (om[:, None] * nxt.Wq))

    def _advance_arrival(self, t0: int):
        """Move the arrival prior from sample ``_ta`` to ``t0`` (update with each leaving sample, then
        predict with the next interval's process noise)."""
        while self._ta < t0:
            smp = self._buf.popleft()
            self._xa, self._Pa = self._filter_step(self._xa, self._Pa, smp, self._smoothed(self._ta))
            nxt = self._buf[0]  # sample _ta + 1 is in the buffer (t0 <= t)
            self._Pa = 0.5 * (self._Pa + self._Pa.T) + self._Q_interval(self._ta, nxt)  # random-walk predict
            self._ta += 1

    # ------------------------------------------------------------------------------------------- step
    def step(self, y, p=None, mask=None, dt: float | None = None, R=None) -> MHEEstimate:
        """Process sample t (= number of previous calls): measurement ``y`` (m,), model parameters ``p``
        (n_p,), gauge ``mask`` (m,) bool/0-1 (None: all; non-finite y entries are masked too), interval
        ``dt`` [s] since the previous sample (None: ``settings.dt``), this sample's measurement covariance
        ``R`` ((m,) variances of a diagonal R, or (m, m); None: ``settings.R``). Returns the estimate of x_t."""
        t0_wall = time.perf_counter()
        st = self.settings
        self.t += 1
        t = self.t
        self.n_steps += 1
        y = np.array(y, dtype=float).reshape(self.m)
        mk = np.isfinite(y)
        if mask is not None:
            mk &= np.asarray(mask).reshape(self.m) > 0
        y = np.where(mk, y, 0.0)
        pp = np.zeros(0) if self.n_p == 0 else np.array(p, dtype=float).reshape(self.n_p)
        Qd, Wq = self._Qd(st.dt if dt is None else float(dt))
        if R is None:
            self._buf.append(_Sample(y, mk, pp, self._Wy(mk), Qd, Wq))
        else:
            R = np.asarray(R, dtype=float)
            if R.shape == (self.m,):
                if not np.all(R[mk] > 0):
                    raise ValueError("R: variances of the unmasked gauges must be > 0")
                Wy = np.diag(np.where(mk, 1.0 / np.sqrt(np.where(mk, R, 1.0)), 0.0))
                R = np.diag(R)
            elif R.shape == (self.m, self.m):
                if self.settings.diagonal_weights and np.any(R != np.diag(np.diag(R))):
                    raise ValueError("R: diagonal_weights needs a diagonal per-sample R")
                Wy = whitening(R, mk)
            else:
                raise ValueError(f"R: expected ({self.m},) or ({self.m}, {self.m}), got {R.shape}")
            self._buf.append(_Sample(y, mk, pp, Wy, Qd, Wq, R))
        if t == 0:
            self._xa, self._Pa = self._x_init.copy(), self._P_init + Qd
        # hold (random-walk prediction) unless solving now
        self._P_out = self._P_out + Qd
        if t % st.S != 0:
            self._t_out = t
            return MHEEstimate(self._x_out.copy(), self._P_out.copy(), False, False, "", 0, 0.0)
        return self._solve(t, t0_wall)

    def _solve(self, t: int, t0_wall: float) -> MHEEstimate:
        st, pb = self.settings, self.problem
        n, m, N = self.n, self.m, self.N
        t0 = max(t - N + 1, 0)
        self._advance_arrival(t0)
        smps = list(self._buf)  # samples t0..t
        k = len(smps)  # = min(t+1, N)
        j0 = N - k  # window index of the first real sample
        x_guess = self._guess(t, t0)
        if self.relinearize is not None:
            smps = self._relinearize(smps, x_guess[j0:])
        Y = np.zeros((N, m))
        Mk = np.zeros((N, m))
        Pk = np.zeros((N, self.n_p))
        Wy = np.zeros((N, m, m))
        Wq = np.zeros((max(N - 1, 0), n, n))
        for i, s in enumerate(smps):
            j = j0 + i
            Y[j], Mk[j], Pk[j], Wy[j] = s.y, s.mask, s.p, s.Wy
            if j >= 1:
                Wq[j - 1] = s.Wq
        if j0 > 0:
            Wq[:j0] = smps[0].Wq  # padding chain (any positive weight: the padded states cost nothing)
            Pk[:j0] = smps[0].p  # valid model parameters for the padded states (masked: no measurement)
        sel = np.zeros(N)
        sel[j0] = 1.0
        Wa = _inv_chol_upper(self._Pa)
        par = self._pack(Y, Mk, Pk, self._xa, Wa, sel, Wq, Wy)
        lam = self._guess_duals(t, t0)
        kw = dict(x0=x_guess.ravel(), p=par, lbx=pb.lbx, ubx=pb.ubx)
        if st.warm_start_duals:
            kw["lam_x0"] = lam.ravel()
        ts = time.perf_counter()
        sol = pb.solver(**kw)
        stats = pb.solver.stats()
        if self.relinearize is not None and st.solver != "gn-rti":
            # Gauss–Newton on the exact model by relinearisation; a step that does not shrink the motion
            # fast enough is halved (damped GN). A ball entering or leaving contact is a kink of h: there the
            # iteration can cycle between the two sides without converging; after ``relin_max`` re-solves the
            # visited linearisation point with the lowest exact window cost is taken (``n_relin_cycles``).
            x_lin = x_guess.copy()
            best = (math.inf, None, None, None, None)
            last = math.inf
            for _ in range(int(st.relin_max)):
                xs_new = np.asarray(sol["x"]).ravel().reshape(N, n)
                if not np.all(np.isfinite(xs_new)):
                    break
                moved = float(np.max(np.abs(xs_new - x_lin) / self._relin_tol))
                if moved <= 1.0:
                    break
                x_lin = xs_new if moved < 0.7 * last else 0.5 * (x_lin + xs_new)
                last = moved
                smps = self._relinearize(smps, x_lin[j0:])
                for i, s_ in enumerate(smps):
                    Pk[j0 + i] = s_.p
                par = self._pack(Y, Mk, Pk, self._xa, Wa, sel, Wq, Wy)
                f_lin = float(pb.cost(x_lin.ravel(), par))  # exact: the tangent equals h at x_lin
                if f_lin < best[0]:
                    best = (f_lin, x_lin.copy(), par.copy(), list(smps), sol["lam_x"])
                sol = pb.solver(x0=x_lin.ravel(), p=par, lbx=pb.lbx, ubx=pb.ubx, lam_x0=sol["lam_x"])
                stats = pb.solver.stats()
            else:
                if best[1] is not None:
                    self.n_relin_cycles += 1
                    sol = {"x": ca.DM(best[1].ravel()), "lam_x": best[4]}
                    par = best[2]
                    smps = best[3]  # the buffer holds the linearisation of the chosen point (arrival update)
                    off = len(self._buf) - len(smps)
                    for i, s_ in enumerate(smps):
                        self._buf[off + i] = s_
                    stats = dict(stats, success=True, return_status="Relinearisation_Cycle")
                else:
                    stats = dict(stats, success=False, return_status="Relinearisation_Limit")
        self.ms_solver.append(1e3 * (time.perf_counter() - ts))
        self.last_stats = stats
        status = str(stats.get("return_status", ""))
        iters = int(stats.get("iter_count", 0))
        xs = np.asarray(sol["x"]).ravel()
        if st.solver == "gn-rti":
            ok = iters >= 1 and status in _GOOD | {"Maximum_Iterations_Exceeded"}
        elif st.solver == "gn-sqp":
            ok = bool(stats.get("success", False)) or status in _GOOD | {"Search_Direction_Becomes_Too_Small"}
            ok = (ok and iters >= 1) or (iters == 0 and status in _GOOD)
        else:
            ok = bool(stats.get("success", False)) or status in _GOOD
        ok = ok and bool(np.all(np.isfinite(xs)))
        P_last = None
        if ok:
            try:
                P_last = self._cov_last(xs, par)
            except (np.linalg.LinAlgError, ValueError):
                ok = False
        self.n_solves += 1
        if ok:
            X = xs.reshape(N, n)
            self._X, self._t_sol = X, t
            self._lam = np.asarray(sol["lam_x"]).ravel().reshape(N, n)
            self._x_out, self._P_out = X[-1].copy(), P_last
        else:
            self.n_failed += 1
            self.failed_samples.append(t)
            self._x_out, self._P_out = self._fallback(smps)
        ms = 1e3 * (time.perf_counter() - t0_wall)
        self.ms.append(ms)
        return MHEEstimate(self._x_out.copy(), self._P_out.copy(), True, not ok, status, iters, ms)

    def _guess(self, t: int, t0: int) -> np.ndarray:
        """Initial guess of the window states (N, n): the last solution shifted (new samples repeat its last
        state), the arrival mean elsewhere (or everywhere without warm start)."""
        N = self.N
        x_guess = np.empty((N, self.n))
        x_guess[:] = self._xa
        for j in range(N if self.settings.warm_start else 0):
            s = max(t - N + 1 + j, t0)
            xs = self._smoothed(s)
            if xs is not None:
                x_guess[j] = xs
            elif self._X is not None and s > self._t_sol:
                x_guess[j] = self._X[-1]
        return x_guess

    def _guess_duals(self, t: int, t0: int) -> np.ndarray:
        """Bound multipliers of the last solution shifted like :meth:`_guess` (new ones 0)."""
        N = self.N
        lam = np.zeros((N, self.n))
        if self._lam is None or not self.settings.warm_start:
            return lam
        for j in range(N):
            s = max(t - N + 1 + j, t0)
            if self._smoothed(s) is not None:
                lam[j] = self._lam[N - 1 - (self._t_sol - s)]
        return lam

    def _relinearize(self, smps: list, X: np.ndarray) -> list:
        """Replace the parameters of ``smps`` (the window's real samples, oldest first) by the callback's
        linearisation at ``X`` (len(smps), n); the buffer is updated too."""
        Pk = np.stack([s_.p for s_ in smps])
        Pn = np.asarray(self.relinearize(np.asarray(X, float), Pk), dtype=float).reshape(Pk.shape)
        new = [s_._replace(p=Pn[i]) for i, s_ in enumerate(smps)]
        off = len(self._buf) - len(new)
        for i, s_ in enumerate(new):
            self._buf[off + i] = s_
        return new

    def _pack(self, Y, Mk, Pk, xbar, Wa, sel, Wq, Wy) -> np.ndarray:
        """Parameter vector in the layout of :class:`_Problem` (CasADi reshapes column-major)."""
        parts = [
            Y.ravel(),  # (N, m) row-major == (m, N) column-major
            Mk.ravel(),
            Pk.ravel(),
            xbar,
            Wa.ravel(order="F"),
            sel,
        ]
        if self.problem.diagonal:
            parts += [np.diagonal(Wq, axis1=1, axis2=2).ravel(), np.diagonal(Wy, axis1=1, axis2=2).ravel()]
        else:
            parts += [Wq.transpose(0, 2, 1).ravel(),  # each (n, n) block column-major
                      Wy.transpose(0, 2, 1).ravel()]
        return np.concatenate(parts)

    def _cov_last(self, xs: np.ndarray, par: np.ndarray) -> np.ndarray:
        """Last n×n block of the inverse GN Hessian via the banded Cholesky factor."""
        n, N, pb = self.n, self.N, self.problem
        pb._band_x[:] = xs
        pb._band_p[:] = par
        pb._band_buf[1]()
        ab = pb._band_out.T.copy()  # (u + 1, nN) upper banded storage
        if not np.all(np.isfinite(ab)):
            raise np.linalg.LinAlgError("non-finite Hessian")
        u = pb.band_u
        nN = n * N
        U = cholesky_banded(ab, lower=False, check_finite=False)
        Ul = np.zeros((n, n))
        c0 = nN - n
        for jj in range(n):  # U[r, c] = U_band[u + r - c, c]
            col = c0 + jj
            Ul[: jj + 1, jj] = U[u - jj : u + 1, col]
        Ui = _tri_inv(Ul, lower=False)
        P = Ui @ Ui.T  # (Ul^T Ul)^{-1}
        return 0.5 * (P + P.T)

    def _fallback(self, smps) -> tuple[np.ndarray, np.ndarray]:
        """Filter estimate of x_t: the arrival prior run through the window samples (UKF, or EKF at the
        filter mean); the held output with grown covariance if not finite."""
        x, P = self._xa.copy(), self._Pa.copy()
        for i, s in enumerate(smps):
            if i > 0:
                P = P + s.Qd
            x, P = self._filter_step(x, P, s, None, count=False)
        if np.all(np.isfinite(x)) and np.all(np.isfinite(P)):
            return x, P
        return self._x_out.copy(), self._P_out.copy()

    # ------------------------------------------------------------------------------------------ summary
    def summary(self) -> MHESummary:
        ms = np.asarray(self.ms) if self.ms else np.array([np.nan])
        msol = np.asarray(self.ms_solver) if self.ms_solver else np.array([np.nan])
        return MHESummary(
            self.n_steps,
            self.n_solves,
            self.n_failed,
            tuple(self.failed_samples),
            float(np.median(ms)),
            float(np.percentile(ms, 99)),
            float(np.mean(ms)),
            float(np.median(msol)),
            self.n_arrival_skipped,
        )

    @property
    def window(self) -> tuple[int, np.ndarray] | None:
        """(sample of the last solve, its window states (N, n)): row j estimates sample t - N + 1 + j
        (rows for negative samples are start-up padding). None before the first good solve."""
        if self._X is None:
            return None
        return self._t_sol, self._X.copy()

    @property
    def arrival(self) -> tuple[np.ndarray, np.ndarray, int]:
        """Current arrival prior (x̄_0, P̄_0) and the sample it belongs to."""
        return self._xa.copy(), self._Pa.copy(), self._ta


def run_mhe(
    h: ca.Function,
    settings: MHESettings,
    x0,
    P0,
    ys,
    params: Sequence | np.ndarray | None = None,
    masks=None,
    dts=None,
    callback: Callable[[int, MHEEstimate], None] | None = None,
) -> MHERun:
    """Run :class:`MHE` over ``ys`` (K, m) with ``params`` (K, n_p) or None, ``masks`` (K, m) or None and
    ``dts`` (K,) [s] or None; ``callback(k, estimate)`` after every sample (logging)."""
    ys = np.asarray(ys, dtype=float)
    K = ys.shape[0]
    est = MHE(h, settings, x0, P0)
    n = est.n
    X = np.empty((K, n))
    P = np.empty((K, n, n))
    solved = np.zeros(K, dtype=bool)
    failed = np.zeros(K, dtype=bool)
    iters = np.zeros(K, dtype=int)
    ms = np.zeros(K)
    for k in range(K):
        r = est.step(
            ys[k],
            None if params is None else params[k],
            None if masks is None else masks[k],
            None if dts is None else float(dts[k]),
        )
        X[k], P[k], solved[k], failed[k], iters[k], ms[k] = r.x, r.P, r.solved, r.failed, r.iterations, r.ms
        if callback is not None:
            callback(k, r)
    return MHERun(X, P, solved, failed, iters, ms, est.summary())
