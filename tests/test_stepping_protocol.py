"""One stepping protocol (issue 12, item 6): the master and the linearizer ask what a block *is*, never what
methods it happens to have, and read one definition of the step's feedthrough and hold order."""
from __future__ import annotations

import ast
import pathlib

import numpy as np
import pytest

import meshflight as mf
from meshflight.components import Constant, LagVehicle
from meshflight.components.errors import SimulationError
from meshflight.components.stepping import BlackBox, BlackBoxLayout, SelfStepping, SteppedGroup
from meshflight.components.uav_nonlinear import RK4Group, YamahaR50Nonlinear
from meshflight.solvers import _cosim_engine, _held_step
from meshflight.solvers._cosim_engine import _Engine
from meshflight.solvers._cosim_groups import AffineGroup, CasadiGroup, ExternalGroup
from meshflight.solvers._step_order import step_order
from meshflight.topologies.diagram import Diagram

ROOT = pathlib.Path(__file__).resolve().parents[1]
LAYERS = ("components", "topologies", "solvers", "fmus", "core")
#: the protocol's names (every public attribute of the three ABCs), the master's group fields, and the hook
#: the protocol replaced: none of them may be probed with getattr/hasattr
PROTOCOL = ({n for c in (SteppedGroup, SelfStepping, BlackBox) for n in vars(c) if not n.startswith("_")}
            | {"stepper", "table", "tabulate", "affine", "kind", "advances", "numeric_group"})


def duck_typing(source: str, filename: str = "<src>") -> list[str]:
    """``file:line getattr(..., 'name')`` for every getattr/hasattr of a protocol name in ``source``."""
    found = []
    for node in ast.walk(ast.parse(source, filename)):
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in ("getattr", "hasattr")
                and len(node.args) >= 2 and isinstance(node.args[1], ast.Constant)
                and node.args[1].value in PROTOCOL):
            found.append(f"{filename}:{node.lineno} {node.func.id}(..., {node.args[1].value!r})")
    return found


def test_no_duck_typing_of_the_stepping_protocol():
    found = []
    for layer in LAYERS:
        for f in sorted((ROOT / layer).rglob("*.py")):
            found += duck_typing(f.read_text(), str(f.relative_to(ROOT)))
    assert not found, "ask the protocol (isinstance SelfStepping/BlackBox, the group's fields) instead:\n" + \
        "\n".join(found)


def test_the_scan_fails_on_planted_duck_typing():
    planted = ('make = getattr(blocks[0], "numeric_group", None)\n'
               'if hasattr(b, "linearize_block"):\n    pass\n'
               't = getattr(g, "table", None)\n'
               'ok = getattr(b, "name", None)\n')
    assert [s.split(" ", 1)[1] for s in duck_typing(planted)] == [
        "getattr(..., 'numeric_group')", "hasattr(..., 'linearize_block')", "getattr(..., 'table')"]


def test_the_old_hook_is_gone():
    # the duck-typed hook and the FMU's stand-in with None functions are no longer defined anywhere
    for layer in LAYERS:
        for f in sorted((ROOT / layer).rglob("*.py")):
            for node in ast.walk(ast.parse(f.read_text())):
                if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
                    assert node.name not in ("numeric_group", "_FmuCompiled"), f"{f}:{node.lineno}"


def test_the_implementations_are_declared():
    from meshflight.fmus.block import FmuBlock
    from meshflight.fmus.stepping import FmuGroup
    assert issubclass(FmuBlock, BlackBox) and issubclass(FmuBlock, SelfStepping)
    assert issubclass(YamahaR50Nonlinear, SelfStepping) and not issubclass(YamahaR50Nonlinear, BlackBox)
    assert not issubclass(LagVehicle, SelfStepping)
    for g in (AffineGroup, CasadiGroup, ExternalGroup, RK4Group, FmuGroup):
        assert issubclass(g, SteppedGroup), g
    with pytest.raises(TypeError):
        SteppedGroup()          # abstract: outputs and advance are required


class _Euler(SteppedGroup):
    """x⁺ = x + h u for every block of the batch; y = x."""

    def __init__(self, blocks, h, in_idx, out_idx):
        self.h, self.in_idx, self.out_idx = h, in_idx, out_idx
        self.x = np.zeros(len(blocks))
        self.calls: list[str] = []

    def outputs(self, t, sig, theta):
        self.calls.append("outputs")
        sig[self.out_idx[:, 0]] = self.x

    def advance(self, t, sig, theta):
        self.calls.append("advance")
        self.x = self.x + self.h * sig[self.in_idx[:, 0]]


class _Integrator(LagVehicle, SelfStepping):
    """A LagVehicle port layout stepped by :class:`_Euler` (position = ∫ accel, forward Euler)."""

    def stepped_group(self, blocks, h, in_idx, out_idx):
        return _Euler(blocks, h, in_idx, out_idx)


class _NotDeclared(LagVehicle):
    """Has the hook's name but does not derive from SelfStepping: the master must not call it."""

    def stepped_group(self, blocks, h, in_idx, out_idx):
        raise AssertionError("duck typing: the master called a method the block never declared")


