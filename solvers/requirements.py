"""Communication requirements: the largest loss probability that keeps a performance budget.

The thesis answers "how reliable must the network be?" by reading curves
(Figs 4.4, 5.5, 6.9).  This module answers it directly: with γ(p, T) the
certified H∞ norm of the formation at loss probability p and sample time T,
and a budget K on its growth over the ideal network, find

    p_max(T) = the first p at which γ(p, T) rises above K · γ(0, T).

Why a test at the budget is enough
----------------------------------
Deciding "γ(p) < ℓ" at one level ℓ does not need γ(p):

* **meets** — a matrix G ≻ 0 satisfying the *strict* Theorem 5.3 inequality at
  γ = ℓ (the perturbed Riccati solution, checked in long double against a
  rounding bound: :func:`~meshflight.solvers._hinf_certificate.upper_certificate`)
  proves ‖S‖∞ < ℓ; with one mode the symplectic pencil does;
* **fails** — a disturbance whose certified gain exceeds ℓ (the policy at
  which the Newton test at ℓ broke down, then value iteration from it:
  :func:`~meshflight.solvers._hinf_certificate.lower_witness`), or a loop that
  is not second-moment stable (γ = ∞), proves ‖S‖∞ > ℓ;
* **undecided** — neither: γ(p) is within the certificates' resolution of ℓ.
  The full certified norm (:func:`~meshflight.solvers.mjls.hinf_norm`) is then
  tried; if its bracket still straddles ℓ the point stays undecided and the
  search reports a bracket on p instead of a number.

The reference γ(0) is itself only known within its certified bracket
[γ₀⁻, γ₀⁺], so "meets" is tested at K·γ₀⁻ and "fails" at K·γ₀⁺: both
verdicts hold for the true γ(0).

The search on p
---------------
γ(p) need not be monotone (Fig 6.9: the UAV mesh with leader information
is worse at p = 0.8 than at p = 1), so :func:`max_loss` first scans a grid
of p upwards and stops at the first certified failure, then bisects between
the last point that meets and that failure.  ``p_max`` is the last p
certified to meet (a safe answer); ``bracket`` = [p_max, first failure].
Grid points below p_max are certified too; between them γ is not proven to
stay below the budget (a dip-and-rise finer than the grid is not excluded).
"""
from __future__ import annotations

import math
import sys
import types
from typing import Any, Callable, Sequence

import numpy as np

from meshflight.components.errors import AnalysisError

__all__ = ["budget_test", "max_loss", "frontier", "requirements", "bit_rate_frontier", "estimation_bound"]

from ._budget_test import FAILS, FULL_STATES, MEETS, UNDECIDED, budget_test  # noqa: F401  (re-exported)
from ._loss_search import max_loss  # noqa: F401


def _model_fn(m, channel: str | None):
    """p ↦ the model at loss probability p (the sweep's reduction reused for the mode MJLS)."""
    from .mjls_links import IndependentLinksMJLS
    if isinstance(m, IndependentLinksMJLS):
        return lambda p: m.with_loss_probability(p, channel)
    from .sweep import _Models
    return _Models(m, channel).at


def _certified_norm(m, tol):
    import warnings
    from .hinf import HinfWarning, hinf_norm
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HinfWarning)
        return hinf_norm(m, tol=tol)


def _hint(prev: dict | None, p_tol: float) -> tuple[float, float] | None:
    """The previous sample time's bracket, widened (×0.7 below, ×1.4 above): where to look first."""
    if not prev or prev.get("p_max") is None or prev["bracket"][1] is None or prev["status"] == "all_p":
        return None
    return 0.7 * prev["p_max"], min(1.0, 1.4 * prev["bracket"][1] + p_tol)


