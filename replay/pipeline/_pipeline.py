"""Estimation of a strain log: the one pipeline behind ``fb.estimate``, ``flexbearing replay``, calibrate,
compare, bench, consistency and the recordings.

:class:`EstimateStream` reads the log in blocks (``StrainLog.iter_blocks``, bounded memory) and yields an
:class:`EstimateChunk` per block:

* ``estimator="ukf"``: the bearing UKF through :class:`~flexbearing.estimator.BearingTracker`, which owns
  the acquisition, the re-acquisition after a data gap and the lost-filter restart;
* ``estimator="mhe"``: the same UKF stream (reporting its own σ) handed explicitly to the MHE
  (:class:`~flexbearing.estimator.MHETracker`: cage phases, displacement guess, offsets, start and
  fallback loads), whose estimates are yielded.

When the log has truth topics (simulated logs and rigs with load cells; the estimators never read them),
each chunk carries the truth and the NEES, and the run is scored by the one accuracy engine
(:class:`~flexbearing.replay.pipeline._accuracy.LoadAccuracy`, truth on the estimate's grid by ``truth_at``) after
the burn-in (``burn_in_revolutions`` cage revolutions at the first acquisition's speed). After the last
chunk :attr:`EstimateStream.summary` is the dict that ``flexbearing replay --json`` prints.

:func:`estimate` collects a whole log into an :class:`Estimate` (arrays, ``to_pandas()``);
:func:`estimate_blocks` is the streaming form for long logs.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from flexbearing.model import bearing_hash
from flexbearing.estimator import (BearingMHE, BearingTracker, BearingUKF, GaugeCalibration, MHETracker,
                                   UKFCounters)

from ._accuracy import LoadAccuracy, TruthStream, nees
from ..formats._estimates import EstimateChunk, csv_header
from ..formats._health import GaugeMonitor, StrainSpeed, check_health
from ..formats._log import LogError, open_log
from ._replay import ReplayConfig, build_ukf, described_bearing, load_replay_config, with_calibration

_log = logging.getLogger("flexbearing.replay.pipeline")

__all__ = ["EmptyRunError", "Estimate", "EstimateStream", "estimate", "estimate_blocks", "replay", "resolve_inputs"]

ESTIMATORS = ("ukf", "mhe")
_LOAD_KEYS = ("fx", "fy", "fz", "mx", "my")
_DISP_KEYS = ("dx", "dy", "dz", "gx", "gy")


class EmptyRunError(LogError):
    """A run that would estimate nothing (a log shorter than the acquisition, ``t_end`` before it): an error, never
    an empty output."""


def _diag_sd(P: np.ndarray) -> np.ndarray:
    return np.sqrt(np.maximum(np.einsum("kii->ki", P), 0.0))


class _Score:
    """Run statistics: accuracy and NEES after the burn-in, NIS, masked gauges."""

    def __init__(self, n_gauges: int):
        self.acc = LoadAccuracy()
        self.nees_sum = 0.0
        self.nees_n = 0
        self.nd_sum = 0.0
        self.nd_n = 0
        self.nis_sum = 0.0
        self.nis_dof = 0
        self.n_nis = 0
        self.n_gated = 0
        self.n_samples = 0
        self.invalid = np.zeros(n_gauges, dtype=np.int64)
        self.rejected = np.zeros(n_gauges, dtype=np.int64)

    def add(self, ch: EstimateChunk, burn_end: float | None, truth_delta=None, P_delta=None) -> np.ndarray | None:
        """Score one chunk; returns its NEES (n,) (NaN before the burn-in) when it has truth."""
        n = ch.t.size
        self.n_samples += n
        self.invalid += ch.invalid.sum(0)
        self.rejected += ch.rejected.sum(0)
        self.n_gated += int(ch.gated.sum())
        ok = np.isfinite(ch.nis) & (ch.nis_dof > 0)
        self.nis_sum += float(ch.nis[ok].sum())
        self.nis_dof += int(ch.nis_dof[ok].sum())
        self.n_nis += int(ok.sum())
        if ch.truth is None:
            return None
        keep = ch.t >= burn_end if burn_end is not None else np.zeros(n, bool)
        ne = np.full(n, np.nan)
        if keep.any():
            self.acc.add(ch.loads[keep], ch.sigma_loads[keep], ch.truth[keep])
            ne[keep] = nees(ch.loads[keep] - ch.truth[keep], ch.covariance[keep])
            fin = np.isfinite(ne)
            self.nees_sum += float(ne[fin].sum())
            self.nees_n += int(fin.sum())
            if truth_delta is not None and P_delta is not None:
                nd = nees(ch.delta[keep] - truth_delta[keep], P_delta[keep])
                fin = np.isfinite(nd)
                self.nd_sum += float(nd[fin].sum())
                self.nd_n += int(fin.sum())
        return ne

    def fields(self, has_truth: bool) -> dict:
        return {
            "accuracy": self.acc.result() if has_truth else None,
            "anees": self.nees_sum / self.nees_n if self.nees_n else None,
            "anees_delta": self.nd_sum / self.nd_n if self.nd_n else None,
            "anis": self.nis_sum / self.n_nis if self.n_nis else None,
            "anis_per_dof": self.nis_sum / self.nis_dof if self.nis_dof else None,
            "gated_samples": self.n_gated,
            "masked_gauges": {int(g): {"invalid_samples": int(self.invalid[g]),
                                       "rejected_samples": int(self.rejected[g])}
                              for g in range(self.invalid.size) if self.invalid[g] or self.rejected[g]},
        }


def _truth_stream(lg, topic: str, keys) -> TruthStream:
    return TruthStream(((b.t, np.column_stack([b.data[k] for k in keys])) for b in lg.iter_topic(topic)),
                       len(keys))


class EstimateStream:
    """The estimates of one strain log, block by block (module docstring). Iterate once; then
    :attr:`summary`.

    Parameters
    ----------
    log
        Path of the strain log (MCAP, docs/log-format.md).
    config
        Replay config (UKF and MHE tuning, calibration, model-error allowance).
    estimator
        ``"ukf"`` or ``"mhe"``.
    ukf
        A bearing UKF to use instead of ``build_ukf(config)`` (another bearing's model; reused across logs).
    t_end
        Stop at this log time [s].
    progress
        ``progress(done_s, total_s)``, called per block.
    """

    def __init__(self, log, config: ReplayConfig | None = None, *, estimator: str = "ukf",
                 ukf: BearingUKF | None = None, t_end: float | None = None,
                 progress: Callable[[float, float], None] | None = None):
        if estimator not in ESTIMATORS:
            raise ValueError(f"estimator must be one of {ESTIMATORS}, got {estimator!r}")
        self.path = Path(log)
        self.config = config if config is not None else ReplayConfig()
        self.estimator = estimator
        self.ukf = ukf
        self.t_end = t_end
        self.progress = progress
        #: Nominal sample period of the log [s], once opened.
        self.period: float | None = None
        #: Start of the scored samples [s] (after the first acquisition), None before.
        self.burn_end: float | None = None
        #: The run's :class:`LoadAccuracy` once exhausted (None without truth): pools exactly over logs.
        self.accuracy: LoadAccuracy | None = None
        #: Recoveries and problems of the run, one line each.
        self.warnings: list[str] = []
        #: The log's sensor health (:class:`~flexbearing.replay.formats._health.HealthReport`), once opened.
        self.health = None
        self._summary: dict | None = None
        self._started = False

    @property
    def summary(self) -> dict:
        """The run's summary (``replay --json``); available once the stream is exhausted."""
        if self._summary is None:
            raise RuntimeError(f"{self.path}: the summary exists once the stream has been iterated to its end")
        return self._summary

    def __iter__(self) -> Iterator[EstimateChunk]:
        if self._started:
            raise RuntimeError(f"{self.path}: an EstimateStream is iterated once; make a new one")
        self._started = True
        if self.ukf is None:
            check_log(self.path, self.config)  # before the bearing's models are derived (FE studies)
            self.ukf = build_ukf(self.config)
        return self._ukf() if self.estimator == "ukf" else self._mhe()

    # -------------------------------------------------------------------------------------------- UKF
    def _ukf(self) -> Iterator[EstimateChunk]:
        path, config, ukf = self.path, self.config, self.ukf
        cfg, lay = ukf.config, ukf.layout
        Pm = config.model_error_cov()
        c0 = ukf.counters.copy()
        t_wall = time.perf_counter()
        t_filter = 0.0
        with open_log(path, recover=config.recover, validate_crcs=config.validate_crcs) as lg:
            info = lg.info()
            meta = lg.metadata
            described = described_bearing(ukf, config)
            for other in (meta.check_bearing(described, path, config.allow_other_bearing),
                          None if config.calibration is None else config.calibration.check_bearing(described, True)):
                if other is not None:
                    _log.warning(other)
                    self.warnings.append(other)
            meta.check_layout(ukf.measurement.strain.layout, path)
            period = self.period = 1.0 / meta.sample_rate_hz
            lg.require_samples(int(math.ceil(cfg.acquire_s / period)) + 1,
                               f"the acquisition ({cfg.acquire_s:g} s, [ukf] acquire_s)")
            topics = {t.name for t in lg.topics}
            has_truth = "/truth/loads" in topics
            truth_l = _truth_stream(lg, "/truth/loads", _LOAD_KEYS) if has_truth else None
            truth_d = (_truth_stream(lg, "/truth/displacement", _DISP_KEYS)
                       if has_truth and "/truth/displacement" in topics else None)
            rows = ukf.measurement.balls.bearing.rows
            health = self.health = check_health(lg, n_balls=tuple(r.n_balls for r in rows),
                                                cage_ratio=tuple(float(v) for v in ukf.rho))
            for w in health.warnings:
                _log.warning("%s", w)
                self.warnings.append(w)
            monitor = GaugeMonitor(ukf.n_gauges, meta.sample_rate_hz, health.flat_gauges, str(path),
                                   [g.name for g in meta.gauges])
            strain_speed = (StrainSpeed(health, meta.sample_rate_hz, rows[0].n_balls, float(ukf.rho[0]),
                                        usable=~np.isin(np.arange(ukf.n_gauges),
                                                        health.flat_gauges + health.dead_gauges))
                            if health.track_speed_from_strain else None)
            tracker = BearingTracker(ukf, period, source=str(path))
            score = _Score(ukf.n_gauges)
            total_s = getattr(info, "duration_s", None)
            for blk in lg.iter_blocks(t_end=self.t_end):
                stuck = monitor.mask(blk.t, blk.strain, blk.valid)
                if stuck.any():
                    blk = blk._replace(valid=blk.valid & ~stuck)
                if strain_speed is not None:
                    speed = strain_speed.push(blk.strain, blk.valid, blk.gap_before_s > 0)
                else:
                    speed = np.where(blk.shaft_valid, blk.shaft_speed, np.nan)
                tf = time.perf_counter()
                try:
                    tracked = tracker.push(blk.t, blk.strain, blk.valid, speed, blk.gap_before_s)
                except ValueError as e:
                    raise ValueError(f"{path}: /shaft: {e}") from None
                t_filter += time.perf_counter() - tf
                if self.burn_end is None and tracker.acquisition_speed is not None:
                    rev = 2 * math.pi / (float(np.mean(ukf.rho)) * max(abs(tracker.acquisition_speed), 1e-6))
                    self.burn_end = tracker.t_first + cfg.burn_in_revolutions * rev
                for tb in tracked:
                    r = tb.result
                    P_rep = r.P_loads + Pm  # the reported covariance: the filter's plus the model error
                    invalid = ~tb.valid | ~np.isfinite(tb.strain)
                    ch = EstimateChunk(
                        t=tb.t, loads=r.loads, sigma_loads=_diag_sd(P_rep), delta=r.delta,
                        sigma_delta=_diag_sd(r.P_delta), cage=r.x[:, lay.cage],
                        cage_rate=ukf.rho[None, :] * tb.speed[:, None] * (1 + r.x[:, lay.ratio]),
                        nis=r.nis, nis_dof=r.nis_dof, gated=r.gated, used=r.used, invalid=invalid,
                        rejected=r.rejected,
                        bias=r.x[:, lay.i_bias:lay.i_bias + ukf.n_gauges] if lay.bias else None,
                        failed=np.zeros(tb.t.size, dtype=bool), strain=np.where(invalid, np.nan, tb.strain),
                        covariance=P_rep, innovation=r.innov_norm,
                        truth=truth_l.at(tb.t) if truth_l is not None else None)
                    td = truth_d.at(tb.t) if truth_d is not None else None
                    ne = score.add(ch, self.burn_end, td, r.P_delta)
                    yield ch._replace(nees=ne)
                if self.progress is not None and total_s:
                    self.progress(float(blk.t[-1] - tracker.t_first), float(total_s))
            tracker.finish()
        self.warnings += monitor.warnings + tracker.warnings
        if strain_speed is not None and strain_speed.evaluations and not strain_speed.clear:
            self.warnings.append(f"{path}: /strain: the ball-pass line was never clear again after the first "
                                 f"window: the cage was tracked at {strain_speed.speed:.4g} rad/s throughout")
        self.accuracy = score.acc if has_truth else None
        wall = time.perf_counter() - t_wall
        st = tracker.stats
        n = score.n_samples
        if n == 0:
            raise EmptyRunError(path, (f"nothing estimated: {st.unestimated_samples} samples, all taken by the "
                                       f"acquisition, which needs {cfg.acquire_s:g} s of strain"
                                       if st.unestimated_samples else "nothing estimated: no strain samples")
                                + (f" before t_end = {self.t_end:g} s" if self.t_end is not None else ""), "/strain")
        dur = n * period
        c = UKFCounters(*(int(v) for v in ukf.counters - c0))
        self._summary = {
            "log": str(path), "estimator": "ukf", "bearing": described.name,
            "bearing_hash": bearing_hash(described), "shapes": int(cfg.shapes), "n_samples": int(n),
            "duration_s": dur,
            "burn_in_s": (self.burn_end - tracker.t_first) if self.burn_end is not None else None,
            "wall_s": wall, "realtime_factor": dur / wall if wall > 0 else None,
            "us_per_sample": wall / n * 1e6 if n else None,
            "filter_us_per_sample": t_filter / n * 1e6 if n else None,
            **score.fields(has_truth),
            "acquisitions": st.acquisitions, "gap_reacquisitions": st.gap_reacquisitions,
            "lost_restarts": st.lost_restarts, "unestimated_samples": st.unestimated_samples,
            "n_sqrt_fallback": c.sqrt_fallbacks, "n_unconverged": c.unconverged, "maneuvers": c.maneuver_samples,
            "ambiguity_checks": c.ambiguity_checks, "ambiguity_switches": c.ambiguity_switches,
            "health": {**health.to_dict(), "stuck_samples": monitor.masked.tolist()},
            "config": config.ukf.to_dict(),
            "calibration": config.calibration_source or None,
            "model_error_loads": list(config.model_error_loads),
            "warnings": list(self.warnings),
        }

    # -------------------------------------------------------------------------------------------- MHE
    def _mhe(self) -> Iterator[EstimateChunk]:
        config, ukf = self.config, self.ukf
        mcfg = config.mhe
        bm = BearingMHE(ukf, mcfg)
        Pm = config.model_error_cov()
        # the UKF alongside reports its own σ (the MHE's start and fallback); the model error is added once,
        # to the MHE's
        inner = EstimateStream(self.path, dataclasses.replace(config, model_error_loads=(0.0,) * 5),
                               estimator="ukf", ukf=ukf, t_end=self.t_end, progress=self.progress)
        score = _Score(ukf.n_gauges)
        follower = None
        mhe_s = 0.0
        has_truth = False
        t_wall = time.perf_counter()
        for ch in inner:
            tw = time.perf_counter()
            if follower is None:
                follower = MHETracker(bm, inner.period, ukf.config.reacquire_gap_s)
            strain = np.asarray(ch.strain, float)
            mask = ~np.asarray(ch.invalid, bool) & np.isfinite(strain)
            r = follower.push(ch.t, strain, mask, ch.cage, ch.delta, ch.loads, ch.sigma_loads, bias=ch.bias)
            P_rep = r.P_loads + Pm  # the reported covariance: the MHE's plus the model error
            out = EstimateChunk(
                t=ch.t, loads=r.loads, sigma_loads=_diag_sd(P_rep), delta=r.delta, sigma_delta=_diag_sd(r.P_delta),
                cage=ch.cage, cage_rate=ch.cage_rate, nis=r.nis, nis_dof=r.nis_dof,
                gated=np.zeros(ch.t.size, bool), used=mask, invalid=ch.invalid, rejected=np.zeros_like(mask),
                bias=r.bias, failed=r.failed, strain=ch.strain, strain_pred=r.strain_pred, covariance=P_rep,
                truth=ch.truth)
            has_truth = has_truth or ch.truth is not None
            ne = score.add(out, inner.burn_end)
            mhe_s += time.perf_counter() - tw
            yield out._replace(nees=ne)
        self.burn_end = inner.burn_end
        self.warnings += inner.warnings
        self.accuracy = score.acc if has_truth else None
        wall = time.perf_counter() - t_wall
        res = inner.summary
        n = res["n_samples"]
        dur = res["duration_s"]
        ms = bm.summary()
        out = dict(res)
        out.update(score.fields(has_truth))
        out.update({
            "estimator": "mhe", "anees_delta": None,
            "gated_samples": res["gated_samples"], "masked_gauges": res["masked_gauges"],
            "wall_s": wall, "realtime_factor": dur / wall if wall > 0 else None,
            "us_per_sample": wall / n * 1e6 if n else None,
            "mhe_us_per_sample": mhe_s / n * 1e6 if n else None,
            "window": int(mcfg.window), "stride": int(mcfg.stride), "solver": mcfg.solver,
            "model": mcfg.model, "huber": mcfg.huber,
            "updates": ms["updates"], "failed_updates": ms["failed_updates"],
            "ms_per_update": ms["ms_per_update"], "ms_per_update_p99": ms["ms_per_update_p99"],
            "mhe_restarts": follower.restarts if follower is not None else 0,
            "lost_restarts": ms["lost_restarts"], "relin_cycles": ms["relin_cycles"],
            "unconverged_inverse": ms["unconverged_inverse"],
            "ukf": {k: res[k] for k in ("accuracy", "anees", "anis", "wall_s", "realtime_factor", "lost_restarts")},
            "mhe_config": mcfg.to_dict(),
            "model_error_loads": list(config.model_error_loads),
            "warnings": list(self.warnings),
        })
        self._summary = out


def replay(path, config: ReplayConfig | None = None, *, estimator: str = "ukf", ukf: BearingUKF | None = None,
           callbacks: tuple[Callable[[EstimateChunk], None], ...] = (), progress=None,
           t_end: float | None = None) -> dict:
    """Replay the strain log ``path`` (:class:`EstimateStream`), handing every chunk to ``callbacks`` (file
    writers, recordings); returns the summary (``replay --json``)."""
    stream = EstimateStream(path, config, estimator=estimator, ukf=ukf, t_end=t_end, progress=progress)
    for ch in stream:
        for cb in callbacks:
            cb(ch)
    return stream.summary


# ------------------------------------------------------------------------------------------- the API
@dataclass(frozen=True)
class Estimate:
    """The estimates of a whole log (:func:`estimate`), sample index leading, SI units."""

    #: (n,) sample times [s] from the log's first strain sample.
    t: np.ndarray
    #: (n, 5) loads Fx, Fy, Fz [N], Mx, My [N m].
    loads: np.ndarray
    #: (n, 5, 5) their covariance as reported (the estimator's plus the model-error allowance).
    covariance: np.ndarray
    #: (n, 5) 1σ of ``loads`` (the square root of the covariance's diagonal).
    sigma: np.ndarray
    #: (n, 5) inner-ring displacement dx, dy, dz [m], tilts gx, gy [rad], and its 1σ.
    displacement: np.ndarray
    sigma_displacement: np.ndarray
    #: (n, R) cage phase of each row modulo the ball spacing [rad] and its rate [rad/s].
    cage: np.ndarray
    cage_rate: np.ndarray
    #: (n,) NIS [-] (NaN: no update) and its degrees of freedom.
    nis: np.ndarray
    nis_dof: np.ndarray
    #: (n,) bool: gated by the joint NIS gate; the update failed or was flagged.
    gated: np.ndarray
    failed: np.ndarray
    #: (n, G) bool: gauge used in the update.
    used: np.ndarray
    #: (n, G) gauge offsets [m/m], or None (no offset states).
    bias: np.ndarray | None
    #: (n, 5) the log's true loads at ``t`` (simulated logs, rigs with load cells), or None.
    truth: np.ndarray | None
    #: The run's summary (what ``flexbearing replay --json`` prints).
    summary: dict

    @classmethod
    def from_chunks(cls, chunks: list[EstimateChunk], summary: dict, n_rows: int, n_gauges: int) -> "Estimate":
        def cat(name, tail, optional=False):
            vals = [getattr(c, name) for c in chunks]
            if optional and (not vals or vals[0] is None):  # a log without truth, a filter without offsets
                return None
            return np.concatenate(vals) if vals else np.empty((0, *tail))

        G, R = n_gauges, n_rows
        return cls(t=cat("t", ()), loads=cat("loads", (5,)), covariance=cat("covariance", (5, 5)),
                   sigma=cat("sigma_loads", (5,)), displacement=cat("delta", (5,)),
                   sigma_displacement=cat("sigma_delta", (5,)), cage=cat("cage", (R,)),
                   cage_rate=cat("cage_rate", (R,)), nis=cat("nis", ()), nis_dof=cat("nis_dof", ()),
                   gated=cat("gated", ()), failed=cat("failed", ()), used=cat("used", (G,)),
                   bias=cat("bias", (G,), optional=True), truth=cat("truth", (5,), optional=True),
                   summary=summary)

    def to_pandas(self):
        """One row per sample with the columns of ``flexbearing replay --csv`` (docs/log-format.md), the same
        numbers (the CSV's ``%.17g`` round-trips exactly)."""
        import pandas as pd

        R = self.cage.shape[1]
        names = csv_header(R)
        cols = [self.t, *self.loads.T, *self.sigma.T, self.nis, self.nis_dof.astype(np.int64),
                self.gated.astype(np.int64), self.failed.astype(np.int64), *self.displacement.T,
                *self.sigma_displacement.T, *self.cage.T, *self.cage_rate.T,
                [";".join(map(str, np.flatnonzero(~u))) for u in self.used]]
        return pd.DataFrame(dict(zip(names, cols)))


def check_log(path, config: ReplayConfig) -> None:
    """Refuse, before anything is derived for it, a log that is not of ``config``'s bearing: a recorded bearing
    name or hash that differs (unless ``config.allow_other_bearing``) or gauges that disagree with the bearing's
    gauge layout; a :class:`ValueError` naming both. The estimators check again, and report the warnings."""
    ib = config.instrumented
    with open_log(path, recover=config.recover, validate_crcs=config.validate_crcs) as lg:
        meta = lg.metadata
        meta.check_bearing(ib.bearing, path, config.allow_other_bearing)
        meta.check_layout(ib.gauges, path)


def resolve_inputs(bearing, calibration, config, measurement, shapes=None):
    """(ReplayConfig, BearingUKF or None: ``build_ukf(config)``) for the API's arguments (:func:`estimate`)."""
    from flexbearing.model import bearing_to_dict

    from ..formats._calfile import read_calibration
    from ..formats._config import as_instrumented

    if config is None or isinstance(config, (str, Path)):
        # a calibration file goes through the config reader, exactly as ``replay --calibration`` does
        cal_file = calibration if isinstance(calibration, (str, Path)) else None
        config = load_replay_config(config, shapes=shapes, calibration=cal_file)
        if cal_file is not None:
            calibration = None
    elif not isinstance(config, ReplayConfig):
        raise TypeError(f"config must be a ReplayConfig, a TOML path or None, got {type(config).__name__}")
    if isinstance(calibration, (str, Path)):
        config = with_calibration(config, read_calibration(calibration), str(calibration))
    elif isinstance(calibration, GaugeCalibration):
        config = with_calibration(config, calibration, "<GaugeCalibration>")
    elif calibration is not None:
        raise TypeError(f"calibration must be a GaugeCalibration, a file path or None, got "
                        f"{type(calibration).__name__}")
    if measurement is not None:
        from flexbearing.model import StrainMeasurement, ball_set

        if not isinstance(measurement, StrainMeasurement):
            raise TypeError(f"measurement must be a StrainMeasurement, got {type(measurement).__name__}")
        if bearing is not None:
            b = as_instrumented(bearing).bearing
            if bearing_to_dict(b) != bearing_to_dict(measurement.balls.bearing):
                raise ValueError(f"bearing {b.name!r} differs from the measurement model's bearing "
                                 f"{measurement.balls.bearing.name!r}")
        if config.calibration is not None:
            b, s = config.calibration.apply(measurement.balls.bearing, measurement.strain,
                                            config.allow_other_bearing)
            measurement = StrainMeasurement(ball_set(b), measurement.ring, s)
        return config, BearingUKF(measurement, config.ukf, theta=config.theta)
    if bearing is not None:
        config = dataclasses.replace(config, bearing=as_instrumented(bearing))
    return config, None


def estimate_blocks(log, bearing=None, *, calibration=None, estimator: str = "ukf", config=None,
                    measurement=None, t_end: float | None = None, progress=None) -> EstimateStream:
    """The streaming form of :func:`estimate`: an :class:`EstimateStream` of :class:`EstimateChunk` blocks
    (bounded memory for hour-long logs); its ``summary`` once exhausted."""
    config, ukf = resolve_inputs(bearing, calibration, config, measurement)
    return EstimateStream(log, config, estimator=estimator, ukf=ukf, t_end=t_end, progress=progress)


def estimate(log, bearing=None, *, calibration=None, estimator: str = "ukf", config=None, measurement=None,
             t_end: float | None = None, progress=None) -> Estimate:
    """Estimate the loads of a strain log.

    Parameters
    ----------
    log
        Path of the strain log (MCAP, docs/log-format.md).
    bearing
        The instrumented bearing: an :class:`~flexbearing.model.InstrumentedBearing`
        (:func:`flexbearing.load_bearing`), a :class:`~flexbearing.model.Bearing` (ring and gauges derived from
        its rows), a bearing TOML path, or None (the built-in HBU3, or the config's ``bearing``). Its ring and
        strain models are derived from it on first use (FE studies, cached).
    calibration
        A :class:`~flexbearing.estimator.GaugeCalibration` (:func:`flexbearing.calibrate`), a calibration
        file (``flexbearing calibrate --out``) or None (nominal gauges).
    estimator
        ``"ukf"`` (the bearing UKF) or ``"mhe"`` (the moving-horizon estimator with the UKF alongside).
    config
        A :class:`ReplayConfig`, a replay TOML path (``[ukf]``, ``[mhe]``, ``[replay]``) or None (defaults).
    measurement
        A strain observation model to use instead of the one derived from ``bearing`` (e.g. a ring model and
        strain influence from external FE results).
    t_end
        Stop at this log time [s].
    progress
        ``progress(done_s, total_s)`` per block.
    """
    stream = estimate_blocks(log, bearing, calibration=calibration, estimator=estimator, config=config,
                             measurement=measurement, t_end=t_end, progress=progress)
    chunks = list(stream)
    return Estimate.from_chunks(chunks, stream.summary, stream.ukf.n_rows, stream.ukf.n_gauges)
