"""Which skin lies under water: the ``vertex_submerged`` weight of the wet-skin BSDF.

fxgen's ``vertex_wetness`` says where the skin is wet (1 under a shedding tear's film and
fading around it; around a drip's anchor). Where a tear's closed water shell actually covers
the skin, the renderer traces the water's optics and the skin meets water
(:func:`render.materials.submerged_skin_bsdf`); where no shell does, the wetness is a film too
thin to model (:func:`render.materials.damp_skin_bsdf`). This module finds the first kind from
the geometry: a skin vertex is submerged when it lies inside a tear mesh.
"""

from __future__ import annotations

import numpy as np

__all__ = ["submerged_weight"]

#: Skin vertices farther than this from a tear's bounding box are not tested, mm.
_MARGIN_MM = 0.5


def submerged_weight(vertices, tears) -> np.ndarray:
    """(n,) float32: 1 for each skin vertex inside one of the closed, outward-facing tear
    meshes, else 0.

    Parameters
    ----------
    vertices : (n, 3) float
        Skin vertices, mm.
    tears : sequence of (str, trimesh.Trimesh)
        The tears of the frame (:func:`fxgen.tears.tears_at`).

    Notes
    -----
    Inside means on the inner side of the closest triangle of the mesh (the side its outward
    normal points away from). A shedding tear's base lies ``embed_depth_mm`` inside the skin, so
    the skin vertices under its film are that far inside it; a vertex exactly on the outline
    may go either way.
    """
    from fxgen.proximity import SurfaceIndex

    pts = np.asarray(vertices, np.float64)
    out = np.zeros(len(pts), np.float32)
    for _, mesh in tears:
        if mesh is None or len(mesh.faces) == 0:
            continue
        v = np.asarray(mesh.vertices, np.float64)
        lo, hi = v.min(axis=0) - _MARGIN_MM, v.max(axis=0) + _MARGIN_MM
        near = np.flatnonzero(np.all((pts >= lo) & (pts <= hi), axis=1))
        if len(near) == 0:
            continue
        index = SurfaceIndex(v, mesh.faces)
        cp, _, tri, _ = index.closest(pts[near])
        tri_v = v[np.asarray(mesh.faces)[tri]]
        normal = np.cross(tri_v[:, 1] - tri_v[:, 0], tri_v[:, 2] - tri_v[:, 0])
        inside = np.einsum("ij,ij->i", pts[near] - cp, normal) < 0.0
        out[near[inside]] = 1.0
    return out
