"""``meshflight demo``: the main job on the embedded default topology."""
from __future__ import annotations

import os

from meshflight.plots import plot_run
from meshflight.report import StagedDir
from meshflight.solvers.cosim import simulate
from meshflight.topologies import load, path


def demo(args) -> int:
    """Co-simulate the Chapter 2 predecessor platoon; plots and an MCAP log into ``out/demo``."""
    out = args.out
    d = load(path("thesis/ch2_predecessor.toml"))
    with StagedDir(out) as tmp:
        r = simulate(d, 40.0, log=os.path.join(tmp, "run.mcap"))
        plot_run(r, tmp)
    f = r.followers()
    print(f"meshflight demo: {d.name}, {len(f)} followers, {r.steps} steps")
    for x in f:
        print(f"  {x['name']}: peak spacing error {x['peak_spacing_error']:.3f} m")
    print(f"peak error ratio e{len(f)}/e{len(f) - 1}: {f[-1]['peak_spacing_error'] / f[-2]['peak_spacing_error']:.3f} "
          "(thesis Fig 2.6: 1.10)")
    print(f"plots and log in {out}/")
    return 0