def _diagram(vehicle):
    d = Diagram(sample_time=0.1, name="one")
    d.add(Constant("u", value=2.0, unit="m/s2"))
    d.add(vehicle)
    d.connect("u.y", f"{vehicle.name}.accel")
    return d.build()


def test_a_self_stepping_block_is_stepped_by_its_group():
    d = _diagram(_Integrator("v"))
    eng = _Engine(d, record=None, method="auto")
    g = next(g for g in eng.groups if g.names == ["v"])
    assert isinstance(g, ExternalGroup) and isinstance(g.stepper, _Euler) and g.advances
    r = mf.simulate(d, 1.0)
    # forward Euler of ẋ = 2 from x = 0 (closed form): x(t_k) = 2 k h, written to the position port
    np.testing.assert_allclose(r["v.position"], 2.0 * 0.1 * np.arange(11), rtol=0, atol=1e-15)


def test_a_method_of_the_same_name_is_not_the_protocol():
    d = _diagram(_NotDeclared("v", tau=0.5))
    eng = _Engine(d, record=None, method="blockwise")
    assert isinstance(next(g for g in eng.groups if g.names == ["v"]), AffineGroup)
    r = mf.simulate(d, 1.0, method="blockwise")
    # stepped as the affine lag it is: from rest under a step command 2, a(t) = 2 (1 − e^{−t/τ}) (closed form;
    # the zero-order hold is exact for a constant input)
    t = np.arange(11) * 0.1
    np.testing.assert_allclose(r["v.acceleration"], 2.0 * (1 - np.exp(-t / 0.5)), rtol=1e-12, atol=1e-14)


def test_a_stepped_group_must_implement_the_protocol():
    class Wrong(LagVehicle, SelfStepping):
        def stepped_group(self, blocks, h, in_idx, out_idx):
            return object()
    with pytest.raises(SimulationError, match="not a SteppedGroup"):
        _Engine(_diagram(Wrong("v")), record=None)


def test_the_rigid_body_r50_steps_itself_only_with_rk4():
    assert YamahaR50Nonlinear("a", integrator="rk4").steps_itself()
    assert not YamahaR50Nonlinear("b").steps_itself()


def test_fmu_structure_has_no_functions(tmp_path, monkeypatch):
    from meshflight.fmus.block import FmuBlock
    from meshflight.fmus.export import export_fmu
    from meshflight.fmus.stepping import FmuGroup
    monkeypatch.setenv("MESHFLIGHT_CACHE", str(tmp_path / "cache"))
    p = export_fmu(LagVehicle("v", tau=0.3), str(tmp_path / "v.fmu"), fmi_version=2, interface="cs", sample_time=0.1)
    b = FmuBlock("f", path=p)
    s = b.compiled()
    assert type(s) is BlackBoxLayout and not (s.is_affine or s.time_varying or s.uses_theta)
    # LagVehicle (components/vehicles.py): inputs accel, disturbance; outputs position, velocity, acceleration
    assert not hasattr(s, "out_fn") and (s.n_u, s.n_y, s.n_cont) == (2, 3, 3)
    assert s.feedthrough == {n: () for n in b.outputs}     # the exported lag: no direct feedthrough
    eng = _Engine(_diagram(b), record=[], method="blockwise")
    g = next(g for g in eng.groups if g.names == ["f"])
    assert isinstance(g, ExternalGroup) and isinstance(g.stepper, FmuGroup)
    g.close()


@pytest.mark.parametrize("topo,method", [("thesis/ch2_predecessor.toml", "auto"),
                                         ("thesis/ch2_predecessor.toml", "blockwise"),
                                         ("thesis/ch5_second_order.toml", "exact"),
                                         ("thesis/ch6_uav_mesh_leader.toml", "auto")])
def test_master_and_linearizer_read_one_step_order(topo, method, monkeypatch):
    d = mf.load(str(ROOT / "topologies" / topo))
    order = step_order(d, method)
    eng = _Engine(d, record=[], method=method)
    assert [tuple(g.names) for g in eng.passes] == list(order.passes)
    exact = [n for g in eng.exact.groups for n in g.names] if eng.exact is not None else []
    assert set(exact) <= set(order.exact) and eng.method == order.method
    # the linearizer's hold semantics come from the same function (called, not re-derived)
    seen = []

    def spy(diagram, m="auto"):
        seen.append(m)
        return step_order(diagram, m)
    monkeypatch.setattr(_held_step, "step_order", spy)
    mf.linearize(d, method=method, discrete=True)
    assert seen and set(seen) == {method}
    assert _cosim_engine.step_order is step_order


def test_the_exact_set_is_decided_in_one_place():
    # which blocks form the exact LTI set is decided by the step order alone (interconnect defines the pieces)
    for f in sorted((ROOT / "solvers").rglob("*.py")):
        if f.name in ("_step_order.py", "interconnect.py"):
            continue
        for node in ast.walk(ast.parse(f.read_text())):
            name = node.id if isinstance(node, ast.Name) else node.attr if isinstance(node, ast.Attribute) else None
            assert name not in ("EXACT_STATE_LIMIT", "is_lti_continuous"), \
                f"{f.name}:{node.lineno} reads {name}: ask _step_order.step_order"
