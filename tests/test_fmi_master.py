"""Co-simulation master stability (issue 13, item 7): ``check --master jacobi|gauss-seidel|direct --step H``.

The stiff pair of tests/resources/fmi_master/stiff_pair.toml — a lag x' = −a x + u, y = x (a = 1)
closed through a static gain u = −k y (k = 10) — has closed forms: with φ = e^{−aH}, γ = (1 − φ)/a,
* Jacobi (the gain's output one step late): λ² − φ λ + γ k = 0, unstable iff γ k > 1, i.e.
  H > H*_J = −ln(1 − a/k)/a = 0.105361 s; for complex roots ρ = √(γ k);
* direct coupling and Gauss–Seidel in either order: λ = φ − γ k, stable iff H < H*_D = ln((k + a)/(k − a))/a
  = 0.200671 s (for a = 1: ln(11/9)).
"""
from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest

from meshflight.cli import main
from meshflight.components.errors import AnalysisError
from meshflight.solvers.master_stability import master_stability, one_step_map

PAIR = os.path.join(os.path.dirname(__file__), "resources", "fmi_master", "stiff_pair.toml")
A, K = 1.0, 10.0
H_JACOBI = -math.log(1 - A / K) / A
H_DIRECT = math.log((K + A) / (K - A)) / A


@pytest.fixture(scope="module")
def pair():
    import meshflight as mf
    return mf.load(PAIR)


def _gamma(h):
    return (1 - math.exp(-A * h)) / A


@pytest.mark.parametrize("h", [0.05, 0.2])
def test_spectral_radius_and_largest_step_match_the_closed_form(pair, h):
    phi, g = math.exp(-A * h), _gamma(h)
    roots = np.roots([1.0, -phi, g * K])
    r = master_stability(pair, "jacobi", h)
    assert r.spectral_radius == pytest.approx(np.max(np.abs(roots)), rel=1e-12)
    assert r.verdict == ("stable" if h < H_JACOBI else "unstable")
    assert r.largest_stable_step == pytest.approx(H_JACOBI, rel=2e-4)
    for master, order in (("direct", None), ("gauss-seidel", ["p", "k"]), ("gauss-seidel", ["k", "p"])):
        r = master_stability(pair, master, h, order)
        assert r.spectral_radius == pytest.approx(abs(phi - g * K), rel=1e-12), (master, order)
        assert r.verdict == "stable"
        assert r.largest_stable_step == pytest.approx(H_DIRECT, rel=2e-4)


def test_jacobi_map_reproduces_the_fmu_after_step_master(pair, tmp_path, monkeypatch):
    # The black-box FMUs of the exported archive under coupling "after_step" (libcosim's Jacobi convention,
    # tested against libcosim in test_fmi_ssp.py) follow the predicted map step by step: x_k = (T^k s0)[0]
    # with s0 = (x0 = 1, w0 = u_k(−1) = y_p(0) = 1), to 1e-9; at H = 0.2 s it diverges as ρ^k, ρ = √(γ k).
    import meshflight as mf
    from meshflight.fmus.ssp import export_ssp, load_ssp
    from meshflight.solvers.cosim import simulate
    monkeypatch.setenv("MESHFLIGHT_CACHE", str(tmp_path / "cache"))
    h = 0.2
    d = mf.load(PAIR, overrides={"sample_time": h, "t_final": 4.0})
    sim = simulate(load_ssp(export_ssp(d, str(tmp_path / "pair.ssp")), native=False, coupling="after_step"), 4.0)
    T = one_step_map(d, "jacobi", h)
    assert T.shape == (2, 2)
    s, pred = np.array([1.0, 1.0]), []
    for _ in range(len(sim.time)):
        pred.append(s[0])
        s = T @ s
    np.testing.assert_allclose(sim["p.y"], pred, rtol=1e-9, atol=1e-12)
    assert np.max(np.abs(sim["p.y"][-3:])) > 100          # diverging: ρ^20 ≈ 380
    assert master_stability(d, "jacobi").spectral_radius == pytest.approx(math.sqrt(_gamma(h) * K), rel=1e-12)


