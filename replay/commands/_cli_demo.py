"""``flexbearing demo``: the real workflow on the shipped sample logs: calibrate, replay, compare, record.

No arguments needed: the built-in HBU3 (8 strain gauges on the outer ring, 2 kHz; ``--bearing`` for another
bearing's logs in ``--logs``). The demo calibrates the gauges on the rig calibration run
(``recordings/calibration.mcap``, known loads), replays the two sample logs (``recordings/rig-case-1.mcap``,
``recordings/faults.mcap``, the same bearing) through the UKF and the MHE with that calibration, prints the
comparison and, beside it, the UKF's figure on rig-case-1 with the nominal (uncalibrated) gauges. The logs are
found in the working directory's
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
#: The rig calibration run the demo calibrates on (known loads; the same bearing as the sample logs).
CALIBRATION_LOG = "calibration.mcap"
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
    p.add_argument("--bearing", metavar="FILE.toml", default=None,
                   help="another instrumented bearing (docs/bearing-config.md): its sample logs (calibration, "
                   "rig-case-1, faults; seed 1) are simulated into OUT/demo-logs first (FE studies on first use, "
                   "cached); default: the built-in HBU3 and the shipped logs")
    p.add_argument("--no-calibration", action="store_true",
                   help="replay with the nominal gauges (skip the calibration on recordings/calibration.mcap)")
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
        if all(p.is_file() for p in logs) and (d / CALIBRATION_LOG).is_file():
            return logs
    raise FileNotFoundError("the sample logs " + ", ".join((*SAMPLE_LOGS, CALIBRATION_LOG)) + " are in none of "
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


def _config(ib):
    import dataclasses

    from ..pipeline._replay import load_replay_config

    return dataclasses.replace(load_replay_config(None), bearing=ib)


def _simulate_logs(ib, folder: Path) -> list[Path]:
    """The demo's logs for another bearing ``ib``: calibration, rig-case-1 and faults of one physical bearing
    (seed 1), as recordings/regenerate.sh writes the HBU3's."""
    from ..simulator._simulate import simulate
    from ..simulator._truth import default_truth_models

    folder.mkdir(parents=True, exist_ok=True)
    bundle = default_truth_models(ib=ib)
    out = []
    for scenario, dur, name in (("rig-case-1", 2.0, SAMPLE_LOGS[0]), ("faults", 3.0, SAMPLE_LOGS[1]),
                                ("calibration", 2.2, CALIBRATION_LOG)):
        path = folder / name
        if not path.is_file():
            simulate(bundle, scenario, dur, 1, path)
        out.append(path)
    return out[:2]


def _calibrate(cal_log: Path, out: Path, ib=None) -> tuple[Path, dict, float, bool]:
    """Calibrate ``ib`` (None: the built-in bearing) on ``cal_log`` (as ``flexbearing calibrate``); the file,
    report, seconds, and whether an earlier run's calibration of the same log and bearing was reused (the fit
    is deterministic; its provenance records the log's SHA-256 and the bearing's content hash)."""
    import time

    from ..formats._atomic import file_sha256
    from ..formats._calfile import read_calibration, write_calibration
    from ..formats._config import read_toml
    from ..pipeline._calibrate import calibrate

    t0 = time.perf_counter()
    cfg = _config(ib)
    path = out / "calibration.toml"
    key = {"log_sha256": file_sha256(cal_log), "instrumented_hash": cfg.instrumented.content_hash}
    if path.is_file():
        try:
            prov = read_toml(path).get("calibration_provenance", {})
            if all(prov.get(k) == v for k, v in key.items()):
                cal = read_calibration(path)
                return path, {"n_samples": cal.n_samples, "calibration": cal.to_dict()}, time.perf_counter() - t0, True
        except ValueError:
            pass  # unreadable: fitted again and overwritten (the demo's own output)
    cal, report = calibrate([cal_log], cfg)
    write_calibration(cal, path, {"logs": [str(cal_log)], "samples_per_log": [report["n_samples"]],
                                  "stride": report["stride"], "shapes": report["shapes"], "written_by": "demo",
                                  **key})
    return path, report, time.perf_counter() - t0, False


