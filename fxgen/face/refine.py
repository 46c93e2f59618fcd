"""Conforming edge-split refinement of a closed triangle mesh.

Every marked edge is split at its midpoint; each triangle is then replaced according to how
many of its edges were split (1 -> 2 triangles, 2 -> 3, 3 -> 4). Because the split is decided
per edge, both triangles that share an edge agree on it, so a closed, manifold, consistently
wound mesh stays closed, manifold and consistently wound.
"""

from __future__ import annotations

from typing import Callable

import numpy as np


def unique_edges(F: np.ndarray):
    """Unique undirected edges (E, 2) and, per face, the index of its edges (F, 3).

    Face edge ``k`` joins vertices ``k`` and ``(k + 1) % 3``.
    """
    F = np.asarray(F, np.int64)
    a = np.concatenate([F[:, 0], F[:, 1], F[:, 2]])
    b = np.concatenate([F[:, 1], F[:, 2], F[:, 0]])
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    n = int(hi.max()) + 1 if hi.size else 1
    key, inv = np.unique(lo * n + hi, return_inverse=True)
    E = np.stack([key // n, key % n], axis=1)
    return E, inv.reshape(3, -1).T


def split_edges(V, F, mark, project: Callable[[np.ndarray], np.ndarray] | None = None,
                edges=None):
    """Split the edges flagged by ``mark(V, E) -> bool (E,)``; returns new (V, F, count)."""
    E, fe = unique_edges(F) if edges is None else edges
    m = np.asarray(mark(V, E), dtype=bool)
    if not m.any():
        return V, F, 0
    mid = 0.5 * (V[E[m, 0]] + V[E[m, 1]])
    if project is not None:
        mid = project(mid)
    mid_index = -np.ones(len(E), np.int64)
    mid_index[m] = len(V) + np.arange(int(m.sum()))
    V = np.concatenate([V, mid])
    fm = m[fe]  # (F, 3) which edges of each face are split
    cnt = fm.sum(axis=1)
    out = [F[cnt == 0]]

    def rolled(sel, k):
        """Faces ``sel`` with their vertex (and edge) order rolled to start at ``k``."""
        rows = np.flatnonzero(sel)
        r = np.arange(3)[None, :] + k[:, None]
        r %= 3
        f = F[rows[:, None], r]
        mi = mid_index[fe[rows[:, None], r]]
        return f, mi

    # one split edge: rotate it to edge 0 -> (v0 m0 v2), (m0 v1 v2)
    s1 = cnt == 1
    if s1.any():
        k = np.argmax(fm[s1], axis=1)
        f, mi = rolled(s1, k)
        out.append(np.stack([f[:, 0], mi[:, 0], f[:, 2]], 1))
        out.append(np.stack([mi[:, 0], f[:, 1], f[:, 2]], 1))
    # two split edges: rotate the unsplit one to edge 2
    s2 = cnt == 2
    if s2.any():
        u = np.argmin(fm[s2], axis=1)
        k = (u + 1) % 3
        f, mi = rolled(s2, k)
        v0, v1, v2 = f[:, 0], f[:, 1], f[:, 2]
        m0, m1 = mi[:, 0], mi[:, 1]
        out.append(np.stack([m0, v1, m1], 1))
        # quad v0 m0 m1 v2: split along its shorter diagonal
        d1 = np.linalg.norm(V[v0] - V[m1], axis=1)
        d2 = np.linalg.norm(V[m0] - V[v2], axis=1)
        a = d1 <= d2
        out.append(np.where(a[:, None], np.stack([v0, m0, m1], 1), np.stack([v0, m0, v2], 1)))
        out.append(np.where(a[:, None], np.stack([v0, m1, v2], 1), np.stack([m0, m1, v2], 1)))
    s3 = cnt == 3
    if s3.any():
        f = F[s3]
        mi = mid_index[fe[s3]]
        out.append(np.stack([f[:, 0], mi[:, 0], mi[:, 2]], 1))
        out.append(np.stack([mi[:, 0], f[:, 1], mi[:, 1]], 1))
        out.append(np.stack([mi[:, 2], mi[:, 1], f[:, 2]], 1))
        out.append(np.stack([mi[:, 0], mi[:, 1], mi[:, 2]], 1))
    return V, np.concatenate(out).astype(np.int64), int(m.sum())


def refine(V, F, inside: Callable[[np.ndarray], np.ndarray], max_edge: float,
           project: Callable[[np.ndarray], np.ndarray] | None = None, max_iter: int = 12):
    """Split edges longer than ``max_edge`` that touch the region ``inside(points) -> bool``
    until none is left (or ``max_iter`` rounds per stage).

    The splits are staged by halving thresholds (..., 4, 2, 1 x ``max_edge``) so that an edge
    is cut at most about once more than it needs: every edge that the last stage splits is
    at most twice ``max_edge`` long, so its halves end between ``max_edge / 2`` and
    ``max_edge`` and the region is not over-refined.
    """
    V = np.asarray(V, np.float64)
    F = np.asarray(F, np.int64)
    touched = np.asarray(inside(V), bool)
    # only the faces with a vertex in the region can change: an edge is split only if one of
    # its ends is in the region, and then both of its faces are in this set
    near = touched[F].any(axis=1)
    rest, F = F[~near], F[near]
    if len(F) == 0:
        return V, rest
    E, fe = unique_edges(F)
    L = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    sel = touched[E[:, 0]] | touched[E[:, 1]]
    top = float(L[sel].max()) if sel.any() else 0.0
    stages = [max_edge]
    while stages[-1] * 2.0 < top:
        stages.append(stages[-1] * 2.0)
    for thr in stages[::-1]:
        for _ in range(max_iter):
            m = (L > thr) & (touched[E[:, 0]] | touched[E[:, 1]])
            nv = len(V)
            V, F, n = split_edges(V, F, lambda V_, E_: m, project, (E, fe))
            if n == 0:
                break
            touched = np.concatenate([touched, np.asarray(inside(V[nv:]), bool)])
            E, fe = unique_edges(F)
            L = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    return V, np.concatenate([rest, F])

