"""Contract tests of the estimate files (replay/_estimates.py, docs/log-format.md "Estimate files")."""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_protobuf.decoder import DecoderFactory

from flexbearing.replay import (
    ESTIMATE_MESSAGES as MESSAGE_CLASSES, ESTIMATE_METADATA_NAME as METADATA_NAME,
    ESTIMATE_PROTO_PACKAGE as PACKAGE, CsvEstimateWriter, EstimateChunk, EstimateFileError, EstimateWriter,
    Gauge, LogMetadata, StrainLogWriter, estimate_csv_header as csv_header,
    estimate_descriptor_set as file_descriptor_set_bytes, estimate_proto_text as proto_text, read_estimates,
    strain_log_descriptor_set)

NG, NR = 8, 2
ORIGIN = 1_700_000_000_123_456_789
STEP_NS = 500_000  # 2 kHz


def make_chunk(k0, n, seed=0, bias=True, jitter=False, ng=NG, nr=NR):
    """Random chunk; times on the ns grid the strain reader produces (t = ns * 1e-9)."""
    rng = np.random.default_rng(seed)
    ns = (k0 + np.arange(n)) * STEP_NS
    if jitter:  # non-uniform estimate times
        ns = ns + rng.integers(-100_000, 100_000, n)
    t = ns * 1e-9
    nis = rng.chisquare(ng, n)
    nis[rng.random(n) < 0.1] = np.nan
    return EstimateChunk(
        t=t, loads=rng.normal(0, 3e3, (n, 5)), sigma_loads=rng.uniform(10, 100, (n, 5)),
        delta=rng.normal(0, 1e-5, (n, 5)), sigma_delta=rng.uniform(1e-8, 1e-7, (n, 5)),
        cage=rng.uniform(0, 2 * np.pi / 17, (n, nr)), cage_rate=rng.normal(40, 1, (n, nr)),
        nis=nis, nis_dof=rng.integers(0, ng + 1, n), gated=rng.random(n) < 0.05,
        used=rng.random((n, ng)) < 0.85, invalid=rng.random((n, ng)) < 0.05,
        rejected=rng.random((n, ng)) < 0.05,
        bias=rng.normal(0, 1e-6, (n, ng)) if bias else None, failed=rng.random(n) < 0.02)


def chunks(n_chunks=5, n=300, **kw):
    return [make_chunk(i * n, n, seed=i, **kw) for i in range(n_chunks)]


def concat(cs, field):
    return np.concatenate([getattr(c, field) for c in cs])


def write(path, cs, **kw):
    args = dict(n_gauges=NG, n_rows=NR, metadata={"source": "rig-case-1.mcap", "seed": 3,
                                                  "q_diag": np.array([1.0, 2.5])},
                estimator="ukf", time_origin_ns=ORIGIN)
    args.update(kw)
    with EstimateWriter(path, **args) as w:
        for c in cs:
            w.write(c)


def partials(folder):
    return [p.name for p in folder.iterdir() if p.name.endswith(".partial")]


# ---------------------------------------------------------------------------------------------
# MCAP
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("bias,jitter", [(True, False), (False, True)])
def test_round_trip_exact(tmp_path, bias, jitter):
    path = tmp_path / "est.mcap"
    cs = chunks(bias=bias, jitter=jitter)
    write(path, cs)
    d = read_estimates(path)
    for field in EstimateChunk._fields:
        if field in ("strain", "strain_pred", "covariance", "innovation", "truth", "nees"):
            # for recordings and the API only: the log has the strain and the truth; the files keep the 1σ
            assert field not in d
            continue
        if field == "bias" and not bias:
            assert d["bias"] is None
            continue
        a, b = concat(cs, field), d[field]
        assert b.shape == a.shape and b.dtype == a.dtype, field
        assert np.array_equal(b, a, equal_nan=a.dtype.kind == "f"), field
    m = d["metadata"]
    assert m["estimator"] == "ukf" and m["source"] == "rig-case-1.mcap"
    assert json.loads(m["seed"]) == 3 and json.loads(m["q_diag"]) == [1.0, 2.5]
    assert m["format"] == "flexbearing.estimate" and int(m["time_origin_ns"]) == ORIGIN
    assert (m["n_gauges"], m["n_rows"]) == (str(NG), str(NR))


