"""The one atomic writer and JSON encoder (flexbearing.replay.formats._atomic): permissions as a plain open() gives,
nothing partial left on an error, the target untouched until commit, no writing onto an input."""

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

from flexbearing.replay import AtomicFile, atomic_write, json_default


@pytest.fixture
def umask_027():
    old = os.umask(0o027)
    try:
        yield 0o027
    finally:
        os.umask(old)


def test_commit_gives_the_usual_permissions(tmp_path, umask_027):
    with open(tmp_path / "plain.txt", "w") as f:
        f.write("x")
    with AtomicFile(tmp_path / "text.txt") as f:
        f.write("x")
    with AtomicFile(tmp_path / "bin.dat", "wb") as f:
        f.write(b"x")
    atomic_write(tmp_path / "path.npy", lambda tmp: np.save(tmp, np.arange(3)))
    plain = (tmp_path / "plain.txt").stat().st_mode & 0o777
    assert plain == 0o640
    for name in ("text.txt", "bin.dat", "path.npy"):
        assert (tmp_path / name).stat().st_mode & 0o777 == plain, name
    assert np.array_equal(np.load(tmp_path / "path.npy"), np.arange(3))  # np.save added no second suffix
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bin.dat", "path.npy", "plain.txt", "text.txt"]


@pytest.mark.parametrize("mode", ["w", "wb", None])
def test_exception_leaves_no_target_and_no_temporary(tmp_path, mode):
    target = tmp_path / "out.csv"
    with pytest.raises(RuntimeError, match="boom"):
        with AtomicFile(target, mode) as f:
            assert f.tmp.parent == tmp_path and f.tmp.name.startswith(".out.csv.") and ".partial" in f.tmp.name
            if mode is not None:
                f.write("half" if mode == "w" else b"half")
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []

    def write(tmp):
        Path(tmp).write_text("half")
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"):
        atomic_write(target, write)
    assert list(tmp_path.iterdir()) == []


def test_existing_target_untouched_until_commit(tmp_path):
    target = tmp_path / "keep.txt"
    target.write_text("old")
    f = AtomicFile(target)
    f.write("new")
    f.file.flush()
    assert target.read_text() == "old"
    assert len(list(tmp_path.iterdir())) == 2  # target + temporary
    f.commit()
    assert target.read_text() == "new" and [p.name for p in tmp_path.iterdir()] == ["keep.txt"]
    f.commit()  # a second commit (or a discard after it) does nothing
    f.discard()
    assert target.read_text() == "new"

    f = AtomicFile(target)
    f.write("other")
    f.discard()
    assert target.read_text() == "new" and [p.name for p in tmp_path.iterdir()] == ["keep.txt"]


def test_target_equal_to_an_input_is_refused(tmp_path):
    src = tmp_path / "log.mcap"
    src.write_bytes(b"data")
    (tmp_path / "sub").mkdir()
    link = tmp_path / "link.mcap"
    link.symlink_to(src)
    hard = tmp_path / "hard.mcap"
    os.link(src, hard)
    for target in (src, tmp_path / "sub" / ".." / "log.mcap", link, hard):
        with pytest.raises(ValueError, match="log.mcap"):
            AtomicFile(target, "wb", inputs=(src,))
        with pytest.raises(ValueError, match="input"):
            atomic_write(target, lambda tmp: None, inputs=[None, str(src)])
    assert src.read_bytes() == b"data"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["hard.mcap", "link.mcap", "log.mcap", "sub"]
    with AtomicFile(tmp_path / "other.mcap", "wb", inputs=(src,)) as f:  # another name is fine
        f.write(b"out")


def test_writers_refuse_to_replace_their_input(tmp_path):
    from flexbearing.replay import Gauge, LogMetadata, StrainLogWriter, export_topic_csv

    src = tmp_path / "in.mcap"
    meta = LogMetadata(bearing="b", sample_rate_hz=1000.0, gauges=(Gauge(azimuth_rad=0.0, row=0, axial_m=0.0),))
    with StrainLogWriter(src, meta) as wr:
        wr.write_strain(0.0, np.zeros((10, 1)))
        wr.write_shaft(0.0, np.zeros(10), np.ones(10))
    before = src.read_bytes()
    with pytest.raises(ValueError, match="in.mcap: is the input file"):
        export_topic_csv(src, "/strain", src)
    assert src.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == ["in.mcap"]
    assert export_topic_csv(src, "/strain", tmp_path / "out.csv") == 10


def test_json_default_numpy_values():
    doc = {"i": np.int64(3), "u": np.uint8(7), "f": np.float32(0.5), "b": np.bool_(True),
           "a": np.arange(3), "m": np.array([[1.0, np.nan], [np.inf, -2.0]]), "z": np.array(4.0),
           "nan32": np.float32("nan"), "inf16": np.float16("-inf"), "p": Path("/x/y")}
    text = json.dumps(doc, default=json_default, allow_nan=False)
    assert json.loads(text) == {"i": 3, "u": 7, "f": 0.5, "b": True, "a": [0, 1, 2],
                                "m": [[1.0, None], [None, -2.0]], "z": 4.0, "nan32": None,
                                "inf16": None, "p": "/x/y"}
    assert json_default(math.nan) is None and json_default(1.5) == 1.5
    with pytest.raises(TypeError, match="set"):
        json.dumps({"s": {1}}, default=json_default)
    assert json.loads(json.dumps({"s": {1}}, default=lambda v: json_default(v, fallback=str))) == {"s": "{1}"}


def test_estimate_metadata_goes_through_the_encoder(tmp_path):
    """Estimate-file metadata: NumPy values as JSON (NaN as null); an unencodable value is an error naming it."""
    from flexbearing.replay import EstimateWriter, read_estimates

    path = tmp_path / "est.mcap"
    with EstimateWriter(path, n_gauges=4, n_rows=2, metadata={"shapes": np.arange(2), "nan": np.array([np.nan])},
                        estimator="ukf", time_origin_ns=0):
        pass
    m = read_estimates(path)["metadata"]
    assert json.loads(m["shapes"]) == [0, 1] and json.loads(m["nan"]) == [None]
    with pytest.raises(TypeError, match="metadata value of type set"):
        with EstimateWriter(tmp_path / "bad.mcap", n_gauges=4, n_rows=2, metadata={"bad": {1}}, estimator="ukf",
                            time_origin_ns=0):
            pass
    assert not list(tmp_path.glob(".*.partial*"))
