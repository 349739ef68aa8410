"""The replay loop: a strain log streamed through an estimator, estimates written, accuracy scored.

One pass over the log in blocks (``StrainLog.iter_blocks``, bounded memory):

1. **Acquisition** (:meth:`BearingUKF.acquire`) on the first ``acquire_s`` of strain: the cage phases of
   both rows and the displacement by batch least squares over a grid of phase hypotheses. Repeated after
   a data gap longer than ``reacquire_gap_s`` and after ``reacquire_gated`` consecutive samples rejected
   by the NIS gate (filter lost; logged, counted in the summary).
2. **Filtering** block by block; the shaft speed of the log drives the cage phases (a missing shaft
   sample holds the last speed, or ``speed_rpm`` from the config if the log has none).
3. **Outputs**: each block's estimates go to the callbacks (MCAP, CSV writers: written atomically).
4. **Accuracy** when the log has truth topics (simulated logs; the estimator never reads them): streamed
   statistics per load after the burn-in (``burn_in_revolutions`` cage revolutions at the first block's
   speed): RMSE, RMSE / std of the truth, bias, max error, 2σ coverage; ANEES of the five loads (the
   load states against ``/truth/loads``; ``anees_delta``: of δ_D against ``/truth/displacement``, which on a
   reference-truth log belongs to a different model) and the average NIS.
"""

from __future__ import annotations

import hashlib
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from flexbearing.estimator._bearing_mhe import BearingMHEConfig
from flexbearing.estimator._bearing_ukf import BearingUKF, BearingUKFConfig
from flexbearing.estimator._calibration import GaugeCalibration
from flexbearing.model import ball_set, hbu3
from flexbearing.model._measurement import StrainMeasurement
from flexbearing.model._strain import StrainModel

from ._accuracy import FULL_SCALE, LOAD_NAMES
from ._estimates import EstimateChunk
from ._log import open_log

log = logging.getLogger("flexbearing.replay")

__all__ = ["ReplayConfig", "build_ukf", "replay", "load_replay_config"]


#: Default ``[replay] model_error_loads`` [N, N m]: the reduced model's load error on the calibration
#: program with the bearing's true calibration (``benchmarks/model_error_study.py``, seeds 21–23).
MODEL_ERROR_LOADS = (232.0, 54.0, 186.0, 0.0, 5.0)


@dataclass(frozen=True)
class ReplayConfig:
    """The replay's TOML config: ``[ukf]`` (:class:`BearingUKFConfig`), ``[mhe]`` (:class:`BearingMHEConfig`)
    and ``[replay]`` (this)."""

    #: UKF tuning.
    ukf: BearingUKFConfig = field(default_factory=BearingUKFConfig)
    #: MHE tuning (``--estimator mhe``; the UKF runs alongside with ``ukf``).
    mhe: BearingMHEConfig = field(default_factory=BearingMHEConfig)
    #: Ring compliance evaluation in the compiled model: ``"table"`` (4096-point periodic cubic, 1e-6
    #: relative) or ``"series"`` (exact Fourier series, slower).
    theta: str = "table"
    #: Read the log in recovery mode (skip damaged chunks, logged).
    recover: bool = False
    #: Gauge calibration of the instrumented bearing (``flexbearing calibrate``; ``[calibration]`` table or
    #: ``--calibration FILE``), applied to the estimator's bearing and strain model; None: nominal gauges.
    calibration: GaugeCalibration | None = None
    #: Where the calibration came from (file name), for the outputs' provenance.
    calibration_source: str = ""
    #: 1σ of the reduced model's own error in Fx, Fy, Fz [N], Mx, My [N m]: a systematic error (the same at
    #: the same load, it does not average out), added in quadrature to the reported load covariance of
    #: either estimator (outputs, 2σ coverage, NEES), not used by the filters. Default: measured by
    #: ``benchmarks/model_error_study.py`` (docs/estimation.md); 0 for a twin experiment, whose truth is
    #: the estimator's own model.
    model_error_loads: tuple[float, ...] = MODEL_ERROR_LOADS

    def __post_init__(self):
        v = tuple(float(a) for a in self.model_error_loads)
        if len(v) != 5 or not all(math.isfinite(a) and a >= 0 for a in v):
            raise ValueError(f"[replay] model_error_loads: expected 5 values >= 0 (Fx, Fy, Fz [N], Mx, My "
                             f"[N m]), got {list(self.model_error_loads)}")
        object.__setattr__(self, "model_error_loads", v)

    def model_error_cov(self) -> np.ndarray:
        """diag(model_error_loads²) (5, 5) [N², (N m)²]."""
        return np.diag(np.square(self.model_error_loads))


