"""Property-based fuzz test of the strain-log reader (issue 17): damaged or implausible logs end in a one-line
``LogError`` naming the file, in a reported recovery, or in the clean log's blocks where the damage did not touch
the data used -- never in another exception, a NumPy warning or a silently different answer.

Two families over one small log written here (8 gauges, 0.2 s at 2 kHz, several chunks):

(a) mutations of the *decoded* records (strain values, timestamps, gauge counts, block headers, shaft samples,
    metadata and channel fields, truncated message bytes), re-encoded with the mcap writer into valid chunks, so
    the CRCs pass and the reader's own checks are what is tested;
(b) raw byte damage (flips, truncation, insertion, deletion) of the encoded file, read with and without CRC
    checks (with them, every damage must be an error or invisible).

Bounded for CI: ``derandomize=True`` (the same examples every run), a fixed ``max_examples`` and no deadline;
the file takes about 20-30 s on two shared cores.
"""

from __future__ import annotations

import io
import json
import math
import warnings
from dataclasses import dataclass, field

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from flexbearing.replay import (
    STRAIN_LOG_JSON_SCHEMA, STRAIN_LOG_MESSAGES as MESSAGE_CLASSES, Gauge, LogError, LogMetadata, StrainLogWriter,
    open_log)

FS = 2000.0
T = 1.0 / FS
N = 400  # 0.2 s
N_G = 8
BLOCK = 50
ORIGIN = 1_700_000_000_000_000_000
GAUGES = tuple(Gauge(azimuth_rad=a * math.pi / 2, row=r, axial_m=(0.009, -0.009)[r], name=f"g{a}{r}")
               for r in range(2) for a in range(4))
META = LogMetadata(bearing="fuzz-hub", sample_rate_hz=FS, gauges=GAUGES, scenario="fuzz", seed=3,
                   extra={"operator": "hypothesis"})
SAT = META.saturation_strain
FUZZ = settings(derandomize=True, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                                       HealthCheck.data_too_large])
SPECIAL = [math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, 0.0, -0.0, 1e30, 2.9e-3, 3e-3, -3.1e-3]
BIG_INTS = [0, 1, 2, 7, 9, 49, 51, 399, 2**31 - 1, 2**32 - 1]


# ------------------------------------------------------------------------------------------------
# The clean log and its decoded form
# ------------------------------------------------------------------------------------------------
def _write_clean(path, compression: str) -> None:
    rng = np.random.default_rng(5)
    t = np.arange(N) * T
    x = 1e-4 * np.sin(2 * np.pi * 30.0 * t)[:, None] + rng.normal(0, 2e-5, (N, N_G))
    w = 60.0 + 10.0 * t
    th = np.mod(60.0 * t + 5.0 * t**2, 2 * np.pi)
    loads = rng.normal(0, 1e3, (N, 5))
    with StrainLogWriter(path, META, time_origin_ns=ORIGIN, block_samples=BLOCK, chunk_size=4096,
                         compression=compression) as wr:
        for k in range(0, N, BLOCK):
            s = slice(k, k + BLOCK)
            wr.write_strain(t[k], x[s])
            wr.write_shaft(t[k], th[s], w[s])
            wr.write_loads(t[k], loads[s])


@dataclass
class Rec:
    """One message: topic, MCAP times and the decoded protobuf fields (or raw bytes, once truncated)."""

    topic: str
    log_time: int
    publish_time: int
    fields: dict | None
    message: str  # protobuf message name the fields belong to
    raw: bytes | None = None


@dataclass
class Model:
    """A log as plain Python data: metadata records, channels (with their schema) and messages."""

    metadata: list[tuple[str, dict]]
    channels: dict[str, dict]
    messages: list[Rec]
    #: indices (into the clean /strain message list) whose samples the mutation may change
    touched: set = field(default_factory=set)
    #: the mutation changes how every sample is read (metadata, channel fields, shaft)
    global_: bool = False
    shaft_touched: bool = False
    what: str = ""


