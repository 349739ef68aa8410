"""``flexbearing solve``: JSON schema, equilibrium at the solution, errors for bad --load."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from flexbearing.replay import loads_vector, parse_load
from flexbearing.replay.cli import main

EXAMPLES = Path(__file__).resolve().parents[2] / "docs" / "examples"


def _json(capsys, *argv):
    rc = main(["solve", *argv, "--json"])
    out = capsys.readouterr().out
    return rc, json.loads(out)


def test_solve_json_schema_radial(capsys):
    rc, d = _json(capsys, "--load", "Fx=5000")
    assert rc == 0
    assert set(d["displacement"]) == {"dx", "dy", "dz", "gx", "gy"}
    assert set(d["loads"]) == {"Fx", "Fy", "Fz", "Mx", "My"}
    assert [r["name"] for r in d["rows"]] == ["outboard", "inboard"]
    for r in d["rows"]:
        assert len(r["azimuth"]) == len(r["Q"]) == len(r["alpha"]) == 15
    peak = max(max(r["Q"]) for r in d["rows"])
    assert 700 < peak < 1000
    assert d["converged"] and d["iterations"] >= 1
    assert d["truncated"] is False and d["within_capacity"] is True
    assert 1e9 < d["max_contact_pressure"] < 4.2e9
    assert d["loads"]["Fx"] == pytest.approx(5000, rel=1e-9)


def test_solve_combined_case(capsys):
    rc, d = _json(capsys, "--load", "Fx=4.9kN", "--load", "Fz=5.1kN", "--load", "Mx=1.5kNm")
    F = np.array([4900, 0, 5100, 1500, 0.0])
    got = np.array([d["loads"][k] for k in ("Fx", "Fy", "Fz", "Mx", "My")])
    assert rc == 0 and d["converged"]
    assert np.abs(got - F).max() < 1e-6 * np.abs(F).max()


def test_solve_toml_bearing_same_as_builtin(capsys):
    _, a = _json(capsys, "--load", "Fx=5000", "--load", "My=-400")
    _, b = _json(capsys, "--load", "Fx=5000", "--load", "My=-400", "--bearing", str(EXAMPLES / "hbu3.toml"))
    assert a["displacement"] == b["displacement"]


def test_solve_over_capacity_still_answers(capsys):
    rc, d = _json(capsys, "--load", "Fx=15kN", "--load", "Fy=15kN", "--load", "Fz=15kN",
                  "--load", "Mx=5kNm", "--load", "My=5kNm")
    assert rc == 0 and d["converged"]
    assert d["within_capacity"] is False
    assert d["max_contact_pressure"] > 4.2e9
    assert any("exceeds" in n for n in d["capacity_notes"])
    main(["solve", "--load", "Fx=15kN", "--load", "Fy=15kN", "--load", "Fz=15kN",
          "--load", "Mx=5kNm", "--load", "My=5kNm"])
    assert "exceeds the bearing's capacity" in capsys.readouterr().out


@pytest.mark.parametrize("text,msg", [
    ("Fx5000", "expected NAME=VALUE"),
    ("Fq=3", "unknown load 'Fq'"),
    ("Fx=abc", "expected NAME=VALUE"),
    ("Fx=3kNm", "does not fit Fx"),
    ("Mx=2kN", "does not fit Mx"),
])
def test_bad_load(text, msg, capsys):
    with pytest.raises(ValueError, match=msg):
        parse_load(text)
    assert main(["solve", "--load", text]) == 2
    assert msg in capsys.readouterr().err


def test_load_units_and_duplicates():
    assert parse_load("fx=5kN") == ("Fx", 5000.0)
    assert parse_load("My=-0.9kNm") == ("My", -900.0)
    assert parse_load("Mx = 1.5e3") == ("Mx", 1500.0)
    with pytest.raises(ValueError, match="more than once"):
        loads_vector(["Fx=1", "Fx=2"])


def test_unloadable_single_row_exit_code(tmp_path, capsys):
    p = tmp_path / "ac.toml"
    p.write_text("""name = "ac"
[[rows]]
n_balls = 12
ball_diameter = 0.01
pitch_diameter = 0.05
inner_conformity = 0.52
outer_conformity = 0.53
contact_angle_deg = 40
""")
    assert main(["solve", "--bearing", str(p), "--load", "Fz=-1000"]) == 2
    assert "no equilibrium" in capsys.readouterr().err


def test_console_script_help():
    exe = shutil.which("flexbearing")
    cmd = [exe] if exe else [sys.executable, "-m", "flexbearing"]
    out = subprocess.run([*cmd, "solve", "--help"], capture_output=True, text=True, check=True).stdout
    assert "--load" in out and "--json" in out and "--bearing" in out


def test_solve_flexible_lowers_peak(capsys):
    _, rigid = _json(capsys, "--load", "Fx=5000")
    rc, flex = _json(capsys, "--load", "Fx=5000", "--shapes", "6")
    assert rc == 0 and flex["model"] == "flexible" and flex["shapes"] == 6 and flex["converged"]
    assert max(flex["rows"][0]["Q"]) < max(rigid["rows"][0]["Q"])
    assert flex["loads"]["Fx"] == pytest.approx(5000, rel=1e-9)
    assert main(["solve", "--load", "Fx=5000", "--shapes", "11"]) == 2
    assert "M = 10 at most" in capsys.readouterr().err


def test_every_subcommand_has_help_and_is_documented(capsys):
    """`flexbearing CMD --help` works for every sub-command, and docs/cli.md has a section for each."""
    from pathlib import Path

    from flexbearing.replay.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    doc = (Path(__file__).resolve().parents[2] / "docs" / "cli.md").read_text()
    for name in sub.choices:
        with pytest.raises(SystemExit) as e:
            main([name, "--help"])
        assert e.value.code == 0, name
        assert "usage: flexbearing " + name in capsys.readouterr().out, name
        assert f"`flexbearing {name}" in doc, f"docs/cli.md has no section for `flexbearing {name}`"
