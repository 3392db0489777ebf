"""``meshflight reproduce`` writes only where the user says (issue 17, item 3).

Run from an empty folder: ``--json`` leaves it empty and gives numeric
fields beside each sentence; ``--out DIR`` puts the table and its figures in
DIR and nothing elsewhere; ``--docs`` is refused with ``--json``.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest


def _cli(cwd, *args):
    env = dict(os.environ, MESHFLIGHT_PROGRESS="0")
    env.pop("MESHFLIGHT_FIGURES", None)
    return subprocess.run([sys.executable, "-m", "meshflight.cli", "reproduce", *args], capture_output=True,
                          text=True, cwd=cwd, env=env, timeout=300)


def _tree(root):
    return sorted(os.path.relpath(os.path.join(d, f), root) for d, _, fs in os.walk(root) for f in fs)


def test_json_writes_no_file_and_has_numbers(tmp_path):
    p = _cli(tmp_path, "--json", "--only", "2.1", "4.1", "4.2")   # 4.2 draws a figure: it must not land here
    assert p.returncode == 0, p.stderr
    assert _tree(tmp_path) == []
    rows = {r["id"]: r for r in json.loads(p.stdout)}
    r = rows["2.1"]
    assert r["meshflight"].startswith("1.210") and r["ok"] is True
    assert [v["unit"] for v in r["values"]] == ["", "rad/s", ""]
    assert [v["thesis"] for v in r["values"]] == [1.21, 0.93, 0.50]          # the thesis column, as printed
    assert [v["tolerance_rel"] for v in r["values"]] == [0.01, 0.03, 0.01]    # "1 % on norms, 3 % on frequencies"
    # independent: ‖T‖∞ of T = KG/(1+KG), G = 1/(s²(0.1s+1)), K = (2s+1)/(0.05s+1) (thesis Eq 2.9, Fig 2.4)
    w = np.logspace(-2, 2, 20001)
    s = 1j * w
    L = (2 * s + 1) / (0.05 * s + 1) / (s ** 2 * (0.1 * s + 1))
    T = np.abs(L / (1 + L))
    assert r["value"] == pytest.approx(T.max(), abs=5e-4)                     # printed to 3 decimals
    assert r["values"][1]["value"] == pytest.approx(w[T.argmax()], abs=5e-3)
    assert r["thesis_value"] == 1.21 and r["unit"] == "" and r["tolerance_rel"] == 0.01
    v = rows["4.2"]["values"][0]                     # the target's own full-precision number
    assert v["source"] == "compute" and v["thesis"] == 1 / 16 and abs(v["value"] - 1 / 16) <= 0.01 / 16
    assert rows["4.2"]["value"] == v["value"] != float(rows["4.2"]["meshflight"].split()[0])   # not the rounded text
    assert rows["4.1"]["values"] == [] and rows["4.1"]["value"] is None        # thesis "theorem": no numbers, no guess


def test_out_dir_gets_the_table_and_figures_and_nothing_else(tmp_path):
    p = _cli(tmp_path, "--only", "4.2", "--out", "res")
    assert p.returncode == 0, p.stderr
    assert _tree(tmp_path) == ["res/figures/ch4_counterexample.png", "res/reproduction.md"]
    text = (tmp_path / "res" / "reproduction.md").read_text()
    assert "| 4.2 |" in text and "![ch4_counterexample](figures/ch4_counterexample.png)" in text
    assert f"wrote {tmp_path / 'res' / 'reproduction.md'}" in p.stdout
    assert ".staging" not in p.stdout + p.stderr


def test_docs_is_not_combined_with_json(tmp_path):
    p = _cli(tmp_path, "--docs", "--json")
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "--docs" in p.stderr
    assert _tree(tmp_path) == []


def test_an_unwritable_out_is_refused_before_any_work(tmp_path):
    (tmp_path / "afile").write_text("x")
    p = _cli(tmp_path, "--out", "afile/sub")                   # a folder under a file: refused at once
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "afile" in p.stderr
    assert "reproduce [1/" not in p.stderr and _tree(tmp_path) == ["afile"]


def test_table_lists_only_the_figures_this_run_drew(tmp_path):
    # docs/figures also holds docs/nonlinear.md's figures: the reproduction table must not link them
    import os
    import time
    from meshflight.reproduce import _write
    figs = tmp_path / "figures"
    figs.mkdir()
    (figs / "other_page.png").write_bytes(b"old")
    old = time.time() - 3600
    os.utime(figs / "other_page.png", (old, old))
    started = time.time()
    (figs / "fig_2_5.png").write_bytes(b"new")
    _write(str(tmp_path / "reproduction.md"), [], str(figs), started)
    text = (tmp_path / "reproduction.md").read_text()
    assert "fig_2_5.png" in text and "other_page.png" not in text
