"""The bearing UKF over an unbounded stream of strain blocks: acquisition, filtering and recovery.

:class:`BearingUKF` filters a block from a given state; a replay also has to *find* that state and find it
again when it is lost. :class:`BearingTracker` owns that life cycle, so that every caller (the replay
pipeline, calibration, benchmarks, a user's own loop) gets the same behaviour:

1. **Acquisition** (:meth:`BearingUKF.acquire`): the first ``max(acquire_s, refine_s)`` of strain (at
   least 8 samples) are buffered; the cage phases of every row, the displacement and the gauge offsets
   come from a batch least-squares fit over a grid of phase hypotheses; the filter starts there
   (:meth:`BearingUKF.initial`) and filters the buffered samples.
2. **Re-acquisition after a data gap** longer than ``reacquire_gap_s`` (the cage phases cannot be carried
   over a gap: the ball-pass ambiguity is 2π/Z).
3. **Lost-filter restart** after ``reacquire_gated`` consecutive samples rejected by the NIS gate.
4. **Shaft speed**: a missing sample (NaN) holds the last valid speed, or ``speed_rpm`` of the config
   before the first; a block with neither is an error.

Each recovery is logged (logger ``flexbearing.estimator``) and listed in :attr:`BearingTracker.warnings`.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from ._bearing_ukf import BearingUKF, BlockResult

log = logging.getLogger("flexbearing.estimator")

__all__ = ["BearingTracker", "MHETracker", "TrackedBlock", "TrackerStats"]


class TrackedBlock(NamedTuple):
    """A block of samples the tracker filtered: its inputs (after the speed hold) and the filter's output."""

    #: (K,) sample times [s].
    t: np.ndarray
    #: (K, G) strain [m/m] as given (NaN and invalid samples included).
    strain: np.ndarray
    #: (K, G) bool, the reader's validity flags.
    valid: np.ndarray
    #: (K,) shaft speed used [rad/s] (missing samples held).
    speed: np.ndarray
    #: (K,) time since the previous sample [s].
    dt: np.ndarray
    #: The UKF's per-sample outputs.
    result: BlockResult


@dataclass
class TrackerStats:
    """What the tracker did so far (counts since construction or :meth:`BearingTracker.reset`)."""

    #: Acquisitions, the first one included.
    acquisitions: int = 0
    #: Re-acquisitions after a data gap longer than ``reacquire_gap_s``.
    gap_reacquisitions: int = 0
    #: Restarts after ``reacquire_gated`` consecutive gated samples (filter lost).
    lost_restarts: int = 0
    #: Samples filtered.
    samples: int = 0
    #: Samples held for an acquisition that the stream ended before (never estimated).
    unestimated_samples: int = 0


@dataclass
class _State:
    x: np.ndarray | None = None
    P: np.ndarray | None = None
    cw: np.ndarray | None = None
    t_prev: float | None = None
    last_speed: float | None = None
    gated_run: int = 0
    pending: list = field(default_factory=list)


