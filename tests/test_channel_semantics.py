"""Channels own their mode semantics (issue 12 items 2 and 6).

``transition(params)``, ``initial(params)`` and which modes mean "received",
"nominal" and "lost" are declared once by the channel classes
(components/channels.py); the frozen ChannelInfo, the loss sweep and the
mode-picking analyses (formation loop, UAV analysis, trim) read them, and no
solver parses a mode label.  Numbers are checked against closed forms: the
ZOH of 1/(s − 1) under the gain −3 and the stationary distribution of the
Gilbert–Elliott chain.
"""
from __future__ import annotations

import pathlib
import re

import numpy as np
import pytest

import meshflight as mf
from meshflight.components.channels import BernoulliChannel, GilbertElliottChannel, mode_semantics
from meshflight.errors import AnalysisError
from meshflight.solvers._formation_loop import nominal_mode
from meshflight.solvers.mjls import MJLS
from meshflight.solvers.mjls_provenance import joint_mode

ROOT = pathlib.Path(__file__).resolve().parents[1]
H = 0.1
GE = {"p_gb": 0.1, "p_bg": 0.4, "loss_good": 0.05, "loss_bad": 0.8}


def topology(p_gb: float = GE["p_gb"]) -> str:
    """g = (s + 2)/((s + 2)(s − 1)) closed by −3 through a Bernoulli and a Gilbert–Elliott channel in series."""
    ge = ", ".join(f"{k} = {p_gb if k == 'p_gb' else v}" for k, v in GE.items())
    return f"""sample_time = {H}
[[blocks]]
name = "g"
type = "TransferFunction"
params = {{ num = [1.0, 2.0], den = [1.0, 1.0, -2.0] }}
[[blocks]]
name = "a"
type = "BernoulliChannel"
params = {{ p = 0.2, policy = "zero" }}
[[blocks]]
name = "b"
type = "GilbertElliottChannel"
params = {{ {ge}, policy = "zero" }}
[[blocks]]
name = "k"
type = "Gain"
params = {{ k = -3.0 }}
[[connections]]
from = "g.y"
to = "a.u"
[[connections]]
from = "a.y"
to = "b.u"
[[connections]]
from = "b.y"
to = "k.u"
[[connections]]
from = "k.y"
to = "g.u"
[analysis]
inputs = ["g.u"]
outputs = ["g.y"]
"""


@pytest.fixture(scope="module")
def model():
    return mf.linearize(mf.load(text=topology()))


def test_channel_classes_map_parameters_to_their_mode_process():
    P = BernoulliChannel.transition({"p": 0.3})
    np.testing.assert_array_equal(P, [[0.3, 0.7], [0.3, 0.7]])
    np.testing.assert_array_equal(BernoulliChannel.initial({"p": 0.3}), [0.3, 0.7])
    P = GilbertElliottChannel.transition(GE)
    np.testing.assert_allclose(P.sum(axis=1), 1.0, rtol=0, atol=1e-15)
    pi = GilbertElliottChannel.initial(GE)
    np.testing.assert_allclose(pi @ P, pi, rtol=0, atol=1e-15)
    bad = GE["p_gb"] / (GE["p_gb"] + GE["p_bg"])                    # stationary Pr(bad) of the hidden chain
    loss = (1 - bad) * GE["loss_good"] + bad * GE["loss_bad"]
    assert pi[0] + pi[2] == pytest.approx(loss, abs=1e-14)             # modes 0, 2 lost (θ = 2s + r)
    assert (GilbertElliottChannel.received_modes, GilbertElliottChannel.nominal_mode,
            GilbertElliottChannel.lost_mode) == ((1, 3), 1, 2)


