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
import math
import numbers
import time
from pathlib import Path

import numpy as np

from flexbearing.estimator._calibration import (CalibrationData, CalibrationPrior, GaugeCalibration,
                                                fit_calibration)

from ._ringfile import _atomic_write

log = logging.getLogger("flexbearing.calibrate")

__all__ = ["calibrate", "read_calibration", "write_calibration"]


def _gather(path: Path, config, ukf, stride: int, skip_s: float | None, progress=None):
    from ._log import open_log
    from ._replay import replay

    with open_log(path, recover=config.recover) as lg:
        topics = {t.name for t in lg.topics}
        if "/truth/loads" not in topics:
            raise ValueError(f"{path}: no /truth/loads topic: calibration needs the applied loads (the rig's "
                             f"load cells, or a simulated log's truth) on /truth/loads")
        tl = lg.read_topic("/truth/loads")
    if tl.t.size < 2:
        raise ValueError(f"{path}: /truth/loads has {tl.t.size} samples; at least 2 are needed")
    F_t = np.column_stack([tl.data[k] for k in ("fx", "fy", "fz", "mx", "my")])
    keep = {"t": [], "cage": [], "strain": [], "valid": []}
    counter = [0]

    def sink(ch):
        n = ch.t.size
        idx = np.arange(n)
        sel = ((counter[0] + idx) % stride == 0) & ~ch.gated & ~ch.failed
        counter[0] += n
        if not sel.any():
            return
        keep["t"].append(ch.t[sel])
        keep["cage"].append(ch.cage[sel])
        s = ch.strain[sel] if ch.strain is not None else np.full((int(sel.sum()), ch.used.shape[1]), np.nan)
        keep["strain"].append(s)
        keep["valid"].append(~ch.invalid[sel] & ~ch.rejected[sel] & np.isfinite(s))

    res = replay(path, config, ukf=ukf, callbacks=(sink,), progress=progress)
    if not keep["t"]:
        raise ValueError(f"{path}: no usable samples (every sample gated or the log too short)")
    t = np.concatenate(keep["t"])
    skip = res["burn_in_s"] if skip_s is None else float(skip_s)
    use = t >= skip
    if use.sum() < 50:
        raise ValueError(f"{path}: only {int(use.sum())} samples after {skip:.3f} s with stride {stride}; "
                         f"use a longer calibration run or a smaller --stride")
    t = t[use]
    # the known loads at the strain samples (linear interpolation; the rig's load cells may be slower)
    lo, hi = tl.t[0], tl.t[-1]
    inside = (t >= lo - 1e-9) & (t <= hi + 1e-9)
    if not inside.all():
        log.warning("%s: %d samples outside the /truth/loads time range dropped", path, int((~inside).sum()))
    F = np.column_stack([np.interp(t, tl.t, F_t[:, k]) for k in range(5)])
    out = {k: np.concatenate(v)[use][inside] for k, v in keep.items() if k != "t"}
    return t[inside], F[inside], out, res


def calibrate(paths, config=None, *, stride: int = 4, skip_s: float | None = None,
              prior: CalibrationPrior = CalibrationPrior(), progress=None) -> tuple[GaugeCalibration, dict]:
    """Calibration of the built-in bearing from the logs ``paths``; returns it and a report (``--json``).

    ``config``: the replay config whose UKF tracks the cage (``ReplayConfig``; its calibration, if any,
    is ignored: the fit starts from the nominal gauges). ``stride``: every stride-th sample is used.
    """
    import dataclasses

    from flexbearing.model import hbu3

    from ._replay import ReplayConfig

    from flexbearing.estimator._bearing_ukf import BearingUKFConfig
    from flexbearing.model import _fe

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
    from ._replay import build_ukf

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
    t1 = time.perf_counter()
    radius = _fe.RingGeometry().outer_radius
    cal = fit_calibration(data, ukf.measurement.strain, ukf.measurement.ring, hbu3(), prior=prior,
                          noise_rms=config.ukf.noise_rms, gauge_radius=radius)
    report = {"logs": runs, "n_samples": int(cal.n_samples), "stride": stride, "shapes": config.ukf.shapes,
              "gauge_radius_m": radius,
              "gather_s": t1 - t0, "fit_s": time.perf_counter() - t1, "calibration": cal.to_dict()}
    if progress:
        progress(len(paths) + 1, len(paths) + 1)
    return cal, report


def _toml_value(v) -> str:
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)  # a TOML basic string: JSON's escapes are TOML's
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, numbers.Integral):
        return str(int(v))
    if isinstance(v, numbers.Real):
        v = float(v)
        if not math.isfinite(v):
            raise ValueError(f"calibration: cannot write the non-finite value {v}")
        return repr(v)
    if isinstance(v, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"calibration: cannot write {type(v).__name__} to TOML")


def write_calibration(cal: GaugeCalibration, path, provenance: dict | None = None) -> None:
    """Write ``[calibration]`` (and ``[calibration_provenance]``: logs, settings) as TOML, atomically."""
    path = Path(path)
    lines = ["# flexbearing gauge calibration (flexbearing calibrate); SI units: m, rad, m/m.",
             "# Apply with: flexbearing replay LOG --calibration " + path.name, "", "[calibration]"]
    lines += [f"{k} = {_toml_value(v)}" for k, v in cal.to_dict().items()]
    if provenance:
        lines += ["", "[calibration_provenance]"]
        lines += [f"{k} = {_toml_value(v)}" for k, v in provenance.items()]
    _atomic_write(path, lambda tmp: Path(tmp).write_text("\n".join(lines) + "\n", encoding="utf-8"))


def read_calibration(path) -> GaugeCalibration:
    """The ``[calibration]`` table of a TOML file (``flexbearing calibrate --out``)."""
    from ._config import ConfigError, read_toml

    d = read_toml(path)
    bad = sorted(set(d) - {"calibration", "calibration_provenance"})
    if "calibration" not in d:
        raise ConfigError(f"{path}: no [calibration] table (write one with flexbearing calibrate --out)")
    if bad:
        raise ConfigError(f"{path}: unknown table(s) {bad}; known: [calibration], [calibration_provenance]")
    return calibration_from_table(d["calibration"], path)


def calibration_from_table(table: dict, path) -> GaugeCalibration:
    """A ``[calibration]`` table read from the TOML file ``path``; errors name the file and the key."""
    from ._config import ConfigError

    try:
        return GaugeCalibration.from_dict(table, where=f"{path}: [calibration]")
    except (ValueError, TypeError) as e:
        raise ConfigError(str(e) if str(path) in str(e) else f"{path}: [calibration]: {e}") from None


def oracle_calibration(path, shapes: int = 6, sigma_dz: float = 10e-6) -> GaugeCalibration:
    """The true gauge gains, gauge places and preload deviation of a **simulated** log (its
    ``flexbearing.truth`` metadata record) as a calibration: an oracle for studies (benchmarks/
    deviation_study.py, model_error_study.py), what a perfect calibration would give. The estimator itself
    never reads the truth record. ``sigma_dz`` [m]: the position σ written (the places are exact)."""
    from ._log import open_log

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
