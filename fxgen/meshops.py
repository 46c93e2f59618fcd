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