def test_the_nominal_and_lost_joint_modes_are_the_closed_loop_and_the_open_loop(model):
    m = model
    assert [c.name for c in m.channel_info] == ["a", "b"] and m.n_modes == 8
    j = nominal_mode(m)
    assert j == 1 * 4 + 1 and m.mode_tuples[j] == (1, 1)
    assert m.mode_labels[j] == "a=received, b=good/received"          # the labels agree, but are not read
    k_lost = joint_mode(m.channel_info, "lost")
    assert m.mode_tuples[k_lost] == (0, 2)
    u = m.unreduced
    closed = np.exp(H) - 3 * (np.exp(H) - 1)                           # ZOH of 1/(s − 1), gain −3
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(u.A[j]).real), sorted([np.exp(-2 * H), closed]),
                               rtol=1e-12)
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(u.A[k_lost]).real), [np.exp(-2 * H), np.exp(H)],
                               rtol=1e-12)


def test_with_params_asks_the_channel_class_and_matches_a_fresh_linearization(model):
    b = model.channel_info[1]
    assert dict(b.params) == GE and b.received == (1, 3) and not b.bernoulli
    new = b.with_params(p_gb=0.3)
    fresh = mf.linearize(mf.load(text=topology(0.3))).channel_info[1]
    np.testing.assert_allclose(new.transition, fresh.transition, rtol=0, atol=1e-15)
    np.testing.assert_allclose(new.initial, fresh.initial, rtol=0, atol=1e-14)
    a = model.channel_info[0].with_loss_probability(0.6)
    assert a.loss_probability == 0.6
    np.testing.assert_array_equal(a.transition, [[0.6, 0.4], [0.6, 0.4]])
    with pytest.raises(AnalysisError, match="no parameter 'q'"):
        b.with_params(q=0.1)
    with pytest.raises(AnalysisError, match="no single loss probability"):
        b.with_loss_probability(0.1)


def test_loss_transition_of_the_model_is_the_kronecker_product_of_the_channels(model):
    P, chans = model.loss_transition(0.5)
    expected = np.kron(BernoulliChannel.transition({"p": 0.5}), GilbertElliottChannel.transition(GE))
    np.testing.assert_allclose(P, expected, rtol=0, atol=1e-15)
    assert chans[0].loss_probability == 0.5


def test_trim_holds_every_channel_in_its_undisturbed_mode():
    from meshflight.solvers.trim import _received_mode
    d = mf.load(text=topology()).build()
    assert _received_mode(d.blocks["a"]) == 1 and _received_mode(d.blocks["b"]) == 1
    assert d.blocks["b"].mode_labels()[1] == "good/received"
    assert mode_semantics(d.blocks["b"])["params"] == GE


def test_a_model_without_channel_descriptions_is_refused():
    z = [np.zeros((1, 1))] * 2
    m = MJLS([np.eye(1) * 0.5, np.eye(1) * 0.1], [np.ones((1, 1))] * 2, [np.ones((1, 1))] * 2, z, [0.5, 0.5], H)
    with pytest.raises(AnalysisError, match="without channel descriptions"):
        nominal_mode(m)
    from meshflight.solvers.uav_analysis import reference_norms
    with pytest.raises(AnalysisError, match="without channel descriptions"):
        reference_norms(m)


#: what parsing a mode label looks like: a string test on "received"/"lost"/"good"/"bad"
LABEL_PARSE = re.compile(r"""(endswith|startswith|split)\(\s*["'][^"']*(received|lost|good|bad)""")
#: a Bernoulli row written by hand instead of asked of the channel
BERNOULLI_ROW = re.compile(r"\[\s*p\s*,\s*1(\.0)?\s*-\s*p\s*\]")


def test_no_solver_or_face_module_parses_mode_labels_or_writes_a_bernoulli_row():
    assert LABEL_PARSE.search('lab.endswith("=received")') and BERNOULLI_ROW.search("MJLS(A, [p, 1.0 - p])")
    hits = []
    for folder in ("solvers", "core", "topologies"):
        for f in sorted((ROOT / folder).glob("*.py")):
            for i, line in enumerate(f.read_text().splitlines(), 1):
                if LABEL_PARSE.search(line) or BERNOULLI_ROW.search(line):
                    hits.append(f"{folder}/{f.name}:{i}: {line.strip()}")
    assert hits == []
