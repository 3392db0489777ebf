"""The Diagram: typed blocks, their connections, and the checks made once when it is built.

Connecting checks sizes and units at once; :meth:`Diagram.build` rejects
unconnected inputs and algebraic loops (listing the loop port by port) and
computes the evaluation order used by the co-simulation master and the
linearizer alike.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from meshflight.components import Block, describe_port
from meshflight.components.errors import AlgebraicLoopError, ConnectionError_, MeshflightError, TopologyError
from meshflight.components.signal_types import connection_problem

from .specs import AnalysisSpec, Origin, SynthesisSpec


def _units_compatible(a: str, b: str) -> bool:
    norm = lambda u: u.replace(" ", "").replace("^", "").replace("**", "")
    return not a or not b or norm(a) == norm(b)


@dataclass
class Formation:
    """What the diagram means as a formation (filled by patterns or a ``[formation]`` table).

    Attributes
    ----------
    kind : {"string", "mesh", "none"}
    pattern : str
        Name of the pattern that generated the diagram, if any.
    leader : dict
        ``{"name", "position", "input"}`` signal names of the leader.
    followers : list of dict
        In vehicle order: ``{"name", "spacing_error", "control", "position", "level", ...}``.
    info : dict
        Pattern parameters (N, spacing, λ, rows, cols, ...).
    """

    kind: str = "none"
    pattern: str = ""
    leader: dict = field(default_factory=dict)
    followers: list = field(default_factory=list)
    info: dict = field(default_factory=dict)


class Diagram:
    """A validated graph of blocks and connections.

    Parameters
    ----------
    sample_time : float
        Communication step of the co-simulation master (s).
    t_final : float, optional
        Default final time of a run (s).
    name : str
    source : str, optional
        File the diagram was loaded from (used in messages).
    """

    def __init__(self, sample_time: float = 0.01, t_final: float | None = None, name: str = "diagram",
                 source: str | None = None):
        self.name = name
        self.source = source
        self.sample_time = float(sample_time)
        self.t_final = t_final
        self.blocks: dict[str, Block] = {}
        self.connections: dict[tuple[str, str], tuple[str, str]] = {}
        self.lines: dict[Any, int] = {}
        #: the ``[analysis]`` table, typed (inputs w, outputs z with weights; the line of each key)
        self.analysis = AnalysisSpec(source=source)
        self.formation = Formation()
        self.meta: dict = {}
        #: inputs deliberately left open (a controller slot for synthesis); they read 0 in a run
        self.open_inputs: set[tuple[str, str]] = set()
        #: the ``[synthesis]`` table, typed (controls u, measurements y)
        self.synthesis = SynthesisSpec(source=source)
        #: what the loader built the diagram from (for :mod:`.rebuild`); None for a diagram built in code
        self.origin: Origin | None = None
        self._built = False

    # -- construction ------------------------------------------------------------
    def _err(self, cls, msg: str, *, line: int | None = None, block: str | None = None, port: str | None = None):
        return cls(msg, file=self.source, line=line, block=block, port=port)

    def add(self, block: Block, line: int | None = None) -> Block:
        """Add a block; its name must be new."""
        if block.name in self.blocks:
            raise self._err(TopologyError, f"duplicate block name {block.name!r}", line=line, block=block.name)
        self.blocks[block.name] = block
        if line:
            self.lines[block.name] = line
        self._built = False
        return block

    def _split(self, ref: str, line: int | None) -> tuple[str, str]:
        if not isinstance(ref, str) or ref.count(".") != 1:
            raise self._err(TopologyError, f"port reference {ref!r} must read 'block.port'", line=line)
        b, p = ref.split(".")
        if b not in self.blocks:
            raise self._err(TopologyError, f"connection names unknown block {b!r} in {ref!r}", line=line, block=b, port=p)
        return b, p

    def connect(self, src: str, dst: str, line: int | None = None) -> None:
        """Connect output ``src`` ("block.port") to input ``dst``; sizes, units and signal types must match
        (:mod:`meshflight.components.signal_types` says which types connect)."""
        sb, sp = self._split(src, line)
        db, dp = self._split(dst, line)
        try:
            out = self.blocks[sb].port(sp, "out")
            inp = self.blocks[db].port(dp, "in")
        except MeshflightError as e:
            raise self._err(TopologyError, e.detail, line=line, block=e.block, port=e.port) from None
        if out.size != inp.size:
            raise self._err(ConnectionError_, f"mismatched sizes connecting {describe_port(self.blocks[sb], out)} "
                            f"to {describe_port(self.blocks[db], inp)}", line=line, block=db, port=dp)
        if not _units_compatible(out.unit, inp.unit):
            raise self._err(ConnectionError_, f"mismatched units connecting {describe_port(self.blocks[sb], out)} "
                            f"to {describe_port(self.blocks[db], inp)}", line=line, block=db, port=dp)
        why = connection_problem(out, inp)
        if why is not None:
            raise self._err(ConnectionError_, f"mismatched types connecting {describe_port(self.blocks[sb], out)} "
                            f"to {describe_port(self.blocks[db], inp)}: {why}", line=line, block=db, port=dp)
        if (db, dp) in self.connections:
            prev = ".".join(self.connections[(db, dp)])
            raise self._err(ConnectionError_, f"{describe_port(self.blocks[db], inp)} is connected twice "
                            f"(from {prev!r} and from {src!r})", line=line, block=db, port=dp)
        self.connections[(db, dp)] = (sb, sp)
        if line:
            self.lines[(db, dp)] = line
        self._built = False

    # -- validation and ordering ------------------------------------------------------
    def build(self) -> "Diagram":
        """Check the diagram once and compute the evaluation order.

        Raises
        ------
        TopologyError
            For an unconnected (non-optional) input or a non-positive step.
        AlgebraicLoopError
            For a loop of direct-feedthrough ports, listed port by port.
        """
        if self._built:
            return self
        if not np.isfinite(self.sample_time) or self.sample_time <= 0:
            raise self._err(TopologyError, f"sample_time must be a positive number, got {self.sample_time}")
        if self.t_final is not None and (not np.isfinite(self.t_final) or self.t_final <= 0):
            raise self._err(TopologyError, f"t_final must be a positive number, got {self.t_final}")
        if not self.blocks:
            raise self._err(TopologyError, "the diagram has no blocks")
        for bname, blk in self.blocks.items():
            for pname, port in blk.inputs.items():
                if (bname, pname) not in self.connections and not port.optional \
                        and (bname, pname) not in self.open_inputs:
                    raise self._err(TopologyError, f"{describe_port(blk, port)} is not connected",
                                    line=self.lines.get(bname), block=bname, port=pname)
        for bname, blk in self.blocks.items():
            src = getattr(blk, "mode_of", None)
            if src is not None and (src not in self.blocks or self.blocks[src].n_modes < 2):
                raise self._err(TopologyError, f"block {bname!r} ({blk.type_name}) reads the mode of channel "
                                f"{src!r}, which is not a channel of the diagram",
                                line=self.lines.get(bname), block=bname)
        self._check_loops()
        self._order()
        self._built = True
        return self

    def _feeds(self) -> dict[tuple[str, str], list[tuple[str, str]]]:
        """Port graph: output port -> output ports that read it directly."""
        edges: dict[tuple[str, str], list[tuple[str, str]]] = {}
        for (db, dp), (sb, sp) in self.connections.items():
            ft = self.blocks[db].compiled().feedthrough
            for out, ins in ft.items():
                if dp in ins:
                    edges.setdefault((sb, sp), []).append((db, out))
        return edges

    def _check_loops(self) -> None:
        edges = self._feeds()
        color: dict = {}
        stack: list = []

        def visit(node):
            color[node] = 1
            stack.append(node)
            for nxt in edges.get(node, ()):
                if color.get(nxt) == 1:
                    cyc = stack[stack.index(nxt):] + [nxt]
                    raise self._err(AlgebraicLoopError, "algebraic loop: " + self._describe_loop(cyc) +
                                    "; break it with a block without direct feedthrough (a state or a delay)",
                                    block=nxt[0], port=nxt[1])
                if color.get(nxt) is None:
                    visit(nxt)
            stack.pop()
            color[node] = 2

        for node in list(edges):
            if color.get(node) is None:
                visit(node)

    def _describe_loop(self, cyc: list[tuple[str, str]]) -> str:
        parts = []
        for a, b in zip(cyc, cyc[1:]):
            # the input of b's block that is fed by a
            inp = next(dp for (db, dp), src in self.connections.items() if db == b[0] and src == a)
            parts.append(f"{a[0]}.{a[1]} -> {b[0]}.{inp}")
        return " -> ".join(p for p in parts) + f" -> {cyc[-1][0]}.{cyc[-1][1]}"

    def _order(self) -> None:
        """Block evaluation order by levels of direct feedthrough (Gauss–Seidel).

        Blocks on the same level do not read each other directly, so
        identical blocks of a level are evaluated as one batch.  Strongly
        connected groups of blocks (possible without a port-level loop) are
        evaluated as many times as they have members.
        """
        names = list(self.blocks)
        idx = {n: i for i, n in enumerate(names)}
        succ: list[set[int]] = [set() for _ in names]
        for (db, dp), (sb, sp) in self.connections.items():
            ft = self.blocks[db].compiled().feedthrough
            if any(dp in ins for ins in ft.values()):
                succ[idx[sb]].add(idx[db])
        comps = _tarjan(succ)
        comp_of = {v: c for c, members in enumerate(comps) for v in members}
        csucc = [set() for _ in comps]
        for v, ss in enumerate(succ):
            for w in ss:
                if comp_of[v] != comp_of[w]:
                    csucc[comp_of[v]].add(comp_of[w])
        # Tarjan yields components in reverse topological order
        topo = list(range(len(comps)))[::-1]
        level = [0] * len(comps)
        for c in topo:
            for d in csucc[c]:
                level[d] = max(level[d], level[c] + 1)
        self.levels: list[list[list[str]]] = []
        by_level: dict[int, list[int]] = {}
        for c in topo:
            by_level.setdefault(level[c], []).append(c)
        for lv in sorted(by_level):
            passes = []
            single = [names[v] for c in by_level[lv] if len(comps[c]) == 1 for v in comps[c]]
            if single:
                passes.append(sorted(single, key=idx.get))
            for c in by_level[lv]:
                if len(comps[c]) > 1:
                    members = sorted((names[v] for v in comps[c]), key=idx.get)
                    passes.extend([[m] for m in members] * len(members))
            self.levels.append(passes)

    def in_context(self, context) -> "Diagram":
        """This diagram evaluated at a :class:`~meshflight.components.context.ParameterContext`'s values.

        A shallow copy of the built diagram (connections, order, analysis
        shared) whose blocks are the context's views
        (:meth:`ParameterContext.view <meshflight.components.context.ParameterContext.view>`):
        no block is built again, nothing compiles, this diagram is unchanged.
        :func:`~meshflight.solvers.linearize.linearize` and
        :func:`~meshflight.solvers.cosim.simulate` take ``params=context``.

        Parameters
        ----------
        context : ParameterContext
            Of this diagram's blocks (:meth:`ParameterContext.of`).

        Returns
        -------
        Diagram
        """
        d = self.build()
        view = copy.copy(d)
        view.blocks = {n: context.view(b) for n, b in d.blocks.items()}
        return view

    # -- conveniences ------------------------------------------------------------------
    @property
    def is_discrete(self) -> bool:
        """True if any block has discrete states, is sampled or has a mode process."""
        return any(b.is_discrete or b.n_modes > 1 for b in self.blocks.values())

    @property
    def channels(self) -> list[Block]:
        """Blocks with a mode process (network channels), in diagram order."""
        return [b for b in self.blocks.values() if b.n_modes > 1]

    def upstream(self, roots, cut=()) -> set[str]:
        """Blocks that feed the blocks ``roots`` through connections, not crossing the outputs in ``cut``."""
        cut = set(cut)
        feeders: dict[str, set[str]] = {}
        for (db, _dp), (sb, spn) in self.connections.items():
            if f"{sb}.{spn}" not in cut:
                feeders.setdefault(db, set()).add(sb)
        seen: set[str] = set()
        todo = list(roots)
        while todo:
            b = todo.pop()
            if b in seen:
                continue
            seen.add(b)
            todo.extend(feeders.get(b, ()))
        return seen

    def signal(self, ref: str) -> tuple[Block, Any]:
        """Resolve ``"block.port"`` to (block, port), output first."""
        b, p = self._split(ref, None)
        return self.blocks[b], self.blocks[b].port(p)

    def describe(self) -> str:
        """A human-readable listing of blocks and connections."""
        self.build()
        lines = [f"diagram {self.name!r}: {len(self.blocks)} blocks, {len(self.connections)} connections, "
                 f"step {self.sample_time:g} s" + (f", t_final {self.t_final:g} s" if self.t_final else "")]
        if self.formation.kind != "none":
            lines.append(f"formation: {self.formation.kind} ({self.formation.pattern}), "
                         f"{len(self.formation.followers)} followers")
        for n, b in self.blocks.items():
            ins = ", ".join(f"{p}<-{'.'.join(self.connections[(n, p)])}" if (n, p) in self.connections
                            else f"{p}<-(default {b.inputs[p].default:g})" for p in b.inputs)
            states = f" [{b.n_cont} cont, {b.n_disc} disc states]" if (b.n_cont or b.n_disc) else ""
            lines.append(f"  {n} ({b.type_name}){states}" + (f": {ins}" if ins else ""))
        return "\n".join(lines)


def _tarjan(succ: list[set[int]]) -> list[list[int]]:
    """Strongly connected components (iterative Tarjan), reverse topological order."""
    index: dict[int, int] = {}
    low: dict[int, int] = {}
    on: set[int] = set()
    stack: list[int] = []
    out: list[list[int]] = []
    counter = 0
    for root in range(len(succ)):
        if root in index:
            continue
        work = [(root, iter(sorted(succ[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            advanced = False
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(succ[w]))))
                    advanced = True
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            if advanced:
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                out.append(comp)
    return out
