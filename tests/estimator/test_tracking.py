"""BearingTracker's life cycle on a stand-in filter (no model, no compile): the acquisition window, the held
samples filtered once acquired, re-acquisition after a gap, the lost-filter restart, the shaft-speed hold,
and the warnings a run reports. The real filter through it: tests/replay/test_api.py."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from flexbearing.estimator import BearingTracker, BearingUKFConfig, MHETracker

FS = 2000.0
G = 3


class StandIn:
    """The BearingUKF surface the tracker uses; records what it was asked to do."""

    def __init__(self, gate_from: float = math.inf, **cfg):
        self.config = BearingUKFConfig(**cfg)
        self.gate_from = gate_from  # samples at or after this time are gated (a lost filter)
        self.acquired, self.filtered = [], []
        self.clock = -1 / FS  # time of the last filtered sample (the tracker's first dt is one period)

    def acquire(self, z, valid, speed, dt):
        self.acquired.append((z.shape[0], float(speed.mean()), float(dt[0])))
        return SimpleNamespace(cage=np.zeros(2), loads=np.zeros(5), bias=None, delta=None)

    def initial(self, cage, loads, bias=None, delta=None):
        return np.zeros(3), np.eye(3), np.zeros(2)

    def run_block(self, x, P, cw, z, valid, speed, dt):
        self.filtered.append((z.shape[0], speed.copy(), dt.copy()))
        t = self.clock + np.cumsum(dt)
        self.clock = float(t[-1])
        return SimpleNamespace(gated=t >= self.gate_from)


def feed(tr, ukf, t0, n, speed=100.0, gap=0.0):
    t = t0 + np.arange(n) / FS
    return tr.push(t, np.zeros((n, G)), np.ones((n, G), bool), np.full(n, speed), gap)


def test_acquisition_window_then_the_held_samples():
    ukf = StandIn(acquire_s=0.03, refine_s=0.05)
    tr = BearingTracker(ukf, 1 / FS, source="x.mcap")
    assert tr.acquire_samples == 100
    assert feed(tr, ukf, 0.0, 60) == [] and not tr.tracking  # 60 of 100 samples: still acquiring
    out = feed(tr, ukf, 0.03, 60)
    assert tr.tracking and ukf.acquired == [(100, 100.0, 1 / FS)]
    assert [b.t.size for b in out] == [60, 60]  # both blocks filtered, in order
    assert out[0].dt[0] == pytest.approx(1 / FS) and out[1].dt[0] == pytest.approx(1 / FS)
    assert tr.stats.acquisitions == 1 and tr.stats.samples == 120 and tr.warnings == []
    assert tr.acquisition_speed == 100.0 and tr.t_first == 0.0


def test_gap_reacquires_and_short_gaps_do_not():
    ukf = StandIn(reacquire_gap_s=0.5)
    tr = BearingTracker(ukf, 1 / FS, source="x.mcap")
    feed(tr, ukf, 0.0, 200)
    feed(tr, ukf, 0.2, 50, gap=0.1)  # shorter than reacquire_gap_s: filtered on
    assert tr.stats.acquisitions == 1
    assert feed(tr, ukf, 1.0, 50, gap=0.7) == []  # longer: a new acquisition window
    assert tr.stats.gap_reacquisitions == 1 and "0.700 s data gap" in tr.warnings[0]
    assert tr.warnings[0].startswith("x.mcap: ")
    feed(tr, ukf, 1.025, 100)
    assert tr.stats.acquisitions == 2


def test_lost_filter_restarts_after_the_gated_run():
    ukf = StandIn(reacquire_gated=100, gate_from=0.1)
    tr = BearingTracker(ukf, 1 / FS)
    for k in range(8):
        feed(tr, ukf, k * 0.05, 100)
    # gated from 0.1 s on: 100 gated samples (0.05 s) later the filter is declared lost
    assert "100 consecutive samples rejected by the NIS gate at t = 0.150 s" in tr.warnings[0]
    # every restart acquires afresh from the next block on (each 100-sample block refills the window)
    assert tr.stats.lost_restarts == len(tr.warnings) and tr.stats.acquisitions == tr.stats.lost_restarts


def test_speed_hold_and_missing_speed():
    ukf = StandIn()
    tr = BearingTracker(ukf, 1 / FS)
    t = np.arange(120) / FS
    speed = np.full(120, 50.0)
    speed[30:40] = np.nan
    out = tr.push(t, np.zeros((120, G)), np.ones((120, G), bool), speed)
    assert np.all(np.concatenate([b.speed for b in out]) == 50.0)
    fresh = BearingTracker(StandIn(), 1 / FS)
    with pytest.raises(ValueError, match="no valid shaft speed at t = 0.0000 s.*speed_rpm"):
        fresh.push(t, np.zeros((120, G)), np.ones((120, G), bool), np.full(120, np.nan))
    held = BearingTracker(StandIn(speed_rpm=600.0), 1 / FS)  # the config's speed before the first sample
    out = held.push(t, np.zeros((120, G)), np.ones((120, G), bool), np.full(120, np.nan))
    assert np.allclose(np.concatenate([b.speed for b in out]), 600.0 * 2 * math.pi / 60)


def test_end_during_acquisition_is_reported():
    ukf = StandIn()
    tr = BearingTracker(ukf, 1 / FS, source="short.mcap")
    feed(tr, ukf, 0.0, 40)
    assert tr.finish() == 40 and tr.stats.unestimated_samples == 40
    assert tr.warnings == ["short.mcap: log ended during acquisition: 40 samples not estimated"]


def test_bad_period():
    with pytest.raises(ValueError, match="sample_period_s"):
        BearingTracker(StandIn(), 0.0)


def test_mhe_tracker_restarts_after_a_gap_keeping_positions():
    calls = []

    class MHE:
        def positions(self):
            return np.full(G, 1e-4), np.full(G, 1e-5)

        def start(self, F0, P0, b0=None, z0=None, sigma_z0=None):
            calls.append(("start", F0.copy(), z0))

        def run(self, y, mask, cage, delta, dt, bias=None, fallback=None):
            calls.append(("run", dt.copy()))
            return "result"

    mt = MHETracker(MHE(), 1 / FS, gap_s=0.5)
    n = 10

    def push(t0):
        t = t0 + np.arange(n) / FS
        return mt.push(t, np.zeros((n, G)), np.ones((n, G), bool), np.zeros((n, 2)), np.zeros((n, 5)),
                       np.full((n, 5), 7.0), np.full((n, 5), 3.0))

    assert push(0.0) == "result"
    push(n / FS)
    push(2.0)  # a gap: restart from the UKF's estimate, the positions kept
    starts = [c for c in calls if c[0] == "start"]
    assert len(starts) == 2 and mt.restarts == 1
    assert starts[0][2] is None and np.allclose(starts[1][2], 1e-4)
    assert np.allclose(starts[1][1], 7.0)
