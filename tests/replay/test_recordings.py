"""The shipped sample logs: readable, as documented, and the twin log regenerates to 1e-12."""

from pathlib import Path

import numpy as np
import pytest

from flexbearing.replay import log_info, open_log
from flexbearing.replay.cli import main

REC = Path(__file__).resolve().parents[2] / "recordings"
TOPICS = ("/strain", "/shaft", "/truth/loads", "/truth/displacement", "/truth/cage")


@pytest.mark.parametrize("name,seconds", [("rig-case-1.mcap", 2), ("faults.mcap", 3), ("calibration.mcap", 2.2),
                                          ("twin-rig-case-1.mcap", 2)])
def test_sample_logs_as_documented(name, seconds):
    d = log_info(REC / name)
    assert d["n_gauges"] == 8 and d["sample_rate_hz"] == 2000.0 and d["has_truth"]
    assert d["n_samples"] == pytest.approx(seconds * 2000, abs=100)  # faults has a 30 ms gap
    assert {t["name"] for t in d["topics"]} >= set(TOPICS)


def _topics(path):
    out = {}
    with open_log(path) as log:
        for topic in TOPICS:
            out[topic] = log.read_topic(topic)
    return out


def test_twin_log_regenerates(ring_fe, tmp_path):
    out = tmp_path / "twin.mcap"
    assert main(["simulate", "--scenario", "rig-case-1", "--duration", "2", "--seed", "1",
                 "--truth-model", "reduced", "--out", str(out)]) == 0
    a, b = _topics(REC / "twin-rig-case-1.mcap"), _topics(out)
    for topic in TOPICS:
        np.testing.assert_allclose(b[topic].t, a[topic].t, rtol=0, atol=1e-12)
        for k, v in a[topic].data.items():
            scale = max(np.abs(v).max(), 1e-300)
            assert np.abs(b[topic].data[k] - v).max() <= 1e-12 * scale, (topic, k)


def test_plain_mcap_and_rerun_read_the_simulated_log():
    """Any MCAP reader: the plain `mcap` reader iterates every message in time order; Rerun opens it."""
    from mcap.reader import make_reader

    path = REC / "rig-case-1.mcap"
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        times = [m.log_time for _, _, m in reader.iter_messages(log_time_order=True)]
        n_channels = len(reader.get_summary().channels)
    assert len(times) > 80 and times == sorted(times) and n_channels >= 6
    import rerun as rr

    chunks = list(rr.chunk.McapReader(str(path)).stream().to_chunks())
    assert len(chunks) > 0


def test_export_truth_csv(tmp_path):
    out = tmp_path / "truth.csv"
    assert main(["log", "export", str(REC / "rig-case-1.mcap"), "--topic", "/truth/loads", "--csv", str(out)]) == 0
    data = np.genfromtxt(out, delimiter=",", names=True)
    assert data.dtype.names == ("t_s", "Fx", "Fy", "Fz", "Mx", "My")
    assert data["t_s"][0] == pytest.approx(0.0, abs=1e-3)
    assert np.median(data["Fx"]) == pytest.approx(4900, rel=0.02)
    assert np.median(data["My"]) == pytest.approx(-900, rel=0.02)  # the paper's +0.9 kNm, right-hand rule
