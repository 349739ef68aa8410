"""Estimators side by side on strain logs: accuracy, consistency and speed tables, plots, recordings.

:func:`compare` replays every log through every requested run (estimator × ring shapes M) with the
estimation pipeline (:class:`flexbearing.replay.pipeline._pipeline.EstimateStream`), so each figure is exactly the
replay's own summary, and returns a :class:`Comparison`: one record per run (the ``--json`` of ``flexbearing
compare``) and one *overall* record per run over all logs. The comparison formats itself as a terminal table,
Markdown and CSV; plots and Rerun recordings are written per log while its runs are in memory.

Pooling over logs: each run's :class:`~flexbearing.replay.pipeline._accuracy.LoadAccuracy` (the one scorer) is merged,
so the overall accuracy is exactly that of the concatenated samples after each log's burn-in. ANEES is pooled
with the scored samples as weights, the average NIS with the number of samples; compute time is summed and the
real-time factor is the total log time over the total wall time.

Speed: before its timed runs each process replays the first samples of its log once, untimed
(:func:`warm_up`), so no run's wall time contains the one-time compilation of the estimators (about 30 s on a
fresh installation; it then overlaps the FE study, :func:`prepare`). ``wall_s`` is the replay's wall time
(reading, acquisition, estimation) less the time spent in this module's callbacks (the plot series and the
recording: ``output_s``), so it is what a bare replay takes; ``realtime_factor`` is the log time over it.
Runs in parallel (``jobs``) or beside a recording writer share the cores: for speed figures use ``jobs=1``
without recordings, or ``flexbearing bench``.

Logs run in parallel with ``jobs`` > 1, one process per log (all runs of a log in the same process: its
recording holds them side by side). Progress goes to a bar on stderr, only on a terminal.
"""

from __future__ import annotations

import contextlib
import csv
import importlib.util
import io
import logging
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from ..pipeline._accuracy import FULL_SCALE, LOAD_NAMES, LoadAccuracy
from ..formats._atomic import AtomicFile, atomic_write

log = logging.getLogger("flexbearing.replay.compare")

__all__ = ["ESTIMATORS", "CompareError", "Comparison", "RunSpec", "compare", "pool_accuracy", "run_specs"]

#: Estimators a comparison can run.
ESTIMATORS = ("ukf", "mhe")
#: Unit of each load in the tables (SI).
LOAD_UNITS = ("N", "N", "N", "N m", "N m")
#: Statistics per load, in table order (keys of the replay's ``accuracy`` entries).
STATS = ("rmse", "nrmse", "bias", "max_abs", "coverage_2sigma")
#: At most this many samples per run are kept in memory for the plots (a longer log is decimated).
MAX_PLOT_POINTS = 20000
#: Summary keys of the MHE replay copied into the run record when present.
MHE_KEYS = ("window", "stride", "solver", "failed_updates")
_TRUTH_FIELDS = ("fx", "fy", "fz", "mx", "my")


class CompareError(ValueError):
    """A comparison cannot run: bad arguments, a missing estimator, a log that fails to replay."""


@dataclass(frozen=True)
class RunSpec:
    """One run of a comparison: an estimator with a ring model of ``shapes`` shapes."""

    #: ``"ukf"`` or ``"mhe"``.
    estimator: str
    #: Ring shapes M of the flexible model (0: rigid outer ring).
    shapes: int
    #: Name of the run in tables, plots and recordings (``ukf``; ``ukf-M4`` for a variant).
    label: str


def run_specs(estimators: Sequence[str], base_shapes: int, shapes: Sequence[int] = ()) -> list[RunSpec]:
    """Every estimator at the config's M (``base_shapes``) and at each extra M of ``shapes`` (duplicates
    dropped, order kept); the label of the config's M is the estimator's name."""
    bad = [e for e in estimators if e not in ESTIMATORS]
    if bad or not estimators:
        raise CompareError(f"--estimators: unknown {bad or 'empty list'}; known: {', '.join(ESTIMATORS)}")
    ms: list[int] = []
    for m in (base_shapes, *shapes):
        m = int(m)
        if m < 0:
            raise CompareError(f"--shapes: M must be >= 0, got {m}")
        if m not in ms:
            ms.append(m)
    out = []
    for e in dict.fromkeys(estimators):
        for m in ms:
            out.append(RunSpec(e, m, e if m == base_shapes else f"{e}-M{m}"))
    return out


# --------------------------------------------------------------------------------------------
# Pooling
# --------------------------------------------------------------------------------------------
def pool_accuracy(parts: Sequence[LoadAccuracy | None]) -> dict | None:
    """Accuracy over several logs: the runs' :class:`LoadAccuracy` accumulators merged, so the overall row
    is exactly the statistics of the concatenated samples. None if no part has truth."""
    parts = [a for a in parts if a is not None]
    if not parts:
        return None
    pool = LoadAccuracy()
    for a in parts:
        pool.merge(a)
    return pool.result()


def _weighted(values: Sequence[tuple[float | None, float]]) -> float | None:
    vw = [(v, w) for v, w in values if v is not None and w > 0]
    tot = sum(w for _, w in vw)
    return sum(v * w for v, w in vw) / tot if tot else None


