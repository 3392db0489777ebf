"""Reports checked as a person reads them (issue 17, item 7, the HTML half): every referenced image and
download exists, every quantity row has a unit, matrices are matrices and the downloads hold them."""
from __future__ import annotations

import json
import pathlib
from html.parser import HTMLParser

import numpy as np
import pytest

from meshflight.cli import main
from meshflight.quantities import UNKNOWN


class _Report(HTMLParser):
    """Images, links and tables (rows of cell texts; nested matrix tables kept apart) of a report."""

    def __init__(self):
        super().__init__()
        self.images, self.links, self.tables, self._stack, self._cell = [], [], [], [], None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            self.images.append(a["src"])
        elif tag == "a" and not a.get("href", "#").startswith("#"):
            self.links.append(a["href"])
        elif tag == "table":
            t = {"class": a.get("class", ""), "rows": []}
            self.tables.append(t)
            self._stack.append(t)
        elif tag == "tr" and self._stack:
            self._stack[-1]["rows"].append([])
        elif tag in ("td", "th") and self._stack:
            self._stack[-1]["rows"][-1].append("")

    def handle_endtag(self, tag):
        if tag == "table":
            self._stack.pop()

    def handle_data(self, data):
        if self._stack and self._stack[-1]["rows"] and self._stack[-1]["rows"][-1]:
            self._stack[-1]["rows"][-1][-1] += data


def _check(outdir: pathlib.Path) -> _Report:
    rep = _Report()
    rep.feed((outdir / "report.html").read_text(encoding="utf-8"))
    assert rep.images, "a report without a figure"
    for f in rep.images + rep.links:                # nothing referenced is missing
        assert (outdir / f).is_file(), f
    assert "graph.png" in rep.images                # the diagram is drawn in every report
    quantities = [t for t in rep.tables if t["class"] == "quantities"]
    for t in quantities:
        assert t["rows"][0] == ["quantity", "value", "unit", "meaning"]
        for row in t["rows"][1:]:
            assert len(row) == 4 and row[2].strip() and row[2] != UNKNOWN, row
            assert "None" not in row[1]
    return rep


def test_propagation_report(tmp_path, capsys):
    out = tmp_path / "prop"
    assert main(["analyze", "thesis/ch2_predecessor", "--report", str(out)]) == 0
    rep = _check(out)
    rows = {r[0]: r for t in rep.tables if t["class"] == "quantities" for r in t["rows"][1:]}
    doc = json.loads((out / "report.json").read_text())
    # the label and unit of sigma_peak and of its frequency, the value as report.json holds it
    assert rows["peak σ̄(T(jω)) = ‖T‖∞"][1] == f"{doc['propagation']['numbers']['sigma_peak']:.4g}"
    assert rows["ω at the σ̄ peak"][2] == "rad/s"


def test_packet_loss_report(tmp_path, capsys):
    out = tmp_path / "mjls"
    assert main(["analyze", "examples/platoon_leader_lossy", "--loss", "0:0.4:2", "--report", str(out)]) == 0
    rep = _check(out)
    assert "mjls_loss_sweep.png" in rep.images


def test_synthesis_report_shows_and_offers_the_controller(tmp_path, capsys):
    out = tmp_path / "syn"
    assert main(["synthesize", "thesis/ch5_second_order", "--loss", "0:0.06:2", "--report", str(out)]) == 0
    rep = _check(out)
    assert {"controller.npz", "controller.json"} <= set(rep.links)
    doc = json.loads((out / "report.json").read_text())["controller"]
    z = np.load(out / "controller.npz")
    js = json.loads((out / "controller.json").read_text())
    for name in ("Ac", "Bc", "Cc"):
        for k in range(2):                          # two modes: lost, received
            assert np.array_equal(z[f"{name}_{k}"], np.asarray(doc[name][k]))
            assert np.array_equal(np.asarray(js[name][k]), np.asarray(doc[name][k]))
    # the matrix cells of the table: A_c of the received mode is n_c × n_c = 2 × 2 (the plant's order)
    matrices = [t for t in rep.tables if t["class"] == "matrix"]
    assert len(matrices) == 6                       # A_c, B_c, C_c for each of the two modes
    a1 = np.array([[float(x) for x in r] for r in matrices[3]["rows"]])
    assert a1.shape == (2, 2) and np.allclose(a1, z["Ac_1"], rtol=1e-3, atol=1e-12)  # shown at 4 digits


@pytest.mark.slow
def test_demo_report(tmp_path):
    from meshflight.uav_study import run_study
    run_study(str(tmp_path), quick=True, progress=False, points=3)
    rep = _check(tmp_path)
    assert {"fig6_5_propagation.png", "fig6_6_7_time_responses.png", "lossy_run.png", "fig6_9_loss.png"} \
        <= set(rep.images)