def load_replay_config(path: str | Path | None, shapes: int | None = None,
                       calibration: str | Path | None = None) -> ReplayConfig:
    """Config from a TOML file (tables ``[ukf]``, ``[mhe]``, ``[replay]``, optionally ``[calibration]``);
    unknown keys are errors. ``calibration``: a separate calibration file (``flexbearing calibrate
    --out``), which takes precedence over a ``[calibration]`` table of the config. With a calibration and
    no ``sigma0_position`` in ``[ukf]``, the gauge-position consider states get the calibration's
    posterior σ (:attr:`GaugeCalibration.position_sigma`) instead of the mounting tolerance."""
    from ._config import ConfigError, read_toml

    d = read_toml(path) if path is not None else {}
    bad = sorted(set(d) - {"ukf", "replay", "mhe", "calibration", "calibration_provenance"})
    if bad:
        raise ConfigError(f"{path}: unknown table(s) {bad}; known: [ukf], [replay], [mhe], [calibration]")
    try:
        ukf = BearingUKFConfig.from_dict(d.get("ukf", {}), where=f"{path}: [ukf]")
    except ValueError as e:
        raise ConfigError(str(e) if path is None or str(path) in str(e) else f"{path}: {e}") from None
    try:
        mhe = BearingMHEConfig.from_dict(d.get("mhe", {}), where=f"{path}: [mhe]")
    except ValueError as e:
        raise ConfigError(str(e) if path is None or str(path) in str(e) else f"{path}: {e}") from None
    if shapes is not None:
        ukf = ukf.replace(shapes=int(shapes))
    rp = dict(d.get("replay", {}))
    known = {"theta", "recover", "model_error_loads"}
    if set(rp) - known:
        raise ConfigError(f"{path}: [replay]: unknown key(s) {sorted(set(rp) - known)}; known: {sorted(known)}")
    if rp.get("theta", "table") not in ("table", "series"):
        raise ConfigError(f"{path}: [replay] theta must be 'table' or 'series', got {rp['theta']!r}")
    if "model_error_loads" in rp:
        v = rp["model_error_loads"]
        if not isinstance(v, list) or not all(isinstance(a, (int, float)) and not isinstance(a, bool) for a in v):
            raise ConfigError(f"{path}: [replay] model_error_loads must be a list of 5 numbers (Fx, Fy, Fz [N], "
                              f"Mx, My [N m]), got {v!r}")
        try:
            ReplayConfig(model_error_loads=tuple(v))
        except ValueError as e:
            raise ConfigError(f"{path}: {e}") from None
        rp["model_error_loads"] = tuple(float(a) for a in v)
    from ._calibrate import calibration_from_table, read_calibration

    cal, source = None, ""
    if calibration is not None:
        cal, source = read_calibration(calibration), str(calibration)
    elif "calibration" in d:
        cal, source = calibration_from_table(d["calibration"], path), str(path)
    if cal is not None and "sigma0_position" not in d.get("ukf", {}):
        ukf = ukf.replace(sigma0_position=cal.position_sigma)
    if cal is not None and cal.shapes and cal.shapes != ukf.shapes:
        log.warning("%s: the calibration was fitted with M = %d ring shapes, the replay uses M = %d; "
                    "refit it with the same [ukf] shapes", source, cal.shapes, ukf.shapes)
    return ReplayConfig(ukf=ukf, mhe=mhe, calibration=cal, calibration_source=source, **rp)


