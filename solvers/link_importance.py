"""Which links matter: the H∞ norm of a formation with independent links, link by link.

For a moment form with k independent Bernoulli links (:class:`~.mjls_links.IndependentLinksMJLS`,
θ_i = 1 received, loss probability p_i) :func:`link_ranking` computes, at an
operating point p,

* γ(p) — the certified norm there, and ∂γ/∂p_i for every link by the
  envelope theorem (:mod:`._link_envelope`: one Riccati solution near the
  fold of the i.i.d. bounded real lemma serves all k links);
* for each link, γ with that link ideal (p_i = 0) and always lost (p_i = 1),
  the other links at their operating p — 2k certified norms;

and ranks the links.  Every γ is a :func:`~.hinf.hinf_norm` result and keeps
its certified bracket and status; a point whose certificate fails says so in
its row.  The 2k + 1 norms run through the sweep engine
(:func:`~.executors.run`, one point per job, hints fixed before the jobs
start), so serial, process-pool and Dask runs give the same numbers.

:func:`upgrade_frontier` answers the converse, "upgrade these links first":
the largest common p meeting a budget K·γ(ideal) when the k most important
links get an ideal radio, for k = 0 … n_links
(:func:`~.requirements.max_loss` at every k).

On the 3×3 UAV mesh with its eight leader links (topologies/examples/
uav_mesh_independent_links.toml, p = 0.2) the ranking puts the leader's two
neighbours of the first rank (v_1_2, v_2_1) first, then the diagonal v_2_2,
then the far corner last (docs/api.md, "Which links matter").
"""
from __future__ import annotations

import math
import warnings
from typing import Any, Callable

import numpy as np

from meshflight.components.errors import AnalysisError

from . import _link_envelope as _env
from .executors import run
from .hinf import HinfWarning, hinf_norm
from .mjls_links import IndependentLinksMJLS

__all__ = ["LinkRanking", "link_ranking", "dgamma_dp", "upgrade_frontier", "ranking_text"]

#: the fold diagnostics a derivative must meet to be called an ``estimate`` (else ``unreliable``)
FOLD_RHO = 1e-2          # 1 − ρ of the closed-loop second-moment operator at the lower point (~√offset)
FOLD_PSD = 1e-6          # negative part of X relative to its largest eigenvalue
FOLD_EXTRAPOLATION = 0.05   # |D* − D(γ just above)| / |D*|: a larger correction means the fold model is not met
_DECIDED = ("success", "not_sms")


class LinkRanking(list):
    """The rows of :func:`link_ranking` (most important first), with the operating point.

    Parameters
    ----------
    rows : list of dict
        One row per link.
    operating, ideal, budget, level, order : see Attributes

    Attributes
    ----------
    operating : dict
        ``p`` (per link), ``gamma``, ``bracket``, ``status`` at the operating
        point, ``dgamma_dp`` (per link, in the model's link order),
        ``derivative_status`` and the fold diagnostics ``fold``.
    ideal : dict or None
        γ with every link ideal (p = 0), when a budget was given.
    budget : float or None
        K.
    level : (float, float) or None
        K·γ(ideal) at both ends of γ(ideal)'s certified bracket: "meets" is
        proven against the lower, "fails" against the upper.
    order : str
        How the rows are ordered (see :func:`link_ranking`).
    """

    def __init__(self, rows, operating, ideal=None, budget=None, level=None, order="range"):
        super().__init__(rows)
        self.operating, self.ideal, self.budget, self.level, self.order = operating, ideal, budget, level, order

    def to_dict(self) -> dict:
        """JSON-ready: ``links`` (the rows), ``operating``, ``ideal``, ``budget``, ``level``, ``order``."""
        return dict(links=[dict(r) for r in self], operating=self.operating, ideal=self.ideal,
                    budget=self.budget, level=self.level, order=self.order)


def _norm_row(mp, tol, gamma0, witness_steps) -> dict:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HinfWarning)     # the row's status carries it
        r = hinf_norm(mp, tol=tol, gamma0=gamma0, witness_steps=witness_steps)
    row = dict(gamma=float(r), bracket=[float(b) for b in r.bracket], status=r.status)
    if r.status != "success":
        row["reason"] = r.detail.get("reason", "")
    return row, r


