"""Closest points, normals, signed distances and short rays on a patch of skin (no rtree/embree).

A :class:`SkinPatch` holds the skin triangles near a feature (cropping keeps the KD-trees small
on a 500k-triangle head). Signed distances take their sign from the barycentrically interpolated,
area-weighted vertex normal at the closest point: exact on a smooth, closed, outward-facing skin
away from sharp creases, which is what a face is.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree
from trimesh.triangles import closest_point as _closest_point_on_triangles
from trimesh.triangles import points_to_barycentric

from fxgen.errors import InputError
from fxgen.meshops import vertex_normals

__all__ = ["SkinPatch", "crop_faces", "vertex_normals", "ray_triangle_hits"]


def crop_faces(vertices: np.ndarray, faces: np.ndarray, lo, hi) -> np.ndarray:
    """Ids of the faces with at least one vertex inside the box ``[lo, hi]`` (each (3,))."""
    inside = np.all((vertices >= np.asarray(lo)) & (vertices <= np.asarray(hi)), axis=1)
    return np.flatnonzero(inside[faces].any(axis=1))


class SkinPatch:
    """A set of skin triangles with closest-point, normal and signed-distance queries.

    Parameters
    ----------
    vertices : (n, 3) float
        All skin vertices (millimetres).
    faces : (m, 3) int
        All skin faces.
    face_ids : (k,) int, optional
        The faces that make up the patch (default: all). Queries must stay well inside the
        patch (farther from its border than from the surface) for the answers to be exact.
    normals : (n, 3) float, optional
        Vertex normals; computed from the patch's faces when omitted.
    """

    def __init__(self, vertices, faces, face_ids=None, normals=None):
        self.vertices = np.asarray(vertices, dtype=np.float64)
        allf = np.asarray(faces, dtype=np.int64)
        self.face_ids = np.arange(len(allf)) if face_ids is None else np.asarray(face_ids)
        self.faces = allf[self.face_ids]
        if len(self.faces) == 0:
            raise InputError("the skin has no triangles near the requested feature")
        if normals is None:  # from the patch's own vertices: the same sums, far less work
            used, local = np.unique(self.faces, return_inverse=True)
            self.normals = np.zeros_like(self.vertices)
            self.normals[used] = vertex_normals(self.vertices[used], local.reshape(-1, 3))
        else:
            self.normals = np.asarray(normals)
        self.triangles = self.vertices[self.faces]
        self.centroids = self.triangles.mean(axis=1)
        self.radii = np.linalg.norm(self.triangles - self.centroids[:, None], axis=2).max(axis=1)
        self._used = np.unique(self.faces)
        self._vtree = cKDTree(self.vertices[self._used])
        # Triangles grouped by size (powers of two of their radius), one centroid tree each, so
        # a few big triangles (a neck cap) do not widen every query's search.
        cls = np.floor(np.log2(np.maximum(self.radii, 1e-12))).astype(np.int64)
        self._classes = []
        for c in np.unique(cls):
            ids = np.flatnonzero(cls == c)
            self._classes.append((ids, cKDTree(self.centroids[ids]), float(self.radii[ids].max())))

    def closest(self, points):
        """Closest points on the patch.

        Parameters
        ----------
        points : (q, 3) float

        Returns
        -------
        closest : (q, 3) float
        distance : (q,) float
        triangle : (q,) int
            Index into the patch's faces (``self.faces``).
        bary : (q, 3) float
            Barycentric coordinates of ``closest`` in that triangle.
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        n = len(pts)
        if n == 0:
            return np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int64), np.zeros((0, 3))
        bound, _ = self._vtree.query(pts)
        eps = 1e-9 * max(1.0, float(np.abs(self.centroids).max()))
        qis, tis = [], []
        for ids, tree, rmax in self._classes:
            lists = tree.query_ball_point(pts, bound + rmax + eps)
            counts = np.fromiter((len(c) for c in lists), dtype=np.int64, count=n)
            qis.append(np.repeat(np.arange(n), counts))
            tis.append(ids[np.fromiter((t for c in lists for t in c), dtype=np.int64, count=int(counts.sum()))])
        qi, ti = np.concatenate(qis), np.concatenate(tis)
        keep = np.linalg.norm(pts[qi] - self.centroids[ti], axis=1) - self.radii[ti] <= bound[qi] + eps
        qi, ti = qi[keep], ti[keep]
        cand = _closest_point_on_triangles(self.triangles[ti], pts[qi])
        dist = np.linalg.norm(cand - pts[qi], axis=1)
        order = np.lexsort((dist, qi))
        first = order[np.r_[True, qi[order][1:] != qi[order][:-1]]]
        cp, d, tri = cand[first], dist[first], ti[first]
        bary = points_to_barycentric(self.triangles[tri], cp)
        bary = np.clip(np.nan_to_num(bary, nan=1.0 / 3.0), 0.0, 1.0)
        bary /= bary.sum(axis=1, keepdims=True)
        return cp, d, tri, bary

    def normal_at(self, triangle, bary) -> np.ndarray:
        """Interpolated unit normals (q, 3) at barycentric points of patch triangles."""
        nv = self.normals[self.faces[triangle]]  # (q, 3, 3)
        n = np.einsum("qk,qkd->qd", bary, nv)
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)

    def signed_distance(self, points) -> np.ndarray:
        """Signed distance (q,) to the patch: negative inside the skin, positive outside."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        cp, d, tri, bary = self.closest(pts)
        nrm = self.normal_at(tri, bary)
        side = np.einsum("qd,qd->q", pts - cp, nrm)
        return np.where(side < 0, -d, d)


def ray_triangle_hits(origins, directions, triangles, max_t=np.inf):
    """Nearest hit of each ray with any of its candidate triangles (Moller-Trumbore).

    Parameters
    ----------
    origins, directions : (q, 3) float
        Rays (directions need not be unit; ``t`` is in their units).
    triangles : (q, c, 3, 3) float
        ``c`` candidate triangles per ray (pad with degenerate triangles).
    max_t : float
        Hits farther than this are ignored.

    Returns
    -------
    (q,) float
        The smallest ``t >= 0`` with a hit, ``inf`` where none.
    """
    o = origins[:, None, :]
    d = np.broadcast_to(directions[:, None, :], triangles.shape[:2] + (3,))
    e1 = triangles[:, :, 1] - triangles[:, :, 0]
    e2 = triangles[:, :, 2] - triangles[:, :, 0]
    pv = np.cross(d, e2)
    det = np.einsum("qcd,qcd->qc", e1, pv)
    ok = np.abs(det) > 1e-14
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    tv = o - triangles[:, :, 0]
    u = np.einsum("qcd,qcd->qc", tv, pv) * inv
    qv = np.cross(tv, e1)
    v = np.einsum("qcd,qcd->qc", d, qv) * inv
    t = np.einsum("qcd,qcd->qc", e2, qv) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= 0) & (t <= max_t)
    return np.where(hit, t, np.inf).min(axis=1)
