"""Where points are relative to the skin: closest points, normals, signed distance, penetration.

The one proximity module: every closest-point search in fxgen (snapping landmarks and region
centres, tracing and carrying a tear's path, hanging a drop, checking that a tear stays out of
the skin) goes through :class:`SurfaceIndex`, with no rtree or embree.

The search. The distance to the nearest vertex bounds the distance to the surface from above,
so only triangles whose bounding sphere (about the centroid) comes that close can hold the
closest point; they are found with KD-trees over triangle centroids, one per size class (powers
of two of the triangle's radius, so that a few big triangles, such as a neck cap, do not widen
every query's search), and projected onto exactly (``trimesh.triangles.closest_point``). Of
equally close triangles the one with the lowest index wins, so the answer does not depend on how
the triangles are grouped.

Two signs, stated apart because they answer different questions:

* :meth:`SkinPatch.signed_distance` takes its sign from the barycentrically interpolated,
  area-weighted vertex normal at the closest point: smooth across edges, exact on a smooth,
  closed, outward-facing skin away from sharp creases (placing a drop clear of the skin);
* :func:`penetration_depth` takes it from the plane of the closest triangle: exact for any
  closed mesh (deciding whether a tear's vertex is inside the skin).
"""

from __future__ import annotations

import numpy as np
import trimesh
from trimesh.triangles import closest_point as _closest_point_on_triangles
from trimesh.triangles import points_to_barycentric

from fxgen.errors import InputError
from fxgen.meshops import mesh_cached, vertex_normals

__all__ = [
    "MAX_TEAR_EMBED_MM",
    "SurfaceIndex",
    "SkinPatch",
    "check_tears_outside_skin",
    "closest_points_on_surface",
    "crop_faces",
    "penetration_depth",
    "surface_distance_lower_bound",
    "surface_index",
]

#: How deep (mm) a tear's vertices may lie inside the skin. A shedding tear's base is sunk a
#: little (0.05 mm by default) below the skin on purpose; anything deeper is an intersection.
MAX_TEAR_EMBED_MM = 0.1


def crop_faces(vertices: np.ndarray, faces: np.ndarray, lo, hi) -> np.ndarray:
    """Ids of the faces with at least one vertex inside the box ``[lo, hi]`` (each (3,))."""
    inside = np.all((vertices >= np.asarray(lo)) & (vertices <= np.asarray(hi)), axis=1)
    return np.flatnonzero(inside[faces].any(axis=1))


def _radii(triangles: np.ndarray, centroids: np.ndarray) -> np.ndarray:
    """(m,) each triangle's largest corner distance from its centroid: the same numbers as
    ``np.linalg.norm(triangles - centroids[:, None], axis=2).max(axis=1)`` (sums of squares in
    the same order; the square root is monotonic), without its temporaries."""
    d = triangles - centroids[:, None]
    d *= d
    s = d[:, :, 0] + d[:, :, 1] + d[:, :, 2]
    return np.sqrt(s.max(axis=1))


