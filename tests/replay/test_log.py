"""Contract tests of the MCAP strain-log format (replay/_log.py, docs/log-format.md)."""

from __future__ import annotations

import json
import logging
import math
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from mcap_protobuf.decoder import DecoderFactory

from flexbearing.replay.formats import _log  # private: monkeypatched (mcap's breakup_chunk as _log uses it)
from flexbearing.replay import (
    DEFAULT_SATURATION_STRAIN, STRAIN_LOG_JSON_SCHEMA as STRAIN_JSON_SCHEMA,
    STRAIN_LOG_MESSAGES as MESSAGE_CLASSES, STRAIN_LOG_PROTO_PACKAGE as PACKAGE, CorruptLogError,
    CrcMismatchError, Gap, Gauge, GaugeCountError, LogError, LogMetadata, MissingTopicError, NotMcapError,
    StrainLogWriter, TimestampError, TruncatedLogError, export_topic_csv, log_info, open_log,
    strain_log_descriptor_set as file_descriptor_set_bytes, strain_log_proto_text as proto_text)

FS = 2000.0
T = 1.0 / FS
GAUGES = tuple(Gauge(azimuth_rad=a * math.pi / 2, row=r, axial_m=(-0.008, 0.008)[r],
                     gauge_factor=2.05, name=f"a{a}r{r}") for a in range(4) for r in range(2))
META = LogMetadata(bearing="test-hub", sample_rate_hz=FS, gauges=GAUGES, scenario="unit",
                   seed=7, truth_model="rigid-hertz", extra={"operator": "pytest"})
ORIGIN = 1_700_000_000_123_456_789


def synth(n, seed=0, g=8):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * T
    x = 1e-4 * np.sin(2 * np.pi * 13.0 * t)[:, None] + rng.normal(0, 2e-5, (n, g))
    return t, x


