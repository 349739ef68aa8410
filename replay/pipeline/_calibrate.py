"""``flexbearing calibrate``: fit an instrumented bearing's gauges and preload to runs with known loads.

The fit itself is :func:`flexbearing.estimator._calibration.fit_calibration` (model, priors, why). This
module gathers its data from strain logs: the known loads from the log's ``/truth/loads`` topic (on a rig,
the load cells' loads written there; on a simulated log, the truth), the cage phases from a UKF replay of
the same log with the uncalibrated model (a rig knows the loads, not the cage), the strains and their
validity from the log. Samples are taken every ``stride`` samples after ``skip_s`` (the filter's
acquisition and the first cage revolution), never while the filter was gated or re-acquiring.

The result is written as a TOML file with one table ``[calibration]`` (written atomically) that
``flexbearing replay --calibration FILE`` applies; the file also records the logs it came from.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import numpy as np

from flexbearing.estimator import CalibrationData, CalibrationPrior, GaugeCalibration, fit_calibration

from ..formats._calfile import calibration_from_table, read_calibration, write_calibration

log = logging.getLogger("flexbearing.calibrate")

__all__ = ["calibrate", "calibrate_bearing", "calibration_from_table", "oracle_calibration", "read_calibration",
           "write_calibration"]


def _gather(path: Path, config, ukf, stride: int, skip_s: float | None, progress=None):
    """The calibration samples of one log: every ``stride``-th sample the filter neither gated nor flagged, after
    ``skip_s`` (default: the replay's burn-in), with the known loads the estimation stream carries."""
    from ..formats._log import open_log
    from ._pipeline import EstimateStream

    with open_log(path, recover=config.recover, validate_crcs=config.validate_crcs) as lg:
        if "/truth/loads" not in {t.name for t in lg.topics}:
            raise ValueError(f"{path}: no /truth/loads topic: calibration needs the applied loads (the rig's "
                             f"load cells, or a simulated log's truth) on /truth/loads")
    keep = {"t": [], "F": [], "cage": [], "strain": [], "valid": []}
    counter = 0
    stream = EstimateStream(path, config, ukf=ukf, progress=progress)
    for ch in stream:
        n = ch.t.size
        sel = ((counter + np.arange(n)) % stride == 0) & ~ch.gated & ~ch.failed
        counter += n
        if not sel.any():
            continue
        keep["t"].append(ch.t[sel])
        keep["F"].append(ch.truth[sel])
        keep["cage"].append(ch.cage[sel])
        s = ch.strain[sel]
        keep["strain"].append(s)
        keep["valid"].append(~ch.invalid[sel] & ~ch.rejected[sel] & np.isfinite(s))
    res = stream.summary
    if not keep["t"]:
        raise ValueError(f"{path}: no usable samples (every sample gated or the log too short)")
    out = {k: np.concatenate(v) for k, v in keep.items()}
    skip = (stream.burn_end if stream.burn_end is not None else -np.inf) if skip_s is None else float(skip_s)
    use = out["t"] >= skip
    if use.sum() < 50:
        raise ValueError(f"{path}: only {int(use.sum())} samples after {max(skip, 0.0):.3f} s with stride {stride}; "
                         f"use a longer calibration run or a smaller --stride")
    # the known loads at the strain samples (truth_at: the sample itself on a common grid, else linear
    # interpolation; the rig's load cells may be slower); NaN outside their time range or in their gaps
    known = use & np.all(np.isfinite(out["F"]), axis=1)
    if (use & ~known).any():
        log.warning("%s: %d samples without /truth/loads at their time dropped", path, int((use & ~known).sum()))
    out = {k: v[known] for k, v in out.items()}
    return out.pop("t"), out.pop("F"), out, res


#: Least share of the calibration samples in which each gauge must be usable [-].
MIN_GAUGE_SHARE = 0.2
#: Least peak-to-peak of the applied forces [N] (or moments [N m]) over the calibration samples: the gains, the
#: gauge places and the preload are told apart only by how the strain changes with the load.
MIN_FORCE_RANGE_N = 500.0
MIN_MOMENT_RANGE_NM = 50.0


def _check_fit_data(data, paths, ukf) -> None:
    """Refuse data that would give a meaningless fit: a gauge masked in most samples (stuck, dead) or loads that
    hardly vary (a constant load cannot separate a gauge's gain from its place and the preload)."""
    where = ", ".join(str(p) for p in paths)
    share = data.valid.mean(axis=0)
    bad = np.flatnonzero(share < MIN_GAUGE_SHARE)
    if bad.size:
        from ..formats._health import gauge_label

        names = ukf.measurement.strain.layout.names
        what = ", ".join(f"{gauge_label(names, g)} usable in {100 * share[g]:.0f} %" for g in bad)
        raise ValueError(f"{where}: {what} of the calibration samples (see the replay's warnings: stuck, dead or "
                         f"saturated): its gain and place cannot be fitted; repair the gauge and record again")
    F = data.loads
    fr = float(np.max(np.ptp(F[:, :3], axis=0)))
    mr = float(np.max(np.ptp(F[:, 3:], axis=0)))
    if fr < MIN_FORCE_RANGE_N and mr < MIN_MOMENT_RANGE_NM:
        raise ValueError(f"{where}: /truth/loads: the applied loads hardly vary (forces within {fr:.3g} N, moments "
                         f"within {mr:.3g} N m): a calibration needs a load program of several levels and directions "
                         f"(docs/calibration.md)")


def calibrate(paths, config=None, *, stride: int = 4, skip_s: float | None = None,
              prior: CalibrationPrior = CalibrationPrior(), progress=None) -> tuple[GaugeCalibration, dict]:
    """Calibration of ``config``'s bearing (default the built-in HBU3) from the logs ``paths``; returns it and
    a report (``--json``).

    ``config``: the replay config whose UKF tracks the cage (``ReplayConfig``; its ``bearing`` is the bearing
    calibrated; its calibration, if any, is ignored: the fit starts from the nominal gauges). ``stride``: every stride-th sample is used.
    """
    import dataclasses

    from flexbearing.estimator import BearingUKFConfig
    from ._replay import ReplayConfig, build_ukf

    if stride < 1:
        raise ValueError(f"--stride must be >= 1, got {stride}")
    config = config or ReplayConfig()
    if config.calibration is not None:
        # the fit starts from the nominal gauges: drop the calibration and the position σ it implied
        log.info("calibrate: the config's [calibration] is ignored (the fit starts from the nominal gauges)")
        config = dataclasses.replace(config, calibration=None, calibration_source="",
                                     ukf=config.ukf.replace(sigma0_position=BearingUKFConfig().sigma0_position))
    paths = [Path(p) for p in paths]
    if not paths:
        raise ValueError("calibrate: give at least one log")

    from ._pipeline import check_log

    for p in paths:
        if not p.exists():
            raise FileNotFoundError(f"{p}: no such file")
        check_log(p, config)  # before the bearing's models are derived (FE studies on a first use)
    t0 = time.perf_counter()
    ukf = build_ukf(config)  # tracks the cage on every log (each replay starts it afresh)
    parts, runs = [], []
    for k, p in enumerate(paths):
        if not p.exists():
            raise FileNotFoundError(f"{p}: no such file")
        t, F, d, res = _gather(p, config, ukf, stride, skip_s, None)
        parts.append((t, F, d, np.full(t.size, k)))
        runs.append({"log": str(p), "samples_used": int(t.size), "replay_anis_per_gauge": res.get("anis_per_dof"),
                     "from_s": float(t[0]), "to_s": float(t[-1])})
        if progress:
            progress(k + 1, len(paths) + 1)
    data = CalibrationData(np.concatenate([p[1] for p in parts]), np.concatenate([p[2]["cage"] for p in parts]),
                           np.concatenate([p[2]["strain"] for p in parts]),
                           np.concatenate([p[2]["valid"] for p in parts]), np.concatenate([p[0] for p in parts]),
                           np.concatenate([p[3] for p in parts]))
    _check_fit_data(data, paths, ukf)
    t1 = time.perf_counter()
    ib = config.instrumented
    radius = ib.ring.outer_radius
    cal = fit_calibration(data, ukf.measurement.strain, ukf.measurement.ring, ib.bearing, prior=prior,
                          noise_rms=config.ukf.noise_rms, gauge_radius=radius)
    report = {"logs": runs, "n_samples": int(cal.n_samples), "stride": stride, "shapes": config.ukf.shapes,
              "gauge_radius_m": radius,
              "gather_s": t1 - t0, "fit_s": time.perf_counter() - t1, "calibration": cal.to_dict()}
    if progress:
        progress(len(paths) + 1, len(paths) + 1)
    return cal, report


def oracle_calibration(path, shapes: int = 6, sigma_dz: float = 10e-6) -> GaugeCalibration:
    """The true gauge gains, gauge places and preload deviation of a **simulated** log (its
    ``flexbearing.truth`` metadata record) as a calibration: an oracle for studies (benchmarks/
    deviation_study.py, model_error_study.py), what a perfect calibration would give. The estimator itself
    never reads the truth record. ``sigma_dz`` [m]: the position σ written (the places are exact)."""
    from ..formats._log import open_log

    with open_log(path) as lg:
        meta = lg.read_metadata()
        names = [g.name for g in lg.metadata.gauges]
    if "flexbearing.truth" not in meta:
        raise ValueError(f"{path}: no flexbearing.truth metadata record (not a simulated log, or truth stripped)")
    rec = meta["flexbearing.truth"]
    dev, sen = json.loads(rec["deviations"]), json.loads(rec["sensor"])
    n = len(names)
    return GaugeCalibration(tuple(names), sen["gain"], dev["gauge_dz_m"], dev["gauge_dpsi_rad"],
                            dev["axial_interference_m"], sigma_dz=[sigma_dz] * n, shapes=shapes)


def calibrate_bearing(bearing, logs, *, config=None, stride: int = 4, skip_s: float | None = None,
                      progress=None) -> GaugeCalibration:
    """Calibrate an instrumented bearing's gauges (gain, place) and preload from logs with known loads
    (``/truth/loads``: a rig's load cells), as ``flexbearing calibrate`` does; returns the calibration for
    :func:`flexbearing.estimate` (``flexbearing.calibrate`` in the API).

    ``bearing``: an :class:`~flexbearing.model.InstrumentedBearing` (:func:`flexbearing.load_bearing`), a
    :class:`~flexbearing.model.Bearing` (ring and gauges derived from its rows), a bearing TOML path or None
    (the built-in HBU3). ``config``: a :class:`ReplayConfig`, a replay TOML path
    or None. ``stride``: every stride-th sample is used; ``skip_s``: samples before it are left out
    (default: the replay's burn-in)."""
    from ._pipeline import resolve_inputs

    config, _ = resolve_inputs(bearing, None, config, None)
    if isinstance(logs, (str, Path)):
        logs = [logs]
    cal, _report = calibrate(list(logs), config, stride=stride, skip_s=skip_s, progress=progress)
    return cal
