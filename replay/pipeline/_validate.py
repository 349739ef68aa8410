"""Validation study (paper §4, Tables 3 and 4, Figs. 6 and 7) against the full-compliance reference.

For each load case the reference model (full FE raceway compliance, actual contact angles), the rigid
model and the flexible model with M = 1, 2, 3, 4, 6, 10 are each solved for the same applied loads; the
element-load RMSE of each model against the reference is taken over all balls of both rows, with the
balls at cage angle 0 (ball 0 of each row at ψ = 0, as in Fig. 6), and also averaged over cage angles
across one ball spacing (``rmse_cage_avg``), which removes the dependence on where the balls happen to
sit.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from flexbearing.model import (
    LOAD_NAMES, BallSet, RaceCompliance, RingModel, ball_state, solve_flexible, solve_reference, solve_rigid)

from ..formats._atomic import atomic_write

#: Table 3 (pure radial) and Table 4 (combined Fx, Fz, Mx) load cases [N, N m].
CASES = (
    ("radial 3 kN", (3e3, 0, 0, 0, 0)),
    ("radial 4 kN", (4e3, 0, 0, 0, 0)),
    ("radial 5 kN", (5e3, 0, 0, 0, 0)),
    ("radial 6 kN", (6e3, 0, 0, 0, 0)),
    ("combined 4.9 kN, 5.1 kN, 1.5 kNm", (4.9e3, 0, 5.1e3, 1.5e3, 0)),
    ("combined 5.0 kN, 2.9 kN, 0.9 kNm", (5.0e3, 0, 2.9e3, 0.9e3, 0)),
    ("combined 5.0 kN, -2.9 kN, -0.9 kNm", (5.0e3, 0, -2.9e3, -0.9e3, 0)),
    ("combined 4.9 kN, -5.1 kN, -1.5 kNm", (4.9e3, 0, -5.1e3, -1.5e3, 0)),
)
#: Model variants of Tables 3 and 4.
SHAPES = (1, 2, 3, 4, 6, 10)

#: The paper's Tables 3 and 4 (RMSE [N] against BEAST), for the docs and the report.
PAPER = {
    "radial 3 kN": (15, 15, 7, 5, 5, 5, 5),
    "radial 4 kN": (22, 22, 9, 5, 5, 5, 5),
    "radial 5 kN": (30, 30, 10, 6, 6, 6, 6),
    "radial 6 kN": (38, 38, 13, 8, 8, 7, 7),
    "combined 4.9 kN, 5.1 kN, 1.5 kNm": (424, 424, 139, 120, 98, 92, 92),
    "combined 5.0 kN, 2.9 kN, 0.9 kNm": (232, 232, 110, 90, 77, 74, 74),
    "combined 5.0 kN, -2.9 kN, -0.9 kNm": (214, 214, 89, 87, 72, 66, 67),
    "combined 4.9 kN, -5.1 kN, -1.5 kNm": (423, 423, 136, 137, 111, 100, 101),
}


class CaseResult(NamedTuple):
    """One validation case."""

    name: str
    #: Applied loads (5,) [N, N m].
    loads: np.ndarray
    #: RMSE per model name ("rigid", "M1", ...) at cage angle 0 [N].
    rmse: dict
    #: RMSE per model averaged (RMS) over cage angles across one ball spacing [N].
    rmse_cage_avg: dict
    #: Peak element load per model and for "reference" [N].
    peak: dict
    #: Element loads Q (n_cage, N) per model and "reference" [N], and the ball azimuths (n_cage, N).
    Q: dict
    alpha: dict
    azimuth: np.ndarray


def run_case(balls: BallSet, ring: RingModel, race: RaceCompliance, name: str, loads,
             shapes=SHAPES, n_cage: int = 8) -> CaseResult:
    """Solve one case with every model, at ``n_cage`` cage angles across one ball spacing."""
    Z = balls.bearing.rows[0].n_balls
    cage = np.arange(n_cage) * (2 * np.pi / Z) / n_cage
    F = np.broadcast_to(np.asarray(loads, float), (n_cage, 5))
    _, ref = solve_reference(balls, race, F, cage)
    Q = {"reference": ref.state.Q}
    alpha = {"reference": ref.state.alpha}
    rig = ball_state(balls, solve_rigid(balls, F, cage).displacement, cage)
    Q["rigid"], alpha["rigid"] = rig.Q, rig.alpha
    for M in shapes:
        _, fs = solve_flexible(balls, ring.truncated(M), F, cage)
        Q[f"M{M}"], alpha[f"M{M}"] = fs.state.Q, fs.state.alpha
    rmse, rmse_avg, peak = {}, {}, {}
    for k, q in Q.items():
        peak[k] = float(q[0].max())
        if k == "reference":
            continue
        err = q - Q["reference"]
        rmse[k] = float(np.sqrt(np.mean(err[0] ** 2)))
        rmse_avg[k] = float(np.sqrt(np.mean(err**2)))
    return CaseResult(name, np.asarray(loads, float), rmse, rmse_avg, peak, Q, alpha, ref.state.azimuth)


def run_validation(balls: BallSet, ring: RingModel, race: RaceCompliance, cases=CASES, progress=None):
    """All cases; ``progress(done, total, name)`` is called after each."""
    out = []
    for i, (name, loads) in enumerate(cases):
        out.append(run_case(balls, ring, race, name, loads))
        if progress:
            progress(i + 1, len(cases), name)
    return out


def to_json(results) -> dict:
    """The ``--json`` document: ``cases`` with name, loads, rmse (and extras)."""
    return {
        "cases": [
            {
                "name": r.name,
                "loads": dict(zip(LOAD_NAMES, map(float, r.loads))),
                "rmse": r.rmse,
                "rmse_cage_avg": r.rmse_cage_avg,
                "peak": r.peak,
                "paper_rmse": dict(zip(["rigid"] + [f"M{m}" for m in SHAPES], PAPER[r.name]))
                if r.name in PAPER else None,
            }
            for r in results
        ]
    }


def format_table(results) -> str:
    """Tables 3 and 4 side by side with the paper's figures."""
    models = ["rigid"] + [f"M{m}" for m in SHAPES]
    head = f"{'case':36s} " + " ".join(f"{m:>7s}" for m in models)
    lines = ["element-load RMSE against the reference model [N] (cage angle 0; paper's value in brackets)", head]
    for r in results:
        paper = PAPER.get(r.name)
        lines.append(f"{r.name:36s} " + " ".join(f"{r.rmse[m]:7.1f}" for m in models))
        if paper:
            lines.append(f"{'  (paper, vs BEAST)':36s} " + " ".join(f"{'(' + str(p) + ')':>7s}" for p in paper))
    lines.append("")
    lines.append("peak element load [N]: " + "; ".join(
        f"{r.name}: reference {r.peak['reference']:.0f}, rigid {r.peak['rigid']:.0f}, M6 {r.peak['M6']:.0f}"
        for r in results[:4]))
    return "\n".join(lines)


