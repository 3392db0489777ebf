"""MCAP logs: one JSON-schema topic per signal, exact round trip, readable after a crash."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from mcap.reader import make_reader

import meshflight as mf
from meshflight.topologies import path


@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    log = tmp_path_factory.mktemp("log") / "run.mcap"
    d = mf.load(path("examples/platoon_leader_lossy.toml"))
    r = mf.simulate(d, 10.0, seed=1, log=str(log))
    return r, str(log)


def test_every_signal_is_a_topic_with_json_schema(logged):
    r, log = logged
    with open(log, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        topics = {c.topic: c for c in summary.channels.values()}
        schemas = summary.schemas
        assert set(r.names) <= set(topics)
        assert "ch.theta" in topics                       # the realised loss sequence
        for c in topics.values():
            assert c.message_encoding == "json"
            sch = schemas[c.schema_id]
            assert sch.encoding == "jsonschema"
            assert json.loads(sch.data)["properties"]["value"]["type"] == "array"
        # exact round trip through the mcap library's own reader
        vals = {}
        for schema, channel, message in reader.iter_messages(topics=["e3.e", "v2.position"]):
            vals.setdefault(channel.topic, []).append(json.loads(message.data)["value"][0])
    np.testing.assert_array_equal(np.array(vals["e3.e"]), r["e3.e"])
    np.testing.assert_array_equal(np.array(vals["v2.position"]), r["v2.position"])


def test_read_log_returns_the_same_result(logged):
    r, log = logged
    back = mf.read_log(log)
    np.testing.assert_array_equal(back.time, r.time)
    assert back.names == r.names
    for n in r.names:
        np.testing.assert_array_equal(back[n], r[n])
    np.testing.assert_array_equal(back.modes["ch"], r.modes["ch"])
    assert back.units["v1.position"] == "m"
    assert back.followers() == r.followers()


@pytest.mark.slow   # suite budget: 10 min on 2 cores
def test_killed_run_leaves_a_readable_log(tmp_path):
    # a run killed outright (SIGKILL) cannot move its log into place: it stays at <log>.partial
    # (issue 18: only a finished or interrupted run's log reaches <log>)
    target = tmp_path / "killed.mcap"
    log = tmp_path / "killed.mcap.partial"
    script = textwrap.dedent(f"""
        import meshflight as mf
        from meshflight.topologies import path
        d = mf.load(path("thesis/ch2_predecessor.toml"), overrides={{"sample_time": 0.001}})
        mf.simulate(d, 10000.0, log={str(target)!r}, progress=False)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script])
    try:
        t0 = time.time()
        while (not log.exists() or log.stat().st_size < 200_000) and time.time() - t0 < 60:
            time.sleep(0.1)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait()
    assert proc.returncode != 0
    assert not target.exists()
    back = mf.read_log(str(log))
    n = len(back.time)
    assert n > 10
    # what was read equals the first n steps of a complete run (same diagram, deterministic)
    full = mf.simulate(mf.load(path("thesis/ch2_predecessor.toml"), overrides={"sample_time": 0.001}),
                       (n - 1) * 0.001)
    np.testing.assert_array_equal(back["e5.e"], full["e5.e"][:n])
    np.testing.assert_allclose(back.time, np.arange(n) * 0.001)


def test_missing_log_is_a_clear_error(tmp_path):
    with pytest.raises(mf.MeshflightError, match="no such log file"):
        mf.read_log(str(tmp_path / "nope.mcap"))
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    with pytest.raises(mf.MeshflightError):
        mf.read_log(str(bad))
