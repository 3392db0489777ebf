"""The co-simulation master's stepping protocol, and the markers of blocks that step or linearize themselves.

The master (:mod:`meshflight.solvers.cosim`) steps a diagram batch by batch:
identical blocks of one feedthrough level form one *stepped group*, and every
group answers the same two calls per communication step [t_k, t_k + h]:

* ``outputs(t_k, sig, theta)``: write the batch's outputs at t_k into the
  signal vector ``sig`` (its inputs, already in ``sig``, are those of t_k);
* ``advance(t_k, sig, theta)``: move the batch's states to t_k + h with the
  signals of t_k held (zero-order hold).

Optionally ``run_whole(...)`` runs the whole diagram in one call when every
batch is a group it can drive (compiled FMU groups); the default declines.

That is :class:`SteppedGroup`.  It has three implementations:

* **affine** — blocks affine in every mode, stepped by their exact
  zero-order-hold matrices (``AffineGroup`` in ``solvers/_cosim_groups.py``;
  the sparse step of ``solvers/_cosim_linear.py`` and the exact LTI set read
  the same matrices);
* **casadi** — any other block with symbolic dynamics, evaluated by its
  compiled casadi functions mapped over the batch, continuous states by a
  CVODES integrator (``CasadiGroup``, same module);
* **external** — blocks that step themselves: FMUs (``fmus.stepping.FmuGroup``)
  and the rigid-body R-50 with ``integrator = "rk4"``
  (:class:`~meshflight.components.uav_nonlinear.RK4Group`).

A block opts into the external path by deriving from :class:`SelfStepping`
and returning its group from :meth:`SelfStepping.stepped_group`; the master
asks ``isinstance(block, SelfStepping) and block.steps_itself()``, never
whether some method happens to exist.  A block without symbolic dynamics (an
FMU) derives from :class:`BlackBox`, which adds
:meth:`BlackBox.linearize_block` for the linearizer and the trim, and gives a
:class:`BlackBoxLayout` from ``compiled()`` instead of casadi functions.
"""
from __future__ import annotations

import abc

import numpy as np

__all__ = ["BlackBox", "BlackBoxLayout", "SelfStepping", "SteppedGroup"]


class SteppedGroup(abc.ABC):
    """A batch of identical blocks the co-simulation master steps (see the module docstring).

    ``sig`` is the master's signal vector (every output port, then the
    defaults of unconnected inputs); the batch reads its inputs at
    ``sig[in_idx]`` (one row per block) and writes its outputs to
    ``sig[out_idx]``.  ``theta`` holds the current mode of every channel.
    """

    @abc.abstractmethod
    def outputs(self, t: float, sig: np.ndarray, theta: np.ndarray) -> None:
        """Write the batch's outputs at time ``t`` into ``sig``.

        Parameters
        ----------
        t : float
            The communication instant t_k (s).
        sig : ndarray
            The signal vector; the batch's inputs of t_k are already in it.
        theta : ndarray
            Mode of every channel at t_k.
        """

    @abc.abstractmethod
    def advance(self, t: float, sig: np.ndarray, theta: np.ndarray) -> None:
        """Advance the batch's states from ``t`` to ``t + h`` with the signals of ``t`` held.

        Parameters
        ----------
        t : float
            The communication instant t_k (s).
        sig : ndarray
            The signal vector at t_k (outputs already evaluated).
        theta : ndarray
            Mode of every channel at t_k.
        """

    def close(self) -> None:
        """Release what the group holds outside Python (FMU instances); the default holds nothing."""

    def run_whole(self, passes: list, advancing: list, sig: np.ndarray, steps: int, rec: np.ndarray,
                  record_idx: np.ndarray, progress=None) -> int | None:
        """Run the whole diagram in one call, when every batch is a group this one can drive; else None.

        The master asks the first batch when every batch steps itself and no exact LTI set exists
        (``FmuGroup`` runs compiled FMU groups in one C loop, ``fmus/_fastrun.py``); the default
        declines, and the master steps.

        Parameters
        ----------
        passes : list of SteppedGroup
            Every batch's group in the master's output order (feedthrough passes).
        advancing : list of SteppedGroup
            The groups advanced after each step, in the master's order.
        sig : ndarray
            The master's signal vector (updated in place).
        steps : int
            Outputs are recorded at k = 0 … steps; states advance for k < steps.
        rec : ndarray
            (steps + 1, len(record_idx)) record, filled row by row.
        record_idx : ndarray
            Positions in ``sig`` of the recorded values.
        progress : callable, optional
            Called with the number of steps done.

        Returns
        -------
        int or None
            None: declined.  Else the rows recorded: ``steps + 1``, or k + 1 when a signal became
            non-finite at step k (``sig`` then holds that step's signals).
        """
        return None


