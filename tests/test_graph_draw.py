"""The graph drawn (issue 17, item 5): every shipped topology as an SVG with one label per block, one path
per connection, channels labelled with their loss model, formations laid out as a string or a mesh."""
from __future__ import annotations

import pathlib
import xml.etree.ElementTree as ET

import pytest

import meshflight as mf
from meshflight.cli import main
from meshflight.graph_draw import draw_graph, layout

ROOT = pathlib.Path(__file__).resolve().parents[1]
SHIPPED = sorted((ROOT / "topologies" / "thesis").glob("*.toml")) + sorted((ROOT / "topologies" / "examples").glob("*.toml"))
SVG = "{http://www.w3.org/2000/svg}"


def _by_id(root) -> dict:
    return {el.get("id"): el for el in root.iter() if el.get("id")}


@pytest.mark.parametrize("topo", SHIPPED, ids=lambda f: f.stem)
def test_every_shipped_topology_draws_as_svg(topo, tmp_path):
    d = mf.load(str(topo))
    out = draw_graph(d, str(tmp_path / "graph.svg"))
    ids = _by_id(ET.parse(out).getroot())          # parses: a well-formed SVG document
    blocks = {i[len("block:"):] for i in ids if i.startswith("block:") and ":label" not in i}
    assert blocks == set(d.blocks)                  # one box per block, no other
    for n in d.blocks:                              # one name label per block, as text (svg.fonttype none)
        label = ids[f"block:{n}:label0"]
        assert "".join(label.itertext()).strip() == n
    conns = [i for i in ids if i.startswith("conn:")]
    assert len(conns) == len(d.connections)         # one arrow per connection
    for (db, dp), (sb, sp) in d.connections.items():
        assert len(list(ids[f"conn:{sb}.{sp}->{db}.{dp}"].iter(SVG + "path"))) >= 1
    for c in d.channels:
        if c.type_name == "BernoulliChannel":       # the loss model with its own p
            text = "".join(ids[f"block:{c.name}:label2"].itertext())
            assert f"Bernoulli p={c.params['p']:g}" in text and c.params["policy"] in text


def test_a_string_is_drawn_left_to_right_and_a_mesh_on_its_grid():
    d = mf.load(mf.topologies.path("thesis/ch2_predecessor"))
    pos = layout(d)
    xs = [pos[f"v{i}"][0] for i in range(6)]        # the leader v0, then the followers in order
    assert xs == sorted(xs) and len(set(xs)) == 6
    assert len({pos[f"v{i}"][1] for i in range(6)}) == 1
    assert pos["k3"][0] == pos["v3"][0] and pos["e3"][0] == pos["v3"][0]   # a car's own blocks above it
    long = layout(mf.load(mf.topologies.path("thesis/ch2_predecessor"), overrides={"pattern.followers": 30}))
    # a long string wraps into rows of 12 vehicles: v12 starts the second row under v0, v24 the third
    assert long["v12"][0] == long["v0"][0] == long["v24"][0]
    assert long["v0"][1] > long["v12"][1] > long["v24"][1] and long["v11"][1] == long["v0"][1]
    m = mf.load(mf.topologies.path("thesis/ch6_uav_mesh_leader"))
    pos = layout(m)
    for r in (1, 2, 3):
        row = [pos[f"v_{r}_{c}"] for c in (1, 2, 3)]
        assert row[0][0] < row[1][0] < row[2][0] and len({y for _, y in row}) == 1
    for c in (1, 2, 3):
        col = [pos[f"v_{r}_{c}"] for r in (1, 2, 3)]
        assert col[0][1] > col[1][1] > col[2][1] and len({x for x, _ in col}) == 1
    top = max(y for _, y in pos.values())
    assert pos["leader_link"][1] == top             # the broadcast channel, shared by six followers, on top


def test_without_a_formation_the_layers_follow_the_signal_flow():
    d = mf.load(mf.topologies.path("thesis/ch5_second_order"))
    pos = layout(d)
    # d -> inputs -> plant -> sensor -> y -> ch: each a step to the right (no feedback on this chain)
    chain = ["d", "inputs", "plant", "sensor", "y", "ch"]
    xs = [pos[n][0] for n in chain]
    assert all(b > a for a, b in zip(xs, xs[1:])), xs


def test_check_draw_writes_png_and_refuses_other_suffixes(tmp_path, capsys):
    png = tmp_path / "g.png"
    assert main(["check", "examples/platoon_leader_lossy", "--draw", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"graph: {png}" in capsys.readouterr().out
    assert main(["check", "examples/platoon_leader_lossy", "--draw", str(tmp_path / "g.pdf")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and ".svg or .png" in err
    assert main(["check", "examples/platoon_leader_lossy", "--draw", str(tmp_path / "no" / "g.svg")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.png"]