def _overall(runs: list[dict], specs: list[RunSpec]) -> list[dict]:
    out = []
    for s in specs:
        rs = [r for r in runs if r["label"] == s.label]
        if not rs:
            continue
        wall = sum(r["wall_s"] for r in rs)
        dur = sum(r["duration_s"] for r in rs)
        acc = pool_accuracy([r.get("_acc") for r in rs])
        n_acc = [(r["accuracy"] or {}).get("Fx", {}).get("n") or 0 for r in rs]
        out.append({
            "log": "all", "logs": [r["log"] for r in rs], "estimator": s.estimator, "shapes": s.shapes,
            "label": s.label, "n_samples": sum(r["n_samples"] for r in rs), "duration_s": dur,
            "accuracy": acc,
            "anees": _weighted([(r["anees"], n) for r, n in zip(rs, n_acc)]),
            "anis": _weighted([(r["anis"], r["n_samples"]) for r in rs]),
            "anis_per_dof": _weighted([(r["anis_per_dof"], r["n_samples"]) for r in rs]),
            "wall_s": wall, "realtime_factor": dur / wall if wall > 0 else None,
            "output_s": sum(r.get("output_s") or 0.0 for r in rs),
            "estimator_us_per_sample": _weighted([(r.get("estimator_us_per_sample"), r["n_samples"]) for r in rs]),
        })
    return out


# --------------------------------------------------------------------------------------------
# The result
# --------------------------------------------------------------------------------------------
def _num(v, fmt: str) -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