def default_strain_model() -> StrainModel:
    """The estimator's strain observation model of the built-in gauge layout (direction-resolved, from the
    built-in FE study; computed once, then cached)."""
    from . import _truth

    return _truth.estimator_strain_model()


def build_ukf(config: ReplayConfig = ReplayConfig()) -> BearingUKF:
    """The bearing UKF of the built-in HBU3 with the shipped ring model truncated to ``config.ukf.shapes``."""
    from ._ringfile import default_ring_model

    M = config.ukf.shapes
    ring = default_ring_model()
    if M > ring.M:
        raise ValueError(f"--shapes {M}: the ring model has only M = {ring.M} shapes")
    ring = ring.truncated(M, config.ukf.harmonics)
    if M == 0:
        ring = ring.without_uniform()
    bearing, strain = hbu3(), default_strain_model()
    if config.calibration is not None:
        bearing, strain = config.calibration.apply(bearing, strain)
    meas = StrainMeasurement(ball_set(bearing), ring, strain)
    return BearingUKF(meas, config.ukf, theta=config.theta)


def file_sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


class _Truth:
    """Truth topics streamed alongside the estimates (matched by sample time)."""

    def __init__(self, lg, topic, names, period):
        self._it = lg.iter_topic(topic)
        self._names = names
        self._t = np.empty(0)
        self._v = np.empty((0, len(names)))
        self._half = 0.5 * period

    def at(self, t: np.ndarray) -> np.ndarray:
        """Truth at times t (n,), NaN where none within half a sample period."""
        while self._t.size == 0 or self._t[-1] < t[-1] - self._half:
            try:
                b = next(self._it)
            except StopIteration:
                break
            self._t = np.r_[self._t, b.t]
            self._v = np.vstack([self._v, np.column_stack([b.data[k] for k in self._names])])
        out = np.full((t.size, len(self._names)), np.nan)
        if self._t.size:
            j = np.clip(np.searchsorted(self._t, t), 0, self._t.size - 1)
            j0 = np.clip(j - 1, 0, self._t.size - 1)
            jj = np.where(np.abs(self._t[j0] - t) < np.abs(self._t[j] - t), j0, j)
            ok = np.abs(self._t[jj] - t) <= self._half
            out[ok] = self._v[jj[ok]]
            keep = self._t >= t[-1] - self._half
            self._t, self._v = self._t[keep], self._v[keep]
        return out