def test_empty_file_reads_as_empty_arrays(tmp_path):
    path = tmp_path / "empty.mcap"
    write(path, [])
    d = read_estimates(path)
    assert d["t"].shape == (0,) and d["loads"].shape == (0, 5) and d["used"].shape == (0, NG)
    assert d["bias"] is None


def test_foxglove_decodable(tmp_path):
    """Any protobuf-aware MCAP tool (mcap_protobuf's DecoderFactory, as Foxglove) decodes it."""
    path = tmp_path / "est.mcap"
    cs = chunks(n_chunks=3, n=200, jitter=True)
    write(path, cs)
    seen = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()], validate_crcs=True)
        summary = reader.get_summary()
        records = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        for schema, channel, message, decoded in reader.iter_decoded_messages(
                log_time_order=True):
            seen.setdefault(channel.topic, []).append((message, decoded))
            assert schema.name.startswith(PACKAGE + ".") and schema.encoding == "protobuf"
            assert message.log_time == decoded.start_time_ns == message.publish_time
            assert len(decoded.sample_time_offset_ns) == decoded.n_samples
    assert set(seen) == {"/estimate/loads", "/estimate/displacement", "/estimate/cage",
                         "/estimate/innovation", "/estimate/bias"}
    assert all(len(v) == 3 for v in seen.values())
    assert records[METADATA_NAME]["estimator"] == "ukf"
    units = {ch.topic: json.loads(ch.metadata["units"]) for ch in summary.channels.values()}
    assert units["/estimate/loads"]["fx"] == "N" and units["/estimate/loads"]["sigma_my"] == "N m"
    assert units["/estimate/displacement"]["gy"] == "rad"
    assert units["/estimate/cage"] == {"angle_rad": "rad", "rate_rad_s": "rad/s"}
    assert units["/estimate/bias"] == {"bias": "m/m"}
    # decoded values, second block
    msg, dec = seen["/estimate/loads"][1]
    c = cs[1]
    assert list(dec.fx) == c.loads[:, 0].tolist() and list(dec.sigma_my) == c.sigma_loads[:, 4].tolist()
    ns = ORIGIN + np.round(c.t * 1e9).astype(np.int64)
    assert msg.log_time == ns[0] and list(dec.sample_time_offset_ns) == (ns - ns[0]).tolist()
    _, inn = seen["/estimate/innovation"][1]
    assert inn.n_gauges == NG and list(inn.used) == c.used.astype(int).ravel().tolist()
    assert list(inn.gated) == c.gated.astype(int).tolist()
    assert list(inn.nis_dof) == c.nis_dof.tolist()
    _, cage = seen["/estimate/cage"][1]
    assert cage.n_rows == NR and list(cage.angle_rad) == c.cage.ravel().tolist()


def test_schema_is_a_separate_file_and_strain_schema_unchanged():
    from google.protobuf import descriptor_pb2

    fds = descriptor_pb2.FileDescriptorSet.FromString(file_descriptor_set_bytes())
    assert [f.name for f in fds.file] == ["flexbearing/estimate/v1/estimate.proto"]
    assert fds.file[0].package == "flexbearing.estimate.v1"
    assert {m.name for m in fds.file[0].message_type} == set(MESSAGE_CLASSES)
    # the strain-log schema bytes (in every shipped and simulated log) are what they were
    digest = hashlib.sha256(strain_log_descriptor_set()).hexdigest()
    assert digest == "4870c1d673e3beb89e02429dda8c59de10a8bb4ac46f2576560d97ddced24672"


def test_docs_show_the_schema_and_csv_header():
    doc = (Path(__file__).resolve().parents[2] / "docs" / "log-format.md").read_text()
    section = doc[doc.index("## Estimate files (replay output)"):]
    assert proto_text() in section
    assert ",".join(csv_header(1)).split(",cage_0")[0] in section


