"""Input protection and the one error path (docs/robustness.md): no command writes over one of its inputs or
twice to one path, an unwritable output is found before the work, an empty run is an error, and a user's
mistake is one line on stderr with exit 2 (a closed pipe is a quiet stop)."""

from __future__ import annotations

import hashlib
import shutil
import os
import sys
import tempfile
from pathlib import Path

import pytest

from flexbearing.replay import OutputPathError, check_paths
from flexbearing.replay.cli import main

REC = Path(__file__).resolve().parents[2] / "recordings"


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


@pytest.fixture()
def log(tmp_path):
    p = tmp_path / "in.mcap"
    shutil.copy(REC / "rig-case-1.mcap", p)
    return p


def _one_line_error(capsys, code, *words):
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, err
    assert len(err) == 1 and err[0].startswith("flexbearing ") and ": error: " in err[0], err
    for w in words:
        assert w in err[0], (w, err[0])
    return err[0]


@pytest.mark.parametrize("argv", [
    ["replay", "{log}", "--out", "{log}"],
    ["replay", "{log}", "--csv", "{log}"],
    ["replay", "{log}", "--rrd", "{log}"],
    ["log", "export", "{log}", "--topic", "/shaft", "--csv", "{log}"],
    ["log", "strip-truth", "{log}", "{log}"],
    ["log", "strip-truth", "{log}", "{dir}/./in.mcap"],
    ["calibrate", "{log}", "--config", "{dir}/c.toml", "--out", "{dir}/c.toml"],
    ["compare", "{log}", "--out", "{log}"],
    ["inspect", "{log}", "--entity", "x", "--csv", "{log}"],
])
def test_no_command_writes_over_its_input(argv, log, tmp_path, capsys):
    (tmp_path / "c.toml").write_text("")
    before = {p.name: _sha(p) for p in tmp_path.iterdir()}
    args = [a.format(log=log, dir=tmp_path) for a in argv]
    _one_line_error(capsys, main(args), "is the input")
    assert {p.name: _sha(p) for p in tmp_path.iterdir()} == before  # nothing written, nothing changed


def test_per_run_outputs_of_both_estimators_are_checked(log, tmp_path, capsys):
    """With ``--estimator both``, ``--out est.mcap`` writes est.ukf.mcap and est.mhe.mcap: those are compared."""
    src = tmp_path / "in.ukf.mcap"
    shutil.copy(log, src)
    sha = _sha(src)
    _one_line_error(capsys, main(["replay", str(src), "--estimator", "both", "--out", str(log)]),
                    "--out (ukf)", "is the input")
    assert _sha(src) == sha


def test_two_outputs_on_one_path(log, tmp_path, capsys):
    out = tmp_path / "est.mcap"
    _one_line_error(capsys, main(["replay", str(log), "--out", str(out), "--csv", str(out)]),
                    "--out and --csv both name")
    assert not out.exists()


def test_fit_refuses_to_write_over_its_fe_results(tmp_path, capsys):
    fe = tmp_path / "fe.npz"
    shutil.copy(Path(__file__).resolve().parents[2] / "docs" / "examples" / "fe-example.npz", fe)
    sha = _sha(fe)
    _one_line_error(capsys, main(["fit", str(fe), "--out", str(tmp_path / "fe")]), "is the input FE.npz")
    assert _sha(fe) == sha


def test_output_folder_problems_found_before_the_work(log, tmp_path, capsys, monkeypatch):
    _one_line_error(capsys, main(["replay", str(log), "--out", str(tmp_path)]), "is a folder")
    _one_line_error(capsys, main(["replay", str(log), "--csv", str(log / "x.csv")]), "is not a folder")

    def refuse(*a, **k):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(tempfile, "mkstemp", refuse)  # a read-only folder, as root cannot make one
    _one_line_error(capsys, main(["replay", str(log), "--out", str(tmp_path / "ro" / "est.mcap")]),
                    "cannot write in", "Permission denied")
    _one_line_error(capsys, main(["compare", str(log), "--out", str(tmp_path / "cmp")]), "cannot write in")


def test_check_paths_api(tmp_path):
    a = tmp_path / "a.mcap"
    a.write_bytes(b"x")
    (tmp_path / "link.mcap").symlink_to(a)
    (tmp_path / "hard.mcap").hardlink_to(a)
    for other in ("link.mcap", "hard.mcap"):
        with pytest.raises(OutputPathError, match="is the input"):
            check_paths([("FILE", a)], [("--out", tmp_path / other)])
    check_paths([("FILE", a)], [("--out", tmp_path / "new" / "b.mcap"), ("--csv", None)])
    with pytest.raises(OutputPathError, match="is a file; give a folder"):
        check_paths([], [], [("--out", a)])


@pytest.mark.parametrize("argv, words", [
    (["replay", "{log}", "--duration", "inf"], "--duration must be a positive"),
    (["replay", "{log}", "--duration", "0"], "--duration must be a positive"),
    (["simulate", "--scenario", "rig-case-1", "--duration", "nan", "--out", "{dir}/s.mcap"], "--duration"),
    (["compare", "{log}", "--duration", "-1", "--out", "{dir}/c"], "--duration"),
])
def test_bad_numbers_are_one_line(argv, words, log, tmp_path, capsys):
    _one_line_error(capsys, main([a.format(log=log, dir=tmp_path) for a in argv]), words)


def test_an_empty_run_is_an_error_without_output(log, tmp_path, capsys, fe_cache):
    out, csv = tmp_path / "est.mcap", tmp_path / "est.csv"
    _one_line_error(capsys, main(["replay", str(log), "--duration", "0.02", "--out", str(out), "--csv", str(csv)]),
                    "nothing estimated", "acquisition")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.mcap"]  # no output, no partial file


def test_a_closed_pipe_stops_quietly(monkeypatch, capsys):
    """``flexbearing log info LOG | head -1``: the reader closed the pipe; no traceback, exit 141 (128 + SIGPIPE)."""
    r, w = os.pipe()
    os.close(r)  # the reader is gone before anything is written
    out = os.fdopen(w, "w")
    monkeypatch.setattr(sys, "stdout", out)
    assert main(["log", "info", str(REC / "rig-case-1.mcap")]) == 141
    assert capsys.readouterr().err == ""
    out.close()


def test_internal_bugs_keep_their_traceback(monkeypatch):
    """Only the errors a user causes are one line: a bug in a handler still raises (exit 1 from the shell)."""
    from flexbearing.replay import cli

    parser = cli.build_parser()

    def bug(args):
        raise KeyError("an internal bug")

    real = parser.parse_args
    monkeypatch.setattr(cli, "build_parser", lambda: parser)
    monkeypatch.setattr(parser, "parse_args", lambda argv=None: real(argv).__class__(
        **{**vars(real(argv)), "handler": bug}))
    with pytest.raises(KeyError):
        cli.main(["log", "info", str(REC / "rig-case-1.mcap")])