@dataclass
class Comparison:
    """Result of :func:`compare`: per-run records (one per log and run) and the pooled rows."""

    #: One record per (log, run): log, estimator, shapes, label, accuracy (the replay's, None without
    #: truth), anees, anis, anis_per_dof, wall_s, realtime_factor, us_per_sample, filter_us_per_sample,
    #: output_s, n_samples, duration_s, burn_in_s, gated_samples, acquisitions, plus
    #: window/stride/solver/failed_updates of an MHE.
    runs: list[dict]
    #: One record per run over all logs (``log`` = ``"all"``), pooled (module docstring).
    overall: list[dict]
    #: Per log: {log, duration_s, plots (paths), rrd (path or None)}.
    logs: list[dict]
    #: Files written by :meth:`write_tables` (format -> path).
    tables: dict = field(default_factory=dict)
    #: Wall time of the whole comparison [s] (FE study, warm-up and parallel runs included).
    wall_s: float = 0.0

    def to_json(self) -> dict:
        """The ``--json`` object: ``runs``, ``overall``, ``logs``, ``tables``, ``wall_s``."""
        clean = [{k: v for k, v in r.items() if not k.startswith("_")} for r in self.runs]
        return {"runs": clean, "overall": self.overall, "logs": self.logs, "tables": self.tables,
                "wall_s": self.wall_s}

    def _groups(self):
        for lg in self.logs:
            yield lg["log"], [r for r in self.runs if r["log"] == lg["log"]], lg
        if len(self.logs) > 1:
            yield "all logs", self.overall, None

    @staticmethod
    def _load_rows(rows):
        for r in rows:
            acc = r["accuracy"]
            if not acc:
                continue
            for name, unit in zip(LOAD_NAMES, LOAD_UNITS):
                a = acc[name]
                yield r, name, unit, a

    @staticmethod
    def _heading(title, rows, lg):
        if lg is None:
            return f"{title}: {len({x for r in rows for x in r['logs']})} logs, " \
                   f"{sum(r['duration_s'] for r in rows) / max(len(rows), 1):.3f} s of log per run, pooled"
        r0 = rows[0] if rows else {}
        burn = ", ".join(sorted({_num(r.get("burn_in_s"), ".3f") for r in rows}))
        truth = "truth: none (no accuracy)" if not any(r["accuracy"] for r in rows) else \
            f"accuracy after {burn} s burn-in"
        return f"{title}: {_num(r0.get('duration_s'), '.3f')} s, {r0.get('n_samples', 0)} samples; {truth}"

    def format_text(self) -> str:
        """Terminal tables: per log and overall, the statistics per load, then consistency and speed."""
        lines = []
        for title, rows, lg in self._groups():
            lines.append(self._heading(title, rows, lg))
            if any(r["accuracy"] for r in rows):
                lines.append(f"  {'run':<10} {'load':<4} {'rmse':>9} {'nrmse':>7} {'bias':>9} {'max_abs':>9} "
                             f"{'cov2σ':>6}  unit")
                prev = None
                for r, name, unit, a in self._load_rows(rows):
                    lab = r["label"] if r["label"] != prev else ""
                    prev = r["label"]
                    lines.append(f"  {lab:<10} {name:<4} {_num(a['rmse'], '9.1f')} {_num(a['nrmse'], '7.3f'):>7} "
                                 f"{_num(a['bias'], '9.1f'):>9} {_num(a['max_abs'], '9.1f'):>9} "
                                 f"{_num(a['coverage_2sigma'], '6.3f'):>6}  {unit}")
            lines.append(f"  {'run':<10} {'ANEES':>7} {'ANIS':>7} {'ANIS/dof':>8} {'wall s':>7} {'x real time':>11} "
                         f"{'estimator us/sample':>19}")
            for r in rows:
                lines.append(f"  {r['label']:<10} {_num(r['anees'], '7.2f'):>7} {_num(r['anis'], '7.2f'):>7} "
                             f"{_num(r['anis_per_dof'], '8.3f'):>8} {_num(r['wall_s'], '7.2f'):>7} "
                             f"{_num(r['realtime_factor'], '11.2f'):>11} "
                             f"{_num(r.get('estimator_us_per_sample'), '19.1f'):>19}")
            lines.append("")
        lines.append("ANEES: 5 loads, 5 for a consistent estimator; ANIS/dof: 1; cov2σ: 0.954. Wall time: reading, "
                     "acquisition, estimation (not compilation, plots, recordings); estimator us/sample: the "
                     "estimator alone.")
        return "\n".join(lines)

    def to_markdown(self) -> str:
        """The tables of :meth:`format_text` in Markdown."""
        out = ["# Estimator comparison", ""]
        for title, rows, lg in self._groups():
            out += [f"## {title}", "", self._heading(title, rows, lg) + ".", ""]
            if any(r["accuracy"] for r in rows):
                out += ["| run | load | RMSE | nRMSE | bias | max error | 2σ coverage | unit |",
                        "|---|---|---|---|---|---|---|---|"]
                for r, name, unit, a in self._load_rows(rows):
                    out.append(f"| {r['label']} | {name} | {_num(a['rmse'], '.1f')} | {_num(a['nrmse'], '.3f')} | "
                               f"{_num(a['bias'], '+.1f')} | {_num(a['max_abs'], '.1f')} | "
                               f"{_num(a['coverage_2sigma'], '.3f')} | {unit} |")
                out.append("")
            out += ["| run | ANEES | ANIS | ANIS/dof | wall [s] | real-time factor | estimator [µs/sample] |",
                    "|---|---|---|---|---|---|---|"]
            for r in rows:
                out.append(f"| {r['label']} | {_num(r['anees'], '.2f')} | {_num(r['anis'], '.2f')} | "
                           f"{_num(r['anis_per_dof'], '.3f')} | {_num(r['wall_s'], '.2f')} | "
                           f"{_num(r['realtime_factor'], '.2f')} | {_num(r.get('estimator_us_per_sample'), '.1f')} |")
            out.append("")
        out.append("ANEES of the 5 loads (5 for a consistent estimator), ANIS per gauge (1), 2σ coverage (0.954). "
                   "Wall time: reading, acquisition and estimation (not compilation, plots or recordings); "
                   "estimator µs/sample: the estimator alone (the MHE with the UKF that runs alongside it).")
        return "\n".join(out) + "\n"

    def csv_columns(self) -> list[str]:
        cols = ["log", "estimator", "shapes", "label", "n_samples", "duration_s", "burn_in_s"]
        cols += [f"{n}_{s}" for n in LOAD_NAMES for s in STATS]
        return cols + ["anees", "anis", "anis_per_dof", "wall_s", "realtime_factor", "estimator_us_per_sample",
                       "output_s"]

    def to_csv(self) -> str:
        """One row per run and log, then the overall rows (``log`` = ``all``); SI units, empty = undefined."""
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        cols = self.csv_columns()
        w.writerow(cols)
        for r in [*self.runs, *self.overall]:
            row = []
            for c in cols:
                if "_" in c and c.split("_", 1)[0] in LOAD_NAMES:
                    name, stat = c.split("_", 1)
                    v = (r["accuracy"] or {}).get(name, {}).get(stat) if r["accuracy"] else None
                else:
                    v = r.get(c)
                row.append("" if v is None else (repr(float(v)) if isinstance(v, float) else v))
            w.writerow(row)
        return buf.getvalue()

    def write_tables(self, out_dir: str | os.PathLike, stem: str = "comparison") -> dict:
        """Write ``STEM.md`` and ``STEM.csv`` into ``out_dir`` (atomically); returns {format: path}."""
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        paths = {"markdown": out_dir / f"{stem}.md", "csv": out_dir / f"{stem}.csv"}
        _write_atomic(paths["markdown"], self.to_markdown())
        _write_atomic(paths["csv"], self.to_csv())
        self.tables = {k: str(v) for k, v in paths.items()}
        return self.tables


def _write_atomic(path: Path, text: str) -> None:
    with AtomicFile(path, "w", newline="") as f:
        f.write(text)


