"""The exact method's LTI continuous set, advanced as one system over each step.

The co-simulation master (:mod:`.cosim`) hands this the blocks that are
affine, time invariant, single-mode and continuous; their interconnection is
composed once (:mod:`.interconnect`) and discretized exactly, with held
signals zero-order held and time-only sources first-order held.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .interconnect import foh_matrices, is_source, layout, routing, solve_outputs, stacked


class ExactLTI:
    """The LTI continuous set advanced as one system, exactly over each step.

    Held inputs (outputs of discrete blocks, channels, nonlinear blocks) are
    zero-order held; outputs of time-only sources are first-order held.
    """

    def __init__(self, eng, blocks):
        d = eng.d
        h = eng.h
        names = {b.name for b in blocks}
        lay = layout(d, blocks)
        mats = {b.name: b.compiled().affine(0) for b in blocks}
        S = stacked(blocks, mats, lay)
        M, outside = routing(d, lay)
        # held signals: distinct outside source components, plus the constant 1
        held: list[tuple[str, int]] = []
        pos: dict[tuple[str, int], int] = {}
        rows, cols = [], []
        for r, src, c in outside:
            key = (src, c)
            if key not in pos:
                pos[key] = len(held)
                held.append(key)
            rows.append(r)
            cols.append(pos[key])
        nH = len(held) + 1  # last column: constant 1
        const_u = np.zeros(lay.n_u)
        for b in blocks:
            for n, p in b.inputs.items():
                if (b.name, n) not in d.connections:
                    const_u[lay.port_u[f"{b.name}.{n}"]] = p.default
        N = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(lay.n_u, nH)).tolil()
        N[:, nH - 1] = const_u.reshape(-1, 1)
        N = N.tocsr()
        y0 = np.concatenate([mats[b.name]["y0"] for b in blocks]) if blocks else np.zeros(0)
        f0 = np.concatenate([mats[b.name]["f0"] for b in blocks]) if blocks else np.zeros(0)
        # y = K^-1 (Cc x + D N H + y0 e_H), u = M y + N H
        Hy = (S["D"] @ N).toarray()
        Hy[:, nH - 1] += y0
        Yx = solve_outputs(S["D"], M, S["Cc"])
        YH = solve_outputs(S["D"], M, Hy)
        A = S["Acc"].toarray() + (S["Bc"] @ M).toarray() @ Yx
        BH = (S["Bc"] @ M).toarray() @ YH + (S["Bc"] @ N).toarray()
        BH[:, nH - 1] += f0
        src_cols = [i for i, (sname, c) in enumerate(held) if is_source(d.blocks[sname.split(".")[0]])]
        z_cols = [i for i in range(nH) if i not in set(src_cols)]
        Phi, Gz, Gf0, Gf1 = foh_matrices(A, BH[:, z_cols], BH[:, src_cols], h)
        self.Phi = Phi
        self.Gz_held = Gz[:, :-1] if z_cols and z_cols[-1] == nH - 1 else Gz
        self.g_const = Gz[:, -1].copy()
        self.Gf0, self.Gf1 = Gf0, Gf1
        sig_of = lambda key: eng.port_slice[key[0]].start + key[1]
        self.z_idx = np.array([sig_of(held[i]) for i in z_cols if i != nH - 1], dtype=np.intp)
        self.f_idx = np.array([sig_of(held[i]) for i in src_cols], dtype=np.intp)
        self.h = h
        # the source groups whose outputs are first-order held, evaluated at t + h
        src_blocks = {held[i][0].split(".")[0] for i in src_cols}
        self.sources = [g for g in eng.groups if g.names[0] in src_blocks]
        self.groups = [g for g in eng.groups if g.names[0] in names and g.cb.n_cont]
        self.x_idx = [np.concatenate([np.arange(lay.xc[n].start, lay.xc[n].stop) for n in g.names])
                      for g in self.groups]
        self.n = lay.n_xc
        self.A, self.layout = A, lay

    def advance(self, t, sig, sig_next_src):
        x = np.empty(self.n)
        for g, idx in zip(self.groups, self.x_idx):
            x[idx] = g.Xc.ravel()
        xn = self.Phi @ x + self.g_const
        if self.z_idx.size:
            xn += self.Gz_held @ sig[self.z_idx]
        if self.f_idx.size:
            r0 = sig[self.f_idx]
            xn += self.Gf0 @ r0 + self.Gf1 @ ((sig_next_src[self.f_idx] - r0) / self.h)
        for g, idx in zip(self.groups, self.x_idx):
            g.Xc = xn[idx].reshape(g.nb, g.cb.n_cont)