def test_atomic_write_keeps_existing_file_on_error(tmp_path):
    path = tmp_path / "est.mcap"
    write(path, chunks(n_chunks=1))
    before = path.read_bytes()
    with pytest.raises(RuntimeError, match="boom"):
        with EstimateWriter(path, n_gauges=NG, n_rows=NR, metadata={}, estimator="mhe") as w:
            w.write(make_chunk(0, 100, seed=9))
            raise RuntimeError("boom")
    assert path.read_bytes() == before and partials(tmp_path) == []
    # a bad chunk inside the with block aborts as well
    with pytest.raises(ValueError, match="'loads'"):
        with EstimateWriter(path, n_gauges=NG, n_rows=NR, metadata={}, estimator="mhe") as w:
            w.write(make_chunk(0, 100)._replace(loads=np.zeros((100, 4))))
    assert path.read_bytes() == before and partials(tmp_path) == []
    # a clean exit replaces it
    write(path, chunks(n_chunks=2), estimator="mhe")
    assert read_estimates(path)["metadata"]["estimator"] == "mhe" and partials(tmp_path) == []


def test_writer_rejects_bad_input(tmp_path):
    path = tmp_path / "bad.mcap"
    c = make_chunk(0, 50)
    with EstimateWriter(path, n_gauges=NG, n_rows=NR, metadata={}, estimator="ukf") as w:
        with pytest.raises(ValueError, match=r"bad\.mcap.*'used'.*\(50, 8\)"):
            w.write(c._replace(used=np.ones((50, 7), bool)))
        with pytest.raises(ValueError, match="'cage'"):
            w.write(c._replace(cage=np.zeros((50, 3))))
        with pytest.raises(ValueError, match="'t' is not strictly increasing"):
            w.write(c._replace(t=c.t[::-1].copy()))
        w.write(c)
        with pytest.raises(ValueError, match="'t'.*across chunks"):
            w.write(c)  # same times again
        with pytest.raises(ValueError, match="'nis' is None"):
            w.write(c._replace(nis=None))
        with pytest.raises(ValueError, match="'bias' is None"):
            w.write(make_chunk(50, 50, bias=False))
    with pytest.raises(ValueError, match="clash.*estimator"):
        EstimateWriter(path, n_gauges=NG, n_rows=NR, metadata={"estimator": "x"}, estimator="ukf")
    assert partials(tmp_path) == []


