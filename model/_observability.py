"""Observability of the bearing loads from the gauge strains: Fisher information and Cramér–Rao bounds.

For a gauge layout, a load F and a speed, the strains of one ball-pass period (cage phases θ_k,
k = 1 … n, spread uniformly over the ball spacing 2π/Z) carry the Fisher information about the
inner-ring displacement δ_D (eq. 6)

    I_δ = Σ_k J_kᵀ R⁻¹ J_k,      J_k = ∂h/∂δ_D (δ_k, θ_k),     R = σ² I   (white gauge noise σ)

and, since locally dF = K_k dδ with the bearing stiffness K_k = ∂F/∂δ_D of the flexible model
(eqs. 9, 13–19) at the same phase, about the loads

    I_F = Σ_k K_k⁻ᵀ J_kᵀ R⁻¹ J_k K_k⁻¹        (= K⁻ᵀ I_δ K⁻¹ when K does not change with the phase).

δ_k is the displacement that carries F at phase θ_k (the load is held, so δ moves slightly with the
balls: at the paper's rig case 1 by < 0.3 µm and up to 12 µrad of tilt over a period, K_k by 4 %
in the Frobenius norm). The Cramér–Rao bound of
an unbiased estimator of load i from that period is sqrt((I_F⁻¹)_ii); from T seconds of data at the
sample rate f_s it is that times sqrt(n / (f_s T)) (the information adds over independent samples, and
the ball configuration repeats every period).

Scaling (the rank and the condition number depend on it, the Cramér–Rao bound does not):

* I_δ is in the units ``DELTA_UNITS``: µm for δx, δy, δz and µrad for γx, γy, with σ in µε, so an entry
  is 1/µm², 1/(µm µrad) or 1/µrad² per period. A tilt of 1 µrad moves a ball by only R_i ≈ 33 mm ×
  1 µrad = 0.033 µm, so in these units the tilt directions carry ≈ 1e-3 of the information of the
  translations per unit before any physics: the condition numbers below are large for every layout;
  compare them between layouts. ``units=PITCH_UNITS`` (tilt in µm at the inner pitch radius) removes
  that factor.
* I_F is in N and N m (``LOAD_UNITS``).

Rank tolerance: a singular value s_j of I_δ counts when s_j > rtol · s_max, rtol = 1e-6 by default. The
square roots are the sensitivities (µε per unit of δ), so 1e-6 on I is 1e-3 on the sensitivity: a
direction below it is observed more than 1000 × worse per unit than the best one, about the accuracy
of the reduced measurement model itself (cubic interpolation of the FE influence functions 2e-3 of the
peak, ring truncated at M = 6), and far above the numerical floor of the central-difference Jacobian
(step 1e-8 m, flexible-state tolerance 1e-9: relative errors ≲ 1e-8 on I).

Pure NumPy; the measurement model is any object with ``jacobian(delta, cage_angle)`` (and ``balls``,
``ring`` for :func:`observability`), e.g. :class:`flexbearing.model._measurement.StrainMeasurement`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ._bearing import BallSet
from ._ring import RingModel

#: Scaled units of δ_D = (δx, δy, δz, γx, γy): µm and µrad [m, m, m, rad, rad per unit].
DELTA_UNITS = np.array([1e-6, 1e-6, 1e-6, 1e-6, 1e-6])
#: Scaled units of the loads (Fx, Fy, Fz, Mx, My): N and N m.
LOAD_UNITS = np.array([1.0, 1.0, 1.0, 1.0, 1.0])
#: Default gauge noise σ per sample [m/m] (1 µε).
DEFAULT_NOISE = 1e-6
#: Default relative tolerance on the singular values of I_δ (module docstring).
DEFAULT_RTOL = 1e-6
#: Sample rate of the paper's experiment [Hz].
SAMPLE_RATE = 2000.0
#: Eigenvalues of I_F below this fraction of the largest are treated as zero information (numerical floor).
_NULL_RTOL = 1e-14


def pitch_units(balls: BallSet) -> np.ndarray:
    """Alternative δ_D scaling: µm, and tilts in µm at the mean inner pitch radius (1e-6 / R_i rad)."""
    r = float(np.mean(balls.R_i))
    return np.array([1e-6, 1e-6, 1e-6, 1e-6 / r, 1e-6 / r])


class Observability(NamedTuple):
    """Observability of δ_D and of the loads for one layout, load and speed (module docstring)."""

    #: (5, 5) Fisher information I_δ of one ball-pass period, in ``units`` (default 1/µm², 1/µrad², ...).
    fisher_delta: np.ndarray
    #: (5,) singular values of ``fisher_delta``, descending.
    singular_values: np.ndarray
    #: Relative tolerance of the rank [-].
    tolerance: float
    #: Number of singular values above ``tolerance`` × the largest.
    rank: int
    #: s_max / s_min of ``fisher_delta`` [-] (inf when s_min = 0).
    condition_number: float
    #: (5, 5) Fisher information I_F of one ball-pass period [1/N², 1/(N N m), 1/(N m)²].
    fisher_load: np.ndarray
    #: Condition number of ``fisher_load`` in N, N m [-].
    condition_number_loads: float
    #: (5,) Cramér–Rao bound per load from one ball-pass period [N, N, N, N m, N m].
    crlb_period: np.ndarray
    #: (5,) Cramér–Rao bound per load from 1 s of data [N, N, N, N m, N m].
    crlb_1s: np.ndarray
    #: Samples (cage phases) in one ball-pass period [-].
    n_phases: int
    #: Sample rate [Hz].
    sample_rate: float
    #: Gauge noise σ [m/m].
    noise: float
    #: (5,) scaled units of δ_D used for ``fisher_delta`` [m, m, m, rad, rad].
    units: np.ndarray

    def crlb(self, duration: float) -> np.ndarray:
        """Cramér–Rao bound per load [N, N m] from ``duration`` seconds of data."""
        if not duration > 0:
            raise ValueError(f"duration {duration!r}: must be > 0 s")
        return self.crlb_period * math.sqrt(self.n_phases / (self.sample_rate * duration))


def phases_per_ball_pass(speed_rpm: float, cage_ratio: float, n_balls: int,
                         sample_rate: float = SAMPLE_RATE) -> int:
    """Samples at ``sample_rate`` that one ball pass covers: round(f_s · (2π/Z) / ω_cage), at least 1.

    At 1000 rpm, cage ratio 0.4238 and Z = 15: 9.44 ms, 19 samples at 2 kHz.
    """
    if not speed_rpm > 0:
        raise ValueError(f"speed {speed_rpm!r} rpm: must be > 0 (a standing bearing has no ball passes)")
    omega_cage = cage_ratio * speed_rpm * 2.0 * math.pi / 60.0
    period = (2.0 * math.pi / n_balls) / omega_cage
    return max(1, int(round(sample_rate * period)))


def cage_phases(n: int, n_balls: int) -> np.ndarray:
    """``n`` cage angles spread uniformly over one ball spacing: k · (2π/Z) / n, k = 0 … n−1 [rad]."""
    if n < 1:
        raise ValueError(f"n_phases {n}: need at least one phase")
    return np.arange(n) * (2.0 * np.pi / n_balls) / n


def fisher_information(jac, noise: float = DEFAULT_NOISE, units=DELTA_UNITS) -> np.ndarray:
    """Σ_k J_kᵀ R⁻¹ J_k, R = σ² I, for Jacobians ``jac`` (n_phases, n_gauges, n) [m/m per SI unit].

    ``units`` (n,) are the SI sizes of one scaled unit of the parameters: the result is per scaled unit².
    """
    J = np.asarray(jac, float) * np.asarray(units, float) / noise
    return np.einsum("kgi,kgj->ij", J, J)


def load_fisher(jac, stiffness, noise: float = DEFAULT_NOISE, units=LOAD_UNITS) -> np.ndarray:
    """Σ_k K_k⁻ᵀ J_kᵀ R⁻¹ J_k K_k⁻¹ for ``jac`` (n_phases, n_gauges, 5) and ``stiffness`` (n_phases or
    broadcast, 5, 5) = ∂F/∂δ_D [N/m, N, N m/rad, ...], per scaled load unit² (default N, N m)."""
    J = np.asarray(jac, float)
    K = np.broadcast_to(np.asarray(stiffness, float), J.shape[:-2] + (5, 5))
    # J K⁻¹ = (K⁻ᵀ Jᵀ)ᵀ: solve rather than invert
    A = np.swapaxes(np.linalg.solve(np.swapaxes(K, -1, -2), np.swapaxes(J, -1, -2)), -1, -2)
    return fisher_information(A, noise, units)


def spectrum(info, rtol: float = DEFAULT_RTOL) -> tuple[np.ndarray, int, float]:
    """Singular values (descending), rank at relative tolerance ``rtol`` and condition number of ``info``."""
    s = np.linalg.svd(np.asarray(info, float), compute_uv=False)
    rank = int(np.sum(s > rtol * s[0])) if s[0] > 0 else 0
    cond = float(s[0] / s[-1]) if s[-1] > 0 else math.inf
    return s, rank, cond


def crlb_from_fisher(info, units=LOAD_UNITS) -> np.ndarray:
    """sqrt(diag(I⁻¹)) in SI (``info`` per scaled unit²); inf for a parameter in a direction without information.

    Uses the eigen-decomposition, treating eigenvalues below 1e-14 of the largest as zero (numerical floor;
    the rank tolerance of :func:`spectrum` is a separate, physical judgement).
    """
    info = np.asarray(info, float)
    lam, V = np.linalg.eigh(0.5 * (info + info.T))
    good = lam > _NULL_RTOL * max(lam[-1], 0.0)
    with np.errstate(divide="ignore"):
        var = (V[:, good] ** 2 / lam[good]).sum(axis=1)
    null = (V[:, ~good] ** 2).sum(axis=1) > 1e-12
    var[null] = np.inf
    return np.sqrt(var) * np.asarray(units, float)


def analyse_observability(jac, stiffness, *, noise: float = DEFAULT_NOISE, sample_rate: float = SAMPLE_RATE,
            rtol: float = DEFAULT_RTOL, units=DELTA_UNITS) -> Observability:
    """Observability from the Jacobians ``jac`` (n, n_gauges, 5) of one ball-pass period's n samples and
    the stiffness ``stiffness`` ((n,) or broadcast, 5, 5) at the same states."""
    J = np.asarray(jac, float)
    if J.ndim != 3 or J.shape[-1] != 5:
        raise ValueError(f"jac: expected (n_phases, n_gauges, 5), got {J.shape}")
    if not noise > 0:
        raise ValueError(f"noise {noise!r}: must be > 0")
    n = J.shape[0]
    I_d = fisher_information(J, noise, units)
    s, rank, cond = spectrum(I_d, rtol)
    I_F = load_fisher(J, stiffness, noise, LOAD_UNITS)
    cond_F = spectrum(I_F, rtol)[2]
    c_period = crlb_from_fisher(I_F, LOAD_UNITS)
    c_1s = c_period * math.sqrt(n / sample_rate)
    return Observability(I_d, s, float(rtol), rank, cond, I_F, cond_F, c_period, c_1s, int(n),
                         float(sample_rate), float(noise), np.asarray(units, float))


def _row_cage(balls: BallSet, theta) -> np.ndarray:
    """Cage angles as (n, n_rows) for multi-row bearings: a bare (n,) with n = n_rows would be read
    as one angle per row by ``_rigid.kinematics``."""
    n_rows = len(balls.offsets) - 1
    theta = np.asarray(theta, float)
    return np.repeat(theta[:, None], n_rows, axis=1) if n_rows > 1 else theta


def observability(measurement, loads, *, speed_rpm: float = 1000.0, n_phases: int | None = None,
                  noise: float = DEFAULT_NOISE, sample_rate: float = SAMPLE_RATE,
                  rtol: float = DEFAULT_RTOL, units=DELTA_UNITS) -> Observability:
    """Observability of the loads ``loads`` (5,) [N, N m] for a measurement model at a speed.

    ``measurement`` has ``balls`` (BallSet), ``ring`` (RingModel; M = 0 rigid) and
    ``jacobian(delta (n, 5), cage_angle) -> (n, n_gauges, 5)``. The n phases are the samples that one
    ball pass covers at ``speed_rpm`` and ``sample_rate`` (cage ratio from the loaded contact angles at
    the first phase), or ``n_phases`` if given. δ_k and K_k are solved per phase with the flexible model.
    """
    from ._flexible import flexible_stiffness, solve_flexible
    from ._kinematics import loaded_cage_ratio

    balls: BallSet = measurement.balls
    ring: RingModel = measurement.ring
    F = np.asarray(loads, float)
    if F.shape != (5,):
        raise ValueError(f"loads: expected (5,) [N, N m], got {F.shape}")
    n_balls = {r.n_balls for r in balls.bearing.rows}
    if len(n_balls) != 1:
        raise ValueError(f"rows with different ball counts {sorted(n_balls)}: no common ball-pass period")
    Z = n_balls.pop()
    if n_phases is None:
        sol0, fs0 = solve_flexible(balls, ring, F)
        ratio = float(np.mean(loaded_cage_ratio(balls, fs0.state)))
        n_phases = phases_per_ball_pass(speed_rpm, ratio, Z, sample_rate)
    theta = cage_phases(int(n_phases), Z)
    cage = _row_cage(balls, theta)
    sol, _ = solve_flexible(balls, ring, np.broadcast_to(F, (int(n_phases), 5)), cage)
    delta = sol.displacement
    _, K = flexible_stiffness(balls, ring, delta, cage)
    J = measurement.jacobian(delta, theta)  # (n,) cage angles: one angle for all rows
    return analyse_observability(J, K, noise=noise, sample_rate=sample_rate, rtol=rtol, units=units)


#: Amplitude of the sign test for a load that is zero at the operating point [N, N, N, N m, N m].
DEFAULT_SIGN_AMPLITUDE = np.array([2000.0, 2000.0, 2000.0, 500.0, 500.0])
#: χ² distance at which two hypotheses count as told apart (5σ) [-].
SIGN_CHI2 = 25.0


class SignSeparation(NamedTuple):
    """How well the strains tell a load's sign (:func:`sign_separation`); per load (Fx … My)."""

    #: Amplitude a_j of the test: F_j = +a_j against F_j = −a_j, the other loads as given [N, N m].
    amplitude: np.ndarray
    #: rms over the gauges and samples of h(+a_j) − h(−a_j) [m/m].
    raw_rms: np.ndarray
    #: The same after the least-squares adjustment of the other four loads (linearised at −a_j) and of one
    #: offset per gauge: what no nearby state of the filter can explain [m/m].
    residual_rms: np.ndarray
    #: rms of h(+a_j) − h(F with F_j = 0): the size of the load's own signal, for scale [m/m].
    change_rms: np.ndarray
    #: Samples of white noise σ = ``noise`` after which the residual reaches a χ² distance of ``chi2``
    #: (all gauges together) [-]; inf where the residual is 0.
    samples_to_separate: np.ndarray
    n_gauges: int
    n_samples: int
    #: Relative phases of the rows' cages used, as fractions of the ball spacing [-].
    row_offsets: tuple
    noise: float
    sample_rate: float
    chi2: float

    @property
    def time_to_separate(self) -> np.ndarray:
        """:attr:`samples_to_separate` at :attr:`sample_rate` [s]."""
        return self.samples_to_separate / self.sample_rate