def test_cli_reports_verdict_and_largest_step_with_exit_0(capsys):
    assert main(["check", PAIR, "--master", "jacobi", "--step", "0.2"]) == 0
    out = capsys.readouterr().out
    assert "step 0.2 s: unstable (spectral radius of the one-step map 1.34636)" in out
    assert f"largest stable step: {H_JACOBI:.4g}" in out
    assert main(["check", PAIR, "--master", "gauss-seidel", "--order", "k,p", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["verdict"] == "stable" and doc["order"] == ["k", "p"] and doc["step"] == 0.05
    assert doc["largest_stable_step"] == pytest.approx(H_DIRECT, rel=2e-4)


@pytest.mark.parametrize("argv, message", [
    (["--master", "jacobi", "--step", "-1"], "the master's step must be a positive number of seconds"),
    (["--master", "gauss-seidel", "--order", "p,q"], "--order names no block 'q'"),
    (["--master", "jacobi", "--order", "p,k"], "--order applies to --master gauss-seidel only"),
])
def test_cli_bad_master_arguments_are_one_line(capsys, argv, message):
    assert main(["check", PAIR, *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]


def test_unknown_master_is_an_analysis_error(pair):
    with pytest.raises(AnalysisError, match="unknown master 'seidel'"):
        master_stability(pair, "seidel", 0.1)


def test_export_ssp_warns_and_annotates_an_archive_unstable_under_jacobi(tmp_path, capsys, monkeypatch):
    # the stiff pair at H = 0.2 s: Jacobi ρ = √(γ k) = 1.34636 > 1 (closed form above); export-ssp says so on
    # stderr and in the SSD's org.meshflight.topology annotation, and still writes the archive (exit 0)
    import zipfile
    monkeypatch.setenv("MESHFLIGHT_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "pair.ssp"
    assert main(["export-ssp", PAIR, "--set", "sample_time=0.2", "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert "unstable under a Jacobi master (libcosim, fmpy.ssp) at its step 0.2 s (spectral radius 1.34636)" in err
    with zipfile.ZipFile(out) as zf:
        ssd = zf.read("SystemStructure.ssd").decode()
    doc = json.loads(ssd.split("<ns2:Topology>")[1].split("</ns2:Topology>")[0]) if "<ns2:Topology>" in ssd else \
        json.loads(ssd.split("Topology>")[1].split("</")[0])
    note = doc["jacobi_master"]
    assert note["verdict"] == "unstable" and note["step"] == 0.2
    assert note["spectral_radius"] == pytest.approx(math.sqrt(_gamma(0.2) * K), rel=1e-12)


@pytest.mark.slow     # exports the 38-block UAV mesh twice (~3 min of gcc)
def test_ch6_mesh_jacobi_prediction_matches_libcosim(tmp_path, monkeypatch):
    # issue 13's acceptance: check --master jacobi at 0.1 s on the ch6 mesh says unstable (ρ = 1.0186), and
    # libcosim running the exported archive at that step diverges (|values| ~ 2.5e5 after 30 s, measured);
    # the mesh sampled at 0.05 s is stable under Jacobi (ρ = 0.9995) and libcosim stays bounded (~70 ft)
    import meshflight as mf
    from meshflight.fmus.ssp import export_ssp
    cosim = pytest.importorskip("libcosimpy.CosimExecution", reason="libcosimpy is not installed")
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    log_output_level(CosimLogLevel.ERROR)
    monkeypatch.setenv("MESHFLIGHT_CACHE", str(tmp_path / "cache"))
    topo = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "topologies", "thesis",
                        "ch6_uav_mesh_leader.toml")
    for h, unstable in ((0.1, True), (0.05, False)):
        d = mf.load(topo, overrides={"sample_time": h})
        rho = master_stability(d, "jacobi", h).spectral_radius if unstable else \
            float(np.max(np.abs(np.linalg.eigvals(one_step_map(d, "jacobi", h)))))
        assert (rho > 1.01) if unstable else (rho < 1.0)
        ex = cosim.CosimExecution.from_ssp_file(export_ssp(d, str(tmp_path / f"ch6_{h}.ssp")),
                                                step_size=int(round(h * 1e9)))
        obs = CosimObserver.create_last_value()
        ex.add_observer(obs)
        ex.step(int(round(30.0 / h)))
        peak = 0.0
        for n in d.blocks:
            i = ex.slave_index_from_instance_name(n)
            peak = max([peak] + [abs(v) for v in obs.last_real_values(i, [v.reference for v in ex.slave_variables(i)])])
        assert (peak > 1e4) if unstable else (peak < 1e3), (h, peak)