def _derivative(mp, r) -> dict:
    """∂γ/∂p_i at the operating point from the Riccati dual, with its diagnostics."""
    if not math.isfinite(float(r)):
        return dict(dgamma_dp=[math.nan] * mp.n_links, derivative_status="not_sms", fold=None)
    try:
        d = _env.riccati_derivative(mp, float(r), r.bracket[0])
    except (AnalysisError, np.linalg.LinAlgError, ValueError, RuntimeError) as e:
        return dict(dgamma_dp=[math.nan] * mp.n_links, derivative_status="failed", fold=dict(reason=str(e)))
    fold = dict(gamma=d["gamma"], bisection=d["fold"], gap=d["gap"], rho=d["rho"], psd_error=d["psd_error"],
                offsets=list(d["offsets"]), extrapolation=d["extrapolation"])
    ok = (1 - d["rho"] <= FOLD_RHO and d["psd_error"] <= FOLD_PSD and d["gap"] <= 1e-6
          and d["extrapolation"] <= FOLD_EXTRAPOLATION)
    if not ok:
        fold["reason"] = ("the worst disturbance is not a stationary second moment near the fold "
                          f"(1 − ρ = {1 - d['rho']:.2e}, PSD error {d['psd_error']:.1e}, gap {d['gap']:.1e}, "
                          f"extrapolation {d['extrapolation']:.1e})")
    return dict(dgamma_dp=[float(v) for v in d["dgamma_dp"]], derivative_status="estimate" if ok else "unreliable",
                fold=fold)


def _point_chunk(piece, context, on_row) -> list[dict]:
    """Sweep-engine chunk: each point is (kind, link index, p_i, γ hint)."""
    m, tol, witness_steps = context
    rows = []
    for kind, i, value, hint in piece:
        ps = m.loss_probabilities.copy()
        if kind == "ideal":
            ps[:] = 0.0
        elif kind == "link":
            ps[i] = value
        mp = m.with_loss_probability(ps)
        row, r = _norm_row(mp, tol, hint, witness_steps)
        row.update(kind=kind, link=i, value=value)
        if kind == "operating":
            row.update(_derivative(mp, r))
        rows.append(row)
        on_row(row)
    return rows


def _prepare(m, p):
    if not isinstance(m, IndependentLinksMJLS):
        raise AnalysisError("link_ranking needs the moment form of independent links (IndependentLinksMJLS: "
                            "a topology with [channel] links = \"independent\"); got " + type(m).__name__)
    if m.n_links == 0:
        raise AnalysisError("link_ranking: the model has no links", file=m.source)
    return m if p is None else m.with_loss_probability(p)


def _progress(progress, offset=0, total=None):
    """The engine's progress(done, n, row) shifted into one count over both phases of the ranking."""
    if not callable(progress):
        return None
    return lambda done, n, row: progress(offset + done, total or n, row)


def _verdict(br, level):
    """True when the certified γ⁺ ≤ K·γ(ideal)⁻, False when γ⁻ > K·γ(ideal)⁺, else None (undecided)."""
    if br[1] <= level[0]:
        return True
    if br[0] > level[1]:
        return False
    return None