class _Acc:
    """Streaming accuracy statistics of the five loads (after the burn-in)."""

    def __init__(self):
        self.n = np.zeros(5)
        self.s = np.zeros(5)
        self.ss = np.zeros(5)
        self.mx = np.zeros(5)
        self.cov = np.zeros(5)
        self.ts = np.zeros(5)
        self.tss = np.zeros(5)
        self.tmin = np.full(5, np.inf)
        self.tmax = np.full(5, -np.inf)
        self.nees_sum = 0.0
        self.nees_n = 0
        self.nd_sum = 0.0
        self.nd_n = 0

    def add(self, est, sig, truth):
        ok = np.isfinite(truth) & np.isfinite(est)
        e = np.where(ok, est - truth, 0.0)
        tr = np.where(ok, truth, 0.0)
        self.n += ok.sum(0)
        self.s += e.sum(0)
        self.ss += (e * e).sum(0)
        self.mx = np.maximum(self.mx, np.abs(e).max(0, initial=0.0))
        self.cov += (ok & (np.abs(e) <= 2 * sig)).sum(0)
        self.ts += tr.sum(0)
        self.tss += (tr * tr).sum(0)
        self.tmin = np.minimum(self.tmin, np.where(ok, truth, np.inf).min(0, initial=np.inf))
        self.tmax = np.maximum(self.tmax, np.where(ok, truth, -np.inf).max(0, initial=-np.inf))

    @staticmethod
    def _nees(err, P):
        out = np.full(err.shape[0], np.nan)
        ok = np.all(np.isfinite(err), axis=1)
        if ok.any():
            e = err[ok]
            out[ok] = (e * np.linalg.solve(P[ok], e[..., None])[..., 0]).sum(-1)
        return out

    def add_nees(self, err, P):
        """NEES of the loads (5 states) per sample; accumulated; returned (n,) (NaN without truth)."""
        ne = self._nees(err, P)
        ok = np.isfinite(ne)
        self.nees_sum += float(ne[ok].sum())
        self.nees_n += int(ok.sum())
        return ne

    def add_nees_delta(self, err, P):
        ne = self._nees(err, P)
        ok = np.isfinite(ne)
        self.nd_sum += float(ne[ok].sum())
        self.nd_n += int(ok.sum())

    def result(self) -> dict:
        out = {}
        for i, name in enumerate(LOAD_NAMES):
            n = self.n[i]
            if n == 0:
                out[name] = {k: None for k in ("rmse", "nrmse", "bias", "max_abs", "coverage_2sigma")}
                continue
            rmse = math.sqrt(self.ss[i] / n)
            mean_t = self.ts[i] / n
            std_t = math.sqrt(max(self.tss[i] / n - mean_t**2, 0.0))
            rng = float(self.tmax[i] - self.tmin[i])
            out[name] = {"rmse": rmse, "nrmse": rmse / std_t if std_t > 1e-9 * FULL_SCALE[i] else None,
                         "bias": self.s[i] / n, "max_abs": float(self.mx[i]),
                         "coverage_2sigma": float(self.cov[i] / n), "truth_std": std_t, "truth_range": rng,
                         "varies": bool(rng > 0.05 * FULL_SCALE[i]), "n": int(n)}
        return out


