"""Issue 18 beyond the sample files: arguments, sizes, output paths and signals.

Each test names the class of the issue it keeps closed.  The contract
(docs/design.md, "CLI"): errors are one line on stderr and exit 2; the API
raises a MeshflightError subclass; a failed run writes nothing.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import meshflight as mf
from meshflight.cli import main
from meshflight.components.limits import limits, raised
from meshflight.errors import AnalysisError, SimulationError, TopologyError

ROOT = os.path.join(os.path.dirname(__file__), "..")
PRED = os.path.join(ROOT, "topologies", "thesis", "ch2_predecessor.toml")
LOSSY = os.path.join(ROOT, "topologies", "examples", "platoon_leader_lossy.toml")
GOOD = os.path.join(os.path.dirname(__file__), "resources", "bad_inputs", "good.toml")
DIVERGES = os.path.join(os.path.dirname(__file__), "resources", "bad_inputs", "F_runtime_divergence_partial_log.toml")


def one_line(capsys, rc, *fragments):
    out = capsys.readouterr()
    lines = [ln for ln in out.err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1, out.err
    assert lines[0].startswith("meshflight: error: ") and "Traceback" not in out.err
    for f in fragments:
        assert f in lines[0], lines[0]
    return lines[0]


# -- numbers on the command line (issue 18, "Numbers") -------------------------------------------------------
@pytest.mark.parametrize("argv, fragments", [
    (["run", PRED, "--seed", "-1"], ["--seed", "≥ 0"]),
    (["run", PRED, "--seed", "1.5"], ["--seed"]),
    (["run", PRED, "--t-final", "1e12"], ["max_steps"]),
    (["run", PRED, "--set", "sample_time=1e-300"], ["sample_time", "min_sample_time"]),
    (["run", PRED, "--set", "sample_time=1e-8"], ["max_steps"]),
    (["check", PRED, "--set", "pattern.followers=1000000000"], ["max_blocks"]),
    (["check", PRED, "--set", "pattern.followers=true"], ["followers"]),
    (["check", PRED, "--set", "vehicle.tau=" + "9" * 400], ["[vehicle] tau", "400 digits", "out of range"]),
    (["check", PRED, "--set", "controller.den=[0.05, false]"], ["booleans"]),
    (["check", LOSSY, "--set", "pattern.lambda=true"], ["lambda"]),
    (["check", PRED, "--set", "seed=7"], ["unknown key 'seed'"]),
    (["check", PRED, "--set", "pattern.folowers=3"], ["did you mean 'followers'"]),
    (["check", PRED, "--max-blocks", "0"], ["--max-blocks"]),
])
def test_cli_numbers_are_one_line_exit_2(capsys, argv, fragments):
    one_line(capsys, main(argv), *fragments)


def test_max_blocks_can_be_raised_on_purpose(capsys):
    # 20 001 followers of the predecessor pattern: refused under the default limit, accepted with --max-blocks
    argv = ["check", PRED, "--set", "pattern.followers=30", "--json"]
    with raised(max_blocks=50):
        assert main(argv) == 2
    one_line(capsys, 2, "max_blocks")
    assert main(argv + ["--max-blocks", "200"]) == 0
    capsys.readouterr()
    assert limits().max_blocks == 20_000      # --max-blocks holds for that command only


# -- the Python API (issue 18, "Python API") ---------------------------------------------------------------
@pytest.mark.parametrize("args, kwargs", [
    ((5,), {}), ((b"x.toml",), {}), ((PRED,), {"overrides": ["vehicle.tau=0.2"]}), ((PRED,), {"overrides": {1: 2}}),
    (("/dev/zero",), {}), ((os.path.dirname(PRED),), {}),
])
def test_load_rejects_bad_arguments(args, kwargs):
    with pytest.raises(TopologyError):
        mf.load(*args, **kwargs)


@pytest.mark.parametrize("kwargs", [
    {"t_final": "abc"}, {"t_final": 1j}, {"t_final": [1]}, {"t_final": True}, {"t_final": 10 ** 400},
    {"seed": 1.5}, {"seed": "x"}, {"seed": -1}, {"method": "rk4"}, {"t_final": 1e12},
])
def test_simulate_rejects_bad_arguments(kwargs):
    d = mf.load(PRED)
    kwargs = {"t_final": 1.0, **kwargs}
    with pytest.raises(SimulationError):
        mf.simulate(d, **kwargs)


@pytest.mark.parametrize("value", [5, -1, 0.7, float("nan")])
def test_theta_entries_must_be_modes(value):
    # a Bernoulli channel has the modes 0 (lost) and 1 (received): 5, -1, 0.7 and NaN are none of them
    d = mf.load(LOSSY)
    with pytest.raises(SimulationError, match="modes of this channel are the whole numbers 0 … 1"):
        mf.simulate(d, 1.0, theta={"ch": [value] * 11})


def test_linearize_op_names_real_blocks():
    d = mf.load(PRED)
    with pytest.raises(AnalysisError, match="did you mean 'v1'"):
        mf.linearize(d, op={"v11": ([0.0, 0.0, 0.0], [], [0.0])})
    with pytest.raises(AnalysisError, match="sizes"):
        mf.linearize(d, op={"v1": ([0.0], [], [0.0])})


def test_no_numpy_warning_before_a_tiny_leading_coefficient(recwarn):
    # den = [1e-200, 1e200]: normalizing by 1e-200 overflows (was "Factor is exactly singular" after
    # six RuntimeWarnings, interconnect.py)
    text = open(GOOD).read().replace("den = [0.05, 1.0]", "den = [1e-200, 1e200]")
    with pytest.raises(TopologyError, match="leading coefficient"):
        mf.load(text=text)
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]


# -- output paths (issue 18, "Output paths") ----------------------------------------------------------------
def test_output_paths_are_checked_before_any_work(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("")
    before = set(os.listdir(tmp_path))
    one_line(capsys, main(["run", GOOD, "--log", "."]), "is a directory")
    one_line(capsys, main(["run", GOOD, "--log", "afile/x.mcap"]), "is a file")
    one_line(capsys, main(["run", GOOD, "--plot", "afile"]), "existing file")
    one_line(capsys, main(["analyze", GOOD, "--report", "afile"]), "existing file")
    one_line(capsys, main(["synthesize", GOOD, "-o", "."]), "is a folder")
    one_line(capsys, main(["export-fmu", GOOD, "v1", "-o", "."]), "is a folder")
    one_line(capsys, main(["export-ssp", GOOD, "-o", "."]), "is a folder")
    one_line(capsys, main(["export-ssp", GOOD, "-o", "afile/x.ssp"]), "existing file")
    assert set(os.listdir(tmp_path)) == before


def test_a_diverging_run_leaves_no_log(tmp_path, capsys):
    # tau = 1e-300: the state blows up in the first step; the log used to stay behind with one step in it
    log = tmp_path / "run.mcap"
    one_line(capsys, main(["run", DIVERGES, "--log", str(log)]), "non-finite")
    assert os.listdir(tmp_path) == []
    with pytest.raises(SimulationError):
        mf.simulate(mf.load(DIVERGES), log=str(log))
    assert os.listdir(tmp_path) == []


def test_a_successful_run_moves_its_log_into_place(tmp_path):
    log = tmp_path / "run.mcap"
    r = mf.simulate(mf.load(GOOD), 0.5, log=str(log))
    assert sorted(os.listdir(tmp_path)) == ["run.mcap"]
    np.testing.assert_array_equal(mf.read_log(str(log))["v1.position"], r["v1.position"])


# -- signals (issue 18, "Signals") ---------------------------------------------------------------------------
@pytest.mark.parametrize("signame", ["SIGTERM", "SIGHUP", "SIGINT"])
def test_a_signalled_run_finalizes_its_log(tmp_path, signame):
    from mcap.reader import make_reader
    log = tmp_path / "run.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "meshflight.cli", "run", PRED, "--set", "sample_time=0.001",
                             "--t-final", "3000", "--log", str(log)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    partial = tmp_path / "run.mcap.partial"
    t0 = time.time()
    while (not partial.exists() or partial.stat().st_size < 100_000) and time.time() - t0 < 60:
        time.sleep(0.05)
    proc.send_signal(getattr(signal, signame))
    _, err = proc.communicate(timeout=60)
    sig = getattr(signal, signame)
    assert proc.returncode == (130 if signame == "SIGINT" else 128 + sig), err
    # one line besides the progress lines of a long run (core/progress.py: stamped, every ≤ 5 s when piped)
    assert len([ln for ln in err.strip().splitlines() if not ln.startswith("[meshflight ")]) == 1, err
    assert sorted(os.listdir(tmp_path)) == ["run.mcap"]
    with open(log, "rb") as fh:   # mcap's own indexed reader needs the footer and summary
        summary = make_reader(fh).get_summary()
    assert summary is not None and summary.statistics.message_count > 0


def test_every_limit_is_documented_with_its_default():
    # docs/topology.md, "Limits", must list each bound of meshflight.components.limits.Limits with its default
    from dataclasses import fields
    from meshflight.components.limits import Limits
    doc = open(os.path.join(ROOT, "docs", "topology.md"), encoding="utf-8").read()
    for f in fields(Limits):
        assert f"| `{f.name}` | {getattr(Limits(), f.name):g} |" in doc or \
            f"| `{f.name}` | {getattr(Limits(), f.name)} |" in doc, f.name


# -- unknown keys and stray tables (issue 18, "Strict schema") ------------------------------------------------
@pytest.mark.parametrize("append, fragments", [
    ('\n[analysis]\ninputs = "lead.y"\n', ["[analysis] inputs must be an array"]),
    ('\n[analysis]\ninputs = ["lead.y"]\noutputs = [{ signal = "e1.e", wieght = 2 }]\n', ["signal"]),
    ('\n[analysis]\noutputs = [{ signal = "e1.e", weight = "x" }]\n', ["weight of 'e1.e'"]),
    ('\n[analysis]\nimputs = ["lead.y"]\n', ["did you mean 'inputs'"]),
    ('\n[analysis]\npropagation_model = "fast"\n', ["propagation_model"]),
    ('\n[vehicle]\ntau = 0.2\n', ["[vehicle] is only read by a [pattern]"]),
    ('\n[disturbance]\nx = 1\n', ["unknown key 'disturbance'"]),
    ('\n[formation]\nkind = "string"\nfollowers = [{ name = "v1", spacing_error = "e1.e", control = "k9.y" }]\n',
     ["control 'k9.y' is not an output port"]),
    ('\n[synthesis]\ncontrols = "v1.accel"\n', ["[synthesis] controls"]),
])
def test_explicit_file_strictness(tmp_path, append, fragments):
    path = tmp_path / "topo.toml"
    path.write_text(open(GOOD).read() + append)
    with pytest.raises(TopologyError) as info:
        mf.load(str(path))
    msg = str(info.value)
    assert msg.startswith(str(path)), msg
    for f in fragments:
        assert f in msg, msg


@pytest.mark.parametrize("weight", ["x", [1, 2], True, float("nan")])
def test_linearize_weights_are_numbers(weight):
    # e1.e has one entry: a weight is one finite number (or a list of one); issue 18, "linearize with a string weight"
    d = mf.load(PRED)
    with pytest.raises(AnalysisError, match="weight of output 'e1.e'"):
        mf.linearize(d, outputs=[{"signal": "e1.e", "weight": weight}])


@pytest.mark.parametrize("value, fragment", [
    ("9" * 5000, "out of range"), ("[" * 3000 + "]" * 3000, "nested too deeply"),
    ("[" * 30 + "]" * 30, "nested more than 12 levels"), ("[1,", "cannot read override value"),
])
def test_set_values_are_bounded(capsys, value, fragment):
    # --set goes through the same strictness as the file: digits, nesting (issue 18, "Numbers", "deep nesting")
    one_line(capsys, main(["check", PRED, "--set", f"vehicle.tau={value}"]), "--set vehicle.tau", fragment)


# -- hangs (issue 18, "Hangs") -------------------------------------------------------------------------------
@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs a FIFO")
def test_a_fifo_is_refused_without_blocking(tmp_path, capsys):
    fifo = tmp_path / "topo.toml"
    os.mkfifo(fifo)
    t0 = time.perf_counter()
    one_line(capsys, main(["check", str(fifo)]), "not a regular file")
    assert time.perf_counter() - t0 < 5.0


def test_a_huge_file_is_refused_before_parsing(tmp_path, capsys):
    # tomllib needs ~25 s per 10 MB of dense arrays (issue 18); a file over max_file_bytes is not parsed at all
    big = tmp_path / "big.toml"
    big.write_text(open(GOOD).read() + "\n# " + "x" * limits().max_file_bytes + "\n")
    t0 = time.perf_counter()
    one_line(capsys, main(["check", str(big)]), "max_file_bytes")
    assert time.perf_counter() - t0 < 5.0
    with raised(max_file_bytes=2 * limits().max_file_bytes):
        assert main(["check", str(big), "--json"]) == 0
    capsys.readouterr()


def test_billion_laughs_ssd_is_one_line(tmp_path, capsys):
    # nine levels of ten-fold entity expansion (10^9 "lol"s) in the component name of the XXE sample:
    # refused before any parsing (no DTD allowed, fmus/archive.py): one line with the file and line
    xxe = os.path.join(os.path.dirname(__file__), "resources", "bad_inputs", "xxe.ssd")
    lol = ('<!DOCTYPE x [<!ENTITY a "lollollollollollollollollollol">'
           + "".join(f'<!ENTITY {chr(98 + i)} "' + f"&{chr(97 + i)};" * 10 + '">' for i in range(9)) + "]>")
    text = open(xxe).read().replace('<!DOCTYPE x [<!ENTITY e SYSTEM "file:///etc/hostname">]>', lol)
    path = tmp_path / "laughs.ssd"
    path.write_text(text.replace('name="&e;"', 'name="&j;"'))
    t0 = time.perf_counter()
    one_line(capsys, main(["check", str(path)]), f"{path}:2:", "a DTD or entity declaration")
    assert time.perf_counter() - t0 < 10.0
