"""One linearization result (issue 12 item 3): the mode MJLS is immutable and carries a frozen provenance.

Numbers come from the closed form of a sampled scalar loop: the plant (s + 2)/((s + 2)(s − 1)) in
controllable canonical form has an unobservable mode at −2, so the reduced model is the scalar loop
1/(s − 1) with u = −3 θ y held over h = 0.1 s:  lost  x+ = e^h x,  received  x+ = (e^h − 3(e^h − 1)) x,
and the second-moment radius of the i.i.d. MJLS is p a_lost² + (1 − p) a_recv² (thesis Theorem 5.2).
"""
from __future__ import annotations

import ast
import pathlib
import pickle

import numpy as np
import pytest

import meshflight as mf
from meshflight.errors import AnalysisError, MeshflightError
from meshflight.solvers.linearize import with_loss_probability
from meshflight.solvers.mjls import MJLS, sms
from meshflight.solvers.mjls_model import ChannelInfo, Provenance
from meshflight.solvers.sweep import _Models

H = 0.1
A_LOST = np.exp(H)
A_RECV = np.exp(H) - 3 * (np.exp(H) - 1)
ROOT = pathlib.Path(__file__).resolve().parents[1]


def topology(p: float) -> str:
    return f"""sample_time = {H}
[[blocks]]
name = "g"
type = "TransferFunction"
params = {{ num = [1.0, 2.0], den = [1.0, 1.0, -2.0], x0 = [1.0, 0.0] }}
[[blocks]]
name = "ch"
type = "BernoulliChannel"
params = {{ p = {p}, policy = "zero" }}
[[blocks]]
name = "k"
type = "Gain"
params = {{ k = -3.0 }}
[[connections]]
from = "g.y"
to = "ch.u"
[[connections]]
from = "ch.y"
to = "k.u"
[[connections]]
from = "k.y"
to = "g.u"
[analysis]
inputs = ["g.u"]
outputs = ["g.y"]
"""


def radius(p: float) -> float:
    return p * A_LOST ** 2 + (1 - p) * A_RECV ** 2


@pytest.fixture(scope="module")
def model():
    return mf.linearize(mf.load(text=topology(0.3)))


def test_linearization_is_reduced_to_the_closed_form_with_its_provenance(model):
    m = model
    assert m.n_states == 1 and m.unreduced.n_states == 2          # the cancelled mode at −2 removed
    np.testing.assert_allclose([m.A[0][0, 0], m.A[1][0, 0]], [A_LOST, A_RECV], rtol=1e-12)
    assert isinstance(m.provenance, Provenance)
    assert m.state_names == ["xi[0]"] and m.full_state_names == ["g.x[0]", "g.x[1]"]
    assert m.mode_labels == ["ch=lost", "ch=received"] and m.mode_tuples == ((0,), (1,))
    (ch,) = m.channel_info
    assert isinstance(ch, ChannelInfo) and ch.bernoulli and ch.loss_probability == 0.3
    np.testing.assert_array_equal(ch.transition, [[0.3, 0.7], [0.3, 0.7]])
    # the reduced coordinates are exact: projection · A_full · basis = A_reduced in every mode
    full = m.unreduced
    for j in range(2):
        np.testing.assert_allclose(m.projection @ full.A[j] @ m.basis, m.A[j], atol=1e-12)
        np.testing.assert_allclose(full.C[j] @ m.basis, m.C[j], atol=1e-12)
    assert m.sms_model is not None and m.sms_model.n_states == 1
    # no Block object travels with the result (it is pickled to sweep workers)
    assert b"meshflight.components" not in pickle.dumps(m)


def test_assignment_raises_and_the_matrices_are_read_only(model):
    for name, value in (("dt", 1.0), ("unreduced", None), ("state_names", ["x"]), ("P", np.eye(2))):
        with pytest.raises(AttributeError, match=f"immutable.*{name}"):
            setattr(model, name, value)
    with pytest.raises(AttributeError, match="immutable"):
        del model.A
    for M in (model.A[0], model.B[1], model.P, model.initial, model.basis, model.channel_info[0].transition):
        with pytest.raises(ValueError, match="read-only"):
            M[0, 0] = 5.0 if M.ndim == 2 else M.__setitem__(0, 5.0)
    with pytest.raises(AttributeError):
        model.provenance.basis = None                  # frozen dataclass


def test_with_loss_probability_is_a_new_model_equal_to_a_fresh_linearization(model):
    new = with_loss_probability(model, 0.6)
    assert new is not model and new.unreduced is not model.unreduced
    np.testing.assert_array_equal(model.P, [[0.3, 0.7], [0.3, 0.7]])            # unchanged
    np.testing.assert_array_equal(new.P, [[0.6, 0.4], [0.6, 0.4]])
    assert new.channel_info[0].loss_probability == 0.6 and new.unreduced.channel_info[0].loss_probability == 0.6
    assert model.channel_info[0].loss_probability == 0.3
    fresh = mf.linearize(mf.load(text=topology(0.6)))
    assert sms(new)[1] == pytest.approx(radius(0.6), rel=1e-12)
    assert sms(new)[1] == pytest.approx(sms(fresh)[1], rel=1e-12)
    assert new.mode_labels == fresh.mode_labels and new.full_state_names == fresh.full_state_names
    with pytest.raises(AnalysisError, match="no Bernoulli channel named 'nope'.*channels: ch"):
        model.with_loss_probability(0.5, channel="nope")
    with pytest.raises(AnalysisError, match="outside"):
        model.with_loss_probability(1.5)