# --------------------------------------------------------------------------------------------
# Series kept for the plots
# --------------------------------------------------------------------------------------------
class _Series:
    """Estimate callback keeping t, loads and 1σ of every ``stride``-th sample; the stride doubles whenever
    more than ``max_points`` are held (bounded memory for any log length)."""

    def __init__(self, max_points: int = MAX_PLOT_POINTS):
        self.max_points = int(max_points)
        self.stride = 1
        self.n = 0
        self._parts: list[tuple[np.ndarray, ...]] = []
        self._held = 0

    def __call__(self, chunk) -> None:
        k = self.n + np.arange(chunk.t.size)
        self.n += chunk.t.size
        sel = k % self.stride == 0
        if sel.any():
            tr = chunk.truth if chunk.truth is not None else np.full((chunk.t.size, 5), np.nan)
            self._parts.append((k[sel], np.asarray(chunk.t)[sel], np.asarray(chunk.loads)[sel],
                                np.asarray(chunk.sigma_loads)[sel], np.asarray(tr)[sel]))
            self._held += int(sel.sum())
        while self._held > self.max_points:
            self.stride *= 2
            self._parts = [tuple(a[p[0] % self.stride == 0] for a in p) for p in self._parts]
            self._held = sum(p[0].size for p in self._parts)

    def arrays(self):
        """(t (n,), loads (n, 5), sigma (n, 5), truth (n, 5), NaN without truth) of the kept samples."""
        if not self._parts:
            return np.empty(0), np.empty((0, 5)), np.empty((0, 5)), np.empty((0, 5))
        return tuple(np.concatenate([p[i] for p in self._parts]) for i in (1, 2, 3, 4))


# --------------------------------------------------------------------------------------------
# Plots (matplotlib's object API with the Agg canvas: no pyplot, no global backend)
# --------------------------------------------------------------------------------------------
_SCALE = np.array([1e-3, 1e-3, 1e-3, 1e-3, 1e-3])
_PLOT_UNITS = ("kN", "kN", "kN", "kN m", "kN m")


def _save_png(fig, path: Path) -> None:
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110))


def plot_loads(path, title: str, runs: Sequence[dict], truth_t=None, truth=None) -> Path:
    """Loads against time, one panel per load: each run's estimate with its 2σ band, the truth in black,
    the burn-in shaded. ``runs``: dicts with label, t, loads, sigma (SI), burn_in_s."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 11), layout="constrained")
    axs = fig.subplots(5, 1, sharex=True)
    colors = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")
    for i, ax in enumerate(axs):
        lo, hi = [], []
        for j, r in enumerate(runs):
            if r["t"].size == 0:
                continue
            c = colors[j % len(colors)]
            y = r["loads"][:, i] * _SCALE[i]
            s = 2 * r["sigma"][:, i] * _SCALE[i]
            ax.fill_between(r["t"], y - s, y + s, color=c, alpha=0.2, lw=0)
            ax.plot(r["t"], y, color=c, lw=0.9, label=f"{r['label']} ± 2σ")
            after = r["t"] >= r["t"][0] + (r.get("burn_in_s") or 0.0)
            if after.any():
                lo.append(np.nanmin(y[after] - np.minimum(s[after], np.nanmedian(s[after]) * 3)))
                hi.append(np.nanmax(y[after] + np.minimum(s[after], np.nanmedian(s[after]) * 3)))
        if truth is not None:
            ax.plot(truth_t, truth[:, i] * _SCALE[i], color="black", lw=1.1, ls="--", label="truth")
            fin = np.isfinite(truth[:, i])
            if fin.any():
                lo.append(np.min(truth[fin, i]) * _SCALE[i])
                hi.append(np.max(truth[fin, i]) * _SCALE[i])
        b = max((r.get("burn_in_s") or 0.0) for r in runs) if runs else 0.0
        t0 = min((r["t"][0] for r in runs if r["t"].size), default=0.0)
        if b > 0:
            ax.axvspan(t0, t0 + b, color="0.85", lw=0, label="burn-in")
        lo = [v for v in lo if np.isfinite(v)]
        hi = [v for v in hi if np.isfinite(v)]
        if lo and hi:
            a, z = min(lo), max(hi)
            pad = max(0.1 * (z - a), 0.02 * FULL_SCALE[i] * _SCALE[i])
            ax.set_ylim(a - pad, z + pad)
        ax.set_ylabel(f"{LOAD_NAMES[i]} [{_PLOT_UNITS[i]}]")
        ax.grid(alpha=0.3)
    axs[0].legend(loc="upper right", fontsize=8, ncol=4)
    axs[-1].set_xlabel("t [s] from the first strain sample")
    fig.suptitle(title)
    path = Path(path)
    _save_png(fig, path)
    return path


def plot_errors(path, title: str, runs: Sequence[dict]) -> Path:
    """Histograms of the estimation error (estimate − truth) after the burn-in, one panel per load, one
    step histogram per run with its RMSE and bias in the legend. ``runs``: dicts with label, err (n, 5)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(14, 3.8), layout="constrained")
    axs = fig.subplots(1, 5)
    for i, ax in enumerate(axs):
        es = [r["err"][:, i] * _SCALE[i] for r in runs]
        es = [e[np.isfinite(e)] for e in es]
        allv = np.concatenate(es) if es else np.empty(0)
        if allv.size:
            a, z = np.percentile(allv, [0.5, 99.5])
            a, z = min(a, 0.0), max(z, 0.0)
            if z - a <= 0:
                a, z = a - 1e-3, z + 1e-3
            edges = np.linspace(a, z, 51)
            for r, e in zip(runs, es):
                if e.size:
                    rm = math.sqrt(float(np.mean(e * e)))
                    ax.hist(np.clip(e, a, z), bins=edges, histtype="step", lw=1.2, density=True,
                            label=f"{r['label']}: rmse {rm:.3g}, bias {np.mean(e):+.3g}")
            ax.axvline(0.0, color="black", lw=0.8)
            ax.legend(fontsize=7, loc="upper left")
        ax.set_xlabel(f"{LOAD_NAMES[i]} error [{_PLOT_UNITS[i]}]")
        ax.grid(alpha=0.3)
    axs[0].set_ylabel("density")
    fig.suptitle(title)
    path = Path(path)
    _save_png(fig, path)
    return path


