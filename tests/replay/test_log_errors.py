"""Clean failures of the file formats (issue 17, items 8-10): CRCs checked by default on every read, one-line
errors naming the file for a log without metadata, with a metadata value of the wrong type or with too few
samples, an estimate CSV cut mid-row refused naming the line, and the partial files of killed runs removed by
the next writer of the same output."""

from __future__ import annotations

import logging
import math
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from flexbearing.replay import (
    AtomicFile, CrcMismatchError, CsvEstimateWriter, EstimateChunk, EstimateFileError, Gauge,
    LogError, LogMetadata, MissingMetadataError, SchemaError, StrainLogWriter, TooFewSamplesError, log_info,
    open_log, partial_prefix, read_estimates_csv, remove_stale_partials)

FS = 2000.0
T = 1.0 / FS
GAUGES = tuple(Gauge(azimuth_rad=a * math.pi / 2, row=r, axial_m=(0.009, -0.009)[r], name=f"g{a}{r}")
               for r in range(2) for a in range(4))
META = LogMetadata(bearing="err-hub", sample_rate_hz=FS, gauges=GAUGES)
ORIGIN = 1_700_000_000_000_000_000


def write_log(path, n=400, meta=META, compression="none", **kw):
    """n samples of 8 gauges, 50-sample blocks in chunks of about one block each."""
    rng = np.random.default_rng(1)
    x = rng.normal(0, 1e-5, (n, meta.n_gauges))
    t = np.arange(n) * T
    with StrainLogWriter(path, meta, time_origin_ns=ORIGIN, block_samples=50, chunk_size=2048,
                         compression=compression, **kw) as wr:
        for k in range(0, n, 50):
            wr.write_strain(t[k], x[k:k + 50])
            wr.write_shaft(t[k], np.full(min(50, n - k), 0.5), np.full(min(50, n - k), 30.0))
    return x


def read_all(path, **kw):
    with open_log(path, **kw) as log:
        blocks = list(log.iter_blocks())
        info = log.info()
    x = np.concatenate([b.strain for b in blocks]) if blocks else np.empty((0, 8))
    return x, info


def one_line(err, path):
    text = str(err.value if hasattr(err, "value") else err)
    assert "\n" not in text and Path(path).name in text, text
    return text


def chunk_offsets(path):
    with open(path, "rb") as f:
        return [ci.chunk_start_offset for ci in make_reader(f).get_summary().chunk_indexes]


def flip(path, pos, bit=0x04):
    data = bytearray(path.read_bytes())
    data[pos] ^= bit
    path.write_bytes(bytes(data))


