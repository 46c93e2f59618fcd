"""Small mesh operations shared by faces, layers and tears (vectorised numpy)."""

from __future__ import annotations

import numpy as np


def weld_representatives(vertices: np.ndarray) -> np.ndarray:
    """(n,) for each vertex the lowest id of a vertex at exactly the same position."""
    v = np.ascontiguousarray(vertices + 0.0, dtype=np.float64)  # +0.0 folds -0.0 into 0.0
    rows = v.view(np.dtype((np.void, v.dtype.itemsize * 3))).ravel()
    _, first, inverse = np.unique(rows, return_index=True, return_inverse=True)
    return first[inverse.reshape(-1)]


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit, area-weighted vertex normals, shared by coincident vertices.

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int

    Returns
    -------
    (n, 3) float64
        Unit normals; a vertex no face uses gets ``(0, 0, 0)``.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    n = len(vertices)
    tri = vertices[faces]
    area_vec = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    rep = weld_representatives(vertices)
    acc = np.zeros((n, 3))
    for c in range(3):  # the three corners, not a loop over vertices
        idx = rep[faces[:, c]]
        for k in range(3):
            acc[:, k] += np.bincount(idx, weights=area_vec[:, k], minlength=n)
    acc = acc[rep]
    length = np.linalg.norm(acc, axis=1, keepdims=True)
    return np.divide(acc, length, out=np.zeros_like(acc), where=length > 0)


def mesh_cached(mesh, key: str, build):
    """``build()``, kept in a trimesh mesh's cache (dropped when its vertices or faces change).

    Falls back to calling ``build()`` every time if the mesh has no usable cache.
    """
    cache = getattr(mesh, "_cache", None)
    try:
        value = cache[key]
    except Exception:  # no trimesh cache on this object
        cache, value = None, None
    if value is None:
        value = build()
        if cache is not None:
            try:
                cache[key] = value
            except Exception:
                pass
    return value


def segment_triangle_hits(p0: np.ndarray, p1: np.ndarray, triangles: np.ndarray,
                          eps: float = 1e-9) -> np.ndarray:
    """Whether each segment ``p0[i] -> p1[i]`` crosses triangle ``triangles[i]`` ((k, 3, 3)),
    strictly inside both (Moeller-Trumbore; touching at an end or an edge does not count)."""
    e1 = triangles[:, 1] - triangles[:, 0]
    e2 = triangles[:, 2] - triangles[:, 0]
    d = p1 - p0
    h = np.cross(d, e2)
    a = np.einsum("ij,ij->i", e1, h)
    ok = np.abs(a) > eps
    f = np.divide(1.0, a, out=np.zeros_like(a), where=ok)
    s = p0 - triangles[:, 0]
    u = f * np.einsum("ij,ij->i", s, h)
    q = np.cross(s, e1)
    v = f * np.einsum("ij,ij->i", d, q)
    t = f * np.einsum("ij,ij->i", e2, q)
    return ok & (u > eps) & (v > eps) & (u + v < 1 - eps) & (t > eps) & (t < 1 - eps)


def crossing_edges(vertices_a, faces_a, vertices_b=None, faces_b=None):
    """Edges of mesh A that pass through a triangle of mesh B (default: A itself, ignoring the
    triangles that share a vertex with the edge): where two surfaces intersect, or one folds
    through itself. Candidate pairs come from a KD-tree over triangle centroids, so a few
    thousand triangles take well under a second.

    Returns
    -------
    edges : (k, 2) int
        The crossing edges' vertex ids.
    depth : (k,) float
        Per edge, how far (mm) its nearer end lies beyond the plane of a triangle it crosses
        (the largest over the triangles it crosses): how deep the surfaces overlap there.
    """
    from scipy.spatial import cKDTree

    VA = np.asarray(vertices_a, np.float64)
    FA = np.asarray(faces_a, np.int64)
    same = vertices_b is None
    VB = VA if same else np.asarray(vertices_b, np.float64)
    FB = FA if same else np.asarray(faces_b, np.int64)
    edges = np.unique(np.sort(np.concatenate([FA[:, [0, 1]], FA[:, [1, 2]], FA[:, [2, 0]]]),
                              axis=1), axis=0)
    if len(edges) == 0 or len(FB) == 0:
        return np.zeros((0, 2), np.int64), np.zeros(0)
    tri = VB[FB]
    cen = tri.mean(axis=1)
    rad = np.linalg.norm(tri - cen[:, None], axis=2).max(axis=1)
    mid = 0.5 * (VA[edges[:, 0]] + VA[edges[:, 1]])
    half = 0.5 * np.linalg.norm(VA[edges[:, 0]] - VA[edges[:, 1]], axis=1)
    reach = half + rad.max()
    tree = cKDTree(cen)
    ei, ti = [], []
    for i, near in enumerate(tree.query_ball_point(mid, reach)):
        if near:
            ei.append(np.full(len(near), i))
            ti.append(np.asarray(near, np.int64))
    if not ei:
        return np.zeros((0, 2), np.int64), np.zeros(0)
    ei, ti = np.concatenate(ei), np.concatenate(ti)
    close = np.linalg.norm(mid[ei] - cen[ti], axis=1) <= half[ei] + rad[ti]
    ei, ti = ei[close], ti[close]
    if same:
        shares = (FB[ti] == edges[ei, 0:1]).any(axis=1) | (FB[ti] == edges[ei, 1:2]).any(axis=1)
        ei, ti = ei[~shares], ti[~shares]
    hit = segment_triangle_hits(VA[edges[ei, 0]], VA[edges[ei, 1]], tri[ti])
    ei, ti = ei[hit], ti[hit]
    n = np.cross(tri[ti, 1] - tri[ti, 0], tri[ti, 2] - tri[ti, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    d0 = np.abs(np.einsum("ij,ij->i", VA[edges[ei, 0]] - tri[ti, 0], n))
    d1 = np.abs(np.einsum("ij,ij->i", VA[edges[ei, 1]] - tri[ti, 0], n))
    depth = np.zeros(len(edges))
    np.maximum.at(depth, ei, np.minimum(d0, d1))
    keep = np.unique(ei)
    return edges[keep], depth[keep]