class SurfaceIndex:
    """KD-trees over some triangles of a mesh, for exact closest-point queries.

    Parameters
    ----------
    vertices : (n, 3) float
        All the mesh's vertices (millimetres).
    faces : (m, 3) int
        All the mesh's faces.
    face_ids : (k,) int, optional
        The faces to search (default: all). Answers are exact for queries closer to these
        faces than to the border of the set they form.

    Attributes
    ----------
    faces : (k, 3) int64
        The searched faces; ``closest`` returns indices into this array.
    face_ids : (k,) int
        Their ids in the mesh.
    """

    def __init__(self, vertices, faces, face_ids=None):
        from scipy.spatial import cKDTree

        self.vertices = np.asarray(vertices, dtype=np.float64)
        all_faces = np.asarray(faces, dtype=np.int64)
        self.face_ids = np.arange(len(all_faces)) if face_ids is None else np.asarray(face_ids)
        self.faces = all_faces[self.face_ids]
        if len(self.faces) == 0:
            raise InputError("the skin has no triangles near the requested feature")
        self.triangles = self.vertices[self.faces]
        self.centroids = self.triangles.mean(axis=1)
        self.radii = _radii(self.triangles, self.centroids)
        used = np.zeros(len(self.vertices), dtype=bool)
        used[self.faces.ravel()] = True
        self.used = np.flatnonzero(used)  # sorted, unique: the vertices the faces use
        self._vertex_tree = cKDTree(self.vertices[self.used])
        self.eps = 1e-9 * max(1.0, float(np.abs(self.vertices[self.used]).max()))
        size_class = np.floor(np.log2(np.maximum(self.radii, 1e-12))).astype(np.int64)
        self._classes = []
        for c in np.unique(size_class):
            ids = np.flatnonzero(size_class == c)
            self._classes.append((ids, cKDTree(self.centroids[ids]), float(self.radii[ids].max())))

    def closest(self, points):
        """Closest points on the indexed triangles.

        Parameters
        ----------
        points : (q, 3) or (3,) float

        Returns
        -------
        closest : (q, 3) float
        distance : (q,) float
        triangle : (q,) int64
            Index into :attr:`faces`.
        bary : (q, 3) float
            Barycentric coordinates of ``closest`` in that triangle (clipped to [0, 1], summing
            to 1).
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        n = len(pts)
        if n == 0:
            return np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int64), np.zeros((0, 3))
        bound, _ = self._vertex_tree.query(pts)  # >= the distance to the surface
        qis, tis = [], []
        for ids, tree, rmax in self._classes:
            lists = tree.query_ball_point(pts, bound + rmax + self.eps)
            counts = np.fromiter((len(c) for c in lists), dtype=np.int64, count=n)
            qis.append(np.repeat(np.arange(n), counts))
            tis.append(ids[np.fromiter((t for c in lists for t in c), dtype=np.int64,
                                       count=int(counts.sum()))])
        qi, ti = np.concatenate(qis), np.concatenate(tis)
        gap = np.linalg.norm(pts[qi] - self.centroids[ti], axis=1) - self.radii[ti]
        keep = gap <= bound[qi] + self.eps
        qi, ti = qi[keep], ti[keep]
        cand = _closest_point_on_triangles(self.triangles[ti], pts[qi])
        dist = np.linalg.norm(cand - pts[qi], axis=1)
        order = np.lexsort((ti, dist, qi))  # per query the nearest; of ties the lowest index
        first = order[np.r_[True, qi[order][1:] != qi[order][:-1]]]
        cp, d, tri = cand[first], dist[first], ti[first]
        bary = points_to_barycentric(self.triangles[tri], cp)
        bary = np.clip(np.nan_to_num(bary, nan=1.0 / 3.0), 0.0, 1.0)
        bary /= bary.sum(axis=1, keepdims=True)
        return cp, d, tri, bary

    def distance_lower_bound(self, points, k: int = 8) -> np.ndarray:
        """(q,) numbers no larger than each point's distance to the indexed triangles.

        A triangle lies inside the sphere about its centroid of its own radius, so its distance
        from a point is at least (distance to the centroid - radius); per size class the ``k``
        nearest centroids are taken one by one and the class's largest radius for the rest.
        May be negative (no bound).
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        out = np.full(len(pts), np.inf)
        for ids, tree, rmax in self._classes:
            kk = int(min(k, len(ids)))
            dist, idx = tree.query(pts, k=kk)
            dist, idx = dist.reshape(len(pts), kk), idx.reshape(len(pts), kk)
            near = (dist - self.radii[ids[idx]]).min(axis=1)
            rest = dist[:, -1] - rmax if kk < len(ids) else np.inf
            out = np.minimum(out, np.minimum(near, rest))
        return out - self.eps


