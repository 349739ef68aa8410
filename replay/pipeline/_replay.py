"""The replay's configuration and the bearing UKF it builds: ``ReplayConfig`` (TOML tables ``[ukf]``,
``[mhe]``, ``[replay]``, ``[calibration]``), :func:`load_replay_config`, :func:`build_ukf`.

The replay itself (acquisition, filtering, scoring, outputs) is :mod:`._pipeline`.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from flexbearing.estimator import BearingMHEConfig, BearingUKF, BearingUKFConfig, GaugeCalibration
from flexbearing.model import InstrumentedBearing, StrainMeasurement, StrainModel, ball_set, instrumented_hbu3

from ..formats._atomic import file_sha256  # noqa: F401 (re-exported)
from ..formats._calfile import calibration_from_table, read_calibration


log = logging.getLogger("flexbearing.replay")

__all__ = ["ReplayConfig", "build_ukf", "load_replay_config", "with_calibration"]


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
    #: Check every chunk's CRC when the log is read (``--no-crc-check``: skip; docs/log-format.md#crcs).
    validate_crcs: bool = True
    #: Estimate a log recorded for another bearing (name or content hash) than the one in use: a warning in
    #: the run's ``warnings`` instead of an error.
    allow_other_bearing: bool = False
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
    #: The instrumented bearing to estimate (``--bearing FILE``, :func:`flexbearing.load_bearing`); None: the
    #: built-in HBU3. Its ring model and strain model are derived from it (FE studies, cached).
    bearing: InstrumentedBearing | None = None

    def __post_init__(self):
        v = tuple(float(a) for a in self.model_error_loads)
        if len(v) != 5 or not all(math.isfinite(a) and a >= 0 for a in v):
            raise ValueError(f"[replay] model_error_loads: expected 5 values >= 0 (Fx, Fy, Fz [N], Mx, My "
                             f"[N m]), got {list(self.model_error_loads)}")
        object.__setattr__(self, "model_error_loads", v)

    @property
    def instrumented(self) -> InstrumentedBearing:
        """:attr:`bearing`, or the built-in HBU3 when None."""
        return instrumented_hbu3() if self.bearing is None else self.bearing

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
    from ..formats._config import ConfigError, read_toml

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
    known = {"theta", "recover", "validate_crcs", "allow_other_bearing", "model_error_loads"}
    if set(rp) - known:
        raise ConfigError(f"{path}: [replay]: unknown key(s) {sorted(set(rp) - known)}; known: {sorted(known)}")
    for key in ("recover", "validate_crcs", "allow_other_bearing"):
        if key in rp and not isinstance(rp[key], bool):
            raise ConfigError(f"{path}: [replay] {key}: expected true or false, got {rp[key]!r}")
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

    cal, source = None, ""
    if calibration is not None:
        cal, source = read_calibration(calibration), str(calibration)
    elif "calibration" in d:
        cal, source = calibration_from_table(d["calibration"], path), str(path)
    cfg = ReplayConfig(ukf=ukf, mhe=mhe, **rp)
    if cal is None:
        return cfg
    return with_calibration(cfg, cal, source, position_sigma="sigma0_position" not in d.get("ukf", {}))


def with_calibration(config: ReplayConfig, cal, source: str = "", position_sigma: bool = True) -> ReplayConfig:
    """``config`` with the gauge calibration ``cal`` applied; with ``position_sigma`` the gauge-position
    consider states get the calibration's posterior σ (:attr:`GaugeCalibration.position_sigma`) instead of
    the mounting tolerance."""
    ukf = config.ukf.replace(sigma0_position=cal.position_sigma) if position_sigma else config.ukf
    if cal.shapes and cal.shapes != ukf.shapes:
        log.warning("%s: the calibration was fitted with M = %d ring shapes, the replay uses M = %d; "
                    "refit it with the same [ukf] shapes", source or "calibration", cal.shapes, ukf.shapes)
    return dataclasses.replace(config, ukf=ukf, calibration=cal, calibration_source=source)


def default_strain_model(ib: InstrumentedBearing | None = None, progress=None) -> StrainModel:
    """The estimator's strain observation model of ``ib``'s gauges (default the built-in HBU3;
    direction-resolved, from its ring's FE study; computed once, then cached)."""
    from ..simulator import _truth

    return _truth.estimator_strain_model(progress=progress, ib=ib)


def build_ukf(config: ReplayConfig = ReplayConfig(), progress=None) -> BearingUKF:
    """The bearing UKF of ``config.bearing`` (default the built-in HBU3) with its ring model truncated to
    ``config.ukf.shapes``; the ring and strain models are derived on first use (``progress`` of the FE
    studies) and cached."""
    from ..simulator import _truth

    ib = config.instrumented
    M = config.ukf.shapes
    ring = _truth.ring_model(ib, progress=progress)
    if M > ring.M:
        raise ValueError(f"--shapes {M}: the ring model has only M = {ring.M} shapes")
    ring = ring.truncated(M, config.ukf.harmonics)
    if M == 0:
        ring = ring.without_uniform()
    bearing, strain = ib.bearing, default_strain_model(ib, progress)
    if config.calibration is not None:
        bearing, strain = config.calibration.apply(bearing, strain, config.allow_other_bearing)
    meas = StrainMeasurement(ball_set(bearing), ring, strain)
    return BearingUKF(meas, config.ukf, theta=config.theta)


def described_bearing(ukf: BearingUKF, config: ReplayConfig):
    """The bearing as described (before calibration) that a UKF built by :func:`build_ukf` or
    :func:`resolve_inputs` with ``config`` estimates: its bearing without the calibration's interference."""
    b = ukf.measurement.balls.bearing
    if config.calibration is None:
        return b
    return b.replace(axial_interference=b.axial_interference - config.calibration.interference)

