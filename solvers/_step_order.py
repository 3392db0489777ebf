"""The order of one communication step: what is evaluated when and what is held — for the master and the linearizer.

One definition, read by both sides of the agreement "an MJLS prediction and a
Monte Carlo co-simulation of the same diagram agree":

* **Feedthrough order** (:attr:`StepOrder.passes`): the outputs at t_k are
  evaluated level by level of direct feedthrough (``Diagram.levels``,
  Gauss–Seidel), the identical blocks of a level (equal :func:`batch_key`) as
  one batch.  The co-simulation master steps these passes; the linearizer's
  operating point is one evaluation of them (``_block_models._operating_point``),
  and its algebraic output solve is the same elimination written as one
  sparse solve.
* **Hold** (:attr:`StepOrder.exact`): the blocks advanced as one exact LTI
  system over [t_k, t_k + h] — affine, time invariant, single-mode,
  continuous (``interconnect.is_lti_continuous``) and not stepping itself
  (:func:`steps_itself`), when ``method`` is
  ``"exact"``, or ``"auto"`` with at most ``EXACT_STATE_LIMIT`` states —
  with every other signal zero-order held and time-only sources first-order
  held.  Every other continuous block is advanced alone with its inputs held
  (:attr:`StepOrder.alone`); discrete states are updated from the signals of
  t_k.  The master builds its ``ExactLTI`` from this set and the linearizer's
  ``held_step`` its exponentiated rows.
"""
from __future__ import annotations

from functools import cached_property

from meshflight.components.stepping import SelfStepping

from .interconnect import EXACT_STATE_LIMIT, is_lti_continuous

METHODS = ("auto", "exact", "blockwise")


class StepOrder:
    """Evaluation and hold order of one communication step of a built diagram (see the module docstring).

    Parameters
    ----------
    diagram : Diagram
        The diagram (built here if it is not yet).
    method : {"auto", "exact", "blockwise"}
        The master's discretization (validated by the caller).

    Attributes
    ----------
    exact : tuple of str
        Blocks of the exact LTI set, in diagram order (empty: none).
    alone : tuple of str
        Continuous blocks outside that set, each advanced alone with its inputs held.
    method : str
        ``"exact"`` when the exact set is not empty, else ``"blockwise"``.
    """

    def __init__(self, diagram, method: str):
        self.diagram = d = diagram.build()
        lti = [b for b in d.blocks.values() if is_lti_continuous(b) and not steps_itself(b)]
        n_lti = sum(b.n_cont for b in lti)
        use = bool(n_lti) and (method == "exact" or (method == "auto" and n_lti <= EXACT_STATE_LIMIT))
        self.exact: tuple[str, ...] = tuple(b.name for b in lti) if use else ()
        inside = set(self.exact)
        self.alone: tuple[str, ...] = tuple(n for n, b in d.blocks.items() if b.n_cont and n not in inside)
        self.method = "exact" if self.exact else "blockwise"

    @cached_property
    def passes(self) -> tuple[tuple[str, ...], ...]:
        """Batches of identical blocks in direct-feedthrough order; a batch may recur (strongly connected blocks)."""
        d = self.diagram
        out = []
        for level in d.levels:
            for names in level:
                by_sig: dict[tuple, list[str]] = {}
                for n in names:
                    by_sig.setdefault(batch_key(d.blocks[n]), []).append(n)
                out.extend(tuple(batch) for batch in by_sig.values())
        return tuple(out)


def batch_key(block) -> tuple:
    """The key under which the master batches ``block`` with others of its level.

    Blocks evaluated through casadi maps (neither stepping themselves, nor
    affine and time invariant, nor a time-only source) batch by
    :meth:`~meshflight.components.base.Block.structure`: they share one compiled
    set and their parameter vectors are stacked.  The others batch by
    ``signature()`` (every dynamics parameter's value), since their batch shares
    one set of matrices or one external stepper.

    Parameters
    ----------
    block : Block

    Returns
    -------
    tuple
    """
    if steps_itself(block):
        return block.signature()
    cb = block.compiled()
    if cb.is_affine and not cb.time_varying:
        return block.signature()
    if cb.time_varying and not (cb.n_u or cb.n_cont or cb.n_disc) and block.n_modes == 1 and block.mode_of is None:
        return block.signature()            # tabulated once per batch (the sparse step shares its values)
    return ("structure",) + block.structure()


def steps_itself(block) -> bool:
    """True for a block the master steps through its own group (:class:`~meshflight.components.stepping.SelfStepping`).

    Such a block is never part of the exact LTI set, even when its dynamics are affine: it is
    advanced alone, with its inputs held.

    Parameters
    ----------
    block : Block

    Returns
    -------
    bool
    """
    return isinstance(block, SelfStepping) and block.steps_itself()


def step_order(diagram, method: str = "auto") -> StepOrder:
    """The :class:`StepOrder` of a diagram under the master's ``method``.

    Parameters
    ----------
    diagram : Diagram
    method : {"auto", "exact", "blockwise"}

    Returns
    -------
    StepOrder
    """
    return StepOrder(diagram, method)