def sign_separation(measurement, loads, amplitudes=None, *, speed_rpm: float = 1000.0,
                    n_phases: int | None = None, row_offsets=(0.0, 0.25, 0.5, 0.75),
                    noise: float = DEFAULT_NOISE, sample_rate: float = SAMPLE_RATE,
                    chi2: float = SIGN_CHI2) -> SignSeparation:
    """Sign test of each load: the strains of F_j = +a_j against F_j = −a_j (the other loads as in ``loads``).

    Two readings, both per load:

    * ``raw_rms / change_rms``, how even the response is: a tilting moment bends the ring much the same way
      either sign (the loaded side moves with the sign, the gauges mostly see the size). Where it is small,
      the gradient of the strains in that load is small near zero, and a filter (a local method) passing
      through zero on a load step can move into the mirror basin.
    * ``residual_rms`` against the noise and the model error, how visible the mirror is: the difference of
      the two hypotheses' strains after the least-squares adjustment of what a filter adjusts locally, the
      other four loads (linearised at −a_j, central differences with steps 1e-3 a) and one offset per gauge;
      the load itself is held at −a_j. A large residual means the wrong sign does not fit (the filter's NIS
      rises and the UKF's ambiguity watch fires); a residual of the order of the model error means the
      mirror fits nearly as well and the filter may stay there. Only single-load reversals are tested
      (the watch also tests joint ones, such as (Fz, My)).

    The strains are taken over one ball pass (``n_phases`` samples, or those of ``speed_rpm`` at
    ``sample_rate``) at each relative phase of the rows' cages in ``row_offsets`` (fractions of the ball
    spacing; the cages of a real bearing drift against each other; one phase for a one-row bearing).
    ``amplitudes`` (5,) default to |F_j|, or :data:`DEFAULT_SIGN_AMPLITUDE` where F_j = 0. The flexible
    model (eqs. 9, 13–19) is solved for δ_D at every sample, the strain by eq. (6)'s measurement model.
    """
    from ._flexible import solve_flexible
    from ._kinematics import loaded_cage_ratio

    balls: BallSet = measurement.balls
    ring: RingModel = measurement.ring
    F = np.asarray(loads, float)
    if F.shape != (5,):
        raise ValueError(f"loads: expected (5,) [N, N m], got {F.shape}")
    if amplitudes is None:
        amp = np.where(np.abs(F) > 0, np.abs(F), DEFAULT_SIGN_AMPLITUDE)
    else:
        amp = np.asarray(amplitudes, float)
        if amp.shape != (5,) or not np.all(amp > 0):
            raise ValueError(f"amplitudes: expected 5 values > 0 [N, N m], got {amp}")
    for name, v in (("noise", noise), ("sample_rate", sample_rate), ("chi2", chi2)):
        if not v > 0:
            raise ValueError(f"{name} must be > 0, got {v}")
    if n_phases is not None and not int(n_phases) >= 1:
        raise ValueError(f"n_phases must be >= 1, got {n_phases}")
    row_offsets = tuple(float(o) for o in row_offsets)
    if not row_offsets:
        raise ValueError("row_offsets: need at least one relative phase")
    n_balls = {r.n_balls for r in balls.bearing.rows}
    if len(n_balls) != 1:
        raise ValueError(f"rows with different ball counts {sorted(n_balls)}: no common ball-pass period")
    Z = n_balls.pop()
    n_rows = len(balls.bearing.rows)
    if n_phases is None:
        _, fs0 = solve_flexible(balls, ring, F)
        n_phases = phases_per_ball_pass(speed_rpm, float(np.mean(loaded_cage_ratio(balls, fs0.state))), Z,
                                        sample_rate)
    theta = cage_phases(int(n_phases), Z)
    if n_rows == 1:
        row_offsets = (0.0,)  # nothing to shift against
    offs = np.asarray(row_offsets, float) * 2 * math.pi / Z
    cage = np.concatenate([theta[:, None] + offs[i] * np.arange(n_rows)[None, :] for i in range(offs.size)])
    if n_rows == 1:
        cage = cage[:, 0]
    n = cage.shape[0]

    def h(Fv):
        """Strains (H, n, G) of the load vectors Fv (H, 5) at every sample."""
        Fb = np.repeat(Fv, n, axis=0)
        cb = np.tile(cage, (Fv.shape[0],) + (1,) * (cage.ndim - 1))
        sol, _ = solve_flexible(balls, ring, Fb, cb)
        return measurement.h(sol.displacement, cb).reshape(Fv.shape[0], n, -1)

    G = measurement.n_gauges
    offsets = np.tile(np.eye(G), (n, 1))  # (n G, G): one offset per gauge, the same at every sample
    raw, res, chg = np.zeros(5), np.zeros(5), np.zeros(5)
    for j in range(5):
        Fp, Fm, F0 = F.copy(), F.copy(), F.copy()
        Fp[j], Fm[j], F0[j] = amp[j], -amp[j], 0.0
        others = [l for l in range(5) if l != j]
        step = 1e-3 * amp[others]
        probes = [Fp, Fm, F0]
        for l, d in zip(others, step):
            for sgn in (1.0, -1.0):
                q = Fm.copy()
                q[l] += sgn * d
                probes.append(q)
        y = h(np.array(probes))
        r = (y[0] - y[1]).ravel()
        cols = [((y[3 + 2 * i] - y[4 + 2 * i]) / (2 * d)).ravel() for i, d in enumerate(step)]
        A = np.column_stack(cols + [offsets])
        coef, *_ = np.linalg.lstsq(A, r, rcond=None)
        raw[j] = math.sqrt(float(np.mean(r * r)))
        res[j] = math.sqrt(float(np.mean((r - A @ coef) ** 2)))
        chg[j] = math.sqrt(float(np.mean((y[0] - y[2]) ** 2)))
    with np.errstate(divide="ignore"):
        samples = np.where(res > 0, chi2 * noise**2 / (G * np.maximum(res, 1e-300) ** 2), np.inf)
    return SignSeparation(amp, raw, res, chg, samples, G, n, row_offsets, float(noise), float(sample_rate),
                          float(chi2))


__all__ = [
    "DEFAULT_NOISE", "DEFAULT_RTOL", "DEFAULT_SIGN_AMPLITUDE", "DELTA_UNITS", "LOAD_UNITS", "Observability",
    "SAMPLE_RATE", "SIGN_CHI2", "SignSeparation", "analyse_observability", "cage_phases", "crlb_from_fisher",
    "fisher_information", "load_fisher", "observability", "phases_per_ball_pass", "pitch_units",
    "sign_separation", "spectrum",
]
