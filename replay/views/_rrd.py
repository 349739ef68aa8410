"""Rerun recordings of a replay: estimates, truth, strain and the bearing geometry in one ``.rrd`` file.

:class:`RecordingWriter` is a context manager; :meth:`RecordingWriter.sink` gives the callback that
:func:`flexbearing.replay.pipeline._replay.replay` calls with every :class:`EstimateChunk`, so one recording can
hold several runs (``ukf`` and ``mhe`` of the same log, or two ring models)::

    with RecordingWriter("x.rrd", build_ukf(cfg).measurement, log_path="x.mcap") as rec:
        replay("x.mcap", cfg, estimator="ukf", callbacks=(rec.sink("ukf"),))
        replay("x.mcap", cfg, estimator="mhe", callbacks=(rec.sink("mhe"),))

The file is written under a temporary name in the target folder; a clean exit of the ``with`` block adds
the truth series of the log (if any), the blueprint and the recording properties, closes the stream
(which writes the footer) and renames the file onto the target. An exception inside the block removes the
temporary file and leaves any file already at the target untouched.

Timeline and time
-----------------
One timeline, ``time`` (a duration): seconds from the log's first ``/strain`` sample, the ``t`` of
:class:`EstimateChunk` and of the log reader. The recording's start time (property ``RecordingInfo``) is
the absolute time of that sample. Scalar series are written at the full sample rate, geometry at a frame
rate (``fps``, default 50 Hz): a frame is the first sample in each interval [k/fps, (k+1)/fps). Every time
series goes through ``send_columns`` in blocks of at least :data:`FLUSH_S` of samples.

Entity tree
-----------
``<label>`` is a run (``sink(label)``, e.g. ``ukf``, ``mhe``), ``row<r>`` a bearing row (0 outboard, 1
inboard for the HBU3), ``g<k>`` a gauge (the log's gauge order). Units are SI unless a chart coordinate
says otherwise.

=====================================  ==================================================================
entity                                 content
=====================================  ==================================================================
``/loads/<label>/{Fx,Fy,Fz,Mx,My}``    ``Scalars`` (n, 3): estimate, estimate − 2σ, estimate + 2σ [N, N m]
``/loads/<label>/translation``         ``Scalars`` (n, 3): dx, dy, dz [m] of the inner ring (eq. 6)
``/loads/<label>/tilt``                ``Scalars`` (n, 2): gx, gy [rad]
``/loads/<label>/cage``                ``Scalars`` (n, n_rows): cage phase of each row, wrapped to
                                       [0, 2π/Z) [rad]
``/truth/loads/{Fx,...,My}``           ``Scalars`` (n, 1): the log's ``/truth/loads`` [N, N m]
``/truth/translation``, ``/truth/tilt`` ``Scalars`` (n, 3), (n, 2): the log's ``/truth/displacement``
``/truth/cage/row<r>``                 ``Scalars`` (n, 1): truth cage phase wrapped to [0, 2π/Z) [rad];
                                       row 0 at the full rate from ``/truth/cage``, the other rows from
                                       the log's ``flexbearing.truth`` record (element-load rate)
``/strain/g<k>/<label>``               ``Scalars`` (n, 2): measured strain (NaN: invalid sample) and the
                                       strain predicted at the estimate, gauge offset included [m/m]; the
                                       measured series is shown for the first run only (``visible_series``)
``/strain/nis/<label>``                ``Scalars`` (n, 1): NIS [-] (NaN: no update)
``/ring/row<r>/raceway_nominal``       static ``LineStrips2D``: nominal outer raceway, the contact circle
                                       R = R_o0 + r_o cos α0 [m]
``/ring/row<r>/outer_surface``         static ``LineStrips2D``: the gauge surface of the outer ring [m]
``/ring/row<r>/gauges``                static ``Points2D`` on the gauge surface, labelled ``g<k> <name>``
``/ring/row<r>/<label>/raceway``       ``LineStrips2D`` per frame: deformed raceway R + f·u_r(ψ) [m], f
                                       the exaggeration (property ``display``)
``/ring/row<r>/<label>/balls``         ``Points2D`` per frame at the pitch circle [m], coloured by element
                                       load (0 → ``load_ref_N``, grey: unloaded) and sized 0.45–1 × the
                                       ball radius; ``azimuth_rad`` [rad], ``load_N`` [N] per ball
                                       (``AnyValues``)
``/ring/row<r>/truth/balls``           the same for the truth element loads (no raceway: the log has no
                                       truth deformation)
``/element_loads/row<r>/<label>``      chart per frame, ``LineStrips2D`` + ``Points2D`` at chart
                                       coordinates x = ψ [deg] in [0, 360), y = −Q / 10 N (the viewer's
                                       2D y axis points down, so loads rise); ``azimuth_rad`` [rad] and
                                       ``load_N`` [N] per ball (``AnyValues``)
``/element_loads/row<r>/truth``        the same for ``/truth/element_loads``
``/element_loads/row<r>/axes``         static chart axes with labelled ticks (every 90°, a 1-2-5 load step)
=====================================  ==================================================================

The 2D ring view uses the bearing frame: x, y in metres, azimuth ψ from +x towards +y; the viewer draws
+y downwards, so the ring is seen looking along +z (from the inboard side). Ball azimuths are
ψ_n = ψ0_n + cage_row(n); element loads and modal coordinates c come from the flexible model at the
estimate (δ, cage) (eqs. 9, 13–19); the raceway deformation is u_r(ψ) = φ(ψ)·c (eq. 9/15) on the row's
radial channel.

Predicted strain: ``EstimateChunk.strain_pred`` when the estimator gives it, else h(δ, cage) + bias of
the sink's measurement model (the compiled model with a shared Newton matrix, to 1e-2 N; gauge gain or
position states of an estimator are not in the chunk and so not in this prediction).

Properties (``rerun.send_property``; ``flexbearing inspect`` lists them)
------------------------------------------------------------------------
``flexbearing`` (format, format_version, version), ``source`` (log path, sha256, sample rate [Hz],
gauges, time origin [ns], truth topics), ``bearing`` (name, rows, balls, pitch and ball diameters [m],
free contact angles [rad], the full geometry as JSON), ``ring_model`` (M, K, uniform shape, channels,
modal coordinates, provenance hash), ``display`` (fps [Hz], exaggeration [-], load_ref_N [N],
element-load chart scale [N per unit], timeline), ``runs`` (labels), ``run_<label>`` (samples, first and
last time [s], frames, ring M, measurement) and the caller's ``properties`` (each key a property; a dict
becomes its fields, anything else the field ``value``; values that are not numbers, strings or lists of
numbers are JSON-encoded).
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import re
import time
import uuid
from functools import partial
from pathlib import Path

import numpy as np

from ..formats._atomic import AtomicFile, AtomicWriter, json_default

log = logging.getLogger("flexbearing.replay.rrd")

__all__ = ["RecordingWriter", "TIMELINE", "FORMAT_NAME", "FORMAT_VERSION", "ELEMENT_CHART_N_PER_UNIT"]

#: Application id of every recording.
APP_ID = "flexbearing"
#: Value of the property field ``flexbearing.format``.
FORMAT_NAME = "flexbearing.recording"
FORMAT_VERSION = "1"
#: Name of the (duration) timeline: seconds from the log's first strain sample.
TIMELINE = "time"
#: Minimum span of buffered samples per ``send_columns`` call [s] (fewer, larger chunks).
FLUSH_S = 1.0
#: Element-load chart: newtons per chart unit on the y axis.
ELEMENT_CHART_N_PER_UNIT = 10.0
#: Points of the deformed-raceway polyline per revolution.
RACEWAY_POINTS = 180
#: Exaggerated deformation aimed at, as a fraction of the raceway radius (automatic exaggeration).
EXAGGERATION_TARGET = 0.08

_LOADS = ("Fx", "Fy", "Fz", "Mx", "My")
_DISP = ("dx", "dy", "dz", "gx", "gy")
_RESERVED_PROPS = {"flexbearing", "source", "bearing", "ring_model", "display", "runs", "RecordingInfo"}
_LABEL_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_-]*$")
_PALETTE = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75)]
_TRUTH_RGB = (20, 20, 20)
_MEASURED_RGB = (150, 150, 150)
_UNLOADED_RGB = (190, 190, 190)
#: Colour map of the element loads (0 → 1 of load_ref_N): dark blue, teal, yellow, red.
_CMAP = np.array([[40, 40, 150], [30, 160, 160], [240, 210, 40], [215, 30, 30]], float)


def _nice(x: float, mode: str) -> float:
    """1, 2 or 5 × 10^k: the largest not above x (``floor``) or the smallest not below (``ceil``); ``ceil1``:
    the smallest one-digit multiple of 10^k not below x."""
    if not (x > 0 and math.isfinite(x)):
        raise ValueError(f"cannot round {x!r} to a display scale")
    e = math.floor(math.log10(x))
    steps = list(range(1, 11)) if mode == "ceil1" else [1, 2, 5, 10]
    m = x / 10**e
    if mode == "floor":
        s = max(v for v in steps if v <= m * (1 + 1e-12))
    else:
        s = min(v for v in steps if v >= m * (1 - 1e-12))
    return float(s * 10**e)


def _colormap(u: np.ndarray) -> np.ndarray:
    """RGB uint8 (..., 3) for u in [0, 1] (clipped), piecewise linear through :data:`_CMAP`."""
    u = np.clip(np.asarray(u, float), 0.0, 1.0) * (len(_CMAP) - 1)
    i = np.minimum(np.floor(u).astype(int), len(_CMAP) - 2)
    w = (u - i)[..., None]
    return np.round(_CMAP[i] * (1 - w) + _CMAP[i + 1] * w).astype(np.uint8)


def _rgba(rgb) -> int:
    """Packed 0xRRGGBBAA (opaque)."""
    r, g, b = (int(v) for v in rgb)
    return (r << 24) | (g << 16) | (b << 8) | 0xFF


def _lighter(rgb, f=0.55):
    return tuple(int(round(c + (255 - c) * f)) for c in rgb)


#: The time a warning names ("... at t = 1.234 s", "from t = 0.500 s").
_WARN_T_RE = re.compile(r"\bt = (-?[0-9.]+(?:e[-+]?[0-9]+)?) s\b")


def _tcol(t: np.ndarray):
    import rerun as rr

    return rr.TimeColumn(TIMELINE, duration=np.round(np.asarray(t, float) * 1e9).astype(np.int64)
                         .astype("timedelta64[ns]"))


def _prop_value(v):
    """A property field value Rerun stores natively (number, string, bool, list of numbers), else JSON."""
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, (bool, int, float, str)):
        return v
    if isinstance(v, os.PathLike):
        return os.fspath(v)
    if isinstance(v, (list, tuple, np.ndarray)):
        a = np.asarray(v)
        if a.ndim == 1 and a.size and a.dtype.kind in "fiub":
            return a.astype(float if a.dtype.kind == "f" else a.dtype).tolist()
    return json.dumps(v, default=partial(json_default, fallback=str), sort_keys=True)


def _read_topics(lg, topics, t_end):
    """Topics of an open log, each concatenated as ``StrainLog.read_topic`` would (times after the previous
    message's, below ``t_end``), in one pass over the file instead of one per topic."""
    from ..formats._log import TopicBlock, _rel_times

    t0 = lg.time_origin_ns or 0
    hi = None if t_end is None else t0 + int(math.ceil(t_end * 1e9)) + 1
    parts: dict[str, list] = {tp: [] for tp in topics}
    last = {tp: -math.inf for tp in topics}
    for ch, msg in lg._src.iter_messages(list(topics), None, hi):
        b = lg._decode(ch, msg)
        t = _rel_times(b, t0)
        data = lg._topic_arrays(ch.topic, b, msg.log_time)
        keep = t > last[ch.topic]
        if t_end is not None:
            keep &= t < t_end
        if keep.any():
            last[ch.topic] = float(t[keep][-1])
            parts[ch.topic].append((t[keep], {k: v[keep] for k, v in data.items()}))
    out = {}
    for tp, bl in parts.items():
        out[tp] = (TopicBlock(np.concatenate([b[0] for b in bl]), {k: np.concatenate([b[1][k] for b in bl])
                                                                    for k in bl[0][1]})
                   if bl else TopicBlock(np.empty(0), {}))
    return out


class _Buffer:
    """Arrays appended per chunk, concatenated on :meth:`take`."""

    def __init__(self):
        self.parts: dict[str, list] = {}
        self.n = 0

    def add(self, **arrays):
        for k, v in arrays.items():
            self.parts.setdefault(k, []).append(v)

    def take(self) -> dict:
        out = {k: np.concatenate(v) for k, v in self.parts.items()}
        self.parts = {}
        self.n = 0
        return out


class _Sink:
    """The callback of one run: buffers its chunks and writes them to the recording (see the module docs)."""

    def __init__(self, writer: "RecordingWriter", label: str, measurement, color):
        self.w = writer
        self.label = label
        self.measurement, self.fast = writer._models(measurement)
        self.color = color
        self.n_samples = 0
        self.n_frames = 0
        self.t_first = None
        self.t_last = None
        self.seconds = 0.0
        self._buf = _Buffer()
        self._frames = _Buffer()
        self._last_frame = None
        self._c_prev = None
        self.has_strain = False
        self._style()

    # -- static styles -----------------------------------------------------------------------
    def _style(self, show_measured: bool = True):
        """Series names and colours (static; logged when the run is added and again at the close, when it is
        known which run shows the measured strain)."""
        import rerun as rr

        w, lab, c = self.w, self.label, self.color
        lc = _lighter(c)
        for name in _LOADS:
            w._static(f"/loads/{lab}/{name}", rr.SeriesLines(
                names=[f"{name} {lab}", f"{name} {lab} −2σ", f"{name} {lab} +2σ"],
                colors=[c, lc, lc], widths=[1.5, 0.75, 0.75]))
        w._static(f"/loads/{lab}/translation", rr.SeriesLines(
            names=[f"{d} {lab}" for d in _DISP[:3]], colors=[c, _lighter(c, 0.35), _lighter(c, 0.65)]))
        w._static(f"/loads/{lab}/tilt", rr.SeriesLines(
            names=[f"{d} {lab}" for d in _DISP[3:]], colors=[c, _lighter(c, 0.5)]))
        w._static(f"/loads/{lab}/cage", rr.SeriesLines(
            names=[f"cage row{r} {lab}" for r in range(w.n_rows)],
            colors=[_lighter(c, 0.6 * r / max(w.n_rows - 1, 1)) for r in range(w.n_rows)]))
        for g in range(w.n_gauges):
            w._static(f"/strain/g{g}/{lab}", rr.SeriesLines(
                names=[f"g{g} measured", f"g{g} predicted {lab}"], colors=[_MEASURED_RGB, c],
                widths=[1.0, 1.5], visible_series=[show_measured, True]))
        w._static(f"/strain/nis/{lab}", rr.SeriesLines(names=[f"NIS {lab}"], colors=[c]))

    # -- the callback ------------------------------------------------------------------------
    def __call__(self, chunk) -> None:
        t0 = time.perf_counter()
        try:
            self._add(chunk)
        finally:
            self.seconds += time.perf_counter() - t0

    def _add(self, chunk) -> None:
        from ..formats._estimates import _checked

        w = self.w
        w._check_open()
        where = f"{w.path}: run '{self.label}'"
        c = _checked(chunk, w.n_gauges, w.n_rows, where)
        t = c["t"]
        n = t.size
        if n == 0:
            return
        if self.t_last is not None and t[0] <= self.t_last:
            raise ValueError(f"{where}: EstimateChunk field 't': sample times must increase across "
                             f"chunks (t[0] = {t[0]} s after {self.t_last} s)")
        strain = self._optional(chunk, "strain", n, where)
        pred = self._optional(chunk, "strain_pred", n, where)
        if strain is None:
            strain = np.full((n, w.n_gauges), np.nan)
        else:
            self.has_strain = True
        if pred is None:  # predicted at the flush, in one batch
            pred = np.full((n, w.n_gauges), np.nan)
            todo = np.ones(n, bool)
        else:
            todo = np.zeros(n, bool)
        bias = c["bias"] if c["bias"] is not None else np.zeros((n, w.n_gauges))
        if self.t_first is None:
            self.t_first = float(t[0])
        self.t_last = float(t[-1])
        self.n_samples += n
        self._buf.add(t=t, loads=c["loads"], sigma=c["sigma_loads"], delta=c["delta"], cage=c["cage"],
                      nis=c["nis"], strain=strain, pred=pred, todo=todo, bias=bias)
        self._buf.n += n
        # frames: the first sample of each 1/fps interval
        k = np.floor(t * w.fps + 1e-6).astype(np.int64)
        new = np.empty(n, bool)
        new[0] = self._last_frame is None or k[0] != self._last_frame
        new[1:] = k[1:] != k[:-1]
        self._last_frame = int(k[-1])
        idx = np.flatnonzero(new)
        if idx.size:
            self._frames.add(t=t[idx], delta=c["delta"][idx], cage=c["cage"][idx])
        if t[-1] - self._buf.parts["t"][0][0] >= FLUSH_S:
            self.flush()

    @staticmethod
    def _optional(chunk, name, n, where):
        v = getattr(chunk, name, None)
        if v is None:
            return None
        a = np.asarray(v, dtype=np.float64)
        if a.ndim != 2 or a.shape[0] != n:
            raise ValueError(f"{where}: EstimateChunk field '{name}' must have shape (n, n_g) = ({n}, n_g), "
                             f"got {a.shape}")
        return a

    def _predict(self, delta, cage, bias):
        """h(δ, cage) + bias: the compiled model, Newton for the first sample (warm-started from the previous
        batch) and chord steps with its factored matrix for the others, to 1e-2 N; else the NumPy model."""
        if self.fast is not None:
            eps, cc, _, _ = self.fast.h_full(delta, cage, c0=self._c_prev, tol=1e-2, max_iter=50,
                                             shared_jacobian=True)
            if cc.shape[1]:
                self._c_prev = cc[-1]
        else:
            eps = self.measurement.h(delta, cage)
        return eps + bias

    # -- writing -----------------------------------------------------------------------------
    def flush(self) -> None:
        """Send the buffered samples and frames to the recording."""
        import rerun as rr

        w = self.w
        if self._buf.n:
            b = self._buf.take()
            todo = b["todo"]
            if todo.any():
                b["pred"][todo] = self._predict(b["delta"][todo], b["cage"][todo], b["bias"][todo])
            tc = [_tcol(b["t"])]
            lab = self.label
            L, S = b["loads"], b["sigma"]
            for i, name in enumerate(_LOADS):
                v = np.stack([L[:, i], L[:, i] - 2 * S[:, i], L[:, i] + 2 * S[:, i]], axis=1)
                w._send(f"/loads/{lab}/{name}", tc, rr.Scalars.columns(scalars=v))
            w._send(f"/loads/{lab}/translation", tc, rr.Scalars.columns(scalars=b["delta"][:, :3]))
            w._send(f"/loads/{lab}/tilt", tc, rr.Scalars.columns(scalars=b["delta"][:, 3:]))
            w._send(f"/loads/{lab}/cage", tc, rr.Scalars.columns(scalars=np.mod(b["cage"], w.spacing[None, :])))
            for g in range(w.n_gauges):
                w._send(f"/strain/g{g}/{lab}", tc,
                        rr.Scalars.columns(scalars=np.stack([b["strain"][:, g], b["pred"][:, g]], 1)))
            w._send(f"/strain/nis/{lab}", tc, rr.Scalars.columns(scalars=b["nis"]))
        if self._frames.parts:
            f = self._frames.take()
            self._write_frames(f["t"], f["delta"], f["cage"])

    def _frame_state(self, delta, cage):
        """Element loads (nf, N) [N], ball azimuths (nf, N) [rad] and modal coordinates (nf, n_c) [m] of the
        flexible model at the frames: the compiled Newton solve (to 1e-6 N) for c, then the contact law with
        the raceway at u = φ(ψ_n)·c (eqs. 1–12 with eq. 9); the NumPy solver when there is no compiled model."""
        from flexbearing.model import ball_state, kinematics, shapes

        meas = self.measurement
        if self.fast is None:
            fs = meas.state(delta, cage, tol=1e-6, max_iter=50)
            return fs.state.Q, fs.state.azimuth, fs.modal
        ring, balls = meas.ring, meas.balls
        if ring.n_coords == 0:
            st = ball_state(balls, delta, cage)
            return st.Q, st.azimuth, np.zeros((delta.shape[0], 0))
        _, c, _, _ = self.fast.h_full(delta, cage, tol=1e-6, max_iter=50)
        psi, _, _ = kinematics(balls, cage)
        Phi = shapes(psi, ring.M, ring.m0)  # (nf, N, n_sh)
        S = ring.selector(balls.row)  # (N, 2, n_ch)
        u = np.einsum("nec,fnj,fcj->fne", S, Phi, c.reshape(c.shape[0], len(ring.channels), ring.n_shapes))
        st = ball_state(balls, delta, cage, u_outer=u[..., 0], u_axial=u[..., 1])
        return st.Q, st.azimuth, c

    def _write_frames(self, t, delta, cage):
        meas = self.measurement
        Q, psi, modal = self._frame_state(delta, cage)
        w = self.w
        u = w._raceway_u(meas.ring, modal)  # (n_rows, nf, G)
        w._set_scales(Q, u)
        self.n_frames += t.size
        for r in range(w.n_rows):
            sl = slice(w.offsets[r], w.offsets[r + 1])
            w._send_raceway(f"/ring/row{r}/{self.label}/raceway", t, r, u[r], self.color)
            w._send_balls(f"/ring/row{r}/{self.label}/balls", t, r, psi[:, sl], Q[:, sl])
            w._send_chart(f"/element_loads/row{r}/{self.label}", t, psi[:, sl], Q[:, sl], self.color)

    def properties(self) -> dict:
        ring = self.measurement.ring
        return {"label": self.label, "n_samples": self.n_samples, "n_frames": self.n_frames,
                "t_first_s": self.t_first if self.t_first is not None else math.nan,
                "t_last_s": self.t_last if self.t_last is not None else math.nan,
                "ring_M": int(ring.M), "ring_K": int(ring.K), "ring_n_coords": int(ring.n_coords),
                "same_measurement_as_recording": self.measurement is self.w.measurement,
                "strain_prediction": "from the estimator when EstimateChunk.strain_pred is given, else "
                                     "h(delta, cage) + bias of this run's measurement model",
                "write_s": self.seconds}


class RecordingWriter(AtomicWriter):
    """Write a Rerun recording (``.rrd``) of one or more replays of a strain log, atomically.

    Parameters
    ----------
    out_path
        Target ``.rrd`` file (written under a temporary name in its folder, renamed on a clean exit).
    measurement
        The estimators' measurement model (:class:`flexbearing.model._measurement.StrainMeasurement`;
        e.g. ``build_ukf(cfg).measurement``): bearing, ring model and gauges of the geometry views, the
        element loads and the predicted strain of every run that does not bring its own.
    log_path
        The replayed strain log (MCAP): gauges, sample rate, time origin and truth topics; its path and
        sha256 go into the properties.
    fps
        Frame rate of the geometry (ring, balls, element loads) [Hz], > 0.
    exaggeration
        Factor f on the ring deformation in the ring view [-], > 0; None: automatic, the 1-2-5 value that
        brings the largest deformation (median over the frames of the first flushed second) to about
        :data:`EXAGGERATION_TARGET` of the raceway radius (stated in the property ``display``).
    properties
        Extra recording properties (estimator settings, ...); see the module docstring.
    surface_radius
        Radius of the gauge surface (the ring's outer radius) [m] in the ring view; None: the gauges' ring
        of the built-in FE study's default ring.

    Raises
    ------
    ValueError
        For a bad argument, a log that cannot be read (the message names the file), or Rerun disabled
        (``RERUN=off``).
    """

    def __init__(self, out_path, measurement, *, log_path, fps: float = 50.0, exaggeration: float | None = None,
                 properties: dict | None = None, surface_radius: float | None = None):
        import rerun as rr

        from flexbearing.model import StrainMeasurement

        self.path = Path(out_path)
        if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
            raise ValueError(f"{self.path}: fps must be a positive number [Hz], got {fps!r}")
        if exaggeration is not None and not (math.isfinite(exaggeration) and exaggeration > 0):
            raise ValueError(f"{self.path}: exaggeration must be a positive number or None, got {exaggeration!r}")
        if properties is not None and not isinstance(properties, dict):
            raise ValueError(f"{self.path}: properties must be a dict, got {type(properties).__name__}")
        properties = dict(properties or {})
        bad = sorted(set(map(str, properties)) & _RESERVED_PROPS)
        if bad:
            raise ValueError(f"{self.path}: properties {bad} are reserved (written by the recording writer)")
        if not self.path.parent.is_dir():
            raise ValueError(f"{self.path}: folder {self.path.parent} does not exist")
        if self.path.is_dir():
            raise ValueError(f"{self.path}: is a folder, not a file name for the recording")
        self.fps = float(fps)
        self._exaggeration = None if exaggeration is None else float(exaggeration)
        self._auto_exaggeration = exaggeration is None
        self._load_ref = None
        self._max_q = 0.0
        self._extra = properties
        self.measurement, self._fast = self._models(measurement, default=True)
        if not isinstance(self.measurement, StrainMeasurement):
            raise ValueError(f"{self.path}: measurement must be a StrainMeasurement, got "
                             f"{type(measurement).__name__}")
        self.log_path = Path(log_path)
        self._read_log()
        balls = self.measurement.balls
        self.offsets = [int(o) for o in balls.offsets]
        self.n_rows = len(self.offsets) - 1
        rows = balls.bearing.rows
        self.spacing = np.array([2 * math.pi / r.n_balls for r in rows])
        self.race_radius = np.array([r.outer_groove_center_radius + r.outer_groove_radius
                                     * math.cos(r.free_contact_angle) for r in rows])
        self.pitch_radius = np.array([0.5 * r.pitch_diameter for r in rows])
        self.ball_radius = np.array([0.5 * r.ball_diameter for r in rows])
        from flexbearing.model import RingGeometry

        self.surface_radius = float(RingGeometry().outer_radius if surface_radius is None else surface_radius)
        if self.n_gauges != self.measurement.n_gauges:
            raise ValueError(f"{self.log_path}: the log has {self.n_gauges} gauges, the measurement model "
                             f"{self.measurement.n_gauges}")
        self._sinks: dict[str, _Sink] = {}
        self._closed = False
        self.close_s = 0.0
        self.recording_id = str(uuid.uuid4())
        self._out = AtomicFile(self.path, None, inputs=(self.log_path,))
        try:
            self.rec = rr.RecordingStream(APP_ID, recording_id=self.recording_id, send_properties=True)
            if not self.rec.is_enabled():
                raise ValueError(f"{self.path}: Rerun logging is disabled (RERUN=off in the environment); "
                                 "unset it to write a recording")
            self.rec.save(self._out.tmp)
            self.rec.send_recording_name(f"{self.log_path.name}")
            if self.time_origin_ns is not None:
                self.rec.send_recording_start_time_nanos(int(self.time_origin_ns))
            self._static_geometry()
        except BaseException:
            self.abort()
            raise

    # -- set-up ------------------------------------------------------------------------------
    def _models(self, measurement, default=False):
        """(StrainMeasurement, FastStrainMeasurement or None) from a measurement model (or None: ours)."""
        import dataclasses

        from flexbearing.estimator import FastStrainMeasurement
        from flexbearing.model import StrainMeasurement

        if measurement is None:
            if default:
                raise ValueError(f"{self.path}: measurement is required")
            return self.measurement, self._fast
        if isinstance(measurement, FastStrainMeasurement):
            return measurement.measurement, measurement
        try:
            m = measurement
            if getattr(m.strain, "G_rz_dz", None) is not None:
                # the axial derivative of the influence serves only the gauge-position states, which the
                # prediction does not use: without it the compiled h is about 30 % faster, same strain
                m = StrainMeasurement(m.balls, m.ring, dataclasses.replace(m.strain, G_rz_dz=None))
            fast = FastStrainMeasurement(m, theta="table")
        except ValueError:  # a ring model the compiled kernel does not support: NumPy model
            fast = None
        except AttributeError:
            raise ValueError(f"{self.path}: measurement must be a StrainMeasurement, got "
                             f"{type(measurement).__name__}") from None
        return measurement, fast

    def _read_log(self):
        from ..formats._log import LogError, open_log
        from ..pipeline._replay import file_sha256

        p = self.log_path
        if not p.is_file():
            raise FileNotFoundError(f"{p}: no such file (the log of the recording)")
        try:
            with open_log(p) as lg:
                meta = lg.metadata
                self.topics = sorted(t.name for t in lg.topics if t.messages)
                self.time_origin_ns = lg.time_origin_ns
                self.n_gauges = int(lg.n_gauges)
                self.sample_rate_hz = (float(meta.sample_rate_hz) if meta is not None
                                       else 1.0 / lg.period)
                self.gauges = ([{"name": g.name, "azimuth_rad": g.azimuth_rad, "row": g.row, "axial_m": g.axial_m}
                                for g in meta.gauges] if meta is not None else None)
                self.log_meta = ({"bearing": meta.bearing, "scenario": meta.scenario, "seed": meta.seed,
                                  "truth_model": meta.truth_model} if meta is not None else {})
        except LogError as e:
            raise ValueError(f"{p}: cannot read the log for the recording: {e}") from None
        self.log_sha256 = file_sha256(p)
        if self.gauges is None:
            lay = self.measurement.strain.layout
            self.gauges = [{"name": (lay.names[g] if lay.names else f"g{g}"), "azimuth_rad": float(lay.azimuth[g]),
                            "row": int(lay.row[g]), "axial_m": float(lay.z[g])} for g in range(lay.n)]

    # -- low-level writing -------------------------------------------------------------------
    def _send(self, path, indexes, columns):
        self.rec.send_columns(path, indexes=indexes, columns=columns, strict=True)

    def _static(self, path, *archetypes):
        self.rec.log(path, *archetypes, static=True, strict=True)

    def _check_open(self):
        if self._closed:
            raise ValueError(f"{self.path}: recording writer is closed")

    def _static_geometry(self):
        import rerun as rr

        ang = np.linspace(0, 2 * np.pi, RACEWAY_POINTS + 1)
        circle = np.stack([np.cos(ang), np.sin(ang)], -1)
        for r in range(self.n_rows):
            self._static(f"/ring/row{r}/raceway_nominal",
                         rr.LineStrips2D([circle * self.race_radius[r]], colors=[(120, 120, 120)], radii=[1.5e-4]))
            self._static(f"/ring/row{r}/outer_surface",
                         rr.LineStrips2D([circle * self.surface_radius], colors=[(170, 170, 170)], radii=[1.5e-4]))
            gs = [(g, d) for g, d in enumerate(self.gauges) if int(d["row"]) == r]
            if gs:
                a = np.array([d["azimuth_rad"] for _, d in gs])
                pos = self.surface_radius * np.stack([np.cos(a), np.sin(a)], -1)
                self._static(f"/ring/row{r}/gauges", rr.Points2D(
                    pos, radii=[1.5e-3] * len(gs), colors=[(0, 150, 60)] * len(gs),
                    labels=[f"g{g} {d['name']}" for g, d in gs], show_labels=True))

    # -- geometry ----------------------------------------------------------------------------
    def _raceway_u(self, ring, modal):
        """Radial deformation u_r(ψ) (n_rows, nf, G) [m] of each row's raceway on the display grid (eq. 9)."""
        from flexbearing.model import shapes

        nf = modal.shape[0]
        G = RACEWAY_POINTS
        if ring.n_coords == 0:
            return np.zeros((self.n_rows, nf, G + 1))
        psi = np.linspace(0, 2 * np.pi, G + 1)
        Phi = shapes(psi, ring.M, ring.m0)  # (G+1, n_sh)
        c = modal.reshape(nf, len(ring.channels), ring.n_shapes)
        out = []
        for r in range(self.n_rows):
            S = ring.selector(np.array([r]))[0, 0]  # (n_ch,) channels moving row r radially
            out.append(np.einsum("fcj,c,gj->fg", c, S, Phi))
        return np.stack(out)

    def _set_scales(self, Q, u):
        """Automatic display scales from the first frames (medians over frames, robust to an acquisition
        transient): load_ref_N = one-digit ceiling of 1.25 × the largest element load, the exaggeration the
        1-2-5 floor that brings the largest deformation to EXAGGERATION_TARGET of the raceway radius."""
        self._max_q = max(self._max_q, float(np.max(Q, initial=0.0)))
        if self._load_ref is None and Q.size:
            self._load_ref = _nice(max(1.25 * float(np.median(Q.max(axis=1))), 100.0), "ceil1")
        if self._exaggeration is None and u.size:
            umax = max(float(np.median(np.abs(u).max(axis=(0, 2)))), 1e-7)
            self._exaggeration = _nice(EXAGGERATION_TARGET * float(self.race_radius.mean()) / umax, "floor")

    def _send_raceway(self, path, t, r, u, color):
        import rerun as rr

        psi = np.linspace(0, 2 * np.pi, u.shape[1])
        rad = self.race_radius[r] + self._exaggeration * u  # (nf, G+1)
        strips = np.stack([rad * np.cos(psi), rad * np.sin(psi)], -1).astype(np.float32)  # (nf, G+1, 2)
        cols = rr.LineStrips2D.columns(strips=strips, colors=np.full(len(strips), _rgba(color), np.uint32),
                                       radii=np.full(len(strips), 2.5e-4, np.float32))
        self._send(path, [_tcol(t)], cols)

    def _send_balls(self, path, t, r, psi, Q):
        import pyarrow as pa
        import rerun as rr

        nf, Z = Q.shape
        pos = (self.pitch_radius[r] * np.stack([np.cos(psi), np.sin(psi)], -1).reshape(-1, 2)).astype(np.float32)
        q = np.ascontiguousarray(Q, dtype=np.float64).reshape(-1)
        u = q / self._load_ref
        rad = (self.ball_radius[r] * (0.45 + 0.55 * np.clip(u, 0, 1))).astype(np.float32)
        col = np.where((q > 0)[:, None], _colormap(u), np.array(_UNLOADED_RGB, np.uint8))
        cols = [*rr.Points2D.columns(positions=pos, radii=rad, colors=col).partition([Z] * nf),
                *rr.AnyValues.columns(azimuth_rad=pa.array(np.mod(psi, 2 * np.pi).reshape(-1)),
                                      load_N=pa.array(q)).partition([Z] * nf)]
        self._send(path, [_tcol(t)], cols)

    def _send_chart(self, path, t, psi, Q, color):
        import pyarrow as pa
        import rerun as rr

        nf, Z = Q.shape
        a = np.mod(psi, 2 * np.pi)
        o = np.argsort(a, axis=1)
        a = np.take_along_axis(a, o, 1)
        q = np.take_along_axis(Q, o, 1)
        xy = np.stack([np.degrees(a), -q / ELEMENT_CHART_N_PER_UNIT], -1).astype(np.float32)  # (nf, Z, 2)
        cols = [*rr.LineStrips2D.columns(strips=xy, colors=np.full(nf, _rgba(color), np.uint32),
                                         radii=np.full(nf, 0.8, np.float32)),
                *rr.Points2D.columns(positions=xy.reshape(-1, 2), colors=np.full(nf * Z, _rgba(color), np.uint32),
                                     radii=np.full(nf * Z, 2.0, np.float32)).partition([Z] * nf),
                *rr.AnyValues.columns(azimuth_rad=pa.array(a.reshape(-1)), load_N=pa.array(
                    np.ascontiguousarray(q, np.float64).reshape(-1))).partition([Z] * nf)]
        self._send(path, [_tcol(t)], cols)

    # -- public API --------------------------------------------------------------------------
    def sink(self, label: str, measurement=None) -> _Sink:
        """The callback of one run, ``callable(EstimateChunk) -> None``; its series go to ``/loads/<label>/``.

        ``label``: letters, digits, ``_``, ``-`` (starting with a letter), not ``truth``, once per
        recording. ``measurement``: the run's own measurement model (another ring model M, ...) for its
        element loads, deformation and predicted strain; None: the recording's.
        """
        self._check_open()
        if not isinstance(label, str) or not _LABEL_RE.match(label) or label in ("truth", "measured", "nis"):
            raise ValueError(f"{self.path}: run label {label!r}: use letters, digits, '_' and '-', starting "
                             "with a letter, not 'truth', 'measured' or 'nis'")
        if label in self._sinks:
            raise ValueError(f"{self.path}: run label {label!r} is already used in this recording")
        s = _Sink(self, label, measurement, _PALETTE[len(self._sinks) % len(_PALETTE)])
        if s.measurement.n_gauges != self.n_gauges:
            raise ValueError(f"{self.path}: run '{label}': the measurement model has {s.measurement.n_gauges} "
                             f"gauges, the log {self.n_gauges}")
        self._sinks[label] = s
        return s

    def add_warnings(self, label: str, warnings) -> int:
        """The run's warnings (sensor health, recoveries: ``summary["warnings"]``) as a text log under
        ``/warnings/<label>``, each at the time it names (``t = X s``), else at the run's first sample; returns
        how many were logged."""
        import rerun as rr

        self._check_open()
        lines = [str(w) for w in warnings or ()]
        if not lines:
            return 0
        t0 = self._sinks[label].t_first if label in self._sinks and self._sinks[label].t_first is not None else 0.0
        ts = []
        for w in lines:
            m = _WARN_T_RE.search(w)
            ts.append(float(m.group(1)) if m else t0)
        order = np.argsort(ts, kind="stable")
        self._send(f"/warnings/{label}", [_tcol(np.asarray(ts)[order])],
                   rr.TextLog.columns(text=[lines[i] for i in order], level=["WARN"] * len(lines)))
        return len(lines)

    @property
    def exaggeration(self) -> float | None:
        """The factor on the ring deformation (None until the first frame when automatic)."""
        return self._exaggeration

    def timing(self) -> dict:
        """Seconds spent writing: per run (its callbacks) and in closing (truth, blueprint, footer)."""
        return {"runs": {k: {"seconds": s.seconds, "samples": s.n_samples} for k, s in self._sinks.items()},
                "close_s": self.close_s,
                "total_s": sum(s.seconds for s in self._sinks.values()) + self.close_s}

    def close(self) -> None:
        """Flush the runs, write truth, blueprint and properties, close the stream and rename the file."""
        if self._closed:
            return
        t0 = time.perf_counter()
        try:
            super().close()
        finally:
            self.close_s = time.perf_counter() - t0

    def _finish(self) -> None:
        """Flush the runs, write truth, chart axes, properties and blueprint, close the stream."""
        shown = False
        for s in self._sinks.values():
            s.flush()
            s._style(show_measured=s.has_strain and not shown)
            shown |= s.has_strain
        self._write_truth()
        self._chart_axes()
        self._write_properties()
        self.rec.send_blueprint(self._blueprint(), make_active=True, make_default=True)
        self.rec.flush()
        self.rec.disconnect()

    def abort(self) -> None:
        """Discard the temporary file; any file already at the target path is left untouched."""
        rec = getattr(self, "rec", None)
        if not self._closed and rec is not None:
            with contextlib.suppress(Exception):
                rec.disconnect()
        super().abort()

    # -- truth -------------------------------------------------------------------------------
    def _t_limit(self) -> float:
        ends = [s.t_last for s in self._sinks.values() if s.t_last is not None]
        return max(ends) + 0.5 / self.sample_rate_hz if ends else math.inf

    def _write_truth(self):
        import rerun as rr

        from ..formats._log import LogError, open_log

        truth = [t for t in self.topics if t.startswith("/truth/")]
        if not truth:
            return
        t_end = self._t_limit()
        t_end = None if math.isinf(t_end) else t_end
        try:
            with open_log(self.log_path) as lg:
                blocks = _read_topics(lg, truth, t_end)
                if "/truth/loads" in truth:
                    b = blocks["/truth/loads"]
                    if b.t.size:
                        for name in _LOADS:
                            self._static(f"/truth/loads/{name}", rr.SeriesLines(names=[f"{name} truth"],
                                                                                colors=[_TRUTH_RGB]))
                            self._send(f"/truth/loads/{name}", [_tcol(b.t)],
                                       rr.Scalars.columns(scalars=b.data[name.lower()]))
                if "/truth/displacement" in truth:
                    b = blocks["/truth/displacement"]
                    if b.t.size:
                        for path, names in (("/truth/translation", _DISP[:3]), ("/truth/tilt", _DISP[3:])):
                            self._static(path, rr.SeriesLines(
                                names=[f"{d} truth" for d in names],
                                colors=[_lighter(_TRUTH_RGB, 0.3 * i) for i in range(len(names))]))
                            self._send(path, [_tcol(b.t)],
                                       rr.Scalars.columns(scalars=np.stack([b.data[d] for d in names], 1)))
                rows_t, rows_a = self._truth_cage_rows(lg)
                if "/truth/cage" in truth:
                    b = blocks["/truth/cage"]
                    if b.t.size:
                        self._static("/truth/cage/row0", rr.SeriesLines(names=["cage row0 truth"], colors=[_TRUTH_RGB]))
                        self._send("/truth/cage/row0", [_tcol(b.t)],
                                   rr.Scalars.columns(scalars=np.mod(b.data["angle_rad"], self.spacing[0])))
                if rows_t is not None:
                    keep = rows_t < (t_end if t_end is not None else math.inf)
                    for r in range(1 if "/truth/cage" in truth else 0, self.n_rows):
                        if keep.any():
                            self._static(f"/truth/cage/row{r}", rr.SeriesLines(names=[f"cage row{r} truth"],
                                                                              colors=[_TRUTH_RGB]))
                            self._send(f"/truth/cage/row{r}", [_tcol(rows_t[keep])],
                                       rr.Scalars.columns(scalars=np.mod(rows_a[keep, r], self.spacing[r])))
                if "/truth/element_loads" in truth:
                    self._truth_elements(blocks, rows_t, rows_a)
        except LogError as e:
            raise ValueError(f"{self.log_path}: cannot read the truth topics for the recording: {e}") from None

    def _truth_cage_rows(self, lg):
        """Per-row truth cage angles (times (m,), angles (m, n_rows) [rad]) from the ``flexbearing.truth``
        record, or None."""
        rec = lg.read_metadata().get("flexbearing.truth", {})
        try:
            t = np.asarray(json.loads(rec["cage_t_s"]), float)
            a = np.asarray(json.loads(rec["cage_angle_rows_rad"]), float).T
        except (KeyError, ValueError, TypeError):
            return None, None
        if a.ndim != 2 or a.shape != (t.size, self.n_rows):
            log.warning("%s: record 'flexbearing.truth': cage angles of shape %s do not match %d rows; "
                        "ignored", self.log_path, a.shape, self.n_rows)
            return None, None
        return t, a

    def _truth_elements(self, blocks, rows_t, rows_a):
        b = blocks["/truth/element_loads"]
        if not b.t.size:
            return
        load = b.data["load"]  # (m, n_rows, Z)
        Z = [self.offsets[r + 1] - self.offsets[r] for r in range(self.n_rows)]
        if load.shape[1] != self.n_rows or any(load.shape[2] != z for z in Z):
            log.warning("%s: /truth/element_loads has shape %s per sample, the bearing (%d rows, %s balls): "
                        "not drawn", self.log_path, load.shape[1:], self.n_rows, Z)
            return
        if rows_t is not None:
            cage = np.stack([np.interp(b.t, rows_t, np.unwrap(rows_a[:, r])) for r in range(self.n_rows)], 1)
        elif "/truth/cage" in self.topics:
            log.warning("%s: no per-row truth cage angles (record 'flexbearing.truth'): the truth balls of "
                        "every row are placed with the /truth/cage angle (row 0)", self.log_path)
            c = blocks["/truth/cage"]
            a0 = np.interp(b.t, c.t, np.unwrap(c.data["angle_rad"]))
            cage = np.repeat(a0[:, None], self.n_rows, 1)
        else:
            log.warning("%s: /truth/element_loads without truth cage angles: not drawn", self.log_path)
            return
        k = np.floor(b.t * self.fps + 1e-6).astype(np.int64)
        idx = np.flatnonzero(np.r_[True, k[1:] != k[:-1]])
        t, load, cage = b.t[idx], load[idx], cage[idx]
        az0 = self.measurement.balls.azimuth0
        self._max_q = max(self._max_q, float(load.max(initial=0.0)))
        if self._load_ref is None:
            self._load_ref = _nice(max(1.25 * float(np.median(load.reshape(load.shape[0], -1).max(axis=1))),
                                       100.0), "ceil1")
        for r in range(self.n_rows):
            sl = slice(self.offsets[r], self.offsets[r + 1])
            psi = az0[sl][None, :] + cage[:, r:r + 1]
            self._send_balls(f"/ring/row{r}/truth/balls", t, r, psi, load[:, r])
            self._send_chart(f"/element_loads/row{r}/truth", t, psi, load[:, r], _TRUTH_RGB)

    def _chart_axes(self):
        import rerun as rr

        qmax = max(self._max_q, 100.0)
        step = _nice(qmax / 4, "ceil")
        top = step * math.ceil(qmax / step)
        yt = -top / ELEMENT_CHART_N_PER_UNIT
        for r in range(self.n_rows):
            lines = [np.array([[0.0, 0.0], [360.0, 0.0]]), np.array([[0.0, 0.0], [0.0, yt]])]
            pts, labels = [], []
            for d in range(0, 361, 90):
                lines.append(np.array([[d, 0.0], [d, 4.0]]))
                pts.append([d, 12.0])
                labels.append(f"{d}°")
            q = step
            while q <= top * (1 + 1e-9):
                y = -q / ELEMENT_CHART_N_PER_UNIT
                lines.append(np.array([[0.0, y], [360.0, y]]))
                pts.append([-20.0, y])
                labels.append(f"{q:g} N")
                q += step
            self._static(f"/element_loads/row{r}/axes",
                         rr.LineStrips2D(lines, colors=[(200, 200, 200)] * len(lines), radii=[0.3] * len(lines)),
                         rr.Points2D(pts, labels=labels, show_labels=True, radii=[0.1] * len(pts),
                                     colors=[(90, 90, 90)] * len(pts)))
        self._chart_top = yt

    # -- properties and blueprint ------------------------------------------------------------
    def _send_prop(self, name: str, fields: dict):
        import rerun as rr

        vals = {str(k): _prop_value(v) for k, v in fields.items() if v is not None}
        if vals:
            self.rec.send_property(name, rr.AnyValues(**vals))

    def _write_properties(self):
        from flexbearing import __version__
        from flexbearing.model import bearing_to_dict

        balls = self.measurement.balls
        b = balls.bearing
        ring = self.measurement.ring
        self._send_prop("flexbearing", {"format": FORMAT_NAME, "format_version": FORMAT_VERSION,
                                        "version": __version__, "writer": "flexbearing.replay.views._rrd"})
        self._send_prop("source", {"log_path": str(self.log_path), "log_sha256": self.log_sha256,
                                   "sample_rate_hz": self.sample_rate_hz, "n_gauges": self.n_gauges,
                                   "time_origin_ns": self.time_origin_ns,
                                   "truth_topics": json.dumps([t for t in self.topics if t.startswith("/truth/")]),
                                   "gauges": json.dumps(self.gauges), **{k: v for k, v in self.log_meta.items()}})
        self._send_prop("bearing", {
            "name": b.name, "n_rows": len(b.rows), "row_names": json.dumps([r.name for r in b.rows]),
            "n_balls": [r.n_balls for r in b.rows], "pitch_diameter_m": [r.pitch_diameter for r in b.rows],
            "ball_diameter_m": [r.ball_diameter for r in b.rows],
            "free_contact_angle_rad": [r.free_contact_angle for r in b.rows],
            "raceway_radius_m": self.race_radius.tolist(), "geometry": json.dumps(bearing_to_dict(b), default=str)})
        self._send_prop("ring_model", {
            "M": int(ring.M), "K": int(ring.K), "uniform_shape": bool(ring.m0), "n_coords": int(ring.n_coords),
            "channels": json.dumps([list(c) for c in ring.channels]), "variant": ring.meta.get("variant", ""),
            "arrays_sha256": ring.meta.get("arrays_sha256", ""),
            "strain_model": "direction-resolved" if self.measurement.strain.G_rz is not None else "nominal direction"})
        self._send_prop("display", {
            "timeline": TIMELINE, "timeline_unit": "s from the first /strain sample of the log",
            "fps_hz": self.fps,
            "exaggeration": self._exaggeration if self._exaggeration is not None else math.nan,
            "exaggeration_automatic": self._auto_exaggeration,
            "load_ref_N": self._load_ref if self._load_ref is not None else math.nan,
            "element_chart_N_per_unit": ELEMENT_CHART_N_PER_UNIT,
            "element_chart": "x = azimuth [deg] in [0, 360), y = -Q / element_chart_N_per_unit",
            "ring_view": "x, y [m] of the bearing frame; raceway R + exaggeration * u_r(psi)"})
        self._send_prop("runs", {"labels": json.dumps(list(self._sinks))})
        for lab, s in self._sinks.items():
            self._send_prop(f"run_{lab}", s.properties())
        for k, v in self._extra.items():
            self._send_prop(str(k), v if isinstance(v, dict) else {"value": v})

    def _blueprint(self):
        import rerun.blueprint as rrb

        labels = list(self._sinks)
        truth = any(t.startswith("/truth/") for t in self.topics)

        def ts(name, paths):
            return rrb.TimeSeriesView(name=name, origin="/", contents=[f"+ {p}" for p in paths])

        units = dict(zip(_LOADS, ("N", "N", "N", "N m", "N m")))
        loads = rrb.Grid(*[ts(f"{n} [{units[n]}]", [f"/loads/{lab}/{n}" for lab in labels] + [f"/truth/loads/{n}"])
                           for n in _LOADS], name="Loads")
        disp = rrb.Grid(ts("translation dx, dy, dz [m]", [f"/loads/{lab}/translation" for lab in labels]
                           + ["/truth/translation"]),
                        ts("tilt gx, gy [rad]", [f"/loads/{lab}/tilt" for lab in labels] + ["/truth/tilt"]),
                        ts("cage phase mod ball spacing [rad]", [f"/loads/{lab}/cage" for lab in labels]
                           + ["/truth/cage/**"]), name="Displacement, cage")
        row_names = [r.name for r in self.measurement.balls.bearing.rows]
        f = self._exaggeration
        ex = f"deformation ×{f:g}" if f is not None else ""
        ring_rows = []
        for lab in labels or [None]:
            views = []
            for r in range(self.n_rows):
                paths = [f"/ring/row{r}/raceway_nominal", f"/ring/row{r}/outer_surface", f"/ring/row{r}/gauges"]
                if lab is not None:
                    paths.append(f"/ring/row{r}/{lab}/**")
                if truth:
                    paths.append(f"/ring/row{r}/truth/**")
                views.append(rrb.Spatial2DView(name=f"ring row{r} {row_names[r]} ({lab or 'truth'}; {ex})",
                                               origin="/", contents=[f"+ {p}" for p in paths]))
            ring_rows.append(rrb.Horizontal(*views))
        ring = rrb.Vertical(*ring_rows, name="Ring")
        top = getattr(self, "_chart_top", -100.0)
        elem = rrb.Vertical(*[rrb.Spatial2DView(
            name=f"element loads row{r} {row_names[r]} (x: azimuth [deg], y: load)", origin=f"/element_loads/row{r}",
            visual_bounds=rrb.VisualBounds2D(x_range=[-30.0, 370.0], y_range=[top * 1.1, 20.0]))
            for r in range(self.n_rows)], name="Element loads")
        strain = rrb.Grid(*[ts(f"g{g} {self.gauges[g]['name']} [m/m]", [f"/strain/g{g}/**"])
                            for g in range(self.n_gauges)],
                          ts("NIS", [f"/strain/nis/{lab}" for lab in labels]), name="Strain")
        return rrb.Blueprint(rrb.Tabs(loads, ring, elem, strain, disp), collapse_panels=False)
