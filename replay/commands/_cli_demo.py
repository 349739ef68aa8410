"""``flexbearing demo``: the shipped sample logs through the UKF and the MHE, a Rerun recording, the comparison.

No arguments needed: the built-in HBU3 (8 strain gauges on the outer ring, 2 kHz) and the two sample logs
(``recordings/rig-case-1.mcap``, ``recordings/faults.mcap``), found in the working directory's
``recordings/`` (a clone), in the source tree this package runs from (an editable install) or in the
installation's data folder ``share/flexbearing/recordings`` (a wheel). Writes ``demo.rrd`` (rig-case-1),
``demo-faults.rrd`` and the tables and plots under ``demo/`` into the working directory's ``recordings/``
when it exists and is writable, else into the working directory (or ``--out``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import sysconfig
import tempfile
from pathlib import Path

#: The sample logs of the demo, in order (the first is the main recording, ``demo.rrd``).
SAMPLE_LOGS = ("rig-case-1.mcap", "faults.mcap")
#: What each sample log is (recordings/README.md).
ABOUT = {
    "rig-case-1.mcap": "paper Table 6 loads (Fx 4.9 kN, Fy -0.7 kN, Fz 0, Mx -0.1 kN m, My -0.9 kN m) at "
                       "1000 rpm, 2 s, simulated with the full FE compliance and realistic bearing and sensor "
                       "deviations",
    "faults.mcap": "the same loads with strain spikes, NaN samples, a dying gauge and a 30 ms data gap, 3 s",
}


#: What the tabs of the recording show (replay/_rrd.py), printed by the demo.
RECORDING_TABS = (
    "Loads: Fx, Fy, Fz, Mx, My of each estimator with its 2σ band against the true loads",
    "Ring: both rows seen along the axis, the raceway deformation (exaggerated) and the balls coloured by load",
    "Element loads: the contact load of every ball against its azimuth, estimated and true",
    "Strain: each gauge measured against the estimator's prediction, and the NIS",
    "Displacement, cage: the inner ring's translation and tilt, the cage phases",
)


def add_subcommand(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "demo", help="replay the sample logs through the UKF and the MHE; Rerun recording and comparison",
        description="Replay the shipped sample logs (recordings/rig-case-1.mcap, recordings/faults.mcap) of the "
        "built-in HBU3 through the UKF and the MHE; print the comparison table (as flexbearing compare) and write "
        "the Rerun recording demo.rrd (rig-case-1) and demo-faults.rrd, with tables and plots in demo/, into "
        "./recordings when it is writable, else into the working directory. Open the recording with `rerun "
        "recordings/demo.rrd`. docs/cli.md.")
    p.add_argument("--out", help="folder for the outputs (default: ./recordings if writable, else .)")
    p.add_argument("--estimators", default="ukf,mhe", help="comma-separated estimators (default ukf,mhe)")
    p.add_argument("--duration", type=float, default=None, help="replay only the first DURATION s of each log")
    p.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1),
                   help="logs replayed in parallel processes (default: 2 on a machine with 2 or more cores)")
    p.add_argument("--no-rrd", action="store_true", help="write no Rerun recording")
    p.add_argument("--json", action="store_true", help="print the comparison as JSON (as `compare --json`)")
    p.set_defaults(handler=run)
    return p


def sample_log_dirs() -> list[Path]:
    """Where the sample logs are looked for, in order."""
    dirs = [Path.cwd() / "recordings", Path(__file__).resolve().parents[2] / "recordings"]
    for scheme in (None, f"{os.name}_user"):
        try:
            data = sysconfig.get_path("data", scheme) if scheme else sysconfig.get_path("data")
        except KeyError:
            continue
        dirs.append(Path(data) / "share" / "flexbearing" / "recordings")
    dirs.append(Path(sys.prefix) / "share" / "flexbearing" / "recordings")
    return list(dict.fromkeys(dirs))


def find_sample_logs(dirs: list[Path] | None = None) -> list[Path]:
    """The sample logs from the first folder of ``dirs`` (default :func:`sample_log_dirs`) that holds them all."""
    dirs = sample_log_dirs() if dirs is None else dirs
    for d in dirs:
        logs = [d / name for name in SAMPLE_LOGS]
        if all(p.is_file() for p in logs):
            return logs
    raise FileNotFoundError("the sample logs " + ", ".join(SAMPLE_LOGS) + " are in none of "
                            + ", ".join(str(d) for d in dirs) + " (they ship in recordings/ of the repository and "
                            "in share/flexbearing/recordings of an installed wheel)")


def _writable(folder: Path) -> bool:
    try:
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".flexbearing-write-test"):
            return True
    except OSError:
        return False


def output_base(cwd: Path | None = None) -> Path:
    """``recordings/`` of the working directory if it exists and is writable, else the working directory."""
    cwd = Path.cwd() if cwd is None else Path(cwd)
    rec = cwd / "recordings"
    if rec.is_dir() and _writable(rec):
        return rec
    if not _writable(cwd):
        raise ValueError(f"{cwd}: not writable (and no writable recordings/ in it): pass --out DIR")
    return cwd


def _relative(p) -> str:
    p = Path(p)
    try:
        return str(p.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(p)


def run(args) -> int:
    from ._cli_compare import json_default
    from ..views._compare import compare, mhe_available, rrd_available

    logs = find_sample_logs()
    base = Path(args.out) if args.out else output_base()
    base.mkdir(parents=True, exist_ok=True)
    est = [e.strip() for e in args.estimators.split(",") if e.strip()]
    if "mhe" in est and not mhe_available():
        print("flexbearing demo: the MHE is not available in this installation: the UKF only", file=sys.stderr)
        est = [e for e in est if e != "mhe"]
    rrd = None
    if not args.no_rrd:
        if rrd_available():
            rrd = [base / "demo.rrd"] + [base / f"demo-{p.stem}.rrd" for p in logs[1:]]
        else:
            print("flexbearing demo: Rerun recordings are not available in this installation: no .rrd",
                  file=sys.stderr)
    res = compare(logs, estimators=est, out_dir=base / "demo", rrd=rrd, jobs=args.jobs, duration=args.duration)
    if args.json:
        print(json.dumps(res.to_json(), indent=2, default=json_default))
        return 0
    names = " and the ".join(e.upper() for e in est)
    print(f"flexbearing demo: the built-in HBU3 wheel bearing, 8 strain gauges on the outer ring at 2 kHz, "
          f"through the {names} (flexible ring model, M = {res.runs[0]['shapes']}):")
    for p in logs:
        print(f"  {_relative(p)}: {ABOUT[p.name]}")
    print()
    print(res.format_text())
    print()
    if rrd:
        main = _relative(rrd[0])
        print("recording: " + ", ".join(f"{_relative(r)} ({p.stem})" for r, p in zip(rrd, logs)))
        print(f"  open it with `rerun {main}` (the viewer comes with the rerun-sdk dependency); its tabs, on a "
              f"timeline of seconds from the first strain sample:")
        for line in RECORDING_TABS:
            print(f"    {line}")
    print(f"tables:    {_relative(res.tables['markdown'])}, {_relative(res.tables['csv'])}")
    print("plots:     " + ", ".join(_relative(p) for lg in res.logs for p in lg["plots"]))
    print(f"took {res.wall_s:.0f} s (a machine's first run includes the FE study and the compilation; both are "
          f"cached for the next)")
    return 0
