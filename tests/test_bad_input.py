"""Bad topology input: one MeshflightError naming file, line, block and port; CLI exit 2; nothing written."""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

from meshflight.errors import AlgebraicLoopError, ConnectionError_, MeshflightError, TopologyError
from meshflight.topologies import load

GOOD = """
sample_time = 0.01
t_final = 5.0

[[blocks]]
name = "lead"
type = "LeadAcceleration"
params = { unit = "m/s2" }

[[blocks]]
name = "v0"
type = "LagVehicle"

[[blocks]]
name = "v1"
type = "LagVehicle"
params = { tau = 0.1, x0 = -5.0 }

[[blocks]]
name = "e1"
type = "SpacingError"
params = { spacing = [5.0] }

[[blocks]]
name = "k1"
type = "TransferFunction"
params = { num = [2.0, 1.0], den = [0.05, 1.0], input_unit = "m", output_unit = "m/s2" }

[[connections]]
from = "lead.y"
to = "v0.accel"

[[connections]]
from = "v0.position"
to = "e1.ahead"

[[connections]]
from = "v1.position"
to = "e1.own"

[[connections]]
from = "e1.e"
to = "k1.u"

[[connections]]
from = "k1.y"
to = "v1.accel"
"""


def write(tmp_path, text, name="topo.toml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return str(p)


def test_good_file_loads(tmp_path):
    d = load(write(tmp_path, GOOD))
    assert set(d.blocks) == {"lead", "v0", "v1", "e1", "k1"}


# (mutation of GOOD, exception type, fragments the message must contain, where the line must point:
#  a marker string (its first line), or (marker, offset[, occurrence]))


def line_of(text: str, spec) -> int:
    marker, offset, nth = (spec, 0, 1) if isinstance(spec, str) else (tuple(spec) + (1,))[:3]
    hits = [i for i, ln in enumerate(text.splitlines(), 1) if marker in ln]
    return hits[nth - 1] + offset
CASES = {
    "toml syntax": (lambda s: s.replace('name = "v0"', 'name = "v0'), TopologyError, ["TOML syntax error"], 'name = "v0'),
    "unknown block type": (lambda s: s.replace('type = "LagVehicle"\n\n[[blocks]]\nname = "v1"',
                                               'type = "NoSuchVehicle"\n\n[[blocks]]\nname = "v1"'),
                           TopologyError, ["unknown block type 'NoSuchVehicle'", "'v0'"], 'type = "NoSuchVehicle"'),
    "unknown parameter": (lambda s: s.replace("tau = 0.1, x0", "tua = 0.1, x0"), TopologyError,
                          ["unknown parameter 'tua'", "'v1'"], "tua = 0.1"),
    "missing parameter": (lambda s: s.replace("params = { spacing = [5.0] }", ""), TopologyError,
                          ["missing parameter 'spacing'", "'e1'"], ('name = "e1"', -1)),
    "wrong value type": (lambda s: s.replace("tau = 0.1", 'tau = "slow"'), TopologyError,
                         ["'tau'", "must be a number", "'v1'"], 'tau = "slow"'),
    "non-finite number": (lambda s: s.replace("tau = 0.1", "tau = inf"), TopologyError, ["finite", "tau"], "tau = inf"),
    "duplicate block name": (lambda s: s.replace('name = "e1"', 'name = "v1"', 1), TopologyError,
                             ["duplicate block name 'v1'"], ('name = "v1"', -1, 2)),
    "unknown port": (lambda s: s.replace('to = "e1.own"', 'to = "e1.mine"'), TopologyError,
                     ["'mine'", "'e1'"], 'to = "e1.mine"'),
    "size mismatch": (lambda s: s.replace("spacing = [5.0]", "spacing = [5.0, 0.0]"), ConnectionError_,
                      ["mismatched sizes", "'ahead'", "'e1'"], 'to = "e1.ahead"'),
    "unit mismatch": (lambda s: s.replace('output_unit = "m/s2"', 'output_unit = "N"'), ConnectionError_,
                      ["mismatched units", "'accel'", "'v1'", "N"], 'to = "v1.accel"'),
    "input connected twice": (lambda s: s + '\n[[connections]]\nfrom = "v0.position"\nto = "e1.own"\n',
                              ConnectionError_, ["connected twice", "'own'", "'e1'"], ('to = "e1.own"', 0, 2)),
    "unconnected input": (lambda s: s.replace('[[connections]]\nfrom = "k1.y"\nto = "v1.accel"\n', ""),
                          TopologyError, ["input 'accel' (1, m/s2) of block 'v1' (LagVehicle) is not connected"], ('name = "v1"', -1)),
    "non-positive step": (lambda s: s.replace("sample_time = 0.01", "sample_time = 0.0"), TopologyError,
                          ["sample_time must be a positive number"], "sample_time"),
    "non-positive final time": (lambda s: s.replace("t_final = 5.0", "t_final = -1.0"), TopologyError,
                                ["t_final must be a positive number"], "t_final"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_input_message(tmp_path, case):
    mutate, exc, fragments, line = CASES[case]
    text = mutate(textwrap.dedent(GOOD))
    assert text != textwrap.dedent(GOOD), "the mutation must change the file"
    path = write(tmp_path, text)
    with pytest.raises(exc) as info:
        load(path)
    msg = str(info.value)
    assert msg.startswith(path), msg          # names the file
    for frag in fragments:
        assert frag in msg, msg
    want = line_of(text, line)
    assert info.value.line == want, msg
    assert f"{path}:{want}:" in msg


def test_algebraic_loop_is_listed_port_by_port(tmp_path):
    text = """
    [[blocks]]
    name = "a"
    type = "Gain"
    params = { k = 2.0 }
    [[blocks]]
    name = "b"
    type = "Sum"
    params = { weights = [1.0, 1.0] }
    [[blocks]]
    name = "c"
    type = "Constant"
    params = { value = 1.0 }
    [[connections]]
    from = "a.y"
    to = "b.u1"
    [[connections]]
    from = "b.y"
    to = "a.u"
    [[connections]]
    from = "c.y"
    to = "b.u2"
    """
    with pytest.raises(AlgebraicLoopError) as info:
        load(write(tmp_path, text))
    msg = str(info.value)
    assert "algebraic loop" in msg
    assert "a.y -> b.u1" in msg and "b.y -> a.u" in msg, msg


def test_unknown_override_key(tmp_path):
    with pytest.raises(TopologyError, match="no table or block named 'vehicel'"):
        load(os.path.join(os.path.dirname(__file__), "..", "topologies", "thesis", "ch2_predecessor.toml"),
             overrides={"vehicel.tau": 0.2})


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "meshflight.cli", *args], capture_output=True, text=True, cwd=cwd)


@pytest.mark.parametrize("case", ["unknown block type", "unit mismatch", "unconnected input"])
def test_cli_one_line_exit_2_nothing_written(tmp_path, case):
    mutate, _, fragments, _ = CASES[case]
    path = write(tmp_path, mutate(textwrap.dedent(GOOD)))
    log, plots = tmp_path / "run.mcap", tmp_path / "plots"
    out = _cli("run", path, "--log", str(log), "--plot", str(plots), "--json")
    assert out.returncode == 2
    lines = [ln for ln in out.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and fragments[0] in lines[0], out.stderr
    assert out.stdout == ""
    assert not log.exists() and not plots.exists()


def test_cli_bad_override_value_exit_2(tmp_path):
    out = _cli("run", os.path.join(os.path.dirname(__file__), "..", "topologies", "thesis", "ch2_predecessor.toml"),
               "--set", "vehicle.tau=[1,", "--json")
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1, out.stderr


def test_errors_are_one_family():
    for exc in (TopologyError, ConnectionError_, AlgebraicLoopError):
        assert issubclass(exc, MeshflightError)
