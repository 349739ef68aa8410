"""Peak memory of replaying a one-hour strain log (streamed): ``python benchmarks/bench_memory.py``.

Builds a one-hour log (``--hours``) by tiling the shipped sample log's strain and shaft samples on a
continuous 2 kHz time grid (the splices every 2 s make the estimates meaningless, and the filter
re-acquires where it loses the cage phases; memory is what is measured), then runs
``flexbearing replay LOG --out EST.mcap --json`` in a child process and prints its peak RSS [MB], wall
time and samples. The log is written to ``--dir`` (default a temporary folder, removed afterwards).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def build_log(src: Path, out: Path, hours: float) -> int:
    from flexbearing.replay._log import StrainLogWriter, open_log

    with open_log(src) as lg:
        meta = lg.metadata
        blocks = list(lg.iter_blocks())
    z = np.concatenate([b.strain for b in blocks])
    ang = np.concatenate([b.shaft_angle for b in blocks])
    spd = np.concatenate([b.shaft_speed for b in blocks])
    n_tile = z.shape[0]
    fs = meta.sample_rate_hz
    n_total = int(round(hours * 3600 * fs))
    with StrainLogWriter(out, meta) as w:
        k = 0
        while k < n_total:
            n = min(n_tile, n_total - k)
            t0 = k / fs
            w.write_strain(t0, z[:n])
            w.write_shaft(t0, (ang[:n] + spd[0] * t0) % (2 * np.pi), spd[:n])
            k += n
    return n_total


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--log", default=str(Path(__file__).resolve().parents[1] / "recordings" / "rig-case-1.mcap"))
    ap.add_argument("--dir", default=None)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(a.dir or tmp)
        d.mkdir(parents=True, exist_ok=True)
        log = d / "hour.mcap"
        t0 = time.perf_counter()
        n = build_log(Path(a.log), log, a.hours)
        t_build = time.perf_counter() - t0
        t0 = time.perf_counter()
        out = subprocess.run([sys.executable, "-m", "flexbearing.replay.cli", "replay", str(log), "--out",
                              str(d / "est.mcap"), "--json"], capture_output=True, text=True, check=True)
        wall = time.perf_counter() - t0
        rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
        res = json.loads(out.stdout)
        r = {"hours": a.hours, "samples": n, "log_mb": log.stat().st_size / 2**20, "build_s": t_build,
             "replay_wall_s": wall, "peak_rss_mb": rss, "acquisitions": res["acquisitions"],
             "us_per_sample": res["us_per_sample"]}
    print(json.dumps(r, indent=2) if a.json else
          f"{a.hours:g} h log ({n} samples, {r['log_mb']:.0f} MB): replay peak RSS {rss:.0f} MB, "
          f"{wall:.0f} s wall ({r['us_per_sample']:.0f} us/sample), {res['acquisitions']} acquisitions")


if __name__ == "__main__":
    main()
