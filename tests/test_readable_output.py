"""Readable output (issue 17, item 4): text analyze as aligned tables with units, channel statistics in
text run, run --plot panels with names and units and constant signals listed, not drawn."""
from __future__ import annotations

import itertools
import json
import re

import numpy as np
import pytest

import meshflight as mf
from meshflight.analysis import _width
from meshflight.cli import main
from meshflight.quantities import QUANTITIES, UNKNOWN

TOPOS = ["thesis/ch2_predecessor", "thesis/ch3_mesh_predecessor", "thesis/ch2_bidirectional",
         "examples/platoon_leader_lossy"]
UNITS = {"—", "rad/s", "s", "ft"}


@pytest.mark.parametrize("topo", TOPOS)
def test_text_analyze_is_a_table_with_units_not_a_dict(topo, capsys):
    assert main(["analyze", topo, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert main(["analyze", topo]) == 0
    text = capsys.readouterr().out
    assert "{" not in text and "}" not in text and "None" not in text and "nan" not in text.lower()
    lines = text.splitlines()
    if "propagation" in doc:
        head = next(i for i, l in enumerate(lines) if l.strip().startswith("quantity"))
        unit_col = lines[head].index("unit")
        rows = list(itertools.takewhile(lambda l: l.startswith("  ") and not l.startswith("  note:"),
                                        lines[head + 1:]))
        keys = [k for k in doc["propagation"] if k not in ("kind", "pattern", "note", "disturbance_to_error")
                and not (k == "uniform_bound" and doc["propagation"][k] is None)]
        assert len(rows) == len(keys)
        for k in doc["propagation"]:                 # every JSON quantity has a label and a unit
            if k != "disturbance_to_error":
                assert QUANTITIES.get(k, ("", UNKNOWN, ""))[1] != UNKNOWN, k
        for k, line in zip(keys, rows):
            label, unit, _ = QUANTITIES[k]
            assert line.startswith("  " + label)
            # aligned: the unit sits in the unit column (display width, σ̄ has a combining bar)
            prefix = line[:line.index("  " + unit + "  ", len(label)) + 2]
            assert _width(prefix) == unit_col, line
            assert unit in UNITS
            v = doc["propagation"][k]
            if isinstance(v, float):                 # the value printed is the JSON value at 4 digits
                assert f" {v:.4g} " in line
    if "mjls" in doc:
        row = next(l for l in lines if re.match(r"\s+0\.200\s", l))
        h = doc["mjls"]["hinf"][0]
        assert f"{h['gamma']:.5g}" in row and h["status"] in row


def test_text_run_shows_channel_statistics(capsys):
    assert main(["run", "examples/platoon_leader_lossy", "--json"]) == 0
    ch = json.loads(capsys.readouterr().out)["channels"]["ch"]
    assert main(["run", "examples/platoon_leader_lossy"]) == 0
    line = next(l for l in capsys.readouterr().out.splitlines() if l.strip().startswith("channel ch"))
    m = re.search(r"\(Bernoulli p=0\.2, hold\): (\d+) packets sent, (\d+) received, (\d+) lost "
                  r"\(loss rate ([\d.]+)\), longest loss burst (\d+)", line)
    sent, rx, lost, rate = int(m[1]), int(m[2]), int(m[3]), float(m[4])
    assert (sent, rx) == (ch["steps"], ch["received"]) and lost == sent - rx
    # Bernoulli law: the loss rate of 401 draws at p = 0.2 lies within 3 standard deviations (0.06)
    assert abs(rate - 0.2) < 3 * np.sqrt(0.2 * 0.8 / sent)
    assert abs(rate - lost / sent) < 5e-4


def test_channel_statistics_of_a_prescribed_sequence():
    from meshflight.run_summary import channel_statistics
    d = mf.load(mf.topologies.path("examples/platoon_leader_lossy"))
    theta = np.ones(11, dtype=int)
    theta[[2, 3, 4, 7]] = 0                         # 4 losses, the longest burst 3 (steps 2-4)
    r = mf.simulate(d, 1.0, theta={"ch": theta})
    s = channel_statistics(d, r)[0]
    assert (s["sent"], s["received"], s["lost"], s["longest_burst"]) == (11, 7, 4, 3)
    assert s["loss_rate"] == pytest.approx(4 / 11)


def test_run_plot_labels_moving_signals_and_lists_constant_ones(tmp_path):
    from meshflight.plots import plot_run, split_flat
    d = mf.load(mf.topologies.path("thesis/ch5_second_order"),
                overrides={"d.value": 1.0, "d.direction": [1.0, 0.5], "plant.A": [[0.5, 0.1], [0.0, 0.8]]})
    r = mf.simulate(d, 10.0)
    moving, flat = split_flat(r)
    assert [n for n, _ in moving] == ["plant.y", "sensor.y", "y.y", "ch.y"]
    flat = {n: v for n, v, _ in flat}
    # the Constant block d gives value × direction = [1, 0.5]; nothing drives n or the open control slot
    assert flat["d.y[0]"] == 1.0 and flat["d.y[1]"] == 0.5 and flat["n.y"] == 0.0 and flat["control.y"] == 0.0
    # plant x(k+1) = A x + 0.1 d from rest: x(1) = [0.1, 0.05] (B's first two columns are 0.1 I)
    assert np.allclose(r["plant.y"][1], [0.1, 0.05])
    paths = plot_run(r, str(tmp_path))
    assert [p.rsplit("/", 1)[1] for p in paths] == ["signals.png"]
