"""Dripping teardrops (Lin & Cheng §4.1): the parametric drop, and a drop hanging from a face.

The printed formula is

    x = alpha sin(u) cos(v) / (t cos(u)),  y = alpha sin(u) sin(v) / (t cos(u)),
    z = beta t cos(u) + lam t,

which divides by ``cos(u)`` and so diverges at ``u = pi/2``: the surface is open and infinitely
wide. We read the printed "``x cos(u)``" as a factor of the numerator (see :func:`teardrop`),
which gives a closed drop of revolution with the sizes the paper's parameters describe.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import trimesh

from fxgen.errors import InputError
from fxgen.face.model import Face
from fxgen.proximity import SkinPatch, crop_faces
from fxgen.spec.tear import DripTear

__all__ = [
    "GRAVITY_MM_S2",
    "DROP_TO_WORLD",
    "DripState",
    "drip_state",
    "drop_rotation",
    "hangs_from_margin",
    "place_teardrop",
    "teardrop",
    "teardrop_vertices",
]

log = logging.getLogger(__name__)

#: Standard gravity in mm/s^2 (gravity points along world -y).
GRAVITY_MM_S2: float = 9810.0
#: Rotation from the drop's frame (z = the way it falls) to the world (fall = -y); proper (det +1):
#: local x -> world x, local y -> world z, local z -> world -y.
DROP_TO_WORLD: np.ndarray = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
DROP_TO_WORLD.setflags(write=False)
#: The farthest a drop is pushed off the skin to hang clear of it, mm.
MAX_PUSH_MM: float = 20.0
#: Hang-phase shapes sampled when making sure the hanging drop stays clear of the skin.
_HANG_SAMPLES: int = 4
#: Drop resolution of the first, cheap clearance iterations.
_COARSE_RESOLUTION: tuple[int, int] = (8, 12)
#: Where along the lower lid (0 inner end, 1 outer end) a drop with no anchor hangs from the
#: lid margin when no pool on its side says where it overflows.
MARGIN_HANG_AT: float = 0.5
#: A drop hanging from the lid margin: its axis stays in front of the skin by this fraction of
#: the drop's radius at each height (its thin neck can touch the margin, its body hangs clear)...
AXIS_CLEARANCE: float = 0.4
#: ...and by at least this much, mm...
AXIS_MIN_CLEARANCE_MM: float = 0.05
#: ...and where its body would reach into the skin it rests against the skin instead, its back
#: this deep (mm) inside it: water touching skin with no air gap (as a shedding tear's base).
DROP_EMBED_MM: float = 0.04


def _check_t(t) -> float:
    t = float(t)
    if not np.isfinite(t) or t <= 0:
        raise InputError(f"t: the teardrop formula needs paper time t > 0, got {t!r}")
    return t


def _check_resolution(resolution) -> tuple[int, int]:
    try:
        nu, nv = (int(x) for x in resolution)
    except (TypeError, ValueError):
        raise InputError(f"resolution: expected (n_u, n_v), got {resolution!r}") from None
    if nu < 2 or nu % 2 or nv < 3:
        raise InputError(
            f"resolution: expected n_u even >= 2 (so u = pi/4, the widest ring, is sampled) and "
            f"n_v >= 3, got {resolution!r}"
        )
    return nu, nv


def teardrop_vertices(t, *, alpha, beta, lam, resolution=(24, 32)) -> np.ndarray:
    """The vertices of :func:`teardrop` (same order), without building a mesh.

    Returns
    -------
    (2 + (n_u - 1) n_v, 3) float
        Leading pole (u = 0), the rings u_k = k pi / (2 n_u) for k = 1..n_u-1 (n_v vertices
        each, v_j = 2 pi j / n_v), then the neck pole (u = pi/2).
    """
    t = _check_t(t)
    for key, val, lo in (("alpha", alpha, 0.0), ("beta", beta, 0.0)):
        if not np.isfinite(val) or val <= lo:
            raise InputError(f"{key}: expected a finite number > 0, got {val!r}")
    if not np.isfinite(lam) or lam < 0:
        raise InputError(f"lam: expected a finite number >= 0, got {lam!r}")
    nu, nv = _check_resolution(resolution)
    u = np.arange(1, nu) * (np.pi / 2) / nu
    v = np.arange(nv) * (2 * np.pi / nv)
    su, cu = np.sin(u)[:, None], np.cos(u)[:, None]
    r = alpha * su * cu / t  # (nu-1, 1): the read "x cos(u)" in the numerator
    ring = np.stack(
        [
            (r * np.cos(v)).ravel(),
            (r * np.sin(v)).ravel(),
            np.broadcast_to(beta * t * cu + lam * t, (nu - 1, nv)).ravel(),
        ],
        axis=1,
    )
    lead = [0.0, 0.0, beta * t + lam * t]  # u = 0
    neck = [0.0, 0.0, lam * t]  # u = pi/2
    return np.vstack([lead, ring, neck])


def _teardrop_faces(nu: int, nv: int) -> np.ndarray:
    rings = nu - 1
    neck = 1 + rings * nv
    j = np.arange(nv)
    jn = (j + 1) % nv
    out = [np.stack([np.zeros(nv, np.int64), 1 + j, 1 + jn], axis=1)]  # leading cap
    if rings > 1:
        k = np.arange(rings - 1)[:, None]
        a = 1 + k * nv + j  # P(k, j)
        b = 1 + (k + 1) * nv + j  # P(k+1, j)
        c = 1 + k * nv + jn  # P(k, j+1)
        d = 1 + (k + 1) * nv + jn  # P(k+1, j+1)
        out.append(np.stack([a, b, c], axis=-1).reshape(-1, 3))
        out.append(np.stack([b, d, c], axis=-1).reshape(-1, 3))
    last = 1 + (rings - 1) * nv
    out.append(np.stack([last + j, np.full(nv, neck), last + jn], axis=1))  # neck cap
    return np.vstack(out).astype(np.int64)


def teardrop(t, *, alpha, beta, lam, resolution=(24, 32)) -> trimesh.Trimesh:
    """The dripping teardrop of Lin & Cheng §4.1 at paper time ``t``, in its own frame.

    Reading of the formula: the printed ``x`` and ``y`` divide by ``t cos(u)``, which diverges
    at ``u = pi/2``; we read the "``x cos(u)``" as a factor of the numerator::

        x = alpha sin(u) cos(u) cos(v) / t
        y = alpha sin(u) cos(u) sin(v) / t
        z = beta t cos(u) + lam t,        u in [0, pi/2], v in [0, 2 pi).

    That is a closed surface of revolution about the z axis, and z points the way the drop
    falls. Its radius ``alpha sin(2u) / (2 t)`` is widest, ``alpha / (2 t)``, at ``u = pi/4``;
    its length is ``beta t`` (from ``z = lam t`` at the neck, ``u = pi/2``, where the surface
    closes in a point, to ``z = (beta + lam) t`` at the rounded leading end, ``u = 0``); and
    the whole drop sits ``lam t`` along the fall direction from the origin, so ``lam``, as the
    paper says, sets how fast it travels. As ``t`` grows the drop gets longer and thinner, the
    paper's change of shape while falling (its Fig. 8).

    Parameters
    ----------
    t : float
        Paper time, > 0 (the formula divides by it).
    alpha, beta : float
        Width and length parameters, mm (> 0).
    lam : float
        Travel parameter, mm (>= 0).
    resolution : (int, int)
        ``(n_u, n_v)``: steps in u over [0, pi/2] (even, so the widest ring is sampled) and
        around the axis.

    Returns
    -------
    trimesh.Trimesh
        Closed, watertight, outward-facing mesh (``process=False``), millimetres: the two poles
        are single vertices joined to their rings by fans, no degenerate triangles;
        ``2 + (n_u - 1) n_v`` vertices, ``2 (n_u - 1) n_v`` faces.

    Raises
    ------
    InputError
        ``t <= 0``, non-positive sizes or a bad resolution.

    Examples
    --------
    >>> m = teardrop(1.0, alpha=3.6, beta=4.0, lam=0.5)
    >>> bool(m.is_watertight), round(float(np.ptp(m.vertices[:, 2])), 6)
    (True, 4.0)
    """
    verts = teardrop_vertices(t, alpha=alpha, beta=beta, lam=lam, resolution=resolution)
    nu, nv = _check_resolution(resolution)
    return trimesh.Trimesh(vertices=verts, faces=_teardrop_faces(nu, nv), process=False)


# ------------------------------------------------------------------------------ on a face


@dataclass(frozen=True)
class DripState:
    """Where a drip is at one moment.

    Attributes
    ----------
    t : float
        The paper's ``t``.
    hang_point : (3,) float
        World point the drop's frame hangs from: the anchor landmark on the skin, pushed out
        along the skin normal until the hanging drop clears the skin by ``clearance_mm``.
    fall_mm : float
        How far it has fallen freely since it let go (0 while attached).
    attached : bool
    exists : bool
        False once it has fallen ``fall_limit_mm`` or reached the skin below.
    margin_axis : (3,) float or None
        For a drop hanging from the lower lid margin (resting against the lid, see
        :func:`place_teardrop`), the way its axis points (leaning forward from world -y); None
        for a drop hanging from a landmark.
    """

    t: float
    hang_point: np.ndarray
    fall_mm: float
    attached: bool
    exists: bool
    margin_axis: np.ndarray | None = None

    @property
    def on_margin(self) -> bool:
        """Whether it hangs from the lower lid margin."""
        return self.margin_axis is not None


def _drop_world(spec: DripTear, t: float, hang: np.ndarray, fall: float) -> np.ndarray:
    d = spec.drop
    local = teardrop_vertices(t, alpha=d.alpha, beta=d.beta, lam=d.lam, resolution=d.resolution)
    return local @ DROP_TO_WORLD.T + hang - np.array([0.0, fall, 0.0])


def _push_clear(patch, pts, base, normal, push, clearance, anchor_name) -> float:
    """Smallest push (>= ``push``) along ``normal`` at which ``pts + base`` clear the skin."""
    for _ in range(30):
        placed = pts + base + push * normal
        cp, dist, tri, bary = patch.closest(placed)
        nrm = patch.normal_at(tri, bary)
        sd = np.where(np.einsum("qd,qd->q", placed - cp, nrm) < 0, -dist, dist)
        worst = int(np.argmin(sd))
        if sd[worst] >= clearance - 1e-6:
            return push
        # moving along `normal` by x moves away from the worst point's skin by about x * cos
        push += (clearance - sd[worst]) / max(float(normal @ nrm[worst]), 0.5) + 1e-4
        if push > MAX_PUSH_MM:
            break
    raise InputError(
        f"drop.anchor: a drop hanging from {anchor_name!r} would touch the skin unless pushed "
        f"more than {MAX_PUSH_MM} mm off it; choose an anchor with room below (e.g. 'chin') "
        f"or a smaller drop"
    )


def _hang_point(face: Face, spec: DripTear) -> np.ndarray:
    """The anchor snapped to the skin and pushed out along its normal until every shape the
    drop takes while attached clears the skin by ``clearance_mm``."""
    d, tm = spec.drop, spec.timing
    anchor = face.landmark(spec.anchor)
    verts = np.asarray(face.skin.vertices, dtype=np.float64)
    t_det = tm.paper_t(tm.onset + d.detach_after_s)
    reach = (d.beta + d.lam) * t_det + d.alpha / (2 * tm.t0) + MAX_PUSH_MM
    patch = SkinPatch(verts, face.skin.faces, crop_faces(verts, face.skin.faces, anchor - reach, anchor + reach))
    cp, _, tri, bary = patch.closest(anchor[None])
    normal = patch.normal_at(tri, bary)[0]
    base = cp[0]
    # First with coarse drops (cheap), then checked and finished with the real resolution.
    times = np.linspace(tm.onset, tm.onset + d.detach_after_s, _HANG_SAMPLES)
    push = d.clearance_mm
    for res in (_COARSE_RESOLUTION, d.resolution):
        pts = np.vstack([
            teardrop_vertices(tm.paper_t(x), alpha=d.alpha, beta=d.beta, lam=d.lam, resolution=res)
            for x in times
        ]) @ DROP_TO_WORLD.T
        push = _push_clear(patch, pts, base, normal, push, d.clearance_mm, spec.anchor)
    hang = base + push * normal
    hang.setflags(write=False)  # memoised per face: shared by every frame
    return hang


def hangs_from_margin(face: Face, spec: DripTear) -> bool:
    """Whether the drip hangs from the lower lid margin: no ``drop.anchor`` and a face whose lid
    margin can be found (:func:`fxgen.tears.meniscus.has_lid_margin`)."""
    from fxgen.tears.meniscus import has_lid_margin

    return spec.drop.anchor is None and has_lid_margin(face, spec.suffix)


def _axis_points(spec: DripTear, t: float, hang: np.ndarray, fall: float, axis=None, k: int = 16):
    """Points on the drop's axis (k, 3) from its leading end to its neck, and the drop's radius
    at each (k,); ``axis`` (3,) is the way it hangs (default world -y)."""
    d = spec.drop
    g = np.array([0.0, -1.0, 0.0]) if axis is None else np.asarray(axis)
    u = np.linspace(0.0, np.pi / 2, k)
    z = d.beta * t * np.cos(u) + d.lam * t
    r = d.alpha * np.sin(u) * np.cos(u) / t
    return hang[None, :] + np.outer(z, g) - np.array([0.0, fall, 0.0]), r


def _axis_clearance(r: np.ndarray) -> np.ndarray:
    return np.maximum(AXIS_CLEARANCE * r, AXIS_MIN_CLEARANCE_MM)


def drop_rotation(axis) -> np.ndarray:
    """The proper rotation (3, 3) from the drop's frame to the world that takes its local z (the
    way it falls) to ``axis`` and keeps its local x as near world x as it can:
    :data:`DROP_TO_WORLD` for ``axis = -y``."""
    g = np.asarray(axis, dtype=np.float64)
    g = g / np.linalg.norm(g)
    x = np.array([1.0, 0.0, 0.0]) - g[0] * g
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(g, x), g], axis=1)


#: A margin-hung drop hangs from the first skin point below the margin's apex whose normal's
#: upward component is at most this (the skin there faces forward).
FRONT_EDGE_NY: float = 0.2
#: The most a margin-hung drop leans forward from the vertical to hang clear of the lid, radians.
MAX_LEAN: float = np.radians(60.0)


def _near_patch(face: Face, pts: np.ndarray, reach: float) -> SkinPatch:
    verts = np.asarray(face.skin.vertices, dtype=np.float64)
    lo, hi = pts.min(axis=0) - reach, pts.max(axis=0) + reach
    return SkinPatch(verts, face.skin.faces, crop_faces(verts, face.skin.faces, lo, hi))


def _skin_reaches(face: Face, pts: np.ndarray, reach: float) -> bool:
    """Whether the skin reaches ``pts`` (some lies on or outside it): False where no skin
    triangle comes within ``reach`` mm of their box (a drop fallen clear of the face)."""
    verts = np.asarray(face.skin.vertices, dtype=np.float64)
    lo, hi = pts.min(axis=0) - reach, pts.max(axis=0) + reach
    ids = crop_faces(verts, face.skin.faces, lo, hi)
    if len(ids) == 0:
        return False
    return bool(SkinPatch(verts, face.skin.faces, ids).signed_distance(pts).min() <= 0.0)


def _margin_hang(face: Face, spec: DripTear, at: float):
    """Hang point (3,) and axis (3,) of a drop on the lower lid margin.

    The drop hangs from the margin's front edge at ``at`` of the lid (the first skin point down
    the anterior face from the apex that faces forward, :data:`FRONT_EDGE_NY`),
    :data:`AXIS_MIN_CLEARANCE_MM` off the skin along its normal, so its neck touches the margin;
    its axis leans forward from
    the vertical (toward the anterior lid face's horizontal normal), no more than it must, so
    that for every shape it takes while attached the axis is in front of the skin by
    :data:`AXIS_CLEARANCE` of the drop's radius at each height: the body hangs in front of the
    lid, resting on it (see :func:`place_teardrop`)."""
    from fxgen.tears.meniscus import lid_station

    d, tm = spec.drop, spec.timing
    margin, front, _ = lid_station(face, spec.suffix, at)
    t_det = tm.paper_t(tm.onset + d.detach_after_s)
    reach = (d.beta + d.lam) * t_det + d.alpha / (2 * tm.t0) + 5.0
    patch = _near_patch(face, margin[None], reach)
    # the margin's front edge: from the apex down the anterior face to where the skin first
    # faces forward (a drop cannot hang from the top of the lid, only from its front)
    f = np.linspace(0.0, 1.0, 21)[:, None]
    cp, _, tri, bary = patch.closest(margin + f * (front - margin))
    n = patch.normal_at(tri, bary)
    k = int(np.argmax(n[:, 1] <= FRONT_EDGE_NY)) if np.any(n[:, 1] <= FRONT_EDGE_NY) else len(f) - 1
    hang = cp[k] + AXIS_MIN_CLEARANCE_MM * n[k]
    fwd = np.array([n[-1, 0], 0.0, n[-1, 2]])
    fwd = fwd / np.linalg.norm(fwd) if np.linalg.norm(fwd) > 0.2 else np.array([0.0, 0.0, 1.0])
    ts = [tm.paper_t(x) for x in np.linspace(tm.onset, tm.onset + d.detach_after_s, _HANG_SAMPLES)]
    lean = 0.0
    for _ in range(60):
        g = -np.cos(lean) * np.array([0.0, 1.0, 0.0]) + np.sin(lean) * fwd
        pts = [_axis_points(spec, t, hang, 0.0, g) for t in ts]
        need = np.concatenate([_axis_clearance(r) for _, r in pts])
        axis = np.vstack([p for p, _ in pts])
        short = need - patch.signed_distance(axis)
        worst = int(np.argmax(short))
        if short[worst] <= 1e-6:
            break
        arm = max(float(np.linalg.norm(axis[worst] - hang)), 0.2)
        lean += float(np.arctan2(short[worst], arm)) + 1e-4
        if lean > MAX_LEAN:
            raise InputError(f"tear {spec.label!r}: no room below the lower lid margin for the "
                             f"drop to hang; give drop.anchor or a smaller drop")
    hang.setflags(write=False)
    g.setflags(write=False)
    return hang, g


def _rest_on_skin(face: Face, verts: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """``verts`` with each one that lies deeper than ``DROP_EMBED_MM`` inside the skin moved
    toward its ring's centre (on the drop's axis, outside the skin) until it is that deep: the
    drop's back rests against the skin. Each ring stays star-shaped about its centre. A drop
    that no skin comes near (fallen clear of the face) is left as it is."""
    skin = np.asarray(face.skin.vertices, dtype=np.float64)
    ids = crop_faces(skin, face.skin.faces, verts.min(axis=0) - 3.0, verts.max(axis=0) + 3.0)
    if len(ids) == 0:
        return verts
    patch = SkinPatch(skin, face.skin.faces, ids)
    sd = patch.signed_distance(verts)
    bad = np.flatnonzero(sd < -DROP_EMBED_MM)
    if not len(bad):
        return verts
    c, q = centres[bad], verts[bad]
    lo, hi = np.zeros(len(bad)), np.ones(len(bad))
    for _ in range(18):  # bisection on the scale about the centre: sd is -DROP_EMBED_MM between
        mid = 0.5 * (lo + hi)
        inside = patch.signed_distance(c + mid[:, None] * (q - c)) < -DROP_EMBED_MM
        hi = np.where(inside, mid, hi)
        lo = np.where(inside, lo, mid)
    out = verts.copy()
    out[bad] = c + lo[:, None] * (q - c)
    return out


def drip_state(face: Face, spec: DripTear, time: float, *, margin_at: float | None = None) -> DripState:
    """The drip's paper time, hang point and fall at animation ``time`` (see :func:`place_teardrop`).

    ``margin_at``: where along the lower lid (0 inner end, 1 outer end) a drop that hangs from
    the lid margin hangs (default :data:`MARGIN_HANG_AT`; a pool on the same side gives its
    ``overflow_at``)."""
    if spec.kind != "drip":
        raise InputError(f"kind: place_teardrop needs a 'drip' tear spec, got {spec.kind!r}")
    if hangs_from_margin(face, spec):
        return _margin_state(face, spec, time, MARGIN_HANG_AT if margin_at is None else margin_at)
    d, tm = spec.drop, spec.timing
    anchor = face.landmark(spec.anchor)
    if not tm.active(time):
        return DripState(tm.t0, anchor, 0.0, True, False)
    t = tm.paper_t(time)
    verts = np.asarray(face.skin.vertices, dtype=np.float64)
    t_det = tm.paper_t(tm.onset + d.detach_after_s)
    # The hang point depends on the face and the spec only: found once per face.
    hang = face.memo(("drip_hang", spec.model_dump_json()), lambda: _hang_point(face, spec))

    tau = float(time) - tm.onset - d.detach_after_s
    attached = tau <= 0
    fall = 0.0 if attached else 0.5 * GRAVITY_MM_S2 * tau * tau
    exists = fall < d.fall_limit_mm
    if exists and not attached:
        # Gone once it reaches the skin below its column (it would splash or run from there).
        radius = d.alpha / (2 * t_det) + d.clearance_mm
        bottom = hang[1] - (d.beta + d.lam) * t - fall
        top_det = hang[1] - (d.beta + d.lam) * t_det
        sv = verts
        column = (np.hypot(sv[:, 0] - hang[0], sv[:, 2] - hang[2]) <= radius) & (sv[:, 1] < top_det)
        if column.any() and bottom <= float(sv[column, 1].max()) + d.clearance_mm:
            exists = False
    return DripState(t, hang, fall, attached, exists)


def _margin_state(face: Face, spec: DripTear, time: float, at: float) -> DripState:
    d, tm = spec.drop, spec.timing
    hang, g = face.memo(("drip_margin_hang", spec.model_dump_json(), float(at)),
                        lambda: _margin_hang(face, spec, float(at)))
    if not tm.active(time):
        return DripState(tm.t0, hang, 0.0, True, False, g)
    t = tm.paper_t(time)
    tau = float(time) - tm.onset - d.detach_after_s
    attached = tau <= 0
    fall = 0.0 if attached else 0.5 * GRAVITY_MM_S2 * tau * tau
    exists = fall < d.fall_limit_mm
    if exists and not attached:
        # it slides down the lid resting on the skin, and is gone where the skin bulges into
        # its axis (it meets the cheek and would run from there)
        axis, _ = _axis_points(spec, t, hang, fall, g)
        exists = not _skin_reaches(face, axis, 3.0)
    return DripState(t, hang, fall, attached, exists, g)


def place_teardrop(face: Face, spec: DripTear, time: float, *,
                   margin_at: float | None = None) -> trimesh.Trimesh | None:
    """A dripping teardrop on ``face`` at animation ``time``, in world space.

    Placement and motion (decisions):

    * Frame: the drop's local z (the way it falls) is world -y; local x is world x and local y
      world z (a proper rotation, :data:`DROP_TO_WORLD`, so the mesh stays outward-facing).
    * On the lid margin: with no ``drop.anchor``, on a face whose lower lid margin can be found
      (the scan-based head), the drop hangs from the margin's apex (:func:`fxgen.tears.meniscus.
      lid_station`, at ``margin_at`` of the lid), its neck touching the margin, its axis leaning
      forward from the vertical no more than it must to stay in front of the skin by
      :data:`AXIS_CLEARANCE` of its radius at each height (:func:`_margin_hang`), so the body
      hangs in front of the lid; where its body would reach into the
      lid, each ring is pulled in toward its centre until it lies :data:`DROP_EMBED_MM` inside
      the skin, so the drop rests against the lid below the margin with no air gap. After it
      lets go it slides down the lid the same way and is gone once the skin (a bulge of the
      cheek) reaches its axis.
    * Hanging: the drop's frame hangs from the ``drop.anchor`` landmark (default
      ``lower_eyelid_{side}``), snapped to the skin and pushed out along the skin normal just
      far enough that every shape it takes while attached clears the skin by
      ``drop.clearance_mm`` (checked by signed distance on the drop's vertices). The push is the
      same for every frame of one face, so the drop does not jitter.
    * Shape and drip phase: the paper's ``t = t0 + rate (time - onset)`` sets the shape
      (length ``beta t``, widest radius ``alpha / (2 t)``) and the paper's ``lam t`` travel: while
      attached (the first ``drop.detach_after_s`` seconds) the drop slides slowly down from its
      hang point as ``lam t`` grows, as a pendant drop's neck lengthens.
    * Fall: then it lets go and falls freely, ``y(tau) = y_detach(t) - 1/2 g tau^2`` with
      ``g = 9810 mm/s^2`` and ``tau`` the time since letting go, its shape still following ``t``.
      It is gone (None) once it has fallen ``drop.fall_limit_mm`` or reached skin below its
      column (a drop from the chin falls clear; one under the eye would meet the cheek).

    Parameters
    ----------
    face : Face
    spec : DripTear
        ``kind = "drip"``.
    time : float
        Animation time, seconds.

    Returns
    -------
    trimesh.Trimesh or None
        Closed, outward-facing drop (``process=False``, mm), or None before ``timing.onset``
        and after the drop has gone.

    Raises
    ------
    MissingLandmarkError
        The face lacks the anchor landmark.
    InputError
        Not a drip spec, or no room for the drop to hang.
    """
    state = drip_state(face, spec, time, margin_at=margin_at)
    if not state.exists:
        return None
    verts = _drop_world(spec, state.t, state.hang_point, state.fall_mm)
    nu, nv = spec.drop.resolution
    if state.on_margin:
        d = spec.drop
        local = teardrop_vertices(state.t, alpha=d.alpha, beta=d.beta, lam=d.lam,
                                  resolution=d.resolution)
        shift = state.hang_point - np.array([0.0, state.fall_mm, 0.0])
        verts = local @ drop_rotation(state.margin_axis).T + shift
        centres = np.outer(local[:, 2], state.margin_axis) + shift  # each ring's centre
        verts = _rest_on_skin(face, verts, centres)
    return trimesh.Trimesh(vertices=verts, faces=_teardrop_faces(nu, nv), process=False)
