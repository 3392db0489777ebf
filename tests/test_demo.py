"""`meshflight demo`: the Chapter 6 study end to end (report, figures, log)."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

import meshflight as mf


@pytest.mark.slow
def test_demo_quick_writes_report_figures_and_log(tmp_path):
    out = tmp_path / "demo"
    res = subprocess.run([sys.executable, "-m", "meshflight.cli", "demo", "--quick", "--out", str(out)],
                         capture_output=True, text=True, env=dict(os.environ, MESHFLIGHT_PROGRESS="0"))
    assert res.returncode == 0, res.stderr[-2000:]
    assert f"report: {out}/report.html" in res.stdout
    html = (out / "report.html").read_text()
    for fig in ("fig6_5_propagation.png", "fig6_6_7_time_responses.png", "lossy_run.png", "fig6_9_loss.png"):
        assert (out / fig).stat().st_size > 10_000 and fig in html
    log = mf.read_log(str(out / "lossy_run.mcap"))
    assert len(log.time) > 100 and log.modes        # the realised leader-link losses are in the log
    # the crossover of Fig 6.9 (thesis: about 0.50; thesis-targets: 0.45-0.55)
    assert "stops helping above p ≈ 0.4" in res.stdout or "stops helping above p ≈ 0.5" in res.stdout
    # issue 17: no staging path is printed; the report says which loss policy each section uses and why
    assert ".staging" not in res.stdout + res.stderr and res.stderr == ""          # MESHFLIGHT_PROGRESS=0: silent
    md = (out / "report.md").read_text()
    assert "Why 'flag' here and 'zero' below" in md and "the thesis' model of a lost packet" in md
    assert "the co-simulation uses 'flag'" in res.stdout and "the MJLS analysis uses 'zero'" in res.stdout
