"""Strain-log write and read throughput (replay/_log.py).

Writes a synthetic log (default 60 s at 2 kHz x 8 gauges, shaft per sample, zstd, 100 samples
per message), then reads it back several ways and prints a table: time, samples per second
(time samples; multiply by the gauge count for gauge-samples) and multiple of real time.

    python benchmarks/bench_log.py [--duration 60] [--repeat 3] [--truth]
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
import time

import numpy as np
from mcap.reader import make_reader

from flexbearing.replay import Gauge, LogMetadata, StrainLogWriter, open_log


def _best(fn, repeat: int) -> float:
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=60.0, help="log duration [s]")
    p.add_argument("--rate", type=float, default=2000.0, help="sample rate [Hz]")
    p.add_argument("--gauges", type=int, default=8)
    p.add_argument("--repeat", type=int, default=3, help="best of N")
    p.add_argument("--truth", action="store_true", help="also write the truth topics")
    args = p.parse_args(argv)

    fs, g = args.rate, args.gauges
    n = int(round(args.duration * fs))
    rng = np.random.default_rng(0)
    t = np.arange(n) / fs
    x = 1e-4 * np.sin(2 * np.pi * 13 * t)[:, None] + rng.normal(0, 2e-5, (n, g))
    angle = np.mod(50.0 * t, 2 * np.pi)
    speed = np.full(n, 50.0)
    loads = rng.normal(0, 1e3, (n, 5))
    meta = LogMetadata(bearing="bench", sample_rate_hz=fs,
                       gauges=tuple(Gauge(azimuth_rad=2 * np.pi * i / g, row=i % 2, axial_m=0.0)
                                    for i in range(g)))
    block = 2000  # feed the writer 1 s at a time, as a live logger would

    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "bench.mcap")

        def write():
            with StrainLogWriter(path, meta) as w:
                for k in range(0, n, block):
                    s = slice(k, k + block)
                    w.write_strain(t[k], x[s])
                    w.write_shaft(t[k], angle[s], speed[s])
                    if args.truth:
                        w.write_loads(t[k], loads[s])

        def read_blocks():
            with open_log(path) as log:
                for _ in log.iter_blocks():
                    pass

        def read_info():
            with open_log(path) as log:
                log.info()

        def read_raw():
            with open(path, "rb") as f:
                for _ in make_reader(f).iter_messages(topics=["/strain", "/shaft"]):
                    pass

        rows = [("write (strain + shaft" + (" + loads" if args.truth else "") + ")",
                 _best(write, args.repeat))]
        size = os.path.getsize(path)
        rows += [("read iter_blocks (clean + shaft interp.)", _best(read_blocks, args.repeat)),
                 ("read info() (full pass)", _best(read_info, args.repeat)),
                 ("mcap iter_messages, no decoding (ref.)", _best(read_raw, args.repeat))]

    print(f"log: {args.duration:g} s, {fs:g} Hz x {g} gauges = {n} samples/gauge, "
          f"file {size / 1e6:.2f} MB (zstd)")
    print(f"{'operation':<44} {'time [s]':>9} {'samples/s':>12} {'gauge-samples/s':>16} "
          f"{'x real time':>12}")
    for name, sec in rows:
        print(f"{name:<44} {sec:>9.3f} {n / sec:>12.3g} {n * g / sec:>16.3g} "
              f"{args.duration / sec:>12.0f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
