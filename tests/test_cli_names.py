"""Shipped topologies by name (issue 17, item 2): `meshflight topologies`, TOPO as a bundled name, `init`."""
from __future__ import annotations

import json
import os
import pathlib
import shutil
import subprocess
import sys
import tomllib

import pytest

from meshflight.cli import main

ROOT = pathlib.Path(__file__).resolve().parents[1]
SHIPPED = sorted((ROOT / "topologies" / "thesis").glob("*.toml")) + sorted((ROOT / "topologies" / "examples").glob("*.toml"))
EXE = pathlib.Path(sys.executable).with_name("meshflight")


def _name(f: pathlib.Path) -> str:
    return f"{f.parent.name}/{f.stem}"


def test_topologies_lists_every_shipped_file_with_its_description(capsys):
    assert main(["topologies", "--json"]) == 0
    listed = {r["name"]: r["description"] for r in json.loads(capsys.readouterr().out)}
    assert set(listed) == {_name(f) for f in SHIPPED}          # source: the files in the repository
    for f in SHIPPED:
        doc = tomllib.loads(f.read_text(encoding="utf-8"))
        first_comment = next(l for l in f.read_text(encoding="utf-8").splitlines() if l.startswith("#"))
        expected = doc.get("description") or first_comment.lstrip("#").strip()
        assert listed[_name(f)] == expected, f.name
    assert main(["topologies"]) == 0
    text = capsys.readouterr().out
    for f in SHIPPED:
        assert any(line.startswith(_name(f) + " ") for line in text.splitlines()), f.name


def test_check_by_name_from_an_empty_folder(tmp_path):
    # the console script from a folder with no topologies in it (the editable install; the wheel was tried by hand)
    for spelling in ("thesis/ch2_predecessor", "thesis/ch2_predecessor.toml", "topologies/thesis/ch2_predecessor.toml"):
        r = subprocess.run([str(EXE), "check", spelling], cwd=tmp_path, capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        # 6 vehicles, the lead input, 5 spacing errors and 5 controllers: 17 blocks (the predecessor pattern)
        assert "diagram 'ch2_predecessor': 17 blocks" in r.stdout
        assert r.stdout.rstrip().endswith("ok")
    assert list(tmp_path.iterdir()) == []                       # nothing written


def test_an_existing_path_wins_over_the_bundled_name(tmp_path, monkeypatch, capsys):
    (tmp_path / "thesis").mkdir()
    src = (ROOT / "topologies" / "thesis" / "ch2_predecessor.toml").read_text(encoding="utf-8")
    (tmp_path / "thesis" / "ch2_predecessor.toml").write_text(src.replace('name = "ch2_predecessor"',
                                                                          'name = "mine"'), encoding="utf-8")
    monkeypatch.chdir(tmp_path)
    assert main(["check", "thesis/ch2_predecessor.toml"]) == 0
    assert "diagram 'mine'" in capsys.readouterr().out
    assert main(["check", "thesis/ch2_predecessor"]) == 0      # no such file here: the bundled one
    assert "diagram 'ch2_predecessor'" in capsys.readouterr().out
    assert main(["check", "ch2_predecessor_k2"]) == 0           # a bare name only thesis/ holds
    assert "diagram 'ch2_predecessor_k2'" in capsys.readouterr().out


@pytest.mark.parametrize("typo, nearest", [("thesis/ch2_predecesor", "thesis/ch2_predecessor"),
                                           ("thesis/ch6_uav_mesh_leadr.toml", "thesis/ch6_uav_mesh_leader"),
                                           ("ch3_mesh_predecessr", "thesis/ch3_mesh_predecessor")])
def test_an_unknown_name_is_one_line_with_the_nearest_names(typo, nearest, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["check", typo]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"meshflight: error: {typo}: ")
    assert nearest in err.split("nearest shipped topologies:")[1]


def test_every_topology_command_takes_a_bundled_name(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    path = str(ROOT / "topologies" / "thesis" / "ch2_predecessor.toml")
    assert main(["analyze", path, "--json"]) == 0
    by_path = json.loads(capsys.readouterr().out)
    assert main(["analyze", "thesis/ch2_predecessor", "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == by_path      # the same file, the same numbers
    assert main(["run", "examples/platoon_leader_lossy", "--t-final", "0.5", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["steps"] == 5    # sample_time 0.1 s of the example
    assert main(["export-ssp", "thesis/ch2_predecessor", "-o", "p.ssp"]) == 0
    assert (tmp_path / "p.ssp").stat().st_size > 0


def test_init_copies_a_shipped_topology_and_never_overwrites(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["init", "follow", "--from", "thesis/ch2_predecessor"]) == 0
    out = tmp_path / "follow.toml"
    src = (ROOT / "topologies" / "thesis" / "ch2_predecessor.toml").read_text(encoding="utf-8")
    copy = out.read_text(encoding="utf-8")
    assert copy == src.replace('name = "ch2_predecessor"', 'name = "follow"', 1)   # comments kept, name changed
    capsys.readouterr()
    assert main(["check", "follow.toml"]) == 0
    assert "diagram 'follow': 17 blocks" in capsys.readouterr().out
    out.write_text(copy + "# my edit\n", encoding="utf-8")
    assert main(["init", "follow", "--from", "thesis/ch2_predecessor_k2"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "never overwrites" in err
    assert out.read_text(encoding="utf-8").endswith("# my edit\n")     # untouched
    assert main(["init", "other", "--from", "thesis/nope"]) == 2
    assert "nearest shipped topologies" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["follow.toml"]
