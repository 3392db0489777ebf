"""Channels exported as co-simulation FMUs (issue 13, SSP export: "every topology with a channel is refused").

A Bernoulli or Gilbert–Elliott channel FMU draws its own mode θ each step from a generator seeded by
its ``seed`` parameter.  References: the channel's definition (components/channels.py: y = θ u + (1 − θ)
y_prev for ``hold``), the loss probability p (a binomial count, bounds at 4σ), the Gilbert–Elliott
chain's stationary loss probability p_gb/(p_gb + p_bg) and mean burst length 1/p_bg (loss only in
"bad"), and libcosim running the exported lossy platoon (same FMUs, same seeds: identical θ).
"""
from __future__ import annotations

import math
import os

import numpy as np
import pytest

pytest.importorskip("fmpy")

from meshflight.components import block_type  # noqa: E402
from meshflight.components.errors import FMUError  # noqa: E402
from meshflight.fmus.block import FmuBlock  # noqa: E402
from meshflight.fmus.export import export_fmu  # noqa: E402
from meshflight.fmus.stepping import FmuInstance  # noqa: E402

H = 0.01
LOSSY = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "topologies", "examples",
                     "platoon_leader_lossy.toml")


@pytest.fixture(autouse=True)
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("MESHFLIGHT_CACHE", str(tmp_path / "cache"))


def _run(path, n, seed, u=lambda k: np.array([float(k)])):
    """Drive the channel FMU n steps; return θ(k), y(k) and u(k) (θ read through fmpy's getReal)."""
    b = FmuBlock("c", path=path, seed=seed)
    inst = FmuInstance(b)
    vr = [b.info.by_name["theta"].valueReference]
    th, ys, us = np.zeros(n), [], []
    try:
        for k in range(n):
            uk = u(k)
            inst.set_inputs(uk)
            ys.append(inst.get_outputs(k * H))
            us.append(uk)
            th[k] = inst._get(vr)[0]
            inst.do_step(k * H, H)
    finally:
        inst.free()
    return th, np.array(ys), np.array(us)


def test_bernoulli_channel_fmu_loses_packets_at_rate_p_and_holds(tmp_path):
    p, n = 0.3, 20000
    ch = block_type("BernoulliChannel")("c", p=p, policy="hold", initial=-1.0)
    path = export_fmu(ch, str(tmp_path / "c.fmu"), fmi_version=2, interface="cs", sample_time=H)
    th, y, u = _run(path, n, seed=7)
    assert set(np.unique(th)) == {0.0, 1.0}
    lost = 1 - th.mean()
    assert abs(lost - p) < 4 * math.sqrt(p * (1 - p) / n)          # binomial, 4σ = 0.013
    # hold: a received step passes u through; a lost one reads the last received value (initially -1)
    last = -1.0
    for k in range(200):
        assert y[k, 0] == (u[k, 0] if th[k] else last)
        last = y[k, 0]
    th2, _, _ = _run(path, 500, seed=7)
    th3, _, _ = _run(path, 500, seed=8)
    assert np.array_equal(th[:500], th2) and not np.array_equal(th2, th3)   # the seed fixes the sequence


def test_gilbert_elliott_channel_fmu_has_the_stationary_loss_and_burst_length(tmp_path):
    # loss only in "bad": lost fraction → π_bad = p_gb/(p_gb + p_bg) = 1/6; bursts last 1/p_bg = 2 steps on
    # average.  The chain's correlation (λ = 1 − p_gb − p_bg = 0.4) widens the 4σ bound by √((1+λ)/(1−λ)).
    p_gb, p_bg, n = 0.1, 0.5, 30000
    ch = block_type("GilbertElliottChannel")("c", p_gb=p_gb, p_bg=p_bg, loss_good=0.0, loss_bad=1.0)
    path = export_fmu(ch, str(tmp_path / "ge.fmu"), fmi_version=2, interface="cs", sample_time=H)
    th, _, _ = _run(path, n, seed=3)
    lost = (th % 2 == 0)
    pi_bad, lam = p_gb / (p_gb + p_bg), 1 - p_gb - p_bg
    sigma = math.sqrt(pi_bad * (1 - pi_bad) / n * (1 + lam) / (1 - lam))
    assert abs(lost.mean() - pi_bad) < 4 * sigma
    starts = np.flatnonzero(np.diff(np.r_[0, lost.astype(int)]) == 1)
    ends = np.flatnonzero(np.diff(np.r_[lost.astype(int), 0]) == -1)
    bursts = ends - starts + 1                                       # geometric with mean 1/p_bg = 2
    assert abs(bursts.mean() - 1 / p_bg) < 4 * math.sqrt((1 - p_bg) / p_bg ** 2 / bursts.size)


def test_channel_fmu_is_co_simulation_only_and_not_linearized_as_a_black_box(tmp_path):
    ch = block_type("BernoulliChannel")("c", p=0.2)
    with pytest.raises(FMUError, match="is a channel: .* co-simulation only"):
        export_fmu(ch, str(tmp_path / "me.fmu"), fmi_version=3, interface="me", sample_time=H)
    b = FmuBlock("c", path=export_fmu(ch, str(tmp_path / "cs.fmu"), fmi_version=2, interface="cs", sample_time=H))
    with pytest.raises(FMUError, match="channel with its own random mode process; it cannot be linearized"):
        b.linearize_block(np.zeros(0), b.initial_discrete, np.zeros(1), 0)


@pytest.mark.slow     # ~40 s: compiles the platoon's ten FMUs
def test_lossy_platoon_exports_to_ssp_and_agrees_with_libcosim(tmp_path):
    # issue 13's acceptance: the lossy platoon exports to SSP and runs in libcosim.  libcosim is a Jacobi
    # master (meshflight's coupling "after_step", docs/fmi.md), and both draw θ inside the same channel FMU
    # with the same seed, so the trajectories agree to rounding; loaded natively the archive gives the TOML
    # topology's own result (the channel rebuilt as a native BernoulliChannel, same simulate seed)
    import meshflight as mf
    from meshflight.fmus.ssp import export_ssp, load_ssp
    from meshflight.solvers.cosim import simulate
    d = mf.load(LOSSY)
    ssp = export_ssp(d, str(tmp_path / "lossy.ssp"))
    ref, nat = simulate(d, 5.0, seed=0), simulate(load_ssp(ssp), 5.0, seed=0)
    for name in ref.names:
        np.testing.assert_array_equal(nat[name], ref[name])
    cosim = pytest.importorskip("libcosimpy.CosimExecution", reason="libcosimpy is not installed")
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    log_output_level(CosimLogLevel.ERROR)
    steps = 100
    ex = cosim.CosimExecution.from_ssp_file(ssp, step_size=int(round(d.sample_time * 1e9)))
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    names = {"ch": "theta", "v1": "position", "v3": "position"}
    idx = {n: ex.slave_index_from_instance_name(n) for n in names}
    vr = {n: {v.name.decode(): v.reference for v in ex.slave_variables(idx[n])}[var] for n, var in names.items()}
    lib = []
    for _ in range(steps):
        ex.step(1)
        lib.append([obs.last_real_values(idx[n], [vr[n]])[0] for n in names])
    lib = np.array(lib)
    assert 0 < (lib[:, 0] == 0).sum() < steps                       # packets were lost, and not all
    bb = simulate(load_ssp(ssp, native=False, coupling="after_step"), steps * d.sample_time,
                  record=["v1.position", "v3.position"])
    ours = np.c_[bb["v1.position"], bb["v3.position"]][1:]
    np.testing.assert_allclose(lib[:, 1:], ours, atol=1e-9)
