"""Generalized plants (Eq 5.9) extracted from topologies whose controller slot is left open.

The topology names the slot in a ``[synthesis]`` table::

    [synthesis]
    controls = ["v2.accel"]                      # open inputs u the controller will drive
    measurements = ["ch.y", "meas2.y"]           # signals y the controller reads

and the exogenous inputs w and performance outputs z in ``[analysis]``.
The diagram is linearized with inputs [w; u] and outputs [z; y], one mode per
channel state (the co-simulation's discretization), and split into
(A, B₁, B₂, C₁, D₁₁, D₁₂, C₂, D₂₁) per mode.
"""
from __future__ import annotations

import numpy as np

from meshflight.components.errors import AnalysisError

from .linearize import _resolve, linearize, with_loss_probability


def generalized_plant(diagram, p: float | None = None, *, channel: str | None = None):
    """The Eq 5.9 plant of a diagram with an open controller slot.

    Parameters
    ----------
    diagram : Diagram
        With a ``[synthesis]`` table and ``[analysis]`` inputs/outputs.
    p : float, optional
        Loss probability of the Bernoulli channels (default: their own).

    Returns
    -------
    GeneralizedPlant
        ``mode_names`` from the channel modes; ``.signals`` records the names
        of w, u, z and y.

    Raises
    ------
    AnalysisError
        Without a ``[synthesis]`` table, with a slot that does not exist, with
        D₂₂ ≠ 0 (Theorem 5.4 does not cover it) or non-i.i.d. modes.
    """
    from .synthesis import GeneralizedPlant
    d = diagram.build()
    syn = d.synthesis
    controls, meas = list(syn.controls), list(syn.measurements)
    if not controls or not meas:
        raise syn.error(AnalysisError, "controls" if not controls else "measurements",
                        "synthesis needs a [synthesis] table with 'controls' (the open input ports the "
                        "controller drives) and 'measurements' (the signals it reads)", file=d.source)
    sig = _resolve(d, None, None)
    if not sig.inputs or not sig.outputs:
        raise AnalysisError("synthesis needs [analysis] inputs (w) and outputs (z)", file=d.source)
    m = linearize(d, inputs=sig.inputs + controls,
                  outputs=[{"signal": r, "weight": w.tolist()} for r, w in zip(sig.outputs, sig.weights)] + meas)
    if p is not None:
        m = with_loss_probability(m, p, channel)
    size = lambda ref: d.blocks[ref.split(".")[0]].port(ref.split(".")[1]).size
    nw = sum(size(r) for r in sig.inputs)
    nz = sum(size(r) for r in sig.outputs)
    A, B1, B2, C1, D11, D12, C2, D21 = [], [], [], [], [], [], [], []
    for k in range(m.n_modes):
        B, C, D = m.B[k], m.C[k], m.D[k]
        if np.any(np.abs(D[nz:, nw:]) > 1e-12):
            bad = [meas[i] for i in range(len(meas))]
            raise AnalysisError(f"the measurements {', '.join(bad)} depend directly on the controls (D22 ≠ 0), "
                                "which Theorem 5.4 does not cover; measure a state or insert a delay",
                                file=d.source)
        A.append(m.A[k]); B1.append(B[:, :nw]); B2.append(B[:, nw:])
        C1.append(C[:nz]); C2.append(C[nz:]); D11.append(D[:nz, :nw]); D12.append(D[:nz, nw:])
        D21.append(D[nz:, :nw])
    if not m.is_iid:
        raise AnalysisError("Theorem 5.4 needs i.i.d. modes (p_ij = p_j): use Bernoulli channels", file=d.source)
    return GeneralizedPlant(A, B1, B2, C1, D11, D12, C2, D21, m.P[0], m.dt,
                            mode_names=[lab for lab in m.mode_labels],
                            signals={"w": m.input_names[:nw], "u": m.input_names[nw:], "z": m.output_names[:nz],
                                     "y": m.output_names[nz:]}, channels=m.channels)