def test_sweep_points_reuse_the_reduction_with_their_own_transition_matrix(model):
    models = _Models(model, None)
    first, second = models.at(0.2), models.at(0.5)          # same zero pattern: the second reuses the first
    assert models.reuse and len(models.reduced) == 1
    for r, p in ((first, 0.2), (second, 0.5)):
        row = [p, 1 - p]
        for part in (r, r.unreduced, r.sms_model):          # each carries this point's chain, not the first's
            np.testing.assert_allclose(part.P, [row, row], rtol=0, atol=1e-15)
        assert r.channel_info[0].loss_probability == p
        assert sms(r)[1] == pytest.approx(radius(p), rel=1e-12)
    np.testing.assert_array_equal(second.basis, first.basis)


def test_replace_keeps_the_rest_and_checks_sizes(model):
    r = model.replace(P=[0.5, 0.5])
    np.testing.assert_array_equal(r.initial, [0.5, 0.5])              # θ(0) of the new chain
    assert r.mode_labels == model.mode_labels and r.basis is model.basis and r.source == model.source
    assert model.replace(state_names=["e"]).state_names == ["e"] and model.state_names == ["xi[0]"]
    with pytest.raises(AnalysisError, match="no field 'colour'"):
        model.replace(colour="red")
    with pytest.raises(AnalysisError, match="state_names has 2 entries; expected 1"):
        model.replace(state_names=["a", "b"])
    with pytest.raises(AnalysisError, match="basis has shape"):
        model.replace(basis=np.eye(2))
    with pytest.raises(AnalysisError, match="unreduced model must be an MJLS with the same 2 modes"):
        model.replace(unreduced=MJLS([np.eye(1)], [np.eye(1)], [np.eye(1)], [np.eye(1)], [1.0]))
    with pytest.raises(AnalysisError, match="no Block objects"):
        Provenance(channels=[object()])
    with pytest.raises(MeshflightError, match="mode_labels has 1 entries; expected 2"):
        MJLS([np.eye(1)] * 2, [np.eye(1)] * 2, [np.eye(1)] * 2, [np.eye(1)] * 2, [0.5, 0.5], mode_labels=["x"])


def test_pickled_model_stays_immutable_and_equal(model):
    back = pickle.loads(pickle.dumps(model))
    np.testing.assert_array_equal(back.A[1], model.A[1])
    assert back.mode_labels == model.mode_labels and back.unreduced.n_states == 2
    with pytest.raises(ValueError, match="read-only"):
        back.A[0][0, 0] = 1.0
    with pytest.raises(AttributeError, match="immutable"):
        back.dt = 2.0


# -- nothing patches a result: the acceptance of issue 12 item 3, as a test ------------------------
#: attributes of a linearization result; assigning one to anything but ``self`` patches a result
RESULT_FIELDS = {"unreduced", "basis", "projection", "sms_model", "channels", "channel_blocks", "mode_tuples",
                 "mode_labels", "state_names", "full_state_names", "input_names", "output_names",
                 "jacobian_method", "source",
                 # SynthesisResult's and Trim's own fields (both built at once, never filled in afterwards)
                 "closed_loop_gamma", "gamma_lmi", "stabilizability_margins", "wall_time", "verified",
                 "steady_residual", "yaw_rate", "residuals"}


def patches(source: str) -> list[str]:
    """``setattr(x, …)`` and ``x.<result field> = …`` with x not ``self`` (outside a class' own methods)."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "setattr":
            if not (node.args and isinstance(node.args[0], ast.Name) and node.args[0].id == "self"):
                out.append(f"line {node.lineno}: setattr")
        targets = node.targets if isinstance(node, ast.Assign) else \
            [node.target] if isinstance(node, (ast.AugAssign, ast.AnnAssign)) else []
        for t in targets:
            if isinstance(t, ast.Attribute) and t.attr in RESULT_FIELDS and not (
                    isinstance(t.value, ast.Name) and t.value.id == "self"):
                out.append(f"line {node.lineno}: .{t.attr} =")
    return sorted(out, key=lambda s: int(s.split()[1].rstrip(":")))


def test_the_patch_finder_finds_planted_patches():
    planted = "def f(m, r, Q):\n    m.unreduced = m\n    setattr(r, 'basis', Q)\n    r.sms_model += 1\n"
    assert patches(planted) == ["line 2: .unreduced =", "line 3: setattr", "line 4: .sms_model ="]
    assert patches("class K:\n    def __init__(self):\n        self.channels = []\n") == []


def test_no_result_is_patched_in_solvers_core_topologies():
    found = []
    for folder in ("solvers", "core", "topologies"):
        for f in sorted((ROOT / folder).glob("*.py")):
            found += [f"{folder}/{f.name} {hit}" for hit in patches(f.read_text())]
    assert not found, "results patched after construction:\n" + "\n".join(found)


def test_a_synthesis_result_is_frozen_too():
    import dataclasses

    from meshflight.solvers.synthesis import SynthesisResult
    res = SynthesisResult(2.0, None, 2.0, True, "success")
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.status = "infeasible"
    assert dataclasses.replace(res, status="infeasible").status == "infeasible" and res.status == "success"
