r"""The bearing moving-horizon estimator: the five loads over a window of strain samples (CasADi NLP).

States: the bearing loads :math:`x = F = (F_x, F_y, F_z, M_x, M_y)` [N, N m] as a random walk (process noise
density ``q_loads``, as the UKF). Measurements: the gauge strains of each sample, less the gauge offsets
estimated by the UKF running alongside,

.. math::

    y_t = \varepsilon_t - \hat b_t = h(F_t;\ \psi_t) + v_t,\qquad v_t \sim \mathcal N(0, R),\quad
    R = (\sigma_n^2 + \sigma_m^2) I,

with :math:`h(F;\psi) = \varepsilon(u^*(F;\psi))`, the strains at the displacement and ring deformation
:math:`u^* = (\delta_D, c)` that carry F at the ball positions ψ (the coupled flexible inverse of eqs. 9–19
with eq. 12, and the strain model; :mod:`._casadi_model`). **The cage phases and the gauge offsets come
from the UKF running alongside** (its acquisition, per-row cage phases and slip states): the MHE estimates
the loads only. The window problem, the arrival cost (updated by an EKF or UKF step each shift), Huber loss,
masking, bounds, the Gauss–Newton covariance of the latest state and the failure path are those of
:class:`flexbearing.estimator._mhe.MHE`.

Measurement function in the NLP (``model``):

* ``"tangent"`` (default): :math:`h(F) = \varepsilon_0 + E\,(F - F_0)` with :math:`(\varepsilon_0, E)` the
  exact strains and their Jacobian at the linearisation point :math:`F_0` (:func:`._tangent.tangent_batch`,
  the compiled inverse and the implicit-function theorem; equal to the CasADi model's rootfinder and its
  derivative to round-off, tested). The window is relinearised at the solver's initial guess before every
  update (``MHE(relinearize=...)``), so one Gauss–Newton iteration (``"gn-rti"``) is exactly one iteration on
  the exact model, and ``"gn-sqp"``/``"ipopt"`` relinearise until the solution stops moving.
* ``"exact"``: :math:`h` is the CasADi rootfinder :attr:`CasadiBearingModel.inverse` inside the NLP (the
  implicit deformation solved symbolically; derivatives by the implicit-function theorem). Same minimiser,
  about 100× slower per update (~0.6 ms per sample and evaluation in CasADi's virtual machine): for checks.

Bounds: :math:`|F_k| \le` ``load_limit`` (the rig's load envelope), on every window state.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import casadi as ca
import numpy as np

from ._mhe import MHE, MHESettings
from ._table import TomlTable
from ._tangent import tangent_batch

__all__ = ["BearingMHEConfig", "BearingMHE", "MHEChunkResult"]

_SOLVERS = ("gn-rti", "gn-sqp", "ipopt")


@dataclass(frozen=True)
class BearingMHEConfig(TomlTable):
    """The MHE's tuning (TOML table ``[mhe]``; unknown keys are rejected). Noise defaults follow ``[ukf]``."""

    _TABLE = "[mhe]"

    #: Window length N [samples] (states of the last N samples).
    window: int = 40
    #: Stride S [samples]: the NLP is solved every S samples; between solves the estimate is held.
    stride: int = 10
    #: NLP solver: ``"gn-rti"`` (one Gauss–Newton SQP iteration per update, warm-started from the shifted
    #: solution; real time), ``"gn-sqp"`` (iterated to convergence), ``"ipopt"``.
    solver: str = "gn-rti"
    #: Arrival-cost update of the leaving samples: ``"ekf"`` (linearised at the window's estimate) or ``"ukf"``.
    arrival: str = "ekf"
    #: Huber threshold on the whitened residuals [-] (robust loss against outliers); 0 or None: quadratic.
    huber: float | None = 3.0
    #: Huber threshold on the whitened load increments [-] (a robust process cost: load steps are placed
    #: where the data demand them); 0 or None: quadratic (a pure random walk).
    huber_process: float | None = 3.0
    #: Process-noise densities of the loads [N²/s, N²/s, N²/s, (N m)²/s, (N m)²/s]; None: ``[ukf] q_loads``.
    q_loads: tuple | None = None
    #: Gauge noise 1σ [m/m]; None: ``[ukf] noise_rms``.
    noise_rms: float | None = None
    #: Model error 1σ per gauge [m/m], added to the noise in R; None: ``[ukf] model_error_rms``.
    model_error_rms: float | None = None
    #: Bounds |F_k| ≤ load_limit [N, N, N, N m, N m] on every window state (the load envelope).
    load_limit: tuple = (60e3, 60e3, 60e3, 15e3, 15e3)
    #: Measurement function in the NLP: ``"tangent"`` (exact tangent, relinearised) or ``"exact"`` (rootfinder).
    model: str = "tangent"
    #: Iteration limit of ``"gn-sqp"``/``"ipopt"`` [-].
    max_iter: int = 30
    #: Stationarity tolerance of ``"gn-sqp"``/``"ipopt"`` [-].
    tol: float = 1e-8
    #: Newton tolerance of the flexible inverse [N] (as ``[ukf] tol``).
    inverse_tol: float = 1e-3
    #: Lost detector (with a ``fallback`` from the UKF): a-priori NIS per gauge [-] of a stride counted as lost ...
    lost_nis: float = 9.0
    #: ... and the number of consecutive lost strides that restart the MHE from the UKF's estimate.
    lost_segments: int = 3
    #: Gauge offsets as MHE states (random walk with ``[ukf] q_bias``, started from the UKF's offsets with 1σ
    #: ``[ukf] sigma0_bias``); False: the UKF's offsets are subtracted and taken as exact.
    bias_states: bool = True
    #: The gauges' axial position offsets as MHE states too (constant: random walk with 1e-14 m²/s, started
    #: at 0 with 1σ ``[ukf] sigma0_position``; the strain's axial derivative from the FE study), instead of a
    #: white term in R. Needs ``bias_states`` and ``model = "tangent"``.
    position_states: bool = False
    #: ``"tangent"`` with ``"gn-rti"``: a window sample is relinearised when its guess moved by more than this
    #: from its linearisation point [N, N, N, N m, N m] (0: always, the exact real-time iteration; the
    #: converging solvers always use 0).
    relin_threshold: tuple = (10.0, 10.0, 10.0, 1.0, 1.0)

    def __post_init__(self):
        if int(self.window) < 2 or int(self.stride) < 1 or int(self.stride) > int(self.window):
            raise ValueError(f"[mhe]: need window >= 2 and 1 <= stride <= window, got window={self.window}, "
                             f"stride={self.stride}")
        if self.solver not in _SOLVERS:
            raise ValueError(f"[mhe] solver must be one of {_SOLVERS}, got {self.solver!r}")
        if self.arrival not in ("ekf", "ukf"):
            raise ValueError(f"[mhe] arrival must be 'ekf' or 'ukf', got {self.arrival!r}")
        if self.model not in ("tangent", "exact"):
            raise ValueError(f"[mhe] model must be 'tangent' or 'exact', got {self.model!r}")
        if self.huber is not None and not self.huber >= 0:
            raise ValueError(f"[mhe] huber must be >= 0 (0: quadratic), got {self.huber}")
        if len(tuple(self.load_limit)) != 5 or not all(v > 0 for v in self.load_limit):
            raise ValueError("[mhe] load_limit must be 5 positive values [N, N, N, N m, N m]")
        if self.q_loads is not None and (len(tuple(self.q_loads)) != 5 or not all(v > 0 for v in self.q_loads)):
            raise ValueError("[mhe] q_loads must be 5 positive densities")