def replay(path, config: ReplayConfig = ReplayConfig(), *, estimator: str = "ukf", ukf: BearingUKF | None = None,
           callbacks: tuple[Callable[[EstimateChunk], None], ...] = (), progress=None,
           t_end: float | None = None, record_nees: list | None = None,
           record_innovation: list | None = None) -> dict:
    """Replay the strain log ``path`` through the UKF; returns the summary (``--json`` of the CLI).

    ``callbacks`` receive every block's :class:`EstimateChunk`; ``progress(done_s, total_s)`` is called per
    block; ``t_end`` [s] stops early; ``record_nees`` (a list) receives (t, NEES of the loads) per block
    after the burn-in; ``record_innovation`` the normalised innovations (n, G) after the burn-in.
    """
    if estimator == "mhe":
        from ._replay_mhe import replay_mhe

        return replay_mhe(path, config, ukf=ukf, callbacks=callbacks, progress=progress, t_end=t_end,
                          record_nees=record_nees)
    if estimator != "ukf":
        raise ValueError(f"estimator must be 'ukf' or 'mhe', got {estimator!r}")
    path = Path(path)
    ukf = ukf or build_ukf(config)
    cfg = ukf.config
    lay = ukf.layout
    t_wall = time.perf_counter()
    Pm = config.model_error_cov()
    with open_log(path, recover=config.recover) as lg:
        info = lg.info()
        meta = lg.metadata
        if meta.n_gauges != ukf.n_gauges:
            raise ValueError(f"{path}: the log has {meta.n_gauges} gauges, the measurement model "
                             f"{ukf.n_gauges} (gauge layout of the built-in bearing)")
        period = 1.0 / meta.sample_rate_hz
        topics = {t.name for t in lg.topics}
        has_truth = "/truth/loads" in topics
        truth_l = _Truth(lg, "/truth/loads", ("fx", "fy", "fz", "mx", "my"), period) if has_truth else None
        truth_d = (_Truth(lg, "/truth/displacement", ("dx", "dy", "dz", "gx", "gy"), period)
                   if "/truth/displacement" in topics else None)
        acc = _Acc()
        n_samples = 0
        t_filter = 0.0
        nis_sum = 0.0
        nis_dof = 0
        n_nis = 0
        n_gated = 0
        n_acq = 0
        gated_run = 0
        invalid_count = np.zeros(ukf.n_gauges, dtype=np.int64)
        rejected_count = np.zeros(ukf.n_gauges, dtype=np.int64)
        x = P = cw = None
        t_prev = None
        last_speed = None if cfg.speed_rpm is None else cfg.speed_rpm * 2 * math.pi / 60
        burn_end = None
        n_acq_win = max(8, int(round(max(cfg.acquire_s, cfg.refine_s) / period)))
        pending = []
        total_s = info.duration_s if hasattr(info, "duration_s") else None
        t0_first = None
        for blk in lg.iter_blocks(t_end=t_end):
            speed = np.where(blk.shaft_valid, blk.shaft_speed, np.nan)
            for i in range(speed.size):  # hold the last valid speed
                if math.isfinite(speed[i]):
                    last_speed = speed[i]
                elif last_speed is not None:
                    speed[i] = last_speed
            if not np.all(np.isfinite(speed)):
                raise ValueError(f"{path}: /shaft: no valid shaft speed at t = {blk.t[0]:.4f} s; set "
                                 f"[ukf] speed_rpm in the config to replay without a shaft encoder")
            if t0_first is None:
                t0_first = float(blk.t[0])
            if x is not None and blk.gap_before_s > cfg.reacquire_gap_s:
                log.warning("%s: %.3f s data gap before t = %.3f s: re-acquiring the cage phases", path,
                            blk.gap_before_s, blk.t[0])
                x = None
            pending.append((blk, speed))
            if x is None:
                if sum(b.t.size for b, _ in pending) < n_acq_win:
                    continue
                zs = np.concatenate([b.strain for b, _ in pending])[:n_acq_win]
                vs = np.concatenate([b.valid for b, _ in pending])[:n_acq_win]
                ws = np.concatenate([s for _, s in pending])[:n_acq_win]
                ts = np.concatenate([b.t for b, _ in pending])[:n_acq_win]
                dts = np.r_[period if t_prev is None else ts[0] - t_prev, np.diff(ts)]
                a = ukf.acquire(zs, vs, ws, dts)
                x, P, cw = ukf.initial(a.cage, a.loads, a.bias, a.delta)
                n_acq += 1
                if burn_end is None:
                    rev = 2 * math.pi / (float(np.mean(ukf.rho)) * max(abs(float(ws.mean())), 1e-6))
                    burn_end = t0_first + cfg.burn_in_revolutions * rev
                gated_run = 0
            todo, pending = pending, []
            for b, sp in todo:
                dt = np.r_[period if t_prev is None else b.t[0] - t_prev, np.diff(b.t)]
                t_prev = float(b.t[-1])
                tf = time.perf_counter()
                r = ukf.run_block(x, P, cw, b.strain, b.valid, sp, dt)
                t_filter += time.perf_counter() - tf
                n = b.t.size
                n_samples += n
                P_rep = r.P_loads + Pm  # the reported covariance: the filter's plus the model error
                sd = np.sqrt(np.maximum(np.einsum("kii->ki", P_rep), 0.0))
                invalid = ~b.valid | ~np.isfinite(b.strain)
                invalid_count += invalid.sum(0)
                rejected_count += r.rejected.sum(0)
                n_gated += int(r.gated.sum())
                okn = np.isfinite(r.nis) & (r.nis_dof > 0)
                nis_sum += float(r.nis[okn].sum())
                nis_dof += int(r.nis_dof[okn].sum())
                n_nis += int(okn.sum())
                chunk = EstimateChunk(
                    t=b.t, loads=r.loads, sigma_loads=sd, delta=r.delta,
                    sigma_delta=np.sqrt(np.maximum(np.einsum("kii->ki", r.P_delta), 0.0)),
                    cage=r.x[:, lay.cage], cage_rate=ukf.rho[None, :] * sp[:, None] * (1 + r.x[:, lay.ratio]),
                    nis=r.nis, nis_dof=r.nis_dof, gated=r.gated, used=r.used, invalid=invalid,
                    rejected=r.rejected,
                    bias=r.x[:, lay.i_bias:lay.i_bias + ukf.n_gauges] if lay.bias else None,
                    failed=np.zeros(n, dtype=bool),
                    strain=np.where(invalid, np.nan, b.strain))
                for cb in callbacks:
                    cb(chunk)
                if has_truth:
                    keep = b.t >= burn_end
                    tl = truth_l.at(b.t)
                    if keep.any():
                        acc.add(r.loads[keep], sd[keep], tl[keep])
                        ne = acc.add_nees(r.loads[keep] - tl[keep], P_rep[keep])
                        if record_nees is not None:
                            record_nees.append((b.t[keep], ne))
                if record_innovation is not None and burn_end is not None:
                    record_innovation.append(r.innov_norm[b.t >= burn_end])
                    if truth_d is not None and keep.any():
                        acc.add_nees_delta(r.delta[keep] - truth_d.at(b.t)[keep], r.P_delta[keep])
                # lost-filter detector: consecutive gated samples
                g = r.gated
                if g.all():
                    gated_run += n
                else:
                    gated_run = n - 1 - int(np.flatnonzero(~g)[-1])
                if gated_run >= cfg.reacquire_gated:
                    log.warning("%s: %d consecutive samples rejected by the NIS gate at t = %.3f s: "
                                "re-acquiring the cage phases", path, gated_run, b.t[-1])
                    x = None
                    break
            if progress is not None and total_s:
                progress(float(blk.t[-1] - (t0_first or 0.0)), float(total_s))
        if x is None and pending:
            log.warning("%s: log ended during acquisition: %d samples not estimated", path,
                        sum(b.t.size for b, _ in pending))
    wall = time.perf_counter() - t_wall
    dur = n_samples * period
    masked = {int(g): {"invalid_samples": int(invalid_count[g]), "rejected_samples": int(rejected_count[g])}
              for g in range(ukf.n_gauges) if invalid_count[g] or rejected_count[g]}
    out = {
        "log": str(path), "estimator": "ukf", "shapes": int(cfg.shapes), "n_samples": int(n_samples),
        "duration_s": dur, "burn_in_s": (burn_end - t0_first) if burn_end is not None else None,
        "wall_s": wall, "realtime_factor": dur / wall if wall > 0 else None,
        "us_per_sample": wall / n_samples * 1e6 if n_samples else None,
        "filter_us_per_sample": t_filter / n_samples * 1e6 if n_samples else None,
        "accuracy": acc.result() if has_truth else None,
        "anees": acc.nees_sum / acc.nees_n if acc.nees_n else None,
        "anees_delta": acc.nd_sum / acc.nd_n if acc.nd_n else None,
        "anis": nis_sum / n_nis if n_nis else None,
        "anis_per_dof": nis_sum / nis_dof if nis_dof else None,
        "gated_samples": n_gated, "acquisitions": n_acq, "masked_gauges": masked,
        "n_sqrt_fallback": int(ukf.counters[0]), "n_unconverged": int(ukf.counters[1]),
        "maneuvers": int(ukf.counters[3]), "ambiguity_checks": int(ukf.counters[6]),
        "ambiguity_switches": int(ukf.counters[7]),
        "config": config.ukf.to_dict(),
        "calibration": config.calibration_source or None,
        "model_error_loads": list(config.model_error_loads),
    }
    return out