def link_ranking(m, p=None, *, budget: float | None = None, tol: float = 1e-4, executor: Any = None,
                 progress: Callable[[int, int, dict], None] | None = None,
                 witness_steps: int | None = None) -> LinkRanking:
    """Rank the independent links of a moment form by their effect on the H∞ norm.

    Importance is the **range** Δ_i = γ(p_i = 1) − γ(p_i = 0), the other links
    at their operating p: what link i is worth between no radio and a perfect
    one.  It is made of certified norms only (its certified interval is
    ``range_bracket``), it is what the upgrade question changes (p_i → 0), and
    it stays meaningful where γ is far from linear in p_i (an infinite
    γ(p_i = 1) — the formation is not SMS without that link — ranks first).
    Ties are broken by ∂γ/∂p_i.  The derivative is reported beside it
    (``derivative_rank``): a first-order, local measure at p from the
    near-fold Riccati dual (:mod:`._link_envelope`), not certified; both
    orders agree on the shipped examples up to the order within pairs of
    mirror-image links of the mesh, whose numbers are equal to rounding.

    Parameters
    ----------
    m : IndependentLinksMJLS
        From :func:`meshflight.linearize` of a topology with independent links.
    p : float or sequence of float, optional
        The operating point (one p for all links or one per link); default the
        model's own loss probabilities.
    budget : float, optional
        K: each row then says whether γ(p_i = 0) and γ(p_i = 1) meet K·γ(ideal)
        (γ(ideal): every link ideal), as certified (True/False) or undecided (None).
    tol : float
        Relative tolerance of every certified γ (:func:`~.hinf.hinf_norm`).
    executor : None, "processes", int, Executor or dask Client
        Where the 2k + 1 (+1 with a budget) norms run (:func:`~.executors.run`);
        the numbers do not depend on it.
    progress : callable, optional
        ``progress(done, total, row)`` after each norm.
    witness_steps : int, optional
        Passed to :func:`~.hinf.hinf_norm` (its lower-bound witness budget).

    Returns
    -------
    LinkRanking
        A list of dicts, most important first: ``rank``, ``link`` (name),
        ``index``, ``p``, ``gamma_ideal``/``bracket_ideal``/``status_ideal``
        (p_i = 0), ``gamma_lost``/``bracket_lost``/``status_lost`` (p_i = 1),
        ``range`` (Δ_i), ``range_bracket``, ``dgamma_dp``, ``derivative_status``
        (``estimate``, ``unreliable``, ``failed``, ``not_sms``),
        ``derivative_rank``, ``certified`` (both norms ``success`` or ``not_sms``),
        ``order_certified`` (this row's certified range interval lies above the
        next row's), and with a budget ``meets_budget_ideal``/``meets_budget_lost``;
        ``.operating`` holds the operating point's γ and the derivatives.
    """
    m = _prepare(m, p)
    context = (m, float(tol), witness_steps)
    first = [("operating", None, None, None)] + ([("ideal", None, 0.0, None)] if budget is not None else [])
    total = len(first) + 2 * m.n_links
    head = run(_point_chunk, first, context, executor=executor, progress=_progress(progress, 0, total), piece=1)
    op = head[0]
    g = op["gamma"]
    der = op["dgamma_dp"]
    ps = m.loss_probabilities
    pts = []
    for i in range(m.n_links):       # first-order hints: tested by the search, never trusted
        d = der[i] if math.isfinite(der[i]) else 0.0
        ok = math.isfinite(g)
        pts.append(("link", i, 0.0, max(g - ps[i] * d, 1e-12) if ok else None))
        pts.append(("link", i, 1.0, g + (1 - ps[i]) * d if ok else None))
    rest = run(_point_chunk, pts, context, executor=executor, progress=_progress(progress, len(first), total),
               piece=1)
    ideal = head[1] if budget is not None else None
    level = None if ideal is None else (float(budget) * ideal["bracket"][0], float(budget) * ideal["bracket"][1])
    rows = [_link_row(m, i, rest[2 * i], rest[2 * i + 1], der[i], op["derivative_status"], level)
            for i in range(m.n_links)]
    _rank(rows)
    operating = dict(p=[float(v) for v in ps], gamma=g, bracket=op["bracket"], status=op["status"],
                     dgamma_dp=der, derivative_status=op["derivative_status"], fold=op["fold"])
    if "reason" in op:
        operating["reason"] = op["reason"]
    return LinkRanking(rows, operating, ideal, None if budget is None else float(budget), level)


def _link_row(m, i, lo_row, hi_row, d, dstatus, level) -> dict:
    row = dict(link=m.channels[i], index=i, p=float(m.loss_probabilities[i]),
               gamma_ideal=lo_row["gamma"], bracket_ideal=lo_row["bracket"], status_ideal=lo_row["status"],
               gamma_lost=hi_row["gamma"], bracket_lost=hi_row["bracket"], status_lost=hi_row["status"],
               dgamma_dp=float(d), derivative_status=dstatus)
    for key, r in (("ideal", lo_row), ("lost", hi_row)):
        if "reason" in r:
            row[f"reason_{key}"] = r["reason"]
    gl, gi = hi_row["gamma"], lo_row["gamma"]
    row["range"] = gl - gi if math.isfinite(gi) else math.nan
    bl, bi = hi_row["bracket"], lo_row["bracket"]
    row["range_bracket"] = [bl[0] - bi[1], bl[1] - bi[0]]
    # not_sms is a verdict (γ = ∞ by the second-moment test), not a failed certificate
    row["certified"] = lo_row["status"] in _DECIDED and hi_row["status"] in _DECIDED
    if level is not None:
        row["meets_budget_ideal"] = _verdict(bi, level)
        row["meets_budget_lost"] = _verdict(bl, level)
    return row