class SkinPatch(SurfaceIndex):
    """A :class:`SurfaceIndex` over skin triangles with smooth normals and signed distances.

    Parameters
    ----------
    vertices, faces, face_ids
        As for :class:`SurfaceIndex`.
    normals : (n, 3) float, optional
        Vertex normals; computed from the patch's own faces when omitted.
    """

    def __init__(self, vertices, faces, face_ids=None, normals=None):
        super().__init__(vertices, faces, face_ids)
        if normals is None:  # from the patch's own vertices: the same sums, far less work
            local = np.searchsorted(self.used, self.faces)
            self.normals = np.zeros_like(self.vertices)
            self.normals[self.used] = vertex_normals(self.vertices[self.used], local)
        else:
            self.normals = np.asarray(normals)

    def normal_at(self, triangle, bary) -> np.ndarray:
        """Interpolated unit normals (q, 3) at barycentric points of patch triangles."""
        nv = self.normals[self.faces[triangle]]  # (q, 3, 3)
        n = np.einsum("qk,qkd->qd", bary, nv)
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)

    def signed_distance(self, points) -> np.ndarray:
        """Signed distance (q,) to the patch: negative inside the skin, positive outside."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        cp, d, tri, bary = self.closest(pts)
        side = np.einsum("qd,qd->q", pts - cp, self.normal_at(tri, bary))
        return np.where(side < 0, -d, d)


def surface_index(mesh: trimesh.Trimesh) -> SurfaceIndex:
    """A :class:`SurfaceIndex` over all of ``mesh`` (built once, kept in the mesh's cache)."""
    return mesh_cached(mesh, "fxgen.surface_index",
                       lambda: SurfaceIndex(np.asarray(mesh.vertices, np.float64), mesh.faces))


def closest_points_on_surface(mesh: trimesh.Trimesh, points) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact closest points on a triangle mesh's surface (see :class:`SurfaceIndex`).

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Mesh with at least one triangle.
    points : (n, 3) or (3,) float
        Query points, same units as the mesh.

    Returns
    -------
    closest : (n, 3) float
    distance : (n,) float
    triangle_id : (n,) int64
        The mesh triangle ``closest`` lies on.
    """
    if len(mesh.faces) == 0:
        raise InputError("closest_points_on_surface needs a mesh with at least one triangle")
    cp, dist, tri, _ = surface_index(mesh).closest(points)
    return cp, dist, tri


def surface_distance_lower_bound(mesh: trimesh.Trimesh, points, k: int = 8) -> np.ndarray:
    """(n,) numbers no larger than each point's distance to ``mesh``'s surface (may be < 0)."""
    return surface_index(mesh).distance_lower_bound(points, k)


def _exact_penetration(skin: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    if not len(points):
        return np.zeros(0)
    verts, faces = np.asarray(skin.vertices), np.asarray(skin.faces)
    closest, dist, tri = closest_points_on_surface(skin, points)
    a, b, c = (verts[faces[tri, j]] for j in range(3))
    side = np.einsum("ij,ij->i", points - closest, np.cross(b - a, c - a))
    return np.where(side < 0, dist, 0.0)


def penetration_depth(skin: trimesh.Trimesh, points, *, edges=None, vertex_faces=None,
                      margin_mm: float = 3.0) -> np.ndarray:
    """How far (mm) each point lies inside ``skin``: (n,) >= 0, 0 for points outside.

    Exact: the closest point on the skin and the side of that triangle's plane the point is on.
    Only the skin triangles within ``margin_mm`` of the points' bounding box are searched (a
    point less than ``margin_mm`` inside the skin has its closest skin point among them); the
    whole skin is searched when none are near.

    ``edges`` (pairs of point indices, e.g. a tear mesh's edges) makes it faster with the same
    result. A point whose distance to the skin has a lower bound r > 0 has a ball of radius r
    free of skin about it; two points joined by an edge shorter than the sum of their radii are
    on the same side of the skin, so one exact search decides all the points of such a
    connected set, and only points close to the skin (and sets found inside) are searched one
    by one. ``vertex_faces`` (:meth:`fxgen.face.model.Face.skin_vertex_faces`) finds the skin
    near the points without scanning every triangle.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    verts = np.asarray(skin.vertices, np.float64)
    faces = np.asarray(skin.faces)
    if len(points):
        lo, hi = points.min(axis=0) - margin_mm, points.max(axis=0) + margin_mm
        near = np.flatnonzero((verts[:, 2] >= lo[2]) & (verts[:, 2] <= hi[2]))
        near = near[np.all((verts[near] >= lo) & (verts[near] <= hi), axis=1)]
        if vertex_faces is not None:
            indptr, tris = vertex_faces
            starts, counts = indptr[near], indptr[near + 1] - indptr[near]
            offsets = np.repeat(starts - np.cumsum(counts) + counts, counts)
            keep = np.unique(tris[offsets + np.arange(counts.sum())])
        else:
            is_near = np.zeros(len(verts), dtype=bool)
            is_near[near] = True
            keep = np.flatnonzero(is_near[faces].any(axis=1))
        if len(keep):
            used, local = np.unique(faces[keep], return_inverse=True)
            skin = trimesh.Trimesh(verts[used], local.reshape(-1, 3), process=False)
    depth = np.zeros(len(points))
    exact = np.ones(len(points), dtype=bool)
    if edges is not None and len(points) and len(edges):
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
        free = np.maximum(surface_distance_lower_bound(skin, points), 0.0)
        length = np.linalg.norm(points[edges[:, 0]] - points[edges[:, 1]], axis=1)
        same = (length < free[edges[:, 0]] + free[edges[:, 1]]) & (free[edges] > 0).all(axis=1)
        e = edges[same]
        graph = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(len(points),) * 2)
        _, label = connected_components(graph, directed=False)
        far = free > 0
        # One representative (the point farthest from the skin) per set of far points.
        order = np.lexsort((-free, label))
        first = order[np.r_[True, label[order][1:] != label[order][:-1]]]
        reps = first[far[first]]
        rep_depth = _exact_penetration(skin, points[reps])
        inside_sets = np.zeros(label.max() + 1, dtype=bool)
        inside_sets[label[reps]] = rep_depth > 0
        exact = ~far | inside_sets[label]
    if exact.any():
        depth[exact] = _exact_penetration(skin, points[exact])
    return depth


def check_tears_outside_skin(face, tears, *, allowance_mm=None) -> None:
    """:class:`InputError` naming a tear whose vertices lie inside the skin deeper than allowed.

    Parameters
    ----------
    face : fxgen.face.model.Face
    tears : sequence of (str, trimesh.Trimesh)
    allowance_mm : mapping of str to float, optional
        Per tear name, how deep its vertices may lie (default :data:`MAX_TEAR_EMBED_MM`).
    """
    for name, mesh in tears:
        allowed = (allowance_mm or {}).get(name, MAX_TEAR_EMBED_MM)
        depth = penetration_depth(face.skin, np.asarray(mesh.vertices, np.float64),
                                  edges=np.asarray(mesh.edges_unique),
                                  vertex_faces=face.skin_vertex_faces())
        worst = float(depth.max()) if len(depth) else 0.0
        if worst > allowed:
            n_bad = int(np.count_nonzero(depth > allowed))
            raise InputError(
                f"tear {name!r} intersects the skin: {n_bad} of its {len(depth)} vertices lie "
                f"inside it, up to {worst:.3f} mm deep (at most {allowed:g} mm is allowed)"
            )