class MHEChunkResult(NamedTuple):
    """MHE output for a chunk of n samples (SI units)."""

    #: (n, 5) loads [N, N m].
    loads: np.ndarray
    #: (n, 5, 5) their covariance (GN Hessian of the last solve, grown by Q between solves).
    P_loads: np.ndarray
    #: (n, 5) displacement δ_D at the loads [m, rad].
    delta: np.ndarray
    #: (n, 5, 5) its covariance (S P Sᵀ, S = ∂δ/∂F).
    P_delta: np.ndarray
    #: (n, n_g) strains predicted at the prior estimate (previous sample's output) [m/m], offsets included.
    strain_pred: np.ndarray
    #: (n,) a-priori NIS (innovation of the prior estimate, S = E P Eᵀ + R) over the unmasked gauges.
    nis: np.ndarray
    #: (n,) gauges in the NIS.
    nis_dof: np.ndarray
    #: (n,) bool, an NLP solve happened at this sample.
    solved: np.ndarray
    #: (n,) bool, the solve failed (the arrival filter's estimate is output instead).
    failed: np.ndarray
    #: (n,) wall time of the solve at the sample [ms] (0 between solves).
    ms: np.ndarray
    #: (n, n_g) gauge offsets [m/m]: the MHE's states, or the UKF's that were subtracted (None without).
    bias: np.ndarray | None = None


