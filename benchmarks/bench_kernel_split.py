"""The bearing UKF's step against an earlier revision of it, A/B in one process (same data, same filter state).

Run: ``python benchmarks/bench_kernel_split.py [--rev fc16e0e] [--rounds 10] [--block 200]``.

The estimator package of ``--rev`` (default: the last commit before the kernel split) is taken from git into
a folder under the system's temporary folder (kept, so numba's cache of its kernels serves the next run) and
imported beside the installed one; both filter the first 2000 samples of the shipped
``recordings/rig-case-1.mcap`` with the bench's tuning (``flexbearing bench``) from the same acquisition. The
two alternate block by block (``--block`` samples, the order swapped every block), each continuing its own
filter. Per-block times from the monotonic nanosecond clock; printed: the medians per sample, the ratio of the
medians, the median and quartiles of the paired (same block) ratios, the machine load before and after, and
whether both gave the same bits. The first call of each compiles (or loads from numba's cache): its
wall time is printed apart (with an empty ``NUMBA_CACHE_DIR`` it is the compile time).
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def load_revision(rev: str, tmp: Path):
    """The ``estimator`` package of git revision ``rev`` as the module ``estimator_<rev>``."""
    tar = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "estimator"], capture_output=True, check=True)
    subprocess.run(["tar", "-x", "-C", str(tmp)], input=tar.stdout, check=True)
    name = f"estimator_{rev}"
    spec = importlib.util.spec_from_file_location(name, tmp / "estimator" / "__init__.py",
                                                  submodule_search_locations=[str(tmp / "estimator")])
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return importlib.import_module(f"{name}._bearing_ukf")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rev", default="fc16e0e", help="git revision to compare with (default: before the split)")
    ap.add_argument("--rounds", type=int, default=10, help="passes over the samples (default 10)")
    ap.add_argument("--block", type=int, default=200, help="samples per timed block (default 200)")
    ap.add_argument("--samples", type=int, default=2000, help="samples per pass (default 2000)")
    a = ap.parse_args(argv)

    from flexbearing.estimator import BearingUKFConfig
    from flexbearing.replay import BENCH_UKF, ReplayConfig, build_ukf, read_segment

    # a fixed folder per revision, so that numba's cache of the old kernels is reused by the next run
    tmp = Path(tempfile.gettempdir()) / f"flexbearing-bench-{a.rev}"
    tmp.mkdir(exist_ok=True)
    old_mod = load_revision(a.rev, tmp)
    new = build_ukf(ReplayConfig(ukf=BearingUKFConfig(shapes=6, **BENCH_UKF), theta="table"))
    old = old_mod.BearingUKF(new.measurement, new.config, theta="table")
    n = a.samples
    z, v, w, dt, fs = read_segment(ROOT / "recordings" / "rig-case-1.mcap", n)
    nA = max(8, int(round(new.config.acquire_s * fs)))
    acq = new.acquire(z[:nA], v[:nA], w[:nA], dt[:nA])
    ukfs = {a.rev: old, "HEAD": new}
    for k, u in ukfs.items():  # compile or load from numba's cache: not in the per-sample figures
        t0 = time.perf_counter()
        x, P, cw = u.initial(acq.cage, acq.loads, acq.bias, acq.delta)
        u.run_block(x, P, cw, z[:5], v[:5], w[:5], dt[:5])
        print(f"{k}: first block (compile or cache load) {time.perf_counter() - t0:.1f} s, load "
              f"{os.getloadavg()[0]:.2f}", flush=True)
    times = {k: [] for k in ukfs}
    same = True
    load0 = os.getloadavg()[0]
    names = list(ukfs)
    for r in range(a.rounds):
        state = {k: u.initial(acq.cage, acq.loads, acq.bias, acq.delta) for k, u in ukfs.items()}
        for k0 in range(0, n, a.block):
            sl = slice(k0, k0 + a.block)
            order = names if (r + k0 // a.block) % 2 == 0 else names[::-1]
            res = {}
            for k in order:
                x, P, cw = state[k]
                t0 = time.perf_counter_ns()
                res[k] = ukfs[k].run_block(x, P, cw, z[sl], v[sl], w[sl], dt[sl])
                times[k].append((time.perf_counter_ns() - t0) / 1e3 / len(range(n)[sl]))
            same &= all(np.array_equal(np.asarray(p), np.asarray(q), equal_nan=True)
                        for p, q in zip(res[names[0]], res[names[1]]))
    t_old, t_new = np.array(times[names[0]]), np.array(times[names[1]])
    paired = t_new / t_old
    print(f"{t_old.size} blocks of {a.block} samples per version; load {load0:.2f} before, "
          f"{os.getloadavg()[0]:.2f} after")
    print(f"median µs/sample: {a.rev} {np.median(t_old):.1f}, HEAD {np.median(t_new):.1f}; "
          f"ratio of medians HEAD/{a.rev} {np.median(t_new) / np.median(t_old):.3f}; paired ratio median "
          f"{np.median(paired):.3f}, quartiles {np.percentile(paired, 25):.3f}-{np.percentile(paired, 75):.3f}; "
          f"same bits: {same}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
