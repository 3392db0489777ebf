"""Progress that is never silent (issue 17, item 1).

The renderer is driven by a fake clock, so its cadence is checked exactly:
on a pipe a line at least every ``interval`` seconds (the issue's bound is
10 s) even while no report arrives (one long LMI solve), nothing for work
shorter than ``delay``.  The γ search's callback is checked to only watch
(same bits with and without it) and to report a bracket that contains the
certified norm.  A piped ``synthesize`` shows stamped lines on stderr and
``--quiet`` / ``MESHFLIGHT_PROGRESS=0`` silence them.
"""
from __future__ import annotations

import io
import os
import re
import subprocess
import sys

import pytest

import meshflight as mf
from meshflight.progress import ProgressRenderer, reporting
from meshflight.solvers import progress as protocol
from meshflight.topologies import path

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def _renderer(tty=False, interval=10.0, delay=2.0):
    clock, out = Clock(), io.StringIO()
    return ProgressRenderer(out, tty=tty, interval=interval, delay=delay, clock=clock, heartbeat=False), clock, out


def test_piped_lines_at_least_every_interval_while_one_call_reports_nothing():
    r, clock, out = _renderer(interval=10.0, delay=2.0)
    r("synthesis", 0, 10, "p=0: solving the LMI of Eq 5.13")
    stamps = []
    for step in range(1, 121):               # 120 s of one silent call; the heartbeat ticks every second
        clock.t = float(step)
        before = r.lines
        r.tick()
        if r.lines > before:
            stamps.append(clock.t)
    assert stamps[0] == 2.0                  # first line once the work has lasted `delay`
    gaps = [b - a for a, b in zip(stamps, stamps[1:])]
    assert gaps and max(gaps) <= 10.0        # the bound: a line at least every 10 s
    assert len(stamps) == 1 + (120 - 2) // 10
    lines = out.getvalue().splitlines()
    assert len(lines) == len(stamps)
    assert all(re.match(r"\[meshflight \d\d:\d\d:\d\d\] synthesis 0/10, ", ln) for ln in lines)
    assert "2 min 00 s elapsed" in lines[-1] or "1 min 52 s elapsed" in lines[-1]


def test_nothing_for_short_work_and_no_flood_for_fast_reports():
    r, clock, out = _renderer(interval=10.0, delay=2.0)
    for k in range(1000):                    # 1000 reports in 1.5 s: a short command prints nothing
        clock.t = 1.5 * k / 1000
        r("co-simulating", k, 1000)
    assert out.getvalue() == ""
    for k in range(1000):                    # then 1000 reports over 19 s: lines at 2, 12 s only
        clock.t = 2.0 + 19.0 * k / 1000
        r("co-simulating", k, 1000)
    assert r.lines == 2


def test_nested_stages_and_estimate():
    r, clock, out = _renderer()
    r("loss sweep", 0, 10)
    clock.t = 30.0
    r("loss sweep", 3, 10, "p=0.2 γ=0.71")
    r("H∞ norm", 4, 0, "test γ = 0.75 feasible, bracket [0.74, 0.75]")
    s = r.status()
    # 3 of 10 points in 30 s: 7 more at 10 s each (linear extrapolation) = 70 s
    assert s.startswith("loss sweep 3/10 › H∞ norm #4, 30 s elapsed, ~1 min 10 s left")
    assert s.endswith("(test γ = 0.75 feasible, bracket [0.74, 0.75])")
    r("loss sweep", 4, 10, "p=0.3")          # the outer stage moves on: the point's search has ended
    assert [st[0] for st in r.stages] == ["loss sweep"]
    r("H∞ norm", 0, 0, "certifying")
    r("H∞ norm", 1, 1, "done")               # a nested stage that finished leaves the line at once
    assert [st[0] for st in r.stages] == ["loss sweep"]
    r("loss sweep", 10, 10)                  # the outermost stays, complete
    assert r.status().startswith("loss sweep 10/10")


def test_tty_bar_redraws_in_place_and_close_ends_the_line():
    r, clock, out = _renderer(tty=True)
    clock.t = 3.0
    r("reproduce", 5, 25, "5.5")
    r.message("reproduce [6/25] 5.6 ...")
    r.close()
    text = out.getvalue()
    assert text.startswith("\r\x1b[2K[####")           # 5/25 of 24 cells = 4
    assert "reproduce [6/25] 5.6 ...\n" in text and text.endswith("\n")
    assert "\n" not in text.split("reproduce [6/25]")[0]   # the bar itself never scrolls


def test_heartbeat_thread_prints_while_nothing_reports():
    out = io.StringIO()
    r = ProgressRenderer(out, tty=False, interval=0.5, delay=0.0)
    try:
        r("H∞ norm", 0, 0, "LMI eq. 5.6")
        import time
        time.sleep(2.5)
    finally:
        r.close()
    assert out.getvalue().count("H∞ norm") >= 2   # first line, then the 1 s heartbeat (interval 0.5 s)


def test_protocol_resolve_and_adapter():
    seen = []
    assert protocol.resolve(False) is None and protocol.resolve(None) is None
    with protocol.reporting(lambda *a: seen.append(a)):
        bar = protocol.Progress("stage", 3)
        bar.update(2, "x")
        assert protocol.resolve(False) is None
    assert seen == [("stage", 0, 3, ""), ("stage", 2, 3, "x")]
    assert protocol.active() is None


