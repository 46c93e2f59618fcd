"""Regions of skin: a patch of vertices with a local tangent frame, where a feature acts.

A :class:`Region` is a set of skin vertex ids plus an orthonormal, right-handed frame
(``tangent_u``, ``tangent_v``, ``normal``; ``u x v = normal``, the normal pointing out of the
skin) at an ``origin`` on the skin, the vertices' coordinates in that frame, and a normalised
radius ``rho`` (0 at the centre, 1 at the border) for damping a displacement towards the edge.

By default ``u`` is world +x projected onto the tangent plane, so on a face looking along +z
``u`` runs across the face towards the subject's left and ``v`` roughly up.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from fxgen.errors import InputError
from fxgen.face.model import Face
from fxgen.meshops import mesh_cached, vertex_normals, weld_representatives
from fxgen.proximity import closest_points_on_surface

__all__ = ["REGION_SHAPES", "Region", "region_from_landmarks", "region_from_vertices"]

log = logging.getLogger(__name__)

#: Shapes :func:`region_from_landmarks` selects; ``rho`` is the elliptic radius
#: ``sqrt((x/a)^2 + (y/b)^2)`` for ``"ellipse"`` and ``max(|x|/a, |y|/b)`` for ``"rectangle"``.
REGION_SHAPES: tuple[str, ...] = ("ellipse", "rectangle")

_WORLD_X = np.array([1.0, 0.0, 0.0])
_WORLD_Y = np.array([0.0, 1.0, 0.0])
#: Below this length the projection of world +x on the tangent plane is too short to use.
_MIN_PROJECTION = 1e-3


@dataclass(frozen=True, eq=False)
class Region:
    """A patch of skin and its local frame.

    Attributes
    ----------
    name : str
        What the region is for (used in messages).
    vertex_ids : (k,) int64
        Sorted, unique skin vertex ids.
    origin : (3,) float
        The region's centre, a point on the skin (mm).
    tangent_u, tangent_v, normal : (3,) float
        Orthonormal, right-handed frame (``tangent_u x tangent_v = normal``); ``normal``
        points out of the skin.
    local_xy : (k, 2) float
        The vertices' coordinates along (u, v) relative to ``origin``, in mm.
    rho : (k,) float
        Normalised radius in [0, 1]: 0 at the centre, 1 at the border.
    extents : (2,) float
        Half-extents (a, b) along (u, v), in mm.
    shape : str
        ``"ellipse"`` or ``"rectangle"`` (see :data:`REGION_SHAPES`).
    """

    name: str
    vertex_ids: np.ndarray
    origin: np.ndarray
    tangent_u: np.ndarray
    tangent_v: np.ndarray
    normal: np.ndarray
    local_xy: np.ndarray
    rho: np.ndarray
    extents: np.ndarray
    shape: str

    def __post_init__(self) -> None:
        def frozen(value, dtype, shape):
            arr = np.array(value, dtype=dtype).reshape(shape)
            arr.setflags(write=False)
            return arr

        ids = frozen(self.vertex_ids, np.int64, (-1,))
        k = len(ids)
        object.__setattr__(self, "vertex_ids", ids)
        for attr in ("origin", "tangent_u", "tangent_v", "normal"):
            object.__setattr__(self, attr, frozen(getattr(self, attr), np.float64, (3,)))
        object.__setattr__(self, "local_xy", frozen(self.local_xy, np.float64, (k, 2)))
        object.__setattr__(self, "rho", frozen(self.rho, np.float64, (k,)))
        object.__setattr__(self, "extents", frozen(self.extents, np.float64, (2,)))

    @property
    def frame(self) -> np.ndarray:
        """(3, 3) rows ``tangent_u``, ``tangent_v``, ``normal`` (world to local rotation)."""
        return np.stack([self.tangent_u, self.tangent_v, self.normal])

    def local_coordinates(self, points: np.ndarray) -> np.ndarray:
        """Coordinates of ``points`` in the region's frame.

        Parameters
        ----------
        points : (n, 3) or (3,) float
            World points, mm.

        Returns
        -------
        (n, 3) float
            (x along u, y along v, height along the normal) relative to ``origin``, mm.
        """
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return (p - self.origin) @ self.frame.T


# --------------------------------------------------------------------------------------------
# Mesh quantities
# --------------------------------------------------------------------------------------------


def _face_area_vectors(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m, 3) face normals scaled by twice the face area (right-hand winding)."""
    tri = vertices[faces]
    return np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])