def rewrite(src, dst, *, metadata=None, drop_metadata=False, data_crcs=True):
    """Copy a log record by record with the mcap writer; the metadata record replaced or left out."""
    with open(src, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        records = [(m.name, dict(m.metadata)) for m in reader.iter_metadata()]
        messages = [(ch.topic, m.log_time, m.publish_time, m.data) for _, ch, m in reader.iter_messages()]
    with open(dst, "wb") as f:
        w = Writer(f, compression=CompressionType.NONE, enable_data_crcs=data_crcs, chunk_size=2048)
        w.start()
        for name, rec in records:
            if name == "flexbearing":
                if drop_metadata:
                    continue
                rec = {**rec, **(metadata or {})}
            w.add_metadata(name, rec)
        ids = {}
        for ch in summary.channels.values():
            sc = summary.schemas[ch.schema_id]
            sid = w.register_schema(sc.name, sc.encoding, sc.data)
            ids[ch.topic] = w.register_channel(ch.topic, ch.message_encoding, sid, dict(ch.metadata))
        for topic, lt, pt, data in messages:
            w.add_message(ids[topic], log_time=lt, data=data, publish_time=pt)
        w.finish()


# ------------------------------------------------------------------------------------------------
# CRCs: checked by default
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("data_crcs", [True, False], ids=["data-section-crc", "chunk-crcs-only"])
def test_damaged_chunk_is_an_error_by_default(tmp_path, caplog, data_crcs):
    clean = tmp_path / "clean.mcap"
    x = write_log(clean)
    path = tmp_path / "flipped.mcap"
    rewrite(clean, path, data_crcs=data_crcs)
    offsets = chunk_offsets(path)
    pos = path.read_bytes().find(np.float64(x[175, 2]).tobytes())
    victim = max(o for o in offsets if o < pos)
    flip(path, pos + 7, 0x40)  # the exponent of one strain sample
    with pytest.raises(CrcMismatchError) as err:
        read_all(path)
    text = one_line(err, path)
    assert f"chunk at byte {victim}" in text and "/strain" in text and "recover=True" in text
    with pytest.raises(CrcMismatchError):
        log_info(path)
    # recover: the chunk is skipped, counted and reported; its samples become a gap
    with caplog.at_level(logging.WARNING, logger="flexbearing.replay.log"):
        got, info = read_all(path, recover=True)
    rec = info.recovery
    assert rec is not None and rec.bad_chunks == 1 and rec.bad_chunk_offsets == (victim,)
    assert rec.chunks == len(offsets) - 1 and 0 < rec.approx_lost_s < 0.1
    assert any(f"skipped undecodable chunk at byte {victim}" in p and "CRC mismatch" in p for p in info.problems)
    assert any("CRC mismatch" in r.message for r in caplog.records)
    assert 0 < info.n_samples < 400 and info.gaps
    # the parameter to skip the check: the damage then reads as data
    got, info = read_all(path, validate_crcs=False)
    assert info.n_samples == 400 and not np.array_equal(got, x)
    assert log_info(path, validate_crcs=False)["n_samples"] == 400


def test_damaged_metadata_record_is_found_by_the_data_section_crc(tmp_path):
    """The metadata record is outside the chunks: only the data-section CRC covers it (a digit of the
    sample rate or a gauge position must not change silently)."""
    path = tmp_path / "meta.mcap"
    write_log(path)
    data = bytearray(path.read_bytes())
    pos = data.find(b"2000.0")  # the value of sample_rate_hz in the metadata record
    assert 0 < pos < chunk_offsets(path)[0]
    data[pos] = ord("3")  # 3000.0 Hz: a valid value, wrong
    path.write_bytes(bytes(data))
    with pytest.raises(CrcMismatchError) as err:
        open_log(path)
    assert "outside the chunks" in one_line(err, path) and "metadata" in str(err.value)
    with open_log(path, recover=True) as log:
        info = log.info()
    assert info.recovery.damaged == ("data section",) and any("data section" in p for p in info.problems)
    with open_log(path, validate_crcs=False) as log:
        assert log.metadata.sample_rate_hz == 3000.0


def test_damaged_summary(tmp_path):
    path = tmp_path / "summary.mcap"
    x = write_log(path)
    data = bytearray(path.read_bytes())
    summary_start = int.from_bytes(data[-8 - 29 + 9:-8 - 29 + 17], "little")
    assert chunk_offsets(path)[-1] < summary_start < len(data) - 37
    data[summary_start + 20] ^= 0x01  # the first summary record (a schema repeated there)
    path.write_bytes(bytes(data))
    with pytest.raises(CrcMismatchError) as err:
        open_log(path)
    assert "CRC mismatch in the summary section" in one_line(err, path) and "recover=True" in str(err.value)
    got, info = read_all(path, recover=True)  # scanned front to back: every sample is there
    assert np.array_equal(got, x) and info.recovery.damaged == ("summary",)
    assert any("summary section CRC mismatch" in p for p in info.problems)


def test_every_default_reader_checks_crcs(tmp_path):
    """open_log, StrainLog, log_info and export_topic_csv validate by default."""
    import inspect

    from flexbearing.replay import StrainLog, export_topic_csv

    for fn in (open_log, StrainLog, log_info, export_topic_csv):
        assert inspect.signature(fn).parameters["validate_crcs"].default is True, fn


# ------------------------------------------------------------------------------------------------
# Metadata: missing, wrong types
# ------------------------------------------------------------------------------------------------
def test_log_without_metadata_record(tmp_path, capsys):
    clean = tmp_path / "clean.mcap"
    write_log(clean)
    path = tmp_path / "nometa.mcap"
    rewrite(clean, path, drop_metadata=True)
    with pytest.raises(MissingMetadataError) as err:
        open_log(path)
    text = one_line(err, path)
    assert "no MCAP metadata record 'flexbearing'" in text and isinstance(err.value, SchemaError)
    with open_log(path, require_metadata=False) as log:  # inspection still works
        info = log.info()
    assert info.n_gauges == 8 and info.n_samples == 400
    assert any("no 'flexbearing' metadata record" in p for p in info.problems)
    d = log_info(path)
    assert d["n_samples"] == 400 and d["metadata"] is None
    from flexbearing.replay.cli import main

    assert main(["replay", str(path), "--out", str(tmp_path / "est.mcap")]) == 2
    err_text = capsys.readouterr().err.strip()
    assert err_text.count("\n") == 0 and "nometa.mcap" in err_text and "metadata" in err_text
    assert not (tmp_path / "est.mcap").exists()


@pytest.mark.parametrize("key, value, match", [
    ("sample_rate_hz", "fast", "sample_rate_hz.*not a number"),
    ("sample_rate_hz", "-2000", "sample_rate_hz.*> 0"),
    ("n_gauges", "8.5", "n_gauges.*not an integer"),
    ("n_gauges", "9", "n_gauges.*9 but 'gauges' lists 8"),
    ("seed", "abc", "seed.*not an integer"),
    ("saturation_strain", "-1", "saturation_strain.*> 0"),
    ("saturation_strain", "nan", "saturation_strain.*> 0"),
    ("strain_units", "furlong", "strain_units.*unknown unit"),
    ("gauges", '{"azimuth_rad": 0}', "gauges.*not a JSON list"),
    ("gauges", "[1, 2]", "gauges.*entry 0 is not an object"),
    ("gauges", '[{"azimuth_rad": true, "row": 0}]', "gauges.*azimuth_rad.*not a number"),
    ("gauges", '[{"azimuth_rad": 0, "row": 1.5}]', "gauges.*row.*not an integer"),
    ("gauges", '[{"azimuth_rad": 0, "row": -1}]', "gauges.*row.*>= 0"),
    ("gauges", '[{"azimuth_rad": Infinity, "row": 0}]', "gauges.*not finite"),
    ("gauges", "[{", "gauges.*not JSON"),
    ("format", "flexbearing.estimate", "format.*not a strain log"),
    ("format_version", "2", "format_version.*reads version 1"),
])
def test_metadata_value_of_the_wrong_type(tmp_path, key, value, match):
    clean = tmp_path / "clean.mcap"
    write_log(clean)
    path = tmp_path / "badmeta.mcap"
    rewrite(clean, path, metadata={key: value})
    with pytest.raises(SchemaError, match=match) as err:
        open_log(path)
    text = one_line(err, path)
    assert f"field '{key}'" in text


def test_one_sample_log(tmp_path):
    """Read as it is (log info must show it); a computation asks require_samples() for what it needs."""
    path = tmp_path / "one.mcap"
    with StrainLogWriter(path, META, time_origin_ns=ORIGIN) as wr:
        wr.write_strain(0.0, np.zeros((1, 8)))
        wr.write_shaft(0.0, [0.5], [30.0])
    with open_log(path) as log:
        blocks = list(log.iter_blocks())
        assert len(blocks) == 1 and len(blocks[0].t) == 1 and blocks[0].shaft_valid.all()
        info = log.info()
        assert info.n_samples == 1 and info.duration_s == pytest.approx(T)
        assert log.require_samples(1) == 1
        with pytest.raises(TooFewSamplesError) as err:
            log.require_samples(200, "the UKF burn-in")
    text = one_line(err, path)
    assert "1 strain sample per gauge" in text and "the UKF burn-in needs at least 200" in text


def test_log_error_messages_are_one_line():
    err = LogError("/data/run.mcap", "cannot decode: line one\nline two\r\nline three", "/strain")
    assert str(err) == "/data/run.mcap [/strain]: cannot decode: line one line two line three"


def test_damaged_shaft_samples_are_dropped_and_reported(tmp_path):
    """A NaN or absurd shaft sample must not make every later angle NaN (the unwrapping sums steps)."""
    path = tmp_path / "shaft.mcap"
    n = 400
    x = np.zeros((n, 8))
    t = np.arange(n) * T
    speed = np.full(n, 30.0)
    angle = np.mod(30.0 * t, 2 * np.pi)
    speed[100], angle[200], speed[300] = np.nan, np.inf, 1e300
    with StrainLogWriter(path, META, time_origin_ns=ORIGIN) as wr:
        wr.write_strain(0.0, x)
        wr.write_shaft(0.0, angle, speed)
    with open_log(path) as log:
        blocks = list(log.iter_blocks())
        info = log.info()
    ang = np.concatenate([b.shaft_angle for b in blocks])
    assert np.concatenate([b.shaft_valid for b in blocks]).all() and np.isfinite(ang).all()
    assert np.allclose(np.unwrap(ang), 30.0 * t, atol=1e-9)
    assert any("/shaft: 3 damaged samples dropped" in p for p in info.problems)


# ------------------------------------------------------------------------------------------------
# Estimate CSV: a cut row is refused
# ------------------------------------------------------------------------------------------------
NG, NR = 4, 2


def chunk(n=6, t0=0.0):
    rng = np.random.default_rng(2)
    used = np.ones((n, NG), bool)
    used[2:3, 1] = False
    return EstimateChunk(
        t=t0 + np.arange(n) * T, loads=rng.normal(0, 1e3, (n, 5)), sigma_loads=np.full((n, 5), 50.0),
        delta=rng.normal(0, 1e-5, (n, 5)), sigma_delta=np.full((n, 5), 1e-6), cage=rng.uniform(0, 1, (n, NR)),
        cage_rate=np.full((n, NR), 40.0), nis=np.where(np.arange(n) == 3, np.nan, 2.0),
        nis_dof=np.full(n, NG), gated=np.zeros(n, bool), used=used, invalid=~used,
        rejected=np.zeros((n, NG), bool), bias=None, failed=np.zeros(n, bool))


def write_csv(path, c):
    with CsvEstimateWriter(path, n_gauges=NG, n_rows=NR) as w:
        w.write(c)


def test_estimate_csv_round_trip(tmp_path):
    path = tmp_path / "est.csv"
    c = chunk()
    write_csv(path, c)
    d = read_estimates_csv(path)
    for key in ("t", "loads", "sigma_loads", "delta", "sigma_delta", "cage", "cage_rate"):
        assert np.array_equal(d[key], getattr(c, key)), key
    assert np.array_equal(d["nis"], c.nis, equal_nan=True) and d["nis_dof"].dtype == np.int64
    assert d["masked"] == ["", "", "1", "", "", ""] and d["n_rows"] == NR
    header_only = tmp_path / "empty.csv"
    write_csv(header_only, chunk(0))
    assert read_estimates_csv(header_only)["loads"].shape == (0, 5)


@pytest.mark.parametrize("damage, line, match", [
    (lambda text: text[:-1], 7, "last row is cut"),  # the final line feed missing
    (lambda text: text[:-40], 7, "last row is cut"),  # cut mid-row
    (lambda text: text[: text.index("\n", text.index("\n") + 1) + 30] + "\n", 3, "fields, expected"),
    (lambda text: text.replace("\n", "\n\n", 1), 2, "1 fields"),  # an empty line
    (lambda text: text.replace(",4,0,0,", ",x,0,0,", 1), 2, "column 'nis_dof': not a number"),
    (lambda text: text.replace(",4,0,0,", ",4,2,0,", 1), 2, "column 'gated'.*0 or 1"),
    (lambda text: text.replace("t_s,Fx", "t,Fx", 1), 1, "column 1 is 't', expected 't_s'"),
])
def test_estimate_csv_cut_or_damaged_is_refused(tmp_path, damage, line, match):
    path = tmp_path / "est.csv"
    write_csv(path, chunk())
    path.write_text(damage(path.read_text()))
    with pytest.raises(EstimateFileError, match=match) as err:
        read_estimates_csv(path)
    text = one_line(err, path)
    assert f"line {line}:" in text


def test_estimate_csv_other_errors(tmp_path):
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    with pytest.raises(EstimateFileError, match="empty.csv: empty file"):
        read_estimates_csv(empty)
    with pytest.raises(EstimateFileError, match="nope.csv: cannot open"):
        read_estimates_csv(tmp_path / "nope.csv")
    path = tmp_path / "est.csv"
    write_csv(path, chunk())
    rows = path.read_text().splitlines(keepends=True)
    path.write_text(rows[0] + rows[2] + rows[1] + "".join(rows[3:]))
    with pytest.raises(EstimateFileError, match=r"line 3: t_s .* is not after"):
        read_estimates_csv(path)


# ------------------------------------------------------------------------------------------------
# Partial files of killed runs
# ------------------------------------------------------------------------------------------------
def dead_pid() -> int:
    """The pid of a process that has exited (and been reaped)."""
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_stale_partial_of_a_dead_process_is_removed(tmp_path, caplog):
    target = tmp_path / "est.mcap"
    pid = dead_pid()
    stale = tmp_path / (partial_prefix(target, pid) + "k3j2h1.partial")
    stale.write_bytes(b"half a file")
    stale_npz = tmp_path / (partial_prefix(tmp_path / "m.npz", pid) + "abc_12.partial.npz")
    stale_npz.write_bytes(b"x")
    live = tmp_path / (partial_prefix(target, os.getppid()) + "live99.partial")  # a running writer
    live.write_bytes(b"being written")
    other_target = tmp_path / (partial_prefix(tmp_path / "est.mcap.bak", pid) + "zz.partial")
    other_target.write_bytes(b"another output")
    other_host = tmp_path / f".est.mcap.{pid}@elsewhere-host.qq11.partial"
    other_host.write_bytes(b"a writer on another machine sharing the folder")
    legacy = tmp_path / ".est.mcap.abcdefgh.partial"  # no pid in the name: cannot be judged
    legacy.write_bytes(b"?")
    with caplog.at_level(logging.WARNING, logger="flexbearing.replay.atomic"):
        with AtomicFile(target, "wb") as f:
            assert f.tmp.name.startswith(partial_prefix(target)) and f.tmp.name.endswith(".partial")
            f.write(b"complete")
    assert target.read_bytes() == b"complete" and not stale.exists()
    assert live.exists() and other_target.exists() and other_host.exists() and legacy.exists()
    assert any(str(stale) in r.message and f"pid {pid}" in r.message for r in caplog.records)
    assert stale_npz.exists()  # another target: removed when that one is written
    assert remove_stale_partials(tmp_path / "m.npz") == [stale_npz] and not stale_npz.exists()


def test_partial_left_by_sigkill_is_removed_by_the_next_run(tmp_path):
    target = tmp_path / "run.mcap"
    code = textwrap.dedent(f"""
        import os, signal, numpy as np
        from flexbearing.replay import Gauge, LogMetadata, StrainLogWriter
        meta = LogMetadata(bearing="b", sample_rate_hz=1000.0, gauges=(Gauge(azimuth_rad=0.0, row=0, axial_m=0.0),))
        w = StrainLogWriter({str(target)!r}, meta)
        w.write_strain(0.0, np.zeros((5000, 1)))
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    proc = subprocess.Popen([sys.executable, "-c", code], stderr=subprocess.PIPE)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == -signal.SIGKILL, err
    left = list(tmp_path.iterdir())
    assert [q.name[:len(partial_prefix(target, proc.pid))] for q in left] == [partial_prefix(target, proc.pid)]
    assert not target.exists()
    write_log(target)  # the next run of the same output
    assert [q.name for q in tmp_path.iterdir()] == ["run.mcap"]
    assert read_all(target)[1].n_samples == 400