# --------------------------------------------------------------------------------------------
# One log, all runs (runs in a worker process when jobs > 1)
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _LogJob:
    index: int
    log: str
    stem: str
    specs: tuple
    config: str | None
    duration: float | None
    out_dir: str | None
    plots: bool
    rrd: str | None
    warm_up: bool = True
    #: The instrumented bearing (None: the built-in HBU3).
    bearing: object = None
    #: Gauge calibration file (None: nominal gauges, or the config's [calibration]).
    calibration: str | None = None


def _check_available(specs: Sequence[RunSpec], rrd: bool) -> None:
    if any(s.estimator == "mhe" for s in specs) and not mhe_available():
        raise CompareError("the MHE is not available in this installation (casadi is missing); run with "
                           "--estimators ukf")
    if rrd and not rrd_available():
        raise CompareError("Rerun recordings are not available in this installation (flexbearing.replay.views._rrd "
                           "is missing); run without --rrd")


def mhe_available() -> bool:
    """True when the MHE replay is installed."""
    return importlib.util.find_spec("casadi") is not None


def rrd_available() -> bool:
    """True when the Rerun recording writer is installed."""
    return importlib.util.find_spec("flexbearing.replay.views._rrd") is not None


class _Timed:
    """One callback calling several, with the time spent in them (outputs, not estimation)."""

    def __init__(self, callbacks):
        self.callbacks = tuple(callbacks)
        self.seconds = 0.0

    def __call__(self, chunk) -> None:
        t = time.perf_counter()
        for cb in self.callbacks:
            cb(chunk)
        self.seconds += time.perf_counter() - t


def _estimator_us(res: dict) -> float | None:
    """The estimator's own time per sample [µs] (no reading, acquisition, outputs): the UKF's filter time; for
    the MHE its solves plus the UKF that runs alongside (cage phases, offsets)."""
    f, m = res.get("filter_us_per_sample"), res.get("mhe_us_per_sample")
    if res.get("estimator", "ukf") == "mhe":
        return None if m is None else m + (f or 0.0)
    return f


def _record(job: _LogJob, spec: RunSpec, res: dict, output_s: float = 0.0) -> dict:
    wall = max(float(res["wall_s"]) - output_s, 1e-9)
    dur = float(res["duration_s"])
    n = int(res["n_samples"])
    r = {"log": job.log, "estimator": res.get("estimator", spec.estimator), "shapes": int(res.get("shapes", spec.shapes)),
         "label": spec.label, "n_samples": n, "duration_s": dur,
         "burn_in_s": res.get("burn_in_s"), "accuracy": res.get("accuracy"), "anees": res.get("anees"),
         "anis": res.get("anis"), "anis_per_dof": res.get("anis_per_dof"), "wall_s": wall,
         "realtime_factor": dur / wall, "us_per_sample": wall / n * 1e6 if n else None,
         "filter_us_per_sample": res.get("filter_us_per_sample"), "mhe_us_per_sample": res.get("mhe_us_per_sample"),
         "estimator_us_per_sample": _estimator_us(res), "output_s": output_s,
         "gated_samples": res.get("gated_samples"), "acquisitions": res.get("acquisitions")}
    for k in MHE_KEYS:
        if k in res:
            r[k] = res[k]
    return r