class BearingTracker:
    """Acquire, filter and recover the bearing UKF over a stream of blocks (module docstring).

    Parameters
    ----------
    ukf
        The bearing UKF (its config gives the acquisition window, the gap and gated-run limits and
        ``speed_rpm``).
    sample_period_s
        Nominal sample period of the stream [s] (the first sample's Δt, the acquisition window length).
    source
        A name for log messages and warnings (the log's path).
    """

    def __init__(self, ukf: BearingUKF, sample_period_s: float, source: str = ""):
        if not (sample_period_s > 0 and math.isfinite(sample_period_s)):
            raise ValueError(f"sample_period_s must be a positive number, got {sample_period_s!r}")
        self.ukf = ukf
        self.period = float(sample_period_s)
        self.source = source
        cfg = ukf.config
        #: Samples of an acquisition window.
        self.acquire_samples = max(8, int(round(max(cfg.acquire_s, cfg.refine_s) / self.period)))
        self.reset()

    def reset(self) -> None:
        """Forget the state (the next block starts an acquisition) and the statistics."""
        cfg = self.ukf.config
        self._s = _State(last_speed=None if cfg.speed_rpm is None else cfg.speed_rpm * 2 * math.pi / 60)
        self.stats = TrackerStats()
        #: Recoveries so far, one line each.
        self.warnings: list[str] = []
        #: Time of the first sample seen [s] and mean shaft speed over the first acquisition window [rad/s].
        self.t_first: float | None = None
        self.acquisition_speed: float | None = None

    @property
    def tracking(self) -> bool:
        """True once acquired (False while an acquisition window fills)."""
        return self._s.x is not None

    @property
    def state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(x, P, warm start) of the filter after the last sample, or None while acquiring (copies)."""
        s = self._s
        return None if s.x is None else (s.x.copy(), s.P.copy(), s.cw.copy())

    def _warn(self, msg: str) -> None:
        text = f"{self.source}: {msg}" if self.source else msg
        log.warning("%s", text)
        self.warnings.append(text)

    def _hold_speed(self, t, speed) -> np.ndarray:
        speed = np.array(speed, dtype=float, copy=True).reshape(-1)
        last = self._s.last_speed
        for i in range(speed.size):
            if math.isfinite(speed[i]):
                last = speed[i]
            elif last is not None:
                speed[i] = last
        self._s.last_speed = last
        if not np.all(np.isfinite(speed)):
            raise ValueError(f"no valid shaft speed at t = {t[0]:.4f} s; set [ukf] speed_rpm in the config to "
                             f"replay without a shaft encoder")
        return speed

    def push(self, t, strain, valid, speed, gap_before_s: float = 0.0) -> list[TrackedBlock]:
        """Feed K samples; returns the blocks filtered now (none while an acquisition window fills, the held
        samples and this block once it is full).

        ``t`` (K,) [s]; ``strain`` (K, G) [m/m]; ``valid`` (K, G) bool; ``speed`` (K,) shaft speed [rad/s],
        NaN where missing; ``gap_before_s``: missing time before ``t[0]`` [s] (the log reader's).
        """
        s, ukf, cfg = self._s, self.ukf, self.ukf.config
        t = np.asarray(t, dtype=float)
        if t.size == 0:
            return []
        sp = self._hold_speed(t, speed)
        if self.t_first is None:
            self.t_first = float(t[0])
        if s.x is not None and gap_before_s > cfg.reacquire_gap_s:
            self._warn(f"{gap_before_s:.3f} s data gap before t = {t[0]:.3f} s: re-acquiring the cage phases")
            self.stats.gap_reacquisitions += 1
            s.x = None
        s.pending.append((t, np.asarray(strain), np.asarray(valid), sp))
        out: list[TrackedBlock] = []
        if s.x is None:
            if sum(b[0].size for b in s.pending) < self.acquire_samples:
                return out
            n = self.acquire_samples
            ts = np.concatenate([b[0] for b in s.pending])[:n]
            zs = np.concatenate([b[1] for b in s.pending])[:n]
            vs = np.concatenate([b[2] for b in s.pending])[:n]
            ws = np.concatenate([b[3] for b in s.pending])[:n]
            dts = np.r_[self.period if s.t_prev is None else ts[0] - s.t_prev, np.diff(ts)]
            a = ukf.acquire(zs, vs, ws, dts)
            s.x, s.P, s.cw = ukf.initial(a.cage, a.loads, a.bias, a.delta)
            self.stats.acquisitions += 1
            if self.acquisition_speed is None:
                self.acquisition_speed = float(ws.mean())
            s.gated_run = 0
        todo, s.pending = s.pending, []
        for i, (bt, bz, bv, bs) in enumerate(todo):
            dt = np.r_[self.period if s.t_prev is None else bt[0] - s.t_prev, np.diff(bt)]
            s.t_prev = float(bt[-1])
            r = ukf.run_block(s.x, s.P, s.cw, bz, bv, bs, dt)
            self.stats.samples += bt.size
            out.append(TrackedBlock(bt, bz, bv, bs, dt, r))
            g = r.gated
            if g.all():
                s.gated_run += bt.size
            else:
                s.gated_run = bt.size - 1 - int(np.flatnonzero(~g)[-1])
            if s.gated_run >= cfg.reacquire_gated:
                self._warn(f"{s.gated_run} consecutive samples rejected by the NIS gate at t = {bt[-1]:.3f} s: "
                           f"re-acquiring the cage phases")
                self.stats.lost_restarts += 1
                s.x = None
                s.pending = []  # the rest of this push is dropped, as the samples a lost filter gated
                break
        return out

    def finish(self) -> int:
        """End of the stream: the samples still held for an acquisition are not estimated (warned); their
        count."""
        n = sum(b[0].size for b in self._s.pending)
        if n:
            self._warn(f"log ended during acquisition: {n} samples not estimated")
            self.stats.unestimated_samples += n
        self._s.pending = []
        return n


class MHETracker:
    """The bearing MHE fed explicitly with the UKF's estimates, with its restarts after data gaps.

    The MHE estimates the loads (and offsets); the cage phases, the displacement guess that starts its
    inverse, and the loads and 1σ it starts from and falls back to are the UKF's, handed over per block
    by :meth:`push`. After a data gap longer than ``gap_s`` (missing time, as the UKF counts it) the MHE
    restarts from the UKF's estimate at the block's first sample; the gauge-position states, constants of
    the mounting, are kept.
    """

    def __init__(self, mhe, sample_period_s: float, gap_s: float):
        self.mhe = mhe
        self.period = float(sample_period_s)
        self.gap_s = float(gap_s)
        self._t_prev: float | None = None
        #: Restarts after a data gap (the first start not counted).
        self.restarts = 0

    def push(self, t, strain, mask, cage, delta, loads, sigma_loads, bias=None):
        """One block: times ``t`` (n,) [s], strain (n, G) [m/m], ``mask`` (n, G) bool (True: use), and the
        UKF's ``cage`` (n, R) [rad], ``delta`` (n, 5), ``loads`` (n, 5), ``sigma_loads`` (n, 5) and gauge
        offsets ``bias`` (n, G) or None. Returns the MHE's :class:`MHEChunkResult`."""
        t = np.asarray(t, dtype=float)
        tp = self._t_prev
        if tp is None or t[0] - tp - self.period > self.gap_s:
            P0 = np.diag(np.maximum(np.asarray(sigma_loads[0], float), 1.0) ** 2)
            kw = {}
            pos = self.mhe.positions() if tp is not None else None
            if pos is not None:
                kw.update(z0=pos[0], sigma_z0=pos[1])
            self.mhe.start(np.asarray(loads[0], float), P0, b0=None if bias is None else bias[0], **kw)
            self.restarts += tp is not None
            tp = None
        dt = np.r_[self.period if tp is None else t[0] - tp, np.diff(t)]
        self._t_prev = float(t[-1])
        return self.mhe.run(np.asarray(strain, float), mask, cage, delta, dt, bias=bias,
                            fallback=(loads, sigma_loads))