def plot_case(result: CaseResult, balls: BallSet, path, models=("reference", "M4", "rigid")) -> None:
    """Fig. 6/7-style plot: element load and operating contact angle against azimuth, per row."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = balls.bearing.rows
    fig, axes = plt.subplots(2, len(rows), figsize=(5.5 * len(rows), 6.5), sharex=True)
    axes = np.atleast_2d(axes).reshape(2, len(rows))
    styles = {"reference": dict(color="k", lw=2.0), "rigid": dict(color="tab:red", ls="--"),
              "M4": dict(color="tab:blue"), "M6": dict(color="tab:green")}
    for k, row in enumerate(rows):
        sl = slice(balls.offsets[k], balls.offsets[k + 1])
        psi = (result.azimuth[:, sl].ravel() + np.pi) % (2 * np.pi) - np.pi
        order = np.argsort(psi)
        for m in models:
            q = result.Q[m][:, sl].ravel()[order]
            a = np.degrees(np.abs(result.alpha[m][:, sl].ravel()[order]))
            loaded = q > 0
            axes[0, k].plot(np.degrees(psi[order]), q, label=m, **styles.get(m, {}))
            a_plot = np.where(loaded, a, np.nan)
            axes[1, k].plot(np.degrees(psi[order]), a_plot, label=m, **styles.get(m, {}))
        axes[0, k].set_title(f"{row.name} row")
        axes[0, k].set_ylabel("element load Q [N]")
        axes[1, k].set_ylabel("|operating contact angle| [deg]")
        axes[1, k].set_xlabel("azimuth ψ [deg]")
        for ax in axes[:, k]:
            ax.grid(True, alpha=0.3)
            ax.set_xlim(-180, 180)
    axes[0, 0].legend()
    loads = ", ".join(f"{n}={v:g}" for n, v in zip(LOAD_NAMES, result.loads) if v)
    fig.suptitle(f"{result.name}  ({loads})")
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110))
    plt.close(fig)


def interpolation_check(balls: BallSet, race: RaceCompliance, loads=(5e3, 0, 0, 0, 0), n_cage: int = 8) -> dict:
    """Element-load change of the reference model when its Green's function grid is halved.

    A bound on the interpolation error of the reference at the ball azimuths, to set against the
    truncation errors (the M-model RMSE) the validation judges.
    """
    Z = balls.bearing.rows[0].n_balls
    cage = np.arange(n_cage) * (2 * np.pi / Z) / n_cage
    F = np.broadcast_to(np.asarray(loads, float), (n_cage, 5))
    _, fine = solve_reference(balls, race, F, cage)
    _, coarse = solve_reference(balls, race.coarsened(), F, cage)
    d = coarse.state.Q - fine.state.Q
    return {"loads": dict(zip(LOAD_NAMES, map(float, loads))), "grid_deg": float(np.degrees(race.azimuth[1])),
            "rmse_N": float(np.sqrt(np.mean(d**2))), "max_N": float(np.abs(d).max())}