def _run_log(job: _LogJob, progress: Callable[[int, int, float], None] | None = None) -> tuple[list[dict], dict]:
    """Replay one log through every run; plots and recording; returns (run records, log record)."""
    from ..pipeline._pipeline import EstimateStream
    from ..pipeline._replay import build_ukf

    base = _config(job.config, None, job.bearing, job.calibration)
    if job.warm_up:  # the MHE runs the UKF alongside: its warm-up covers both
        warm_up(job.log, job.config, ("mhe",) if any(s.estimator == "mhe" for s in job.specs) else ("ukf",),
                bearing=job.bearing, calibration=job.calibration)
    rec_cm = contextlib.nullcontext(None)
    if job.rrd:
        from ._rrd import RecordingWriter

        rec_cm = RecordingWriter(job.rrd, build_ukf(base).measurement, log_path=job.log,
                                 surface_radius=base.instrumented.ring.outer_radius,
                                 properties={"comparison": {
                                     "labels": ", ".join(s.label for s in job.specs),
                                     "config": job.config or "defaults", "duration_s": job.duration or "log"}})
    records, kept = [], []
    with rec_cm as rec:
        for k, spec in enumerate(job.specs):
            cfg = _config(job.config, spec.shapes, job.bearing, job.calibration)
            ukf = build_ukf(cfg) if spec.estimator == "ukf" else None
            series = _Series()
            cbs = [series]
            if rec is not None:  # the recording's model is the config's M; a variant brings its own
                own = None if spec.shapes == base.ukf.shapes else (ukf or build_ukf(cfg)).measurement
                cbs.append(rec.sink(spec.label, measurement=own))
            prog = None
            if progress is not None:
                def prog(done, total, _k=k):
                    progress(job.index, _k, min(done / total, 1.0) if total else 0.0)
            timed = _Timed(cbs)
            stream = EstimateStream(job.log, cfg, estimator=spec.estimator, ukf=ukf, progress=prog,
                                    t_end=job.duration)
            for ch in stream:
                timed(ch)
            res = stream.summary
            if rec is not None:
                rec.add_warnings(spec.label, res.get("warnings"))
            if progress is not None:
                progress(job.index, k, 1.0)
            records.append(_record(job, spec, res, timed.seconds) | {"_acc": stream.accuracy})
            log.info("%s: %s in %.1f s (of which %.1f s plots and recording)", Path(job.log).name, spec.label,
                     res["wall_s"], timed.seconds)
            kept.append(series)
    # the truth came with the estimates (the stream's, on each run's kept times)
    arrays = [s.arrays() for s in kept]
    t_all = np.concatenate([a[0] for a in arrays]) if arrays else np.empty(0)
    t_all, first = np.unique(t_all, return_index=True)
    tr_all = np.concatenate([a[3] for a in arrays])[first] if arrays else np.empty((0, 5))
    truth_all = tr_all if np.isfinite(tr_all).any() else None
    plot_runs = []
    for r, (t, loads, sig, truth) in zip(records, arrays):
        after = t >= (t[0] if t.size else 0.0) + (r["burn_in_s"] or 0.0)
        has = truth_all is not None
        plot_runs.append({"label": r["label"], "t": t, "loads": loads, "sigma": sig, "burn_in_s": r["burn_in_s"],
                          "err": (loads - truth)[after] if has else np.empty((0, 5))})
    plots = []
    if job.plots and job.out_dir:
        out = Path(job.out_dir)
        name = Path(job.log).name
        tt = t_all if truth_all is not None else None
        plots.append(str(plot_loads(out / f"{job.stem}-loads.png", f"{name}: loads and 2σ bands",
                                    plot_runs, tt, truth_all)))
        if truth_all is not None:
            plots.append(str(plot_errors(out / f"{job.stem}-errors.png", f"{name}: error after the burn-in",
                                         plot_runs)))
    info = {"log": job.log, "duration_s": records[0]["duration_s"] if records else None, "plots": plots,
            "rrd": job.rrd}
    return records, info


# worker-process state
_QUEUE = None


def _init_worker(queue, level: int) -> None:
    global _QUEUE
    _QUEUE = queue
    logging.basicConfig(level=level, format="flexbearing: %(levelname)s: %(message)s")


def _worker(job: _LogJob):
    prog = None
    if _QUEUE is not None:
        def prog(i, k, frac):
            _QUEUE.put((i, k, frac))
    try:
        return _run_log(job, prog)
    except (ValueError, OSError) as e:  # user errors: as one picklable message naming the log
        msg = str(e)
        raise CompareError(msg if job.log in msg or Path(job.log).name in msg else f"{job.log}: {msg}") from None


def _unique_stems(logs: Sequence[Path]) -> list[str]:
    seen: dict[str, int] = {}
    out = []
    for p in logs:
        s = p.stem
        seen[s] = seen.get(s, 0) + 1
        out.append(s if seen[s] == 1 else f"{s}-{seen[s]}")
    return out


#: When the strain observation model is not ready after this long [s], its FE study is being computed (a
#: first run) and :func:`precompile` starts in a second process.
PRECOMPILE_AFTER_S = 1.0


def _config(config, shapes=None, bearing=None, calibration=None):
    """The replay config of ``config`` (a TOML path or None) with ``shapes``, the instrumented ``bearing`` and
    the ``calibration`` file."""
    import dataclasses

    from ..pipeline._replay import load_replay_config

    cfg = load_replay_config(config, shapes, calibration)
    return cfg if bearing is None else dataclasses.replace(cfg, bearing=bearing)