def _frontier_row(T: float, m, opts: dict, hint: tuple[float, float] | None = None) -> dict:
    """p_max at one sample time: the reference norm, the search, the certified γ at p_max."""
    at = _model_fn(m, opts["channel"])
    p_ref = 0.0 if opts["reference"] == "ideal" else 1.0
    ref = _certified_norm(at(p_ref), opts["tol"])
    lo0, hi0 = (float(v) for v in ref.bracket)
    K = opts["budget"]
    row: dict[str, Any] = dict(T=float(T), reference=opts["reference"], gamma_ref=float(ref),
                               gamma_ref_bracket=[lo0, hi0], level=K * lo0, fail_level=K * hi0)
    if not (lo0 > 0 and math.isfinite(hi0)):
        if ref.status == "not_sms" and opts["reference"] == "fallback":
            reason = ("never receiving (p = 1) the formation is not second-moment stable (γ = ∞): the link pays "
                      "at every p where the loop is SMS, and no finite budget over γ(1) exists")
            status = "fallback_not_sms"
        else:
            reason, status = f"the reference norm at p = {p_ref:g} is not certified ({ref.status})", \
                "reference_uncertified"
        row.update(p_max=None, bracket=[None, None], status=status, reason=reason,
                   gamma_at_p_max=None, gamma_bracket=None, tests=0)
        return row
    top = 1.0 if opts["reference"] == "ideal" else 1.0 - opts["p_tol"]
    res = max_loss(at, K * lo0, fail_level=K * hi0, p_tol=opts["p_tol"], grid=opts["grid"],
                   p_range=(0.0, top), tol=opts["tol"], witness_steps=opts.get("witness_steps"), hint=hint)
    row.update(p_max=res["p_max"], bracket=res["bracket"], status=res["status"], undecided=res["undecided"],
               tests=len(res["tests"]), log=res["tests"])
    if res["p_max"] is not None and opts["gamma_at_p_max"]:
        g = _certified_norm(at(res["p_max"]), opts["tol"])
        row.update(gamma_at_p_max=float(g), gamma_bracket=[float(v) for v in g.bracket], gamma_status=g.status)
    else:
        row.update(gamma_at_p_max=None, gamma_bracket=None)
    return row


def _frontier_chunk(piece, opts, on_row) -> list[dict]:
    """Sample times of one piece in order, each search hinted by the previous row's bracket."""
    rows: list[dict] = []
    for T, m in piece:
        rows.append(_frontier_row(T, m, opts, _hint(rows[-1] if rows else None, opts["p_tol"])))
        on_row(rows[-1])
    return rows


#: sample times per piece of the frontier: hinted searches within a piece, pieces in parallel
FRONTIER_PIECE = 4


