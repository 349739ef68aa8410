"""The replay loop with the moving-horizon estimator (``flexbearing replay --estimator mhe``).

The MHE estimates the loads; the UKF runs alongside (the same replay loop as ``--estimator ukf``: its
acquisition, per-row cage phases and gauge offsets feed the MHE, see
:mod:`flexbearing.estimator._bearing_mhe`). Each UKF block is passed on to the MHE sample by sample; the
MHE's estimates go to the callbacks (same :class:`EstimateChunk` as the UKF's) and are scored against the
truth topics (when the log has them) after the same burn-in. The MHE restarts from the UKF's estimate after
a data gap longer than ``[ukf] reacquire_gap_s``. Solver failures are counted (``failed_updates``), the
failed sample flagged (``failed`` in the estimates) and the run goes on.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import numpy as np

from flexbearing.estimator._bearing_mhe import BearingMHE

from ._estimates import EstimateChunk
from ._log import open_log

__all__ = ["replay_mhe"]


def replay_mhe(path, config, *, ukf=None, callbacks=(), progress=None, t_end=None, record_nees=None) -> dict:
    """Replay ``path`` through the MHE (with the UKF alongside); returns the summary (the UKF's keys, the
    MHE's accuracy and timing, plus ``window``, ``stride``, ``solver``, ``failed_updates``)."""
    from ._replay import _Acc, _Truth, build_ukf, replay

    path = Path(path)
    ukf = ukf or build_ukf(config)
    mcfg = config.mhe
    bm = BearingMHE(ukf, mcfg)
    gap_s = ukf.config.reacquire_gap_s
    state = {"t_prev": None, "burn_end": None, "t0": None, "mhe_s": 0.0, "restarts": 0}
    acc = _Acc()
    Pm = config.model_error_cov()
    nis_sum = 0.0
    nis_dof = 0
    n_nis = 0
    lg = open_log(path, recover=config.recover)
    lg.__enter__()
    try:
        topics = {t.name for t in lg.topics}
        period = 1.0 / lg.metadata.sample_rate_hz
        truth_l = (_Truth(lg, "/truth/loads", ("fx", "fy", "fz", "mx", "my"), period)
                   if "/truth/loads" in topics else None)

        def sink(ch: EstimateChunk):
            nonlocal nis_sum, nis_dof, n_nis
            tw = time.perf_counter()
            t = np.asarray(ch.t, float)
            if state["t0"] is None:  # burn-in as the UKF's: cage revolutions at the first block's mean speed
                state["t0"] = float(t[0])
                rate = float(np.nanmean(np.abs(ch.cage_rate)))
                rev = 2 * math.pi / rate if math.isfinite(rate) and rate > 1e-9 else 0.0
                state["burn_end"] = float(t[0]) + ukf.config.burn_in_revolutions * rev
            tp = state["t_prev"]
            if tp is None or t[0] - tp - period > gap_s:  # a gap as the UKF counts it (missing time)
                P0 = np.diag(np.maximum(np.asarray(ch.sigma_loads[0], float), 1.0) ** 2)
                kw = {}
                if tp is not None and bm.position_states:  # the axial positions are constants: keep them
                    kw.update(z0=bm._F_prev[bm._iz], sigma_z0=np.sqrt(np.diag(bm._P_prev)[bm._iz]))
                bm.start(np.asarray(ch.loads[0], float), P0, b0=None if ch.bias is None else ch.bias[0], **kw)
                state["restarts"] += tp is not None
                tp = None
            dt = np.r_[period if tp is None else t[0] - tp, np.diff(t)]
            state["t_prev"] = float(t[-1])
            strain = np.asarray(ch.strain, float)
            mask = ~np.asarray(ch.invalid, bool) & np.isfinite(strain)
            r = bm.run(strain, mask, ch.cage, ch.delta, dt, bias=ch.bias, fallback=(ch.loads, ch.sigma_loads))
            P_rep = r.P_loads + Pm  # the reported covariance: the MHE's plus the model error
            sd = np.sqrt(np.maximum(np.einsum("kii->ki", P_rep), 0.0))
            out = EstimateChunk(
                t=t, loads=r.loads, sigma_loads=sd, delta=r.delta,
                sigma_delta=np.sqrt(np.maximum(np.einsum("kii->ki", r.P_delta), 0.0)),
                cage=ch.cage, cage_rate=ch.cage_rate, nis=r.nis, nis_dof=r.nis_dof,
                gated=np.zeros(t.size, bool), used=mask, invalid=ch.invalid,
                rejected=np.zeros_like(mask), bias=r.bias, failed=r.failed, strain=ch.strain,
                strain_pred=r.strain_pred)
            state["mhe_s"] += time.perf_counter() - tw
            for cb in callbacks:
                cb(out)
            ok = np.isfinite(r.nis) & (r.nis_dof > 0)
            nis_sum += float(r.nis[ok].sum())
            nis_dof += int(r.nis_dof[ok].sum())
            n_nis += int(ok.sum())
            if truth_l is not None:
                keep = t >= state["burn_end"]
                tl = truth_l.at(t)
                if keep.any():
                    acc.add(r.loads[keep], sd[keep], tl[keep])
                    ne = acc.add_nees(r.loads[keep] - tl[keep], P_rep[keep])
                    if record_nees is not None:
                        record_nees.append((t[keep], ne))

        t_wall = time.perf_counter()
        # the UKF alongside reports its own σ (the MHE's start and fallback); the model error is added once,
        # to the MHE's
        inner = dataclasses.replace(config, model_error_loads=(0.0,) * 5)
        res = replay(path, inner, estimator="ukf", ukf=ukf, callbacks=(sink,), progress=progress, t_end=t_end)
        wall = time.perf_counter() - t_wall
    finally:
        lg.__exit__(None, None, None)
    dur = res["duration_s"]
    ms = bm.summary()
    n = res["n_samples"]
    out = dict(res)
    out.update({
        "estimator": "mhe",
        "burn_in_s": (state["burn_end"] - state["t0"]) if state["t0"] is not None else None,
        "wall_s": wall, "realtime_factor": dur / wall if wall > 0 else None,
        "us_per_sample": wall / n * 1e6 if n else None,
        "mhe_us_per_sample": state["mhe_s"] / n * 1e6 if n else None,
        "accuracy": acc.result() if truth_l is not None else None,
        "anees": acc.nees_sum / acc.nees_n if acc.nees_n else None,
        "anees_delta": None,
        "anis": nis_sum / n_nis if n_nis else None,
        "anis_per_dof": nis_sum / nis_dof if nis_dof else None,
        "window": int(mcfg.window), "stride": int(mcfg.stride), "solver": mcfg.solver,
        "model": mcfg.model, "huber": mcfg.huber,
        "updates": ms["updates"], "failed_updates": ms["failed_updates"],
        "ms_per_update": ms["ms_per_update"], "ms_per_update_p99": ms["ms_per_update_p99"],
        "mhe_restarts": state["restarts"], "lost_restarts": ms["lost_restarts"], "relin_cycles": ms["relin_cycles"],
        "unconverged_inverse": ms["unconverged_inverse"],
        "ukf": {k: res[k] for k in ("accuracy", "anees", "anis", "wall_s", "realtime_factor")},
        "mhe_config": mcfg.to_dict(),
    })
    return out