def _fields(msg) -> dict:
    out = {}
    for f in msg.DESCRIPTOR.fields:
        v = getattr(msg, f.name)
        out[f.name] = list(v) if f.is_repeated else v
    return out


def _decode(data: bytes) -> Model:
    reader = make_reader(io.BytesIO(data))
    summary = reader.get_summary()
    metadata = [(m.name, dict(m.metadata)) for m in reader.iter_metadata()]
    channels = {}
    for ch in summary.channels.values():
        sc = summary.schemas[ch.schema_id]
        channels[ch.topic] = {"encoding": ch.message_encoding, "metadata": dict(ch.metadata),
                              "schema_name": sc.name, "schema_encoding": sc.encoding, "schema_data": sc.data}
    messages = []
    for sc, ch, msg in reader.iter_messages(log_time_order=True):
        name = sc.name.rsplit(".", 1)[1]
        messages.append(Rec(ch.topic, msg.log_time, msg.publish_time,
                            _fields(MESSAGE_CLASSES[name].FromString(msg.data)), name))
    return Model(metadata, channels, messages)


def _encode(m: Model) -> bytes:
    buf = io.BytesIO()
    w = Writer(buf, chunk_size=4096, compression=CompressionType.ZSTD, enable_crcs=True, enable_data_crcs=True)
    w.start(profile="", library="fuzz")
    for name, rec in m.metadata:
        w.add_metadata(name, rec)
    ids = {}
    for topic, c in m.channels.items():
        sid = w.register_schema(c["schema_name"], c["schema_encoding"], c["schema_data"])
        ids[topic] = w.register_channel(topic, c["encoding"], sid, c["metadata"])
    for r in m.messages:
        if r.raw is not None:
            data = r.raw
        else:
            data = MESSAGE_CLASSES[r.message](**r.fields).SerializeToString()
        w.add_message(ids[r.topic], log_time=r.log_time, data=data, publish_time=r.publish_time)
    w.finish()
    return buf.getvalue()


# ------------------------------------------------------------------------------------------------
# Reading and the oracle
# ------------------------------------------------------------------------------------------------
@dataclass
class Read:
    t: np.ndarray
    strain: np.ndarray
    valid: np.ndarray
    angle: np.ndarray
    speed: np.ndarray
    shaft_valid: np.ndarray
    problems: list
    metadata: LogMetadata | None
    recovery: object
    #: t + this = time on the clean log's axis [s] (t = 0 is the first strain sample read)
    shift: float = 0.0


