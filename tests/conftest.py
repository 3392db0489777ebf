"""Shared pytest set-up: the ``slow`` marker and common fixtures."""
from __future__ import annotations

import os
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
TOPOLOGIES = ROOT / "topologies"


def pytest_addoption(parser):
    parser.addoption("--runslow", action="store_true", default=False,
                     help="also run tests marked slow")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--runslow") or os.environ.get("MESHFLIGHT_SLOW") == "1":
        return
    skip = pytest.mark.skip(reason="slow: run with --runslow or MESHFLIGHT_SLOW=1")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


@pytest.fixture
def topo():
    """Path of a shipped topology file, relative to topologies/."""
    def _path(rel: str) -> pathlib.Path:
        return TOPOLOGIES / rel
    return _path