def test_search_progress_only_watches_and_brackets_the_norm():
    from meshflight.solvers.linearize import with_loss_probability
    from meshflight.solvers.mjls import hinf_norm
    m = with_loss_probability(mf.linearize(mf.load(path("examples/platoon_leader_lossy.toml"))), 0.2)
    seen = []
    with_cb = hinf_norm(m, progress=lambda *a: seen.append(a))
    plain = hinf_norm(m, progress=False)
    assert float(with_cb) == float(plain) and with_cb.bracket == plain.bracket     # same bits
    tests = [a for a in seen if a[3].startswith("test γ")]
    assert tests and [a[1] for a in tests] == list(range(1, len(tests) + 1))
    lo, hi = (float(x) for x in re.search(r"bracket \[(\S+), (\S+)\]", tests[-1][3]).groups())
    # the search's last bracket holds the certified norm (certified within tol = 1e-4 of it)
    assert lo <= float(with_cb) * (1 + 1e-4) and float(with_cb) <= hi * (1 + 1e-4)
    assert any("certifying the bracket" in a[3] for a in seen)


def _cli(*args, env=None):
    e = dict(os.environ, MESHFLIGHT_PROGRESS_INTERVAL="1", MESHFLIGHT_PROGRESS_DELAY="0")
    e.pop("MESHFLIGHT_PROGRESS", None)
    e.update(env or {})
    return subprocess.run([sys.executable, "-m", "meshflight.cli", *args], capture_output=True, text=True,
                          env=e, cwd=ROOT, timeout=300)


def test_piped_synthesize_prints_stamped_progress():
    topo = "topologies/thesis/ch5_vehicle_following.toml"
    p = _cli("synthesize", topo, "--loss", "0.5")
    assert p.returncode == 0, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.startswith("[meshflight ")]
    assert lines, p.stderr
    assert all(re.search(r"\] synthesize(?: › synthesis [0-2]/2(?: › H∞ norm(?: #\d+)?)?)?, \d+ s elapsed", ln)
               for ln in lines), lines
    assert any(" › synthesis 1/2, " in ln and " left (p=0 gave γ=" in ln for ln in lines)   # i/N, estimate, note
    stamps = [sum(int(x) * w for x, w in zip(re.match(r"\[meshflight (\d\d):(\d\d):(\d\d)\]", ln).groups(),
                                             (3600, 60, 1))) for ln in lines]
    assert max(b - a for a, b in zip([stamps[0]] + stamps, stamps)) <= 3   # interval 1 s + heartbeat 1 s


def test_quiet_and_env_silence_progress_and_change_no_number():
    lossy = "topologies/examples/platoon_leader_lossy.toml"       # a 1 s command (delay 0 here), for the silencers
    loud = _cli("run", lossy)
    assert re.search(r"\[meshflight \d\d:\d\d:\d\d\] run", loud.stderr), loud.stderr
    for args, env in ((["--quiet", "run", lossy], None), (["run", lossy, "-q"], None),
                      (["run", lossy], {"MESHFLIGHT_PROGRESS": "0"})):
        q = _cli(*args, env=env)
        assert q.returncode == 0 and q.stderr == "", q.stderr
        assert q.stdout == loud.stdout     # progress only watches: the same numbers


def test_library_reporting_context_renders_a_sweep():
    from meshflight.solvers.sweep import loss_sweep
    m = mf.linearize(mf.load(path("examples/platoon_leader_lossy.toml")))
    out = io.StringIO()
    with reporting(stream=out, tty=False, interval=0.0, delay=0.0, heartbeat=False):
        loss_sweep(m, [0.0, 0.3])
    text = out.getvalue()
    assert "loss sweep 1/2" in text and "H∞ norm" in text


GIL_SCRIPT = r"""
import io, re, sys, time
from meshflight.progress import ProgressRenderer, reporting
n = int(sys.argv[1])
with reporting(interval=0.5, delay=0.0) as r:          # stderr is the process's: the watchdog prints
    r("GIL-holding call", 0, 0, "a backtracking regex")
    t0 = time.monotonic()
    re.match(r"(a+)+$", "a" * n + "b")                   # sre holds the GIL for the whole match
    dt = time.monotonic() - t0
buf = io.StringIO()                                      # the same call under an in-process thread only
t = ProgressRenderer(buf, tty=False, interval=0.5, delay=0.0)
t("GIL-holding call", 0, 0, "thread")
re.match(r"(a+)+$", "a" * n + "b")
t.close()
print(f"{dt:.3f} {buf.getvalue().count(chr(10))}")
"""


def test_watchdog_prints_while_a_call_holds_the_gil():
    env = dict(os.environ)
    env.pop("MESHFLIGHT_PROGRESS", None)
    p = subprocess.run([sys.executable, "-c", GIL_SCRIPT, "26"], capture_output=True, text=True, env=env,
                       timeout=300)
    assert p.returncode == 0, p.stderr
    dt, thread_lines = p.stdout.split()
    lines = [ln for ln in p.stderr.splitlines() if "GIL-holding call" in ln]
    # one line per ≤ 1 s (interval 0.5 s, the watchdog wakes every 0.5 s) while the match runs dt seconds
    assert float(dt) > 1.0 and len(lines) >= float(dt) / 1.0 - 1, (dt, p.stderr)
    assert int(thread_lines) <= 2           # a thread gets the GIL only before and after the call