def _read(path, **kw) -> Read:
    """Everything a replay reads (blocks, info), plus every topic raw; NumPy warnings are errors."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        with open_log(path, **kw) as log:
            blocks = list(log.iter_blocks())
            info = log.info()
            for tp in info.topics:
                if tp.messages:
                    log.read_topic(tp.name)
            meta = log.metadata
    _check_blocks(blocks)
    cat = {f: (np.concatenate([getattr(b, f) for b in blocks]) if blocks else None)
           for f in ("t", "strain", "valid", "shaft_angle", "shaft_speed", "shaft_valid")}
    if blocks:
        assert info.n_samples == len(cat["t"])
    shift = ((info.time_origin_ns - ORIGIN) * 1e-9) if info.time_origin_ns is not None else 0.0
    return Read(cat["t"], cat["strain"], cat["valid"], cat["shaft_angle"], cat["shaft_speed"],
                cat["shaft_valid"], list(info.problems), meta, info.recovery, shift)


def _check_blocks(blocks) -> None:
    """The documented invariants of every block, whatever the input."""
    last, index = -math.inf, 0
    for b in blocks:
        n = len(b.t)
        assert n > 0 and b.strain.shape[0] == n and b.valid.shape == b.strain.shape
        assert b.shaft_angle.shape == b.shaft_speed.shape == b.shaft_valid.shape == (n,)
        assert np.all(np.isfinite(b.t)) and b.t[0] > last and np.all(np.diff(b.t) > 0)
        assert b.first_index == index
        x = b.strain
        assert not np.any(b.valid & ~np.isfinite(x))
        with np.errstate(invalid="ignore"):
            assert not np.any(b.valid & (np.abs(x) >= SAT))
        sv = b.shaft_valid
        assert np.all(np.isfinite(b.shaft_angle[sv])) and np.all(np.isfinite(b.shaft_speed[sv]))
        assert np.all((b.shaft_angle[sv] >= 0) & (b.shaft_angle[sv] < 2 * np.pi + 1e-12))
        assert np.isfinite(b.gap_before_s) and b.gap_before_s >= 0
        last, index = float(b.t[-1]), index + n


def _one_line(err: LogError, path) -> None:
    text = str(err)
    assert "\n" not in text and "\r" not in text, text
    assert path.name in text, text


def _same(a, b) -> np.ndarray:
    return (a == b) | (np.isnan(a) & np.isnan(b))


def _close(a, b, tol=1e-9) -> bool:
    """Equal to ``tol`` (NaN equal to NaN): shaft values on a shifted time axis differ in the last bits."""
    with np.errstate(invalid="ignore"):
        return bool(np.all(_same(a, b) | (np.abs(a - b) <= tol)))


def _untouched_differ(clean: Read, got: Read, m: Model) -> list[str]:
    """Clean samples the mutation did not touch that are missing or different in ``got``."""
    keep = np.ones(len(clean.t), bool)
    if not m.global_:
        for i in m.touched:
            keep[i * BLOCK:(i + 1) * BLOCK] = False
    if not keep.any():
        return []
    if got.t is None:
        return ["no samples"]
    t = got.t + got.shift  # on the clean axis: a log whose first block is gone starts later
    j = np.searchsorted(t, clean.t[keep] - 1e-9)
    j = np.clip(j, 0, len(t) - 1)
    found = np.abs(t[j] - clean.t[keep]) < 1e-9
    out = []
    if not found.all():
        out.append(f"{int((~found).sum())} untouched samples missing")
    j, ck = j[found], np.flatnonzero(keep)[found]
    if not np.all(_same(got.strain[j], clean.strain[ck])):
        out.append("untouched strain values differ")
    if not np.array_equal(got.valid[j], clean.valid[ck]):
        out.append("untouched validity differs")
    if not (m.shaft_touched or m.global_):
        if not (_close(got.angle[j], clean.angle[ck]) and _close(got.speed[j], clean.speed[ck])
                and np.array_equal(got.shaft_valid[j], clean.shaft_valid[ck])):
            out.append("untouched shaft values differ")
    return out


class Clean(dict):
    """compression -> (file bytes, clean read); a short repr for hypothesis' failure reports."""

    def __repr__(self) -> str:
        return "<clean logs>"


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fuzz")
    out = Clean()
    for comp in ("zstd", "none"):
        p = folder / f"clean-{comp}.mcap"
        _write_clean(p, comp)
        out[comp] = (p.read_bytes(), _read(p))
    r = out["zstd"][1]
    assert len(r.t) == N and not r.problems and r.valid.all() and r.shaft_valid.all()
    return out


# ------------------------------------------------------------------------------------------------
# (a) decoded-record mutations, re-encoded into valid chunks
# ------------------------------------------------------------------------------------------------
KINDS = ["strain_value", "strain_array", "n_gauges", "n_samples", "period", "start_time", "log_time",
         "offsets", "swap", "duplicate", "drop", "truncate", "shaft_value", "meta_value", "meta_remove",
         "meta_record", "gauges_json", "channel", "other_topic", "json_field"]
TEXTS = st.sampled_from(["", "x", "-1", "0", "1", "7", "8", "9", "2000", "2000.5", "1e-3", "nan", "inf", "-inf",
                         "1e400", "[]", "{}", "[1, 2]", "null", "true", "m/m", "microstrain", "µε", "2", "1.5",
                         '[{"row": 0}]', "\u0000", "é", "-0.003"]) | st.text(max_size=8)