class SelfStepping(abc.ABC):
    """A block whose batches may step themselves instead of through the master's casadi evaluation.

    Derive a :class:`~meshflight.components.base.Block` subclass from this
    too; the master then calls :meth:`stepped_group` for each batch of it for
    which :meth:`steps_itself` is true.
    """

    def steps_itself(self) -> bool:
        """True when the master must step this block through :meth:`stepped_group` (default: always)."""
        return True

    @abc.abstractmethod
    def stepped_group(self, blocks: list, h: float, in_idx: np.ndarray, out_idx: np.ndarray) -> SteppedGroup:
        """The group that steps a batch of blocks identical to this one.

        Parameters
        ----------
        blocks : list of Block
            The batch (this block's signature), in diagram order.
        h : float
            Communication step (s).
        in_idx : ndarray
            (len(blocks), n_u) positions of each block's inputs in the signal vector.
        out_idx : ndarray
            (len(blocks), n_y) positions of each block's outputs in the signal vector.

        Returns
        -------
        SteppedGroup
        """


class BlackBox(SelfStepping):
    """A block without symbolic dynamics (an FMU): it always steps itself and linearizes itself.

    Its ``compiled()`` gives a :class:`BlackBoxLayout` (ports, states,
    feedthrough), never casadi functions; the trim refuses it.
    """

    @abc.abstractmethod
    def linearize_block(self, xc: np.ndarray, xd: np.ndarray, u: np.ndarray, theta: int) -> dict:
        """Linear model at an operating point, in the matrices of ``CompiledBlock.affine``.

        Parameters
        ----------
        xc, xd : ndarray
            Continuous and discrete states of the operating point.
        u : ndarray
            The stacked inputs of the operating point.
        theta : int
            The mode the block reads.

        Returns
        -------
        dict
            ``Acc``, ``Acd``, ``Bc``, ``Adc``, ``Add``, ``Bd``, ``Cc``, ``Cd``, ``D`` (and
            optionally the offsets) plus ``method``, how the Jacobians were obtained.
        """


class BlackBoxLayout:
    """The structure of a block without symbolic dynamics: port layout, states and feedthrough.

    What the diagram builder (algebraic loops, feedthrough levels) and the
    master's layout read of every block; ``CompiledBlock`` carries the same
    fields beside its casadi functions.  A black box is not known to be
    affine, time varying or mode dependent, so the three flags are False and
    nothing treats it as an LTI or time-only block.

    Parameters
    ----------
    block : Block
        The block, set up (ports and states declared).
    feedthrough : dict
        For each output, the inputs it depends on directly.
    """

    is_affine = False
    time_varying = False
    uses_theta = False

    def __init__(self, block, feedthrough: dict):
        self.feedthrough = {n: tuple(v) for n, v in feedthrough.items()}
        self.n_u = sum(p.size for p in block.inputs.values())
        self.n_y = sum(p.size for p in block.outputs.values())
        self.n_cont, self.n_disc = block.n_cont, block.n_disc
        self.input_slices = _slices(block.inputs)
        self.output_slices = _slices(block.outputs)


def _slices(ports: dict) -> dict:
    """Each port's slice in the stacked vector of ``ports`` (declaration order)."""
    out, k = {}, 0
    for n, p in ports.items():
        out[n] = slice(k, k + p.size)
        k += p.size
    return out