def prepare(config=None, progress: bool = True, precompile_log=None, estimators: Sequence[str] = ("ukf",),
            bearing=None) -> None:
    """The one-time work before the timed runs: the FE studies of ``bearing``'s ring model and strain
    observation model (computed once per machine and bearing, then cached on disk; a progress bar on a
    terminal). On a first run, while the FE study
    computes (single-threaded, about 1.5 min), a second process compiles the estimators' kernels
    (:func:`precompile` on ``precompile_log``), which would otherwise take another half minute after it."""
    import multiprocessing as mp
    import threading

    from .. import _progress
    from ..simulator._truth import estimator_strain_model, ring_model

    t0 = time.perf_counter()
    proc = None

    def start():
        nonlocal proc
        proc = mp.get_context("spawn").Process(
            target=_precompile_main, args=(str(precompile_log), tuple(estimators),
                                           logging.getLogger().getEffectiveLevel()), daemon=True)
        proc.start()
        log.info("FE study running: compiling the estimators in a second process meanwhile")

    timer = threading.Timer(PRECOMPILE_AFTER_S, start) if precompile_log is not None else None
    if timer is not None:
        timer.start()
    try:
        with contextlib.ExitStack() as stack:
            shown = []

            def fe_progress(done, total, stage):  # a bar only once the study is being computed
                if not shown:
                    shown.append(_progress.stage_callback(stack.enter_context(
                        _progress.bar(None, "FE study of the outer ring (first run only, cached)"))))
                shown[0](done, total, stage)

            cb = fe_progress if progress and _progress.enabled() else None
            ring_model(bearing, progress=cb)
            estimator_strain_model(progress=cb, ib=bearing)
    finally:
        if timer is not None:
            timer.cancel()
            timer.join()
    log.info("strain observation model ready in %.1f s", time.perf_counter() - t0)
    if proc is not None:
        proc.join()
        log.info("compilation done %.1f s after the start (exit code %s)", time.perf_counter() - t0, proc.exitcode)


def _standin_strain_model(ib):
    """A strain observation model of ``ib``'s gauge layout with the FE model's array shapes and types, from a
    closed form (the ring on an elastic foundation: G ∝ e^(−β|x|) (cos βx − sin β|x|), x the azimuth from the
    gauge). For :func:`precompile` only: compiled kernels depend on types, not values."""
    from flexbearing.model import StrainModel

    b, lay = ib.bearing, ib.gauges
    n = 360
    az = np.arange(n) * 2 * np.pi / n
    z_rows = np.array([r.outer_groove_center_z for r in b.rows])
    x = (az[:, None] - lay.azimuth[None, :] + np.pi) % (2 * np.pi) - np.pi
    shape = np.exp(-6 * np.abs(x)) * (np.cos(6 * x) - np.sin(6 * np.abs(x)))
    G_rz = np.zeros((len(b.rows), n, 2, lay.n))
    for r in range(len(b.rows)):
        w = np.exp(-((lay.z - z_rows[r]) / 0.013) ** 2)
        G_rz[r, :, 0, :] = 7e-8 * w * shape
        G_rz[r, :, 1, :] = 2e-8 * np.sign(z_rows[r]) * w * shape
    a0 = np.array([r.free_contact_angle for r in b.rows])
    G = G_rz[:, :, 0, :] * np.cos(a0)[:, None, None] + G_rz[:, :, 1, :] * np.sin(a0)[:, None, None]
    return StrainModel(az, G, lay, np.ascontiguousarray(G_rz), {"source": "stand-in for compilation"},
                       np.ascontiguousarray(0.1 * G_rz))


def precompile(log_path, estimators: Sequence[str] = ("ukf",)) -> None:
    """Compile the estimators' kernels (numba, cached on disk) without the FE study: replay the first samples
    of ``log_path`` with the default config and a stand-in strain model; the estimates are discarded."""
    from flexbearing.estimator import BearingUKF
    from flexbearing.model import StrainMeasurement, ball_set

    from ..pipeline._pipeline import replay
    from ..pipeline._replay import load_replay_config
    from ..formats._ringfile import default_ring_model

    cfg = load_replay_config(None)
    ib = cfg.instrumented  # the built-in bearing: its shipped ring model needs no FE study
    ring = default_ring_model().truncated(cfg.ukf.shapes, cfg.ukf.harmonics)
    t_end = max(cfg.ukf.acquire_s, cfg.ukf.refine_s) + WARM_EXTRA_S
    for est in ("mhe",) if "mhe" in estimators else ("ukf",):  # the MHE runs the UKF alongside
        ukf = BearingUKF(StrainMeasurement(ball_set(ib.bearing), ring, _standin_strain_model(ib)), cfg.ukf,
                         theta=cfg.theta)
        replay(log_path, cfg, estimator=est, ukf=ukf, t_end=t_end)


def _precompile_main(log_path, estimators, level) -> None:
    logging.basicConfig(level=max(level, logging.ERROR), format="flexbearing: %(levelname)s: %(message)s")
    try:
        precompile(log_path, estimators)
    except Exception as e:  # the workers compile what this could not
        log.info("pre-compilation failed (%s: %s); the runs compile on their own", type(e).__name__, e)


#: Estimators already warmed up in this process.
_WARM: set = set()
#: Log time of a warm-up replay beyond the acquisition window [s] (the MHE solves a few windows).
WARM_EXTRA_S = 0.05


def warm_up(log_path, config=None, estimators: Sequence[str] = ("ukf",), bearing=None, calibration=None) -> None:
    """Replay the first few samples of ``log_path`` through each estimator not yet run in this process,
    untimed: the compiled kernels are loaded (compiled and cached on disk on a first run, about 30 s). The MHE
    replay runs the UKF too, so it warms both up."""
    from ..pipeline._pipeline import replay

    cfg = _config(config, None, bearing, calibration)
    t_end = max(cfg.ukf.acquire_s, cfg.ukf.refine_s) + WARM_EXTRA_S
    for est in estimators:
        if est in _WARM:
            continue
        t0 = time.perf_counter()
        replay(log_path, cfg, estimator=est, t_end=t_end)
        _WARM.update(("ukf", est))
        log.info("%s warm-up (loads the compiled kernels; compiles them on a first run) in %.1f s", est,
                 time.perf_counter() - t0)