def _rank(rows: list[dict]) -> None:
    """Sort in place by range (then derivative), most important first; number the ranks."""
    def key(r):
        rg = r["range"] if not math.isnan(r["range"]) else -math.inf
        dd = r["dgamma_dp"] if math.isfinite(r["dgamma_dp"]) else -math.inf
        return (-rg, -dd)
    by_der = sorted(rows, key=lambda r: -(r["dgamma_dp"] if math.isfinite(r["dgamma_dp"]) else -math.inf))
    for k, r in enumerate(by_der, 1):
        r["derivative_rank"] = k
    rows.sort(key=key)
    for k, r in enumerate(rows, 1):
        r["rank"] = k
        nxt = rows[k] if k < len(rows) else None
        r["order_certified"] = None if nxt is None else bool(r["range_bracket"][0] > nxt["range_bracket"][1])


def _fmt(v, digits=5):
    if v is None:
        return "-"
    if isinstance(v, float) and math.isinf(v):
        return "inf"
    if isinstance(v, float) and math.isnan(v):
        return "nan"
    return f"{v:.{digits}g}"


def ranking_text(rows) -> str:
    """The ranking as a fixed-width table (``meshflight requirements TOPO --links``).

    Parameters
    ----------
    rows : LinkRanking or list of dict
        From :func:`link_ranking`.

    Returns
    -------
    str
        One line per link, most important first, then the operating point; a
        γ whose certificate did not reach ``success`` is marked ``*`` and a
        derivative that is not an ``estimate`` ``?``.
    """
    head = (f"{'rank':>4}  {'link':<14} {'p':>6}  {'gamma(p_i=0)':>13}  {'gamma(p_i=1)':>13}  "
            f"{'range':>10}  {'dgamma/dp_i':>11}  {'d-rank':>6}")
    lines = [head, "-" * len(head)]
    for r in rows:
        star = lambda s: " " if s in _DECIDED else "*"  # noqa: E731
        dq = " " if r["derivative_status"] == "estimate" else "?"
        lines.append(f"{r['rank']:>4}  {r['link']:<14} {r['p']:>6.3g}  "
                     f"{_fmt(r['gamma_ideal']):>12}{star(r['status_ideal'])}"
                     f"  {_fmt(r['gamma_lost']):>12}{star(r['status_lost'])}  {_fmt(r['range']):>10}"
                     f"  {_fmt(r['dgamma_dp']):>10}{dq}  {r['derivative_rank']:>6}")
    op = getattr(rows, "operating", None)
    if op is not None:
        lines.append(f"operating point: gamma = {_fmt(op['gamma'], 7)} in [{_fmt(op['bracket'][0], 7)}, "
                     f"{_fmt(op['bracket'][1], 7)}] ({op['status']}); derivative {op['derivative_status']}")
    if any(not r["certified"] for r in rows):
        lines.append("* certificate not reached to tol: only the bracket is certified (see the JSON)")
    if any(r["derivative_status"] != "estimate" for r in rows):
        lines.append("? the derivative is not a reliable first-order estimate (see operating.fold)")
    lines.append("order: by gamma(p_i=1) - gamma(p_i=0); dgamma/dp_i is a first-order estimate (envelope theorem)")
    return "\n".join(lines)


def dgamma_dp(m, p=None, *, method: str = "riccati", tol: float = 1e-4) -> dict:
    """∂γ/∂p_i of every link by the envelope theorem, by one of the two dual routes.

    Parameters
    ----------
    m : IndependentLinksMJLS
    p : float or sequence of float, optional
        Operating point (default the model's loss probabilities).
    method : {"riccati", "lmi"}
        ``"riccati"``: the Riccati game near its fold (scales like the H∞
        search); ``"lmi"``: the dual of the moment-form LMI from cvxpy + Clarabel
        (n ≲ 40; the independent cross-check).
    tol : float
        Tolerance of the certified γ the Riccati route starts from.

    Returns
    -------
    dict
        ``dgamma_dp`` (ndarray, link order), ``gamma`` (the route's γ: the
        fold's feasible end or the LMI optimum) and the route's diagnostics.
    """
    m = _prepare(m, p)
    if method == "lmi":
        d = _env.lmi_dual(m)
        return dict(dgamma_dp=_env.envelope_derivative(m, d["G"], d["Z"], d["gamma"]), gamma=d["gamma"],
                    status=d["status"])
    if method != "riccati":
        raise AnalysisError(f"dgamma_dp: unknown method {method!r}; use 'riccati' or 'lmi'")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HinfWarning)
        r = hinf_norm(m, tol=tol)
    out = _derivative(m, r)
    return dict(dgamma_dp=np.array(out["dgamma_dp"]), gamma=(out["fold"] or {}).get("gamma", float(r)),
                status=out["derivative_status"], fold=out["fold"])


