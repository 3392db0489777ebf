"""The built wheel holds every subpackage and the shipped topology files."""
from __future__ import annotations

import pathlib
import subprocess
import sys
import zipfile

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
SUBPACKAGES = ["meshflight", "meshflight/components", "meshflight/topologies", "meshflight/solvers",
               "meshflight/fmus"]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                    "-w", str(out), str(ROOT)], check=True, capture_output=True)
    wheels = list(out.glob("meshflight-*.whl"))
    assert len(wheels) == 1
    return zipfile.ZipFile(wheels[0])


def test_wheel_contains_every_subpackage(wheel):
    names = set(wheel.namelist())
    for pkg in SUBPACKAGES:
        assert f"{pkg}/__init__.py" in names, pkg
    # each source module of the repository's folders is in the wheel under its package
    for folder, pkg in (("core", "meshflight"), ("components", "meshflight/components"),
                        ("solvers", "meshflight/solvers"), ("topologies", "meshflight/topologies"),
                        ("fmus", "meshflight/fmus")):
        for py in (ROOT / folder).glob("*.py"):
            assert f"{pkg}/{py.name}" in names, f"{folder}/{py.name}"


def test_wheel_contains_the_topology_files(wheel):
    names = set(wheel.namelist())
    shipped = sorted((ROOT / "topologies").rglob("*.toml"))
    assert shipped, "the repository ships topology files"
    for f in shipped:
        rel = f.relative_to(ROOT / "topologies").as_posix()
        assert f"meshflight/topologies/{rel}" in names, rel


def test_wheel_declares_the_console_script(wheel):
    ep = next(n for n in wheel.namelist() if n.endswith("entry_points.txt"))
    assert "meshflight = meshflight.cli:main" in wheel.read(ep).decode()


def test_topology_reference_lists_every_block_type():
    # docs/topology.md's block reference is generated from the registry: regenerate with
    # `python -m meshflight.docgen` when a block or parameter changes
    from meshflight.docgen import BEGIN, END, blocks_markdown
    text = (ROOT / "docs" / "topology.md").read_text(encoding="utf-8")
    section = text[text.index(BEGIN) + len(BEGIN):text.index(END)].strip()
    assert section == blocks_markdown().strip()
