"""FMU-block stepping against native blocks and libcosim, in one run (ratios), for the design budget.

1. Per vehicle-step: N LagVehicles driven by a constant, native (batched by the master), as FMI 2.0
   co-simulation FMUs through the compiled stepping loop (fmus/fastgroup.py) and through the Python
   loop (``MESHFLIGHT_FMU_LOOP=python``), and as FMI 3.0 model-exchange FMUs (integrated per step in
   Python).  Setup (instantiating the FMUs) is excluded: the cost is the difference between a long
   and a short run, divided by the extra steps.
2. The archive of issue 13: ``topologies/thesis/ch2_predecessor.toml`` exported as SSP (17 FMI 2 CS
   FMUs), 40 s at 100 Hz, run by meshflight as black-box FMUs (the whole run in C, fmus/_fastrun.py;
   also the per-step path and the Python loop) and by libcosim (if libcosimpy is installed).  Both
   are timed over the same phases, from the archive file to the end of the run (meshflight
   ``load_ssp`` + ``simulate``, libcosim ``from_ssp_file`` + ``step(4000)``), interleaved, best of
   three whole runs each; stepping alone is reported beside it.

Prints the figures and writes benchmarks/results/fmu_stepping.json.

Run: ``python benchmarks/bench_fmu_stepping.py`` (``--archive``: the side-by-side alone, not written)
"""
from __future__ import annotations

import json
import os
import tempfile
import time

from meshflight.components import Constant, LagVehicle
from meshflight.fmus.block import FmuBlock
from meshflight.fmus.export import export_fmu
from meshflight.solvers.cosim import simulate
from meshflight.topologies.diagram import Diagram

H = 0.01
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def diagram(n: int, fmu: str | None = None) -> Diagram:
    d = Diagram(sample_time=H, name="bench")
    d.add(Constant("u", value=1.0, unit="m/s2"))
    for i in range(n):
        d.add(FmuBlock(f"v{i}", path=fmu, x0=-5.0 * i) if fmu else LagVehicle(f"v{i}", x0=-5.0 * i))
        d.connect("u.y", f"v{i}.accel")
    return d.build()


def _run(d, t_final: float) -> float:
    t0 = time.perf_counter()
    simulate(d, t_final, method="blockwise")
    return time.perf_counter() - t0


def per_vehicle_step(d: Diagram, t_short: float, t_long: float, n: int) -> float:
    """µs per vehicle-step of stepping alone: (best long run − best short run) / extra steps."""
    short = min(_run(d, t_short) for _ in range(3))
    long_ = min(_run(d, t_long) for _ in range(3))
    return max(long_ - short, 0.0) / (n * round((t_long - t_short) / H)) * 1e6


def _loop(value: str | None):
    if value is None:
        os.environ.pop("MESHFLIGHT_FMU_LOOP", None)
    else:
        os.environ["MESHFLIGHT_FMU_LOOP"] = value


def _meshflight_whole(ssp: str) -> dict:
    """One meshflight run from the archive file to the results: load_ssp (SSD, bindings, model descriptions),
    then simulate (instantiation, initialization, 4000 steps, the recorded signals)."""
    from meshflight.fmus import _fastinfo
    from meshflight.fmus.ssp import load_ssp
    _fastinfo.clear()           # each FMU's declarations read afresh, as in a new process
    t0 = time.perf_counter()
    n = load_ssp(ssp, native=False, coupling="after_step")
    t1 = time.perf_counter()
    simulate(n, 40.0)
    t2 = time.perf_counter()
    return {"whole": t2 - t0, "load": t1 - t0, "run": t2 - t1}


def _libcosim_whole(ssp: str, cosim) -> dict:
    """One libcosim run from the archive file: from_ssp_file (SSD, unpacking, loading and instantiating the
    FMUs), then 4000 steps (the first one initializes); no observer, so no results are kept."""
    t0 = time.perf_counter()
    ex = cosim.CosimExecution.from_ssp_file(ssp, step_size=10_000_000)
    t1 = time.perf_counter()
    ex.step(1)
    t2 = time.perf_counter()
    ex.step(3999)
    t3 = time.perf_counter()
    del ex
    return {"whole": t3 - t0, "load": t1 - t0, "first_step": t2 - t1, "steps": t3 - t2}


def _best(runs: list[dict]) -> dict:
    return min(runs, key=lambda r: r["whole"])


