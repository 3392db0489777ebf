"""2-D mesh patterns of the thesis' Chapter 3 (registered into :data:`patterns.PATTERNS`).

A ``rows × cols`` mesh of identical MIMO vehicles ``v_i_j`` (1-based,
``v_1_1`` the leader, driven by ``lead``).  With positions p_ij ∈ ℝ^{n_p}
and the constant spacing vectors δ^R (``row_spacing``, to the left
neighbour in a row) and δ^C (``column_spacing``, to the neighbour above in a
column), the formation errors of Eq 3.1 are

    ε^R_ij = p_{i,j−1} − p_ij − δ^R   (j > 1),   ε^C_ij = p_{i−1,j} − p_ij − δ^C   (i > 1)

and the averaged error of §3.3 is e_ij = (ε^R_ij + ε^C_ij)/2.  **Boundary
vehicles** have one predecessor only and, as the thesis defines it (§3.3,
last paragraph), use that one error unaveraged: e_1j = ε^R_1j on the first
row, e_i1 = ε^C_i1 on the first column.  This is what makes Eqs 3.5–3.6
(errors propagate along the first row and column through T_o) and the
level-set identity E_ij = E_L, L = i + j − 2, hold.

``mesh_predecessor``         U_ij = K e_ij                                      (Eq 3.3)
``mesh_leader_predecessor``  U_ij = K_p e_ij + K_l (p_11 − p_ij − (i−1)δ^C − (j−1)δ^R)   (Eq 3.17)

with K_p = λK and K_l = (1−λ)K (§3.5; ``lambda`` defaults to 0.5, the
K_l = K_p = K/2 of Figs 3.8/3.9), or ``[leader_controller]`` = K_l given
explicitly, ``[controller]`` then being K_p.  Initial positions are
p_ij(0) = −(i−1)δ^C − (j−1)δ^R so every error starts at zero.

Blocks per follower (i, j): ``eR_i_j`` / ``eC_i_j`` (:class:`SpacingError`),
``e_i_j`` (the averaging :class:`Sum` for interior vehicles; the single
spacing sensor itself on the boundary), ``k_i_j`` (K or K_p), and for the
leader pattern ``el_i_j``, ``kl_i_j``, ``u_i_j`` (the sum of both controls).
"""
from __future__ import annotations

from meshflight.components.errors import TopologyError

from .patterns import Builder, _controller, bound_blocks, get, pattern, spec


def _vector(pat: dict, key: str, default, source: str | None) -> list[float]:
    v = pat.get(key, default)
    if (not isinstance(v, list) or not v
            or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in v)):
        raise TopologyError(f"[pattern] {key} must be a list of numbers (a spacing vector), got {v!r}",
                            file=source, where=("pattern", key))
    return [float(x) for x in v]


def _offset(i: int, j: int, dR: list, dC: list, scale: float = 1.0) -> list[float]:
    """(i−1)δ^C + (j−1)δ^R, the desired displacement of p_ij from p_11 (times ``scale``)."""
    return [scale * ((i - 1) * c + (j - 1) * r) for r, c in zip(dR, dC)]


def _leader_term(doc: dict, pat: dict, kind: str, ctype: str, cparams: dict, source: str | None):
    """λ and the leader-following controller (type, params, predecessor gain, leader gain), or (λ, None)."""
    lam = pat.get("lambda")
    if kind != "mesh_leader_predecessor":
        return lam, None
    if "leader_controller" in doc:
        kltype, klparams = spec(doc, "leader_controller", ctype, source)
        return lam, (kltype, klparams, 1.0, 1.0)
    lam = 0.5 if lam is None else lam
    if isinstance(lam, bool) or not isinstance(lam, (int, float)) or not 0.0 <= lam <= 1.0:
        raise TopologyError(f"[pattern] lambda must be a number in [0, 1], got {lam!r}", file=source,
                            where=("pattern", "lambda"))
    lam = float(lam)
    return lam, (ctype, cparams, lam, 1.0 - lam)