def compare(logs: Sequence[str | os.PathLike], *, estimators: Sequence[str] = ESTIMATORS, shapes: Sequence[int] = (),
            config: str | os.PathLike | None = None, duration: float | None = None,
            out_dir: str | os.PathLike | None = None, plots: bool = True,
            rrd: Sequence[str | os.PathLike | None] | None = None, jobs: int = 1, warm_up: bool = True,
            tables: bool = True, bearing=None, calibration: str | os.PathLike | None = None) -> Comparison:
    """Replay every log through every run (:func:`run_specs`); returns the :class:`Comparison`.

    ``out_dir`` receives ``comparison.md``, ``comparison.csv`` (``tables``) and, with ``plots``,
    ``STEM-loads.png`` and ``STEM-errors.png`` per log; ``rrd`` is one recording path (or None) per log;
    ``jobs`` > 1 replays logs in that many processes. Raises :class:`CompareError` (a ValueError) for bad
    arguments, FileNotFoundError for a missing log. ``bearing``: the instrumented bearing of the logs (an
    :class:`~flexbearing.model.InstrumentedBearing`; None: the built-in HBU3). ``calibration``: a gauge
    calibration file (``flexbearing calibrate --out``) applied to every run.
    """
    from .. import _progress

    t0 = time.perf_counter()
    paths = [Path(p) for p in logs]
    if not paths:
        raise CompareError("no log given")
    for p in paths:
        if not p.is_file():
            raise FileNotFoundError(f"{p}: no such file")
    if int(jobs) < 1:
        raise CompareError(f"--jobs must be >= 1, got {jobs}")
    if duration is not None and not duration > 0:
        raise CompareError(f"--duration must be > 0, got {duration}")
    rrd = list(rrd) if rrd is not None else [None] * len(paths)
    if len(rrd) != len(paths):
        raise CompareError("rrd: one path (or None) per log")
    base = _config(config, None, bearing, calibration)
    specs = run_specs(list(estimators), base.ukf.shapes, list(shapes))
    _check_available(specs, any(r is not None for r in rrd))
    if (plots or tables) and out_dir is None:
        raise CompareError("out_dir is required for plots and tables")
    if out_dir is not None:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
    for r in rrd:
        if r is not None:
            Path(r).parent.mkdir(parents=True, exist_ok=True)
    from ..pipeline._pipeline import check_log

    for p in paths:  # a log of another bearing is refused before that bearing's models are derived
        check_log(p, base)
    prepare(config, precompile_log=paths[0] if warm_up else None,
            estimators=tuple(dict.fromkeys(s.estimator for s in specs)), bearing=bearing)
    stems = _unique_stems(paths)
    work = [_LogJob(i, str(p), stems[i], tuple(specs), None if config is None else str(config), duration,
                    None if out_dir is None else str(out_dir), bool(plots), None if rrd[i] is None else str(rrd[i]),
                    bool(warm_up), bearing, None if calibration is None else str(calibration))
            for i, p in enumerate(paths)]
    n_jobs = min(int(jobs), len(work))
    t_runs = time.perf_counter()
    results: list = [None] * len(work)
    total = len(work) * len(specs)
    with _progress.bar(total, "compare", unit="run") as bar:
        frac = np.zeros((len(work), len(specs)))

        def report(i, k, f):
            frac[i, k] = f
            bar.n = round(float(frac.sum()), 2)
            bar.refresh()

        if n_jobs == 1:
            for j in work:
                results[j.index] = _run_log(j, report if _progress.enabled() else None)
        else:
            results = _run_parallel(work, n_jobs, report if _progress.enabled() else None)
    log.info("%d runs on %d logs in %.1f s (%d processes)", total, len(work), time.perf_counter() - t_runs, n_jobs)
    runs = [r for recs, _ in results for r in recs]
    cmp = Comparison(runs=runs, overall=_overall(runs, specs), logs=[info for _, info in results])
    if tables and out_dir is not None:
        cmp.write_tables(out_dir)
    cmp.wall_s = time.perf_counter() - t0
    return cmp


def _run_parallel(work: list[_LogJob], n_jobs: int, report) -> list:
    import multiprocessing as mp
    import queue as queue_mod
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    # spawn: no state inherited from this process (threads of progress bars, numba, casadi); the workers load
    # the compiled filter from numba's disk cache, which the warm-up filled
    ctx = mp.get_context("spawn")
    q = ctx.Queue() if report is not None else None
    results: list = [None] * len(work)
    with ProcessPoolExecutor(max_workers=n_jobs, mp_context=ctx, initializer=_init_worker,
                             initargs=(q, logging.getLogger().getEffectiveLevel())) as ex:
        futs = {ex.submit(_worker, j): j.index for j in work}
        pending = set(futs)
        while pending:
            done, pending = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
            if q is not None:
                with contextlib.suppress(queue_mod.Empty):
                    while True:
                        report(*q.get_nowait())
            for f in done:
                results[futs[f]] = f.result()
    return results