JSON_VALUES = st.sampled_from([None, "a", 1.5, -1, 0, 2, 10**20, float("nan"), float("inf"), [], {}, True, "0"])


def _strain_indices(m: Model) -> list[int]:
    return [i for i, r in enumerate(m.messages) if r.topic == "/strain"]


def _mutate(m: Model, data) -> None:
    kind = data.draw(st.sampled_from(KINDS), label="kind")
    m.what = kind
    strain = _strain_indices(m)
    k = data.draw(st.integers(0, len(strain) - 1), label="message")
    rec = m.messages[strain[k]]
    f = rec.fields
    if kind == "strain_value":
        for _ in range(data.draw(st.integers(1, 3))):
            i = data.draw(st.integers(0, len(f["strain"]) - 1))
            f["strain"][i] = data.draw(st.sampled_from(SPECIAL) | st.floats(allow_nan=True, allow_infinity=True))
        m.touched.add(k)
    elif kind == "strain_array":
        cut = data.draw(st.integers(-len(f["strain"]), 20))
        f["strain"] = f["strain"][:cut] if cut < 0 else f["strain"] + [1e-5] * cut
        m.touched.add(k)
    elif kind == "n_gauges":
        f["n_gauges"] = data.draw(st.sampled_from(BIG_INTS) | st.integers(0, 20))
        m.touched.add(k)
    elif kind == "n_samples":
        f["n_samples"] = data.draw(st.sampled_from(BIG_INTS))
        m.touched.add(k)
    elif kind == "period":
        f["sample_period_s"] = data.draw(st.sampled_from([0.0, -T, math.nan, math.inf, 1e-300, 1e300, T / 2, 2 * T,
                                                          T * 1.1]))
        m.touched.add(k)
    elif kind == "start_time":
        f["start_time_ns"] = data.draw(st.sampled_from([0, 1, 2**63, 2**64 - 1, ORIGIN - 10**9])
                                       | st.integers(rec.log_time - 10**8, rec.log_time + 10**8))
        m.touched.add(k)
    elif kind == "log_time":
        rec.log_time = data.draw(st.sampled_from([0, 2**64 - 1]) | st.integers(rec.log_time - 10**8,
                                                                              rec.log_time + 10**8))
        m.touched.add(k)
    elif kind == "offsets":
        n = f["n_samples"]
        choice = data.draw(st.sampled_from(["uniform", "short", "long", "backward", "huge", "negative"]))
        offs = [round(i * T * 1e9) for i in range(n)]
        if choice == "short":
            offs = offs[:-1]
        elif choice == "long":
            offs = offs + [offs[-1] + 500_000]
        elif choice == "backward":
            i = data.draw(st.integers(1, n - 1))
            offs[i] = offs[i - 1] - data.draw(st.integers(0, 10**6))
        elif choice == "huge":
            offs[-1] = data.draw(st.sampled_from([2**62, 2**63 - 1, -(2**63)]))
        elif choice == "negative":
            offs = [o - 10**6 for o in offs]
        f["sample_time_offset_ns"] = offs
        m.touched.add(k)
    elif kind == "swap":
        j = data.draw(st.integers(0, len(strain) - 1))
        a, b = m.messages[strain[k]], m.messages[strain[j]]
        a.fields["start_time_ns"], b.fields["start_time_ns"] = b.fields["start_time_ns"], a.fields["start_time_ns"]
        if data.draw(st.booleans()):
            a.log_time, b.log_time = b.log_time, a.log_time
        m.touched |= {k, j}
    elif kind == "duplicate":
        dup = Rec(rec.topic, rec.log_time, rec.publish_time, {**f, "strain": list(f["strain"])}, rec.message)
        if data.draw(st.booleans()):  # a re-sent block with other values
            dup.fields["strain"][0] += 1e-6
        m.messages.insert(strain[k] + data.draw(st.integers(0, 3)), dup)
        m.touched.add(k)
    elif kind == "drop":
        topic = data.draw(st.sampled_from(["/strain", "/shaft"]))
        idx = [i for i, r in enumerate(m.messages) if r.topic == topic]
        del m.messages[idx[k]]
        if topic == "/strain":
            m.touched.add(k)
        else:
            m.shaft_touched = True
    elif kind == "truncate":
        cls = MESSAGE_CLASSES["StrainBlock"]
        raw = cls(**f).SerializeToString()
        rec.raw = raw[:data.draw(st.integers(0, len(raw) - 1))]
        m.touched.add(k)
    elif kind == "shaft_value":
        sh = [r for r in m.messages if r.topic == "/shaft"][k]
        name = data.draw(st.sampled_from(["angle_rad", "speed_rad_s"]))
        i = data.draw(st.integers(0, len(sh.fields[name]) - 1))
        sh.fields[name][i] = data.draw(st.sampled_from(SPECIAL))
        m.shaft_touched = True
    elif kind in ("meta_value", "meta_remove"):
        name, rec_meta = m.metadata[0]
        key = data.draw(st.sampled_from(sorted(rec_meta)))
        if kind == "meta_value":
            rec_meta[key] = data.draw(TEXTS)
        else:
            del rec_meta[key]
        m.global_ = True
    elif kind == "meta_record":
        choice = data.draw(st.sampled_from(["remove", "rename", "second"]))
        if choice == "remove":
            del m.metadata[0]
        elif choice == "rename":
            m.metadata[0] = ("Flexbearing", m.metadata[0][1])
        else:
            m.metadata.append(("flexbearing", {**m.metadata[0][1], "sample_rate_hz": "1000.0"}))
        m.global_ = True
    elif kind == "gauges_json":
        gauges = json.loads(m.metadata[0][1]["gauges"])
        op = data.draw(st.sampled_from(["field", "del_field", "drop", "add", "not_list"]))
        g = data.draw(st.integers(0, len(gauges) - 1))
        if op == "field":
            gauges[g][data.draw(st.sampled_from(sorted(gauges[g])))] = data.draw(JSON_VALUES)
        elif op == "del_field":
            del gauges[g][data.draw(st.sampled_from(sorted(gauges[g])))]
        elif op == "drop":
            del gauges[g]
        elif op == "add":
            gauges.append(gauges[g])
        else:
            gauges = data.draw(JSON_VALUES)
        m.metadata[0][1]["gauges"] = json.dumps(gauges)
        m.global_ = True
    elif kind == "channel":
        c = m.channels[data.draw(st.sampled_from(["/strain", "/shaft"]))]
        what = data.draw(st.sampled_from(["units", "no_units", "encoding", "schema_name", "schema_data",
                                          "schema_encoding"]))
        if what == "units":
            c["metadata"]["units"] = data.draw(TEXTS)
        elif what == "no_units":
            c["metadata"].pop("units", None)
        elif what == "encoding":
            c["encoding"] = data.draw(st.sampled_from(["json", "ros1", "", "cbor"]))
        elif what == "schema_name":
            c["schema_name"] = c["schema_name"][:-1] if data.draw(st.booleans()) else "flexbearing.log.v1.ShaftBlock"
            if c["schema_name"].rsplit(".", 1)[1] not in MESSAGE_CLASSES:
                c["schema_name"] = "flexbearing.log.v1.LoadsBlock"
        elif what == "schema_data":
            c["schema_data"] = c["schema_data"][:data.draw(st.integers(0, len(c["schema_data"]) - 1))]
        else:
            c["schema_encoding"] = data.draw(st.sampled_from(["jsonschema", "", "ros2msg"]))
        m.global_ = True
    elif kind == "json_field":  # /strain as JSON (the third-party path), one field of one message replaced
        m.channels["/strain"].update(encoding="json", schema_encoding="jsonschema",
                                     schema_data=json.dumps(STRAIN_LOG_JSON_SCHEMA).encode())
        name = data.draw(st.sampled_from(sorted(f) + ["extra"]))
        for i in _strain_indices(m):
            r = m.messages[i]
            obj = dict(r.fields)
            if r is rec:
                obj[name] = data.draw(JSON_VALUES | TEXTS | st.lists(JSON_VALUES, max_size=3))
            r.raw = json.dumps(obj).encode()
        m.touched.add(k)
    elif kind == "other_topic":  # truth is not read by iter_blocks: the blocks must stay the clean ones
        tr = [r for r in m.messages if r.topic == "/truth/loads"][k]
        name = data.draw(st.sampled_from(["fx", "my", "n_samples", "sample_period_s"]))
        if name == "n_samples":
            tr.fields[name] = data.draw(st.sampled_from(BIG_INTS))
        elif name == "sample_period_s":
            tr.fields[name] = data.draw(st.sampled_from([0.0, math.nan, -1.0]))
        else:
            tr.fields[name][0] = data.draw(st.sampled_from(SPECIAL))


