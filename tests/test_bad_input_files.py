"""Regression cases of issue 18: every file in tests/resources/bad_inputs gives one error line and exit 2.

The files are the sample the issue's fuzzer found (copied from the shared
reference set, whose README says what each should give: "meshflight check FILE
(and run where it gets that far) prints one line on stderr and exits with
status 2, writing nothing").  The fragments below are what that line must say:
the file, the line where there is one, the block, and the fault.
"""
from __future__ import annotations

import os
import shutil

import pytest

from meshflight.cli import main

HERE = os.path.join(os.path.dirname(__file__), "resources", "bad_inputs")

# file -> (command, fragments of the one error line); ":N:" is the line the message must point at
CASES = {
    "A1_blocks_not_tables.toml": ("check", ["block #1 must be a table", "got an integer"]),
    "A1_connections_not_tables.toml": ("check", [":1:", "connections must be an array of tables", "boolean"]),
    "A2_pattern_kind_list.toml": ("check", [":2:", "[pattern] kind must be a string"]),
    "A2_type_is_list.toml": ("check", [":11:", "block 'v0'", "type must be a string"]),
    "A3_analysis_scalar.toml": ("check", [":1:", "[analysis] must be a table"]),
    "A3_formation_followers_int.toml": ("check", [":47:", "[formation] followers", "got an integer"]),
    "A4_5000_digit_int.toml": ("check", [":16:", "out of range"]),
    "A4_huge_int_param.toml": ("check", [":16:", "parameter 'tau' of block 'v1'", "401 digits", "out of range"]),
    "A4_huge_int_sample_time.toml": ("check", [":1:", "sample_time", "out of range"]),
    "A5_mjlscontroller_x0_len.toml": ("check", ["block 'mc'", "has 2 entries, need 1"]),
    "A6_lambda_string.toml": ("check", [":19:", "[pattern] lambda must be a number in [0, 1]", "'x'"]),
    "A7_deep_nesting.toml": ("check", ["nested too deeply", "max_depth"]),
    "B10_den_denormal.toml": ("check", [":26:", "parameter 'den'[0] of block 'k1'", "subnormal"]),
    "B13_formation_follower_incomplete.toml": ("run", [":47:", "follower #1 needs 'spacing_error'"]),
    "C18_delay_steps_huge_hang.toml": ("check", [":50:", "parameter 'steps' of block 'dc'", "exceeds the limit"]),
    "C18_followers_1e9_hang.toml": ("check", [":9:", "followers = 1000000000", "max_blocks"]),
    "D19_bool_in_vector.toml": ("check", [":26:", "parameter 'den' of block 'k1'", "booleans"]),
    "D20_seed_key_ignored.toml": ("check", [":14:", "unknown key 'seed'", "--seed"]),
    "D21_unknown_connection_key.toml": ("check", [":31:", "connection #1", "unknown key 'gain'"]),
    "F_runtime_divergence_partial_log.toml": ("run", ["non-finite", "t = "]),
    "fmu_bad_meshflight_json.toml": ("check", [":13:", "block 'v1'", "cannot load the FMU"]),
    "fmu_illegal_zip_entry.toml": ("check", [":10:", "block 'v1'", "illegal entry '/pwn_abs.txt'"]),
    "xxe.ssd": ("check", [":2:", "a DTD or entity declaration"]),   # refused before parsing (fmus/archive.py)
}
XFAIL: dict[str, str] = {}
NOT_BAD = {"good.toml", "B17_zero_state_mjls_analyze.toml", "README.md"}


def test_every_file_has_a_case():
    files = {f for f in os.listdir(HERE) if f.endswith((".toml", ".ssd"))}
    assert files - NOT_BAD == set(CASES)


@pytest.fixture
def workdir(tmp_path):
    """A copy of the bad inputs (FMU archives beside their topologies) in a fresh folder."""
    for f in os.listdir(HERE):
        shutil.copy(os.path.join(HERE, f), tmp_path / f)
    return tmp_path


def _one_line(capsys, rc):
    out = capsys.readouterr()
    lines = [ln for ln in out.err.splitlines() if ln.strip()]
    assert rc == 2, out.err
    assert len(lines) == 1, out.err
    assert "Traceback" not in out.err and "internal error" not in out.err
    assert lines[0].startswith("meshflight: error: ")
    return lines[0], out.out


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.xfail(reason=XFAIL[n], strict=False))
                                  if n in XFAIL else n for n in sorted(CASES)])
def test_bad_file_gives_one_line_exit_2_and_writes_nothing(workdir, capsys, name, monkeypatch):
    monkeypatch.chdir(workdir)
    before = set(os.listdir(workdir))
    command, fragments = CASES[name]
    rc = main([command, name] + (["--log", "out.mcap", "--plot", "plots"] if command == "run" else []))
    line, stdout = _one_line(capsys, rc)
    assert name in line, line                         # names the file
    for frag in fragments:
        assert frag in line, line
    assert stdout == ""
    assert set(os.listdir(workdir)) == before        # no log, no .partial, no plots, no staging folder


@pytest.mark.parametrize("name", sorted(n for n in CASES if n.endswith(".toml") and CASES[n][0] == "check"
                                        and n not in XFAIL))
def test_run_of_a_bad_file_writes_nothing(workdir, capsys, name, monkeypatch):
    monkeypatch.chdir(workdir)
    before = set(os.listdir(workdir))
    rc = main(["run", name, "--log", "out.mcap", "--plot", "plots", "--json"])
    _one_line(capsys, rc)
    assert set(os.listdir(workdir)) == before


def test_zero_state_lossy_diagram_is_analyzed(capsys):
    # B17 once raised ValueError in sms; a static loop is a valid MJLS: with policy "zero" the output is
    # y = θ·k·1 with k = 2 and P(θ = 1) = 1 - p (BernoulliChannel, Eq 4.1), so E[y²] = 4(1 - p) and the
    # normalized gain is sqrt(1 - p): sqrt(0.7) = 0.83666 at the file's p = 0.3.
    rc = main(["analyze", os.path.join(HERE, "B17_zero_state_mjls_analyze.toml"), "--json"])
    out = capsys.readouterr()
    assert rc == 0, out.err
    assert out.err.strip() == ""
    assert "0.83666" in out.out or "0.8366600265" in out.out


def test_good_file_checks(capsys):
    assert main(["check", os.path.join(HERE, "good.toml")]) == 0
    assert capsys.readouterr().out.strip().endswith("ok")