def write_log(path, n=4000, seed=0, meta=META, shaft_per_block=False, truth=True, **kw):
    """Synthetic log written block by block, topics interleaved as a live logger would."""
    t, x = synth(n, seed, meta.n_gauges)
    w = 40.0 + 2.0 * t  # constant acceleration [rad/s]
    th = 40.0 * t + t**2
    rng = np.random.default_rng(seed + 1)
    loads, disp = rng.normal(0, 1e3, (n, 5)), rng.normal(0, 1e-5, (n, 5))
    el = rng.uniform(0, 500, (n // 10, 2, 17))
    with StrainLogWriter(path, meta, time_origin_ns=ORIGIN, **kw) as wr:
        for k in range(0, n, 100):
            s = slice(k, k + 100)
            wr.write_strain(t[k], x[s])
            if shaft_per_block:
                wr.write_shaft(t[k], [np.mod(th[k], 2 * np.pi)], [w[k]])
            else:
                wr.write_shaft(t[k], np.mod(th[s], 2 * np.pi), w[s])
            if truth:
                wr.write_loads(t[k], loads[s])
                wr.write_displacement(t[k], disp[s])
                wr.write_cage(t[k], np.mod(0.4 * th[s], 2 * np.pi), 0.4 * w[s])
                wr.write_element_loads(t[k], el[k // 10:(k + 100) // 10], sample_period_s=10 * T)
    return t, x, th, w


def read_all(log, **kw):
    blocks = list(log.iter_blocks(**kw))
    cat = {f: np.concatenate([getattr(b, f) for b in blocks])
           for f in ("t", "strain", "valid", "shaft_angle", "shaft_speed", "shaft_valid")}
    return blocks, cat


def raw_writer(f, compression=CompressionType.ZSTD, meta=META):
    """A plain mcap Writer with the format's schemas, for crafting bad files."""
    w = Writer(f, compression=compression)
    w.start()
    if meta is not None:
        w.add_metadata("flexbearing", meta.to_record())
    ids = {}
    for topic, msg in (("/strain", "StrainBlock"), ("/shaft", "ShaftBlock")):
        sid = w.register_schema(f"{PACKAGE}.{msg}", "protobuf", file_descriptor_set_bytes())
        ids[topic] = w.register_channel(topic, "protobuf", sid, {"units": "m/m"})
    return w, ids


def add_strain(w, cid, start_ns, x, offsets=None):
    m = MESSAGE_CLASSES["StrainBlock"](start_time_ns=start_ns, sample_period_s=T,
                                       n_samples=len(x), n_gauges=x.shape[1],
                                       strain=x.ravel().tolist(),
                                       sample_time_offset_ns=offsets or [])
    w.add_message(cid, log_time=start_ns, data=m.SerializeToString(), publish_time=start_ns)


def add_shaft(w, cid, start_ns, angle, speed):
    m = MESSAGE_CLASSES["ShaftBlock"](start_time_ns=start_ns, sample_period_s=T, n_samples=1,
                                      angle_rad=[angle], speed_rad_s=[speed])
    w.add_message(cid, log_time=start_ns, data=m.SerializeToString(), publish_time=start_ns)


# ---------------------------------------------------------------------------------------------
# Round trip and interoperability
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("units", ["m/m", "microstrain"])
def test_round_trip(tmp_path, units):
    meta = LogMetadata(**{**META.__dict__, "strain_units": units})
    path = tmp_path / "rt.mcap"
    t, x, th, w = write_log(path, meta=meta)
    with open_log(path) as log:
        assert log.metadata == meta
        blocks, cat = read_all(log)
        np.testing.assert_allclose(cat["strain"], x, rtol=0, atol=1e-15)
        if units == "m/m":
            assert np.array_equal(cat["strain"], x)  # float64 stored as is
        np.testing.assert_allclose(cat["t"], t, rtol=0, atol=1e-12)
        assert cat["valid"].all() and cat["shaft_valid"].all()
        np.testing.assert_allclose(cat["shaft_speed"], w, rtol=0, atol=1e-12)
        dth = np.angle(np.exp(1j * (cat["shaft_angle"] - th)))
        assert np.abs(dth).max() < 1e-12
        assert all(b.gap_before_s == 0 for b in blocks)
        assert [b.first_index for b in blocks] == list(range(0, 4000, 100))
        info = log.info()
        assert info.n_samples == 4000 and info.n_gauges == 8
        assert info.duration_s == pytest.approx(2.0, abs=1e-12)
        assert info.sample_rate_hz == FS and info.has_truth and info.problems == []
        assert info.time_origin_ns == ORIGIN and info.gauges == GAUGES
        # truth topics
        rng = np.random.default_rng(1)
        loads = rng.normal(0, 1e3, (4000, 5))
        disp = rng.normal(0, 1e-5, (4000, 5))
        el = rng.uniform(0, 500, (400, 2, 17))
        tl = log.read_topic("/truth/loads")
        assert np.array_equal(np.column_stack([tl.data[k] for k in ("fx", "fy", "fz", "mx", "my")]),
                              loads)
        np.testing.assert_allclose(tl.t, t, atol=1e-12)
        td = log.read_topic("/truth/displacement")
        assert np.array_equal(td.data["gy"], disp[:, 4])
        te = log.read_topic("/truth/element_loads")
        assert np.array_equal(te.data["load"], el) and te.t[1] == pytest.approx(10 * T)
        tc = log.read_topic("/truth/cage")
        np.testing.assert_allclose(tc.data["rate_rad_s"], 0.4 * w, atol=1e-12)
        md = log.read_metadata()["flexbearing"]
        assert md["strain_units"] == units and md["operator"] == "pytest" and md["seed"] == "7"
    # the stored values are in the declared unit
    with open(path, "rb") as f:
        _, _, _, msg = next(make_reader(f, decoder_factories=[DecoderFactory()])
                            .iter_decoded_messages(topics=["/strain"]))
    scale = 1e6 if units == "microstrain" else 1.0
    np.testing.assert_allclose(np.array(msg.strain)[:8], x[0] * scale, rtol=1e-15)


def test_plain_mcap_reader_reads_everything_in_time_order(tmp_path):
    path = tmp_path / "plain.mcap"
    write_log(path)
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        counts = {summary.channels[c].topic: n
                  for c, n in summary.statistics.channel_message_counts.items()}
        seen, last, n_strain = {}, -1, 0
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            assert message.log_time >= last
            last = message.log_time
            assert decoded.start_time_ns == message.log_time
            seen[channel.topic] = seen.get(channel.topic, 0) + 1
            if channel.topic == "/strain":
                n_strain += decoded.n_samples
                assert schema.encoding == "protobuf" and channel.message_encoding == "protobuf"
        assert seen == counts and n_strain == 4000
        assert set(seen) == {"/strain", "/shaft", "/truth/loads", "/truth/displacement",
                             "/truth/cage", "/truth/element_loads"}
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert LogMetadata.from_record(meta["flexbearing"]) == META


def test_rerun_mcap_reader_decodes_protobuf(tmp_path):
    rc = pytest.importorskip("rerun.chunk")
    path = tmp_path / "rr.mcap"
    _, x, _, _ = write_log(path, truth=False)
    reader = rc.McapReader(path)
    info = reader.info()
    assert {c.topic: c.message_count for c in info.channels} == {"/strain": 40, "/shaft": 40}
    col = f"{PACKAGE}.StrainBlock:message"
    rows = []
    for chunk in reader.stream().to_chunks():
        if str(chunk.entity_path) == "/strain":
            rb = chunk.to_record_batch()
            if col in rb.schema.names:
                rows.extend(rb.column(col).to_pylist())
    assert len(rows) == 40
    first = rows[0][0] if isinstance(rows[0], list) else rows[0]
    assert np.array_equal(np.array(first["strain"]), x[:100].ravel())


def test_schema_in_docs_matches_code():
    doc = (Path(__file__).resolve().parents[2] / "docs" / "log-format.md").read_text()
    assert proto_text() in doc
    assert json.dumps(STRAIN_JSON_SCHEMA, indent=2) in doc


def test_shaft_once_per_block_is_interpolated(tmp_path):
    """One shaft sample per 50 ms block at ~40 rad/s (2 rad per block, angle wrapped):
    the speed-guided unwrap and Hermite interpolation reproduce constant acceleration."""
    path = tmp_path / "blk.mcap"
    t, x, th, w = write_log(path, shaft_per_block=True, truth=False)
    with open_log(path) as log:
        _, cat = read_all(log)
    assert cat["shaft_valid"].all()
    err = np.abs(np.angle(np.exp(1j * (cat["shaft_angle"] - th))))
    inside = t <= t[3900]  # last shaft sample; after it: constant-speed extrapolation
    assert err[inside].max() < 1e-9
    assert err[~inside].max() <= 0.5 * 2.0 * (99 * T) ** 2 + 1e-12  # 1/2 a dt^2
    np.testing.assert_allclose(cat["shaft_speed"][inside], w[inside], atol=1e-9)
    assert ((cat["shaft_angle"] >= 0) & (cat["shaft_angle"] < 2 * np.pi)).all()


def test_time_window(tmp_path):
    path = tmp_path / "win.mcap"
    t, x, _, _ = write_log(path, truth=False)
    with open_log(path) as log:
        _, cat = read_all(log, t_start=0.5, t_end=1.25)
    sel = (t >= 0.5) & (t < 1.25)
    assert np.array_equal(cat["strain"], x[sel])
    np.testing.assert_allclose(cat["t"], t[sel], atol=1e-12)


def test_json_strain_from_third_party(tmp_path):
    """A logger writing JSON /strain (nested rows, null = missing) reads like protobuf."""
    path = tmp_path / "json.mcap"
    t, x = synth(600)
    x[10, 3] = np.nan
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        meta = LogMetadata(**{**META.__dict__, "strain_units": "microstrain"})
        w.add_metadata("flexbearing", meta.to_record())
        sid = w.register_schema(f"{PACKAGE}.StrainBlock", "jsonschema",
                                json.dumps(STRAIN_JSON_SCHEMA).encode())
        cid = w.register_channel("/strain", "json", sid, {"units": "microstrain"})
        shaft_sid = w.register_schema(f"{PACKAGE}.ShaftBlock", "jsonschema", b"{}")
        shaft_cid = w.register_channel("/shaft", "json", shaft_sid)
        for k in range(0, 600, 100):
            start = ORIGIN + k * 500_000
            rows = [[None if np.isnan(v) else v * 1e6 for v in row] for row in x[k:k + 100]]
            msg = {"start_time_ns": str(start), "sample_period_s": T, "n_gauges": 8,
                   "n_samples": 100, "strain": rows}
            w.add_message(cid, start, json.dumps(msg).encode(), start)
            sh = {"start_time_ns": start, "sample_period_s": T, "angle_rad": [0.1 * k],
                  "speed_rad_s": [0.0]}
            w.add_message(shaft_cid, start, json.dumps(sh).encode(), start)
        w.finish()
    with open_log(path) as log:
        _, cat = read_all(log)
        info = log.info()
    np.testing.assert_allclose(cat["strain"], x, atol=1e-15, equal_nan=True)
    assert not cat["valid"][10, 3] and cat["valid"].sum() == 600 * 8 - 1
    assert info.n_samples == 600
    assert [t.message_encoding for t in info.topics] == ["json", "json"]


# ---------------------------------------------------------------------------------------------
# Bounded memory
# ---------------------------------------------------------------------------------------------
def test_streaming_memory_is_bounded(tmp_path, monkeypatch):
    """A 120 s log (15 MB of float64 strain) streams with a peak far below its size, and the
    first block arrives after decompressing at most two chunks (not the whole file)."""
    path = tmp_path / "long.mcap"
    n = int(120 * FS)
    rng = np.random.default_rng(3)
    with StrainLogWriter(path, META, chunk_size=256 * 1024) as wr:
        for k in range(0, n, 12_000):
            wr.write_strain(k * T, rng.normal(0, 1e-4, (12_000, 8)))
            wr.write_shaft(k * T, np.zeros(12_000), np.zeros(12_000))
    decoded_bytes = n * 8 * 8
    loads = []
    real = _log.breakup_chunk
    monkeypatch.setattr(_log, "breakup_chunk", lambda *a, **k: loads.append(1) or real(*a, **k))
    with open_log(path) as log:
        n_chunks = len(log._src.entries)
        assert n_chunks > 50
        loads.clear()
        it = log.iter_blocks()
        next(it)
        assert len(loads) <= 2, f"{len(loads)} of {n_chunks} chunks decoded before the first block"
        tracemalloc.start()
        try:
            count = 100
            for blk in it:
                count += len(blk.t)
            _, peak = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
    assert count == n
    assert peak < 4e6, f"peak {peak / 1e6:.1f} MB for {decoded_bytes / 1e6:.0f} MB of strain"


# ---------------------------------------------------------------------------------------------
# Bad logs
# ---------------------------------------------------------------------------------------------
def test_not_mcap(tmp_path):
    for name, data in (("empty.mcap", b""), ("text.mcap", b"t,x\n0,1\n"),
                       ("short.mcap", b"\x89MC")):
        p = tmp_path / name
        p.write_bytes(data)
        with pytest.raises(NotMcapError, match=name):
            open_log(p)
    with pytest.raises(LogError, match="nope.mcap"):
        open_log(tmp_path / "nope.mcap")


@pytest.mark.parametrize("where", ["data", "summary"])
def test_truncated_file(tmp_path, caplog, where):
    path = tmp_path / "full.mcap"
    write_log(path, n=20_000, truth=False, chunk_size=64 * 1024)
    data = path.read_bytes()
    # "data": cut inside a chunk; "summary": data section complete, index and footer cut
    cut = len(data) // 2 if where == "data" else len(data) - 100
    bad = tmp_path / "cut.mcap"
    bad.write_bytes(data[:cut])
    with pytest.raises(TruncatedLogError, match=r"cut\.mcap.*recover=True"):
        open_log(bad)
    with caplog.at_level(logging.WARNING, logger="flexbearing.replay.log"):
        log = open_log(bad, recover=True)
    assert any("recovered" in r.message for r in caplog.records)
    with log:
        info = log.info()
        _, cat = read_all(log)
    rec = info.recovery
    assert rec is not None and rec.chunks > 0 and rec.bytes_lost > 0
    assert "recovered" in info.problems[0] and "lost" in info.problems[0]
    # every recovered sample is a correct prefix of the original
    _, x = synth(20_000)
    n = len(cat["t"])
    assert info.n_samples == n and np.array_equal(cat["strain"], x[:n])
    if where == "data":
        assert 0 < n < 20_000
        # the cut chunk held ~0.4 s (64 kB of ~8 kB per 50 ms): that much is known to be lost
        assert 0.2 < rec.approx_lost_s < 0.8 and n + rec.approx_lost_s * FS < 20_000
    else:
        assert n == 20_000 and rec.approx_lost_s < 0.1


def test_unfinished_file_from_crashed_logger(tmp_path):
    """A logger killed before finish(): chunks written, no summary or footer."""
    path = tmp_path / "crash.mcap"
    _, x = synth(3000)
    with open(path, "wb") as f:
        w, ids = raw_writer(f)
        for k in range(0, 3000, 100):
            add_strain(w, ids["/strain"], ORIGIN + k * 500_000, x[k:k + 100])
            add_shaft(w, ids["/shaft"], ORIGIN + k * 500_000, 0.0, 0.0)
            if k == 1400:
                w.flush()  # close the chunk being built, as a periodic flush would
        f.flush()
    with pytest.raises(TruncatedLogError, match="crash.mcap"):
        open_log(path)
    with open_log(path, recover=True) as log:
        _, cat = read_all(log)
    assert np.array_equal(cat["strain"], x[:1500])


def test_crc_mismatch(tmp_path):
    path = tmp_path / "crc.mcap"
    _, x = synth(1000)
    with open(path, "wb") as f:
        w, ids = raw_writer(f, compression=CompressionType.NONE)
        for k in range(0, 1000, 100):
            add_strain(w, ids["/strain"], ORIGIN + k * 500_000, x[k:k + 100])
            add_shaft(w, ids["/shaft"], ORIGIN + k * 500_000, 0.0, 0.0)
        w.finish()
    data = bytearray(path.read_bytes())
    pos = data.find(np.float64(x[500, 2]).tobytes())
    assert pos > 0
    data[pos + 7] ^= 0x40  # flip the exponent of one strain sample
    path.write_bytes(bytes(data))
    # without CRC validation the damage goes unnoticed
    with open_log(path, validate_crcs=False) as log:
        _, cat = read_all(log)
    assert cat["strain"][500, 2] != x[500, 2]
    with pytest.raises(CrcMismatchError, match=r"crc\.mcap.*CRC mismatch.*/strain"):
        with open_log(path, validate_crcs=True) as log:
            read_all(log)
    with open_log(path, validate_crcs=True, recover=True) as log:
        info = log.info()
    assert any("CRC mismatch" in p for p in info.problems)
    assert info.n_samples == 0  # the only chunk is skipped


def test_corrupt_zstd_chunk(tmp_path):
    path = tmp_path / "z.mcap"
    write_log(path, truth=False)
    data = bytearray(path.read_bytes())
    with open(path, "rb") as f:
        ci = make_reader(f).get_summary().chunk_indexes[0]
    for i in range(ci.chunk_start_offset + 200, ci.chunk_start_offset + 260):
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(CorruptLogError, match="z.mcap"):
        with open_log(path, validate_crcs=True) as log:
            read_all(log)


def test_missing_topics(tmp_path):
    path = tmp_path / "noshaft.mcap"
    with StrainLogWriter(path, META) as wr:
        wr.write_strain(0.0, synth(500)[1])
    with pytest.raises(MissingTopicError, match=r"noshaft\.mcap.*/shaft") as err:
        open_log(path)
    assert err.value.topic == "/shaft"
    d = log_info(path)
    assert "missing topic /shaft" in d["problems"] and d["n_samples"] == 500
    path2 = tmp_path / "nostrain.mcap"
    with StrainLogWriter(path2, META) as wr:
        wr.write_shaft(0.0, [0.0], [0.0])
    with pytest.raises(MissingTopicError, match=r"nostrain\.mcap.*/strain"):
        open_log(path2)
    assert log_info(path2)["n_samples"] == 0


def test_wrong_gauge_count(tmp_path, caplog):
    path = tmp_path / "gauges.mcap"
    _, x = synth(1000)
    with open(path, "wb") as f:
        w, ids = raw_writer(f)
        for k in range(0, 1000, 100):
            xx = x[k:k + 100, :6] if k == 300 else x[k:k + 100]
            add_strain(w, ids["/strain"], ORIGIN + k * 500_000, xx)
            add_shaft(w, ids["/shaft"], ORIGIN + k * 500_000, 0.0, 0.0)
        w.finish()
    with open_log(path) as log, pytest.raises(GaugeCountError,
                                                match=r"gauges\.mcap \[/strain\].*n_gauges.*6.*8"):
        read_all(log)
    with caplog.at_level(logging.WARNING, logger="flexbearing.replay.log"):
        with open_log(path, recover=True) as log:
            info = log.info()
    assert info.n_samples == 900
    assert info.gaps == [Gap(pytest.approx(299 * T), pytest.approx(400 * T), 100)]
    assert any("wrong gauge count" in p for p in info.problems)
    assert any("wrong gauge count" in r.message for r in caplog.records)


def test_nan_and_saturated_samples_are_masked_per_gauge(tmp_path):
    path = tmp_path / "mask.mcap"
    t, x = synth(1000)
    x[5, 1] = np.nan
    x[6, 1] = np.inf
    x[100:110, 4] = DEFAULT_SATURATION_STRAIN  # clipped at full scale
    x[200, 7] = -0.01
    with StrainLogWriter(path, META) as wr:
        wr.write_strain(0.0, x)
        wr.write_shaft(0.0, np.zeros(1000), np.zeros(1000))
    with open_log(path) as log:
        _, cat = read_all(log)
        info = log.info()
    expect = np.ones_like(x, bool)
    expect[5, 1] = expect[6, 1] = False
    expect[100:110, 4] = False
    expect[200, 7] = False
    assert np.array_equal(cat["valid"], expect)
    assert len(cat["t"]) == 1000  # nothing dropped
    assert np.array_equal(cat["strain"], x, equal_nan=True)
    assert info.masked_per_gauge == [0, 2, 0, 0, 10, 0, 0, 1]
    assert any("gauge 4: 10 samples masked" in p for p in info.problems)
    # a threshold from the metadata is honoured
    meta = LogMetadata(**{**META.__dict__, "saturation_strain": 0.5})
    with StrainLogWriter(path, meta) as wr:
        wr.write_strain(0.0, x)
        wr.write_shaft(0.0, [0.0], [0.0])
    with open_log(path) as log:
        assert log.info().masked_per_gauge == [0, 2, 0, 0, 0, 0, 0, 0]


def test_duplicated_messages_are_dropped_with_warning(tmp_path, caplog):
    path = tmp_path / "dup.mcap"
    t, x = synth(1000)
    with StrainLogWriter(path, META) as wr:
        wr.write_strain(0.0, x[:500])
        wr.write_strain(0.2, x[400:500])  # re-sent block
        wr.write_strain(0.25, x[500:])
        wr.write_strain(0.25, x[500:600])  # same block twice
        wr.write_shaft(0.0, np.zeros(1000), np.zeros(1000))
    with caplog.at_level(logging.WARNING, logger="flexbearing.replay.log"):
        with open_log(path) as log:
            _, cat = read_all(log)
            info = log.info()
    assert np.array_equal(cat["strain"], x)
    np.testing.assert_allclose(cat["t"], t, atol=1e-12)
    assert info.duplicates_dropped == 200 and info.gaps == []
    assert any("duplicated" in r.message for r in caplog.records)
    assert any("200 duplicated samples dropped" in p for p in info.problems)


def test_backward_time_jump(tmp_path):
    path = tmp_path / "back.mcap"
    t, x = synth(1000)
    with StrainLogWriter(path, META) as wr:
        wr.write_strain(0.0, x[:600])
        wr.write_strain(0.1, x[600:700])  # goes back 0.2 s with new values
        wr.write_strain(0.35, x[700:])
        wr.write_shaft(0.0, np.zeros(1000), np.zeros(1000))
    with open_log(path) as log, pytest.raises(TimestampError, match=r"back\.mcap \[/strain\]"):
        read_all(log)
    with open_log(path, recover=True) as log:
        _, cat = read_all(log)
        info = log.info()
    assert np.array_equal(cat["strain"], np.concatenate([x[:600], x[700:]]))
    assert np.all(np.diff(cat["t"]) > 0)
    assert any("backward" in p for p in info.problems)


def test_time_backwards_inside_a_message(tmp_path):
    path = tmp_path / "inner.mcap"
    t, x = synth(300)
    times = t.copy()
    times[150] = times[148]
    with StrainLogWriter(path, META) as wr:
        wr.write_strain(0.0, x, sample_times_s=times)
        wr.write_shaft(0.0, [0.0], [0.0])
    with open_log(path) as log, pytest.raises(TimestampError, match="sample 50"):
        read_all(log)
    with open_log(path, recover=True) as log:
        _, cat = read_all(log)
    assert len(cat["t"]) == 299 and np.all(np.diff(cat["t"]) > 0)


def test_messages_stored_out_of_order_are_reordered(tmp_path):
    path = tmp_path / "order.mcap"
    t, x = synth(1000)
    with StrainLogWriter(path, META, chunk_size=4096) as wr:
        for k in reversed(range(0, 1000, 100)):
            wr.write_strain(k * T, x[k:k + 100])
        wr.write_shaft(0.0, np.zeros(1000), np.zeros(1000))
    with open_log(path) as log:
        _, cat = read_all(log)
        assert log.info().problems == []
    assert np.array_equal(cat["strain"], x)


def test_gap_is_reported_and_splits_blocks(tmp_path):
    path = tmp_path / "gap.mcap"
    t, x = synth(2000)
    keep = np.ones(2000, bool)
    keep[1000:1250] = False  # 125 ms lost
    with StrainLogWriter(path, META) as wr:
        wr.write_strain(0.0, x[:1000])
        wr.write_strain(1250 * T, x[1250:])
        wr.write_shaft(0.0, np.zeros(2000), np.zeros(2000))
    with open_log(path) as log:
        blocks, cat = read_all(log)
        info = log.info()
    assert np.array_equal(cat["strain"], x[keep])
    assert info.gaps == [Gap(pytest.approx(999 * T), pytest.approx(1250 * T), 250)]
    after = [b for b in blocks if b.gap_before_s > 0]
    assert len(after) == 1 and after[0].t[0] == pytest.approx(1250 * T)
    assert after[0].gap_before_s == pytest.approx(250 * T)
    assert info.n_samples == 1750 and info.duration_s == pytest.approx(1.0)
    assert info.measured_rate_hz == pytest.approx(FS)
    assert any("gap of" in p for p in info.problems)


@pytest.mark.parametrize("amp, outside", [(0.1, False), (0.4, True)])
def test_sample_rate_jitter(tmp_path, amp, outside):
    path = tmp_path / "jit.mcap"
    t, x = synth(2000)
    rng = np.random.default_rng(5)
    times = t + rng.uniform(-amp / 2, amp / 2, 2000) * T  # intervals within +-amp T
    with StrainLogWriter(path, META) as wr:
        wr.write_strain(0.0, x, sample_times_s=times)
        wr.write_shaft(0.0, np.zeros(2000), np.zeros(2000))
    with open_log(path) as log:
        _, cat = read_all(log)
        info = log.info()
    assert len(cat["t"]) == 2000 and info.gaps == []
    np.testing.assert_allclose(cat["t"], times - times[0], atol=1e-9)
    assert 0.5 * amp * T < info.max_jitter_s <= amp * T + 1e-9
    assert any("jitter up to" in p for p in info.problems)
    assert any("outside" in p for p in info.problems) == outside


# ---------------------------------------------------------------------------------------------
# Writer atomicity
# ---------------------------------------------------------------------------------------------
def test_atomic_write_keeps_existing_file_on_error(tmp_path):
    path = tmp_path / "keep.mcap"
    write_log(path, n=500, truth=False)
    before = path.read_bytes()
    with pytest.raises(RuntimeError, match="boom"):
        with StrainLogWriter(path, META) as wr:
            wr.write_strain(0.0, synth(500, seed=9)[1])
            assert len(list(tmp_path.iterdir())) == 2  # target + temporary
            raise RuntimeError("boom")
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["keep.mcap"]
    with pytest.raises(ValueError, match="shape"):
        with StrainLogWriter(path, META) as wr:
            wr.write_strain(0.0, np.zeros((10, 7)))
    assert path.read_bytes() == before
    # a clean exit replaces the file
    write_log(path, n=500, seed=9, truth=False)
    assert path.read_bytes() != before
    assert [p.name for p in tmp_path.iterdir()] == ["keep.mcap"]
    with open_log(path) as log:
        assert np.array_equal(read_all(log)[1]["strain"], synth(500, seed=9)[1])


# ---------------------------------------------------------------------------------------------
# Tools and CLI
# ---------------------------------------------------------------------------------------------
def test_log_info_and_export_csv(tmp_path):
    path = tmp_path / "tools.mcap"
    t, *_ = write_log(path)
    d = log_info(path)
    assert {"duration_s", "sample_rate_hz", "n_gauges", "n_samples", "topics", "has_truth",
            "problems"} <= set(d)
    assert d["n_samples"] == 4000 and d["duration_s"] == pytest.approx(2.0)
    assert {"name": "/truth/loads", "messages": 40, "schema": f"{PACKAGE}.LoadsBlock",
            "message_encoding": "protobuf"} in d["topics"]
    json.dumps(d)
    out = tmp_path / "loads.csv"
    assert export_topic_csv(path, "/truth/loads", out) == 4000
    lines = out.read_text().splitlines()
    assert lines[0] == "t_s,Fx,Fy,Fz,Mx,My"
    arr = np.loadtxt(out, delimiter=",", skiprows=1)
    loads = np.random.default_rng(1).normal(0, 1e3, (4000, 5))
    assert np.array_equal(arr[:, 1:], loads)
    np.testing.assert_allclose(arr[:, 0], t, atol=1e-12)
    assert export_topic_csv(path, "/truth/element_loads", tmp_path / "el.csv") == 400
    assert (tmp_path / "el.csv").read_text().split("\n", 1)[0].split(",")[:3] == [
        "t_s", "row0_ball0", "row0_ball1"]
    with pytest.raises(MissingTopicError, match="/truth/nothing"):
        export_topic_csv(path, "/truth/nothing", tmp_path / "x.csv")
    assert not (tmp_path / "x.csv").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".partial")]


def test_cli_subcommands(tmp_path, capsys):
    from flexbearing.replay.cli import build_parser, main
    path = tmp_path / "cli.mcap"
    write_log(path, n=1000)
    parser = build_parser()

    def run(*argv):
        return main(list(argv))

    assert run("log", "info", str(path), "--json") == 0
    d = json.loads(capsys.readouterr().out)
    assert d["n_samples"] == 1000 and d["has_truth"]
    assert run("log", "info", str(path)) == 0
    text = capsys.readouterr().out
    assert "problems:     none" in text and "/truth/loads" in text
    out = tmp_path / "d.csv"
    assert run("log", "export", str(path), "--topic", "/truth/displacement", "--csv", str(out)) == 0
    assert out.read_text().startswith("t_s,dx,dy,dz,gx,gy\n")
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(data := path.read_bytes()[: len(path.read_bytes()) // 2])
    assert data
    assert run("log", "info", str(bad)) == 2
    assert "recover" in capsys.readouterr().err
    assert run("log", "info", str(bad), "--recover", "--validate-crcs") == 0
    for argv in (["log", "info", "--help"], ["log", "export", "--help"]):
        with pytest.raises(SystemExit) as exit_:
            parser.parse_args(argv)
        assert exit_.value.code == 0
        assert "usage" in capsys.readouterr().out
