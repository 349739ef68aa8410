"""Peak memory of replaying a one-hour strain log (streamed): ``python benchmarks/bench_memory.py [--hours H]``.

The same measurement as ``flexbearing bench --hour``: the shipped sample log tiled on a continuous 2 kHz
grid to H hours, replayed by ``flexbearing replay --out`` in a child process; prints its peak RSS.
Measured 2026-12-12 (2 cores, the other busy): 1 h, 7.2 M samples, peak RSS 239 MB, 1485 s.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def main():
    from flexbearing.replay import hour_replay

    ap = argparse.ArgumentParser()
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--log", default=str(Path(__file__).resolve().parents[1] / "recordings" / "rig-case-1.mcap"))
    a = ap.parse_args()
    print(json.dumps(hour_replay(Path(a.log), a.hours), indent=2))


if __name__ == "__main__":
    main()