class _CommonLoss:
    """model_at(p) for :func:`~.requirements.max_loss`: common p on every link but the upgraded (p = 0)."""

    def __init__(self, m, upgraded):
        self.m, self.upgraded = m, frozenset(upgraded)

    def __call__(self, p):
        return self.m.with_loss_probability([0.0 if i in self.upgraded else float(p) for i in range(self.m.n_links)])


def _upgrade_chunk(piece, context, on_row) -> list[dict]:
    from .requirements import max_loss
    m, (level, fail_level), p_tol, tol, names = context
    rows = []
    for k, upgraded in piece:
        r = max_loss(_CommonLoss(m, upgraded), level, fail_level=fail_level, p_tol=p_tol, tol=tol)
        row = dict(k=k, upgraded=[names[i] for i in upgraded], p_max=r["p_max"], bracket=r["bracket"],
                   status=r["status"])
        rows.append(row)
        on_row(row)
    return rows


def upgrade_frontier(m, rows, budget: float, *, p_tol: float = 1e-3, tol: float = 1e-4, executor: Any = None,
                     progress: Callable[[int, int, dict], None] | None = None) -> list[dict]:
    """"Upgrade these links first": the largest common p meeting the budget with the top k links ideal.

    For k = 0 … n_links the k most important links of ``rows`` get an ideal
    radio (p_i = 0) and every other link a common loss probability p;
    :func:`~.requirements.max_loss` finds the largest p whose certified H∞
    norm stays at or below K·γ(ideal), γ(ideal) the norm with every link ideal.

    Parameters
    ----------
    m : IndependentLinksMJLS
    rows : LinkRanking or list of dict
        From :func:`link_ranking` (its order decides which links are upgraded first).
    budget : float
        K ≥ 1.
    p_tol : float
        Width of each p_max bracket.
    tol : float
        Relative tolerance of the norms.
    executor, progress : optional
        As in :func:`link_ranking` (one k per job).

    Returns
    -------
    list of dict
        ``k``, ``upgraded`` (names), ``p_max``, ``bracket``, ``status`` (as
        :func:`~.requirements.max_loss`: ``certified``, ``all_p``, ``none``,
        ``undecided``), and ``level``/``gamma_ideal`` on every row.
    """
    m = _prepare(m, None)
    if not (isinstance(budget, (int, float)) and math.isfinite(budget) and budget >= 1):
        raise AnalysisError(f"upgrade_frontier: the budget K must be a number >= 1, got {budget!r}")
    ideal = getattr(rows, "ideal", None)
    if ideal is None:
        ideal, _ = _norm_row(m.with_loss_probability(0.0), tol, None, None)
    if ideal["status"] != "success":
        raise AnalysisError(f"upgrade_frontier: gamma(ideal) is not certified ({ideal.get('reason', '')})",
                            file=m.source)
    # γ(ideal) is known within its bracket [γ⁻, γ⁺]: "meets" is proven at K·γ⁻ and "fails" at K·γ⁺,
    # so both verdicts hold for the true K·γ(ideal) (as in requirements.frontier)
    level, fail_level = (float(budget) * b for b in ideal["bracket"])
    order = [r["index"] for r in rows]
    pts = [(k, tuple(order[:k])) for k in range(m.n_links + 1)]
    out = run(_upgrade_chunk, pts, (m, (level, fail_level), float(p_tol), float(tol), m.channels),
              executor=executor, progress=_progress(progress), piece=1)
    for r in out:
        r.update(level=level, fail_level=fail_level, gamma_ideal=ideal["gamma"],
                 gamma_ideal_bracket=ideal["bracket"])
    return out