def test_read_errors_name_file_and_topic(tmp_path):
    # a strain log is not an estimate file
    log = tmp_path / "strain.mcap"
    meta = LogMetadata(bearing="b", sample_rate_hz=2000.0,
                       gauges=tuple(Gauge(azimuth_rad=0.1 * i, row=i % 2, axial_m=0.0)
                                    for i in range(NG)))
    with StrainLogWriter(log, meta) as w:
        w.write_strain(0.0, np.zeros((10, NG)))
        w.write_shaft(0.0, np.zeros(10), np.ones(10))
    with pytest.raises(EstimateFileError, match=r"strain\.mcap.*no MCAP metadata record "
                                                r"'flexbearing\.estimate'"):
        read_estimates(log)
    # not MCAP at all
    text = tmp_path / "notes.txt"
    text.write_text("hello\n")
    with pytest.raises(ValueError, match=r"notes\.txt: not a readable MCAP file"):
        read_estimates(text)
    with pytest.raises(EstimateFileError, match="cannot open"):
        read_estimates(tmp_path / "missing.mcap")
    # an estimate file without /estimate/cage
    part = tmp_path / "part.mcap"
    with open(part, "wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata(METADATA_NAME, {"n_gauges": str(NG), "n_rows": str(NR)})
        for topic, msg in (("/estimate/loads", "LoadsBlock"),
                           ("/estimate/displacement", "DisplacementBlock"),
                           ("/estimate/innovation", "InnovationBlock")):
            sid = w.register_schema(f"{PACKAGE}.{msg}", "protobuf", file_descriptor_set_bytes())
            w.register_channel(topic, "protobuf", sid, {})
        w.finish()
    with pytest.raises(EstimateFileError, match=r"part\.mcap \[/estimate/cage\]: topic missing"):
        read_estimates(part)


# ---------------------------------------------------------------------------------------------
# CSV
# ---------------------------------------------------------------------------------------------
HEADER = ("t_s,Fx,Fy,Fz,Mx,My,sigma_Fx,sigma_Fy,sigma_Fz,sigma_Mx,sigma_My,nis,nis_dof,gated,"
          "failed,dx,dy,dz,gx,gy,sigma_dx,sigma_dy,sigma_dz,sigma_gx,sigma_gy,cage_0,cage_1,"
          "cage_rate_0,cage_rate_1,masked")


def write_csv(path, cs, ng=NG, nr=NR):
    with CsvEstimateWriter(path, n_gauges=ng, n_rows=nr) as w:
        for c in cs:
            w.write(c)


def read_csv_rows(path):
    lines = path.read_text().splitlines()
    return lines[0], [line.split(",") for line in lines[1:]]


def test_csv_header_and_values(tmp_path):
    path = tmp_path / "est.csv"
    cs = chunks(n_chunks=3, n=400, jitter=True)
    write_csv(path, cs)
    header, rows = read_csv_rows(path)
    assert header == HEADER == ",".join(csv_header(NR))
    assert len(rows) == 1200 and all(len(r) == 30 for r in rows)
    cols = header.split(",")
    num = np.array([[float(v) for v in r[:-1]] for r in rows])
    col = {name: num[:, i] for i, name in enumerate(cols[:-1])}
    expect = {"t_s": concat(cs, "t"), "nis": concat(cs, "nis"),
              "nis_dof": concat(cs, "nis_dof"), "gated": concat(cs, "gated"),
              "failed": concat(cs, "failed")}
    for i, n in enumerate(("Fx", "Fy", "Fz", "Mx", "My")):
        expect[n] = concat(cs, "loads")[:, i]
        expect[f"sigma_{n}"] = concat(cs, "sigma_loads")[:, i]
    for i, n in enumerate(("dx", "dy", "dz", "gx", "gy")):
        expect[n] = concat(cs, "delta")[:, i]
        expect[f"sigma_{n}"] = concat(cs, "sigma_delta")[:, i]
    for r in range(NR):
        expect[f"cage_{r}"] = concat(cs, "cage")[:, r]
        expect[f"cage_rate_{r}"] = concat(cs, "cage_rate")[:, r]
    assert set(expect) == set(cols[:-1])
    for name, a in expect.items():
        a = a.astype(float)
        fin = np.isfinite(a)
        assert np.array_equal(np.isnan(col[name]), ~fin), name
        np.testing.assert_allclose(col[name][fin], a[fin], rtol=1e-15, atol=0, err_msg=name)
    # integer columns are written as integers
    i_dof, i_gated = cols.index("nis_dof"), cols.index("gated")
    assert all(r[i_dof].isdigit() and r[i_gated] in ("0", "1") for r in rows)
    # masked: the gauges not used, ';'-joined
    used = concat(cs, "used")
    for r, u in zip(rows, used):
        assert r[-1] == ";".join(str(j) for j in np.flatnonzero(~u))


def test_csv_text_is_printf_17g(tmp_path):
    path = tmp_path / "special.csv"
    special = [0.0, -0.0, 1e-300, 5e-324, -1.7976931348623157e308, 0.1, 1 / 3, 123456789.0,
               2.0 ** 60, math.inf, -math.inf, math.nan]
    n = len(special)
    c = make_chunk(0, n)._replace(loads=np.tile(np.array(special)[:, None], (1, 5)))
    write_csv(path, [c])
    _, rows = read_csv_rows(path)
    assert [r[1] for r in rows] == ["%.17g" % v for v in special]


def test_csv_masked_column(tmp_path):
    path = tmp_path / "m.csv"
    used = np.ones((4, NG), bool)
    used[1, [2, 5]] = False
    used[2] = False
    used[3, 0] = False
    c = make_chunk(0, 4)._replace(used=used)
    write_csv(path, [c])
    _, rows = read_csv_rows(path)
    assert [r[-1] for r in rows] == ["", "2;5", "0;1;2;3;4;5;6;7", "0"]
    # more gauges than fit in a 62-bit code take the general path
    big = tmp_path / "big.csv"
    used = np.ones((2, 70), bool)
    used[0, [3, 69]] = False
    c = make_chunk(0, 2, ng=70)._replace(used=used)
    write_csv(big, [c], ng=70)
    _, rows = read_csv_rows(big)
    assert [r[-1] for r in rows] == ["3;69", ""]


def test_csv_atomic(tmp_path):
    path = tmp_path / "est.csv"
    write_csv(path, chunks(n_chunks=1, n=10))
    before = path.read_bytes()
    with pytest.raises(RuntimeError):
        with CsvEstimateWriter(path, n_gauges=NG, n_rows=NR) as w:
            w.write(make_chunk(0, 10, seed=5))
            raise RuntimeError("stop")
    assert path.read_bytes() == before and partials(tmp_path) == []
