"""FMU-block stepping against native blocks, in one run (ratio), for the design budget.

Native: N LagVehicles driven by a constant, batched by the master.  FMU: the
same vehicles as FMI 2.0 co-simulation FMUs (exact ZOH doStep) and as FMI 3.0
model-exchange FMUs (integrated per step with DOP853), stepped through fmpy
by FmuBlock.  Prints µs per vehicle-step and writes
benchmarks/results/fmu_stepping.json.

Run: ``python benchmarks/bench_fmu_stepping.py``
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


def diagram(n: int, fmu: str | None = None) -> Diagram:
    d = Diagram(sample_time=H, name="bench")
    d.add(Constant("u", value=1.0, unit="m/s2"))
    for i in range(n):
        d.add(FmuBlock(f"v{i}", path=fmu, x0=-5.0 * i) if fmu else LagVehicle(f"v{i}", x0=-5.0 * i))
        d.connect("u.y", f"v{i}.accel")
    return d.build()


def per_vehicle_step(d: Diagram, t_final: float, n: int) -> float:
    t0 = time.perf_counter()
    simulate(d, t_final, method="blockwise")
    return (time.perf_counter() - t0) / (n * round(t_final / H)) * 1e6


def main() -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        cs = export_fmu(LagVehicle("v"), os.path.join(tmp, "cs.fmu"), fmi_version=2, interface="cs", sample_time=H)
        me = export_fmu(LagVehicle("v"), os.path.join(tmp, "me.fmu"), fmi_version=3, interface="me", sample_time=H)
        native = per_vehicle_step(diagram(1000), 10.0, 1000)
        fmu_cs = per_vehicle_step(diagram(20, cs), 2.0, 20)
        fmu_me = per_vehicle_step(diagram(4, me), 0.5, 4)
    out = {"native_us_per_vehicle_step": native, "fmu_cs_us_per_vehicle_step": fmu_cs,
           "fmu_me_us_per_vehicle_step": fmu_me, "ratio_cs_to_native": fmu_cs / native,
           "ratio_me_to_native": fmu_me / native,
           "setup": "LagVehicle, h = 0.01 s; native 1000 cars x 10 s, FMI2 CS 20 x 2 s, FMI3 ME 4 x 0.5 s"}
    for k, v in out.items():
        print(f"{k:32s} {v:.4g}" if isinstance(v, float) else f"{k:32s} {v}")
    res = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")
    os.makedirs(res, exist_ok=True)
    with open(os.path.join(res, "fmu_stepping.json"), "w") as fh:
        json.dump(out, fh, indent=1)
    return out


if __name__ == "__main__":
    main()