def archive_runs() -> dict:
    """Issue 13's side-by-side: the exported ch2 platoon, meshflight black-box FMUs against libcosim.

    Both sides are timed over the same phases, from the archive file to the end of the run: meshflight's
    load_ssp + simulate against libcosim's from_ssp_file + step(4000), interleaved run by run (so the
    machine's load falls on both), best of three whole runs each.  meshflight also records every output
    (29 signals × 4001 steps); libcosim keeps none.
    """
    import meshflight as mf
    from meshflight.fmus.ssp import export_ssp, load_ssp
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        ssp = export_ssp(mf.load(os.path.join(ROOT, "topologies", "thesis", "ch2_predecessor.toml")),
                         os.path.join(tmp, "p.ssp"))
        n = load_ssp(ssp, native=False, coupling="after_step")
        out["fmus_in_archive"] = sum(1 for b in n.blocks.values() if getattr(b, "is_fmu", False))
        _run(n, 40.0)                              # compiles the helper C once, unpacks the archive once
        try:
            import libcosimpy.CosimExecution as cosim
            from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
            log_output_level(CosimLogLevel.ERROR)
        except ImportError:
            cosim = None
        mine, theirs = [], []
        for _ in range(3):
            mine.append(_meshflight_whole(ssp))
            if cosim is not None:
                theirs.append(_libcosim_whole(ssp, cosim))
        best = _best(mine)
        out["meshflight_fmu_s"] = best["whole"]
        out["meshflight_load_ssp_s"], out["meshflight_simulate_s"] = best["load"], best["run"]
        out["meshflight_fmu_runs_s"] = [r["whole"] for r in mine]
        # stepping alone (instantiation excluded): a 40 s run minus a one-step run, best of three
        out["meshflight_stepping_s"] = min(_run(n, 40.0) for _ in range(3)) - min(_run(n, 0.01) for _ in range(3))
        _loop("per-step")
        out["meshflight_fmu_per_step_s"] = min(_run(n, 40.0) for _ in range(3))
        _loop("python")
        out["meshflight_fmu_python_loop_s"] = min(_run(n, 40.0) for _ in range(3))
        _loop(None)
        if cosim is None:
            out["libcosim_s"] = None
            return out
        lbest = _best(theirs)
        out["libcosim_s"] = lbest["whole"]
        out["libcosim_from_ssp_file_s"], out["libcosim_steps_s"] = lbest["load"], lbest["first_step"] + lbest["steps"]
        out["libcosim_runs_s"] = [r["whole"] for r in theirs]
        out["libcosim_stepping_s"] = min(r["steps"] for r in theirs)          # steps 2 … 4000
        out["ratio_meshflight_to_libcosim"] = out["meshflight_fmu_s"] / out["libcosim_s"]
        out["ratio_stepping_meshflight_to_libcosim"] = out["meshflight_stepping_s"] / out["libcosim_stepping_s"]
    return out


def main() -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        cs = export_fmu(LagVehicle("v"), os.path.join(tmp, "cs.fmu"), fmi_version=2, interface="cs", sample_time=H)
        me = export_fmu(LagVehicle("v"), os.path.join(tmp, "me.fmu"), fmi_version=3, interface="me", sample_time=H)
        native = per_vehicle_step(diagram(1000), 1.0, 5.0, 1000)
        d = diagram(50, cs)
        fmu_cs = per_vehicle_step(d, 0.5, 20.0, 50)      # long enough to stand out of the setup's noise
        _loop("python")
        fmu_cs_python = per_vehicle_step(d, 0.5, 4.0, 50)
        _loop(None)
        fmu_me = per_vehicle_step(diagram(4, me), 0.05, 0.3, 4)
    out = {"native_us_per_vehicle_step": native, "fmu_cs_us_per_vehicle_step": fmu_cs,
           "fmu_cs_python_loop_us_per_vehicle_step": fmu_cs_python,
           "fmu_me_us_per_vehicle_step": fmu_me, "ratio_cs_to_native": fmu_cs / native,
           "ratio_cs_python_loop_to_compiled": fmu_cs_python / fmu_cs,
           "ratio_me_to_native": fmu_me / native}
    out.update(archive_runs())
    out["setup"] = ("LagVehicle, h = 0.01 s, stepping only (long minus short run, best of 3): native 1000 cars, "
                    "FMI2 CS 50 cars, FMI3 ME 4 cars; archive: ch2_predecessor as SSP (17 FMI2 CS FMUs), 40 s at "
                    "100 Hz, coupling after_step; the same phases on both sides, from the archive file to the end "
                    "of the run: meshflight load_ssp + simulate (instantiation, initialization, 4000 steps, every "
                    "output recorded; the archive unpacked in meshflight's cache, FMU declarations read afresh) vs "
                    "libcosim from_ssp_file + step(4000) (no observer), interleaved, best of 3 "
                    "whole runs each; stepping alone: meshflight 40 s run minus 1-step run, libcosim steps 2-4000; "
                    f"load average {os.getloadavg()[0]:.1f} at the end")
    for k, v in out.items():
        print(f"{k:40s} {v:.4g}" if isinstance(v, float) else f"{k:40s} {v}")
    res = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")
    os.makedirs(res, exist_ok=True)
    with open(os.path.join(res, "fmu_stepping.json"), "w") as fh:
        json.dump(out, fh, indent=1)
    return out


if __name__ == "__main__":
    import sys
    if "--archive" in sys.argv:         # the side-by-side alone, printed, no results file
        for key, val in archive_runs().items():
            print(f"{key:40s} {val}")
    else:
        main()