def frontier(models: Sequence[tuple[float, Any]], budget: float, *, reference: str = "ideal",
             channel: str | None = None, p_tol: float = 5e-4, grid: int = 6, tol: float = 1e-4,
             gamma_at_p_max: bool = True, executor: Any = None,
             progress: Callable[[int, int, dict], None] | None = None) -> list[dict]:
    """p_max at each sample time, from models already linearized there.

    Parameters
    ----------
    models : sequence of (float, MJLS)
        (T, the formation's MJLS sampled at T) pairs.
    budget : float
        K: γ(p, T) may grow to K times the reference γ(p_ref, T).
    reference : {"ideal", "fallback"}
        ``"ideal"``: the reference is p = 0 (the loss-free network; K ≥ 1
        expected); ``"fallback"``: p = 1 (the formation that never receives
        the lossy links), searched on [0, 1 − p_tol] — with K = 1 the answer
        is the p at which losing packets becomes worse than having no link
        (the crossover of the thesis' Fig 6.9).
    channel : str, optional
        Vary only this channel's loss probability.
    p_tol, grid, tol
        See :func:`max_loss`.
    gamma_at_p_max : bool
        Also compute the certified γ at p_max (one full norm a sample time).
    executor : optional
        Where the sample times run (:func:`meshflight.solvers.executors.run`):
        pieces of FRONTIER_PIECE consecutive sample times, each searched from
        the previous one's bracket; the split depends on the sample times only,
        so the rows do not depend on the executor.
    progress : callable, optional
        ``progress(done, total, row)``.

    Returns
    -------
    list of dict
        One row per sample time: ``T``, ``p_max``, ``bracket`` (on p),
        ``status`` (see :func:`max_loss`, or ``"reference_uncertified"``, or
        ``"fallback_not_sms"`` when the p = 1 reference is not SMS),
        ``gamma_at_p_max`` and ``gamma_bracket`` (its certified bracket),
        ``gamma_ref`` / ``gamma_ref_bracket``, ``level`` / ``fail_level``
        (the γ thresholds tested), ``tests`` and ``log``.
    """
    from .executors import run
    if reference not in ("ideal", "fallback"):
        raise AnalysisError(f"reference must be 'ideal' or 'fallback', got {reference!r}")
    if not (isinstance(budget, (int, float)) and math.isfinite(budget) and budget > 0):
        raise AnalysisError(f"budget must be a positive number, got {budget!r}")
    if reference == "ideal" and budget < 1:
        raise AnalysisError(f"budget {budget:g} < 1: no loss rate can beat the ideal network's own norm")
    if not (0 < p_tol < 0.5):
        raise AnalysisError(f"p_tol must lie in (0, 0.5), got {p_tol!r}")
    opts = dict(budget=float(budget), reference=reference, channel=channel, p_tol=float(p_tol), grid=int(grid),
                tol=float(tol), gamma_at_p_max=bool(gamma_at_p_max))
    return run(_frontier_chunk, list(models), opts, executor=executor, progress=progress, piece=FRONTIER_PIECE)


def default_sample_times(T0: float) -> list[float]:
    """Five sample times around the topology's own: T0 × (1/4, 1/2, 1, 2, 4)."""
    return [float(T0) * f for f in (0.25, 0.5, 1.0, 2.0, 4.0)]


def requirements(diagram, budget: float, sample_times: Sequence[float] | None = None, *,
                 reference: str = "ideal", channel: str | None = None, p_tol: float = 5e-4, grid: int = 6,
                 tol: float = 1e-4, packet_bits: float | None = None, sender: str | None = None,
                 executor: Any = None, progress: Callable[[int, int, dict], None] | None = None) -> dict:
    """The (T, p_max) frontier of a formation: which loss rates and sample times meet a budget.

    Parameters
    ----------
    diagram : Diagram
        A loaded topology with lossy channels and an ``[analysis]`` table.
    budget : float
        K in γ(p, T) ≤ K · γ(reference, T).
    sample_times : sequence of float, optional
        Default :func:`default_sample_times` of the topology's sample time.
    reference, channel, p_tol, grid, tol, executor, progress
        See :func:`frontier`.
    packet_bits : float, optional
        Bits per packet b: each row also gets the bit rate R = b / T.
    sender : str, optional
        With ``packet_bits``: the block whose state the packets carry; the
        result gets ``estimation`` (:func:`estimation_bound`) over the rates.

    Returns
    -------
    dict
        ``budget``, ``reference``, ``sample_times``, ``frontier`` (the rows of
        :func:`frontier`, each with ``rate`` when ``packet_bits`` is given),
        ``all_p`` (True when the budget is met at every p for every T).
    """
    from meshflight.topologies.rebuild import with_sample_time
    from .linearize import linearize
    Ts = default_sample_times(diagram.sample_time) if sample_times is None else [float(t) for t in sample_times]
    if not Ts or any(not (math.isfinite(t) and t > 0) for t in Ts):
        raise AnalysisError(f"sample times must be positive numbers, got {sample_times!r}", file=diagram.source)
    if packet_bits is not None and not (math.isfinite(packet_bits) and packet_bits > 0):
        raise AnalysisError(f"packet bits must be a positive number, got {packet_bits!r}", file=diagram.source)
    if sender is not None and packet_bits is None:
        raise AnalysisError("the estimation bound of a sender needs packet_bits (--packet-bits)", file=diagram.source)
    Ts = sorted(set(Ts))
    est = None
    if sender is not None:       # checked before the long part
        R = np.geomspace(0.5 * packet_bits / Ts[-1], 2.0 * packet_bits / Ts[0], 200)
        est = estimation_bound(diagram, sender, packet_bits, R)
    models = []
    for T in Ts:
        d = diagram if math.isclose(T, diagram.sample_time, rel_tol=1e-12) else with_sample_time(diagram, T)
        models.append((T, linearize(d)))
    rows = frontier(models, budget, reference=reference, channel=channel, p_tol=p_tol, grid=grid, tol=tol,
                    executor=executor, progress=progress)
    for r in rows:
        if packet_bits is not None:
            r["rate"] = float(packet_bits) / r["T"]
    return dict(budget=float(budget), reference=reference, sample_times=Ts, packet_bits=packet_bits,
                frontier=rows, all_p=all(r["status"] == "all_p" for r in rows), source=diagram.source,
                estimation=est)


