"""Shedding tears (Lin & Cheng §4.2): a thin film of water that runs down the skin.

The five steps of the paper, as built here for one frame (all from the face's current vertex
positions, so the tear follows a deforming face):

1. **Path and base surface.** The route is traced on the skin (:func:`tear_path`): by default
   from ``eye_inner_corner_{side}`` downhill by steepest descent (world -y projected on the skin's
   tangent plane), nudged toward ``nasolabial_{side}`` until it has passed that landmark's height;
   or a user's polyline of landmark names / points snapped onto the skin. The skin triangles that
   come within the tear's half-width of the covered part of the path are copied (never the face
   mesh itself) and split by midpoint subdivision until every edge is at most ``edge_mm`` (each
   pass halves every longer edge in all triangles that share it, so the copy stays conforming;
   the target is ``edge_mm`` or :func:`subdivision_edge`, about an eighth of the width, whichever
   is smaller, so the rounded cross-section is resolved); the copy is then cut exactly along the tear's outline, the
   set of skin points within the local half-width :func:`half_width` of the covered path: the
   mean ``width_mm / 2`` modulated along the arc length by seeded smooth 1-d noise (relative
   amplitude ``width_variation``, a bulge to the next about ``width_wavelength_mm``), so the
   track pinches and bulges as skin roughness holds the water; rounded at the start and at the
   front, where the head keeps the mean width. That is the base surface; it lies on the skin.
2. **Shell.** The bottom surface is the base moved ``embed_depth_mm`` *into* the skin along its
   vertex normals (stretched by 1 / cos of the angle to the vertex's faces, so it is at least
   that deep below each of them where the skin bends); the top surface is the base moved out by
   the film's height, a rounded rivulet cross-section (:func:`cross_profile`): by default the
   circular arc that meets the skin at the contact angle ``contact_angle_deg`` (52 degrees,
   tears on skin: :data:`fxgen.constants.TEAR_CONTACT_ANGLE_DEG`), so the height follows the
   local width, ``(w / 2) tan(theta / 2)`` on the centre line (0.46 mm at 2 mm wide); or, with
   ``thickness_mm``, ``h(d) = h_edge + (thickness_mm - h_edge) (1 - (d / half_width)^2)^p``
   (``d`` the distance from the centre line, ``p = profile_power``); at least
   ``edge_height_mm`` at the outline, where short side walls join the outlines. Bottom inside and top outside the skin, the walls cross it: water touches the
   skin with no air gap, so a ray that enters the water meets skin before any water-to-air
   interface under the film (the renderer's ray offset, ~0.01 mm, is well below the default
   0.05 mm embedding).
3. **Head.** The front end is a bead: the centre-line height rises smoothly to ``head_factor``
   times the centre height at the mean width (the dome ``height (head_factor - 1)`` is added to the
   cross-section), with a C1 dome ``(1 - r^2)^(3/2)`` over an elliptic footprint whose front half
   is the outline's rounded front (radius ``width/2``) and whose back half reaches
   ``head_length_mm`` up the path. The paper extrudes the front and smooths it; the dome is that
   result in closed form (smooth by construction, no MLS needed there).
4. **Roughness.** A fraction ``roughness`` of the base vertices is raised (never lowered) by up to
   ``bump_height_mm``; the raises are smoothed by moving least squares (:mod:`fxgen.mls`, degree
   ``mls_degree``, ``eps = bump_radius_mm``, over the path's 2-d coordinates: arc length and signed
   lateral offset), and what the smoothed field would lower below zero is clamped to zero (a
   degree >= 1 fit of spikes can undershoot next to them), so the top never dips below the
   cross-section: the paper's "vertices cannot go down". Which vertices rise is a hash of the seed and
   of the vertex's place on the skin (skin vertex ids and lattice weights of the subdivision), not
   of its index: with the same spec and seed the same points of skin get the same bump in every
   frame, however the tear has grown or the face has moved.
5. **Growth.** The shell covers the path's arc length ``[0, h]``, ``h = s + c t`` (the timing's
   ``s``, ``c`` and paper ``t``), clipped to the path's length.

The skin's wetness (for the renderer's wet-skin look) is 1 inside the tear's outline and falls to 0
over ``wet_fade_mm`` beyond it, with a smoothstep; since the film stays on the whole covered
path (step 5), nothing behind the head dries: there is no time constant.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from fxgen.constants import SNAP_TOLERANCE_MM
from fxgen.errors import FxgenError, InputError
from fxgen.face.model import Face
from fxgen.mls import moving_least_squares
from fxgen.meshops import vertex_normals
from fxgen.proximity import SkinPatch, crop_faces
from fxgen.spec.tear import ShedTear

__all__ = [
    "PATH_STEP_MM",
    "cap_angle",
    "cap_volume",
    "jaw_drop",
    "jaw_drop_state",
    "jaw_drop_volume",
    "bead_radius",
    "bead_sites",
    "cross_profile",
    "half_width",
    "subdivision_edge",
    "width_noise",
    "ShedResult",
    "TearPath",
    "shedding_tear",
    "shed_wetness",
    "tear_path",
]

log = logging.getLogger(__name__)

#: Step of the traced path and spacing of a user path's samples, mm.
PATH_STEP_MM: float = 0.5
#: A user path whose straight chord between two points strays this far from the skin leaves it.
LEAVE_TOLERANCE_MM: float = 3.0
#: Tracing stops where the skin faces this steeply down (an overhang: the water would drip off).
_OVERHANG_NY: float = -0.7
#: Weight of the previous step's direction in the next (water's inertia: it crosses small
#: flats and lips, rising at most ``uphill_tolerance_mm`` above the lowest point so far).
_MOMENTUM: float = 0.5
#: Nearest data points in the MLS smoothing of the bumps.
MLS_NEIGHBOURS: int = 16
#: Largest stretch of an offset along a vertex normal where the skin bends (see _offset_stretch).
_MAX_STRETCH: float = 1.5
_WORLD_Y = np.array([0.0, 1.0, 0.0])


# ------------------------------------------------------------------------------------ results


@dataclass(frozen=True, eq=False)
class TearPath:
    """A tear's route on the skin.

    Attributes
    ----------
    points : (k, 3) float
        Points on the skin, about :data:`PATH_STEP_MM` apart, going down.
    normals : (k, 3) float
        The skin's unit normal at each point.
    arc_length : (k,) float
        Cumulative arc length, ``arc_length[0] == 0``.
    """

    points: np.ndarray
    normals: np.ndarray
    arc_length: np.ndarray

    @property
    def length(self) -> float:
        return float(self.arc_length[-1])


@dataclass(frozen=True, eq=False)
class ShedResult:
    """One frame of a shedding tear.

    Attributes
    ----------
    mesh : trimesh.Trimesh
        Closed, manifold, outward-facing water shell (mm, ``process=False``): bottom surface
        (``n_base`` vertices, inside the skin), then top surface (``n_base`` vertices, same
        order), faces bottom, top, walls. Empty before the tear's onset.
    covered_length_mm : float
        ``h``: the arc length of the path the tear covers.
    path : (k, 3) float
        The whole path (the tear covers its first ``covered_length_mm``).
    path_length_mm : float
    wetness : (n_skin,) float32
        Per skin vertex, in [0, 1] (see :func:`shed_wetness`).
    n_base : int
        Vertices of the base surface (half the mesh's vertices).
    tail_mm : float
        Where the rivulet begins on the path: 0 while the eye feeds it; after
        ``drain_after_s`` its tail runs down (:meth:`fxgen.spec.tear.ShedTear.tail_at`).
    beads : tuple of (float, trimesh.Trimesh)
        The beads it has left behind its tail (arc length, closed water cap).
    drop : trimesh.Trimesh or None
        The drop at the path's end (:func:`jaw_drop`): hanging, and the last that fell.
    """

    mesh: trimesh.Trimesh
    covered_length_mm: float
    path: np.ndarray
    path_length_mm: float
    wetness: np.ndarray
    n_base: int = 0
    tail_mm: float = 0.0
    beads: tuple = ()
    drop: trimesh.Trimesh | None = None

    @property
    def beads_mesh(self) -> trimesh.Trimesh | None:
        """The beads as one mesh (closed components), or None."""
        if not self.beads:
            return None
        return trimesh.util.concatenate([m for _, m in self.beads])


# --------------------------------------------------------------------------------------- path


_PATCH_MARGIN_MM = 10.0
#: The traced path may wander sideways (x, z) this fraction of its length (it stops there).
_SIDE_REACH: float = 0.5


def _path_patch(face: Face, lo: np.ndarray, hi: np.ndarray) -> SkinPatch:
    """The skin faces with a vertex in the box ``[lo, hi]`` widened by a margin."""
    verts = np.asarray(face.skin.vertices, dtype=np.float64)
    m = _PATCH_MARGIN_MM
    return SkinPatch(verts, face.skin.faces, crop_faces(verts, face.skin.faces, lo - m, hi + m))


def _resolve_point(face: Face, item, index: int) -> np.ndarray:
    if isinstance(item, str):
        return face.landmark(item)
    p = np.asarray(item, dtype=np.float64).reshape(-1)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise InputError(f"path[{index}]: expected a landmark name or (x, y, z), got {item!r}")
    return p


def _finish(points, normals) -> TearPath:
    pts = np.asarray(points, dtype=np.float64)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    keep = np.r_[True, seg > 1e-9]
    pts, nrm = pts[keep], np.asarray(normals)[keep]
    cum = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]
    for a in (pts, nrm, cum):
        a.setflags(write=False)  # memoised per face (tear_path): shared by every frame
    return TearPath(pts, nrm, cum)


def _trace_downhill(face: Face, spec: ShedTear, start=None) -> TearPath:
    sfx = spec.suffix
    start_name, target_name = f"eye_inner_corner_{sfx}", f"nasolabial_{sfx}"
    if start is None:
        face.require_landmarks([start_name, target_name], feature=f"the {spec.label} tear's path")
        start = face.landmark(start_name)
    else:
        face.require_landmarks([target_name], feature=f"the {spec.label} tear's path")
        start_name = "the pool's overflow"
        start = np.asarray(start, dtype=np.float64)
    target = face.landmark(target_name)
    reach = spec.path_length_mm
    side_reach = _SIDE_REACH * reach + _PATCH_MARGIN_MM  # a tear runs mostly down, not across
    lo = start - np.array([side_reach, reach, side_reach])
    hi = start + np.array([side_reach, 0.0, side_reach])
    patch = _path_patch(face, lo, hi)
    inner_lo, inner_hi = lo - _PATCH_MARGIN_MM / 2, hi + _PATCH_MARGIN_MM / 2
    cp, _, tri, bary = patch.closest(start[None])
    p, n = cp[0], patch.normal_at(tri, bary)[0]
    pts, nrms = [p], [n]
    lowest, lowest_at = p[1], 0
    heading = np.zeros(3)
    length = 0.0
    while length < spec.path_length_mm - 1e-9:
        if n[1] < _OVERHANG_NY:
            break  # an overhang: the water would drip off here
        g = -_WORLD_Y - (-n[1]) * n  # downhill on the tangent plane, |g| = sine of the slope
        d = g + _MOMENTUM * (heading - (heading @ n) * n)
        if spec.nudge > 0 and p[1] > target[1]:
            a = target - p
            a = a - (a @ n) * n
            al = np.linalg.norm(a)
            if al > 1e-9:
                d = d + spec.nudge * a / al
        dl = np.linalg.norm(d)
        if dl < 1e-6:
            break  # a flat spot with nothing to follow
        d = d / dl
        step = min(PATH_STEP_MM, spec.path_length_mm - length)
        cp, _, tri, bary = patch.closest((p + step * d)[None])
        q, nq = cp[0], patch.normal_at(tri, bary)[0]
        moved = float(np.linalg.norm(q - p))
        if moved < 0.1 * step or np.any(q < inner_lo) or np.any(q > inner_hi):
            break
        if q[1] - lowest > spec.uphill_tolerance_mm:
            break  # it would have to climb out of a hollow
        heading = (q - p) / moved
        length += moved
        p, n = q, nq
        pts.append(p)
        nrms.append(n)
        if p[1] <= lowest:
            lowest, lowest_at = p[1], len(pts) - 1
    del pts[lowest_at + 1 :], nrms[lowest_at + 1 :]  # end at the lowest point reached
    if len(pts) < 2:
        raise InputError(
            f"path: the skin at {start_name!r} does not run downhill (nowhere for the "
            f"{spec.label} tear to go); give an explicit path"
        )
    return _finish(pts, nrms)


def _user_path(face: Face, spec: ShedTear) -> TearPath:
    names = [x for x in spec.path if isinstance(x, str)]
    face.require_landmarks(names, feature=f"the {spec.label} tear's path")
    way = np.array([_resolve_point(face, x, i) for i, x in enumerate(spec.path)])
    patch = _path_patch(face, way.min(axis=0) - SNAP_TOLERANCE_MM, way.max(axis=0) + SNAP_TOLERANCE_MM)
    cp, dist, _, _ = patch.closest(way)
    for i in np.flatnonzero(dist > SNAP_TOLERANCE_MM):
        raise InputError(
            f"path[{i}] ({spec.path[i]!r}) is {dist[i]:.1f} mm from the skin (at most "
            f"{SNAP_TOLERANCE_MM} mm): the path leaves the face"
        )
    chunks, seg_of = [], []
    for i in range(len(cp) - 1):
        n = max(1, int(np.ceil(np.linalg.norm(cp[i + 1] - cp[i]) / PATH_STEP_MM)))
        f = np.arange(n + (i == len(cp) - 2)) / n
        chunks.append(cp[i] + f[:, None] * (cp[i + 1] - cp[i]))
        seg_of.append(np.full(len(f), i))
    chord, seg_of = np.vstack(chunks), np.concatenate(seg_of)
    pts, dist, tri, bary = patch.closest(chord)
    far = np.flatnonzero(dist > LEAVE_TOLERANCE_MM)
    if len(far):
        i = int(seg_of[far[0]])
        raise InputError(
            f"path: segment {i} ({spec.path[i]!r} -> {spec.path[i + 1]!r}) strays "
            f"{dist[far].max():.1f} mm from the skin (at most {LEAVE_TOLERANCE_MM} mm): the path "
            f"leaves the face"
        )
    rise = pts[:, 1] - np.minimum.accumulate(pts[:, 1])
    bad = np.flatnonzero(rise > spec.uphill_tolerance_mm)
    if len(bad):
        i = int(seg_of[bad[0]])
        raise InputError(
            f"path: segment {i} ({spec.path[i]!r} -> {spec.path[i + 1]!r}) runs uphill by "
            f"{rise[seg_of == i].max():.2f} mm (tolerance uphill_tolerance_mm = "
            f"{spec.uphill_tolerance_mm} mm); tears run down"
        )
    return _finish(pts, patch.normal_at(tri, bary))


def tear_path(face: Face, spec: ShedTear, start=None) -> TearPath:
    """The route of a shedding tear on ``face`` (see the module docstring, step 1).

    ``start`` (a point on ``face.rest_face``'s skin, (3,)), when given and the spec has no
    ``path``, replaces ``eye_inner_corner_{side}`` as the start of the traced path: where a
    ``pool`` on the same side overflows the lid margin.

    It is found once on ``face.rest_face`` (the skin before an expression moved it) and carried
    along with the skin to ``face``: a rivulet stays on the skin it has wetted, and every frame's
    path is the same whatever order frames are made in.

    Raises
    ------
    MissingLandmarkError
        The face lacks a landmark the path needs.
    InputError
        A user path leaves the face or runs uphill; the skin at the start is not downhill.
    """
    rest = face.rest_face
    if spec.path is not None:
        start = None
    key = ("tear_path", spec.model_dump_json(),
           None if start is None else tuple(float(x) for x in np.asarray(start).ravel()))
    traced = rest.memo(
        key, lambda: _user_path(rest, spec) if spec.path is not None
        else _trace_downhill(rest, spec) if start is None else _trace_downhill(rest, spec, start)
    )
    if rest is face:
        return traced
    return face.memo(key, lambda: _carry_path(traced, rest, face, key))


#: Skin within this distance of a path's bounding box carries it (its normals too).
_CARRY_MARGIN_MM = 5.0


def _carry_path(path: TearPath, rest: Face, face: Face, key) -> TearPath:
    """``path``, found on ``rest``, carried to ``face`` (the same skin moved): each point keeps
    its triangle and barycentric coordinates, as water wetting the skin stays where it is."""
    def anchor():
        v = np.asarray(rest.skin.vertices, dtype=np.float64)
        lo = path.points.min(axis=0) - _CARRY_MARGIN_MM
        hi = path.points.max(axis=0) + _CARRY_MARGIN_MM
        patch = SkinPatch(v, rest.skin.faces, crop_faces(v, rest.skin.faces, lo, hi))
        _, _, tri, bary = patch.closest(path.points)
        return patch.faces, tri, bary

    faces, tri, bary = rest.memo(key + ("anchor",), anchor)
    verts = np.asarray(face.skin.vertices, dtype=np.float64)
    used, local = np.unique(faces, return_inverse=True)
    local = local.reshape(-1, 3)
    normals = vertex_normals(verts[used], local)
    pts = np.einsum("qk,qkd->qd", bary, verts[faces[tri]])
    nrm = np.einsum("qk,qkd->qd", bary, normals[local[tri]])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
    return _finish(pts, nrm)


# ------------------------------------------------------------------------ polyline geometry


def _truncate(path: TearPath, h: float):
    """Points, normals, cumulative length of the path's first ``h`` mm (at least one point)."""
    cum = path.arc_length
    k = int(np.searchsorted(cum, h, side="right"))
    pts, nrm, c = path.points[:k], path.normals[:k], cum[:k]
    if k < len(cum) and h > c[-1] + 1e-9:
        f = (h - cum[k - 1]) / (cum[k] - cum[k - 1])
        pts = np.vstack([pts, path.points[k - 1] + f * (path.points[k] - path.points[k - 1])])
        nrm = np.vstack([nrm, path.normals[k - 1]])
        c = np.r_[c, h]
    return pts, nrm, c


def _segment(path: TearPath, lo: float, hi: float):
    """Points, normals, cumulative length (path arc length) of the path between ``lo`` and
    ``hi`` mm (at least one point)."""
    pts, nrm, cum = _truncate(path, hi)
    if lo <= 0.0:
        return pts, nrm, cum
    k = int(np.searchsorted(cum, lo, side="right"))
    if k >= len(cum):
        return pts[-1:], nrm[-1:], cum[-1:]
    f = (lo - cum[k - 1]) / max(cum[k] - cum[k - 1], 1e-12)
    first = pts[k - 1] + f * (pts[k] - pts[k - 1])
    return (np.vstack([first, pts[k:]]), np.vstack([nrm[k - 1], nrm[k:]]), np.r_[lo, cum[k:]])


def _polyline_coords(x: np.ndarray, pts: np.ndarray, nrm: np.ndarray, cum: np.ndarray):
    """Distance to a polyline and the point's (arc length, signed lateral) coordinates.

    Returns
    -------
    dist : (q,) float
        Euclidean distance to the polyline.
    sigma : (q,) float
        Arc length of the closest point, extended beyond the ends along the end tangents (< 0
        before the start, > length past the end).
    lateral : (q,) float
        Signed distance across the path (positive along tangent x normal), perpendicular to the
        extended arc length.
    """
    q = len(x)
    if len(pts) == 1:  # a point: the outline is a disc
        r = x - pts[0]
        d = np.linalg.norm(r, axis=1)
        return d, np.zeros(q), d
    seg_len = np.diff(cum)
    tang = np.diff(pts, axis=0) / np.maximum(seg_len, 1e-12)[:, None]
    kk = min(3, len(pts))
    _, near = cKDTree(pts).query(x, k=kk)
    near = np.asarray(near).reshape(q, kk)
    cand = np.concatenate([near - 1, near], axis=1).clip(0, len(seg_len) - 1)  # (q, 2kk)
    a = pts[cand]
    tv = tang[cand]
    f = np.einsum("qcd,qcd->qc", x[:, None, :] - a, tv).clip(0.0, seg_len[cand])
    proj = a + f[..., None] * tv
    dd = np.linalg.norm(x[:, None, :] - proj, axis=2)
    best = np.argmin(dd, axis=1)
    row = np.arange(q)
    s_id, f_best = cand[row, best], f[row, best]
    pr, t_best = proj[row, best], tv[row, best]
    dist = dd[row, best]
    resid = x - pr
    along = np.einsum("qd,qd->q", resid, t_best)
    at_start = (s_id == 0) & (f_best <= 0.0)
    at_end = (s_id == len(seg_len) - 1) & (f_best >= seg_len[s_id])
    ext = np.where(at_start | at_end, along, 0.0)
    sigma = cum[s_id] + f_best + ext
    lateral = np.sqrt(np.maximum(dist**2 - ext**2, 0.0))
    binormal = np.cross(t_best, nrm[s_id])
    sign = np.where(np.einsum("qd,qd->q", resid, binormal) < 0, -1.0, 1.0)
    return dist, sigma, sign * lateral


# --------------------------------------------------------------------- subdivision & clipping


#: Subdivision weights are integers over this denominator (up to 20 halvings of an edge).
_KEY_DENOMINATOR: int = 1 << 20


def _canonical(fid_vertices: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Keys (p, 6): skin vertex ids (sorted, -1 where the weight is 0) and their weights."""
    sortable = np.where(w > 0, fid_vertices, np.iinfo(np.int64).max)
    order = np.argsort(sortable, axis=1, kind="stable")
    ids = np.take_along_axis(fid_vertices, order, axis=1)
    ws = np.take_along_axis(w, order, axis=1)
    return np.concatenate([np.where(ws > 0, ids, -1), ws], axis=1)


def _subdivide(vertices: np.ndarray, faces: np.ndarray, edge_mm: float):
    """Midpoint subdivision of ``faces`` until every edge is at most ``edge_mm`` (conforming).

    Each pass splits every edge longer than ``edge_mm`` at its midpoint, in every triangle that
    has it (a triangle with 1, 2 or 3 split edges becomes 2, 3 or 4), so the mesh never has
    hanging vertices and fine skin stays as it is while long edges get split as often as they
    need.

    Returns
    -------
    v : (p, 3) float
    f : (m, 3) int
    keys : (p, 6) int64
        Per vertex: the skin vertex ids it is a combination of (sorted, -1 padded) and their
        weights as integers over :data:`_KEY_DENOMINATOR`: the vertex's identity on the skin,
        independent of which faces were extracted.
    """
    D = _KEY_DENOMINATOR
    fid = np.arange(len(faces))  # skin face of each sub-triangle
    w = np.broadcast_to(np.eye(3, dtype=np.int64) * D, (len(faces), 3, 3)).copy()  # (m, 3 corners, 3)
    for _ in range(20):
        sk = faces[fid]  # (m, 3) skin ids
        pos = np.einsum("mcw,mwd->mcd", w.astype(np.float64), vertices[sk]) / D
        ln = np.linalg.norm(pos[:, [1, 2, 0]] - pos, axis=2)  # edge k joins corners k, k+1
        mark = ln > edge_mm
        cnt = mark.sum(axis=1)
        if not cnt.any():
            break
        mid = (w + w[:, [1, 2, 0]]) // 2  # (m, 3 edges, 3)
        out_f, out_w = [fid[cnt == 0]], [w[cnt == 0]]
        # one split edge: rotate it to edge 0 (corners a, b), then (a, m, c), (m, b, c)
        sel = np.flatnonzero(cnt == 1)
        if len(sel):
            r = np.argmax(mark[sel], axis=1)
            rot = (r[:, None] + np.arange(3)) % 3
            ww = w[sel[:, None], rot]
            m0 = mid[sel, r]
            a, b, c = ww[:, 0], ww[:, 1], ww[:, 2]
            out_f += [fid[sel]] * 2
            out_w += [np.stack([a, m0, c], 1), np.stack([m0, b, c], 1)]
        # two split edges: rotate the unsplit one to edge 2 (c, a)
        sel = np.flatnonzero(cnt == 2)
        if len(sel):
            r = (np.argmin(mark[sel], axis=1) + 1) % 3
            rot = (r[:, None] + np.arange(3)) % 3
            ww = w[sel[:, None], rot]
            m0, m1 = mid[sel, r], mid[sel, (r + 1) % 3]
            a, b, c = ww[:, 0], ww[:, 1], ww[:, 2]
            out_f += [fid[sel]] * 3
            out_w += [np.stack([m0, b, m1], 1), np.stack([a, m0, m1], 1), np.stack([a, m1, c], 1)]
        sel = np.flatnonzero(cnt == 3)
        if len(sel):
            a, b, c = w[sel, 0], w[sel, 1], w[sel, 2]
            m0, m1, m2 = mid[sel, 0], mid[sel, 1], mid[sel, 2]
            out_f += [fid[sel]] * 4
            out_w += [
                np.stack([a, m0, m2], 1),
                np.stack([m0, b, m1], 1),
                np.stack([m2, m1, c], 1),
                np.stack([m0, m1, m2], 1),
            ]
        fid, w = np.concatenate(out_f), np.concatenate(out_w)
    else:
        raise InputError(f"edge_mm: {edge_mm} mm needs more than 20 halvings of the skin's edges")
    sk = np.repeat(faces[fid], 3, axis=0)
    keys = _canonical(sk, w.reshape(-1, 3))
    uniq, inverse = np.unique(keys, axis=0, return_inverse=True)
    safe = np.where(uniq[:, :3] >= 0, uniq[:, :3], 0)
    v = np.einsum("pk,pkd->pd", uniq[:, 3:].astype(np.float64), vertices[safe]) / D
    return v, inverse.reshape(-1, 3), uniq


def _clip(v: np.ndarray, f: np.ndarray, field: np.ndarray, attrs: np.ndarray):
    """Cut a triangle mesh to ``field < 0``, with new vertices where edges cross zero.

    ``attrs`` (n, a) is interpolated linearly onto the new vertices. Returns (v, f, attrs).
    """
    inside = field < 0
    cnt = inside[f].sum(axis=1)
    keep = f[cnt == 3]
    # crossing vertices on every edge with one end inside
    e = f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    e = np.sort(e, axis=1)
    cross = inside[e[:, 0]] != inside[e[:, 1]]
    ue, einv = np.unique(e[cross], axis=0, return_inverse=True)
    fa, fb = field[ue[:, 0]], field[ue[:, 1]]
    tpar = (fa / (fa - fb))[:, None]
    nv = v[ue[:, 0]] + tpar * (v[ue[:, 1]] - v[ue[:, 0]])
    na = attrs[ue[:, 0]] + tpar * (attrs[ue[:, 1]] - attrs[ue[:, 0]])
    lookup_keys = ue[:, 0] * (len(v) + 1) + ue[:, 1]
    order = np.argsort(lookup_keys)
    sorted_keys = lookup_keys[order]

    def xid(a, b):
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        pos = np.searchsorted(sorted_keys, lo * (len(v) + 1) + hi)
        return len(v) + order[pos]

    out = [keep]
    one = f[cnt == 1]
    if len(one):
        r = np.argmax(inside[one], axis=1)
        rot = one[np.arange(len(one))[:, None], (r[:, None] + np.arange(3)) % 3]
        a, b, c = rot.T
        out.append(np.stack([a, xid(a, b), xid(c, a)], axis=1))
    two = f[cnt == 2]
    if len(two):
        r = np.argmin(inside[two], axis=1)  # the outside vertex goes last
        rot = two[np.arange(len(two))[:, None], (r[:, None] + 1 + np.arange(3)) % 3]
        a, b, c = rot.T
        xb, xa = xid(b, c), xid(c, a)
        out.append(np.stack([a, b, xb], axis=1))
        out.append(np.stack([a, xb, xa], axis=1))
    del einv
    return np.vstack([v, nv]), np.vstack(out), np.vstack([attrs, na])


def _compact(v, f, attrs):
    used = np.unique(f)
    remap = np.full(len(v), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return v[used], remap[f], attrs[used]


def _largest_component(v, f, attrs):
    n = len(v)
    e = f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    g = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    ncomp, label = connected_components(g, directed=False)
    if ncomp > 1:
        fl = label[f[:, 0]]
        big = np.argmax(np.bincount(fl))
        f = f[fl == big]
        v, f, attrs = _compact(v, f, attrs)
    return v, f, attrs


# ------------------------------------------------------------------------------- noise hash


_M64 = np.uint64(0xFFFFFFFFFFFFFFFF)


def _splitmix(x: np.ndarray) -> np.ndarray:
    x = x + np.uint64(0x9E3779B97F4A7C15)
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def _hash_uniform(keys: np.ndarray, seed: int, stream: int) -> np.ndarray:
    """Uniform [0, 1) numbers (p,) from integer keys (p, c), a seed and a stream number."""
    with np.errstate(over="ignore"):
        h = _splitmix(np.full(len(keys), (seed * 0x100000001B3 + stream) & 0xFFFFFFFFFFFFFFFF, np.uint64))
        for col in keys.T:
            h = _splitmix(h ^ col.astype(np.int64).view(np.uint64))
    return (h >> np.uint64(11)).astype(np.float64) * (1.0 / 9007199254740992.0)


# ------------------------------------------------------------------------------ the tear


def _smoothstep(e0, e1, x):
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _value_noise(x: np.ndarray, spacing: float, seed: int, stream: int) -> np.ndarray:
    """Smooth 1-d value noise in [-1, 1]: seeded knot values every ``spacing``, C1 between."""
    t = x / spacing
    k = np.floor(t).astype(np.int64)
    f = t - k
    knots = np.arange(k.min(), k.max() + 2, dtype=np.int64)
    vals = 2.0 * _hash_uniform(knots[:, None], seed, stream) - 1.0
    i = k - knots[0]
    w = f * f * (3.0 - 2.0 * f)
    return vals[i] + w * (vals[i + 1] - vals[i])


#: Second octave of the width noise: its wavelength (fraction of the first) and amplitude.
_OCTAVE2_SCALE: float = 0.43
_OCTAVE2_AMP: float = 0.5


def width_noise(spec: ShedTear, sigma: np.ndarray) -> np.ndarray:
    """The seeded smooth noise n(sigma) in [-1, 1] that modulates the half-width along the path.

    Two octaves of value noise over arc length: knots every ``width_wavelength_mm / 2`` (a bulge
    to the next is about a wavelength) and a weaker one at 0.43 times that spacing.
    """
    x = np.asarray(sigma, dtype=np.float64)
    if x.size == 0:
        return np.zeros(0)
    sp = spec.width_wavelength_mm / 2
    n = _value_noise(x, sp, spec.seed, 3) + _OCTAVE2_AMP * _value_noise(x, sp * _OCTAVE2_SCALE, spec.seed, 4)
    return n / (1.0 + _OCTAVE2_AMP)


def half_width(spec: ShedTear, sigma: np.ndarray, h: float) -> np.ndarray:
    """Local half-width (mm) of a tear covering the path's first ``h`` mm, at arc length ``sigma``.

    ``w0 (1 + A n(sigma_c) fade(sigma_c))`` with ``w0 = width_mm / 2``, ``A = width_variation``,
    ``sigma_c`` = sigma clipped to ``[0, h]`` (so the outline's ends stay round) and ``fade``
    rising with a smoothstep from 0 at the front to 1 at ``head_length_mm + w0`` behind it: the
    head bead keeps the mean width (its dome is laid out on it), the track behind it pinches and
    bulges, and a point of skin far enough behind the front keeps its width as the tear grows.
    Always within ``w0 (1 +- A)``.
    """
    w0 = spec.width_mm / 2
    sc = np.clip(np.asarray(sigma, dtype=np.float64), 0.0, max(h, 0.0))
    if spec.width_variation <= 0:
        return np.full(sc.shape, w0)
    fade = _smoothstep(0.0, spec.head_length_mm + w0, h - sc)
    return w0 * (1.0 + spec.width_variation * width_noise(spec, sc) * fade)


def cross_profile(spec: ShedTear, u: np.ndarray, half_width=None) -> np.ndarray:
    """Film height (mm) at relative distance ``u = d / half_width`` from the centre line.

    With the contact angle (``thickness_mm`` not given): the circular arc through the outline
    that meets the skin at ``theta`` (at most 90 degrees, :attr:`ShedTear.arc_angle_rad`),
    ``a (sqrt(1 / sin^2 theta - u^2) - 1 / tan theta)`` for the local half-width ``a``
    (``half_width``, mm): ``a tan(theta / 2)`` on the centre line, 0 at the outline; at least
    ``edge_height_mm`` (the short side walls). With ``thickness_mm``:
    ``h_edge + (thickness_mm - h_edge) (1 - u^2)^p``. ``u`` is clipped to [0, 1].
    """
    uu = np.clip(np.asarray(u, dtype=np.float64), 0.0, 1.0)
    he = spec.edge_height_mm
    if spec.thickness_mm is not None:
        return he + (spec.thickness_mm - he) * (1.0 - uu * uu) ** spec.profile_power
    if half_width is None:
        raise TypeError("cross_profile: a contact-angle profile needs the local half_width")
    a = np.asarray(half_width, dtype=np.float64)
    th = spec.arc_angle_rad
    arc = a * (np.sqrt(np.maximum(1.0 / np.sin(th) ** 2 - uu * uu, 0.0)) - 1.0 / np.tan(th))
    return np.maximum(arc, he)


def subdivision_edge(spec: ShedTear) -> float:
    """The base surface's target edge length: ``edge_mm`` or ``width_mm (1 - width_variation / 2) / 8``.

    At most an eighth of the mean width, and of the width half way to the narrowest pinch, so
    the rounded cross-section gets 8 or more edges across (halving leaves edges between half and
    all of the target), at a cost that keeps a frame on the head near a second.
    """
    return min(spec.edge_mm, spec.width_mm * (1.0 - 0.5 * spec.width_variation) / 8.0)


def _bead(sigma, lateral, h, half_width, head_length):
    """The head's dome in [0, 1]: (1 - r^2)^(3/2) over an ellipse centred at arc length h."""
    along = np.where(sigma >= h, half_width, head_length)
    r2 = ((sigma - h) / along) ** 2 + (lateral / half_width) ** 2
    return np.clip(1.0 - r2, 0.0, 1.0) ** 1.5


def bead_sites(spec: ShedTear, length: float) -> np.ndarray:
    """Arc lengths (mm) along a path of ``length`` mm where a draining rivulet leaves beads:
    the bulges of its width (the local maxima of :func:`width_noise`, the wide places where
    skin roughness held the most water), at least a bead's diameter from the path's ends."""
    if spec.bead_fraction <= 0.0 or length <= 0.0:
        return np.zeros(0)
    step = min(0.1, spec.width_wavelength_mm / 50.0)
    x = np.arange(0.0, length + step, step)
    n = width_noise(spec, x)
    peak = np.flatnonzero((n[1:-1] > n[:-2]) & (n[1:-1] >= n[2:])) + 1
    margin = spec.width_mm * (1.0 + spec.width_variation)
    sites = x[peak]
    return sites[(sites > margin) & (sites < length - margin)]


def bead_radius(spec: ShedTear, sigma) -> np.ndarray:
    """A bead's contact radius (mm) at arc length ``sigma``: ``bead_fraction`` of the rivulet's
    local half-width there (the full-grown one, :func:`half_width` far behind the head)."""
    w0 = spec.width_mm / 2
    return spec.bead_fraction * w0 * (1.0 + spec.width_variation * width_noise(spec, np.asarray(sigma, float)))


def _beads(face: Face, spec: ShedTear, path: TearPath, tail: float, h: float) -> tuple:
    """The beads the rivulet has left behind its tail (``[0, tail]`` of the path), each a
    closed cap of water meeting the skin at the contact angle: ((sigma, mesh), ...)."""
    sites = bead_sites(spec, h)
    out = []
    for sigma in sites[sites < tail]:
        a = float(bead_radius(spec, sigma))
        pts, nrm, cum = _segment(path, float(sigma), float(sigma))
        pts, nrm, cum = pts[:1], nrm[:1], cum[:1]
        mesh, _ = _shell(face, spec, pts, nrm, cum, lambda sg, a=a: np.full(np.shape(sg), a),
                         None, a, min(subdivision_edge(spec), a / 4.0), bumps=False)
        out.append((float(sigma), mesh))
    return tuple(out)


def _offset_stretch(v: np.ndarray, f: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """1 / min over a vertex's faces of cos(vertex normal, face normal), at most :data:`_MAX_STRETCH`.

    Moving a vertex by ``d * stretch`` along its normal puts it at least ``d`` from the plane of
    every face around it, so where the skin bends the bottom stays ``embed_depth_mm`` deep.
    """
    tri = v[f]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)
    cos = np.einsum("fkd,fd->fk", normals[f], fn).ravel()
    low = np.full(len(v), 1.0)
    np.minimum.at(low, f.ravel(), cos)
    return 1.0 / np.clip(low, 1.0 / _MAX_STRETCH, 1.0)


def _empty_mesh() -> trimesh.Trimesh:
    return trimesh.Trimesh(vertices=np.zeros((0, 3)), faces=np.zeros((0, 3), np.int64), process=False)


def _check_closed(faces: np.ndarray) -> None:
    e = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    directed = np.unique(e, axis=0)
    und, counts = np.unique(np.sort(e, axis=1), axis=0, return_counts=True)
    if len(directed) != len(e) or np.any(counts != 2):
        raise FxgenError("internal: the shedding tear's shell is not closed and manifold")


def shed_wetness(face: Face, spec: ShedTear, path: TearPath, h: float) -> np.ndarray:
    """Per-skin-vertex wetness (n_skin,) float32 of a tear covering the path's first ``h`` mm.

    1 within the local half-width (:func:`half_width`) of the covered path (where the tear is, and has been: the film
    stays), falling with a smoothstep to 0 at ``wet_fade_mm`` beyond; 0 elsewhere.
    """
    verts = np.asarray(face.skin.vertices, dtype=np.float64)
    out = np.zeros(len(verts), dtype=np.float32)
    pts, nrm, cum = _truncate(path, h)
    reach = spec.width_mm / 2 * (1.0 + spec.width_variation) + spec.wet_fade_mm
    near = np.flatnonzero(
        np.all((verts >= pts.min(axis=0) - reach) & (verts <= pts.max(axis=0) + reach), axis=1)
    )
    if len(near):
        dist, sigma, _ = _polyline_coords(verts[near], pts, nrm, cum)
        hw = half_width(spec, sigma, h)
        out[near] = (1.0 - _smoothstep(hw, hw + spec.wet_fade_mm, dist)).astype(np.float32)
    return out


def shedding_tear(face: Face, spec: ShedTear, time: float, *, start=None) -> ShedResult:
    """One frame of a shedding tear on ``face`` at animation ``time`` (module docstring).

    ``start``: where a traced path starts instead of the inner eye corner (see :func:`tear_path`).

    Parameters
    ----------
    face : Face
        Its skin's current vertex positions are used (a deforming face carries the tear along).
    spec : ShedTear
        ``kind = "shed"``.
    time : float
        Animation time, seconds.

    Returns
    -------
    ShedResult

    Raises
    ------
    MissingLandmarkError
        The face lacks a landmark the path needs.
    InputError
        Not a shed spec; a path that leaves the face or runs uphill.
    """
    return _shedding_tear(face, spec, time, start=start)


def _shedding_tear(face: Face, spec: ShedTear, time: float, *, smooth: bool = True,
                   start=None) -> ShedResult:
    if spec.kind != "shed":
        raise InputError(f"kind: shedding_tear needs a 'shed' tear spec, got {spec.kind!r}")
    path = tear_path(face, spec, start)
    n_skin = len(face.skin.vertices)
    if not spec.timing.active(time):
        return ShedResult(_empty_mesh(), 0.0, path.points, path.length, np.zeros(n_skin, np.float32))
    h = float(np.clip(spec.timing.covered_length(time), 0.0, path.length))
    hw = spec.width_mm / 2  # mean half-width (the head bead's)
    hw_max = hw * (1.0 + spec.width_variation)

    tail = min(spec.tail_at(time), h)
    if tail < h:
        pts, nrm, cum = _segment(path, tail, h)
        mesh, nb = _shell(face, spec, pts, nrm, cum, lambda sg: half_width(spec, sg, h),
                          lambda sg, lat: float(spec.centre_height_mm(hw)) * (spec.head_factor - 1.0)
                          * _bead(sg, lat, h, hw, spec.head_length_mm),
                          hw_max, subdivision_edge(spec), smooth=smooth, bumps=True)
    else:
        mesh, nb = _empty_mesh(), 0
    beads = _beads(face, spec, path, tail, h)
    drop = jaw_drop(face, spec, path, time) if spec.drop_inflow_mm3_s > 0 else None
    wet = shed_wetness(face, spec, path, h)
    log.debug("shedding tear %s: h=%.2f mm (tail %.2f), %d base vertices, %d beads", spec.label,
              h, tail, nb, len(beads))
    return ShedResult(mesh, h, path.points, path.length, wet, nb, tail, beads, drop)


def _shell(face, spec, pts, nrm, cum, hw_fn, dome_fn, hw_max, edge, *, smooth=True,
           bumps=True):
    """The closed water shell over the skin within ``hw_fn(sigma)`` of the polyline ``pts``
    (module steps 1 to 4): (mesh, base vertex count). ``dome_fn(sigma, lateral)``: height added
    to the cross-section (the head bead), or None."""
    # Step 1: extract the skin faces near the covered path, subdivide, cut along the outline.
    verts = np.asarray(face.skin.vertices, dtype=np.float64)
    faces = np.asarray(face.skin.faces, dtype=np.int64)
    box = crop_faces(verts, faces, pts.min(axis=0) - hw_max - 20.0, pts.max(axis=0) + hw_max + 20.0)
    tri = verts[faces[box]]
    cen = tri.mean(axis=1)
    rad = np.linalg.norm(tri - cen[:, None], axis=2).max(axis=1)
    dcen, _, _ = _polyline_coords(cen, pts, nrm, cum)
    sel = box[dcen <= hw_max + rad + 1e-6]
    if len(sel) == 0:
        raise InputError("path: no skin under the tear's path (it leaves the face)")
    sv, sf, keys = _subdivide(verts, faces[sel], edge)

    # Step 4 (data): which points of skin rise, by hash of their identity on the skin.
    chosen = _hash_uniform(keys, spec.seed, 1) < spec.roughness
    amount = spec.bump_height_mm * (0.5 + 0.5 * _hash_uniform(keys, spec.seed, 2))
    raise_ = np.where(chosen, amount, 0.0)

    dist, sig, _ = _polyline_coords(sv, pts, nrm, cum)
    field = dist - hw_fn(sig)
    delta = 0.1 * edge  # a tenth of the target edge
    field = np.where(np.abs(field) < delta, -delta, field)  # no slivers: outline moves <= delta
    bv, bf, battr = _clip(sv, sf, field, raise_[:, None])
    bv, bf, battr = _compact(bv, bf, battr)
    bv, bf, battr = _largest_component(bv, bf, battr)
    raise_ = battr[:, 0]
    nb = len(bv)

    # Step 2-3: thickness profile with the head bead.
    normals = vertex_normals(bv, bf)
    dist, sigma, lateral = _polyline_coords(bv, pts, nrm, cum)
    local = hw_fn(sigma)
    base_height = cross_profile(spec, dist / local, local)
    if dome_fn is not None:
        base_height = base_height + dome_fn(sigma, lateral)
    # Step 4: smooth the raises by MLS over the path's 2-d coordinates; never lower.
    if not bumps:
        bumps = np.zeros(nb)
    elif not smooth:  # for tests: the raw raises, before MLS
        bumps = raise_
    elif spec.roughness > 0 and spec.bump_height_mm > 0 and np.any(raise_ > 0):
        uv = np.stack([sigma, lateral], axis=1)
        bumps = moving_least_squares(
            uv, raise_, uv, degree=spec.mls_degree, eps=spec.bump_radius_mm,
            neighbours=min(MLS_NEIGHBOURS, nb),
        )
        bumps = np.maximum(bumps, 0.0)
    else:
        bumps = np.zeros(nb)
    height = base_height + bumps

    stretch = _offset_stretch(bv, bf, normals)
    bottom = bv - (spec.embed_depth_mm * stretch)[:, None] * normals
    top = bv + (height * stretch)[:, None] * normals
    e = bf[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    und, inv, counts = np.unique(np.sort(e, axis=1), axis=0, return_inverse=True, return_counts=True)
    border = e[counts[inv.reshape(-1)] == 1]
    a, b = border[:, 0], border[:, 1]
    walls = np.vstack([np.stack([a, b, b + nb], axis=1), np.stack([a, b + nb, a + nb], axis=1)])
    all_faces = np.vstack([bf[:, ::-1], bf + nb, walls])
    _check_closed(all_faces)
    mesh = trimesh.Trimesh(vertices=np.vstack([bottom, top]), faces=all_faces, process=False)
    return mesh, nb



# ------------------------------------------------------------------------------- the jaw drop

#: Harkins and Brown's correction to Tate's law: the share of the ideal volume
#: ``2 pi a gamma / (rho g)`` a pendant drop has when it breaks off (about 0.6).
HARKINS_BROWN: float = 0.6
#: Density of tears, mg/mm^3 (water).
TEAR_DENSITY_MG_MM3: float = 1.0
#: Rings and segments of a jaw drop's mesh.
_DROP_RINGS, _DROP_SEGMENTS = 16, 32


def jaw_drop_volume(spec: ShedTear) -> float:
    """The volume (mm^3) at which a drop pinned on a circle of radius ``a = width_mm / 2``
    falls: Tate's law with Harkins and Brown's factor, ``0.6 * 2 pi a gamma / (rho g)``, gamma
    the tears' surface tension (:data:`fxgen.constants.TEAR_SURFACE_TENSION`). About 25 mm^3
    for a 3 mm rivulet (a sphere 3.6 mm across)."""
    from fxgen.constants import TEAR_SURFACE_TENSION
    from fxgen.tears.teardrop import GRAVITY_MM_S2

    a = spec.width_mm / 2.0
    gamma = TEAR_SURFACE_TENSION * 1000.0  # mN/m = g/s^2 -> mg/s^2
    return HARKINS_BROWN * 2.0 * np.pi * a * gamma / (TEAR_DENSITY_MG_MM3 * GRAVITY_MM_S2)


def cap_volume(a: float, theta: float) -> float:
    """Volume of a spherical cap on a plane with contact radius ``a`` and contact angle
    ``theta`` (radians, in (0, pi)): ``pi a^3 (2 + cos) (1 - cos)^2 / (3 sin^3)``."""
    c, s = np.cos(theta), np.sin(theta)
    return float(np.pi * a**3 * (2.0 + c) * (1.0 - c) ** 2 / (3.0 * s**3))


def cap_angle(a: float, volume: float) -> float:
    """The contact angle (radians) of the cap of ``volume`` on a circle of radius ``a``
    (bisection of :func:`cap_volume`, which rises from 0 to infinity over (0, pi))."""
    lo, hi = 1e-6, np.pi - 1e-6
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if cap_volume(a, mid) < volume:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _arrival_time(spec: ShedTear, length: float) -> float | None:
    """When the rivulet's head reaches the path's end (animation seconds), or None never."""
    tm = spec.timing
    if tm.c <= 0.0:
        return None if tm.s < length else float(tm.onset)
    paper = max((length - tm.s) / tm.c, tm.t0)
    return float(tm.onset + (paper - tm.t0) / tm.rate)


def jaw_drop_state(spec: ShedTear, length: float, time: float):
    """(hanging volume mm^3, [(seconds since it fell, volume), ...] of the drops that fell)
    at ``time`` for a path ``length`` mm long: water gathers at the end at
    ``drop_inflow_mm3_s`` from the head's arrival (until a draining tail gets there), and each
    time the hanging volume reaches :func:`jaw_drop_volume` a drop of that volume falls."""
    arrive = _arrival_time(spec, length)
    q = float(spec.drop_inflow_mm3_s)
    if arrive is None or q <= 0.0 or time <= arrive:
        return 0.0, []
    stop = np.inf
    if spec.drain_after_s is not None:
        stop = spec.timing.onset + float(spec.drain_after_s) + length / float(spec.drain_mm_s)
    gathered = q * (min(float(time), stop) - arrive)
    if gathered <= 0.0:
        return 0.0, []
    vmax = jaw_drop_volume(spec)
    n = int(np.floor(gathered / vmax))
    fell = [(float(time) - (arrive + (k + 1) * vmax / q), vmax) for k in range(n)]
    return gathered - n * vmax, fell


def _cap_mesh(centre_on_skin, normal, a, theta, embed):
    """A closed spherical cap of contact radius ``a`` and contact angle ``theta`` on the plane
    through ``centre_on_skin`` normal to ``normal``; its base disc ``embed`` mm inside."""
    n = normal / np.linalg.norm(normal)
    t1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(n, t1)
    R = a / np.sin(theta)
    zc = -R * np.cos(theta)  # the sphere's centre along n
    psi = np.linspace(0.0, theta, _DROP_RINGS + 1)[1:]  # from the apex down to the contact ring
    phi = np.linspace(0.0, 2 * np.pi, _DROP_SEGMENTS, endpoint=False)
    rr = R * np.sin(psi)[:, None]
    zz = (zc + R * np.cos(psi))[:, None] + 0.0 * phi[None, :]
    ring = (rr[..., None] * (np.cos(phi)[None, :, None] * t1 + np.sin(phi)[None, :, None] * t2)
            + zz[..., None] * n)
    apex = np.array([zc + R]) * n
    base = ring[-1] - embed * n  # the contact ring moved into the skin
    bottom = -embed * n
    v = np.vstack([apex[None], ring.reshape(-1, 3), base, bottom[None]]) + centre_on_skin
    S = _DROP_SEGMENTS
    faces = []
    j = np.arange(S)
    jn = (j + 1) % S
    faces.append(np.stack([np.zeros(S, int), 1 + j, 1 + jn], axis=1))
    for r in range(_DROP_RINGS - 1):
        a0, b0 = 1 + r * S, 1 + (r + 1) * S
        faces.append(np.stack([a0 + j, b0 + j, b0 + jn], axis=1))
        faces.append(np.stack([a0 + j, b0 + jn, a0 + jn], axis=1))
    last, bs = 1 + (_DROP_RINGS - 1) * S, 1 + _DROP_RINGS * S
    faces.append(np.stack([last + j, bs + j, bs + jn], axis=1))
    faces.append(np.stack([last + j, bs + jn, last + jn], axis=1))
    centre = len(v) - 1
    faces.append(np.stack([bs + jn, bs + j, np.full(S, centre)], axis=1))
    return trimesh.Trimesh(vertices=v, faces=np.vstack(faces), process=False)


def jaw_drop(face: Face, spec: ShedTear, path: TearPath, time: float) -> trimesh.Trimesh | None:
    """The drop at the end of the path at ``time`` (:func:`jaw_drop_state`): the hanging one,
    a spherical cap pinned on a circle of the rivulet's half-width (its contact angle growing
    with its volume, past 90 degrees as it hangs), and the last one that fell, a sphere of its
    volume falling freely from where it hung, until it has fallen ``FALL_LIMIT_MM``; None when
    there is neither."""
    from fxgen.tears.teardrop import GRAVITY_MM_S2

    hanging, fell = jaw_drop_state(spec, path.length, time)
    end, n = path.points[-1], path.normals[-1] / np.linalg.norm(path.normals[-1])
    a = spec.width_mm / 2.0
    parts = []
    if hanging > 1e-3:
        parts.append(_cap_mesh(end, n, a, cap_angle(a, hanging), spec.embed_depth_mm))
    falling = [(tau, vol) for tau, vol in fell if 0.5 * GRAVITY_MM_S2 * tau * tau < FALL_LIMIT_MM]
    if falling:
        tau, vol = falling[-1]
        r = (3.0 * vol / (4.0 * np.pi)) ** (1.0 / 3.0)
        sphere = trimesh.creation.icosphere(subdivisions=3, radius=r)
        # from where it hung (a sphere of its volume touching the skin at the path's end),
        # falling freely along world -y; gone where it would meet the skin below
        centre = end + n * (r + spec.embed_depth_mm) - np.array(
            [0.0, 0.5 * GRAVITY_MM_S2 * tau * tau, 0.0])
        verts = sphere.vertices + centre
        if _clear_of_skin(face, verts):
            parts.append(trimesh.Trimesh(verts, sphere.faces, process=False))
    if not parts:
        return None
    return trimesh.util.concatenate(parts) if len(parts) > 1 else parts[0]


#: A fallen drop is gone once it has fallen this far, mm (out of any portrait).
FALL_LIMIT_MM: float = 300.0


def _clear_of_skin(face: Face, verts: np.ndarray) -> bool:
    """Whether every point of ``verts`` lies outside the skin (by signed distance)."""
    skin_v = np.asarray(face.skin.vertices, dtype=np.float64)
    lo, hi = verts.min(axis=0) - 5.0, verts.max(axis=0) + 5.0
    box = crop_faces(skin_v, face.skin.faces, lo, hi)
    if len(box) == 0:
        return True
    patch = SkinPatch(skin_v, face.skin.faces, box)
    cp, dist, tri, bary = patch.closest(verts)
    nrm = patch.normal_at(tri, bary)
    return bool(np.all(np.einsum("qd,qd->q", verts - cp, nrm) > 0.0))