class BearingMHE:
    """The bearing MHE driven by the UKF's cage phases and gauge offsets (module docstring).

    ``ukf``: the :class:`BearingUKF` whose measurement model and noise settings are used.
    """

    def __init__(self, ukf, config: BearingMHEConfig = BearingMHEConfig()):
        self.ukf = ukf
        self.config = cfg = config
        self.fast = ukf.fast
        uc = ukf.config
        self.n_g = G = ukf.n_gauges
        self.n_rows = ukf.n_rows
        self.n_u = 5 + self.fast.n_coords
        q = np.asarray(cfg.q_loads if cfg.q_loads is not None else uc.q_loads, float)
        #: Gauge offsets as states (x = [F, b]); else the UKF's offsets are subtracted from the strains.
        self.bias_states = bool(cfg.bias_states)
        self.position_states = bool(cfg.position_states)
        if self.position_states and not (self.bias_states and ukf.fast.dz and cfg.model == "tangent"):
            raise ValueError("[mhe] position_states needs bias_states, model = 'tangent' and a strain model with "
                             "the axial derivative")
        self.n_x = nx = 5 + (G if self.bias_states else 0) + (G if self.position_states else 0)
        self._ib = slice(5, 5 + G)  # offsets
        self._iz = slice(5 + G, 5 + 2 * G)  # axial positions
        self._q_bias = float(uc.q_bias)
        self._sigma0_bias = float(uc.sigma0_bias)
        if self.bias_states:
            q = np.r_[q, np.full(G, self._q_bias)]
        if self.position_states:
            q = np.r_[q, np.full(G, 1e-14)]
        sn = uc.noise_rms if cfg.noise_rms is None else cfg.noise_rms
        sm = uc.model_error_rms if cfg.model_error_rms is None else cfg.model_error_rms
        self.R = (sn ** 2 + sm ** 2) * np.eye(G)
        self._r_diag = np.diag(self.R).copy()
        #: Gauge axial-position uncertainty 1σ [m] (the UKF's consider states): each sample's R gets
        #: (∂ε_g/∂z · σ_z)² on its diagonal (0 when the UKF has no position states).
        self._sigma_z0 = float(uc.sigma0_position)
        self._sigma_z = (self._sigma_z0 if (uc.position_states and ukf.fast.dz and not self.position_states)
                         else 0.0)
        lim = np.asarray(cfg.load_limit, float)
        lim = np.r_[lim, np.full(nx - 5, np.inf)]
        hub = None if not cfg.huber else float(cfg.huber)
        hub_p = None if not cfg.huber_process else float(cfg.huber_process)
        #: State scaling inside the NLP: x = D x_s with D = (1 kN ×3, 100 N m ×2, 1 µε per offset), so the
        #: whitened sensitivities of all states are O(1) (in SI the GN Hessian's diagonal spans 1e17 and
        #: Ipopt stops on tiny search directions).
        self._Q = np.diag(q)
        self._D = D = np.r_[1e3, 1e3, 1e3, 1e2, 1e2, np.full(G if self.bias_states else 0, 1e-6),
                            np.full(G if self.position_states else 0, 1e-4)]  # ... and 0.1 mm
        self.settings = MHESettings(
            Q=np.diag(q / D ** 2), R=self.R, process_noise="density", N=int(cfg.window), S=int(cfg.stride),
            solver=cfg.solver, huber=hub, huber_process=hub_p, lower=-lim / D, upper=lim / D, arrival=cfg.arrival, max_iter=int(cfg.max_iter),
            tol=float(cfg.tol), tol_pr=1e-8, min_step=1e-9, diagonal_weights=True,
            relin_tol=np.r_[np.full(5, 1e-3), np.full(G if self.bias_states else 0, 0.1),
                            np.full(G if self.position_states else 0, 0.01)])  # 1 N, 0.1 N m; 0.1 µε; 1 µm
        xs = ca.SX.sym("x", nx)
        x = ca.DM(D) * xs
        b_of = (lambda xx: xx[5:5 + G]) if self.bias_states else (lambda xx: 0)
        if cfg.model == "tangent":
            # p = [eps0 (G), E (G·5, column-major), F0 (5), cage (n_rows), u (n_u), S (n_u·5, row-major)]
            # ... dε/dz (G)]
            self.n_p = G + 5 * G + 5 + self.n_rows + self.n_u + 5 * self.n_u + G
            p = ca.SX.sym("p", self.n_p)
            E = ca.reshape(p[G:6 * G], G, 5)
            y = p[:G] + ca.mtimes(E, x[:5] - p[6 * G:6 * G + 5]) + b_of(x)
            if self.position_states:
                y = y + p[self.n_p - G:] * x[5 + G:5 + 2 * G]
            self.h = ca.Function("h_tangent", [xs, p], [y], ["x", "p"], ["y"])
            self._relin = self._relinearize
            self._h_jac = self._tangent_np
        else:
            from ._casadi_model import CasadiBearingModel

            # the implicit function to round-off: an inexact inner solve makes h noisy for the SQP
            self.cmodel = cm = CasadiBearingModel(self.fast, tol=min(float(cfg.inverse_tol), 1e-8))
            self.n_p = cm.n_geom + self.n_u
            xms = ca.MX.sym("x", nx)
            xm = ca.DM(D) * xms
            pm = ca.MX.sym("p", self.n_p)
            _, e = cm.inverse(xm[:5], pm[:cm.n_geom], pm[cm.n_geom:])
            e = e + b_of(xm)
            self.h = ca.Function("h_exact", [xms, pm], [e], ["x", "p"], ["y"])
            self._relin = None
            self._h_jac = None
        #: Relinearisation threshold per load [N, N m]: the tangent's error at this distance is about
        #: 0.002 µε, 0.1 % of the gauge noise (measured on rig-case-1: 0.0056 µε at 20 N / 2 N m,
        #: 0.10 µε at 100 N / 10 N m).
        self._relin_scale = np.asarray(cfg.relin_threshold, float)
        if cfg.solver != "gn-rti":  # the converging solvers relinearise every moved sample (exact fixed point)
            self._relin_scale = np.zeros(5)
        self.n_relin = 0
        self.n_cycles = 0
        self.n_restarts = 0
        self.n_unconverged = 0
        self._last_ok = None
        self._lost = 0
        self.mhe: MHE | None = None
        self.n_updates = 0
        self.n_failed = 0
        self.ms: list[float] = []

    # ------------------------------------------------------------------------------------------ model
    def _tangent_params(self, F, cage, U):
        """Parameter rows (n, n_p) of the tangent model at loads F (n, 5); ``U`` (n, n_u) warm starts,
        overwritten with the solutions. Also returns (eps0, E, S) for the caller."""
        eps0, E, S, ok, dz = tangent_batch(self.fast, F, cage, U, tol=self.config.inverse_tol)
        n = F.shape[0]
        self._last_ok = ok
        self.n_unconverged += int((~ok).sum())
        P = np.hstack([eps0, E.transpose(0, 2, 1).reshape(n, -1), F, cage, U, S.reshape(n, -1), dz])
        return P, eps0, E, S, dz

    def _tangent_np(self, x, p):
        """h and its Jacobian of the tangent model in NumPy (the arrival EKF's per-sample evaluation)."""
        G = self.n_g
        E = p[G:6 * G].reshape(5, G).T
        x = self._D * x
        y = p[:G] + E @ (x[:5] - p[6 * G:6 * G + 5])
        dz = p[self.n_p - G:]
        y = y + self._offset(x, dz)
        return y, self._H(E, dz) * self._D

    def _offset(self, x, dz):
        """Strain of the gauge-error states of ``x`` (..., n_x) [m/m]: offsets plus dε/dz · z."""
        if not self.bias_states:
            return 0.0
        o = x[..., self._ib]
        if self.position_states:
            o = o + dz * x[..., self._iz]
        return o

    def _H(self, E, dz):
        """Jacobian (..., G, n_x) of the strains in the physical state: [E, I, diag(dε/dz)]."""
        G = self.n_g
        parts = [E]
        if self.bias_states:
            parts.append(np.broadcast_to(np.eye(G), E.shape[:-2] + (G, G)))
        if self.position_states:
            parts.append(dz[..., :, None] * np.eye(G))
        return np.concatenate(parts, axis=-1) if len(parts) > 1 else E

    def _relinearize(self, X, Pk):
        """Tangents at the window guesses ``X``; a sample whose guess is within ``relin_threshold`` of its
        current linearisation point (and has one) keeps it."""
        G, nr, nu = self.n_g, self.n_rows, self.n_u
        o = 6 * G + 5
        out = Pk.copy()
        X = X[:, :5] * self._D[:5]
        dF = X - Pk[:, 6 * G:o]
        todo = np.flatnonzero(np.any(np.abs(dF) > self._relin_scale, axis=1))
        if todo.size:
            cage = np.ascontiguousarray(Pk[todo, o:o + nr])
            # Newton from the first-order prediction u0 + S ΔF (S = ∂u/∂F at the old point)
            S = Pk[todo, o + nr + nu:o + nr + nu + 5 * nu].reshape(-1, nu, 5)
            U = np.ascontiguousarray(Pk[todo, o + nr:o + nr + nu] + np.einsum("kij,kj->ki", S, dF[todo]))
            new = self._tangent_params(np.ascontiguousarray(X[todo]), cage, U)[0]
            ok = self._last_ok  # an inverse that did not converge keeps the sample's old linearisation
            out[todo[ok]] = new[ok]
            self.n_relin += int(todo.size)
        return out

    # ------------------------------------------------------------------------------------------ running
    def start(self, F0, P0, b0=None, sigma_b0=None, z0=None, sigma_z0=None):
        """(Re)start at loads ``F0`` (5,) with covariance ``P0`` (5, 5) (one step before the next sample) and,
        with bias states, gauge offsets ``b0`` (G,) [m/m] with 1σ ``sigma_b0`` (default ``[ukf] sigma0_bias``)."""
        x0 = np.asarray(F0, float)
        P0 = np.asarray(P0, float)
        if self.bias_states:
            G = self.n_g
            b0 = np.zeros(G) if b0 is None else np.asarray(b0, float)
            sb = np.full(G, self._sigma0_bias) if sigma_b0 is None else np.broadcast_to(sigma_b0, (G,))
            x0 = np.r_[x0, b0]
            Pf = np.zeros((self.n_x, self.n_x))
            Pf[:5, :5] = P0
            Pf[self._ib, self._ib] = np.diag(np.asarray(sb, float) ** 2)
            if self.position_states:
                x0 = np.r_[x0, np.zeros(G) if z0 is None else np.asarray(z0, float)]
                sz = np.full(G, self._sigma_z0) if sigma_z0 is None else np.broadcast_to(sigma_z0, (G,))
                Pf[self._iz, self._iz] = np.diag(np.asarray(sz, float) ** 2)
            P0 = Pf
        D = self._D
        self._lost = 0
        if self.mhe is not None:
            self.n_cycles += self.mhe.n_relin_cycles
        self.mhe = MHE(self.h, self.settings, x0 / D, P0 / np.outer(D, D), relinearize=self._relin,
                       h_jac=self._h_jac)
        self._F_prev = x0.copy()
        self._P_prev = P0.copy()
        self._U_prev = None

    def positions(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The gauge-position states' estimate and 1σ (G,) [m] after the last sample, or None without them
        (constants of the mounting: a restart keeps them)."""
        if not self.position_states or getattr(self, "_F_prev", None) is None:
            return None
        return self._F_prev[self._iz].copy(), np.sqrt(np.maximum(np.diag(self._P_prev)[self._iz], 0.0))

    def run(self, y, mask, cage, delta_guess, dt, bias=None, fallback=None) -> MHEChunkResult:
        """Process n samples: strains ``y`` (n, G) [m/m] (NaN or ``mask`` False: masked), per-row cage phases
        ``cage`` (n, n_rows) [rad], a displacement guess ``delta_guess`` (n, 5) (the UKF's; starts the
        inverse), intervals ``dt`` (n,) [s] and the UKF's gauge offsets ``bias`` (n, G) [m/m] (subtracted from y
        without offset states; unused with them).

        ``fallback`` = (loads (n, 5), sigma_loads (n, 5)) of the UKF alongside: when the MHE is lost (the
        a-priori NIS per gauge of ``lost_nis`` or more over ``lost_segments`` consecutive strides, e.g. a
        load reversal the single Gauss–Newton step cannot follow, with the Huber loss treating the whole
        disagreement as outliers), it restarts from the UKF's loads at the next sample, keeping its own offsets and
        positions (counted in ``lost_restarts``)."""
        if self.mhe is None:
            raise RuntimeError("BearingMHE.run before start()")
        y = np.asarray(y, float)
        n, G = y.shape
        b = np.zeros((n, G)) if (bias is None or self.bias_states) else np.asarray(bias, float)
        ym = y - b
        mk = np.asarray(mask, bool) & np.isfinite(ym)
        cage = np.ascontiguousarray(np.asarray(cage, float))
        U = np.zeros((n, self.n_u))
        U[:, :5] = delta_guess
        nx = self.n_x
        out_F = np.empty((n, nx))
        out_P = np.empty((n, nx, nx))
        prior_F = np.empty((n, nx))
        prior_P = np.empty((n, nx, nx))
        solved = np.zeros(n, bool)
        failed = np.zeros(n, bool)
        ms = np.zeros(n)
        Fp, Pp = self._F_prev, self._P_prev
        Qd = self._Q  # physical units (the NLP's Q is scaled)
        tangent = self.config.model == "tangent"
        eps_p = np.empty((n, G))
        dz_p = np.empty((n, G))
        U_p = np.empty((n, self.n_u))
        E_p = np.empty((n, G, 5))
        S5 = np.empty((n, 5, 5))
        delta = np.empty((n, 5))
        solved_k = []
        DD = np.outer(self._D, self._D)
        R_used = np.empty((n, G))
        Uk = self._U_prev if self._U_prev is not None else U[:1].copy()
        S_ = self.settings.S
        k = 0
        while k < n:
            # a segment of samples sharing the prior (the output of the last solve): up to and including the
            # next sample that is solved (sample index t solves when t % S == 0)
            t_next = self.mhe.t + 1
            k_end = min(n, k + 1 + (-t_next) % S_)
            seg = slice(k, k_end)
            m_ = k_end - k
            prior_F[seg] = Fp
            prior_P[seg] = Pp[None] + Qd[None] * np.cumsum(dt[seg])[:, None, None]
            # the exact tangent at the prior: the NIS, the predicted strain, δ between solves and (tangent
            # model) each sample's first linearisation point; warm start: the last solution
            u0 = np.repeat(Uk, m_, axis=0)
            pk, e0, Ek, Sk, dzk = self._tangent_params(np.repeat(Fp[None, :5], m_, axis=0), cage[seg], u0)
            Rk = self._r_diag[None, :] + (dzk * self._sigma_z) ** 2  # gauge-position consider term
            Uk = u0[-1:].copy()
            eps_p[seg], E_p[seg], S5[seg], delta[seg], dz_p[seg] = e0, Ek, Sk[:, :5, :], u0[:, :5], dzk
            U_p[seg] = u0
            for i in range(m_):
                kk = k + i
                if tangent:
                    p = pk[i]
                else:
                    geom = self.cmodel.geometry(cage[kk:kk + 1])[0]
                    p = np.concatenate([geom, u0[i]])
                r = self.mhe.step(np.where(mk[kk], ym[kk], np.nan), p, mk[kk], float(dt[kk]), R=Rk[i])
                R_used[kk] = Rk[i]
                out_F[kk], out_P[kk] = self._D * r.x, r.P * DD
                solved[kk], failed[kk], ms[kk] = r.solved, r.failed, r.ms
                if r.solved:
                    self.n_updates += 1
                    self.ms.append(r.ms)
                    solved_k.append(kk)
                self.n_failed += int(r.failed)
            Fp, Pp = out_F[k_end - 1].copy(), out_P[k_end - 1].copy()
            # lost detector: the segment's a-priori NIS per gauge (the prior is the segment's first row)
            if fallback is not None:
                Hs = self._H(Ek, dzk)
                pred = e0 + self._offset(prior_F[seg], dzk)
                rr = np.where(mk[seg], ym[seg] - pred, 0.0)
                Sd = np.einsum("kgi,kij,kgj->kg", Hs, prior_P[seg], Hs) + Rk
                nd = mk[seg].sum()
                z2 = float((rr ** 2 / Sd).sum() / max(nd, 1))
                self._lost = self._lost + 1 if z2 > self.config.lost_nis else 0
                if self._lost >= self.config.lost_segments and k_end < n:
                    Fl, sl = fallback[0][k_end - 1], fallback[1][k_end - 1]
                    sd_ = np.sqrt(np.maximum(np.diag(Pp), 0.0))
                    kw = {}
                    if self.bias_states:  # the MHE's own offsets and 1σ (measured on steps: restarting from the
                        # UKF's offsets instead gave Fx RMSE 411 against 247 N, Mx 67 against 46 N m)
                        kw.update(b0=Fp[self._ib], sigma_b0=sd_[self._ib])
                    if self.position_states:
                        kw.update(z0=Fp[self._iz], sigma_z0=sd_[self._iz])
                    self.start(Fl, np.diag(np.maximum(sl, 1.0) ** 2), **kw)
                    self.n_restarts += 1
                    self._lost = 0
                    Fp, Pp = self._F_prev, self._P_prev
                    Uk = u0[-1:].copy()
            k = k_end
        self._F_prev, self._P_prev, self._U_prev = Fp.copy(), Pp.copy(), Uk
        # δ at the output loads: between solves the output equals the prior; the solved samples need their own
        ks = np.asarray(solved_k, dtype=int)
        if ks.size:
            Us = U_p[ks].copy()  # warm start: the prior's solution (δ and the modal coordinates)
            _, _, S_s, _, _ = tangent_batch(self.fast, np.ascontiguousarray(out_F[ks, :5]), cage[ks], Us,
                                            tol=self.config.inverse_tol)
            delta[ks] = Us[:, :5]
            S5[ks] = S_s[:, :5, :]
        P_delta = np.einsum("kij,kjl,kml->kim", S5, out_P[:, :5, :5], S5)
        nis = np.full(n, np.nan)
        dof = mk.sum(1)
        for k in range(n):
            idx = mk[k]
            if not idx.any():
                continue
            Hk = self._H(E_p[k], dz_p[k])[idx]
            Sk = Hk @ prior_P[k] @ Hk.T + np.diag(R_used[k, idx])
            pred = eps_p[k] + self._offset(prior_F[k], dz_p[k])
            r_ = ym[k, idx] - pred[idx]
            nis[k] = float(r_ @ np.linalg.solve(Sk, r_))
        bias_out = out_F[:, self._ib].copy() if self.bias_states else (None if bias is None else b)
        pred_b = self._offset(prior_F, dz_p) if self.bias_states else b
        return MHEChunkResult(np.ascontiguousarray(out_F[:, :5]), np.ascontiguousarray(out_P[:, :5, :5]), delta,
                              P_delta, eps_p + pred_b, nis, dof, solved, failed, ms, bias_out)

    def summary(self) -> dict:
        ms = np.asarray(self.ms) if self.ms else np.array([np.nan])
        cyc = self.n_cycles + (self.mhe.n_relin_cycles if self.mhe is not None else 0)
        return {"updates": int(self.n_updates), "failed_updates": int(self.n_failed), "relin_cycles": int(cyc),
                "unconverged_inverse": int(self.n_unconverged),
                "lost_restarts": int(self.n_restarts),
                "ms_per_update": float(np.median(ms)), "ms_per_update_p99": float(np.percentile(ms, 99)),
                "ms_per_update_mean": float(np.mean(ms))}