@settings(FUZZ, max_examples=160)
@given(data=st.data())
def test_decoded_record_mutations(clean, tmp_path, data):
    raw, ref = clean["zstd"]
    m = _decode(raw)
    _mutate(m, data)
    path = tmp_path / "mutated.mcap"
    path.write_bytes(_encode(m))
    for kw in ({"recover": False}, {"recover": True}, {"require_metadata": False}):
        try:
            got = _read(path, **kw)
        except LogError as err:
            _one_line(err, path)
            continue
        if m.what == "other_topic":  # truth mutated: iter_topic may refuse it, the blocks are not affected
            assert _untouched_differ(ref, got, m) == []
            continue
        differ = _untouched_differ(ref, got, m)
        assert not differ or got.problems, (m.what, kw, differ)  # a difference is never silent


# ------------------------------------------------------------------------------------------------
# (b) raw byte damage
# ------------------------------------------------------------------------------------------------
def _damage(raw: bytes, data) -> bytes:
    b = bytearray(raw)
    op = data.draw(st.sampled_from(["flip", "flip", "flips", "truncate", "insert", "delete", "zero"]), label="op")
    pos = data.draw(st.integers(0, len(b) - 1), label="pos")
    if op == "flip":
        b[pos] ^= data.draw(st.integers(1, 255))
    elif op == "flips":
        for _ in range(data.draw(st.integers(2, 20))):
            b[data.draw(st.integers(0, len(b) - 1))] ^= data.draw(st.integers(1, 255))
    elif op == "truncate":
        del b[pos:]
    elif op == "insert":
        b[pos:pos] = data.draw(st.binary(min_size=1, max_size=16))
    elif op == "delete":
        del b[pos:pos + data.draw(st.integers(1, 64))]
    else:
        b[pos:pos + data.draw(st.integers(1, 64))] = bytes(min(64, len(b) - pos))
    return bytes(b)


@settings(FUZZ, max_examples=300)
@given(data=st.data())
def test_raw_byte_damage(clean, tmp_path, data):
    comp = data.draw(st.sampled_from(["zstd", "none"]), label="compression")
    raw, ref = clean[comp]
    bad = _damage(raw, data)
    path = tmp_path / "damaged.mcap"
    path.write_bytes(bad)
    for crcs in (True, False):
        for recover in (False, True):
            try:
                got = _read(path, recover=recover, validate_crcs=crcs)
            except LogError as err:
                _one_line(err, path)
                continue
            if not crcs or bad == raw:
                continue  # without CRCs damaged numbers read as numbers: only the error path is checked
            same = (got.t is not None and len(got.t) == len(ref.t) and np.array_equal(got.t, ref.t)
                    and np.all(_same(got.strain, ref.strain)) and np.array_equal(got.valid, ref.valid)
                    and np.all(_same(got.angle, ref.angle)) and got.metadata == ref.metadata)
            # with CRCs a damage is an error, a reported and counted recovery, or invisible
            assert same or (recover and got.problems and got.recovery is not None), (recover, got.problems)