def _nominal_line(log_path: Path, calibrated: dict, ib=None, t_end=None) -> str:
    """One line: the UKF's RMSE on ``log_path`` (up to ``t_end``) with the nominal gauges, beside the calibrated
    ``calibrated`` accuracy of the same log."""
    from ..pipeline._pipeline import replay

    nom = replay(log_path, _config(ib), t_end=t_end)["accuracy"]
    names = ("Fx", "Fy", "Fz", "Mx", "My")
    units = ("N", "N", "N", "N m", "N m")
    parts = [f"{n} {calibrated[n]['rmse']:.0f} (nominal {nom[n]['rmse']:.0f}) {u}" for n, u in zip(names, units)]
    return f"UKF RMSE on {log_path.name}, calibrated gauges (nominal gauges): " + ", ".join(parts)


def run(args) -> int:
    import time

    t_start = time.perf_counter()
    from ._cli_compare import json_default
    from ..views._compare import compare, mhe_available, prepare, rrd_available

    from ..formats._paths import check_paths

    base = Path(args.out) if args.out else output_base()
    check_paths([("--bearing", args.bearing)], [], [("--out", base)])
    base.mkdir(parents=True, exist_ok=True)
    ib = None
    if args.bearing is not None:
        from ..formats._config import load_instrumented_bearing

        ib = load_instrumented_bearing(args.bearing)
        logs = _simulate_logs(ib, base / "demo-logs")
    else:
        logs = find_sample_logs()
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
    cal_path, cal_report, cal_s, reused = None, None, 0.0, False
    # the one-time work first (FE studies, and meanwhile the compilation in a second process), so that the
    # calibration and the runs find both ready
    prepare(None, precompile_log=logs[0], estimators=tuple(est), bearing=ib)
    if not args.no_calibration:
        (base / "demo").mkdir(parents=True, exist_ok=True)
        cal_path, cal_report, cal_s, reused = _calibrate(logs[0].parent / CALIBRATION_LOG, base / "demo", ib)
    res = compare(logs, estimators=est, out_dir=base / "demo", rrd=rrd, jobs=args.jobs, duration=args.duration,
                  calibration=cal_path, bearing=ib)
    if args.json:
        print(json.dumps(res.to_json(), indent=2, default=json_default))
        return 0
    names = " and the ".join(e.upper() for e in est)
    if ib is None:
        print(f"flexbearing demo: the built-in HBU3 wheel bearing, 8 strain gauges on the outer ring at 2 kHz, "
              f"through the {names} (flexible ring model, M = {res.runs[0]['shapes']}):")
    else:
        print(f"flexbearing demo: bearing {ib.name!r} ({args.bearing}), {ib.gauges.n} strain gauges on the outer "
              f"ring, logs simulated for it, through the {names} (flexible ring model, M = {res.runs[0]['shapes']}):")
    for p in logs:
        print(f"  {_relative(p)}: {ABOUT[p.name]}")
    if cal_path is not None:
        c = cal_report["calibration"]
        gains = ", ".join(f"{g:.3f}" for g in c["gain"])
        how = ("reused from the previous run" if reused else f"written to {_relative(cal_path)}, {cal_s:.0f} s")
        print(f"calibrated on {_relative(logs[0].parent / CALIBRATION_LOG)} (the rig's known loads, "
              f"{cal_report['n_samples']} samples; {how}): gains {gains}; preload deviation "
              f"{1e6 * c['interference_m']:+.1f} µm; applied to every run below")
    else:
        print("nominal gauges (--no-calibration)")
    print()
    print(res.format_text())
    print()
    if cal_path is not None:
        first = next(r for r in res.runs if r["estimator"] == "ukf" and Path(r["log"]).name == logs[0].name)
        print(_nominal_line(logs[0], first["accuracy"], ib, args.duration))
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
    print(f"took {time.perf_counter() - t_start:.0f} s (a machine's first run includes the FE studies, the "
          f"compilation and the calibration; all are cached for the next)")
    return 0