def _skin_geometry(skin: trimesh.Trimesh):
    """(vertices, faces, area vectors, centroids, weld representatives, vertex normals), cached."""

    def build():
        vertices = np.asarray(skin.vertices, dtype=np.float64)
        faces = np.asarray(skin.faces, dtype=np.int64)
        area_vectors = _face_area_vectors(vertices, faces)
        centroids = vertices[faces].mean(axis=1)
        rep = weld_representatives(vertices)
        vnormals = vertex_normals(vertices, faces)
        return vertices, faces, area_vectors, centroids, rep, vnormals

    return mesh_cached(skin, "fxgen.region_geometry", build)


def _frame(normal: np.ndarray, u_direction: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """(u, v) completing ``normal`` to a right-handed frame; None if ``u_direction`` is unusable.

    ``u`` is ``u_direction`` projected onto the plane orthogonal to ``normal``; ``v = n x u``.
    """
    d = u_direction - np.dot(u_direction, normal) * normal
    length = np.linalg.norm(d)
    if length < _MIN_PROJECTION * max(np.linalg.norm(u_direction), 1e-300):
        return None
    u = d / length
    return u, np.cross(normal, u)


def _default_frame(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """u along world +x on the tangent plane; if the normal is along x, v along world +y."""
    frame = _frame(normal, _WORLD_X)
    if frame is not None:
        return frame
    v = _WORLD_Y - np.dot(_WORLD_Y, normal) * normal  # normal ~ +-x, so this is not short
    v /= np.linalg.norm(v)
    return np.cross(v, normal), v


def _rotate(u: np.ndarray, normal: np.ndarray, angle_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Rotate ``u`` by ``angle_deg`` about ``normal`` (counter-clockwise seen from outside)."""
    t = np.deg2rad(angle_deg)
    u2 = np.cos(t) * u + np.sin(t) * np.cross(normal, u)
    u2 /= np.linalg.norm(u2)
    return u2, np.cross(normal, u2)


def _mean_normal_near(
    centroids: np.ndarray,
    area_vectors: np.ndarray,
    point: np.ndarray,
    triangle: int,
    radius: float,
) -> np.ndarray:
    """Area-weighted mean normal of faces within ``radius`` of ``point`` facing like ``triangle``.

    Faces whose normals point against the snapped triangle's (the far side of a thin part)
    are left out; the snapped triangle itself always counts.
    """
    near = np.linalg.norm(centroids - point, axis=1) <= radius
    near &= area_vectors @ area_vectors[triangle] > 0
    near[triangle] = True
    n = area_vectors[near].sum(axis=0)
    length = np.linalg.norm(n)
    if not length > 0:
        raise InputError(f"the skin around {point.tolist()} has no area (degenerate triangles)")
    return n / length


def _as_point(face: Face, value, what: str) -> np.ndarray:
    """A landmark name (``face.landmark``) or a (3,) finite point."""
    if isinstance(value, str):
        return face.landmark(value)
    try:
        p = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        p = None
    if p is None or p.shape != (3,) or not np.isfinite(p).all():
        raise InputError(f"{what} is {value!r} (expected a landmark name or 3 finite numbers)")
    return p


def _pair(value, what: str, *, positive: bool) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        arr = None
    if arr is not None and arr.shape == ():
        arr = np.array([arr, arr])
    ok = arr is not None and arr.shape == (2,) and np.isfinite(arr).all()
    if ok and positive:
        ok = bool((arr > 0).all())
    if not ok:
        kind = "positive " if positive else ""
        raise InputError(f"{what} is {value!r} (expected 2 finite {kind}numbers in mm)")
    return arr


# --------------------------------------------------------------------------------------------
# Constructors
# --------------------------------------------------------------------------------------------


def region_from_landmarks(
    face: Face,
    name: str,
    *,
    center,
    extents_mm,
    shape: str = "ellipse",
    u_toward=None,
    angle_deg: float = 0.0,
    offset_mm=(0.0, 0.0),
    max_normal_angle_deg: float = 75.0,
) -> Region:
    """A region of given shape and size about a landmark (or point) on the skin.

    The centre is snapped to the closest point on the skin. The normal is the area-weighted
    mean normal of the skin faces whose centroids lie within ``0.5 * min(extents_mm)`` of the
    centre and that face the same way as the face under the centre. ``u`` is world +x
    projected onto the tangent plane (when the normal is nearly along x: ``v`` is world +y
    projected and ``u = v x n``), or the direction toward ``u_toward`` projected likewise; it
    is then rotated by ``angle_deg`` about the normal, and ``v = n x u``. ``offset_mm`` moves
    the centre along (u, v); it is snapped to the skin again and the frame rebuilt there (the
    normal anew, ``u`` the previous ``u`` projected onto the new tangent plane, or the
    direction toward ``u_toward`` rotated by ``angle_deg`` again).

    A vertex is selected if its (u, v) coordinates fall inside the shape, its vertex normal is
    within ``max_normal_angle_deg`` of the region normal, and it is connected, along mesh
    edges between such vertices (coincident vertices count as joined), to the vertex of that
    kind nearest the centre. So a region never takes the back of an eyelid, the far side of
    the nose or the inside of a nostril.

    Parameters
    ----------
    face : Face
        The face.
    name : str
        The region's name, for messages.
    center : str or (3,) float
        Landmark name or point (mm).
    extents_mm : (2,) float or float
        Half-extents (a, b) along (u, v) in mm; a single number for a circle/square.
    shape : {"ellipse", "rectangle"}
        ``rho`` is ``sqrt((x/a)^2 + (y/b)^2)`` for an ellipse, ``max(|x|/a, |y|/b)`` for a
        rectangle.
    u_toward : str or (3,) float, optional
        Landmark name or point that ``u`` points toward (before ``angle_deg``).
    angle_deg : float
        Rotation of ``u`` about the normal, counter-clockwise seen from outside the skin.
    offset_mm : (2,) float
        Shift of the centre along (u, v), mm.
    max_normal_angle_deg : float
        Largest angle between a selected vertex's normal and the region normal, in (0, 180].

    Returns
    -------
    Region
        With ``shape`` as given and ``extents`` = ``extents_mm``.

    Raises
    ------
    MissingLandmarkError
        ``center`` or ``u_toward`` names a landmark the face lacks.
    InputError
        A bad argument, or the region selects fewer than 3 vertices.
    """
    if not isinstance(name, str):
        raise InputError(f"region name is {name!r} (expected a string)")
    if shape not in REGION_SHAPES:
        raise InputError(
            f"region {name!r}: shape is {shape!r} (expected one of {', '.join(REGION_SHAPES)})"
        )
    extents = _pair(extents_mm, f"region {name!r}: extents_mm", positive=True)
    offset = _pair(offset_mm, f"region {name!r}: offset_mm", positive=False)
    if not (np.isscalar(angle_deg) and np.isfinite(angle_deg)):
        raise InputError(f"region {name!r}: angle_deg is {angle_deg!r} (expected a finite number)")
    if not (np.isscalar(max_normal_angle_deg) and 0 < max_normal_angle_deg <= 180):
        raise InputError(
            f"region {name!r}: max_normal_angle_deg is {max_normal_angle_deg!r} "
            f"(expected a number in (0, 180])"
        )
    c0 = _as_point(face, center, f"region {name!r}: center")
    toward = None if u_toward is None else _as_point(face, u_toward, f"region {name!r}: u_toward")

    skin = face.skin
    vertices, faces, area_vectors, centroids, rep, vnormals = _skin_geometry(skin)
    radius = 0.5 * float(extents.min())

    def frame_at(point, triangle, u_hint):
        n = _mean_normal_near(centroids, area_vectors, point, triangle, radius)
        if toward is not None:
            uv = _frame(n, toward - point)
            if uv is None:
                raise InputError(
                    f"region {name!r}: u_toward {u_toward!r} lies along the skin normal at the "
                    f"centre (or on it), so it gives no direction across the skin"
                )
            uv = _rotate(uv[0], n, angle_deg)
        elif u_hint is None:
            uv = _rotate(_default_frame(n)[0], n, angle_deg)
        else:
            uv = _frame(n, u_hint)
            if uv is None:
                uv = _default_frame(n)
        return n, uv[0], uv[1]

    snapped, _, tri = closest_points_on_surface(skin, c0)
    origin = snapped[0]
    normal, u, v = frame_at(origin, int(tri[0]), None)
    if np.any(offset != 0):
        moved = origin + offset[0] * u + offset[1] * v
        snapped, _, tri = closest_points_on_surface(skin, moved)
        origin = snapped[0]
        normal, u, v = frame_at(origin, int(tri[0]), u)

    rel = vertices - origin
    x, y = rel @ u, rel @ v
    a, b = extents
    if shape == "ellipse":
        rho = np.sqrt((x / a) ** 2 + (y / b) ** 2)
    else:
        rho = np.maximum(np.abs(x) / a, np.abs(y) / b)
    cos_max = np.cos(np.deg2rad(max_normal_angle_deg))
    candidate = (rho <= 1.0) & (vnormals @ normal >= cos_max - 1e-12)
    candidate &= np.linalg.norm(vnormals, axis=1) > 0

    def fail(why):
        where = center if isinstance(center, str) else np.asarray(center).tolist()
        return InputError(
            f"region {name!r} about {where!r} (snapped to {np.round(origin, 3).tolist()} mm) "
            f"with extents {extents.tolist()} mm selects {why}; expected at least 3 skin "
            f"vertices (make the region larger, or check the centre and offset)"
        )

    ids = np.flatnonzero(candidate)
    if len(ids) == 0:
        raise fail("no vertices")
    seed = ids[np.argmin(np.linalg.norm(rel[ids], axis=1))]
    ids = _component(faces, rep, candidate, seed)
    if len(ids) < 3:
        raise fail(f"only {len(ids)} vertices")

    return Region(
        name=name,
        vertex_ids=ids,
        origin=origin,
        tangent_u=u,
        tangent_v=v,
        normal=normal,
        local_xy=np.stack([x[ids], y[ids]], axis=1),
        rho=np.clip(rho[ids], 0.0, 1.0),
        extents=extents,
        shape=shape,
    )


def _component(faces: np.ndarray, rep: np.ndarray, candidate: np.ndarray, seed: int) -> np.ndarray:
    """Sorted ids of the candidate vertices connected to ``seed`` through candidate vertices.

    Edges are the mesh's triangle edges plus links between coincident vertices.
    """
    n = len(candidate)
    a = np.concatenate([faces[:, 0], faces[:, 1], faces[:, 2], np.arange(n)])
    b = np.concatenate([faces[:, 1], faces[:, 2], faces[:, 0], rep])
    keep = candidate[a] & candidate[b]
    graph = coo_matrix((np.ones(int(keep.sum()), dtype=np.int8), (a[keep], b[keep])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    return np.flatnonzero(candidate & (labels == labels[seed])).astype(np.int64)


def region_from_vertices(face: Face, name: str, vertex_ids, *, origin=None) -> Region:
    """A region from explicit skin vertex ids.

    The normal is the area-weighted mean normal of the skin faces whose three corners are all
    in ``vertex_ids`` (of the faces touching them, when none is). ``origin`` (default: the
    centroid of the vertices) is snapped to the closest point on the skin. ``u`` is world +x
    projected onto the tangent plane (as in :func:`region_from_landmarks`), ``v = n x u``.
    ``extents`` is the bounding ellipse about the origin with the aspect ratio of the
    vertices' largest |x| and |y|: ``(a, b) = s * (max|x|, max|y|)`` with ``s`` the largest
    elliptic radius among the vertices, so the farthest vertex lies on the border. ``rho`` is
    the normalised elliptic radius ``sqrt((x/a)^2 + (y/b)^2)`` clipped to [0, 1].

    Parameters
    ----------
    face : Face
        The face.
    name : str
        The region's name.
    vertex_ids : (k,) int
        Skin vertex ids (any order, duplicates allowed).
    origin : (3,) float, optional
        The region's centre (mm), snapped to the skin.

    Returns
    -------
    Region
        With ``shape="ellipse"``.

    Raises
    ------
    InputError
        Empty or non-integer ids, ids out of range, or vertices that span no area in the
        tangent plane.
    """
    if not isinstance(name, str):
        raise InputError(f"region name is {name!r} (expected a string)")
    skin = face.skin
    vertices = np.asarray(skin.vertices, dtype=np.float64)
    faces = np.asarray(skin.faces, dtype=np.int64)
    n = len(vertices)
    raw = np.asarray(vertex_ids)
    if raw.size == 0:
        raise InputError(f"region {name!r}: vertex_ids is empty (expected skin vertex ids)")
    if raw.dtype.kind not in "iu":
        raise InputError(
            f"region {name!r}: vertex_ids has dtype {raw.dtype} (expected integer vertex ids)"
        )
    ids = np.unique(raw.astype(np.int64).ravel())
    if ids[0] < 0 or ids[-1] >= n:
        bad = ids[0] if ids[0] < 0 else ids[-1]
        raise InputError(
            f"region {name!r}: vertex id {int(bad)} is out of range (expected 0..{n - 1})"
        )

    area_vectors = _skin_geometry(skin)[2]
    member = np.zeros(n, dtype=bool)
    member[ids] = True
    inside = member[faces]
    use = inside.all(axis=1)
    if not use.any():
        use = inside.any(axis=1)
    total = area_vectors[use].sum(axis=0)
    length = np.linalg.norm(total)
    if not length > 0:
        raise InputError(
            f"region {name!r}: the {len(ids)} vertices touch no skin area, so they give no "
            f"normal (expected vertices of a patch of skin)"
        )
    normal = total / length

    if origin is None:
        start = vertices[ids].mean(axis=0)
    else:
        start = np.asarray(origin, dtype=np.float64)
        if start.shape != (3,) or not np.isfinite(start).all():
            raise InputError(f"region {name!r}: origin is {origin!r} (expected 3 finite numbers)")
    o = closest_points_on_surface(skin, start)[0][0]
    u, v = _default_frame(normal)

    rel = vertices[ids] - o
    x, y = rel @ u, rel @ v
    a0, b0 = np.abs(x).max(), np.abs(y).max()
    if not (a0 > 1e-9 and b0 > 1e-9):
        raise InputError(
            f"region {name!r}: the {len(ids)} vertices span no area in the tangent plane "
            f"(max |x| = {a0:.3g} mm, max |y| = {b0:.3g} mm; expected a patch of skin)"
        )
    r = np.sqrt((x / a0) ** 2 + (y / b0) ** 2)
    s = r.max()
    return Region(
        name=name,
        vertex_ids=ids,
        origin=o,
        tangent_u=u,
        tangent_v=v,
        normal=normal,
        local_xy=np.stack([x, y], axis=1),
        rho=np.clip(r / s, 0.0, 1.0),
        extents=np.array([a0 * s, b0 * s]),
        shape="ellipse",
    )