def estimation_bound(diagram, sender: str, packet_bits: float, rates) -> dict:
    """The §4.5 limit of estimating ``sender``'s state from packets of ``packet_bits`` bits (Fig 4.4).

    A receiver that gets the sender's full state every T = B / R seconds,
    each packet lost with probability p, can keep a bounded estimation error
    (and so can a controller that needs it) only if p ρ(e^{A_c T})² < 1
    (Theorem 4.3 with full-state measurement), A_c the sender's own
    continuous-time dynamics (its Jacobian at its initial state, inputs held).
    A stable or marginally stable sender gives p_max = 1 at every rate: the
    limit only binds for unstable senders.

    Parameters
    ----------
    diagram : Diagram
    sender : str
        The block whose state the packets carry.
    packet_bits : float
        Bits per packet B.
    rates : array_like
        Bit rates R [bit/s].

    Returns
    -------
    dict
        ``sender``, ``rates``, ``p_max`` (lists), ``eigenvalues`` of A_c.
    """
    from meshflight.components.errors import TopologyError
    from ._block_models import block_model
    from .estimation import feasible_region
    b = diagram.blocks.get(sender)
    if b is None:
        raise TopologyError(f"no block {sender!r} to take the estimation bound from", file=diagram.source,
                            block=sender)
    if b.n_cont == 0:
        raise TopologyError(f"block {sender!r} has no continuous states: the §4.5 bound needs its "
                            "continuous-time dynamics", file=diagram.source, block=sender)
    A_c = np.asarray(block_model(diagram, b, 0)[0]["Acc"], dtype=float)
    reg = feasible_region(A_c, bits=1, n=1, rates=np.asarray(rates, dtype=float) / float(packet_bits))
    return dict(sender=sender, rates=[float(r) for r in np.asarray(rates, dtype=float)],
                p_max=[float(v) for v in reg.p_max],
                eigenvalues=[complex(v) for v in np.linalg.eigvals(A_c)])


def bit_rate_frontier(result: dict) -> list[dict]:
    """The frontier of :func:`requirements` over bit rate: ``{rate, T, p_max, bracket}`` by increasing R."""
    if result.get("packet_bits") is None:
        raise AnalysisError("the bit-rate view needs packet_bits (--packet-bits)")
    rows = [dict(rate=r["rate"], T=r["T"], p_max=r["p_max"], bracket=r["bracket"], status=r["status"])
            for r in result["frontier"]]
    return sorted(rows, key=lambda r: r["rate"])


class _CallableModule(types.ModuleType):
    """``mf.solvers.requirements(diagram, budget, ...)`` calls :func:`requirements` (the issue's spelling),
    while ``from meshflight.solvers.requirements import frontier`` keeps working."""

    def __call__(self, *args, **kwargs):
        return requirements(*args, **kwargs)


sys.modules[__name__].__class__ = _CallableModule
