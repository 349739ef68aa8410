"""Sensor health of a strain log: the checks that keep a damaged sensor from giving a confident wrong answer.

The reader masks what is visibly broken sample by sample (NaN, inf, saturation). Some failures look like valid
numbers: a gauge stuck at a constant, a log without signal, a unit mix-up, a shaft speed that is not the
bearing's. They are found here from the strain itself:

* **stuck or flat gauge**: over the first window of usable data (``window_s``) a gauge whose peak-to-peak is
  below ``FLAT_ABS`` or below ``FLAT_REL`` × the median of the others, and, during the run, a gauge repeating
  one value exactly for ``STUCK_S`` (:class:`GaugeMonitor`). Such a gauge is masked and named; the estimators
  go on with the others, exactly as for a NaN gauge.
* **no usable signal**: every gauge dead (NaN, saturated), stuck or flat over the whole log; an error
  (:class:`UnusableLogError`), with the likely cause when the magnitude points at a unit mix-up (strain in
  microstrain stored as m/m saturates every sample; strain in m/m stored as microstrain is 1e6 too small).
* **shaft speed against the ball-pass frequency**: the rolling elements pass each gauge at
  ``f = Z ρ |ω| / 2π`` (outer-race ball-pass frequency, ρ the cage ratio). The dominant line of the strain's
  first difference (the difference removes the load's slow variation) is compared with the shaft's: a speed
  off by more than ``SPEED_TOL`` (a zero speed while the strain shows rotation, a doubled speed) is warned,
  and where the line is clear (prominence ≥ ``PROMINENCE``) the cage is tracked from the strain's speed
  (:class:`StrainSpeed`), with the sign of the shaft's speed (positive when the shaft says 0).
* **sample rate**: the median sample interval against the metadata's rate (``RATE_TOL``).

Everything here reads the strain through :class:`~flexbearing.replay.formats._log.StrainLog`; nothing is
written.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ._log import LogError

__all__ = ["GaugeMonitor", "HealthReport", "StrainSpeed", "UnusableLogError", "ball_pass_line", "check_health",
           "gauge_label"]

#: Peak-to-peak below which a gauge is flat whatever the others do [m/m] (0.001 microstrain: no real gauge
#: with its amplifier noise is this quiet).
FLAT_ABS = 1e-9
#: Peak-to-peak, relative to the median of the other gauges, below which a gauge is flat [-].
FLAT_REL = 1e-3
#: A gauge repeating exactly one value this long [s] is stuck: 20 samples at 2 kHz; with 1 microstrain of noise even a
#: 16-bit converter repeats a value 20 times in a row with a probability below 1e-25.
STUCK_S = 0.01
#: Relative disagreement of the shaft speed with the strain's ball-pass speed that is warned [-].
SPEED_TOL = 0.10
#: Ball-pass line power over the spectrum's median needed to call the strain's speed clear [-].
PROMINENCE = 20.0
#: Width of the running median that gives the spectrum's floor around a line [bins].
_FLOOR_BINS = 41
#: Lowest ball-pass frequency searched [Hz]: below it the load's own variation dominates.
F_MIN_HZ = 10.0
#: Relative deviation of the measured sample interval from the metadata's that is warned [-].
RATE_TOL = 0.01


class UnusableLogError(LogError):
    """The log has no usable strain signal (every gauge dead, stuck or flat), with the likely cause."""


def ball_pass_line(x: np.ndarray, fs: float) -> tuple[float, float]:
    """Dominant line of the strain's first difference above :data:`F_MIN_HZ`: (frequency [Hz], prominence [-]).

    ``x`` (n, G) finite strain of the usable gauges. Each gauge's spectrum is normalised before the sum so that
    a gauge in the load zone does not drown the others; the peak is refined by a parabola through the log
    power of its three bins (Hann window). Prominence: the line's power over the spectrum's floor around it (a
    running median over 41 bins, so that the difference's f² tilt of the noise does not hide a low line).

    The difference weights a line at f by f², so narrow ball pulses can make a harmonic the highest line: a
    line at the peak's 1/m (m = 4, 3, 2; the lowest first) that is itself prominent and holds at least a tenth of
    the power the difference leaves a fundamental (1/m² of the peak's) is taken as the fundamental instead.
    """
    if x.shape[0] < 64 or x.shape[1] == 0:
        return math.nan, 0.0
    d = np.diff(x, axis=0)
    d = d - d.mean(0)
    S = np.abs(np.fft.rfft(d * np.hanning(d.shape[0])[:, None], axis=0)) ** 2
    f = np.fft.rfftfreq(d.shape[0], 1.0 / fs)
    band = (f > F_MIN_HZ) & (f < 0.4 * fs)
    if band.sum() < 8:
        return math.nan, 0.0
    tot = S[band].sum(0)
    tot[tot <= 0] = 1.0
    s = (S / tot).sum(1)
    # the floor around each bin (the difference tilts white noise by f²): a line is judged against its neighbours
    from scipy.ndimage import median_filter

    floor = median_filter(s, size=_FLOOR_BINS, mode="nearest")
    floor[floor <= 0] = np.inf
    r = np.where(band, s / floor, 0.0)
    k = int(np.argmax(r))
    df = float(f[1] - f[0])
    for m in (4, 3, 2):  # the subharmonic check of the docstring
        c = int(round(f[k] / m / df))
        lo, hi = max(c - 2, 0), min(c + 3, s.size)
        if hi <= lo or f[c] <= F_MIN_HZ:
            continue
        j = lo + int(np.argmax(r[lo:hi]))
        if r[j] >= PROMINENCE and s[j] >= 0.1 * s[k] / m**2:
            k = j
            break
    prom = float(r[k])
    if 0 < k < s.size - 1 and s[k - 1] > 0 and s[k + 1] > 0:
        a, b, c = np.log(s[k - 1]), np.log(s[k]), np.log(s[k + 1])
        den = a - 2 * b + c
        off = 0.5 * (a - c) / den if den < 0 else 0.0
        return float(f[k] + off * df), prom
    return float(f[k]), prom


@dataclass
class HealthReport:
    """What :func:`check_health` found in a log's first window of usable data."""

    #: Gauges (0-based) stuck or flat from the start: masked for the whole run.
    flat_gauges: tuple[int, ...] = ()
    #: Gauges without any valid sample (NaN, saturated) in the window (already masked by the reader).
    dead_gauges: tuple[int, ...] = ()
    #: Median shaft speed over the window [rad/s] (NaN without shaft data).
    shaft_speed_rad_s: float = math.nan
    #: The strain's ball-pass line [Hz] and its prominence [-] (NaN, 0: none found).
    ball_pass_hz: float = math.nan
    prominence: float = 0.0
    #: Shaft speed that the ball-pass line implies [rad/s], signed as the shaft (NaN: no clear line).
    strain_speed_rad_s: float = math.nan
    #: The shaft speed disagrees with the strain (see the module docstring): the cage is tracked from the strain.
    track_speed_from_strain: bool = False
    #: Start and end of the window examined [s].
    window: tuple[float, float] = (math.nan, math.nan)
    #: One line per finding, naming the gauge or topic.
    warnings: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        def num(v):
            return None if isinstance(v, float) and not math.isfinite(v) else v

        return {"flat_gauges": list(self.flat_gauges), "dead_gauges": list(self.dead_gauges),
                "shaft_speed_rad_s": num(self.shaft_speed_rad_s), "ball_pass_hz": num(self.ball_pass_hz),
                "prominence": self.prominence, "strain_speed_rad_s": num(self.strain_speed_rad_s),
                "track_speed_from_strain": self.track_speed_from_strain,
                "window_s": [num(v) for v in self.window], "warnings": list(self.warnings)}


def gauge_label(names, g: int) -> str:
    """``gauge 3 (outboard@270)``: the index the outputs use and the log's own name for the gauge."""
    name = names[g] if g < len(names) else ""
    return f"gauge {g}" + (f" ({name})" if name and name != f"g{g}" else "")


def _gauge_name(log, g: int) -> str:
    return gauge_label([gg.name for gg in (getattr(getattr(log, "metadata", None), "gauges", None) or ())], g)


def check_health(log, *, n_balls: int | None = None, cage_ratio: float | None = None,
                 window_s: float = 1.0, max_windows: int | None = None) -> HealthReport:
    """Sensor health of an open :class:`StrainLog` from its first window of usable data (module docstring).

    ``n_balls`` and ``cage_ratio`` (the bearing's Z and ρ) enable the speed check. Windows of ``window_s`` are
    read from the start until one has a usable gauge; when none has (the whole log, or ``max_windows``), an
    :class:`UnusableLogError` naming the log and the likely cause.
    """
    fs = float(log.metadata.sample_rate_hz) if log.metadata is not None else float(log.sample_rate_hz)
    need = max(int(round(window_s * fs)), 64)
    G = log.n_gauges
    rep = HealthReport()
    buf_x, buf_v, buf_t, buf_w, n = [], [], [], [], 0
    seen = 0
    finite_any = np.zeros(G, bool)
    sat_all = np.ones(G, bool)
    absmax = np.zeros(G)
    windows = 0

    def evaluate() -> bool:
        x = np.concatenate(buf_x)
        v = np.concatenate(buf_v)
        t = np.concatenate(buf_t)
        w = np.concatenate(buf_w)
        rep.window = (float(t[0]), float(t[-1]))
        dead = ~v.any(0)
        ptp = np.array([np.ptp(x[v[:, g], g]) if v[:, g].sum() > 1 else 0.0 for g in range(G)])
        alive = ~dead
        flat = np.zeros(G, bool)
        for g in np.flatnonzero(alive):
            others = ptp[alive & (np.arange(G) != g)]
            ref = float(np.median(others)) if others.size else 0.0
            flat[g] = ptp[g] < FLAT_ABS or ptp[g] < FLAT_REL * ref
        usable = alive & ~flat
        if not usable.any():
            return False
        rep.dead_gauges = tuple(int(g) for g in np.flatnonzero(dead))
        rep.flat_gauges = tuple(int(g) for g in np.flatnonzero(flat))
        for g in rep.flat_gauges:
            vals = x[v[:, g], g]
            what = (f"stuck at {vals[0]:.6g} m/m" if ptp[g] == 0 else
                    f"flat (peak-to-peak {ptp[g] * 1e6:.3g} microstrain against {np.median(ptp[usable]) * 1e6:.3g} "
                    f"for the others)")
            rep.warnings.append(f"{log.path}: /strain: {_gauge_name(log, g)} {what} from t = {t[0]:.3f} s: masked by the estimators")
        dts = np.diff(t)
        if dts.size:
            dt = float(np.median(dts))
            if dt > 0 and abs(dt * fs - 1.0) > RATE_TOL:
                rep.warnings.append(f"{log.path}: /strain: samples every {dt * 1e3:.4g} ms, but the metadata's "
                                    f"sample_rate_hz = {fs:g} says {1e3 / fs:.4g} ms")
        if n_balls and cage_ratio:
            _speed_check(log, rep, x[:, usable & v.all(0)], w, fs, np.atleast_1d(n_balls).astype(float),
                         np.atleast_1d(cage_ratio).astype(float))
        return True

    for blk in log.iter_blocks():
        seen += blk.t.size
        fin = np.isfinite(blk.strain)
        finite_any |= fin.any(0)
        sat_all &= ~(fin & blk.valid).any(0)
        with np.errstate(invalid="ignore"):
            absmax = np.fmax(absmax, np.nanmax(np.where(fin, np.abs(blk.strain), np.nan), axis=0, initial=0.0))
        if blk.gap_before_s > 0 and n:  # a window never spans a gap
            buf_x, buf_v, buf_t, buf_w, n = [], [], [], [], 0
        buf_x.append(blk.strain)
        buf_v.append(blk.valid & fin)
        buf_t.append(blk.t)
        buf_w.append(np.where(blk.shaft_valid, blk.shaft_speed, np.nan))
        n += blk.t.size
        if n >= need:
            windows += 1
            if evaluate():
                return rep
            buf_x, buf_v, buf_t, buf_w, n = [], [], [], [], 0
            if max_windows is not None and windows >= max_windows:
                break
    if n >= 2 and evaluate():  # a log shorter than one window
        return rep
    raise UnusableLogError(log.path, _why_unusable(seen, finite_any, sat_all, absmax, log), "/strain")


def _why_unusable(seen, finite_any, sat_all, absmax, log) -> str:
    if seen == 0:
        return "no strain samples"
    if not finite_any.any():
        return f"no usable signal: every sample of every gauge is NaN or inf ({seen} samples)"
    big = float(np.max(absmax[finite_any]))
    sat = float(getattr(log, "saturation_strain", 3e-3))
    if sat_all[finite_any].all() and big >= sat:
        hint = ""
        if 1e-2 <= float(np.median(absmax[finite_any])) <= 1e4:
            hint = (f"; values up to {big:.3g} look like microstrain stored as m/m (set the /strain channel's "
                    f"'units' to 'microstrain', docs/log-format.md)")
        return f"no usable signal: every sample is saturated (|strain| >= {sat:g} m/m){hint}"
    hint = ""
    if 0 < big < 1e-8:
        hint = (f"; |strain| at most {big:.3g} m/m: if the values were written in m/m but the unit says "
                f"microstrain, they are 1e6 too small (set 'units' to 'm/m')")
    return f"no usable signal: every gauge is constant, flat or dead over the whole log{hint}"


def _speed_check(log, rep: HealthReport, x, w, fs, Z, rho) -> None:
    """The shaft's speed against the ball-pass line; ``Z``, ``rho`` per row. Rows of different Z ρ give two lines:
    the shaft agrees when either matches; the strain's speed is then ambiguous and only warned."""
    f, prom = ball_pass_line(x, fs)
    rep.ball_pass_hz, rep.prominence = f, prom
    shaft = float(np.nanmedian(w)) if np.isfinite(w).any() else math.nan
    rep.shaft_speed_rad_s = shaft
    if not (math.isfinite(f) and prom >= PROMINENCE):
        return
    k = Z * rho  # ball-pass lines per shaft revolution of each row
    same = bool(np.ptp(k) <= 0.01 * k.mean())
    sign = -1.0 if (math.isfinite(shaft) and shaft < 0) else 1.0
    implied = sign * 2 * math.pi * f / float(k.mean())
    if same:
        rep.strain_speed_rad_s = implied
    if not math.isfinite(shaft):
        return
    f_shaft = k * abs(shaft) / (2 * math.pi)
    agree = np.abs(f_shaft - f) <= SPEED_TOL * f
    # a fundamental below the searched band: the line found may be its harmonic
    low = (f_shaft > 0) & (f_shaft < F_MIN_HZ)
    ratio = np.where(low, f / np.where(low, f_shaft, 1.0), 0.0)
    agree |= low & (np.abs(ratio - np.round(ratio)) <= SPEED_TOL * np.round(ratio)) & (np.round(ratio) >= 2)
    if not agree.any():
        rep.track_speed_from_strain = same
        what = (f"the strain implies |speed| = {abs(implied):.4g} rad/s): the cage is tracked from the strain's speed"
                if same else "the rows' ball-pass lines differ, so the strain's speed is ambiguous): check /shaft")
        rep.warnings.append(
            f"{log.path}: /shaft: speed {shaft:.4g} rad/s disagrees with the ball-pass frequency {f:.4g} Hz in the "
            f"strain ({float(f_shaft[0]):.4g} Hz expected from the shaft; {what}")


class GaugeMonitor:
    """Stuck gauges during a run: a gauge repeating one value exactly for ``stuck_s`` is masked from the start of
    that run until its value changes again (module docstring). ``initial``: gauges masked from the start
    (:attr:`HealthReport.flat_gauges`); ``names``: the log's gauge names, for the warnings. :meth:`mask` returns
    the block's extra mask (n, G)."""

    def __init__(self, n_gauges: int, fs: float, initial=(), source: str = "", names=()):
        self.G = n_gauges
        self.N = max(int(round(STUCK_S * fs)), 8)
        self.source = source
        self.name = lambda g: gauge_label(names, g)
        self.last = np.full(n_gauges, np.nan)
        self.run = np.zeros(n_gauges, np.int64)
        self.initial = np.zeros(n_gauges, bool)
        self.initial[list(initial)] = True
        self.stuck = self.initial.copy()
        self.warnings: list[str] = []
        #: Samples masked by the monitor per gauge.
        self.masked = np.zeros(n_gauges, np.int64)

    def mask(self, t: np.ndarray, x: np.ndarray, valid: np.ndarray) -> np.ndarray:
        n = t.size
        out = np.zeros((n, self.G), bool)
        if n == 0:
            return out
        for g in range(self.G):
            if self.initial[g]:
                out[:, g] = True
                continue
            xg, vg = x[:, g], valid[:, g]
            prev = np.concatenate([[self.last[g]], xg[:-1]])
            same = vg & (xg == prev)
            # run length of identical values ending at each sample, carried over from the previous block
            idx = np.arange(n)
            brk = np.maximum.accumulate(np.where(~same, idx, -1))
            run = np.where(brk < 0, self.run[g] + idx + 1, idx - brk)
            run = np.where(vg, run, 0)
            # the whole of every run that reaches N (within this block) is masked, its start included
            hit = run >= self.N - 1
            if hit.any():
                ends = np.flatnonzero(hit)
                d = np.zeros(n + 1, np.int64)
                np.add.at(d, np.maximum(ends - run[ends], 0), 1)
                np.add.at(d, ends + 1, -1)
                out[:, g] = (np.cumsum(d[:n]) > 0) & vg
            now_stuck = bool(run[-1] >= self.N - 1) if vg[-1] else self.stuck[g]
            if hit.any() and not self.stuck[g]:
                t0 = float(t[max(0, int(np.flatnonzero(hit)[0]) - int(run[np.flatnonzero(hit)[0]]))])
                self.warnings.append(f"{self.source}: /strain: {self.name(g)} stuck at {xg[hit][0]:.6g} m/m from "
                                     f"t = {t0:.3f} s: masked while it stays")
            elif self.stuck[g] and not now_stuck and (~hit & vg).any():
                self.warnings.append(f"{self.source}: /strain: {self.name(g)} moving again at t = "
                                     f"{float(t[np.flatnonzero(~hit & vg)[-1]]):.3f} s: used again")
            self.stuck[g] = now_stuck
            if vg.any():
                last_valid = int(np.flatnonzero(vg)[-1])
                self.last[g] = xg[last_valid]
                self.run[g] = int(run[last_valid])
            self.masked[g] += int(out[:, g].sum())
        return out


class StrainSpeed:
    """The shaft speed from the strain's ball-pass line, for a log whose shaft disagrees with it
    (:attr:`HealthReport.track_speed_from_strain`): a 1 s window of the usable gauges, re-evaluated every
    ``hop_s``; between evaluations, and where the line is not clear, the last clear value is held."""

    def __init__(self, report: HealthReport, fs: float, Z: int, rho: float, usable: np.ndarray,
                 window_s: float = 1.0, hop_s: float = 0.25):
        self.fs, self.Z, self.rho = fs, Z, rho
        self.usable = np.asarray(usable, bool)
        self.n = max(int(round(window_s * fs)), 64)
        self.hop = max(int(round(hop_s * fs)), 1)
        self.sign = 1.0 if report.strain_speed_rad_s >= 0 else -1.0
        self.speed = float(report.strain_speed_rad_s)
        self.buf = np.empty((0, int(self.usable.sum())))
        self.since = 0
        #: Evaluations made and those with a clear line.
        self.evaluations = 0
        self.clear = 0

    def push(self, x: np.ndarray, valid: np.ndarray, gap: bool = False) -> np.ndarray:
        """The speed [rad/s] for each sample of the block (n,)."""
        if gap:
            self.buf = self.buf[:0]
        xs = np.where(valid, x, np.nan)[:, self.usable]
        out = np.empty(x.shape[0])
        i = 0
        while i < x.shape[0]:
            j = min(x.shape[0], i + self.hop - self.since)
            out[i:j] = self.speed
            self.buf = np.vstack([self.buf, xs[i:j]])[-self.n:]
            self.since += j - i
            if self.since >= self.hop and self.buf.shape[0] >= self.n:
                self.since = 0
                self.evaluations += 1
                cols = np.isfinite(self.buf).all(0)
                f, prom = ball_pass_line(self.buf[:, cols], self.fs)
                if math.isfinite(f) and prom >= PROMINENCE:
                    self.clear += 1
                    self.speed = self.sign * 2 * math.pi * f / (self.Z * self.rho)
            elif self.since >= self.hop:
                self.since = 0
            i = j
        return out
