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
    """

    t: float
    hang_point: np.ndarray
    fall_mm: float
    attached: bool
    exists: bool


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


def drip_state(face: Face, spec: DripTear, time: float) -> DripState:
    """The drip's paper time, hang point and fall at animation ``time`` (see :func:`place_teardrop`)."""
    if spec.kind != "drip":
        raise InputError(f"kind: place_teardrop needs a 'drip' tear spec, got {spec.kind!r}")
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


def place_teardrop(face: Face, spec: DripTear, time: float) -> trimesh.Trimesh | None:
    """A dripping teardrop on ``face`` at animation ``time``, in world space.

    Placement and motion (decisions):

    * Frame: the drop's local z (the way it falls) is world -y; local x is world x and local y
      world z (a proper rotation, :data:`DROP_TO_WORLD`, so the mesh stays outward-facing).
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
    state = drip_state(face, spec, time)
    if not state.exists:
        return None
    verts = _drop_world(spec, state.t, state.hang_point, state.fall_mm)
    nu, nv = spec.drop.resolution
    return trimesh.Trimesh(vertices=verts, faces=_teardrop_faces(nu, nv), process=False)