def _mesh_follower(b: Builder, i: int, j: int, kind: str, dR: list, dC: list, ctype: str, cparams: dict,
                   leader) -> dict:
    """Vehicle (i, j): its row/column spacing errors (averaged inside the mesh), controller(s), entry."""
    n = len(dR)
    me = f"v_{i}_{j}.position"
    errs = []
    if j > 1:
        b.block(f"eR_{i}_{j}", "SpacingError", spacing=dR)
        b.wire(f"v_{i}_{j - 1}.position", f"eR_{i}_{j}.ahead")
        b.wire(me, f"eR_{i}_{j}.own")
        errs.append(f"eR_{i}_{j}.e")
    if i > 1:
        b.block(f"eC_{i}_{j}", "SpacingError", spacing=dC)
        b.wire(f"v_{i - 1}_{j}.position", f"eC_{i}_{j}.ahead")
        b.wire(me, f"eC_{i}_{j}.own")
        errs.append(f"eC_{i}_{j}.e")
    if len(errs) == 2:
        b.block(f"e_{i}_{j}", "Sum", weights=[0.5, 0.5], size=n, unit="m")
        b.wire(errs[0], f"e_{i}_{j}.u1")
        b.wire(errs[1], f"e_{i}_{j}.u2")
        e = f"e_{i}_{j}.y"
    else:
        e = errs[0]          # boundary: the one defined error, unaveraged (§3.3)
    if kind == "mesh_predecessor":
        _controller(b, f"k_{i}_{j}", ctype, cparams)
        b.wire(e, f"k_{i}_{j}.u")
        control = f"k_{i}_{j}.y"
    else:
        kltype, klparams, gp, gl = leader
        _controller(b, f"k_{i}_{j}", ctype, cparams, gp)
        b.wire(e, f"k_{i}_{j}.u")
        b.block(f"el_{i}_{j}", "SpacingError", spacing=_offset(i, j, dR, dC))
        b.wire("v_1_1.position", f"el_{i}_{j}.ahead")
        b.wire(me, f"el_{i}_{j}.own")
        _controller(b, f"kl_{i}_{j}", kltype, klparams, gl)
        b.wire(f"el_{i}_{j}.e", f"kl_{i}_{j}.u")
        b.block(f"u_{i}_{j}", "Sum", weights=[1.0, 1.0], size=n, unit="m/s2")
        b.wire(f"k_{i}_{j}.y", f"u_{i}_{j}.u1")
        b.wire(f"kl_{i}_{j}.y", f"u_{i}_{j}.u2")
        control = f"u_{i}_{j}.y"
    b.wire(control, f"v_{i}_{j}.accel")
    return {"name": f"v_{i}_{j}", "index": [i, j], "spacing_error": e, "control": control,
            "position": me, "disturbance": f"v_{i}_{j}.disturbance", "level": i + j - 2,
            "predecessors": ([f"v_{i}_{j - 1}"] if j > 1 else []) + ([f"v_{i - 1}_{j}"] if i > 1 else [])}


def _mesh(doc: dict, source: str | None, kind: str) -> dict:
    pat = doc["pattern"]
    rows = get(pat, "rows", None, int, source, positive=True)
    cols = get(pat, "cols", None, int, source, positive=True)
    bound_blocks(rows * cols, "rows × cols", source)
    if rows * cols < 2:
        raise TopologyError(f"[pattern] a mesh needs at least one follower (rows × cols ≥ 2), got {rows}×{cols}",
                            file=source, where=("pattern", "rows"))
    dR = _vector(pat, "row_spacing", [-5.0, 0.0], source)
    dC = _vector(pat, "column_spacing", [0.0, 5.0], source)
    if len(dR) != len(dC):
        raise TopologyError(f"[pattern] row_spacing has {len(dR)} entries but column_spacing {len(dC)}",
                            file=source, where=("pattern", "row_spacing"))
    n = len(dR)
    vtype, vparams = spec(doc, "vehicle", "CoupledVehicle", source)
    ctype, cparams = spec(doc, "controller", None, source)
    ltype, lparams = spec(doc, "leader", "LeadAcceleration", source)
    if "p0" in vparams:
        raise TopologyError("[vehicle] p0 is set by the pattern (p_ij(0) = -(i-1)·δ^C - (j-1)·δ^R)", file=source,
                            where=("vehicle", "p0"))
    lparams.setdefault("unit", "m/s2")
    lparams.setdefault("direction", [1.0] + [0.0] * (n - 1))
    if not isinstance(lparams["direction"], list) or len(lparams["direction"]) != n:
        raise TopologyError(f"[leader] direction must have {n} entries (the size of the spacing vectors), "
                            f"got {lparams['direction']!r}", file=source, where=("leader", "direction"))
    lam, leader = _leader_term(doc, pat, kind, ctype, cparams, source)
    b = Builder(doc)
    b.block("lead", ltype, **lparams)
    for i in range(1, rows + 1):
        for j in range(1, cols + 1):
            b.block(f"v_{i}_{j}", vtype, **dict(vparams, p0=_offset(i, j, dR, dC, -1.0)))
    b.wire("lead.y", "v_1_1.accel")
    followers = [_mesh_follower(b, i, j, kind, dR, dC, ctype, cparams, leader)
                 for i in range(1, rows + 1) for j in range(1, cols + 1) if (i, j) != (1, 1)]
    formation = {"kind": "mesh", "pattern": kind,
                 "leader": {"name": "v_1_1", "position": "v_1_1.position", "input": "lead.y"},
                 "followers": followers,
                 "info": {"rows": rows, "cols": cols, "row_spacing": dR, "column_spacing": dC, "outputs": n,
                          "levels": rows + cols - 2,
                          **({"lambda": lam} if kind == "mesh_leader_predecessor" else {})}}
    analysis = {"inputs": ["lead.y"], "outputs": [f["spacing_error"] for f in followers]}
    return b.finish(formation, analysis)


@pattern("mesh_predecessor")
def mesh_predecessor(doc: dict, source: str | None) -> dict:
    """Predecessor following in a mesh, Eq 3.3: U_ij = K e_ij with the averaged error of §3.3."""
    return _mesh(doc, source, "mesh_predecessor")


@pattern("mesh_leader_predecessor")
def mesh_leader_predecessor(doc: dict, source: str | None) -> dict:
    """Predecessor and leader following in a mesh, Eq 3.17.

    ``lambda`` (default 0.5) splits ``[controller]`` = K into K_p = λK and
    K_l = (1−λ)K (design procedure of §3.5); a ``[leader_controller]``
    table gives K_l explicitly, ``[controller]`` then being K_p.
    """
    return _mesh(doc, source, "mesh_leader_predecessor")
